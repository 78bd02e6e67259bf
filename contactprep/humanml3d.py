"""HumanML3D's timeline: its rules for turning an AMASS sequence into ``joints/<name>.npy``,
and ``contactprep export humanml3d`` (our contacts on its ``new_joint_vecs`` timeline).

What HumanML3D's ``raw_pose_processing`` does to an AMASS SMPL+H G sequence (reproduced here
and in ``label``):

1. joints from the SMPL+H *male* model when the stored gender equals the text ``'male'``,
   the *female* model otherwise (neutral too; a gender stored as bytes compares unequal),
   with the first 10 betas, of ``poses[::int(mocap_framerate / 20)]`` (all 52 joints are
   saved; we keep the 22 body joints, the ones its ``motion_representation`` uses);
2. ``joints @ [[1,0,0],[0,0,1],[0,1,0]]``: (x, y, z) z up -> (x, z, y) y up;
3. per sub-dataset trims at 20 fps (``TRIM_SECONDS``), then ``[start_frame:end_frame]``
   (Python slicing: a negative end counts from the end), then x negated -> ``<name>``;
4. the mirror ``M<name>``: x negated again and the left/right chains swapped.

Its ``motion_representation`` then makes the 263-dim vectors of T - 1 rows from a T-frame
motion: row t holds frame t and the velocities from t to t + 1, so the last frame has no row.
Its foot contacts are columns 259-262: left (ankle 7, foot 10), right (ankle 8, foot 11),
1 where the squared displacement to the next frame is below 0.002 m^2.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np

from contactprep.io import InputError, atomic_output
from contactprep.io import humanml3d as hio

FPS = 20
NUM_BETAS = 10
# AMASS renamed sub-datasets since HumanML3D's index was made: its name -> today's.
RENAMED = {"MPI_HDM05": "HDM05", "MPI_mosh": "MoSh", "Transitions_mocap": "Transitions",
           "MPI_Limits": "PosePrior", "SSM_synced": "SSM", "DFaust_67": "DFaust",
           "BioMotionLab_NTroje": "BMLrub"}
OLD_NAME = {new: old for old, new in RENAMED.items()}
# Seconds dropped at the start of every sequence of these sub-datasets (old names).
TRIM_SECONDS = {"Eyes_Japan_Dataset": 3.0, "MPI_HDM05": 3.0, "TotalCapture": 1.0,
                "MPI_Limits": 1.0, "Transitions_mocap": 0.5}
RIGHT_CHAIN = (2, 5, 8, 11, 14, 17, 19, 21)
LEFT_CHAIN = (1, 4, 7, 10, 13, 16, 18, 20)
# FOOT_JOINTS (LMrot, RMrot, LF, RF) of the mirrored motion: left and right exchanged.
MIRROR_FOOT_COLUMNS = (1, 0, 3, 2)
# new_joint_vecs columns 259..262 (left ankle, left foot, right ankle, right foot) as our
# FOOT_JOINTS columns (LMrot = left ankle/heel, LF = left toe, ...).
VEC_CONTACT_START = 259
VEC_FOOT_COLUMNS = (0, 2, 1, 3)
VELOCITY_THRESHOLD = 0.002   # its foot_detect: squared metres per 20 fps frame
MIRROR_PREFIX = "M"


@dataclass(frozen=True)
class Source:
    """Where an index row's motion comes from."""

    kind: str                  # "amass" or "humanact12"
    subdataset: str = ""       # as written in the index
    candidates: tuple = ()     # AMASS paths to try (relative, both name sets)
    trim_frames: int = 0       # 20 fps frames dropped first


def trim_frames(subdataset: str) -> int:
    """Frames (20 fps) dropped first, by sub-dataset name (old or new): ``int(s * 20)``."""
    return int(TRIM_SECONDS.get(OLD_NAME.get(subdataset, subdataset), 0.0) * FPS)


