"""One motion's labels: AMASS sequence -> FK -> contacts -> the dataset's timeline -> shard record.

Per KIT-ML motion (a match record with status ``matched`` or ``matched_resampled``,
:func:`label_record`):

1. read the AMASS sequence (``io.amass.read_sequence``);
2. forward kinematics to the 22 SMPL body joints at the sequence's native rate over the whole
   sequence (``body.joints_from_poses``; ``body.joints_and_heels`` when ``heel="vertex"``);
3. ``contacts.detect_contacts`` -> (T_amass, 4) contacts and foot heights, FOOT_JOINTS order;
4. put them on the KIT-ML 100 Hz timeline (:func:`timeline_indices`): identity when the frame
   counts are equal, else nearest frame by normalised time;
5. read the KIT-ML joints and descriptions into a ``ShardRecord`` (``io.shards``).

A HumanML3D match record (``match --dataset humanml3d``) gives two shard records instead,
``<name>`` and its mirror ``M<name>`` (:func:`label_humanml3d_record`): steps 2-3 with
HumanML3D's body model choice (``humanml3d.body_model_gender``) and first 10 betas, then
each HumanML3D frame takes the native frame it was subsampled from
(``humanml3d.native_frames``: every ``int(fps / 20)``-th, after its trim and crop), and the
joints are stored as its ``joints/<name>.npy`` has them (22 body joints, y up, x negated).

Everything here runs in label's worker processes: :class:`Settings` is what they are sent.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from contactprep import body, humanml3d
from contactprep.contacts import CONTACT_JOINTS, HUMOR, ContactConfig, detect_contacts
from contactprep.io import InputError, amass, kitml, shards
from contactprep.match import record_dataset, resolve_in_root
from contactprep.skeletons import FOOT_JOINTS, FOOT_MMM_INDICES, FOOT_SMPL_INDICES

TIMELINE_RULE = ("identity when the AMASS and KIT-ML frame counts are equal, else the nearest "
                 "AMASS frame by normalised time: a = floor(k * (Na - 1) / (Nk - 1) + 1/2)")
HUMANML3D_TIMELINE_RULE = ("HumanML3D frame k takes AMASS frame arange(Na)[::int(fps / 20)]"
                           "[trim:][start_frame:end_frame][k]; contacts detected on the whole "
                           "sequence at its native rate; mirror M<name>: left/right exchanged")
HUMANML3D_BODY_MODEL = ("SMPL+H male model if the stored gender is 'male', else female; first "
                        "10 betas; joints @ [[1,0,0],[0,0,1],[0,1,0]], then x negated")
_FK_NAME = "contactprep.body.joints_from_poses"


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


def label_config(contact: ContactConfig = HUMOR, *, dataset: str = "kitml") -> dict:
    """The full labelling configuration stored in every shard: the contact detector's
    (``contact.as_dict()``: preset, heel source, every threshold) plus the timeline rule and
    the channel order (and for ``dataset="humanml3d"`` its body-model and frame rules)."""
    cfg = contact.as_dict()
    if dataset == "humanml3d":
        cfg.update(dataset=dataset, timeline=HUMANML3D_TIMELINE_RULE, foot_joints=list(FOOT_JOINTS),
                   foot_smpl_indices=list(FOOT_SMPL_INDICES),
                   body_model=HUMANML3D_BODY_MODEL, fk=_FK_NAME)
        return cfg
    if dataset != "kitml":
        raise ValueError(f"dataset must be 'kitml' or 'humanml3d', got {dataset!r}")
    cfg.update(timeline=TIMELINE_RULE, foot_joints=list(FOOT_JOINTS),
               foot_mmm_indices=list(FOOT_MMM_INDICES), fk=_FK_NAME)
    return cfg


def output_ids(match: dict) -> list[str]:
    """The shard ids a match record labels into: its id, and for HumanML3D its mirror."""
    rid = match["id"]
    return [rid, humanml3d.MIRROR_PREFIX + rid] if record_dataset(match) == "humanml3d" else [rid]


@dataclass
class Settings:
    """What a worker needs (picklable: sent once to each worker when they are spawned)."""

    kitml_dir: str          # "" for HumanML3D tables
    amass_dir: str          # resolved
    body_models_dir: str
    contact: ContactConfig = HUMOR


# (body_models_dir, gender, heels) -> BodyModel, or the exception loading it raised
_MODELS: dict = {}


def forget_models() -> None:
    """Drop the loaded body models (a notebook may have fixed a model file since)."""
    _MODELS.clear()


def _model_for(body_models_dir: str, gender: str, heels: bool = False):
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


def _fk(seq, model, settings: Settings, betas, only=None):
    """Native-rate SMPL-H joints (T, 22, 3) z up of a whole sequence, and the heel vertices
    (T, 2, 3) when ``settings.contact.heel == "vertex"`` (else None). ``only``: see
    ``body.joints_from_poses`` (the ankle-heel case only)."""
    try:
        if settings.contact.heel == "vertex":
            return body.joints_and_heels(model, seq.poses, seq.trans, betas)
        return body.joints_from_poses(model, seq.poses, seq.trans, betas, only=only), None
    except ValueError as err:  # non-finite joints from extreme values, mismatched betas
        raise InputError(seq.path, f"forward kinematics failed ({err})") from err


def _contacts(joints, heel_vertices, fps, path, settings: Settings):
    try:
        return detect_contacts(joints, fps, settings.contact, heel_vertices=heel_vertices)
    except ValueError as err:  # NaN joints from extreme values, etc.: name the file
        raise InputError(path, f"contact detection refused the sequence ({err})") from err


def _motion_attrs(match: dict, seq_fps: float, n_amass: int, n_frames: int, c, gender) -> dict:
    # The attrs both datasets' records start with, in the order shards store them.
    return {
        "amass_path": match["amass_path"], "amass_fps": float(seq_fps), "amass_frames": n_amass,
        "n_frames": n_frames, "floor_height": float(c.floor_height), "discard": bool(c.discard),
        "split": match.get("split") or "-", "gtest": bool(match.get("gtest") or False),
        "status": match["status"], "gender": gender,
    }


def label_record(match: dict, settings: Settings) -> tuple[shards.ShardRecord, int]:
    """Label one matched motion. Returns (ShardRecord on the KIT-ML timeline, AMASS frames).

    Raises InputError (bad or changed files) or ValueError (values the detector refuses).
    """
    rid = match["id"]
    seq = _read_matched_sequence(match, settings)
    na = seq.n_frames
    model = _model_for(settings.body_models_dir, seq.gender, settings.contact.heel == "vertex")
    # the contacts read the pelvis and the feet only: the arms and spine are not posed
    joints, heel_vertices = _fk(seq, model, settings, seq.betas, only=CONTACT_JOINTS)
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
    attrs = dict(_motion_attrs(match, fps, na, nk, c, gender), kitml_fps=float(kitml.KITML_FPS))
    rec = shards.ShardRecord(rid, motion.joints_mm, c.contacts[idx].astype(np.uint8),
                             c.foot_heights[idx], list(motion.texts), attrs)
    return rec, na


def _humanml3d_frames(match: dict, seq) -> tuple[np.ndarray, int]:
    """(native frame of each HumanML3D frame (n,), subsampling step), checked against the
    match record; InputError when the file or the record does not fit."""
    if seq.layout != "smplh":
        raise InputError(seq.path, "an SMPL-X G file; HumanML3D was made from SMPL+H G")
    step = humanml3d.subsample_step(seq.fps)
    if step < 1:
        raise InputError(seq.path, f"{seq.fps:g} fps is below 20 (HumanML3D's step would be 0)")
    for key in ("trim_frames", "start_frame", "end_frame"):
        if not isinstance(match.get(key), int):
            raise InputError(seq.path, f"match record {match['id']} has no integer {key!r}: "
                                       f"not a `match --dataset humanml3d` record")
    idx = humanml3d.native_frames(seq.n_frames, step, match["trim_frames"], match["start_frame"],
                                  match["end_frame"])
    if len(idx) == 0 or (match.get("frames") is not None and match["frames"] != len(idx)):
        raise InputError(seq.path, f"gives {len(idx)} HumanML3D frames but the match table "
                                   f"says {match.get('frames')}: the file changed, rerun match")
    return idx, step


def label_humanml3d_record(match: dict, settings: Settings) -> tuple[list, int]:
    """Label one HumanML3D index row: ([ShardRecord <name>, ShardRecord M<name>], AMASS frames).

    Raises InputError (bad or changed files) or ValueError (values the detector refuses).
    """
    rid = match["id"]
    seq = _read_matched_sequence(match, settings)
    na = seq.n_frames
    idx, step = _humanml3d_frames(match, seq)
    model_gender = humanml3d.body_model_gender(seq.stored_gender)
    model = _model_for(settings.body_models_dir, model_gender, settings.contact.heel == "vertex")
    joints, heel_vertices = _fk(seq, model, settings, seq.betas[:humanml3d.NUM_BETAS])
    fps, gender, seq_path = seq.fps, seq.gender, seq.path
    del seq  # the poses are not needed any more
    c = _contacts(joints, heel_vertices, fps, seq_path, settings)
    del heel_vertices
    plain = humanml3d.to_humanml3d(joints[idx])
    contacts = c.contacts[idx].astype(np.uint8)
    heights = np.ascontiguousarray(c.foot_heights[idx], dtype=np.float32)
    del joints
    attrs = dict(_motion_attrs(match, fps, na, len(idx), c, gender),
                 dataset="humanml3d", mirrored=False, source_path=match["source_path"],
                 start_frame=match["start_frame"], end_frame=match["end_frame"],
                 trim_frames=match["trim_frames"], step=step, fps=float(humanml3d.FPS),
                 body_model=model_gender)
    recs = [shards.ShardRecord(rid, None, contacts, heights, [], attrs, joints=plain),
            shards.ShardRecord(humanml3d.MIRROR_PREFIX + rid, None, humanml3d.mirror_feet(contacts),
                               humanml3d.mirror_feet(heights), [], dict(attrs, mirrored=True),
                               joints=humanml3d.mirror_joints(plain))]
    return recs, na


__all__ = ["label_record", "label_humanml3d_record", "label_config", "timeline_indices",
           "output_ids", "Settings", "forget_models", "TIMELINE_RULE", "HUMANML3D_TIMELINE_RULE",
           "HUMANML3D_BODY_MODEL"]
