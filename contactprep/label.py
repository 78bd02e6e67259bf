"""Label matched KIT-ML motions with foot contacts and write HDF5 shards (``contactprep label``).

Per motion (a match record with status ``matched`` or ``matched_resampled``):

1. read the AMASS sequence (``io.amass.read_sequence``);
2. forward kinematics to the 22 SMPL body joints at the sequence's native rate over the whole
   sequence (``body.joints_from_poses``; the two heel vertices too when ``heel="vertex"``);
3. ``contacts.detect_contacts`` -> (T_amass, 4) contacts and foot heights, FOOT_JOINTS order;
4. put them on the KIT-ML 100 Hz timeline (``timeline_indices``): identity when the frame
   counts are equal, else nearest frame by normalised time;
5. read the KIT-ML joints and descriptions and store everything in a shard (``io.shards``).

A HumanML3D match record (``match --dataset humanml3d``) gives two shard records instead,
``<name>`` and its mirror ``M<name>`` (``label_humanml3d_record``): steps 2-3 with
HumanML3D's body model choice (``humanml3d.body_model_gender``) and first 10 betas, then
each HumanML3D frame takes the native frame it was subsampled from
(``humanml3d.native_frames``: every ``int(fps / 20)``-th, after its trim and crop), and the
joints are stored as its ``joints/<name>.npy`` has them (22 body joints, y up, x negated).

Batch behaviour (``label_all``):

- a bad file (corrupt npz, NaN poses, stale match table, ...) is recorded as an error in
  ``report.jsonl`` and the batch goes on; records with another match status are "skipped";
- workers compute (``multiprocessing`` spawn context), the parent writes shards in id order, so
  the output does not depend on ``workers``;
- rerun-safe: ids already in complete shards are skipped, everything else (including earlier
  errors) is redone; a shard left half-written by a killed run (``*.partial``) is removed, a
  complete-looking but damaged one is detected (size/SHA-256/HDF5 check), removed and rebuilt;
- ``part=(K, N)`` labels the ids with ``crc32(id) % N == K - 1`` into ``shard-pKofN-*.h5``,
  so the parts of a job array share one output folder;
- a lock file per part (``label.lock`` or ``label-pKofN.lock``) refuses a second run on the
  same ids of the same folder; a lock left by a dead process is taken over.
"""
from __future__ import annotations

import json
import os
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from contactprep.io import InputError, amass, kitml, shards
from contactprep.skeletons import FOOT_JOINTS, FOOT_MMM_INDICES

MATCHED = ("matched", "matched_resampled")
REPORT_NAME = "report.jsonl"
TIMELINE_RULE = ("identity when the AMASS and KIT-ML frame counts are equal, else the nearest "
                 "AMASS frame by normalised time: a = floor(k * (Na - 1) / (Nk - 1) + 1/2)")
HUMANML3D_TIMELINE_RULE = ("HumanML3D frame k takes AMASS frame arange(Na)[::int(fps / 20)]"
                           "[trim:][start_frame:end_frame][k]; contacts detected on the whole "
                           "sequence at its native rate; mirror M<name>: left/right exchanged")
HUMANML3D_BODY_MODEL = ("SMPL+H male model if the stored gender is 'male', else female; first "
                        "10 betas; joints @ [[1,0,0],[0,0,1],[0,1,0]], then x negated")


class LabelError(RuntimeError):
    """The run as a whole cannot go on (lock held, folder labelled with another config)."""


# ------------------------------------------------------------------------- pure helpers

def timeline_indices(n_amass: int, n_kitml: int) -> np.ndarray:
    """AMASS frame for each KIT-ML frame: (n_kitml,) int64.

    Identity when the counts are equal; otherwise the nearest frame by normalised time,
    ``a = round(k * (Na - 1) / (Nk - 1))`` with halves rounded up, in exact integer arithmetic
    (first frame -> first frame, last -> last).
    """
    if n_amass < 1 or n_kitml < 1:
        raise ValueError(f"frame counts must be >= 1, got {n_amass} and {n_kitml}")
    k = np.arange(n_kitml, dtype=np.int64)
    if n_amass == n_kitml:
        return k
    if n_kitml == 1:
        return np.zeros(1, dtype=np.int64)
    num, den = n_amass - 1, n_kitml - 1
    return (2 * k * num + den) // (2 * den)


