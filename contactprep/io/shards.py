"""HDF5 shards: the labelled, self-contained training data ``contactprep label`` writes.

A shard folder holds ``shard-NNNNN.h5`` files (``shard-pKofN-NNNNN.h5`` for ``--part K/N``),
``index.json`` (id -> shard, plus what ``split()`` and the trainer need without opening a
shard) and ``report.jsonl`` (written by ``contactprep.label``).

Shard layout (schema ``contactprep-shards`` version 1)::

    /                          file attributes
        schema               "contactprep-shards"
        schema_version       1
        contactprep_version  e.g. "0.1.0"
        foot_joints          ["LMrot", "RMrot", "LF", "RF"]   (column order of the 4 channels)
        foot_mmm_indices     [14, 19, 15, 20]                  (those joints in mmm_joints)
        config               JSON string: the labelling configuration (preset, every
                             threshold, heel source, timeline rule)
        n_records            number of id groups in the file
    /<id>/                     one group per KIT-ML id, e.g. "/00017"
        mmm_joints    (T, 21, 3) float32  KIT-ML joints as read: MMM millimetres, y up, 100 Hz
        contacts      (T, 4) uint8        0/1 per foot channel, on the KIT-ML frame timeline
        foot_heights  (T, 4) float32      metres above the detected floor, same timeline
        texts         (n,) UTF-8 strings  the descriptions
        attributes    amass_path, amass_fps, amass_frames, n_frames (= T), floor_height,
                      discard, split ('train'|'val'|'test'|'-'), gtest, status
                      ('matched'|'matched_resampled'), plus any extra str/int/float/bool

The three arrays are chunked along time and gzip-compressed (HDF5 deflate filter) with byte
shuffling; standard filters, so any HDF5 reader (h5py, h5dump, MATLAB) reads them. Files are
deterministic: no timestamps, records in id order, so the same inputs give identical bytes.
Every file is written under ``NAME.partial`` and renamed when complete; ``index.json`` is
replaced atomically and records each shard's size and SHA-256, so a truncated or altered
shard is reported (InputError naming the file) instead of being read as data.

Schema version 2 is version 1 plus HumanML3D records (written by ``label`` from a
``match --dataset humanml3d`` table; a file holding only KIT-ML records stays version 1, byte
for byte). Such a record's group is named after HumanML3D's motion (``/000000``, its mirror
``/M000000``) and holds, instead of ``mmm_joints``::

        joints        (T, 22, 3) float32  SMPL body joints as HumanML3D's joints/<name>.npy
                                          holds them: metres, y up, x negated, 20 fps
        attributes    dataset ("humanml3d"), mirrored, source_path, start_frame, end_frame,
                      trim_frames, step, fps (20), body_model, plus the version-1 ones

``contacts`` and ``foot_heights`` are on that 20 fps timeline (FOOT_JOINTS order; in a
mirror, left and right exchanged); ``texts`` is empty. The file attributes add
``datasets`` (["humanml3d"]) and ``foot_smpl_indices`` [7, 8, 10, 11].

Read with ``open_shards(dir)``: a lazy read-only ``Mapping[id, ShardRecord]``.
"""
from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import re
import socket
import time
import zlib
from collections import OrderedDict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from contactprep.io import InputError

SCHEMA = "contactprep-shards"
SCHEMA_VERSION = 1             # KIT-ML records only (and the index.json format)
HUMANML3D_SCHEMA_VERSION = 2   # files holding HumanML3D records
SCHEMA_VERSIONS = (SCHEMA_VERSION, HUMANML3D_SCHEMA_VERSION)
INDEX_SCHEMA = "contactprep-shards-index"
INDEX_NAME = "index.json"
INDEX_LOCK_NAME = "index.lock"
PARTIAL_SUFFIX = ".partial"
# shard-00012.h5 or shard-p2of8-00012.h5 (K of N is part of the name so job arrays never collide)
SHARD_RE = re.compile(r"^shard-(?:p(?P<k>[1-9]\d*)of(?P<n>[1-9]\d*)-)?(?P<num>\d{5,})\.h5$")

