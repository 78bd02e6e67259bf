"""Pair each KIT-ML motion with its AMASS sequence (the first pipeline stage).

For every KIT-ML id the bundled manifest (or a user's) names a path inside AMASS and the
sub-dataset to try first; the others follow in AMASS-Annotation-Unifier's fallback order
(``kit``: KIT, CMU, EKUT; ``cmu``: CMU, EKUT, KIT). A motion is usable when its KIT-ML frame
count equals the AMASS frame count (that project's rule); ``length_tolerance`` admits small
differences as ``matched_resampled`` (labels are then resampled by time).

No array is loaded whole: ``amass.sequence_info`` parses the pose array's header and streams its
values through a NaN/Inf check; ``kitml.count_fke_frames`` counts lines. 3911 ids take seconds. Paths never leave the AMASS root: ``..``, absolute paths and symlinks that resolve
outside it are refused.

Status of a record, first rule that applies:
``not_in_manifest`` (id absent from the table), ``kitml_invalid`` (a KIT-ML file is missing or
malformed), ``no_annotations`` (empty description list), ``amass_missing`` (no candidate file),
``amass_invalid`` (file refused: corrupt, bad keys/shapes/values, or outside the root),
``length_mismatch``, ``matched_resampled``, ``matched``.

HumanML3D (``match_humanml3d``): one record per row of its ``index.csv``, id = ``new_name``
without ``.npy``, the same fields (KIT-ML ones null) plus HUMANML3D_FIELDS; statuses
``humanact12`` (not an AMASS motion), ``amass_missing``, ``amass_invalid`` (also SMPL-X G
files and rates below 20 fps), ``length_mismatch`` (the row's frames are not in the sequence
at 20 fps after HumanML3D's trim), ``matched``.
"""
from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path, PurePosixPath

from contactprep import humanml3d
from contactprep.io import InputError, amass, atomic_output, kitml
from contactprep.manifest import Entry, ManifestError, load_manifest

STATUSES = ("matched", "matched_resampled", "length_mismatch", "amass_missing",
            "amass_invalid", "kitml_invalid", "no_annotations", "not_in_manifest")
MATCHED = ("matched", "matched_resampled")
HUMANML3D_INDEX = "humanml3d_index.csv"
# When several problems apply, the record reports the first of these.
PRIORITY = ("not_in_manifest", "kitml_invalid", "no_annotations", "amass_missing",
            "amass_invalid", "length_mismatch", "matched_resampled")
FIELDS = ("id", "status", "amass_path", "subdatasets_tried", "subdataset", "kitml_frames",
          "kitml_fps", "amass_frames", "amass_fps", "kitml_seconds", "amass_seconds", "reason")
# Also in every record (null when unknown), for the later stages.
EXTRA_FIELDS = ("split", "gtest", "gender", "layout")
# HumanML3D records (``match_humanml3d``): the same fields (the kitml_* ones null) plus these.
# HumanML3D rows never get matched_resampled, kitml_invalid, no_annotations or
# not_in_manifest; HumanAct12 rows (not from AMASS) get their own status.
HUMANML3D_STATUSES = ("matched", "length_mismatch", "amass_missing", "amass_invalid",
                      "humanact12")
ALL_STATUSES = STATUSES + ("humanact12",)
HUMANML3D_FIELDS = ("dataset", "source_path", "start_frame", "end_frame", "trim_frames",
                    "step", "frames", "fps", "seconds", "body_model")


def safe_relative(rel: str) -> PurePosixPath | None:
    """``rel`` as a POSIX relative path, or None when it could escape a root."""
    if not rel or "\\" in rel or "\x00" in rel:
        return None
    p = PurePosixPath(rel)
    if p.is_absolute() or ".." in p.parts or rel.startswith("~"):
        return None
    return p


