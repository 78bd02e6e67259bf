"""Reading a shard folder: ``open_shards(dir)``, a lazy read-only ``Mapping[id, ShardRecord]``.

Only ``index.json`` is read at open (plus a size check of each shard file, so a truncated
one is reported at once); a shard is opened the first time one of its ids is read and its
handle cached, with its record table (version 3: ids, offsets, texts, attrs; a record is
then a slice of each array). Versions 1 and 2 (a group per record) are read too. Every
problem is an InputError naming the file and what to do about it.
"""
from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path

import h5py

from contactprep.io import InputError
from contactprep.io.shard_index import ShardIndex
from contactprep.io.shard_schema import (INDEX_NAME, SPLIT_NAMES, Columns, ShardRecord,
                                         is_columnar, open_shard_file, read_attrs)

MAX_OPEN_FILES = 32      # cached read handles of a ShardSet


def read_record(f: h5py.File, rid: str, columns: Columns | None = None) -> ShardRecord:
    """One id's record of an open shard as a ShardRecord (KeyError when it is not there).
    ``columns``: the file's record table when already read (version 3; read here if None)."""
    if is_columnar(f):
        return (columns or Columns(f)).record(f, rid)
    g = f[rid]  # versions 1 and 2: a group per record
    texts = [t.decode("utf-8") if isinstance(t, bytes) else t for t in g["texts"][()]]
    if "joints" in g:  # a HumanML3D record (schema version 2)
        return ShardRecord(rid, None, g["contacts"][()], g["foot_heights"][()], texts,
                           read_attrs(g.attrs), joints=g["joints"][()])
    return ShardRecord(rid, g["mmm_joints"][()], g["contacts"][()],
                       g["foot_heights"][()], texts, read_attrs(g.attrs))


class ShardSet(Mapping):
    """Read-only lazy mapping id -> ShardRecord over a shard folder.

    ``index``: the folder's ShardIndex; ``config``: the labelling configuration; ``ids``:
    sorted ids. A shard is opened the first time one of its ids is read and its handle cached
    (at most MAX_OPEN_FILES). Picklable (handles are reopened in the new process), so
    DataLoader workers can share one.
    """

    def __init__(self, shard_dir, index: ShardIndex):
        self.dir = Path(shard_dir)
        self.index = index
        self.config = index.config or {}
        self.ids = sorted(index.shard_of)
        self._handles: OrderedDict = OrderedDict()
        self._pid = os.getpid()

    # Mapping protocol
    def __getitem__(self, rid) -> ShardRecord:
        name = self.index.shard_of.get(rid) if isinstance(rid, str) else None
        if name is None:
            raise KeyError(rid)
        path = self.dir / name
        f, columns = self._handle(name)
        try:
            return read_record(f, rid, columns)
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
        return isinstance(rid, str) and rid in self.index.shard_of

    # extras
    def info(self, rid: str) -> dict:
        """What index.json knows about an id (split, gtest, n_frames, discard, status, shard)."""
        return dict(self.index.records[rid], shard=self.index.shard_of[rid])

    def split(self, name: str) -> list[str]:
        """Sorted ids of a split: 'train', 'val', 'test' or 'gtest' (gtest is a subset of test)."""
        if name not in SPLIT_NAMES:
            raise ValueError(f"unknown split {name!r}; expected one of {SPLIT_NAMES}")
        recs = self.index.records
        if name == "gtest":
            return [i for i in self.ids if recs[i].get("gtest")]
        return [i for i in self.ids if recs[i].get("split") == name]

    @property
    def n_frames(self) -> int:
        return int(sum(s["n_frames"] for s in self.index.shards.values()))

    def _handle(self, name: str) -> tuple[h5py.File, Columns | None]:
        """The open file and, for version 3, its record table (both cached)."""
        if os.getpid() != self._pid:  # forked: HDF5 handles must not cross processes
            self._handles = OrderedDict()
            self._pid = os.getpid()
        hit = self._handles.get(name)
        if hit is not None:
            self._handles.move_to_end(name)
            return hit
        path = self.dir / name
        f = open_shard_file(path)
        try:
            columns = Columns(f) if is_columnar(f) else None
        except (KeyError, OSError, RuntimeError, ValueError) as err:
            f.close()
            raise InputError(path, f"corrupt shard: {err}; rerun `contactprep label` on its "
                                   f"folder to rebuild it") from err
        self._handles[name] = hit = (f, columns)
        while len(self._handles) > MAX_OPEN_FILES:
            _, (old, _) = self._handles.popitem(last=False)
            old.close()
        return hit

    def close(self) -> None:
        for f, _ in self._handles.values():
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
        return f"ShardSet({str(self.dir)!r}, {len(self)} motions, {len(self.index.shards)} shards)"


def open_shards(shard_dir, dataset: str | None = None) -> ShardSet:
    """Open a shard folder for reading: a lazy ``Mapping[id, ShardRecord]``.

    Reads ``index.json`` and checks each listed shard exists with the recorded size (a
    truncated file is reported here, InputError naming it). Without an index.json (shards
    written by hand), the shards are scanned instead (slower; nothing is written).
    ``dataset`` ("kitml" or "humanml3d"): refuse a folder holding records of another one.
    """
    d = Path(shard_dir)
    if not d.is_dir():
        raise InputError(d, "shard folder not found")
    if (d / INDEX_NAME).exists():
        index = ShardIndex.load(d)
        index.check_files(d)
    else:
        index = ShardIndex.scan(d)
    if dataset is not None:
        other = sorted(index.datasets() - {dataset})
        if other:
            raise InputError(d, f"holds {' and '.join(other)} records; this needs "
                                f"{dataset} shards")
    return ShardSet(d, index)


__all__ = ["ShardSet", "open_shards", "read_record", "MAX_OPEN_FILES"]