# Repeated here (io/ imports nothing of ours but InputError); equal to contactprep.skeletons.
FOOT_JOINTS = ("LMrot", "RMrot", "LF", "RF")
FOOT_MMM_INDICES = (14, 19, 15, 20)
N_MMM = 21
N_FEET = 4
N_SMPL_BODY = 22
FOOT_SMPL_INDICES = (7, 8, 10, 11)  # SMPL ankles and toes, FOOT_JOINTS order (heel = ankle)
HUMANML3D = "humanml3d"
HUMANML3D_ATTRS = ("dataset", "mirrored", "source_path", "start_frame", "end_frame",
                   "trim_frames", "step", "fps", "body_model")

REQUIRED_ATTRS = ("amass_path", "amass_fps", "amass_frames", "n_frames", "floor_height",
                  "discard", "split", "gtest", "status")
# Per-id facts copied into index.json so split()/info() need no shard opened.
INDEX_FIELDS = ("split", "gtest", "n_frames", "discard", "status")
SPLIT_NAMES = ("train", "val", "test", "gtest")

CHUNK_FRAMES = 2048      # frames per chunk: 2048 x 252 B = 516 kB for mmm_joints
GZIP_LEVEL = 1           # deflate level (floats: plane by plane, see _deflate_planes)
MAX_OPEN_FILES = 32      # cached read handles of a ShardSet


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("contactprep")
    except Exception:  # not installed (running from a source tree)
        return "unknown"


# --------------------------------------------------------------------------- records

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
    texts = list(rec.texts)
    if not all(isinstance(s, str) for s in texts):
        raise ValueError(f"{rid}: texts must be strings")
    attrs = dict(rec.attrs)
    missing = [k for k in REQUIRED_ATTRS + (HUMANML3D_ATTRS if humanml3d else ())
               if k not in attrs]
    if missing:
        raise ValueError(f"{rid}: attrs lack {missing}")
    for k, v in attrs.items():
        attrs[k] = _plain(v, f"{rid}: attr {k!r}")
    if attrs["n_frames"] != t:
        raise ValueError(f"{rid}: attrs n_frames={attrs['n_frames']} but the arrays have {t} frames")
    if humanml3d:
        return ShardRecord(rid, None, contacts, heights, texts, attrs, joints=joints)
    return ShardRecord(rid, joints, contacts, heights, texts, attrs)


def _plain(v, what):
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


# ----------------------------------------------------------------- encoding (compression)

@dataclass
class _EncodedArray:
    shape: tuple
    dtype: str
    chunk: tuple
    chunks: list  # [(time offset, compressed bytes)]


@dataclass
class EncodedRecord:
    """A record with its arrays already shuffled and compressed into HDF5 chunks.

    Compression is the costly part of writing; ``label`` workers call ``encode_record`` so the
    single writing process only copies bytes (``write_shard`` accepts both kinds).
    """

    id: str
    arrays: dict
    texts: list
    attrs: dict

    @property
    def n_frames(self) -> int:
        return int(self.attrs["n_frames"])


def _encode_array(arr: np.ndarray) -> _EncodedArray:
    # Exactly what HDF5's shuffle + deflate filters produce, so h5py reads it back natively:
    # each chunk is padded to full size, byte-shuffled, then zlib-compressed.
    t = arr.shape[0]
    cf = min(t, CHUNK_FRAMES)
    chunk = (cf,) + arr.shape[1:]
    size = arr.dtype.itemsize
    out = []
    for start in range(0, t, cf):
        block = arr[start:start + cf]
        if block.shape[0] < cf:
            pad = np.zeros(chunk, dtype=arr.dtype)
            pad[: block.shape[0]] = block
            block = pad
        raw = np.ascontiguousarray(block).view(np.uint8).reshape(-1, size).T.tobytes()
        if arr.dtype.kind == "f":
            out.append((start, _deflate_planes(raw, size)))
        else:  # 0/1 contacts: long runs, where LZ77 is what compresses (HDF5's own settings)
            z = zlib.compressobj(GZIP_LEVEL, zlib.DEFLATED, 15, 8, zlib.Z_DEFAULT_STRATEGY)
            out.append((start, z.compress(raw) + z.flush()))
    return _EncodedArray(tuple(arr.shape), arr.dtype.str, chunk, out)