def parse_source(source_path: str) -> Source | None:
    """An index ``source_path`` -> Source; None when it is not a ``./pose_data/...`` path.

    HumanML3D tells HumanAct12 rows by ``'humanact12' in source_path``; the others stand for
    ``<sub-dataset>/<...>.npz`` in AMASS, tried with the name as written, then the other
    name of a renamed sub-dataset. The trim follows the sub-dataset whichever name is used.
    """
    if "humanact12" in source_path:
        return Source("humanact12")
    rel = source_path[2:] if source_path.startswith("./") else source_path
    parts = PurePosixPath(rel).parts
    if len(parts) < 3 or parts[0] != "pose_data" or not rel.endswith(".npy"):
        return None
    sub, tail = parts[1], "/".join(parts[2:])[:-4] + ".npz"
    other = RENAMED.get(sub) or OLD_NAME.get(sub)
    names = (sub,) if other is None else (sub, other)
    return Source("amass", sub, tuple(f"{n}/{tail}" for n in names), trim_frames(sub))


def subsample_step(fps: float) -> int:
    """HumanML3D's ``int(mocap_framerate / 20)`` (0 below 20 fps: such a file is unusable)."""
    return int(fps / FPS)


def native_frames(n_native: int, step: int, trim: int, start: int, end: int) -> np.ndarray:
    """The native frame of each HumanML3D frame: ``arange(n)[::step][trim:][start:end]``."""
    return np.arange(n_native, dtype=np.int64)[::step][trim:][start:end]


def body_model_gender(stored_gender: str) -> str:
    """HumanML3D's model choice from the gender as stored (``AmassInfo.stored_gender``)."""
    return "male" if stored_gender == "male" else "female"


def to_humanml3d(joints_zup: np.ndarray) -> np.ndarray:
    """AMASS world joints (..., 3) z up -> HumanML3D's ``joints`` frame: (-x, z, y)."""
    out = np.asarray(joints_zup, dtype=np.float32)[..., [0, 2, 1]]
    out[..., 0] *= -1
    return out


def mirror_joints(joints: np.ndarray) -> np.ndarray:
    """HumanML3D's ``swap_left_right`` on (T, 22, 3) body joints: x negated, chains swapped."""
    out = np.array(joints, dtype=np.float32)
    out[..., 0] *= -1
    out[:, list(RIGHT_CHAIN) + list(LEFT_CHAIN)] = out[:, list(LEFT_CHAIN) + list(RIGHT_CHAIN)]
    return out


def mirror_feet(channels: np.ndarray) -> np.ndarray:
    """(T, 4) FOOT_JOINTS channels of the mirrored motion (left and right exchanged)."""
    return np.ascontiguousarray(np.asarray(channels)[:, list(MIRROR_FOOT_COLUMNS)])


def vec_contacts(contacts: np.ndarray, dtype=np.float32) -> np.ndarray:
    """(T, 4) contacts on a T-frame motion -> (T - 1, 4) in new_joint_vecs' column order."""
    c = np.asarray(contacts)
    return np.ascontiguousarray(c[:-1][:, list(VEC_FOOT_COLUMNS)], dtype=dtype)


def velocity_contacts(joints: np.ndarray, threshold: float = VELOCITY_THRESHOLD) -> np.ndarray:
    """HumanML3D's own contacts (``foot_detect``) on (T, 22, 3) joints: (T - 1, 4) 0/1 in
    new_joint_vecs' order, 1 where the squared displacement to the next frame < threshold."""
    j = np.asarray(joints, dtype=np.float64)
    d2 = ((j[1:, [7, 10, 8, 11]] - j[:-1, [7, 10, 8, 11]]) ** 2).sum(axis=-1)
    return (d2 < threshold).astype(np.float32)


# ------------------------------------------------------------------------------ export