def label_config(preset: str = "humor", heel: str = "ankle", *, dataset: str = "kitml",
                 **overrides) -> dict:
    """The full labelling configuration stored in every shard: the contact detector's
    (preset, heel source, every threshold) plus the timeline rule and the channel order
    (and for ``dataset="humanml3d"`` its body-model and frame rules)."""
    from contactprep.contacts import make_config

    cfg = dict(make_config(preset, heel, **overrides))
    if dataset == "humanml3d":
        cfg.update(dataset=dataset, timeline=HUMANML3D_TIMELINE_RULE, foot_joints=list(FOOT_JOINTS),
                   foot_smpl_indices=list(shards.FOOT_SMPL_INDICES),
                   body_model=HUMANML3D_BODY_MODEL, fk="contactprep.body.joints_from_poses")
        return cfg
    if dataset != "kitml":
        raise ValueError(f"dataset must be 'kitml' or 'humanml3d', got {dataset!r}")
    cfg.update(timeline=TIMELINE_RULE, foot_joints=list(FOOT_JOINTS),
               foot_mmm_indices=list(FOOT_MMM_INDICES), fk="contactprep.body.joints_from_poses")
    return cfg


def parse_part(text) -> tuple[int, int]:
    """``"K/N"`` (1 <= K <= N) -> (K, N). ValueError otherwise."""
    if isinstance(text, tuple):
        k, n = text
    else:
        try:
            k, n = (int(x) for x in str(text).split("/"))
        except ValueError:
            raise ValueError(f"part must look like K/N (e.g. 2/8), got {text!r}") from None
    if not (n >= 1 and 1 <= k <= n):
        raise ValueError(f"part {k}/{n}: need 1 <= K <= N")
    return int(k), int(n)


def in_part(kitml_id: str, part: tuple[int, int]) -> bool:
    """Deterministic job-array split: ``crc32(id) % N == K - 1`` (stable whatever the id set)."""
    k, n = part
    return n == 1 or zlib.crc32(kitml_id.encode("utf-8")) % n == k - 1


def part_prefix(part: tuple[int, int]) -> str:
    k, n = part
    return "shard-" if n == 1 else f"shard-p{k}of{n}-"


def lock_name(part: tuple[int, int]) -> str:
    k, n = part
    return "label.lock" if n == 1 else f"label-p{k}of{n}.lock"


def _parts_overlap(a: tuple[int, int], b: tuple[int, int]) -> bool:
    # Parts of the same N are disjoint unless equal; anything else may share ids.
    return a == b or a[1] == 1 or b[1] == 1 or a[1] != b[1]


# ---------------------------------------------------------------------- one motion

@dataclass
class Settings:
    """What a worker needs (picklable: sent once to each spawned worker)."""

    kitml_dir: str          # "" for HumanML3D tables
    amass_dir: str          # resolved
    body_models_dir: str
    preset: str = "humor"
    heel: str = "ankle"
    overrides: dict = field(default_factory=dict)


_MODELS: dict = {}   # (body_models_dir, gender) -> BodyModel or the exception it raised


def _model_for(body_models_dir: str, gender: str, heels: bool = False):
    from contactprep import body

    key = (body_models_dir, gender, heels)
    if key not in _MODELS:
        try:
            # Without heel vertices the joints never use posedirs (76 MB per model): not read.
            _MODELS[key] = body.load_model(body.find_model_file(body_models_dir, gender),
                                           posedirs=heels)
        except Exception as err:  # remembered: a missing model fails each id fast, same words
            _MODELS[key] = err
    m = _MODELS[key]
    if isinstance(m, Exception):
        raise m
    return m


def _amass_file(amass_root: Path, rel) -> Path:
    from contactprep.match import resolve_in_root

    if not isinstance(rel, str):
        raise InputError(amass_root, f"match record has no AMASS path ({rel!r})")
    path, why = resolve_in_root(amass_root, rel)
    if why:
        raise InputError(amass_root / rel, why)
    if path is None:
        raise InputError(amass_root / rel, "file not found (it existed when matched: rerun match)")
    return path


