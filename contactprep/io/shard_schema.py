"""What a shard folder and a shard file hold: names, layout, the record and its validation.

A shard folder holds ``shard-NNNNN.h5`` files (``shard-pKofN-NNNNN.h5`` for ``--part K/N``),
``index.json`` (id -> shard, plus what ``split()`` and the trainer need without opening a
shard, see ``io.shard_index``) and ``report.jsonl`` (written by ``contactprep.label``).

Shard layout (schema ``contactprep-shards`` version 3, what ``label`` writes): the records
of a file side by side, each array of all of them concatenated along time::

    /                file attributes
        schema               "contactprep-shards"
        schema_version       3
        contactprep_version  e.g. "0.1.0"
        foot_joints          ["LMrot", "RMrot", "LF", "RF"]   (column order of the 4 channels)
        foot_mmm_indices     [14, 19, 15, 20]                  (those joints in mmm_joints)
        config               JSON string: the labelling configuration (preset, every
                             threshold, heel source, timeline rule)
        n_records            N, the number of records in the file
    /ids           (N,) UTF-8 strings   the KIT-ML ids, sorted ("00017", ...)
    /offsets       (N+1,) int64         record i holds frames offsets[i]:offsets[i+1] below
    /mmm_joints    (F, 21, 3) float32   KIT-ML joints as read: MMM millimetres, y up, 100 Hz
    /contacts      (F, 4) uint8         0/1 per foot channel, on the KIT-ML frame timeline
    /foot_heights  (F, 4) float32       metres above the detected floor, same timeline
    /texts         (N,) UTF-8 strings   each record's descriptions, a JSON list
    /attrs         (N,) UTF-8 strings   each record's attributes, a JSON object: amass_path,
                                        amass_fps, amass_frames, n_frames (= its T),
                                        floor_height, discard, split
                                        ('train'|'val'|'test'|'-'), gtest, status
                                        ('matched'|'matched_resampled'), plus any extra
                                        str/int/float/bool

F is the sum of the records' frame counts, so ``mmm_joints[offsets[i]:offsets[i + 1]]`` is
record ``ids[i]``'s motion. In numpy terms that is the whole reader; with h5py::

    with h5py.File("shard-00000.h5") as f:
        i = list(f["ids"].asstr()[()]).index("00017")
        a, b = f["offsets"][i:i + 2]
        joints, texts = f["mmm_joints"][a:b], json.loads(f["texts"].asstr()[i])

The foot attributes (``foot_joints``, ``foot_mmm_indices`` and, below, ``foot_smpl_indices``)
are the :class:`FootTables` the writer is given: ``contactprep label`` passes
``contactprep.skeletons``' tables, their one home (io imports nothing of ours); a file written
without them lacks those attributes.

The three arrays are chunked along time (2048 frames, or F if fewer) and compressed with
HDF5's standard shuffle + deflate filters (``io.shard_codec`` produces the chunks), so any
HDF5 reader (h5py, h5dump, MATLAB) reads them. Files are deterministic: no timestamps,
records in id order, so the same inputs give identical bytes. Every file is written under
``NAME.partial`` and renamed when complete; ``index.json`` is replaced atomically and
records each shard's size and SHA-256, so a truncated or altered shard is reported
(InputError naming the file) instead of being read.

A file holds the records of one dataset. One of HumanML3D records (written by ``label``
from a ``match --dataset humanml3d`` table; ids are HumanML3D's motions, ``000000`` and its
mirror ``M000000``) holds, instead of ``mmm_joints``::

    /joints        (F, 22, 3) float32   SMPL body joints as HumanML3D's joints/<name>.npy
                                        holds them: metres, y up, x negated, 20 fps

and its records' attributes add dataset ("humanml3d"), mirrored, source_path, start_frame,
end_frame, trim_frames, step, fps (20) and body_model. ``contacts`` and ``foot_heights`` are
on that 20 fps timeline (FOOT_JOINTS order; in a mirror, left and right exchanged);
``texts`` are empty lists. The file attributes add ``datasets`` (["humanml3d"]) and
``foot_smpl_indices`` [7, 8, 10, 11].

Versions 1 and 2, which earlier contactprep versions wrote, are still read: one group
per record (``/<id>/``) holding that record's ``mmm_joints`` (or ``joints``), ``contacts``,
``foot_heights`` and ``texts`` datasets and its attributes as HDF5 attributes; version 2 is
version 1 plus HumanML3D records. Writing four datasets and eleven attributes per
record was most of a shard's writing time.
"""
from __future__ import annotations

import functools
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import h5py
import numpy as np

from contactprep.io import InputError, lone_surrogate