@dataclass
class ExportSummary:
    out_dir: str
    written: list = field(default_factory=list)       # motions with contacts written
    vecs_written: list = field(default_factory=list)  # vector files rewritten
    copied: list = field(default_factory=list)        # vector files without labels, copied
    errors: dict = field(default_factory=dict)        # name -> message

    def lines(self) -> list[str]:
        out = [f"wrote contacts of {len(self.written)} motion(s) to {self.out_dir}/contacts"]
        if self.vecs_written or self.copied:
            out.append(f"rewrote the contact channels of {len(self.vecs_written)} vector "
                       f"file(s) into {self.out_dir}/new_joint_vecs"
                       + (f"; copied {len(self.copied)} without labels unchanged"
                          if self.copied else ""))
        if self.errors:
            out.append(f"errors ({len(self.errors)}):")
            out += [f"  {k}: {v}" for k, v in sorted(self.errors.items())]
        return out


def _save_npy(path: Path, arr: np.ndarray) -> None:
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        np.lib.format.write_array(fh, arr, allow_pickle=False)


def export(shard_dir, out_dir, vecs_dir=None, *, copy_unlabelled: bool = False,
           log=None) -> ExportSummary:
    """Write ``out/contacts/<name>.npy`` ((T - 1, 4) float32, new_joint_vecs' column order
    259-262) for every HumanML3D record of a shard folder, and with ``vecs_dir`` a copy of
    each ``<name>.npy`` vector file in ``out/new_joint_vecs`` whose columns 259-262 are ours
    (every other value, the dtype and the shape unchanged). A bad or missing file is an
    error for that motion (listed, in ``export_report.json`` too); the others go on.
    """
    from contactprep.io.shards import open_shards

    log = log or (lambda msg: None)
    shards = open_shards(shard_dir)
    ids = [i for i in shards.ids if shards.info(i).get("dataset") == "humanml3d"]
    if not ids:
        raise InputError(shard_dir, "holds no HumanML3D records (label a match table made "
                                    "with `contactprep match --dataset humanml3d`)")
    out = Path(out_dir)
    (out / "contacts").mkdir(parents=True, exist_ok=True)
    summary = ExportSummary(str(out))
    vecs = Path(vecs_dir) if vecs_dir is not None else None
    if vecs is not None:
        if not vecs.is_dir():
            raise InputError(vecs, "vector folder not found")
        (out / "new_joint_vecs").mkdir(exist_ok=True)
    for rid in ids:
        try:
            rec = shards[rid]
            if rec.n_frames < 2:
                raise InputError(shard_dir, f"{rid} has {rec.n_frames} frame(s); "
                                            f"new_joint_vecs needs 2 or more")
            ours = vec_contacts(rec.contacts)
            _save_npy(out / "contacts" / f"{rid}.npy", ours)
            summary.written.append(rid)
            if vecs is None:
                continue
            src = vecs / f"{rid}.npy"
            v = hio.read_vecs(src)
            if v.shape[0] != ours.shape[0]:
                raise InputError(src, f"{v.shape[0]} rows, but the motion has {rec.n_frames} "
                                      f"frames (expected {ours.shape[0]} rows): not the same "
                                      f"motion, or another index")
            v = v.copy()
            v[:, VEC_CONTACT_START:VEC_CONTACT_START + 4] = ours.astype(v.dtype)
            _save_npy(out / "new_joint_vecs" / f"{rid}.npy", v)
            summary.vecs_written.append(rid)
        except InputError as err:
            summary.errors[rid] = str(err)
            log(f"error {rid}: {err}")
    if vecs is not None and copy_unlabelled:
        rewritten = set(summary.vecs_written)  # the errors too: the folder must be complete
        for p in sorted(vecs.glob("*.npy")):
            if p.stem not in rewritten:
                shutil.copyfile(p, out / "new_joint_vecs" / p.name)
                summary.copied.append(p.stem)
    report = {"contacts": summary.written, "vecs_rewritten": summary.vecs_written,
              "copied_unchanged": summary.copied, "errors": summary.errors,
              "columns": {"259": "left ankle (7)", "260": "left foot (10)",
                          "261": "right ankle (8)", "262": "right foot (11)"}}
    (out / "export_report.json").write_text(json.dumps(report, indent=1, sort_keys=True) + "\n",
                                            encoding="utf-8")
    return summary
