"""Label matched motions with foot contacts and write HDF5 shards (``contactprep label``).

One motion's labelling (FK -> contacts -> the dataset's timeline -> shard record) lives in
``label_motion``, the worker processes in ``label_pool``; this module is the batch job and
re-exports label_motion's names.

Batch behaviour (``label_all``):

- a bad file (corrupt npz, NaN poses, stale match table, ...) is recorded as an error in
  ``report.jsonl`` and the batch goes on; records with another match status are "skipped";
- the records to label are cut into shards of ``shard_size`` motions in id order; a worker
  (a forked process, ``label_pool.start_method``) labels one shard's motions and writes its
  file as ``NAME.partial``; the parent, in order, flushes it to disk, renames it and indexes
  it, so the output does not depend on ``workers`` and no worker waits on the disk;
- rerun-safe: ids already in complete shards are skipped, everything else (including earlier
  errors) is redone; a shard left half-written by a killed run (``*.partial``) is removed, a
  complete-looking but damaged one is detected (size/SHA-256/HDF5 check), removed and rebuilt;
- ``part=(K, N)`` labels the ids with ``crc32(id) % N == K - 1`` into ``shard-pKofN-*.h5``,
  so the parts of a job array share one output folder;
- a lock file per part (``label.lock`` or ``label-pKofN.lock``) refuses a second run on the
  same ids of the same folder; a lock left by a dead process is taken over.
"""
from __future__ import annotations

import itertools
import json
import os
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from contactprep.contacts import HUMOR, ContactConfig
from contactprep.io import InputError, atomic_output, shards
from contactprep.label_motion import (HUMANML3D_BODY_MODEL, HUMANML3D_TIMELINE_RULE, TIMELINE_RULE,
                                      Settings, forget_models, label_config,
                                      label_humanml3d_record, label_record, output_ids,
                                      timeline_indices)
from contactprep.label_pool import parent_alive, results_inline, results_pool
from contactprep.match import read_matches, record_dataset
from contactprep.skeletons import FOOT_JOINTS, FOOT_MMM_INDICES, FOOT_SMPL_INDICES

MATCHED = ("matched", "matched_resampled")
# The foot channels' attributes every shard carries (their one home: skeletons).
SHARD_FEET = shards.FootTables(FOOT_JOINTS, FOOT_MMM_INDICES, FOOT_SMPL_INDICES)
REPORT_NAME = "report.jsonl"


class LabelError(RuntimeError):
    """The run as a whole cannot go on (lock held, folder labelled with another config)."""


# ---------------------------------------------------------------------------------- parts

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
        m = shards.parse_shard_name(p.name)
        if m and (part[1] == 1 or p.name.startswith(prefix)):
            p.unlink()
    if part[1] == 1:
        (out / shards.INDEX_NAME).unlink(missing_ok=True)
        (out / REPORT_NAME).unlink(missing_ok=True)


def _remove_partials(out: Path, part: tuple[int, int]) -> None:
    # Our part's lock is held, so a .partial of our prefix is a leftover of a killed run.
    prefix = part_prefix(part)
    for p in out.glob(f"{prefix}*{shards.PARTIAL_SUFFIX}"):
        m = shards.parse_shard_name(p.name)
        if m and (part[1] != 1 or m.part is None):
            p.unlink(missing_ok=True)


def _reconcile(out: Path, config: dict, log, part=(1, 1)) -> tuple[dict, list]:
    """Check every complete-looking shard against index.json and rebuild the index.

    A shard whose size and SHA-256 match its index entry is trusted; any other (killed between
    rename and index update, or damaged) is fully read; damaged ones are deleted so their ids
    are relabelled (``shards.reconcile``). Returns ({shard name: entry}, [removed names]);
    refuses (LabelError) shards labelled with another configuration.
    """
    found, removed = shards.reconcile(out, log)
    good = {name: e for name, e in found.items() if e.get("config") == config}
    foreign = [(name, e.get("config") or {}) for name, e in found.items() if name not in good]
    if foreign:
        name, cfg = foreign[0]
        diff = "; ".join(shards.config_differences(cfg, config))
        advice = ("Use --overwrite to start over, or another --out." if part[1] == 1 else
                  "--overwrite with --part removes only this part's shards: run without --part "
                  "and with --overwrite to start over, or use another --out.")
        raise LabelError(f"{out} holds {len(foreign)} shard(s) (e.g. {name}) labelled with "
                         f"another configuration ({diff}). {advice}")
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
    with atomic_output(path, fsync=True) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            for rid in sorted(merged):
                fh.write(json.dumps(merged[rid], ensure_ascii=False, sort_keys=True) + "\n")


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