PLANE_MAX_BITS = 6.4     # code a float byte plane only when it should shrink by >= 20%
_ZLIB_HEADER = b"\x78\x01"  # deflate, 32 KiB window, "fastest" flag: (0x7801 % 31 == 0)


def _plane_bits(plane: np.ndarray) -> float:
    """Shannon entropy (bits per byte) of a byte plane, from every 16th byte of long ones."""
    sample = plane[::16] if plane.size >= 1 << 16 else plane
    counts = np.bincount(sample, minlength=256)
    p = counts[counts > 0] / sample.size
    return float(-(p * np.log2(p)).sum())


def _deflate_planes(raw: bytes, size: int) -> bytes:
    """One zlib stream of a shuffled float chunk, byte plane by byte plane.

    After shuffling, a chunk is ``size`` planes (byte k of every value). The sign/exponent
    plane of coordinates is very repetitive; the low mantissa planes of real data are close
    to random, and entropy-coding them costs ~0.6 us per frame each for nothing. So each
    plane is coded on its own: run-length + Huffman (``Z_RLE``, faster and smaller than
    Huffman-only on these planes) when its estimated entropy is <= PLANE_MAX_BITS, stored
    otherwise. The raw-deflate pieces are joined with sync flushes (byte-aligned, no
    back-references between them) under one zlib header and Adler-32: a standard zlib
    stream, so HDF5's deflate filter decodes it. Deterministic: the choice depends on the
    data only.
    """
    n = len(raw) // size
    planes = np.frombuffer(raw, dtype=np.uint8).reshape(size, n)
    view = memoryview(raw)
    parts = [_ZLIB_HEADER]
    for k in range(size):
        if _plane_bits(planes[k]) <= PLANE_MAX_BITS:
            z = zlib.compressobj(GZIP_LEVEL, zlib.DEFLATED, -15, 8, zlib.Z_RLE)
        else:
            z = zlib.compressobj(0, zlib.DEFLATED, -15)
        parts.append(z.compress(view[k * n:(k + 1) * n]))
        parts.append(z.flush(zlib.Z_FINISH if k == size - 1 else zlib.Z_SYNC_FLUSH))
    parts.append(zlib.adler32(raw).to_bytes(4, "big"))
    return b"".join(parts)


def encode_record(rec) -> EncodedRecord:
    """Validate (``check_record``) and compress one record. Deterministic bytes."""
    if isinstance(rec, EncodedRecord):
        return rec
    r = check_record(rec)
    joints = ("mmm_joints", r.mmm_joints) if r.mmm_joints is not None else ("joints", r.joints)
    arrays = {joints[0]: _encode_array(joints[1]), "contacts": _encode_array(r.contacts),
              "foot_heights": _encode_array(r.foot_heights)}
    return EncodedRecord(r.id, arrays, r.texts, r.attrs)


# ------------------------------------------------------------------------------ writing

def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _file_digest(path: Path) -> tuple[int, str]:
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while True:
            block = fh.read(1 << 20)
            if not block:
                break
            size += len(block)
            h.update(block)
    return size, h.hexdigest()


def _config_json(config: Mapping) -> str:
    try:
        return json.dumps(dict(config), sort_keys=True, ensure_ascii=False, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"config must be a JSON-serialisable dict ({err})") from err


def _write_group(f: h5py.File, rec: EncodedRecord) -> None:
    g = f.create_group(rec.id)
    for name, enc in rec.arrays.items():
        d = g.create_dataset(name, shape=enc.shape, dtype=np.dtype(enc.dtype), chunks=enc.chunk,
                             compression="gzip", compression_opts=GZIP_LEVEL, shuffle=True,
                             track_times=False)
        zeros = (0,) * (len(enc.shape) - 1)
        for start, data in enc.chunks:
            d.id.write_direct_chunk((start,) + zeros, data, filter_mask=0)
    g.create_dataset("texts", data=np.array(rec.texts, dtype=object).reshape(len(rec.texts)),
                     dtype=h5py.string_dtype("utf-8"), track_times=False)
    for k in sorted(rec.attrs):
        v = rec.attrs[k]
        if isinstance(v, bool):
            _write_attr(g, k, np.bool_(v))
        elif isinstance(v, int):
            _write_attr(g, k, np.int64(v))
        elif isinstance(v, float):
            _write_attr(g, k, np.float64(v))
        else:
            _write_attr(g, k, np.array(v, dtype=h5py.string_dtype("utf-8")))


