"""``index.json``: which shard holds each id, and keeping that index true to the files.

The index lets ``open_shards`` answer ids, splits and frame counts without opening a shard,
and records each shard's size and SHA-256 so a truncated or altered file is noticed. On disk
(sorted keys, one space indent)::

    {"schema": "contactprep-shards-index", "schema_version": 1, "contactprep_version": ...,
     "config":  the labelling configuration all the shards share,
     "shards":  {name: {"size", "sha256", "n_records", "n_frames"}},
     "index":   {id: shard name},
     "records": {id: {"split", "gtest", "n_frames", "discard", "status"[, "dataset"]}}}

:class:`ShardIndex` is that object in memory, and owns reconciling it with the folder's
files: building it from shard entries (:meth:`ShardIndex.from_entries`) or from the files
alone (:meth:`ShardIndex.scan`), checking the files it lists (:meth:`ShardIndex.check_files`)
and repairing a folder a killed run left (:func:`reconcile`, which ``label`` runs first). A *shard entry* is what the
writer returns for one file: ``{"size", "sha256", "n_records", "n_frames", "records": {id:
{...}}}``, plus ``"config"`` where it comes from a scan. Updates are read-modify-write under
``index.lock`` (:func:`update_index_entries`), so parts writing into one folder never lose
each other's entries.
"""
from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from contactprep.io import InputError, atomic_output
from contactprep.io.locks import FileLock
from contactprep.io.shard_schema import (HUMANML3D, INDEX_FIELDS, INDEX_LOCK_NAME, INDEX_NAME,
                                         INDEX_SCHEMA, INDEX_SCHEMA_VERSION, N_FEET, N_MMM,
                                         N_SMPL_BODY, SHARD_RE, Columns, config_json,
                                         is_columnar, open_shard_file, package_version,
                                         read_attrs, required_attrs, shard_files)

ENTRY_KEYS = ("size", "sha256", "n_records", "n_frames")  # a shard's line in "shards"


_SECTIONS = ("index", "records", "shards")  # the objects with an entry per id or shard
_RENDERED: dict = {}  # (section, key) -> (value, its text at depth 2), reused while unchanged


def _pretty(value, depth: int) -> str:
    """``json.dumps(value, indent=1, ...)`` as it appears ``depth`` levels down."""
    text = json.dumps(value, ensure_ascii=False, sort_keys=True, indent=1)
    return text.replace("\n", "\n" + " " * depth) if depth else text


def index_text(obj: Mapping) -> str:
    """``json.dumps(obj, ensure_ascii=False, sort_keys=True, indent=1) + "\n"``, byte for
    byte, with each id's and shard's entry rendered once and reused while it is unchanged:
    ``label`` rewrites the index every second or so, and rendering all of it each time made
    a run's index writing grow with the square of its shards. The cache keeps the entries of
    the last index rendered only, so a long-lived process that writes many folders holds one
    index's worth."""
    parts, used = [], {}
    for key in sorted(obj):
        value = obj[key]
        if key not in _SECTIONS or not isinstance(value, Mapping) or not value:
            parts.append(f" {json.dumps(key, ensure_ascii=False)}: {_pretty(value, 1)}")
            continue
        lines = []
        for k in sorted(value):
            v = value[k]
            hit = _RENDERED.get((key, k))
            if hit is None or hit[0] != v:
                # A copy: the caller's entry may be changed in place before the next call.
                hit = (copy.deepcopy(v), f"  {json.dumps(k, ensure_ascii=False)}: {_pretty(v, 2)}")
            used[(key, k)] = hit
            lines.append(hit[1])
        parts.append(f" {json.dumps(key, ensure_ascii=False)}: {{\n" + ",\n".join(lines) + "\n }")
    _RENDERED.clear()
    _RENDERED.update(used)
    return "{\n" + ",\n".join(parts) + "\n}\n" if parts else "{}\n"


def file_digest(path: Path) -> tuple[int, str]:
    """(size in bytes, SHA-256 hex) of a file, read in 1 MiB blocks."""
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