def resolve_in_root(root: Path, rel: str) -> tuple[Path | None, str | None]:
    """Find ``root/rel`` without leaving ``root`` (which must already be resolved).

    Returns ``(path, None)`` for a regular file inside the root, ``(None, None)`` when nothing is
    there, ``(None, reason)`` when something is there but refused (escaping symlink, loop, not a
    file, unsafe name). (On strings, not Path objects: label calls it once a motion.)
    """
    p = safe_relative(rel)
    if p is None:
        return None, f"path {rel!r} is absolute or contains '..'; refused"
    base = os.fspath(root)
    candidate = os.path.join(base, *p.parts)
    # The usual case: no symlink below the root, so the walk's own lstats decide (a tenth of
    # realpath's time, which also walks the root's own folders). A symlink, or an error
    # other than "nothing there", goes to the full resolution below, which words it.
    walked = base
    try:
        for part in p.parts:
            walked = os.path.join(walked, part)
            st = os.lstat(walked)
            if stat.S_ISLNK(st.st_mode):
                break
        else:
            if p.parts:
                if stat.S_ISREG(st.st_mode):
                    return Path(candidate), None
                return None, f"{rel}: not a regular file"
    except (FileNotFoundError, NotADirectoryError):
        return None, None
    except OSError:
        pass
    try:
        os.lstat(candidate)
    except (FileNotFoundError, NotADirectoryError):
        return None, None
    except OSError as err:  # ELOOP in a parent folder, permissions: something is there
        return None, f"{rel}: cannot resolve ({err.__class__.__name__}: {err.strerror})"
    try:
        real = os.path.realpath(candidate, strict=True)
    except FileNotFoundError:
        return None, f"{rel}: dangling symlink"
    except OSError as err:  # symlink loop (ELOOP), permissions
        return None, f"{rel}: cannot resolve ({err.__class__.__name__}: {err})"
    inside = base if base.endswith(os.sep) else base + os.sep
    if not real.startswith(inside):
        return None, f"{rel}: resolves outside the AMASS root ({real}); refused"
    try:
        regular = stat.S_ISREG(os.stat(real).st_mode)
    except OSError:
        regular = False
    if not regular:
        return None, f"{rel}: not a regular file"
    return Path(real), None


def _unsafe_manifest_path(path: str) -> str | None:
    """Why a manifest's AMASS path is refused (absolute, ``..``, ``~``...), or None."""
    if safe_relative(path) is not None:
        return None
    if path.startswith(("/", "~")) or PurePosixPath(path).is_absolute():
        return f"manifest path {path!r} is absolute; refused (paths are relative to the AMASS root)"
    if ".." in PurePosixPath(path).parts:
        return f"manifest path {path!r} contains '..' and could leave the AMASS root; refused"
    return f"manifest path {path!r} is not a plain relative path; refused"


def _find_amass(amass_root: Path, candidates, rec: dict):
    """The first candidate path that exists under the root: ((rel, path) or None, [refusals]).
    Each candidate's sub-dataset is appended to ``rec["subdatasets_tried"]``."""
    refused = []
    for rel in candidates:
        rec["subdatasets_tried"].append(rel.split("/", 1)[0])
        path, why = resolve_in_root(amass_root, rel)
        if why:
            refused.append(why)
        if path is not None:
            return (rel, path), refused
    return None, refused


def _read_amass_info(found, rec: dict, reasons: dict, check_values: bool):
    """Fill the AMASS fields of ``rec`` from the file's headers; AmassInfo or None (then
    ``reasons["amass_invalid"]`` says why)."""
    rel, path = found
    rec["amass_path"], rec["subdataset"] = rel, rel.split("/", 1)[0]
    try:
        info = amass.sequence_info(path, check_values=check_values)
    except InputError as err:
        reasons["amass_invalid"] = f"{rel}: {err.problem}"
        return None
    rec.update(amass_frames=info.n_frames, amass_fps=info.fps,
               amass_seconds=info.n_frames / info.fps, gender=info.gender, layout=info.layout)
    return info


def _set_status(rec: dict, reasons: dict, priority) -> dict:
    """The first status of ``priority`` that has a reason, else ``matched``."""
    for status in priority:
        if status in reasons:
            rec["status"], rec["reason"] = status, reasons[status]
            return rec
    rec["status"] = "matched"
    return rec


def _record(kitml_id: str) -> dict:
    rec = dict.fromkeys(FIELDS + EXTRA_FIELDS)
    rec.update(id=kitml_id, subdatasets_tried=[], kitml_fps=kitml.KITML_FPS)
    return rec