def _read_table(matches, kitml_dir, amass_dir, body_models_dir) -> tuple[list, str]:
    """The match records and their dataset, refused (InputError) when the table mixes
    datasets, repeats an output id, or a folder it needs is missing."""
    records = read_matches(matches) if isinstance(matches, (str, os.PathLike)) else list(matches)
    source = matches if isinstance(matches, (str, os.PathLike)) else "<matches>"
    if not records:  # an empty table: nothing to label is a mistake upstream, not a success
        raise InputError(source, "the match table holds no records")
    datasets = sorted({record_dataset(r) for r in records})
    if len(datasets) > 1:
        raise InputError(source, f"mixes {' and '.join(datasets)} records; label each "
                                 f"dataset's match table into its own --out")
    dataset = datasets[0] if datasets else "kitml"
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
    return records, dataset


def _stale(mine: list, done: dict, good: dict, out) -> None:
    """LabelError when the shards hold a motion that this table now says otherwise about: no
    longer matched, matched differently (matched vs resampled), or matched to another AMASS
    file. Without it the rerun would report the table's view while ``train`` reads the old
    record."""
    stale, same = [], {}
    for r in mine:
        rid = r["id"]
        if rid not in done:
            continue
        stored = good[done[rid]]["records"][rid].get("status")
        if r["status"] not in MATCHED or stored != r["status"]:
            stale.append(f"{rid} ({stored} in {done[rid]}, {r['status']} in the table)")
        elif record_dataset(r) == "kitml":
            same.setdefault(done[rid], []).append(r)
    for name, recs in same.items():  # the AMASS file: in the shard's attributes column only
        stored = _stored_sources(Path(out) / name, [r["id"] for r in recs])
        for r in recs:
            was = stored.get(r["id"])
            if was is not None and was != r.get("amass_path"):
                stale.append(f"{r['id']} (from {was} in {name}, {r.get('amass_path')} in the table)")
    if stale:
        shown = "; ".join(stale[:5]) + (f"; and {len(stale) - 5} more" if len(stale) > 5 else "")
        raise LabelError(f"{out} holds {len(stale)} motion(s) that this match table now matches "
                         f"otherwise: {shown}. Label them again with --overwrite, or choose "
                         f"another --out")


def _stored_sources(path: Path, ids: list) -> dict:
    """id -> the amass_path a shard's record was labelled from, read from its attributes
    column alone (no arrays); {} for a shard of an older layout, which keeps no such column."""
    from contactprep.io.shard_schema import Columns, is_columnar, open_shard_file

    f = open_shard_file(path)
    try:
        if not is_columnar(f):
            return {}
        cols = Columns(f)
        return {i: json.loads(cols.attrs[cols.row[i]]).get("amass_path") for i in ids if i in cols.row}
    finally:
        f.close()


def _sort_out(mine: list, done: dict, good: dict, summary: LabelSummary) -> tuple[dict, list]:
    """This run's records: skipped (match status) and already in shards get their report
    lines now; returns (those lines by id, the records to label)."""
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
    return lines, todo


@dataclass(frozen=True)
class _ShardJob:
    """One shard's worth of match records, labelled and written by one worker: which
    motions share a shard depends on the table alone, never on ``workers``."""

    name: str       # shard file name, e.g. shard-00003.h5
    out: str
    config: dict
    matches: list

    def died(self) -> tuple:
        return "error", f"{self.name}: a worker process died while labelling its motions"


def _task(match: dict, settings: Settings):
    """One motion: ("ok", [checked ShardRecord, ...], AMASS frames) or ("error", message); a bad
    file or an unexpected failure never stops the batch."""
    try:
        if match.get("dataset") == "humanml3d":
            recs, na = label_humanml3d_record(match, settings)
        else:
            rec, na = label_record(match, settings)
            recs = [rec]
        return "ok", [shards.check_record(r) for r in recs], na
    except (InputError, ValueError) as err:
        return "error", str(err)
    except MemoryError:
        return "error", f"{match.get('amass_path')}: out of memory while labelling"
    except Exception as err:  # keep the batch going; the message says it is unexpected
        return "error", f"{match.get('amass_path')}: unexpected {type(err).__name__}: {err}"