def index_facts(attrs: Mapping) -> dict:
    """The per-id facts index.json keeps of a record with these attrs."""
    facts = {k: attrs[k] for k in INDEX_FIELDS}
    if "dataset" in attrs:  # HumanML3D records (KIT-ML entries stay as they were)
        facts["dataset"] = attrs["dataset"]
    return facts


def scan_shard(path) -> dict:
    """Open one shard, check it thoroughly (schema, every record's attrs and arrays, every
    chunk decompressed) and return its shard entry, with its ``config``. InputError if
    anything is wrong."""
    path = Path(path)
    size, digest = file_digest(path)
    f = open_shard_file(path)
    try:
        config = json.loads(f.attrs["config"])
        n = int(f.attrs["n_records"])
        records, frames = {}, 0
        for rid, attrs, arrays in (_columnar_records(f) if is_columnar(f) else _grouped_records(f)):
            missing = [k for k in required_attrs(attrs) if k not in attrs]
            if missing:
                raise InputError(path, f"record {rid!r} lacks attributes {missing}")
            t = attrs["n_frames"]
            joints = (("joints", (t, N_SMPL_BODY, 3)) if attrs.get("dataset") == HUMANML3D
                      else ("mmm_joints", (t, N_MMM, 3)))
            for name, shape in (joints, ("contacts", (t, N_FEET)), ("foot_heights", (t, N_FEET))):
                got = arrays(name)
                if got != shape:
                    raise InputError(path, f"{rid}/{name} has shape {got}, expected {shape}")
            records[rid] = index_facts(attrs)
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


def _grouped_records(f):
    """(id, attrs, shape of a named array) per record of a version-1/2 file, each record's
    datasets decompressed (zlib's checksum catches altered bytes)."""
    for rid in f:
        g = f[rid]
        g["texts"][()]

        def shape(name, g=g):
            g[name][()]
            return g[name].shape
        yield rid, read_attrs(g.attrs), shape


def _columnar_records(f):
    """The same for a version-3 file: its record table checked (``Columns``), every array
    decompressed once, each record's shape its slice's."""
    cols = Columns(f)
    for name in (cols.joints, "contacts", "foot_heights"):
        f[name][()]
    dims = {name: f[name].shape[1:] for name in ("mmm_joints", "joints", "contacts",
                                                  "foot_heights") if name in f}
    for rid, i in cols.row.items():
        t = int(cols.offsets[i + 1] - cols.offsets[i])
        attrs = json.loads(cols.attrs[i])
        json.loads(cols.texts[i])
        yield rid, attrs, (lambda name, t=t: (t,) + dims[name] if name in dims else None)