SCHEMA = "contactprep-shards"
INDEX_SCHEMA_VERSION = 1       # the index.json format
COLUMNAR_SCHEMA_VERSION = 3    # the layout above, what the writer writes
GROUPED_SCHEMA_VERSIONS = (1, 2)  # one HDF5 group per record (2: with HumanML3D records)
SCHEMA_VERSIONS = GROUPED_SCHEMA_VERSIONS + (COLUMNAR_SCHEMA_VERSION,)
INDEX_SCHEMA = "contactprep-shards-index"
INDEX_NAME = "index.json"
INDEX_LOCK_NAME = "index.lock"
PARTIAL_SUFFIX = ".partial"
# shard-00012.h5 or shard-p2of8-00012.h5 (K of N is part of the name so job arrays never collide)
SHARD_RE = re.compile(r"^shard-(?:p(?P<k>[1-9]\d*)of(?P<n>[1-9]\d*)-)?(?P<num>\d{5,})\.h5$")

# Array shapes of the layout above (the file format's, checked on write and on scan).
N_MMM = 21
N_FEET = 4
N_SMPL_BODY = 22
HUMANML3D = "humanml3d"
HUMANML3D_ATTRS = ("dataset", "mirrored", "source_path", "start_frame", "end_frame",
                   "trim_frames", "step", "fps", "body_model")

REQUIRED_ATTRS = ("amass_path", "amass_fps", "amass_frames", "n_frames", "floor_height",
                  "discard", "split", "gtest", "status")
# Per-id facts copied into index.json so split()/info() need no shard opened.
INDEX_FIELDS = ("split", "gtest", "n_frames", "discard", "status")
SPLIT_NAMES = ("train", "val", "test", "gtest")
RECORD_SPLITS = ("train", "val", "test", "-")  # a record's own split ("-": in none)


@functools.cache  # once a process: a metadata lookup costs ~1-20 ms, and label asks per shard
def package_version() -> str:
    """The installed contactprep's version, stored in every file ("unknown" from a source tree)."""
    try:
        from importlib.metadata import version
        return version("contactprep")
    except Exception:  # not installed (running from a source tree)
        return "unknown"


# ------------------------------------------------------------------------------- names

class ShardName(NamedTuple):
    """A parsed shard file name: ``shard-NNNNN.h5`` or ``shard-pKofN-NNNNN.h5`` (+ .partial)."""

    part: tuple[int, int] | None  # (K, N) of a --part K/N file, None for a whole-run one
    number: int
    partial: bool                 # NAME.partial: a file its writer has not finished


def parse_shard_name(name: str) -> ShardName | None:
    """The parts of a shard (or its ``.partial``) file name; None for any other name."""
    partial = name.endswith(PARTIAL_SUFFIX)
    m = SHARD_RE.match(name.removesuffix(PARTIAL_SUFFIX))
    if m is None:
        return None
    part = None if m.group("k") is None else (int(m.group("k")), int(m.group("n")))
    return ShardName(part, int(m.group("num")), partial)


def shard_files(shard_dir) -> list[Path]:
    """Complete shard files of a folder (names matching SHARD_RE), sorted by name."""
    d = Path(shard_dir)
    return sorted(p for p in d.iterdir() if SHARD_RE.match(p.name) and p.is_file())


# ----------------------------------------------------------------------------- records

@dataclass(frozen=True)
class FootTables:
    """The foot channels' file attributes: ``joints`` names the 4 columns of ``contacts`` and
    ``foot_heights``; ``mmm_indices`` / ``smpl_indices`` are those joints in ``mmm_joints`` /
    in a HumanML3D record's ``joints``. The caller owns them (``contactprep.skeletons``)."""

    joints: Sequence[str]
    mmm_indices: Sequence[int]
    smpl_indices: Sequence[int]


@dataclass(eq=False)
class ShardRecord:
    """One labelled motion.

    ``mmm_joints`` (T, 21, 3) float32 MMM mm y up at 100 Hz; ``contacts`` (T, 4) uint8 and
    ``foot_heights`` (T, 4) float32 metres, columns FOOT_JOINTS; ``texts`` list[str];
    ``attrs`` dict with at least REQUIRED_ATTRS (plain Python str/int/float/bool values).
    A HumanML3D record (``attrs["dataset"] == "humanml3d"``) has ``mmm_joints`` None and
    ``joints`` (T, 22, 3) float32 instead (see the module doc).
    """

    id: str
    mmm_joints: np.ndarray | None
    contacts: np.ndarray
    foot_heights: np.ndarray
    texts: list[str]
    attrs: dict = field(default_factory=dict)
    joints: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int((self.mmm_joints if self.mmm_joints is not None else self.joints).shape[0])

    @property
    def dataset(self) -> str:
        return self.attrs.get("dataset", "kitml")