def match_one(kitml_dir, amass_root: Path, kitml_id: str, entry: Entry | None,
              length_tolerance: int = 0, check_values: bool = True) -> dict:
    """One match record: a JSON-able dict with FIELDS and EXTRA_FIELDS.

    ``amass_root`` must be resolved (``Path.resolve()``).
    """
    # A file name that is not UTF-8 reaches us with surrogate escapes, which no JSON line can
    # hold: the record names it with its bytes shown as \\xNN.
    shown = _shown(kitml_id)
    rec = _record(shown)
    reasons: dict[str, str] = {}

    # KIT-ML side: frame count (newline count) and descriptions (cross-checked with meta).
    fke_path, _, _ = kitml.paths(kitml_dir, kitml_id)
    texts = None
    try:
        rec["kitml_frames"] = kitml.count_fke_frames(fke_path)
        rec["kitml_seconds"] = rec["kitml_frames"] / kitml.KITML_FPS
        texts, _ = kitml.read_texts(kitml_dir, kitml_id)
    except InputError as err:
        reasons["kitml_invalid"] = str(err)
    if shown != kitml_id:
        reasons["kitml_invalid"] = f"{Path(kitml_dir) / shown}{kitml.FKE_SUFFIX}: the file name is not valid UTF-8"
    if texts is not None and not texts:
        reasons["no_annotations"] = "the annotation list is empty"

    # AMASS side, through the table's fallback order.
    if entry is None:
        reasons["not_in_manifest"] = f"id {kitml_id} is not in the manifest"
    else:
        rec["split"], rec["gtest"] = entry.split, entry.gtest
        # Judge the table's own path: "KIT/" + an absolute path would look relative.
        unsafe = _unsafe_manifest_path(entry.amass_path)
        found, refused = _find_amass(amass_root, () if unsafe else entry.candidates(), rec)
        if unsafe:
            refused.insert(0, unsafe)
        if found is None:
            if refused:
                reasons["amass_invalid"] = "; ".join(refused)
            else:
                tried = ", ".join(entry.candidates())
                note = " (known missing in AMASS-Annotation-Unifier)" if entry.known_missing else ""
                reasons["amass_missing"] = f"none of {tried} exists{note}"
        else:
            _read_amass_info(found, rec, reasons, check_values)

    if rec["kitml_frames"] is not None and rec["amass_frames"] is not None:
        diff = abs(rec["kitml_frames"] - rec["amass_frames"])
        if diff > length_tolerance:
            reasons["length_mismatch"] = (
                f"KIT-ML has {rec['kitml_frames']} frames, AMASS {rec['amass_frames']} "
                f"(difference {diff} > tolerance {length_tolerance})")
        elif diff:
            reasons["matched_resampled"] = (
                f"KIT-ML has {rec['kitml_frames']} frames, AMASS {rec['amass_frames']} "
                f"(difference {diff} <= tolerance {length_tolerance}): resample by time")

    if shown != kitml_id:  # the messages quote the name too
        reasons = {k: _shown(v) for k, v in reasons.items()}
    return _set_status(rec, reasons, PRIORITY)


