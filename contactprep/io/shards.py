"""HDF5 shards: the labelled, self-contained training data ``contactprep label`` writes.

This module writes shard files and is the one import for everything else about them; the
format lives in small modules beside it, each with one job:

- ``io.shard_schema``: the folder and file layout (read its docstring first), the names,
  :class:`ShardRecord` and its validation;
- ``io.shard_codec``: compressing a shard's arrays into the chunks HDF5's shuffle + deflate
  filters decode;
- ``io.shard_index``: ``index.json`` (:class:`ShardIndex`) and keeping it true to the files;
- ``io.shard_reader``: ``open_shards(dir)``, a lazy read-only ``Mapping[id, ShardRecord]``;
- ``io.locks``: the ``flock`` file locks that keep writers apart.

Write with ``write_shard(dir / "shard-00000.h5", records, config)`` (the file and its
``index.json`` entry) or ``write_shard_file`` (the file only; ``label`` updates the index
itself); read with ``open_shards(dir)``.
"""
from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import h5py
import numpy as np

from contactprep.io import InputError, atomic_output, commit_output  # InputError: for callers
from contactprep.io.locks import FileLock, LockHeld, lock_is_held, read_lock_holder
from contactprep.io.shard_codec import CHUNK_FRAMES, GZIP_LEVEL, HDF5_FILTERS, encode_array
from contactprep.io.shard_index import (ShardIndex, check_config, config_differences,
                                        empty_index, file_digest, index_facts, read_index,
                                        reconcile, scan_shard, update_index_entries, write_index)
from contactprep.io.shard_reader import ShardSet, open_shards
from contactprep.io.shard_schema import (COLUMNAR_SCHEMA_VERSION, INDEX_LOCK_NAME, INDEX_NAME,
                                         PARTIAL_SUFFIX, REQUIRED_ATTRS, SCHEMA, SCHEMA_VERSIONS,
                                         SHARD_RE, FootTables, ShardName, ShardRecord,
                                         check_record, config_json, package_version,
                                         parse_shard_name, shard_files)

_STR = h5py.string_dtype("utf-8")


def write_shard_file(path, records: Iterable, config: Mapping, *,
                     feet: FootTables | None = None, finish: bool = True) -> dict:
    """Write one shard file atomically (``path.partial``, flushed to disk, then renamed). No
    index update.

    ``records``: ShardRecord-like objects of one dataset (validated by ``check_record``),
    written in id order in the layout of ``io.shard_schema``. ``feet``: the foot channels'
    names and joint indices, stored as file attributes (omitted when None). Returns the
    shard's entry ``{"size", "sha256", "n_records", "n_frames", "records": {id: {...}}}``.
    ``finish=False``: the file is left at ``path.partial``, not yet flushed, and
    :func:`finish_shard_file` completes it (``label``: workers write, the parent finishes,
    so the workers never wait ~10 ms a shard on the disk).
    """
    path = Path(path)
    if not SHARD_RE.match(path.name):
        raise ValueError(f"shard name {path.name!r} must look like shard-00000.h5 or "
                         f"shard-p1of4-00000.h5")
    recs = sorted((check_record(r) for r in records), key=lambda r: r.id)
    ids = [r.id for r in recs]
    if len(set(ids)) != len(ids):
        raise ValueError(f"duplicate ids in one shard: {sorted({i for i in ids if ids.count(i) > 1})}")
    if not recs:
        raise ValueError("a shard needs at least one record")
    kinds = sorted({r.dataset for r in recs})
    if len(kinds) > 1:
        raise ValueError(f"a shard holds the records of one dataset, not of {' and '.join(kinds)}")
    cfg = config_json(config)
    datasets = sorted({r.attrs["dataset"] for r in recs if "dataset" in r.attrs})
    columns = shard_columns(recs)
    # The fixed name NAME.partial (not a fresh one) lets label find a killed writer's leftover.
    with atomic_output(path, temporary=_partial(path), fsync=True,
                       commit=finish) as tmp:
        with h5py.File(tmp, "w") as f:
            _write_header(f, cfg, len(recs), datasets, feet)
            for name, data in columns.items():
                _write_column(f, name, data)
        size, digest = file_digest(tmp)
    return {"size": size, "sha256": digest, "n_records": len(recs),
            "n_frames": int(columns["offsets"][-1]),
            "records": {r.id: index_facts(r.attrs) for r in recs}}