def required_attrs(attrs: Mapping) -> tuple[str, ...]:
    """The attributes a record (group) with these attrs must have: HumanML3D ones need more."""
    return REQUIRED_ATTRS + (HUMANML3D_ATTRS if attrs.get("dataset") == HUMANML3D else ())


def check_record(rec) -> ShardRecord:
    """Validate a record-like object (attributes of ShardRecord) and return a ShardRecord with
    canonical dtypes. Raises ValueError naming the id and the problem."""
    rid = getattr(rec, "id", None)
    if not isinstance(rid, str) or not rid or "/" in rid or rid.startswith("."):
        raise ValueError(f"record id {rid!r} must be a non-empty string without '/'")
    humanml3d = dict(rec.attrs).get("dataset") == HUMANML3D
    name, width = ("joints", N_SMPL_BODY) if humanml3d else ("mmm_joints", N_MMM)
    joints = getattr(rec, name, None)
    if joints is None:
        raise ValueError(f"{rid}: a {'HumanML3D' if humanml3d else 'KIT-ML'} record needs {name}")
    joints = np.ascontiguousarray(joints, dtype=np.float32)
    contacts = np.asarray(rec.contacts)
    heights = np.ascontiguousarray(rec.foot_heights, dtype=np.float32)
    if joints.ndim != 3 or joints.shape[1:] != (width, 3) or joints.shape[0] < 1:
        raise ValueError(f"{rid}: {name} must be (T, {width}, 3) with T >= 1, got {joints.shape}")
    t = joints.shape[0]
    if contacts.shape != (t, N_FEET) or heights.shape != (t, N_FEET):
        raise ValueError(f"{rid}: contacts {contacts.shape} and foot_heights {heights.shape} "
                         f"must both be ({t}, 4) like {name}")
    if contacts.dtype != bool and contacts.size and not ((contacts == 0) | (contacts == 1)).all():
        raise ValueError(f"{rid}: contacts must be 0/1")
    contacts = np.ascontiguousarray(contacts, dtype=np.uint8)
    if not (np.isfinite(joints).all() and np.isfinite(heights).all()):
        raise ValueError(f"{rid}: {name} and foot_heights must be finite (no NaN or infinity)")
    texts = list(rec.texts)
    if not all(isinstance(s, str) for s in texts):
        raise ValueError(f"{rid}: texts must be strings")
    attrs = dict(rec.attrs)
    missing = [k for k in required_attrs(attrs) if k not in attrs]
    if missing:
        raise ValueError(f"{rid}: attrs lack {missing}")
    for k, v in attrs.items():
        attrs[k] = plain_value(v, f"{rid}: attr {k!r}")
    if attrs["split"] not in RECORD_SPLITS:  # ShardSet.split() would never find "training"
        raise ValueError(f"{rid}: attr 'split' is {attrs['split']!r}, not one of {RECORD_SPLITS}")
    bad = sorted(k for k, v in attrs.items() if isinstance(v, float) and not np.isfinite(v))
    if bad:  # stored as JSON, which has no NaN or infinity
        raise ValueError(f"{rid}: attrs {bad} are not finite numbers; a shard stores "
                         f"attributes as JSON, which has no NaN or infinity")
    # What the shard stores as UTF-8 must be text UTF-8 can hold (JSON's "\ud800" is not):
    # found here, per motion, not when the whole shard is written.
    for what, value in [("id", rid), *((f"text {i}", t) for i, t in enumerate(texts)),
                        *((f"attr {k!r}", v) for k, v in attrs.items() if isinstance(v, str))]:
        at = lone_surrogate(value)
        if at is not None:
            raise ValueError(f"{rid!r}: {what} is not valid Unicode (a lone surrogate at "
                             f"character {at})")
    if attrs["n_frames"] != t:
        raise ValueError(f"{rid}: attrs n_frames={attrs['n_frames']} but the arrays have {t} frames")
    if humanml3d:
        return ShardRecord(rid, None, contacts, heights, texts, attrs, joints=joints)
    return ShardRecord(rid, joints, contacts, heights, texts, attrs)