def _shown(text: str) -> str:
    """``text`` with the surrogate escapes of a non-UTF-8 file name written as \\xNN."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def read_ids_file(path) -> list[str]:
    """Ids from a text file, one per line (blank lines and ``#`` comments ignored)."""
    path = Path(path)
    try:
        lines = path.read_text("utf-8-sig").splitlines()  # (a BOM is not part of the first id)
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read id list ({err})") from err
    ids = [ln.split("#", 1)[0].strip() for ln in lines]
    ids = [i for i in ids if i]
    for i in ids:
        if "/" in i or "\\" in i or i.startswith(".") or any(c.isspace() for c in i):
            raise InputError(path, f"{i!r} is not a KIT-ML id")
    if not ids:
        raise InputError(path, "the id list holds no ids (only blank lines and # comments)")
    return list(dict.fromkeys(ids))


def match_all(kitml_dir, amass_dir, manifest=None, ids=None, length_tolerance: int = 0,
              progress: bool = True, *, check_values: bool = True) -> list[dict]:
    """Match every KIT-ML id (those with an ``_fke.csv`` in ``kitml_dir``, or ``ids``).

    ``manifest``: None (bundled), a path, or an id -> Entry mapping. ``check_values`` streams
    every AMASS pose array through a NaN/Inf check in bounded chunks (never a (T, 156)
    allocation; about 1.2-1.3x the header-only time, 2026-12-24); False reads only headers and small members.
    Returns one record per id, sorted by id (see FIELDS and the module docstring).
    """
    if length_tolerance < 0:
        raise ValueError(f"length_tolerance must be >= 0, got {length_tolerance}")
    kitml_dir = Path(kitml_dir)
    if not kitml_dir.is_dir():
        raise InputError(kitml_dir, "KIT-ML folder not found")
    root = Path(amass_dir)
    if not root.is_dir():
        raise InputError(root, "AMASS folder not found")
    root = root.resolve()
    if manifest is None or isinstance(manifest, (str, os.PathLike)):
        try:
            manifest = load_manifest(manifest)
        except ManifestError as err:
            raise InputError(err.path, err.problem) from err
    listed = ids is None
    ids = kitml.list_ids(kitml_dir) if listed else sorted(dict.fromkeys(ids))
    if not ids:
        raise InputError(kitml_dir, f"no <id>{kitml.FKE_SUFFIX} files here: is it the KIT-ML "
                                    "folder itself (the one holding 00001_fke.csv, ...)?"
                         if listed else "no ids to match (an empty id list)")
    from tqdm import tqdm  # here, not at the top: label's spawned workers import this module

    bar = tqdm(ids, desc="match", unit="id", disable=not progress or not sys.stderr.isatty())
    return [match_one(kitml_dir, root, i, manifest.get(i), length_tolerance, check_values)
            for i in bar]


def record_dataset(rec: dict) -> str:
    """'kitml' or 'humanml3d': which dataset a match record is from."""
    return rec.get("dataset") or "kitml"


def summarize(records: list[dict]) -> dict:
    """Counts per status (every status of the records' dataset, zeros included), total, and
    hours matched (KIT-ML durations, or HumanML3D's after its trims and crops)."""
    humanml3d = any(record_dataset(r) == "humanml3d" for r in records)
    counts = dict.fromkeys(HUMANML3D_STATUSES if humanml3d else STATUSES, 0)
    seconds = 0.0
    for r in records:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
        if r["status"] in MATCHED:
            seconds += r["seconds"] if record_dataset(r) == "humanml3d" else r["kitml_seconds"]
    matched = sum(counts.get(k, 0) for k in MATCHED)
    return {"counts": counts, "total": len(records), "matched": matched,
            "hours_matched": seconds / 3600.0,
            "dataset": "humanml3d" if humanml3d else "kitml"}


def format_summary(records: list[dict]) -> str:
    """A plain-text table: one row per status, then the total and the hours matched."""
    s = summarize(records)
    width = max(len(k) for k in s["counts"])
    lines = [f"{'status':<{width}}  {'count':>6}", "-" * (width + 8)]
    lines += [f"{k:<{width}}  {v:>6}" for k, v in s["counts"].items()]
    lines += ["-" * (width + 8), f"{'total':<{width}}  {s['total']:>6}"]
    if s["dataset"] == "humanml3d":
        lines.append(f"usable: {s['matched']} motions (and their {s['matched']} mirrors), "
                     f"{s['hours_matched']:.2f} h (HumanML3D durations, mirrors not counted)")
    else:
        lines.append(f"usable: {s['matched']} motions, {s['hours_matched']:.2f} h "
                     f"(KIT-ML durations)")
    return "\n".join(lines)


# ------------------------------------------------------------------------- HumanML3D

def _humanml3d_record(row) -> dict:
    rec = dict.fromkeys(FIELDS + EXTRA_FIELDS + HUMANML3D_FIELDS)
    rec.update(id=row.new_name, subdatasets_tried=[], dataset="humanml3d",
               source_path=row.source_path, start_frame=row.start_frame,
               end_frame=row.end_frame, fps=float(humanml3d.FPS), split="-", gtest=False)
    return rec


def match_humanml3d_one(amass_root: Path, row, check_values: bool = True) -> dict:
    """One HumanML3D index row (``io.humanml3d.IndexRow``) -> a match record.

    The AMASS file is looked for under both sub-dataset names; its length at 20 fps after
    HumanML3D's trim must hold the row's ``[start_frame:end_frame]`` (a slice end past it
    means another file than HumanML3D's: ``length_mismatch``). ``amass_root`` resolved.
    """
    rec = _humanml3d_record(row)
    src = humanml3d.parse_source(row.source_path)
    if src is None:
        rec.update(status="amass_invalid",
                   reason=f"source_path {row.source_path!r} (line {row.line}) is not "
                          f"./pose_data/<sub-dataset>/<...>.npy")
        return rec
    if src.kind == "humanact12":
        rec.update(status="humanact12", reason="a HumanAct12 motion: not in AMASS, no "
                                               "SMPL-H parameters to label")
        return rec
    rec["trim_frames"] = src.trim_frames
    reasons: dict[str, str] = {}
    bad = [c for c in src.candidates if safe_relative(c) is None]
    found, refused = (None, [f"source_path {row.source_path!r} could leave the AMASS root; "
                             f"refused"]) if bad else _find_amass(amass_root, src.candidates, rec)
    info = None
    if found is None:
        reasons["amass_invalid" if refused else "amass_missing"] = (
            "; ".join(refused) if refused else f"none of {', '.join(src.candidates)} exists")
    else:
        info = _read_amass_info(found, rec, reasons, check_values)
    if info is not None and info.layout != "smplh":
        reasons["amass_invalid"] = (f"{rec['amass_path']}: an SMPL-X G file; HumanML3D was made "
                                    f"from the SMPL+H G release (*_poses.npz)")
    elif info is not None:
        step = humanml3d.subsample_step(info.fps)
        rec.update(step=step, body_model=humanml3d.body_model_gender(info.stored_gender))
        if step < 1:
            reasons["amass_invalid"] = (f"{rec['amass_path']}: {info.fps:g} fps is below 20: "
                                        f"HumanML3D's step int(fps / 20) would be 0")
        else:
            n20 = len(range(0, info.n_frames, step))
            after = max(0, n20 - src.trim_frames)
            frames = len(range(after)[row.start_frame:row.end_frame])
            rec.update(frames=frames, seconds=frames / humanml3d.FPS)
            what = (f"{rec['amass_path']} has {n20} frames at 20 fps ({info.n_frames} at "
                    f"{info.fps:g} fps, every {step}th), {after} after dropping the first "
                    f"{src.trim_frames}")
            if row.end_frame > after or row.start_frame > after:
                reasons["length_mismatch"] = (f"the index asks for frames "
                                              f"[{row.start_frame}:{row.end_frame}] but {what}")
            elif frames == 0:
                reasons["length_mismatch"] = (f"frames [{row.start_frame}:{row.end_frame}] are "
                                              f"empty: {what}")
    return _set_status(rec, reasons, ("amass_missing", "amass_invalid", "length_mismatch"))


def match_humanml3d(amass_dir, index=None, progress: bool = True, *,
                    check_values: bool = True) -> list[dict]:
    """Match every row of a HumanML3D index (None: the bundled one; a path; or IndexRows).
    Returns one record per row, sorted by id (``new_name`` without ``.npy``)."""
    from contactprep.io import humanml3d as hio
    from contactprep.manifest import bundled_text

    root = Path(amass_dir)
    if not root.is_dir():
        raise InputError(root, "AMASS folder not found")
    root = root.resolve()
    if index is None:
        rows = hio.parse_index(bundled_text(HUMANML3D_INDEX), f"<bundled {HUMANML3D_INDEX}>")
    elif isinstance(index, (str, os.PathLike)):
        rows = hio.read_index(index)
    else:
        rows = list(index)
    rows = sorted(rows, key=lambda r: r.new_name)
    from tqdm import tqdm

    bar = tqdm(rows, desc="match", unit="motion", disable=not progress or not sys.stderr.isatty())
    return [match_humanml3d_one(root, r, check_values) for r in bar]


def write_matches(path, records: list[dict]) -> Path:
    """Write records as JSON Lines, atomically (temporary file beside ``path``, then rename)."""
    path = Path(path)
    with atomic_output(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        for r in records:
            fh.write(json.dumps(r, ensure_ascii=False) + "\n")
    return path


def read_matches(path) -> list[dict]:
    """Read a match table written by ``write_matches``; each line checked for id and status."""
    path = Path(path)
    try:
        lines = path.read_text("utf-8").splitlines()
    except FileNotFoundError as err:
        raise InputError(path, "file not found") from err
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read ({err})") from err
    records = []
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as err:
            raise InputError(path, f"line {lineno}: invalid JSON ({err.msg})") from err
        if not isinstance(rec, dict) or not isinstance(rec.get("id"), str):
            raise InputError(path, f"line {lineno}: not a match record (no string 'id')")
        if rec.get("status") not in ALL_STATUSES:
            raise InputError(path, f"line {lineno}: unknown status {rec.get('status')!r}")
        if rec.get("dataset", "kitml") not in ("kitml", "humanml3d"):
            raise InputError(path, f"line {lineno}: unknown dataset {rec.get('dataset')!r} "
                                   f"(kitml or humanml3d)")
        records.append(rec)
    return records