def _read_matched_sequence(match: dict, settings: Settings):
    """The match record's AMASS sequence, refused when its length changed since matching."""
    seq = amass.read_sequence(_amass_file(Path(settings.amass_dir), match.get("amass_path")))
    if match.get("amass_frames") is not None and match["amass_frames"] != seq.n_frames:
        raise InputError(seq.path, f"{seq.n_frames} frames but the match table says "
                                   f"{match['amass_frames']}: the file changed, rerun match")
    return seq


def _fk(seq, model, settings: Settings, betas):
    """Native-rate SMPL-H joints (T, 22, 3) z up of a whole sequence, and the heel vertices
    (T, 2, 3) when ``settings.heel == "vertex"`` (else None)."""
    from contactprep import body

    heels = settings.heel == "vertex"
    try:
        out = body.joints_from_poses(model, seq.poses, seq.trans, betas, heels=heels)
    except ValueError as err:  # non-finite joints from extreme values, mismatched betas
        raise InputError(seq.path, f"forward kinematics failed ({err})") from err
    return out if heels else (out, None)


def _contacts(joints, heel_vertices, fps, path, settings: Settings):
    from contactprep.contacts import detect_contacts

    try:
        return detect_contacts(joints, fps, preset=settings.preset, heel=settings.heel,
                               heel_vertices=heel_vertices, **settings.overrides)
    except ValueError as err:  # NaN joints from extreme values, etc.: name the file
        raise InputError(path, f"contact detection refused the sequence ({err})") from err


def label_record(match: dict, settings: Settings) -> tuple[shards.ShardRecord, int]:
    """Label one matched motion. Returns (ShardRecord on the KIT-ML timeline, AMASS frames).

    Raises InputError (bad or changed files) or ValueError (values the detector refuses).
    """
    rid = match["id"]
    seq = _read_matched_sequence(match, settings)
    na = seq.n_frames
    model = _model_for(settings.body_models_dir, seq.gender, settings.heel == "vertex")
    joints, heel_vertices = _fk(seq, model, settings, seq.betas)
    fps, gender, seq_path = seq.fps, seq.gender, seq.path
    del seq  # (T, 156) float64 poses: 1.2 kB a frame, not needed any more
    c = _contacts(joints, heel_vertices, fps, seq_path, settings)
    del joints, heel_vertices

    motion = kitml.read_motion(settings.kitml_dir, rid)
    nk = motion.n_frames
    if match.get("kitml_frames") is not None and match["kitml_frames"] != nk:
        raise InputError(kitml.paths(settings.kitml_dir, rid)[0],
                         f"{nk} frames but the match table says {match['kitml_frames']}: the "
                         f"file changed, rerun match")
    idx = timeline_indices(na, nk)
    attrs = {
        "amass_path": match["amass_path"], "amass_fps": float(fps), "amass_frames": na,
        "n_frames": nk, "floor_height": float(c.floor_height), "discard": bool(c.discard),
        "split": match.get("split") or "-", "gtest": bool(match.get("gtest") or False),
        "status": match["status"], "gender": gender, "kitml_fps": float(kitml.KITML_FPS),
    }
    rec = shards.ShardRecord(rid, motion.joints_mm, c.contacts[idx].astype(np.uint8),
                             c.foot_heights[idx], list(motion.texts), attrs)
    return rec, na