def plain_value(v, what):
    """A JSON/HDF5-friendly scalar: bool, int, float or str (numpy scalars converted)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, str):
        return v
    raise ValueError(f"{what} is {type(v).__name__}; only str, int, float and bool are stored")


def config_json(config: Mapping) -> str:
    """The labelling configuration as stored (file attribute; parsed back into index.json)."""
    try:
        return json.dumps(dict(config), sort_keys=True, ensure_ascii=False, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"config must be a JSON-serialisable dict ({err})") from err


# ----------------------------------------------------------------------- opening a file

def open_shard_file(path: Path) -> h5py.File:
    """Open a shard read-only and check its schema header; InputError naming the file."""
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError as err:
        raise InputError(path, "shard file is missing (listed in index.json)") from err
    except OSError as err:
        raise InputError(path, f"cannot open HDF5 shard: truncated or corrupt ({err}); rerun "
                               f"`contactprep label` on its folder to rebuild it") from err
    try:
        schema = f.attrs.get("schema")
        version = f.attrs.get("schema_version")
        if isinstance(schema, bytes):
            schema = schema.decode()
        if schema != SCHEMA:
            raise InputError(path, f"not a {SCHEMA} file (schema attribute {schema!r})")
        if version is None or int(version) not in SCHEMA_VERSIONS:
            shown = ("missing" if version is None else  # 4, not numpy 2's np.int64(4)
                     version.item() if isinstance(version, np.generic) else version)
            raise InputError(path, f"shard schema version {shown}; this contactprep reads "
                                   f"versions {', '.join(map(str, SCHEMA_VERSIONS))}")
    except InputError:
        f.close()
        raise
    except Exception as err:  # attribute heap unreadable
        f.close()
        raise InputError(path, f"corrupt shard header ({err})") from err
    return f


def is_columnar(f: h5py.File) -> bool:
    """Whether an open shard (header checked by ``open_shard_file``) has the version-3 layout."""
    return int(f.attrs["schema_version"]) == COLUMNAR_SCHEMA_VERSION


class Columns:
    """The record table of an open version-3 shard, read once: ``row`` id -> position,
    ``offsets`` (N+1,) frame offsets, ``texts`` / ``attrs`` each record's JSON text, and the
    name of its joints dataset. ValueError when the table does not fit the file."""

    def __init__(self, f: h5py.File):
        ids = f["ids"].asstr()[()].tolist()
        self.row = {rid: i for i, rid in enumerate(ids)}
        self.offsets = f["offsets"][()]
        self.joints = "joints" if "joints" in f else "mmm_joints"
        self.texts = f["texts"].asstr()[()].tolist()
        self.attrs = f["attrs"].asstr()[()].tolist()
        n = len(ids)
        frames = f[self.joints].shape[0]
        others = [f[name].shape[0] if name in f else None for name in ("contacts", "foot_heights")]
        if (len(self.row) != n or self.offsets.shape != (n + 1,) or len(self.texts) != n
                or len(self.attrs) != n or self.offsets[0] != 0 or self.offsets[-1] != frames
                or (np.diff(self.offsets) < 1).any() or others != [frames, frames]):
            raise ValueError(f"its record table (ids, offsets, texts, attrs) or its contacts "
                             f"and foot_heights do not fit its {frames} frames of {self.joints}")

    def record(self, f: h5py.File, rid: str) -> ShardRecord:
        """One record's arrays (a slice of each) and its texts and attributes."""
        i = self.row[rid]
        a, b = int(self.offsets[i]), int(self.offsets[i + 1])
        joints = f[self.joints][a:b]
        rest = (f["contacts"][a:b], f["foot_heights"][a:b], json.loads(self.texts[i]),
                json.loads(self.attrs[i]))
        if self.joints == "joints":
            return ShardRecord(rid, None, *rest, joints=joints)
        return ShardRecord(rid, joints, *rest)


def read_attrs(h5attrs) -> dict:
    """HDF5 attributes as plain Python values (the inverse of what the writer stores)."""
    out = {}
    for k, v in h5attrs.items():
        if isinstance(v, np.ndarray) and v.shape == ():
            v = v[()]
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, bytes):
            v = v.decode("utf-8")
        out[k] = v
    return out


__all__ = ["SCHEMA", "INDEX_SCHEMA_VERSION", "COLUMNAR_SCHEMA_VERSION", "GROUPED_SCHEMA_VERSIONS",
           "SCHEMA_VERSIONS", "is_columnar", "Columns",
           "INDEX_SCHEMA", "INDEX_NAME", "INDEX_LOCK_NAME", "PARTIAL_SUFFIX", "SHARD_RE",
           "N_MMM", "N_FEET", "N_SMPL_BODY", "HUMANML3D", "HUMANML3D_ATTRS", "REQUIRED_ATTRS",
           "INDEX_FIELDS", "SPLIT_NAMES", "ShardName", "parse_shard_name", "shard_files",
           "FootTables", "ShardRecord", "required_attrs", "check_record", "plain_value",
           "config_json", "package_version", "open_shard_file", "read_attrs"]