@dataclass
class ShardIndex:
    """``index.json`` in memory (the module doc has the file).

    ``shards``: name -> {"size", "sha256", "n_records", "n_frames"}; ``shard_of``: id -> shard
    name (the file's "index"); ``records``: id -> the facts ``split()``/``info()`` need;
    ``config``: the labelling configuration (None for an empty index).
    """

    config: dict | None = None
    shards: dict = field(default_factory=dict)
    shard_of: dict = field(default_factory=dict)
    records: dict = field(default_factory=dict)
    contactprep_version: str = field(default_factory=package_version)

    @classmethod
    def from_entries(cls, config: Mapping | None, entries: Mapping) -> ShardIndex:
        """The index of these shard entries (name -> entry); an id in two shards keeps the
        first name's (in name order). ``config`` is stored as given."""
        index = cls(config)
        for name in sorted(entries):
            entry = entries[name]
            index.shards[name] = {k: entry[k] for k in ENTRY_KEYS}
            for rid, facts in entry["records"].items():
                if rid not in index.shard_of:
                    index.shard_of[rid] = name
                    index.records[rid] = facts
        return index

    @classmethod
    def scan(cls, shard_dir) -> ShardIndex:
        """The index of a folder without index.json, from its files (each fully read)."""
        d = Path(shard_dir)
        files = shard_files(d)
        if not files:
            raise InputError(d, "no index.json and no shard-*.h5 files: not a shard folder")
        entries = {p.name: scan_shard(p) for p in files}
        config = next((e["config"] for e in entries.values() if e["config"] is not None), None)
        return cls.from_entries(config, entries)

    @classmethod
    def load(cls, shard_dir, *, missing_ok: bool = False) -> ShardIndex:
        """``index.json`` of a folder (``read_index`` checks it); missing: see read_index."""
        obj = read_index(shard_dir, missing_ok=missing_ok)
        return cls(obj.get("config"), obj["shards"], obj["index"], obj["records"],
                   obj.get("contactprep_version", "unknown"))

    def to_json(self) -> dict:
        return {"schema": INDEX_SCHEMA, "schema_version": INDEX_SCHEMA_VERSION,
                "contactprep_version": self.contactprep_version, "config": self.config,
                "shards": self.shards, "index": self.shard_of, "records": self.records}

    def save(self, shard_dir) -> None:
        """Replace ``index.json`` atomically (flushed to disk: a rerun trusts it)."""
        with atomic_output(Path(shard_dir) / INDEX_NAME, fsync=True) as tmp, \
                open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(index_text(self.to_json()))

    def entry(self, name: str) -> dict:
        """The shard entry of one listed shard, its records' facts included."""
        return dict(self.shards[name], records={i: self.records[i] for i, s in
                                                self.shard_of.items() if s == name})

    def entries(self) -> dict:
        """Every listed shard's entry (name -> :meth:`entry`), in one pass over the ids."""
        records = {name: {} for name in self.shards}
        for i, name in self.shard_of.items():
            records[name][i] = self.records[i]
        return {name: dict(self.shards[name], records=records[name]) for name in self.shards}

    def check_files(self, shard_dir) -> None:
        """Every listed shard exists with the recorded size (cheap: no file is read);
        InputError naming the first that does not."""
        d = Path(shard_dir)
        for name, entry in self.shards.items():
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

    def verified_entry(self, path: Path) -> dict:
        """The shard entry of a shard file, ``config`` included: this index's when the file's
        size and SHA-256 are the recorded ones, read in full (``scan_shard``) when it is not
        listed; InputError when it is listed with other bytes (altered or damaged since)."""
        entry = self.shards.get(path.name)
        size, digest = file_digest(path)
        if entry and entry.get("size") == size and entry.get("sha256") == digest:
            return dict(self.entry(path.name), config=self.config)
        if entry:
            raise InputError(path, "size or SHA-256 differs from index.json: altered or damaged")
        return scan_shard(path)

    def datasets(self) -> set[str]:
        """The datasets of its records ("kitml" where a record names none)."""
        return {r.get("dataset", "kitml") for r in self.records.values()}


def reconcile(shard_dir, log) -> tuple[dict, list]:
    """Check every complete-looking shard of a folder against its index.json.

    A shard whose size and SHA-256 match its entry is trusted; one never indexed (its writer
    was killed between the rename and the index update) is read in full; a damaged one, or
    one altered since it was indexed, is deleted, so a rerun relabels its ids. An unreadable
    index.json is rebuilt from the shards. ``log`` gets a warning line per repair. Returns
    ({name: shard entry with its "config"}, [names removed]); the caller checks the configs
    and writes the index (``write_index``).
    """
    try:
        index = ShardIndex.load(shard_dir, missing_ok=True)
    except InputError as err:
        log(f"warning: {err}; rebuilding it from the shards")
        index = ShardIndex()
    found, removed = {}, []
    for path in shard_files(shard_dir):
        try:
            found[path.name] = index.verified_entry(path)
        except InputError as err:
            log(f"warning: {err}: removing it, its motions will be relabelled")
            path.unlink(missing_ok=True)
            removed.append(path.name)
    return found, removed


def empty_index(config=None) -> dict:
    """The JSON object of an index listing no shard."""
    return ShardIndex(config).to_json()


