"""KIT-ML as preprocessed for TEMOS / Language2Pose: one folder, three files per 5-digit id.

- ``XXXXX_fke.csv``: MMM joint positions, one row per frame at 100 Hz: a frame index, then
  63 columns = 21 joints x (x, y, z), millimetres ("MMM units"), **y up**. The real files
  carry a header row (TEMOS reads them with ``pandas.read_csv(index_col=0)``); header-less
  files are accepted too.
- ``XXXXX_annotations.json``: JSON list of English descriptions (may be empty).
- ``XXXXX_meta.json``: JSON object with at least ``nb_annotations`` (= the list's length).

Every reader raises :class:`contactprep.io.InputError` naming the file and the problem.
Imports nothing of ours but ``InputError`` (the import rule for io/).
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from contactprep.io import InputError, atomic_output, lone_surrogate

KITML_FPS = 100.0
N_JOINTS = 21
N_COLUMNS = 1 + 3 * N_JOINTS  # frame index + 21 x (x, y, z)
FKE_SUFFIX = "_fke.csv"
ANNOTATIONS_SUFFIX = "_annotations.json"
META_SUFFIX = "_meta.json"
# Header written by write_motion; readers only check that a header row is non-numeric.
FKE_HEADER = "frame," + ",".join(f"j{j:02d}_{a}" for j in range(N_JOINTS) for a in "xyz")


@dataclass
class KitmlMotion:
    """One KIT-ML motion. ``joints_mm`` is (T, 21, 3) float32, MMM mm, y up, 100 Hz."""

    id: str
    joints_mm: np.ndarray
    texts: list[str]
    meta: dict = field(default_factory=dict)
    fps: float = KITML_FPS

    @property
    def n_frames(self) -> int:
        return int(self.joints_mm.shape[0])


def paths(kitml_dir, kitml_id: str) -> tuple[Path, Path, Path]:
    """(fke, annotations, meta) paths of one id."""
    d = Path(kitml_dir)
    return (d / f"{kitml_id}{FKE_SUFFIX}", d / f"{kitml_id}{ANNOTATIONS_SUFFIX}",
            d / f"{kitml_id}{META_SUFFIX}")


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _read_text(path: Path) -> str:
    """The file as text, line breaks translated as ``open(path, "r")`` does (through bytes:
    a third of ``Path.read_text``'s time on these small files)."""
    try:
        with open(path, "rb") as fh:
            text = fh.read().decode("utf-8")
        return text.replace("\r\n", "\n").replace("\r", "\n") if "\r" in text else text
    except FileNotFoundError as err:
        raise InputError(path, "file not found") from err
    except UnicodeDecodeError as err:
        raise InputError(path, f"not UTF-8 text ({err.reason} at byte {err.start})") from err
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from err


try:  # compiled at install when a C compiler is there (setup.py); pyarrow's parser otherwise
    from contactprep.io import _fke
except ImportError:
    _fke = None
_ARROW = None  # (pyarrow, pyarrow.csv, options...), built on first use (a dependency)
# Line breaks of str.splitlines other than "\n" and "\r" (which pyarrow also breaks on).
_ODD_BREAKS = "\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"


def _arrow():
    global _ARROW
    if _ARROW is None:
        import pyarrow as pa  # imported here: match and most stages never parse a CSV
        import pyarrow.csv as pacsv

        _ARROW = (pa, pacsv,
                  pacsv.ReadOptions(use_threads=False, autogenerate_column_names=True,
                                    block_size=1 << 22),
                  pacsv.ParseOptions(quote_char=False, double_quote=False,
                                     escape_char=False, newlines_in_values=False),
                  pacsv.ConvertOptions(
                      column_types={f"f{i}": pa.float64() for i in range(N_COLUMNS)},
                      null_values=[], strings_can_be_null=False,
                      quoted_strings_can_be_null=False))
    return _ARROW


def _read_fke_fast(path: Path):
    """``read_fke``'s fast paths: the compiled parser of plain decimal rows (``_fke.c``, built
    at install; a 313 kB file read in 0.37 ms, 1/4.1 of the pyarrow path's 1.54 ms,
    benchmarks/kitml_parse.py, 2026-12-24), else
    pyarrow's CSV parser (strict, single-threaded, ~1.4x numpy's ``loadtxt`` on these
    files). All round as a correctly rounded float64 parse cast to float32, so the result is
    bit-equal whichever reads it. Returns None whenever the file is not plainly valid (any
    parse error, odd line breaks, too few rows, NaN/Inf/float32 overflow): the numpy path
    then decides and words the InputError exactly as before.
    """
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError:
        return None
    end = data.find(b"\n")
    try:
        first = data[:end].decode("utf-8") if end >= 0 else ""
    except UnicodeDecodeError:
        return None
    # The header rule of the numpy path, on a first line both parsers see as one line.
    if not first.strip() or "\r" in first[:-1] or any(c in first for c in _ODD_BREAKS):
        return None
    header = not _is_number(first.split(",")[0].strip() or "x")
    start = end + 1 if header else 0
    if _fke is not None:
        # Room for as many rows as the bytes could hold (a row is at least 64 one-character
        # cells, 63 commas and a line break): cheaper than counting the line breaks.
        out = np.empty(((len(data) - start) // (2 * N_COLUMNS - 1) + 1, N_COLUMNS - 1), dtype=np.float32)
        n = _fke.parse_into(memoryview(data)[start:], out, N_COLUMNS)
        if n >= 2:
            return out[:n].reshape(n, N_JOINTS, 3).copy()
    pa, pacsv, read_opts, parse_opts, convert_opts = _arrow()
    body = pa.py_buffer(data)[start:]
    try:
        table = pacsv.read_csv(pa.BufferReader(body), read_options=read_opts,
                               parse_options=parse_opts, convert_options=convert_opts)
    except Exception:  # pyarrow.ArrowInvalid and friends: let numpy name the problem
        return None
    n = table.num_rows
    if n < 2 or table.num_columns != N_COLUMNS:
        return None
    out = np.empty((n, N_COLUMNS - 1), dtype=np.float32)
    with np.errstate(over="ignore", invalid="ignore"):
        for j in range(1, N_COLUMNS):
            col = table.column(j)
            if col.null_count:
                return None
            out[:, j - 1] = col.to_numpy()
        top = np.abs(out).max()
    if not top < np.finfo(np.float32).max:  # NaN, Inf or beyond float32: numpy path's message
        return None
    return out.reshape(n, N_JOINTS, 3)


def read_fke(path) -> np.ndarray:
    """Read an ``_fke.csv``. Returns (T, 21, 3) float32, MMM millimetres, y up, T >= 2."""
    path = Path(path)
    fast = _read_fke_fast(path)
    if fast is not None:
        return fast
    numbered = [(n, ln) for n, ln in enumerate(_read_text(path).splitlines(), start=1) if ln.strip()]
    if numbered and not _is_number(numbered[0][1].split(",")[0].strip() or "x"):
        numbered = numbered[1:]  # header row
    lines = [ln for _, ln in numbered]
    if len(lines) < 2:
        raise InputError(path, f"{len(lines)} frame(s); a motion needs at least 2")
    try:
        data = np.loadtxt(lines, delimiter=",", dtype=np.float64, ndmin=2)
    except ValueError as err:
        # numpy names the row and the cell; keep its words, with the row as a line of the file
        raise InputError(path, f"malformed CSV: {_file_line(str(err), [n for n, _ in numbered])}") from err
    if data.shape[1] != N_COLUMNS:
        raise InputError(path, f"{data.shape[1]} columns per row, expected {N_COLUMNS} "
                               f"(frame index + 21 joints x 3)")
    joints = data[:, 1:]
    bad = ~np.isfinite(joints)
    if bad.any():
        row = int(np.argwhere(bad)[0, 0])
        raise InputError(path, f"non-finite joint coordinate (NaN/Inf) on line {numbered[row][0]}")
    if np.abs(joints).max() > np.finfo(np.float32).max:
        raise InputError(path, "joint coordinate too large for float32")
    return joints.reshape(-1, N_JOINTS, 3).astype(np.float32)


def _file_line(message: str, line_of: list) -> str:
    """numpy's loadtxt message with its row (of the lines it was given: 0-based for a cell
    it cannot convert, 1-based for a row of another length) as the file's line number."""
    m = re.search(r" at row (\d+), column (\d+)", message)
    if m and int(m.group(1)) < len(line_of):
        return (f"{message[:m.start()]} on line {line_of[int(m.group(1))]}, cell "
                f"{m.group(2)}{message[m.end():]}")
    m = re.search(r" at row (\d+); use `usecols`.*", message)
    if m and 1 <= int(m.group(1)) <= len(line_of):
        return f"{message[:m.start()]} on line {line_of[int(m.group(1)) - 1]}"
    return message


def count_fke_frames(path) -> int:
    """Number of frames of an ``_fke.csv`` without parsing the numbers.

    Checks only what is cheap: the file reads, the first data row has 64 numeric cells,
    there are at least 2 rows, every row has 64 cells and no character a finite number
    cannot hold (a bad row deep in the file is found here, not only when labelling). Only
    when one of those fails is the file parsed, by ``read_fke``, for its exact message and
    its count (lines broken by a lone \r or \f are counted as it counts them). An empty cell
    or a number too large for a float (1e999) passes here and is refused when labelling:
    finding them costs as much as parsing.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError as err:
        raise InputError(path, "file not found") from err
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from err
    if b"\r" in data and data.count(b"\r") != data.count(b"\r\n"):
        # A lone \r, which read_fke's str.splitlines also breaks lines at: count its way, or
        # the two disagree on the length. (\v, \f, \x1c-\x1e in the rows are not number
        # bytes: the check below hands those files to read_fke too.)
        return len(read_fke(path))
    lines = [ln for ln in data.split(b"\n") if ln.strip()]  # same rule as read_fke
    try:
        first = [ln.decode("utf-8") for ln in lines[:2]]
    except UnicodeDecodeError as err:
        raise InputError(path, "not UTF-8 text") from err
    header = bool(first) and not _is_number(first[0].split(",")[0].strip() or "x")
    n_frames = len(lines) - int(header)
    if n_frames < 2:  # (or rows broken by \f alone): read_fke's count, or its message
        return len(read_fke(path))
    cells = first[int(header)].strip().split(",")
    if len(cells) != N_COLUMNS or not all(_is_number(c) for c in cells):
        raise InputError(path, f"first data row has {len(cells)} cells (or non-numeric ones), "
                               f"expected {N_COLUMNS} numbers")
    # Every other row, still without parsing numbers: the comma count, and no character a
    # finite number cannot contain (this also catches nan/inf). On a hit the full parser
    # names the row and the cell.
    body = lines[int(header):]
    start = data.find(body[0])
    if any(ln.count(b",") != N_COLUMNS - 1 for ln in body) or \
            data[start:].translate(None, _NUMBER_BYTES):
        return len(read_fke(path))  # raises, naming the row; else its own count
    return n_frames


_NUMBER_BYTES = b"0123456789eE+-.,\r\n\t "  # every byte a row of finite numbers may hold


def _read_json(path: Path):
    try:
        return json.loads(_read_text(path))
    except json.JSONDecodeError as err:
        raise InputError(path, f"invalid JSON ({err.msg} at line {err.lineno})") from err
    except (ValueError, RecursionError) as err:  # a 5000-digit number, lists nested 10^5 deep
        raise InputError(path, f"unreadable JSON ({type(err).__name__}: {str(err)[:120]})") from None


def read_annotations(path) -> list[str]:
    """Read an ``_annotations.json``: a JSON list of strings (possibly empty)."""
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, list):
        raise InputError(path, f"expected a JSON list of strings, got {type(data).__name__}")
    for i, item in enumerate(data):
        if not isinstance(item, str):
            raise InputError(path, f"item {i} is {type(item).__name__}, expected a string")
        at = lone_surrogate(item)
        if at is not None:
            raise InputError(path, f"item {i} is not valid Unicode (a lone surrogate "
                                   f"{item[at]!r} at character {at})")
    return data


def read_meta(path) -> dict:
    """Read a ``_meta.json``: a JSON object with an integer ``nb_annotations`` >= 0."""
    path = Path(path)
    data = _read_json(path)
    if not isinstance(data, dict):
        raise InputError(path, f"expected a JSON object, got {type(data).__name__}")
    nb = data.get("nb_annotations")
    if nb is None:
        raise InputError(path, "missing key 'nb_annotations'")
    if isinstance(nb, bool) or not isinstance(nb, int) or nb < 0:
        raise InputError(path, f"nb_annotations is {nb!r}, expected an integer >= 0")
    return data


def read_texts(kitml_dir, kitml_id: str) -> tuple[list[str], dict]:
    """Annotations and meta of one id, cross-checked (``nb_annotations`` = list length)."""
    return _read_texts(*paths(kitml_dir, kitml_id)[1:])


def _read_texts(ann_path: Path, meta_path: Path) -> tuple[list[str], dict]:
    texts = read_annotations(ann_path)
    meta = read_meta(meta_path)
    if meta["nb_annotations"] != len(texts):
        raise InputError(meta_path, f"nb_annotations is {meta['nb_annotations']} but "
                                    f"{ann_path.name} holds {len(texts)} description(s)")
    return texts, meta


def read_motion(kitml_dir, kitml_id: str) -> KitmlMotion:
    """Read all three files of one id. ``joints_mm`` (T, 21, 3) float32 mm, y up."""
    fke_path, ann_path, meta_path = paths(kitml_dir, kitml_id)
    texts, meta = _read_texts(ann_path, meta_path)
    return KitmlMotion(id=kitml_id, joints_mm=read_fke(fke_path), texts=texts, meta=meta)


def list_ids(kitml_dir) -> list[str]:
    """Sorted ids that have an ``_fke.csv`` in ``kitml_dir`` (temporary files ignored)."""
    d = Path(kitml_dir)
    if not d.is_dir():
        raise InputError(d, "KIT-ML folder not found")
    ids = []
    for entry in os.scandir(d):
        name = entry.name
        if name.endswith(FKE_SUFFIX) and not name.startswith("."):
            ids.append(name[: -len(FKE_SUFFIX)])
    return sorted(ids)


def _write_atomic(path: Path, write) -> None:
    """Write through ``write(fh)`` to a hidden temporary file beside ``path``, then rename."""
    with atomic_output(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        write(fh)


def write_motion(kitml_dir, kitml_id: str, joints_mm, texts, meta=None) -> Path:
    """Write one motion in the KIT-ML layout (used by ``synth`` and tests). Returns the fke path.

    ``joints_mm`` (T, 21, 3) MMM mm y up. ``meta`` gets ``nb_annotations = len(texts)`` unless it
    already has one (tests write inconsistent metas on purpose). Annotations and meta are written
    before the fke file, so ``list_ids`` never sees a half-written motion.
    """
    joints = np.asarray(joints_mm, dtype=np.float32)
    if joints.ndim != 3 or joints.shape[1:] != (N_JOINTS, 3):
        raise ValueError(f"joints_mm must be (T, 21, 3), got {joints.shape}")
    texts = list(texts)
    if not all(isinstance(t, str) for t in texts):
        raise ValueError("texts must be strings")
    meta = dict(meta or {})
    meta.setdefault("nb_annotations", len(texts))
    fke_path, ann_path, meta_path = paths(kitml_dir, kitml_id)
    _write_atomic(ann_path, lambda fh: json.dump(texts, fh, ensure_ascii=False))
    _write_atomic(meta_path, lambda fh: json.dump(meta, fh, ensure_ascii=False, indent=1))
    flat = joints.reshape(len(joints), -1)
    # 9 significant digits round-trip float32 exactly.
    row_fmt = "%d," + ",".join(["%.9g"] * (3 * N_JOINTS))

    def write_fke(fh):
        fh.write(FKE_HEADER + "\n")
        for i, row in enumerate(flat.tolist()):
            fh.write(row_fmt % (i, *row) + "\n")

    _write_atomic(fke_path, write_fke)
    return fke_path