def label_humanml3d_record(match: dict, settings: Settings) -> tuple[list, int]:
    """Label one HumanML3D index row: ([ShardRecord <name>, ShardRecord M<name>], AMASS frames).

    Raises InputError (bad or changed files) or ValueError (values the detector refuses).
    """
    from contactprep import humanml3d

    rid = match["id"]
    seq = _read_matched_sequence(match, settings)
    na = seq.n_frames
    if seq.layout != "smplh":
        raise InputError(seq.path, "an SMPL-X G file; HumanML3D was made from SMPL+H G")
    step = humanml3d.subsample_step(seq.fps)
    if step < 1:
        raise InputError(seq.path, f"{seq.fps:g} fps is below 20 (HumanML3D's step would be 0)")
    for key in ("trim_frames", "start_frame", "end_frame"):
        if not isinstance(match.get(key), int):
            raise InputError(seq.path, f"match record {rid} has no integer {key!r}: not a "
                                       f"`match --dataset humanml3d` record")
    idx = humanml3d.native_frames(na, step, match["trim_frames"], match["start_frame"],
                                  match["end_frame"])
    if len(idx) == 0 or (match.get("frames") is not None and match["frames"] != len(idx)):
        raise InputError(seq.path, f"gives {len(idx)} HumanML3D frames but the match table "
                                   f"says {match.get('frames')}: the file changed, rerun match")
    model_gender = humanml3d.body_model_gender(seq.stored_gender)
    model = _model_for(settings.body_models_dir, model_gender, settings.heel == "vertex")
    joints, heel_vertices = _fk(seq, model, settings, seq.betas[:humanml3d.NUM_BETAS])
    fps, gender, seq_path = seq.fps, seq.gender, seq.path
    del seq  # the poses are not needed any more
    c = _contacts(joints, heel_vertices, fps, seq_path, settings)
    del heel_vertices
    plain = humanml3d.to_humanml3d(joints[idx])
    contacts = c.contacts[idx].astype(np.uint8)
    heights = np.ascontiguousarray(c.foot_heights[idx], dtype=np.float32)
    del joints
    attrs = {
        "amass_path": match["amass_path"], "amass_fps": float(fps), "amass_frames": na,
        "n_frames": len(idx), "floor_height": float(c.floor_height), "discard": bool(c.discard),
        "split": match.get("split") or "-", "gtest": bool(match.get("gtest") or False),
        "status": match["status"], "gender": gender, "dataset": "humanml3d",
        "mirrored": False, "source_path": match["source_path"],
        "start_frame": match["start_frame"], "end_frame": match["end_frame"],
        "trim_frames": match["trim_frames"], "step": step, "fps": float(humanml3d.FPS),
        "body_model": model_gender,
    }
    recs = [shards.ShardRecord(rid, None, contacts, heights, [], attrs, joints=plain),
            shards.ShardRecord(humanml3d.MIRROR_PREFIX + rid, None, humanml3d.mirror_feet(contacts),
                               humanml3d.mirror_feet(heights), [], dict(attrs, mirrored=True),
                               joints=humanml3d.mirror_joints(plain))]
    return recs, na


def output_ids(match: dict) -> list[str]:
    """The shard ids a match record labels into: its id, and for HumanML3D its mirror."""
    from contactprep.humanml3d import MIRROR_PREFIX
    from contactprep.match import record_dataset

    rid = match["id"]
    return [rid, MIRROR_PREFIX + rid] if record_dataset(match) == "humanml3d" else [rid]


# ----------------------------------------------------------------------------- workers

_SETTINGS: Settings | None = None


def _exit_with_parent(parent: int) -> None:
    # A SIGKILLed parent cannot stop its workers, and a spawned worker never sees EOF on its
    # task queue (it holds a copy of the writing end): leave as soon as the parent is gone.
    while True:
        time.sleep(0.5)
        if os.getppid() != parent:
            os._exit(1)


def _init_worker(settings: Settings, parent: int | None = None, threads: int = 1) -> None:
    global _SETTINGS
    _SETTINGS = settings
    if parent is not None:  # the parent's pid, passed by it: it may be dead already
        if os.getppid() != parent:
            os._exit(1)
        import threading
        threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    if "torch" in sys.modules:  # thread pools of several workers would fight for the cores
        sys.modules["torch"].set_num_threads(threads)


def _task(match: dict):
    """Worker body: ("ok", [EncodedRecord, ...], amass_frames) or ("error", message)."""
    try:
        if match.get("dataset") == "humanml3d":
            recs, na = label_humanml3d_record(match, _SETTINGS)
        else:
            rec, na = label_record(match, _SETTINGS)
            recs = [rec]
        return "ok", [shards.encode_record(r) for r in recs], na
    except (InputError, ValueError) as err:
        return "error", str(err)
    except MemoryError:
        return "error", f"{match.get('amass_path')}: out of memory while labelling"
    except Exception as err:  # keep the batch going; the message says it is unexpected
        return "error", f"{match.get('amass_path')}: unexpected {type(err).__name__}: {err}"