def read_index(shard_dir, *, missing_ok: bool = False) -> dict:
    """Parse and check ``index.json`` (the JSON object). Missing: an empty index when
    ``missing_ok``, else InputError; malformed: InputError naming the file."""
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
    if index.get("schema_version") != INDEX_SCHEMA_VERSION:
        raise InputError(path, f"index schema version {index.get('schema_version')!r}; this "
                               f"contactprep reads version {INDEX_SCHEMA_VERSION}")
    for key in ("shards", "index", "records"):
        if not isinstance(index.get(key), dict):
            raise InputError(path, f"malformed index: {key!r} is not an object")
    # The sections must agree with each other (a hand edit, a partial copy): else a KeyError
    # later, where a rerun of `label` could not rebuild it.
    shards, where, records = index["shards"], index["index"], index["records"]
    bad = next((f"shard {n!r} has no {sorted(ENTRY_KEYS)} entry" for n, e in shards.items()
                if not isinstance(e, dict) or any(k not in e for k in ENTRY_KEYS)), None)
    bad = bad or next((f"id {i!r} is in {n!r}, which 'shards' does not list"
                       for i, n in where.items() if n not in shards), None)
    bad = bad or next((f"id {i!r} is in 'index' but not in 'records'" for i in where
                       if not isinstance(records.get(i), dict)), None)
    bad = bad or next((f"id {i!r} is in 'records' but not in 'index'" for i in records
                       if i not in where), None)
    if bad:
        raise InputError(path, f"malformed index: {bad}; rerun `contactprep label` on this "
                               f"folder to rebuild it")
    return index


def write_index(shard_dir, config: Mapping, shards: Mapping) -> dict:
    """Replace ``index.json`` with the given shards (name -> shard entry); returns its JSON."""
    index = ShardIndex.from_entries(json.loads(config_json(config)), shards)
    index.save(shard_dir)
    return index.to_json()


def config_differences(a: Mapping, b: Mapping) -> list[str]:
    """Human-readable differences between two configurations (``key: a -> b``)."""
    keys = sorted(set(a) | set(b))
    return [f"{k}: {a.get(k, '<absent>')!r} -> {b.get(k, '<absent>')!r}"
            for k in keys if a.get(k) != b.get(k)]


def check_config(index: ShardIndex, config: Mapping, shard_dir) -> None:
    """Refuse (ValueError) adding shards of another configuration to a folder's shards."""
    old = index.config
    if old is not None and index.shards and json.loads(config_json(config)) != old:
        diff = "; ".join(config_differences(old, json.loads(config_json(config))))
        raise ValueError(f"{shard_dir} holds shards labelled with another configuration "
                         f"({diff}); use another folder or start over (--overwrite)")


def update_index_entries(shard_dir, config: Mapping, shards: Mapping, *, remove=(),
                         _locked: bool = False) -> dict:
    """Add/replace shard entries (and drop the shard names in ``remove``) in ``index.json``.

    Read-modify-write under ``index.lock``, so parts writing into one folder never lose each
    other's entries (``_locked``: the caller holds it already).
    """
    shard_dir = Path(shard_dir)
    if not _locked:
        with FileLock(shard_dir / INDEX_LOCK_NAME, wait=120.0):
            return _update_index(shard_dir, config, shards, remove)
    return _update_index(shard_dir, config, shards, remove)


def _update_index(shard_dir: Path, config: Mapping, shards: Mapping, remove) -> dict:
    try:
        index = ShardIndex.load(shard_dir, missing_ok=True)
    except InputError:
        index = ShardIndex()  # a corrupt index is rebuilt from its entries' shards by label
    check_config(index, config, shard_dir)
    merged = {name: e for name, e in index.entries().items()
              if name not in remove and name not in shards}
    merged.update(shards)
    return write_index(shard_dir, config, merged)


__all__ = ["ShardIndex", "file_digest", "index_facts", "scan_shard", "reconcile", "empty_index",
           "read_index", "write_index", "config_differences", "check_config",
           "update_index_entries"]
