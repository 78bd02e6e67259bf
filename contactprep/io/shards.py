"""HDF5 shards: the labelled, self-contained training data ``contactprep label`` writes.

This module writes shard files and is the one import for everything else about them; the
format lives in small modules beside it, each with one job:

- ``io.shard_schema``: the folder and file layout (read its docstring first), the names,
  :class:`ShardRecord` and its validation;
- ``io.shard_codec``: compressing a record's arrays into the chunks HDF5's shuffle + deflate
  filters decode (done in ``label``'s workers);
- ``io.shard_index``: ``index.json`` (:class:`ShardIndex`) and keeping it true to the files;
- ``io.shard_reader``: ``open_shards(dir)``, a lazy read-only ``Mapping[id, ShardRecord]``;
- ``io.locks``: the ``flock`` file locks that keep writers apart.

Write with ``write_shard(dir / "shard-00000.h5", records, config)`` (the file and its
``index.json`` entry) or ``write_shard_file`` (the file only; ``label`` updates the index
itself); read with ``open_shards(dir)``.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import h5py
import numpy as np

from contactprep.io import InputError, atomic_output  # InputError: for callers of this front
from contactprep.io.locks import FileLock, LockHeld, lock_is_held, read_lock_holder
from contactprep.io.shard_codec import (CHUNK_FRAMES, GZIP_LEVEL, HDF5_FILTERS, EncodedRecord,
                                        encode_record)
from contactprep.io.shard_index import (ShardIndex, check_config, config_differences,
                                        empty_index, file_digest, index_facts, read_index,
                                        reconcile, scan_shard, update_index_entries, write_index)
from contactprep.io.shard_reader import ShardSet, open_shards
from contactprep.io.shard_schema import (HUMANML3D_SCHEMA_VERSION, INDEX_LOCK_NAME, INDEX_NAME,
                                         PARTIAL_SUFFIX, REQUIRED_ATTRS, SCHEMA, SCHEMA_VERSION,
                                         SHARD_RE, FootTables, ShardName, ShardRecord,
                                         check_record, config_json, package_version,
                                         parse_shard_name, shard_files)

_STR = h5py.string_dtype("utf-8")


def write_shard_file(path, records: Iterable, config: Mapping, *,
                     feet: FootTables | None = None) -> dict:
    """Write one shard file atomically (``path.partial`` then rename). No index update.

    ``records``: ShardRecord-like objects or EncodedRecords; written in id order. ``feet``:
    the foot channels' names and joint indices, stored as file attributes (omitted when
    None). Returns the shard's entry ``{"size", "sha256", "n_records", "n_frames", "records":
    {id: {...}}}``.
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
    cfg = config_json(config)
    datasets = sorted({r.attrs["dataset"] for r in encoded if "dataset" in r.attrs})
    # The fixed name NAME.partial (not a fresh one) lets label find a killed writer's leftover.
    with atomic_output(path, temporary=path.with_name(path.name + PARTIAL_SUFFIX),
                       fsync=True) as tmp:
        with h5py.File(tmp, "w") as f:
            _write_header(f, cfg, len(encoded), datasets, feet)
            for rec in encoded:
                _write_group(f, rec)
        size, digest = file_digest(tmp)
    return {"size": size, "sha256": digest, "n_records": len(encoded),
            "n_frames": int(sum(r.n_frames for r in encoded)),
            "records": {r.id: index_facts(r.attrs) for r in encoded}}


def _write_header(f: h5py.File, cfg: str, n_records: int, datasets: list,
                  feet: FootTables | None) -> None:
    """The file attributes, in the order that makes the file's bytes (see shard_schema)."""
    f.attrs["schema"] = SCHEMA
    f.attrs["schema_version"] = np.int64(HUMANML3D_SCHEMA_VERSION if datasets else SCHEMA_VERSION)
    f.attrs["contactprep_version"] = package_version()
    if feet is not None:
        f.attrs["foot_joints"] = np.array(feet.joints, dtype=_STR)
        f.attrs["foot_mmm_indices"] = np.array(feet.mmm_indices, dtype=np.int64)
    f.attrs.create("config", cfg, dtype=_STR)
    f.attrs["n_records"] = np.int64(n_records)
    if datasets:
        f.attrs["datasets"] = np.array(datasets, dtype=_STR)
        if feet is not None:
            f.attrs["foot_smpl_indices"] = np.array(feet.smpl_indices, dtype=np.int64)


def _write_group(f: h5py.File, rec: EncodedRecord) -> None:
    """One record's group: its pre-compressed chunks copied in, its texts and attributes."""
    g = f.create_group(rec.id)
    for name, enc in rec.arrays.items():
        d = _chunked_dataset(g, name, tuple(enc.shape), np.dtype(enc.dtype), tuple(enc.chunk))
        zeros = (0,) * (len(enc.shape) - 1)
        for start, data in enc.chunks:
            d.write_direct_chunk((start,) + zeros, data, filter_mask=0)
    _texts_dataset(g, rec.texts)
    for k in sorted(rec.attrs):
        _write_attr(g, k, rec.attrs[k])


_DCPL: dict = {}  # (chunk shape, dtype), or "texts" -> (creation property list, HDF5 type)