_ATTR_TYPES: dict = {}  # numpy dtype -> (logical HDF5 type, in-memory HDF5 type)


def _write_attr(g: h5py.Group, name: str, value: np.ndarray) -> None:
    """A scalar attribute of a new group: the very HDF5 calls ``g.attrs.create`` makes (same
    file bytes), minus its per-call Python work (type building, existence check), which was
    ~0.1 ms an attribute: most of the parent's writing time."""
    dt = value.dtype
    key = (dt.str, repr(dt.metadata))  # vlen str and plain object differ only in metadata
    types = _ATTR_TYPES.get(key)
    if types is None:
        types = _ATTR_TYPES[key] = (h5py.h5t.py_create(dt, logical=True), h5py.h5t.py_create(dt))
    attr = h5py.h5a.create(g.id, name.encode("utf-8"), types[0], h5py.h5s.create_simple(()))
    try:
        attr.write(np.asarray(value), mtype=types[1])
    finally:
        attr.close()


def _index_entry(rec) -> dict:
    entry = {k: rec.attrs[k] for k in INDEX_FIELDS}
    if "dataset" in rec.attrs:  # HumanML3D records (KIT-ML entries stay as they were)
        entry["dataset"] = rec.attrs["dataset"]
    return entry


def write_shard_file(path, records: Iterable, config: Mapping) -> dict:
    """Write one shard file atomically (``path.partial`` then rename). No index update.

    ``records``: ShardRecord-like objects or EncodedRecords; written in id order. Returns the
    shard's index entry ``{"size", "sha256", "n_records", "n_frames", "records": {id: {...}}}``.
    """
    path = Path(path)
    if not SHARD_RE.match(path.name):
        raise ValueError(f"shard name {path.name!r} must look like shard-00000.h5 or "
                         f"shard-p1of4-00000.h5")
    encoded = sorted((encode_record(r) for r in records), key=lambda r: r.id)
    ids = [r.id for r in encoded]
    if len(set(ids)) != len(ids):
        raise ValueError(f"duplicate ids in one shard: {sorted({i for i in ids if ids.count(i) > 1})}")
    if not encoded:
        raise ValueError("a shard needs at least one record")
    cfg = _config_json(config)
    datasets = sorted({r.attrs["dataset"] for r in encoded if "dataset" in r.attrs})
    tmp = path.with_name(path.name + PARTIAL_SUFFIX)
    tmp.unlink(missing_ok=True)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = SCHEMA
            f.attrs["schema_version"] = np.int64(HUMANML3D_SCHEMA_VERSION if datasets
                                                 else SCHEMA_VERSION)
            f.attrs["contactprep_version"] = _version()
            f.attrs["foot_joints"] = np.array(FOOT_JOINTS, dtype=h5py.string_dtype("utf-8"))
            f.attrs["foot_mmm_indices"] = np.array(FOOT_MMM_INDICES, dtype=np.int64)
            f.attrs.create("config", cfg, dtype=h5py.string_dtype("utf-8"))
            f.attrs["n_records"] = np.int64(len(encoded))
            if datasets:
                f.attrs["datasets"] = np.array(datasets, dtype=h5py.string_dtype("utf-8"))
                f.attrs["foot_smpl_indices"] = np.array(FOOT_SMPL_INDICES, dtype=np.int64)
            for rec in encoded:
                _write_group(f, rec)
        with open(tmp, "rb+") as fh:  # data on disk before the name says "complete"
            os.fsync(fh.fileno())
        size, digest = _file_digest(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return {"size": size, "sha256": digest, "n_records": len(encoded),
            "n_frames": int(sum(r.n_frames for r in encoded)),
            "records": {r.id: _index_entry(r) for r in encoded}}


def write_shard(path, records: Iterable, config: Mapping, *, update_index: bool = True) -> dict:
    """Write one shard (atomically) and add it to ``index.json`` beside it.

    The small API tests and notebooks use: ``write_shard(dir / "shard-00000.h5", records,
    config)`` then ``open_shards(dir)``. Refuses (ValueError) a config different from the
    folder's, or an id already stored in another shard. Returns the shard's index entry.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    records = [encode_record(r) for r in records]
    if update_index:
        with FileLock(path.parent / INDEX_LOCK_NAME, wait=120.0):
            index = read_index(path.parent, missing_ok=True)
            _check_index_config(index, config, path.parent)
            others = {i: s for i, s in index["index"].items() if s != path.name}
            clash = sorted(r.id for r in records if r.id in others)
            if clash:
                raise ValueError(f"ids already stored in another shard of {path.parent}: "
                                 f"{clash[:5]}{' ...' if len(clash) > 5 else ''}")
            info = write_shard_file(path, records, config)
            update_index_entries(path.parent, config, {path.name: info}, _locked=True)
        return info
    return write_shard_file(path, records, config)


# -------------------------------------------------------------------------------- index

def empty_index(config=None) -> dict:
    return {"schema": INDEX_SCHEMA, "schema_version": SCHEMA_VERSION,
            "contactprep_version": _version(), "config": config, "shards": {}, "index": {},
            "records": {}}


def read_index(shard_dir, *, missing_ok: bool = False) -> dict:
    """Parse ``index.json``. Missing: an empty index when ``missing_ok``, else InputError."""
    path = Path(shard_dir) / INDEX_NAME
    try:
        text = path.read_text("utf-8")
    except FileNotFoundError:
        if missing_ok:
            return empty_index()
        raise InputError(path, "no index.json (not a shard folder, or labelling never finished "
                               "a shard)") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read ({err})") from err
    try:
        index = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(path, f"invalid JSON ({err.msg}); rerun `contactprep label` on this "
                               f"folder to rebuild it") from err
    if not isinstance(index, dict) or index.get("schema") != INDEX_SCHEMA:
        raise InputError(path, f"not a {INDEX_SCHEMA} file")
    if index.get("schema_version") != SCHEMA_VERSION:
        raise InputError(path, f"index schema version {index.get('schema_version')!r}; this "
                               f"contactprep reads version {SCHEMA_VERSION}")
    for key in ("shards", "index", "records"):
        if not isinstance(index.get(key), dict):
            raise InputError(path, f"malformed index: {key!r} is not an object")
    return index


def _write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            json.dump(obj, fh, ensure_ascii=False, sort_keys=True, indent=1)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def config_differences(a: Mapping, b: Mapping) -> list[str]:
    """Human-readable differences between two configurations (``key: a -> b``)."""
    keys = sorted(set(a) | set(b))
    return [f"{k}: {a.get(k, '<absent>')!r} -> {b.get(k, '<absent>')!r}"
            for k in keys if a.get(k) != b.get(k)]


def _check_index_config(index: dict, config: Mapping, shard_dir) -> None:
    old = index.get("config")
    if old is not None and index["shards"] and json.loads(_config_json(config)) != old:
        diff = "; ".join(config_differences(old, json.loads(_config_json(config))))
        raise ValueError(f"{shard_dir} holds shards labelled with another configuration "
                         f"({diff}); use another folder or start over (--overwrite)")


def write_index(shard_dir, config: Mapping, shards: Mapping) -> dict:
    """Replace ``index.json`` with the given shards (name -> entry as write_shard_file returns)."""
    index = empty_index(json.loads(_config_json(config)))
    for name in sorted(shards):
        info = shards[name]
        index["shards"][name] = {k: info[k] for k in ("size", "sha256", "n_records", "n_frames")}
        for rid, entry in info["records"].items():
            if rid in index["index"]:  # an id in two shards: keep the first name, say so
                continue
            index["index"][rid] = name
            index["records"][rid] = entry
    _write_json_atomic(Path(shard_dir) / INDEX_NAME, index)
    return index


def update_index_entries(shard_dir, config: Mapping, shards: Mapping, *, remove=(),
                         _locked: bool = False) -> dict:
    """Add/replace shard entries (and drop the shard names in ``remove``) in ``index.json``.

    Read-modify-write under ``index.lock``, so parts writing into one folder never lose each
    other's entries.
    """
    shard_dir = Path(shard_dir)
    if not _locked:
        with FileLock(shard_dir / INDEX_LOCK_NAME, wait=120.0):
            return _update_index(shard_dir, config, shards, remove)
    return _update_index(shard_dir, config, shards, remove)


def _update_index(shard_dir: Path, config: Mapping, shards: Mapping, remove) -> dict:
    try:
        index = read_index(shard_dir, missing_ok=True)
    except InputError:
        index = empty_index()  # a corrupt index is rebuilt from its entries' shards by label
    _check_index_config(index, config, shard_dir)
    merged = {}
    for name, entry in index["shards"].items():
        if name in remove or name in shards:
            continue
        merged[name] = dict(entry, records={i: index["records"][i] for i, s in
                                            index["index"].items() if s == name})
    merged.update(shards)
    return write_index(shard_dir, config, merged)


# ------------------------------------------------------------------------------ scanning

def shard_files(shard_dir) -> list[Path]:
    """Complete shard files of a folder (names matching SHARD_RE), sorted by name."""
    d = Path(shard_dir)
    return sorted(p for p in d.iterdir() if SHARD_RE.match(p.name) and p.is_file())


def _open_h5(path: Path) -> h5py.File:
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
            raise InputError(path, f"shard schema version {version!r}; this contactprep reads "
                                   f"versions {', '.join(map(str, SCHEMA_VERSIONS))}")
    except InputError:
        f.close()
        raise
    except Exception as err:  # attribute heap unreadable
        f.close()
        raise InputError(path, f"corrupt shard header ({err})") from err
    return f


def _attrs_dict(h5attrs) -> dict:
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


def scan_shard(path) -> dict:
    """Open one shard, check it thoroughly (schema, every group's attrs and datasets, every
    chunk decompressed) and return its index entry. InputError if anything is wrong."""
    path = Path(path)
    size, digest = _file_digest(path)
    f = _open_h5(path)
    try:
        config = json.loads(f.attrs["config"])
        n = int(f.attrs["n_records"])
        records, frames = {}, 0
        for rid in f:
            g = f[rid]
            attrs = _attrs_dict(g.attrs)
            humanml3d = attrs.get("dataset") == HUMANML3D
            missing = [k for k in REQUIRED_ATTRS + (HUMANML3D_ATTRS if humanml3d else ())
                       if k not in attrs]
            if missing:
                raise InputError(path, f"group {rid!r} lacks attributes {missing}")
            t = attrs["n_frames"]
            joints = ("joints", (t, N_SMPL_BODY, 3)) if humanml3d else ("mmm_joints", (t, N_MMM, 3))
            for name, shape in (joints, ("contacts", (t, N_FEET)), ("foot_heights", (t, N_FEET))):
                d = g[name]
                if d.shape != shape:
                    raise InputError(path, f"{rid}/{name} has shape {d.shape}, expected {shape}")
                d[()]  # decompress every chunk: zlib's checksum catches altered bytes
            g["texts"][()]
            records[rid] = {k: attrs[k] for k in INDEX_FIELDS}
            if "dataset" in attrs:
                records[rid]["dataset"] = attrs["dataset"]
            frames += t
        if len(records) != n:
            raise InputError(path, f"holds {len(records)} records, its header says {n}")
    except InputError:
        raise
    except Exception as err:
        raise InputError(path, f"corrupt shard ({type(err).__name__}: {err})") from err
    finally:
        f.close()
    return {"size": size, "sha256": digest, "n_records": n, "n_frames": frames,
            "records": records, "config": config}


# ------------------------------------------------------------------------------ reading

class ShardSet(Mapping):
    """Read-only lazy mapping id -> ShardRecord over a shard folder.

    Only ``index.json`` is read at open (plus a size check of each shard file); a shard is
    opened the first time one of its ids is read and its handle cached (at most
    MAX_OPEN_FILES). Picklable (handles are reopened in the new process), so DataLoader workers
    can share one. ``config``: the labelling configuration; ``ids``: sorted ids.
    """

    def __init__(self, shard_dir, index: dict):
        self.dir = Path(shard_dir)
        self.index = index
        self.config = index.get("config") or {}
        self.ids = sorted(index["index"])
        self._handles: OrderedDict = OrderedDict()
        self._pid = os.getpid()

    # Mapping protocol
    def __getitem__(self, rid) -> ShardRecord:
        name = self.index["index"].get(rid) if isinstance(rid, str) else None
        if name is None:
            raise KeyError(rid)
        path = self.dir / name
        f = self._handle(name)
        try:
            g = f[rid]
            texts = [t.decode("utf-8") if isinstance(t, bytes) else t for t in g["texts"][()]]
            if "joints" in g:  # a HumanML3D record (schema version 2)
                return ShardRecord(rid, None, g["contacts"][()], g["foot_heights"][()], texts,
                                   _attrs_dict(g.attrs), joints=g["joints"][()])
            return ShardRecord(rid, g["mmm_joints"][()], g["contacts"][()],
                               g["foot_heights"][()], texts, _attrs_dict(g.attrs))
        except KeyError as err:
            raise InputError(path, f"id {rid} is listed in index.json but not in the shard") from err
        except (OSError, RuntimeError, ValueError) as err:
            raise InputError(path, f"cannot read id {rid}: shard corrupt ({err}); rerun "
                                   f"`contactprep label` on its folder to rebuild it") from err

    def __iter__(self):
        return iter(self.ids)

    def __len__(self) -> int:
        return len(self.ids)

    def __contains__(self, rid) -> bool:
        return isinstance(rid, str) and rid in self.index["index"]

    # extras
    def info(self, rid: str) -> dict:
        """What index.json knows about an id (split, gtest, n_frames, discard, status, shard)."""
        return dict(self.index["records"][rid], shard=self.index["index"][rid])

    def split(self, name: str) -> list[str]:
        """Sorted ids of a split: 'train', 'val', 'test' or 'gtest' (gtest is a subset of test)."""
        if name not in SPLIT_NAMES:
            raise ValueError(f"unknown split {name!r}; expected one of {SPLIT_NAMES}")
        recs = self.index["records"]
        if name == "gtest":
            return [i for i in self.ids if recs[i].get("gtest")]
        return [i for i in self.ids if recs[i].get("split") == name]

    @property
    def n_frames(self) -> int:
        return int(sum(s["n_frames"] for s in self.index["shards"].values()))

    def _handle(self, name: str) -> h5py.File:
        if os.getpid() != self._pid:  # forked: HDF5 handles must not cross processes
            self._handles = OrderedDict()
            self._pid = os.getpid()
        f = self._handles.get(name)
        if f is not None:
            self._handles.move_to_end(name)
            return f
        f = _open_h5(self.dir / name)
        self._handles[name] = f
        while len(self._handles) > MAX_OPEN_FILES:
            _, old = self._handles.popitem(last=False)
            old.close()
        return f

    def close(self) -> None:
        for f in self._handles.values():
            try:
                f.close()
            except Exception:
                pass
        self._handles = OrderedDict()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __getstate__(self):
        return {"dir": self.dir, "index": self.index}

    def __setstate__(self, state):
        self.__init__(state["dir"], state["index"])

    def __repr__(self) -> str:
        return f"ShardSet({str(self.dir)!r}, {len(self)} motions, {len(self.index['shards'])} shards)"


def open_shards(shard_dir, dataset: str | None = None) -> ShardSet:
    """Open a shard folder for reading: a lazy ``Mapping[id, ShardRecord]``.

    Reads ``index.json`` and checks each listed shard exists with the recorded size (a
    truncated file is reported here, InputError naming it). Without an index.json (shards
    written by hand), the shards are scanned instead (slower; nothing is written).
    ``dataset`` ("kitml" or "humanml3d"): refuse a folder holding records of another one.
    """
    shards = _open_shards(shard_dir)
    if dataset is not None:
        other = sorted({r.get("dataset", "kitml") for r in shards.index["records"].values()}
                       - {dataset})
        if other:
            raise InputError(shards.dir, f"holds {' and '.join(other)} records; this needs "
                                         f"{dataset} shards")
    return shards


def _open_shards(shard_dir) -> ShardSet:
    d = Path(shard_dir)
    if not d.is_dir():
        raise InputError(d, "shard folder not found")
    if not (d / INDEX_NAME).exists():
        files = shard_files(d)
        if not files:
            raise InputError(d, "no index.json and no shard-*.h5 files: not a shard folder")
        shards, config = {}, None
        for p in files:
            info = scan_shard(p)
            config = config if config is not None else info["config"]
            shards[p.name] = info
        index = empty_index(config)
        for name, info in shards.items():
            index["shards"][name] = {k: info[k] for k in ("size", "sha256", "n_records", "n_frames")}
            for rid, entry in info["records"].items():
                index["index"].setdefault(rid, name)
                index["records"].setdefault(rid, entry)
        return ShardSet(d, index)
    index = read_index(d)
    for name, entry in index["shards"].items():
        if not SHARD_RE.match(name):
            raise InputError(d / INDEX_NAME, f"shard name {name!r} is not a shard file name")
        path = d / name
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            raise InputError(path, "shard file is missing (listed in index.json); rerun "
                                   "`contactprep label` on this folder to rebuild it") from None
        if size != entry.get("size"):
            raise InputError(path, f"shard is {size} bytes but index.json recorded "
                                   f"{entry.get('size')}: truncated or modified; rerun "
                                   f"`contactprep label` on this folder to rebuild it")
    return ShardSet(d, index)


# -------------------------------------------------------------------------------- locks

class LockHeld(RuntimeError):
    """Another live process holds a lock file. ``str()`` names the file and the holder."""

    def __init__(self, path, holder: dict | None):
        self.path = str(path)
        self.holder = holder or {}
        who = (f"process {self.holder.get('pid')} on {self.holder.get('host')} "
               f"(started {self.holder.get('started', '?')}: {self.holder.get('command', '?')})"
               if self.holder else "another process")
        super().__init__(f"{self.path} is held by {who}")


class FileLock:
    """An exclusive lock on a file, via ``flock``: released by the kernel when the holder dies,
    so a lock file left by a killed process is simply taken over. The file records who holds it
    (pid, host, start, command) for the refusal message.

    ``wait`` seconds to wait for a held lock (0: refuse at once, raising LockHeld).
    """

    def __init__(self, path, *, wait: float = 0.0, note: str = ""):
        self.path = Path(path)
        self.wait = wait
        self.note = note
        self._fd = None

    def acquire(self) -> "FileLock":
        deadline = time.monotonic() + self.wait
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise
                if time.monotonic() >= deadline:
                    raise LockHeld(self.path, read_lock_holder(self.path)) from None
                time.sleep(0.01)
                continue
            # The file may have been unlinked by its previous holder between our open and
            # flock: then we hold a lock nobody else sees. Retry on the current file.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            break
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "started": time.strftime("%Y-%m-%d %H:%M:%S"), "command": self.note}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            # Remove the file while still holding it (tidy folder); a process waiting on the
            # old inode notices the unlink in acquire() and retries on a fresh file.
            try:
                if os.stat(self.path).st_ino == os.fstat(self._fd).st_ino:
                    os.unlink(self.path)
            except FileNotFoundError:
                pass
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def lock_is_held(path) -> bool:
    """True when a live process holds ``path`` (probe: try a shared lock without waiting)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def read_lock_holder(path) -> dict | None:
    try:
        text = Path(path).read_text("utf-8").strip()
        return json.loads(text) if text else None
    except (OSError, ValueError):
        return None


__all__ = ["ShardRecord", "ShardSet", "EncodedRecord", "open_shards", "write_shard",
           "write_shard_file", "encode_record", "check_record", "read_index", "write_index",
           "update_index_entries", "scan_shard", "shard_files", "FileLock", "LockHeld",
           "SCHEMA", "SCHEMA_VERSION", "REQUIRED_ATTRS", "FOOT_JOINTS", "FOOT_MMM_INDICES"]