def _results_inline(tasks, settings: Settings):
    global _SETTINGS
    _SETTINGS = settings
    _MODELS.clear()  # a notebook may have fixed a model file since the last run
    for m in tasks:
        yield m, _task(m)


# Tasks in flight per worker. Writing a 64-motion shard takes the parent ~0.1 s, while a
# worker labels a typical motion in ~10 ms: with only 3 queued each, workers sat idle during
# every shard write. A result is ~200 kB per 1000 frames, so 8 per worker stays small.
WINDOW_PER_WORKER = 8


def _results_pool(tasks, settings: Settings, workers: int, task=None):
    """Yield (match, result) in task order from a pool of spawned workers.

    At most ``WINDOW_PER_WORKER * workers`` tasks are in flight (bounded memory; enough that
    the workers keep busy while the parent writes a shard). If a worker dies (killed,
    out of memory) the pool is rebuilt and the tasks that were in flight are rerun one at a
    time, so only the one that kills a worker on its own is reported as an error.
    """
    import multiprocessing as mp

    task = task or _task  # (tests pass a task that kills its worker)
    ctx = mp.get_context("spawn")
    pending = list(tasks)[::-1]   # stack: pop() gives the next task in order
    window = WINDOW_PER_WORKER * workers
    suspects: list = []           # tasks to rerun alone after a crash

    def new_pool():
        return ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                   initializer=_init_worker, initargs=(settings, os.getpid()))

    pool = new_pool()
    try:
        while pending or suspects:
            if suspects:
                m = suspects.pop(0)
                try:
                    yield m, pool.submit(task, m).result()
                except BrokenProcessPool:
                    pool.shutdown(cancel_futures=True)
                    pool = new_pool()
                    yield m, ("error", f"{m.get('amass_path')}: the worker process died while "
                                       f"labelling it (killed or out of memory)")
                continue
            inflight = []
            try:
                while pending or inflight:
                    while pending and len(inflight) < window:
                        m = pending.pop()
                        inflight.append((m, pool.submit(task, m)))
                    m, fut = inflight[0]
                    res = fut.result()
                    inflight.pop(0)
                    yield m, res
            except BrokenProcessPool:
                pool.shutdown(cancel_futures=True)
                pool = new_pool()
                suspects = [m for m, _ in inflight]
    finally:
        pool.shutdown(cancel_futures=True)


# ------------------------------------------------------------------------ the batch

@dataclass
class LabelSummary:
    """What a ``label_all`` run did. Ids are sorted."""

    out_dir: str
    labelled: list = field(default_factory=list)   # labelled by this run
    already: list = field(default_factory=list)    # found in complete shards, not redone
    skipped: dict = field(default_factory=dict)    # id -> reason (match status)
    errors: dict = field(default_factory=dict)     # id -> message
    shards_written: list = field(default_factory=list)
    shards_removed: list = field(default_factory=list)  # damaged shards deleted for rebuilding
    amass_frames: int = 0   # AMASS frames labelled by this run
    kitml_frames: int = 0   # KIT-ML (or HumanML3D, mirrors included) frames written by this run
    seconds: float = 0.0
    dataset: str = "kitml"

    @property
    def frames_per_second(self) -> float:
        return self.amass_frames / self.seconds if self.seconds > 0 else 0.0