def _chunked_dataset(g: h5py.Group, name: str, shape: tuple, dtype: np.dtype, chunk: tuple):
    """The low-level id of a new dataset, as ``g.create_dataset(name, shape, dtype,
    chunks=chunk, **HDF5_FILTERS, track_times=False)`` makes it (the same HDF5 calls, the
    same file bytes), its property list built once per chunk shape and dtype instead of per
    dataset (h5py's per-call work was ~0.2 ms a dataset, four per record)."""
    key = (chunk, dtype.str)
    made = _DCPL.get(key)
    if made is None:
        from h5py._hl.filters import fill_dcpl  # what create_dataset calls

        dcpl = fill_dcpl(h5py.h5p.create(h5py.h5p.DATASET_CREATE), shape, dtype, chunk,
                         HDF5_FILTERS["compression"], HDF5_FILTERS["compression_opts"],
                         HDF5_FILTERS["shuffle"], None, None, None, None)
        dcpl.set_obj_track_times(False)
        dcpl.set_attr_creation_order(0)  # h5py's default track_order=False
        made = _DCPL[key] = (dcpl, h5py.h5t.py_create(dtype, logical=True))
    dcpl, tid = made
    return h5py.h5d.create(g.id, name.encode("utf-8"), tid, h5py.h5s.create_simple(shape), dcpl=dcpl)


def _texts_dataset(g: h5py.Group, texts: list) -> None:
    """The ``texts`` dataset, as ``g.create_dataset("texts", data=texts, dtype=_STR,
    track_times=False)`` makes it (the same HDF5 calls and file bytes) without h5py's
    ~0.2 ms of per-call Python work."""
    made = _DCPL.get("texts")
    if made is None:
        from h5py._hl.filters import fill_dcpl

        dcpl = fill_dcpl(h5py.h5p.create(h5py.h5p.DATASET_CREATE), (1,), _STR, None, None,
                         None, None, None, None, None, None)
        dcpl.set_obj_track_times(False)
        dcpl.set_attr_creation_order(0)
        made = _DCPL["texts"] = (dcpl, h5py.h5t.py_create(_STR, logical=True))
    dcpl, tid = made
    data = np.array(texts, dtype=_STR).reshape(len(texts))
    d = h5py.h5d.create(g.id, b"texts", tid, h5py.h5s.create_simple(data.shape), dcpl=dcpl)
    d.write(h5py.h5s.ALL, h5py.h5s.ALL, data)


# Attribute value kinds -> (numpy type, logical HDF5 type, in-memory HDF5 type).
_ATTR_KINDS = {kind: (np_type, h5py.h5t.py_create(np.dtype(dt), logical=True),
                      h5py.h5t.py_create(np.dtype(dt)))
               for kind, np_type, dt in ((bool, np.bool_, np.bool_), (int, np.int64, np.int64),
                                         (float, np.float64, np.float64))}
_ATTR_KINDS[str] = (None, h5py.h5t.py_create(_STR, logical=True), h5py.h5t.py_create(_STR))
_SCALAR = h5py.h5s.create(h5py.h5s.SCALAR)


def _write_attr(g: h5py.Group, name: str, value) -> None:
    """A scalar attribute of a new group (bool, int and float as numpy's bool_, int64 and
    float64, anything else as a UTF-8 string): the very HDF5 calls ``g.attrs.create`` makes
    (same file bytes), minus its per-call Python work (type building, existence check),
    which was ~0.1 ms an attribute: most of the parent's writing time."""
    kind = _ATTR_KINDS.get(type(value))
    if kind is None:  # a subclass (numpy scalars): the first kind it is an instance of
        kind = next((_ATTR_KINDS[t] for t in (bool, int, float) if isinstance(value, t)),
                    _ATTR_KINDS[str])
    np_type, ftype, mtype = kind
    arr = np.array(value, dtype=_STR) if np_type is None else np.array(value, dtype=np_type)
    attr = h5py.h5a.create(g.id, name.encode("utf-8"), ftype, _SCALAR)
    try:
        attr.write(arr, mtype=mtype)
    finally:
        attr.close()


def write_shard(path, records: Iterable, config: Mapping, *, update_index: bool = True,
                feet: FootTables | None = None) -> dict:
    """Write one shard (atomically) and add it to ``index.json`` beside it.

    The small API tests and notebooks use: ``write_shard(dir / "shard-00000.h5", records,
    config)`` then ``open_shards(dir)``. Refuses (ValueError) a config different from the
    folder's, or an id already stored in another shard. ``feet``: as ``write_shard_file``.
    Returns the shard's index entry.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    records = [encode_record(r) for r in records]
    if not update_index:
        return write_shard_file(path, records, config, feet=feet)
    with FileLock(path.parent / INDEX_LOCK_NAME, wait=120.0):
        index = ShardIndex.load(path.parent, missing_ok=True)
        check_config(index, config, path.parent)
        clash = sorted(r.id for r in records if index.shard_of.get(r.id, path.name) != path.name)
        if clash:
            raise ValueError(f"ids already stored in another shard of {path.parent}: "
                             f"{clash[:5]}{' ...' if len(clash) > 5 else ''}")
        info = write_shard_file(path, records, config, feet=feet)
        update_index_entries(path.parent, config, {path.name: info}, _locked=True)
    return info


__all__ = ["ShardRecord", "ShardSet", "ShardIndex", "ShardName", "EncodedRecord", "FootTables",
           "open_shards", "write_shard", "write_shard_file", "encode_record", "check_record",
           "read_index", "write_index", "empty_index", "update_index_entries",
           "config_differences", "scan_shard", "reconcile", "shard_files", "parse_shard_name", "file_digest",
           "InputError", "FileLock", "LockHeld", "lock_is_held", "read_lock_holder", "SCHEMA",
           "SCHEMA_VERSION", "REQUIRED_ATTRS", "INDEX_NAME", "INDEX_LOCK_NAME",
           "PARTIAL_SUFFIX", "SHARD_RE", "CHUNK_FRAMES", "GZIP_LEVEL"]