def _write_job(job: _ShardJob, results) -> tuple:
    """Write the shard of ``job`` from its motions' ``_task`` results (in match order), left
    at ``NAME.partial`` for ``_collect`` to finish (flush and rename).
    Returns ("shard", index entry or None when no motion succeeded, outcomes): an outcome is
    ``_task``'s result with the records replaced by their frame counts, so that only a few
    numbers travel back to the parent."""
    records, outcomes = [], []
    for res in results:
        if res[0] == "ok":
            records += res[1]
            res = ("ok", [e.n_frames for e in res[1]], res[2])
        outcomes.append(res)
    if not records:
        return "shard", None, outcomes
    if not parent_alive():
        # An orphan must not put a file beside a rerun's (the watchdog thread of label_pool
        # ends it within 0.1 s anyway).
        os._exit(1)
    # The parent finishes the file (_collect): its flush to disk is ~10 ms of waiting.
    entry = shards.write_shard_file(Path(job.out) / job.name, records, job.config,
                                    feet=SHARD_FEET, finish=False)
    return "shard", entry, outcomes


def _label_shard(job: _ShardJob, settings: Settings) -> tuple:
    """A worker's task: label a shard's motions and write the shard file itself (the
    records never cross to the parent, which only indexes the file)."""
    return _write_job(job, (_task(m, settings) for m in job.matches))