def format_summary(s: LabelSummary) -> str:
    lines = [f"labelled {len(s.labelled)} motion(s) this run, {len(s.already)} already in "
             f"shards, skipped {len(s.skipped)}, errors {len(s.errors)}",
             f"{s.amass_frames} AMASS frames -> {s.kitml_frames} "
             f"{'HumanML3D frames (mirrors included)' if s.dataset == 'humanml3d' else 'KIT-ML frames'} in "
             f"{s.seconds:.1f} s ({s.frames_per_second:,.0f} frames/s); "
             f"{len(s.shards_written)} shard(s) written to {s.out_dir}"]
    if s.shards_removed:
        lines.append(f"removed damaged shard(s), their motions relabelled: "
                     f"{', '.join(s.shards_removed)}")
    if s.errors:
        lines.append(f"failed ids ({len(s.errors)}; details in {REPORT_NAME}):")
        lines += [f"  {i}: {msg}" for i, msg in s.errors.items()]
    return "\n".join(lines)


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _acquire_run_lock(out: Path, part: tuple[int, int], note: str) -> shards.FileLock:
    lock = shards.FileLock(out / lock_name(part), wait=1.0, note=note)
    try:
        lock.acquire()
    except shards.LockHeld as err:
        raise LabelError(f"another `contactprep label` is writing into {out}: lock {err}. "
                         f"Wait for it to finish (a lock left by a dead process is taken "
                         f"over automatically).") from None
    # A run on other parts of the same folder may share ids with ours: refuse those too.
    for other in sorted(out.glob("label*.lock")):
        if other.name == lock.path.name:
            continue
        if other.name == "label.lock":
            opart = (1, 1)
        else:
            try:
                opart = parse_part(other.name[len("label-p"):-len(".lock")].replace("of", "/"))
            except ValueError:
                continue
        if _parts_overlap(part, opart) and shards.lock_is_held(other):
            lock.release()
            holder = shards.LockHeld(other, shards.read_lock_holder(other))
            raise LabelError(f"another `contactprep label` on overlapping ids is writing into "
                             f"{out}: lock {holder}. Parts of one job array must use the same "
                             f"N in --part K/N.")
    return lock


def _remove_own_outputs(out: Path, part: tuple[int, int]) -> None:
    """--overwrite: delete this part's shards (all shards, index and report for a full run)."""
    prefix = part_prefix(part)
    for p in out.iterdir():
        m = shards.SHARD_RE.match(p.name.removesuffix(shards.PARTIAL_SUFFIX))
        if m and (part[1] == 1 or p.name.startswith(prefix)):
            p.unlink()
    if part[1] == 1:
        (out / shards.INDEX_NAME).unlink(missing_ok=True)
        (out / REPORT_NAME).unlink(missing_ok=True)


def _remove_partials(out: Path, part: tuple[int, int]) -> None:
    # Our part's lock is held, so a .partial of our prefix is a leftover of a killed run.
    prefix = part_prefix(part)
    for p in out.glob(f"{prefix}*{shards.PARTIAL_SUFFIX}"):
        m = shards.SHARD_RE.match(p.name.removesuffix(shards.PARTIAL_SUFFIX))
        if m and (part[1] != 1 or m.group("k") is None):
            p.unlink(missing_ok=True)


def _reconcile(out: Path, config: dict, log) -> tuple[dict, list]:
    """Check every complete-looking shard against index.json and rebuild the index.

    A shard whose size and SHA-256 match its index entry is trusted; any other (killed between
    rename and index update, or damaged) is fully read; damaged ones are deleted so their ids
    are relabelled. Returns ({shard name: entry}, [removed names]); refuses (LabelError) shards
    labelled with another configuration.
    """
    try:
        index = shards.read_index(out, missing_ok=True)
    except InputError as err:
        log(f"warning: {err}; rebuilding it from the shards")
        index = shards.empty_index()
    good, removed, foreign = {}, [], []
    for path in shards.shard_files(out):
        entry = index["shards"].get(path.name)
        try:
            size, digest = shards._file_digest(path)
            if entry and entry.get("size") == size and entry.get("sha256") == digest:
                info = dict(entry, records={i: index["records"][i] for i, s in
                                            index["index"].items() if s == path.name},
                            config=index.get("config"))
            elif entry:  # indexed with another size/digest: altered or damaged since written
                raise InputError(path, "size or SHA-256 differs from index.json: altered or damaged")
            else:  # complete but never indexed (killed between its rename and the index update)
                info = shards.scan_shard(path)
        except InputError as err:
            log(f"warning: {err}: removing it, its motions will be relabelled")
            path.unlink(missing_ok=True)
            removed.append(path.name)
            continue
        if info.get("config") != config:
            foreign.append((path.name, info.get("config") or {}))
            continue
        good[path.name] = info
    if foreign:
        name, cfg = foreign[0]
        diff = "; ".join(shards.config_differences(cfg, config))
        raise LabelError(f"{out} holds {len(foreign)} shard(s) (e.g. {name}) labelled with "
                         f"another configuration ({diff}). Use --overwrite to start over, or "
                         f"another --out.")
    shards.write_index(out, config, good)
    return good, removed