def shard_columns(recs: list) -> dict:
    """The datasets of a version-3 file from its checked records (in id order): name ->
    numpy array (the ids, texts and attrs as lists of strings), in the order written."""
    joints = "joints" if recs[0].mmm_joints is None else "mmm_joints"
    offsets = np.zeros(len(recs) + 1, dtype=np.int64)
    np.cumsum([r.n_frames for r in recs], out=offsets[1:])
    return {
        "ids": [r.id for r in recs],
        "offsets": offsets,
        joints: np.concatenate([getattr(r, joints) for r in recs]),
        "contacts": np.concatenate([r.contacts for r in recs]),
        "foot_heights": np.concatenate([r.foot_heights for r in recs]),
        "texts": [json.dumps(r.texts, ensure_ascii=False) for r in recs],
        "attrs": [_attrs_json(r) for r in recs],
    }


def _attrs_json(rec) -> str:
    """A record's attributes as standard JSON (sorted keys: the same attributes give the same
    bytes whatever order they came in); ValueError naming the id for NaN or infinity, which
    JSON cannot hold."""
    try:
        return json.dumps(rec.attrs, ensure_ascii=False, sort_keys=True, allow_nan=False)
    except ValueError:
        bad = sorted(k for k, v in rec.attrs.items()
                     if isinstance(v, float) and not math.isfinite(v))
        raise ValueError(f"{rec.id}: attrs {bad} are not finite numbers; a shard stores "
                         f"attributes as JSON, which has no NaN or infinity") from None


def _partial(path: Path) -> Path:
    return path.with_name(path.name + PARTIAL_SUFFIX)


def finish_shard_file(path) -> None:
    """Complete a shard written by ``write_shard_file(..., finish=False)``: flush
    ``path.partial`` to disk, rename it to ``path``, flush the folder. Until then the file
    is a leftover that ``label`` removes (a complete-looking shard always survives a power
    loss)."""
    path = Path(path)
    commit_output(_partial(path), path, fsync=True)


def _write_header(f: h5py.File, cfg: str, n_records: int, datasets: list,
                  feet: FootTables | None) -> None:
    """The file attributes, in the order that makes the file's bytes (see shard_schema)."""
    f.attrs["schema"] = SCHEMA
    f.attrs["schema_version"] = np.int64(COLUMNAR_SCHEMA_VERSION)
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


def _write_column(f: h5py.File, name: str, data) -> None:
    """One dataset of the file. The (F, ...) arrays go in as the chunks ``encode_array``
    compressed (what HDF5's shuffle + deflate filters, which they are declared with, decode);
    the short per-record columns are stored plain."""
    if isinstance(data, list):  # ids, texts, attrs
        f.create_dataset(name, data=np.array(data, dtype=_STR).reshape(len(data)), dtype=_STR,
                         track_times=False)
    elif name == "offsets":
        f.create_dataset(name, data=data, track_times=False)
    else:
        enc = encode_array(data)
        d = f.create_dataset(name, shape=enc.shape, dtype=enc.dtype, chunks=enc.chunk,
                             **HDF5_FILTERS, track_times=False)
        zeros = (0,) * (len(enc.shape) - 1)
        for start, chunk in enc.chunks:
            d.id.write_direct_chunk((start,) + zeros, chunk, filter_mask=0)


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
    records = [check_record(r) for r in records]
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


__all__ = ["ShardRecord", "ShardSet", "ShardIndex", "ShardName", "FootTables",
           "open_shards", "write_shard", "write_shard_file", "finish_shard_file", "shard_columns",
           "check_record",
           "read_index", "write_index", "empty_index", "update_index_entries",
           "config_differences", "scan_shard", "reconcile", "shard_files", "parse_shard_name", "file_digest",
           "InputError", "FileLock", "LockHeld", "lock_is_held", "read_lock_holder", "SCHEMA",
           "SCHEMA_VERSIONS", "REQUIRED_ATTRS", "INDEX_NAME", "INDEX_LOCK_NAME",
           "PARTIAL_SUFFIX", "SHARD_RE", "CHUNK_FRAMES", "GZIP_LEVEL", "COLUMNAR_SCHEMA_VERSION"]
