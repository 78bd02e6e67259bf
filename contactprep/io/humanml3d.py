"""HumanML3D's files: its ``index.csv`` and its 263-dim motion vectors (``new_joint_vecs``).

``index.csv`` (HumanML3D, ``raw_pose_processing``) has the header
``source_path,start_frame,end_frame,new_name``, one motion a row, e.g.
``./pose_data/KIT/3/kick_high_left02_poses.npy,0,117,000000.npy``. Its frame numbers are
Python slice bounds (a negative end counts from the end, as ``data[start:end]`` does).
Every problem raises :class:`contactprep.io.InputError` naming the file and the row.
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from contactprep.io import InputError

INDEX_COLUMNS = ("source_path", "start_frame", "end_frame", "new_name")
VEC_DIM = 263


@dataclass(frozen=True)
class IndexRow:
    source_path: str   # as written, e.g. "./pose_data/KIT/3/kick_high_left02_poses.npy"
    start_frame: int
    end_frame: int
    new_name: str      # without ".npy", e.g. "000000"
    line: int          # line number in the file (for messages)


def parse_index(text: str, source: str) -> list[IndexRow]:
    """Rows of an index.csv text; InputError (``source`` named) for a malformed file."""
    try:
        return _parse_index(text, source)
    except csv.Error as err:  # a cell over csv's field limit, a NUL byte, ...
        raise InputError(source, f"malformed CSV ({err})") from None


def _parse_index(text: str, source: str) -> list[IndexRow]:
    reader = csv.reader(io.StringIO(text))
    try:
        header = tuple(c.strip() for c in next(reader))
    except StopIteration:
        raise InputError(source, "index is empty") from None
    if header != INDEX_COLUMNS:
        raise InputError(source, f"header is {header}, expected {INDEX_COLUMNS}")
    rows, names = [], {}
    for lineno, cells in enumerate(reader, start=2):
        if not cells or all(not c.strip() for c in cells):
            continue
        if len(cells) != len(INDEX_COLUMNS):
            raise InputError(source, f"line {lineno}: {len(cells)} columns, expected 4")
        src, start, end, name = (c.strip() for c in cells)
        try:
            start_i, end_i = int(start), int(end)
        except ValueError:
            raise InputError(source, f"line {lineno}: start/end frames {start!r}, {end!r} are "
                                     f"not integers") from None
        stem = name[:-4] if name.endswith(".npy") else name
        if not stem or "/" in stem or "\\" in stem or stem.startswith("."):
            raise InputError(source, f"line {lineno}: new_name {name!r} is not a file name")
        if stem in names:
            raise InputError(source, f"line {lineno}: new_name {name!r} already on line "
                                     f"{names[stem]}")
        names[stem] = lineno
        rows.append(IndexRow(src, start_i, end_i, stem, lineno))
    if not rows:
        raise InputError(source, "index has a header but no rows")
    return rows


def read_index(path) -> list[IndexRow]:
    """Read an index.csv file (see ``parse_index``)."""
    path = Path(path)
    try:
        text = path.read_text("utf-8")
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read ({err})") from err
    return parse_index(text, str(path))


def read_vecs(path) -> np.ndarray:
    """One ``new_joint_vecs/<name>.npy``: a (T, 263) float array, as stored (no pickle)."""
    path = Path(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except (OSError, ValueError, EOFError) as err:
        raise InputError(path, f"not a readable .npy array ({err})") from err
    if arr.ndim != 2 or arr.shape[1] != VEC_DIM or arr.dtype.kind != "f":
        raise InputError(path, f"holds {arr.dtype} {arr.shape}, expected (T, {VEC_DIM}) floats")
    return arr