def _write_report(out: Path, responsible: set, lines: dict) -> None:
    """Replace the report lines of the ids this run is responsible for; keep the others'."""
    path = out / REPORT_NAME
    merged = {}
    try:
        for line in path.read_text("utf-8").splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(rec, dict) and isinstance(rec.get("id"), str):
                if rec["id"] not in responsible:
                    merged[rec["id"]] = rec
    except FileNotFoundError:
        pass
    except (OSError, UnicodeDecodeError):
        pass  # an unreadable old report is replaced
    merged.update(lines)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        for rid in sorted(merged):
            fh.write(json.dumps(merged[rid], ensure_ascii=False, sort_keys=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_report(out_dir) -> dict:
    """``report.jsonl`` as id -> line dict."""
    path = Path(out_dir) / REPORT_NAME
    out = {}
    for n, line in enumerate(path.read_text("utf-8").splitlines(), start=1):
        if line.strip():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as err:
                raise InputError(path, f"line {n}: invalid JSON ({err.msg})") from err
            out[rec["id"]] = rec
    return out


def label_all(matches, kitml_dir, amass_dir, body_models_dir, out_dir, *, workers: int = 1,
              preset: str = "humor", heel: str = "ankle", shard_size: int = 64,
              part="1/1", overwrite: bool = False, progress: bool = True,
              quiet: bool = False, log=None, **overrides) -> LabelSummary:
    """Label every matched motion of a match table into shards in ``out_dir``.

    ``matches``: a match table path (``match.write_matches``) or a list of records.
    ``overrides``: thresholds of the preset (``contacts.PRESETS``). Per-id errors do not stop
    the batch: they are printed (``log``, default stderr), listed in the summary and in
    ``report.jsonl``. Raises LabelError when the run cannot start (lock, other config) and
    InputError for a bad match table or folder. ``kitml_dir`` may be None for a HumanML3D
    match table (one table holds one dataset).
    """
    from contactprep.match import read_matches, record_dataset

    t0 = time.perf_counter()
    log = log or _stderr
    info = (lambda msg: None) if quiet else log
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if shard_size < 1:
        raise ValueError(f"shard_size must be >= 1, got {shard_size}")
    part = parse_part(part)
    records = read_matches(matches) if isinstance(matches, (str, os.PathLike)) else list(matches)
    source = matches if isinstance(matches, (str, os.PathLike)) else "<matches>"
    datasets = sorted({record_dataset(r) for r in records})
    if len(datasets) > 1:
        raise InputError(source, f"mixes {' and '.join(datasets)} records; label each "
                                 f"dataset's match table into its own --out")
    dataset = datasets[0] if datasets else "kitml"
    config = json.loads(json.dumps(label_config(preset, heel, dataset=dataset, **overrides)))
    seen = set()
    for r in records:
        for oid in output_ids(r):
            if oid in seen:
                raise InputError(source, f"id {oid} appears twice" + (
                    " (a HumanML3D name and another one's mirror)" if oid != r["id"] else ""))
            seen.add(oid)
    if dataset == "kitml" and kitml_dir is None:
        raise InputError(source, "KIT-ML match records need the KIT-ML folder (--kitml)")
    folders = [(amass_dir, "AMASS"), (body_models_dir, "body model")]
    if kitml_dir is not None:
        folders.insert(0, (kitml_dir, "KIT-ML"))
    for d, what in folders:
        if not Path(d).is_dir():
            raise InputError(d, f"{what} folder not found")
    mine = sorted((r for r in records if in_part(r["id"], part)), key=lambda r: r["id"])
    settings = Settings("" if kitml_dir is None else str(kitml_dir),
                        str(Path(amass_dir).resolve()), str(body_models_dir),
                        preset, heel, dict(overrides))

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = LabelSummary(str(out), dataset=dataset)
    note = f"contactprep label --part {part[0]}/{part[1]} --out {out}"
    lock = _acquire_run_lock(out, part, note)
    try:
        with shards.FileLock(out / shards.INDEX_LOCK_NAME, wait=120.0):
            if overwrite:
                _remove_own_outputs(out, part)
            _remove_partials(out, part)
            good, summary.shards_removed = _reconcile(out, config, log)
        done = {rid: name for name, e in good.items() for rid in e["records"]}
        prefix = part_prefix(part)
        numbers = [int(shards.SHARD_RE.match(n).group("num")) for n in good if n.startswith(prefix)
                   and (part[1] != 1 or shards.SHARD_RE.match(n).group("k") is None)]
        next_num = max(numbers, default=-1) + 1

        lines, todo = {}, []
        for r in mine:
            rid = r["id"]
            if r["status"] not in MATCHED:
                reason = f"match status {r['status']}" + (f": {r['reason']}" if r.get("reason") else "")
                summary.skipped[rid] = reason
                lines[rid] = {"id": rid, "status": "skipped", "match_status": r["status"],
                              "reason": reason}
            elif all(oid in done for oid in output_ids(r)):
                summary.already.append(rid)
                lines[rid] = {"id": rid, "status": "labelled", "match_status": r["status"],
                              "shard": done[rid], "amass_path": r.get("amass_path"),
                              "n_frames": good[done[rid]]["records"][rid]["n_frames"]}
            else:
                todo.append(r)
        info(f"label: {len(mine)} id(s){'' if part[1] == 1 else f' in part {part[0]}/{part[1]}'}: "
             f"{len(todo)} to label, {len(summary.already)} already in shards, "
             f"{len(summary.skipped)} skipped (match status)")

        buffer: list = []

        def flush():
            nonlocal next_num
            if not buffer:
                return
            name = f"{prefix}{next_num:05d}.h5"
            entry = shards.write_shard_file(out / name, buffer, config)
            shards.update_index_entries(out, config, {name: entry})
            for rec in buffer:
                if rec.id in lines:  # a mirror shares its motion's report line
                    lines[rec.id]["shard"] = name
            summary.shards_written.append(name)
            next_num += 1
            buffer.clear()

        bar = tqdm(total=len(todo), desc="label", unit="motion",
                   disable=not progress or quiet or not sys.stderr.isatty())
        results = (_results_inline(todo, settings) if workers == 1 or len(todo) <= 1
                   else _results_pool(todo, settings, workers))
        try:
            for m, res in results:
                rid = m["id"]
                if res[0] == "ok":
                    encs, na = res[1], res[2]
                    buffer.extend(encs)
                    summary.labelled.append(rid)
                    summary.amass_frames += na
                    summary.kitml_frames += sum(e.n_frames for e in encs)
                    lines[rid] = {"id": rid, "status": "labelled", "match_status": m["status"],
                                  "shard": None, "amass_path": m.get("amass_path"),
                                  "n_frames": encs[0].n_frames}
                    if len(buffer) >= shard_size:
                        flush()
                else:
                    summary.errors[rid] = res[1]
                    lines[rid] = {"id": rid, "status": "error", "match_status": m["status"],
                                  "amass_path": m.get("amass_path"), "error": res[1]}
                    log(f"error {rid}: {res[1]}")
                bar.update(1)
            flush()
        finally:
            bar.close()
            if hasattr(results, "close"):
                results.close()
        with shards.FileLock(out / shards.INDEX_LOCK_NAME, wait=120.0):
            _write_report(out, {r["id"] for r in mine}, lines)
    finally:
        lock.release()
    summary.labelled.sort()
    summary.seconds = time.perf_counter() - t0
    return summary


__all__ = ["label_all", "label_record", "label_humanml3d_record", "output_ids", "label_config", "timeline_indices", "parse_part",
           "in_part", "LabelSummary", "LabelError", "format_summary", "read_report", "Settings"]