def _jobs(todo: list, out: Path, config: dict, prefix: str, taken: set, shard_size: int,
          dataset: str) -> list:
    """The records to label cut into shards of ``shard_size`` motions (HumanML3D: of
    ``shard_size`` records, a motion and its mirror being two), numbered with the numbers
    not ``taken`` by complete shards, lowest first. A run killed with some shards complete
    (a worker may finish shard 1 before shard 0) leaves the others' numbers free, so the
    rerun gives them the names and contents of an uninterrupted run, as long as no motion
    of a complete shard failed (a failed motion is retried, and the cut shifts)."""
    per = max(1, shard_size // (2 if dataset == "humanml3d" else 1))
    free = (k for k in itertools.count() if k not in taken)
    return [_ShardJob(f"{prefix}{next(free):05d}.h5", str(out), config, todo[i:i + per])
            for i in range(0, len(todo), per)]


INDEX_EVERY_S = 1.0  # index.json is rewritten at most once a second, and at the end


def _collect(results, settings: Settings, workers: int, lines: dict, summary: LabelSummary,
             log, bar) -> None:
    """The shards in job order: finish the written files (flush, rename), index them,
    report each motion. A shard whose worker died is labelled again motion by motion, so
    that only the motion that kills a worker on its own is lost (as an error).

    The index takes the finished shards at most once every INDEX_EVERY_S (and at the end,
    whatever stopped the loop): each update reads, merges and rewrites all of index.json
    under its lock: ~40 ms of the parent's CPU per shard (under a profiler, 1500 motions),
    beside workers that take ~0.2 s a shard. A complete shard a kill left out of the index
    is found and checked by the rerun."""
    pending, last, out, config = {}, -INDEX_EVERY_S, None, None

    def flush():
        nonlocal pending, last
        done, pending, last = pending, {}, time.monotonic()  # a failed update is not retried
        if done:
            shards.update_index_entries(out, config, done)

    try:
        for job, res in results:
            if res[0] == "error":
                again = (results_inline(job.matches, settings, _task) if workers == 1 else
                         results_pool(job.matches, settings, workers, _task))
                res = _write_job(job, (r for _, r in again))
            entry, outcomes = res[1], res[2]
            if entry is not None:
                out, config = Path(job.out), job.config
                shards.finish_shard_file(out / job.name)
                pending[job.name] = entry
                summary.shards_written.append(job.name)
                if time.monotonic() - last >= INDEX_EVERY_S:
                    flush()
            for m, o in zip(job.matches, outcomes):
                rid = m["id"]
                if o[0] == "ok":
                    frames, na = o[1], o[2]
                    summary.labelled.append(rid)
                    summary.amass_frames += na
                    summary.kitml_frames += sum(frames)
                    lines[rid] = {"id": rid, "status": "labelled", "match_status": m["status"],
                                  "shard": job.name, "amass_path": m.get("amass_path"),
                                  "n_frames": frames[0]}
                else:
                    summary.errors[rid] = o[1]
                    lines[rid] = {"id": rid, "status": "error", "match_status": m["status"],
                                  "amass_path": m.get("amass_path"), "error": o[1]}
                    log(f"error {rid}: {o[1]}")
            bar.update(len(job.matches))
    finally:
        flush()


def label_all(matches, kitml_dir, amass_dir, body_models_dir, out_dir, *, workers: int = 1,
              contact_config: ContactConfig = HUMOR, shard_size: int = 64, part="1/1",
              overwrite: bool = False, progress: bool = True, quiet: bool = False,
              log=None) -> LabelSummary:
    """Label every matched motion of a match table into shards in ``out_dir``.

    ``matches``: a match table path (``match.write_matches``) or a list of records.
    ``contact_config``: the contact detector's settings (``contacts.HUMOR``, ``METRIC``,
    ``ContactConfig.named(preset, heel)``, changed with ``dataclasses.replace``), stored in
    every shard. Per-id errors do not stop the batch: they are printed (``log``, default
    stderr), listed in the summary and in ``report.jsonl``. Raises LabelError when the run
    cannot start (lock, other config) and InputError for a bad match table or folder.
    ``kitml_dir`` may be None for a HumanML3D match table (one table holds one dataset).
    """
    t0 = time.perf_counter()
    log = log or _stderr
    info = (lambda msg: None) if quiet else log
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if shard_size < 1:
        raise ValueError(f"shard_size must be >= 1, got {shard_size}")
    part = parse_part(part)
    records, dataset = _read_table(matches, kitml_dir, amass_dir, body_models_dir)
    config = json.loads(json.dumps(label_config(contact_config, dataset=dataset)))
    mine = sorted((r for r in records if in_part(r["id"], part)), key=lambda r: r["id"])
    settings = Settings("" if kitml_dir is None else str(kitml_dir),
                        str(Path(amass_dir).resolve()), str(body_models_dir), contact_config)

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
            good, summary.shards_removed = _reconcile(out, config, log, part)
        done = {rid: name for name, e in good.items() for rid in e["records"]}
        prefix = part_prefix(part)
        taken = {shards.parse_shard_name(n).number for n in good if n.startswith(prefix)
                 and (part[1] != 1 or shards.parse_shard_name(n).part is None)}

        _stale(mine, done, good, out)
        lines, todo = _sort_out(mine, done, good, summary)
        info(f"label: {len(mine)} id(s){'' if part[1] == 1 else f' in part {part[0]}/{part[1]}'}: "
             f"{len(todo)} to label, {len(summary.already)} already in shards, "
             f"{len(summary.skipped)} skipped (match status)")
        jobs = _jobs(todo, out, config, prefix, taken, shard_size, dataset)
        from tqdm import tqdm  # here, not at the top: spawned workers import this module

        class _Bar(tqdm):
            monitor_interval = 0  # no monitor thread in a process the workers fork from

        bar = _Bar(total=len(todo), desc="label", unit="motion",
                   disable=not progress or quiet or not sys.stderr.isatty())
        # A notebook may have fixed a model file since the last run (forked workers would
        # inherit the cache too).
        forget_models()
        if workers == 1 or len(jobs) <= 1:
            results = results_inline(jobs, settings, _label_shard)
        else:
            results = results_pool(jobs, settings, workers, _label_shard,
                                   died=_ShardJob.died)
        try:
            _collect(results, settings, workers, lines, summary, log, bar)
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


__all__ = ["label_all", "label_record", "label_humanml3d_record", "output_ids", "label_config",
           "timeline_indices", "parse_part", "in_part", "LabelSummary", "LabelError",
           "format_summary", "read_report", "Settings", "ContactConfig", "TIMELINE_RULE",
           "HUMANML3D_TIMELINE_RULE", "HUMANML3D_BODY_MODEL"]
