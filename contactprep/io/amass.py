"""AMASS sequences: the SMPL+H G release (``*_poses.npz``) and the SMPL-X G one (``*_stageii.npz``).

SMPL+H G keys: ``poses`` (T, 156) axis-angle (0:3 root, 3:66 body, 66:156 hands), ``trans``
(T, 3) metres z up, ``betas`` (n,), ``gender`` (str or bytes), ``mocap_framerate``, ``dmpls``.
SMPL-X G keys: the same with 165-dim ``poses`` (jaw and eyes added) and ``mocap_frame_rate``.
Plain SMPL (72-dim poses, 24 joints) is refused: its joints 22/23 are hands, not the SMPL-H
hand chains, and every later stage needs the SMPL-H body model.

The npz is read member by member straight from the zip (never ``np.load`` of the whole
archive), always without pickle: ``sequence_info`` parses only the ``.npy`` header of the pose
array, which also lets a header that declares more data than the member holds be refused
before anything is allocated. Every problem raises :class:`contactprep.io.InputError`.
"""
from __future__ import annotations

import io
import math
import os
import re
import struct
import tokenize
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from contactprep.io import InputError, atomic_output

try:  # zlib-ng's CRC-32 runs ~4x zlib's (SIMD folding): the same checksum, so the same checks
    from zlib_ng.zlib_ng import crc32 as _crc32
except ImportError:  # a platform without its wheel: zlib's, slower
    from zlib import crc32 as _crc32

LAYOUT_BY_WIDTH = {156: "smplh", 165: "smplx"}
WIDTH_BY_LAYOUT = {v: k for k, v in LAYOUT_BY_WIDTH.items()}
FPS_KEYS = ("mocap_framerate", "mocap_frame_rate")  # SMPL+H G, SMPL-X G
GENDERS = ("male", "female", "neutral")
MAX_FPS = 1000.0  # above any mocap system in AMASS; larger values are corrupt metadata
_CHUNK_BYTES = 1 << 22
_MAX_DEFLATE_RATIO = 1100  # deflate expands at most ~1032x: larger claims are corrupt

# Errors the zip/npy layers raise on truncated or corrupt archives (numpy's header parser:
# SyntaxError, or tokenize's TokenError for an unclosed bracket; np.dtype: TypeError for
# a damaged descr such as '<f9').
_CORRUPT = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError,
            NotImplementedError, RuntimeError, SyntaxError, OverflowError, tokenize.TokenError,
            TypeError)


@dataclass
class AmassSequence:
    """One AMASS sequence. ``poses`` (T, 156|165) float64, ``trans`` (T, 3) float64 metres z up,
    ``betas`` (n,) float64 (n = 10, 16, 300, ... as stored)."""

    path: str
    poses: np.ndarray
    trans: np.ndarray
    betas: np.ndarray
    gender: str   # 'male' | 'female' | 'neutral'
    fps: float
    layout: str   # 'smplh' | 'smplx'
    stored_gender: str = ""  # see AmassInfo

    @property
    def n_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def num_betas(self) -> int:
        return int(self.betas.shape[0])


@dataclass
class AmassInfo:
    """What ``sequence_info`` learns from the headers and small members only."""

    path: str
    n_frames: int
    fps: float
    gender: str
    layout: str
    num_betas: int = 0
    # 'gender' exactly as stored: text as is, bytes as their repr ("b'male'"), so code that
    # compares the raw value (HumanML3D: bdata['gender'] == 'male') can be reproduced.
    stored_gender: str = ""

    @property
    def seconds(self) -> float:
        return self.n_frames / self.fps


@dataclass
class _Member:
    name: str
    shape: tuple
    fortran: bool
    dtype: np.dtype
    nbytes: int


_IN_MEMORY_BYTES = 1 << 26  # files up to 64 MB are read whole: one read, then memory access


def _open_zip(path: Path, *, whole: bool = False) -> zipfile.ZipFile:
    """The archive; ``whole``: read into memory first when it is small enough (one read
    instead of a seek and read per member header and array)."""
    try:
        if whole and path.stat().st_size <= _IN_MEMORY_BYTES:
            return zipfile.ZipFile(io.BytesIO(path.read_bytes()))
        return zipfile.ZipFile(path)
    except FileNotFoundError as err:
        raise InputError(path, "file not found") from err
    except IsADirectoryError as err:
        raise InputError(path, "is a directory, not an .npz file") from err
    except (zipfile.BadZipFile, NotImplementedError) as err:  # NotImplementedError: a zip
        # feature np.savez never writes ("zip file version 17.3": a damaged version field)
        raise InputError(path, f"not a valid .npz (zip) file, truncated or corrupt ({err})") from err
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from err


def _archive_size(zf: zipfile.ZipFile) -> int | None:
    """The archive's size in bytes (None when it is not a plain file or a memory buffer)."""
    fp = zf.fp
    if isinstance(fp, io.BytesIO):
        return fp.getbuffer().nbytes
    try:
        return os.fstat(fp.fileno()).st_size
    except (AttributeError, OSError, ValueError):
        return None


def _keys(zf: zipfile.ZipFile) -> set[str]:
    return {n[:-4] for n in zf.namelist() if n.endswith(".npy")}


# The header np.save writes (format 1.0, keys in this order, simple dtypes): parsed with one
# regular expression instead of numpy's ast.literal_eval, 0.07 of its time per member. Any
# other header (other spacing, a structured dtype, ...) goes to numpy's own parser.
_NPY_HEADER = re.compile(rb"\{'descr': '([<>|=][biufcSU]\d{1,3})', 'fortran_order': (True|False), "
                         rb"'shape': \((|\d+,|\d+(?:, \d+)+)\), \} *\n")
_DTYPES: dict = {}


def _header_1_0(fh):
    """(shape, fortran, dtype) of a format 1.0 header, the stream just after the magic."""
    size = fh.read(2)
    if len(size) == 2:
        header = fh.read(struct.unpack("<H", size)[0])
        m = _NPY_HEADER.fullmatch(header)
        if m is not None:
            return _matched_header(m)
        size += header
    return np.lib.format.read_array_header_1_0(io.BytesIO(size))


def _matched_header(m: re.Match) -> tuple:
    """(shape, fortran, dtype) from a match of _NPY_HEADER."""
    descr, fortran, dims = m.groups()
    dtype = _DTYPES.get(descr)
    if dtype is None:
        dtype = _DTYPES.setdefault(descr, np.dtype(descr.decode("ascii")))
    return tuple(int(d) for d in dims.split(b",") if d.strip()), fortran == b"True", dtype


def _header(fh, path: Path, key: str, zinfo: zipfile.ZipInfo) -> _Member:
    """Parse a member's .npy header from an open stream; refuse impossible declarations."""
    try:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = _header_1_0(fh)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise InputError(path, f"{key!r}: unsupported .npy format version {version}")
        header_len = fh.tell()
    except InputError:
        raise
    except _CORRUPT as err:
        raise InputError(path, f"{key!r}: unreadable array header ({err})") from err
    if dtype.hasobject:
        raise InputError(path, f"{key!r} holds Python objects (pickle); refused")
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes > zinfo.file_size - header_len:
        raise InputError(path, f"{key!r}: header declares {shape} {dtype} ({nbytes} bytes) but the "
                               f"archive member holds {zinfo.file_size - header_len}: corrupt")
    return _Member(key, tuple(shape), bool(fortran), dtype, nbytes)


def _check_sizes(zf: zipfile.ZipFile, path: Path, key: str, zinfo: zipfile.ZipInfo) -> None:
    """Refuse a zip entry whose sizes cannot be true, before reading it: the sizes bound
    every later allocation, so a lying directory must not reach ``read``."""
    archive = _archive_size(zf)
    if archive is None:
        return  # not a plain file: nothing to compare with
    if zinfo.header_offset + zinfo.compress_size > archive:
        raise InputError(path, f"{key!r}: the zip entry claims {zinfo.compress_size} bytes but the "
                               f"file holds {archive}: truncated or corrupt")
    if zinfo.compress_type == zipfile.ZIP_STORED and zinfo.file_size != zinfo.compress_size:
        raise InputError(path, f"{key!r}: stored zip entry with two different sizes: corrupt")
    if zinfo.file_size > _MAX_DEFLATE_RATIO * zinfo.compress_size + (1 << 16):
        raise InputError(path, f"{key!r}: the zip entry claims {zinfo.file_size} bytes from "
                               f"{zinfo.compress_size} compressed (deflate cannot): corrupt")


def _entry(zf: zipfile.ZipFile, path: Path, key: str) -> zipfile.ZipInfo:
    """The zip entry of array ``key``, its sizes checked (KeyError when it is missing)."""
    zinfo = zf.getinfo(f"{key}.npy")
    _check_sizes(zf, path, key, zinfo)
    return zinfo


def _member_header(zf: zipfile.ZipFile, path: Path, key: str) -> _Member:
    try:
        zinfo = _entry(zf, path, key)
        try:  # an uncompressed member: its header straight from the archive
            stored = _stored_prefix(zf, path, key, zinfo)
        except InputError:
            stored = None  # a header longer than the prefix, or a bad one: zipfile decides
        if stored is not None:
            return stored[1]
        with zf.open(zinfo) as fh:
            return _header(fh, path, key, zinfo)
    except InputError:
        raise
    except _CORRUPT as err:
        raise InputError(path, f"{key!r}: cannot read ({err})") from err


_HEADER_PREFIX = 4096  # bytes read for a member's .npy header (numpy writes 128)


def _stored_data_start(zf: zipfile.ZipFile, zinfo: zipfile.ZipInfo) -> int | None:
    """Where an uncompressed, unencrypted member's bytes start in the archive, from its
    local header (checked against the directory's name); None for any other member or any
    oddity, so that the caller takes zipfile's own path and its precise errors."""
    if zinfo.compress_type != zipfile.ZIP_STORED or zinfo.flag_bits & 0x1:
        return None
    fp = zf.fp
    try:
        fp.seek(zinfo.header_offset)
        local = fp.read(zipfile.sizeFileHeader)
        if len(local) != zipfile.sizeFileHeader:
            return None
        fields = struct.unpack(zipfile.structFileHeader, local)
        if fields[0] != zipfile.stringFileHeader:
            return None
        n_name, n_extra = fields[zipfile._FH_FILENAME_LENGTH], fields[zipfile._FH_EXTRA_FIELD_LENGTH]
        if fp.read(n_name) != zinfo.orig_filename.encode("utf-8" if zinfo.flag_bits & 0x800
                                                          else "cp437"):
            return None
    except _CORRUPT:
        return None
    return zinfo.header_offset + zipfile.sizeFileHeader + n_name + n_extra


def _stored_prefix(zf: zipfile.ZipFile, path: Path, key: str, zinfo: zipfile.ZipInfo):
    """(the first bytes of an uncompressed member, its parsed .npy header, the header's
    length) with the archive positioned just after those bytes; None for any other member.
    Raises what ``_header`` raises (a header longer than the prefix included)."""
    start = _stored_data_start(zf, zinfo)
    if start is None:
        return None
    zf.fp.seek(start)
    prefix = zf.fp.read(min(zinfo.file_size, _HEADER_PREFIX))
    head = io.BytesIO(prefix)
    m = _header(head, path, key, zinfo)
    return prefix, m, head.tell()


def _read_stored(zf: zipfile.ZipFile, path: Path, key: str, zinfo: zipfile.ZipInfo):
    """Fast path of ``_read_member`` for an uncompressed member (what np.savez writes):
    read the array straight from the member's data offset into its final buffer (one copy
    instead of zipfile's chunked reads, join and ``.copy()``), then check the zip CRC-32 over
    the whole member as zipfile does. Returns None whenever anything is unusual (compressed
    or encrypted member, short read, bad CRC, odd header), so that ``_read_member``'s zipfile
    path reads it again and raises its precise InputError.
    """
    fp = zf.fp
    try:
        stored = _stored_prefix(zf, path, key, zinfo)
        if stored is None:
            return None
        prefix, m, start = stored
        size = zinfo.file_size
        if start + m.nbytes > size:
            return None
        buf = np.empty(m.nbytes, dtype=np.uint8)
        have = min(len(prefix) - start, m.nbytes)
        buf[:have] = np.frombuffer(prefix, dtype=np.uint8, count=have, offset=start)
        if have < m.nbytes and fp.readinto(memoryview(buf)[have:]) != m.nbytes - have:
            return None
        tail = prefix[start + have:] + fp.read(size - len(prefix) - (m.nbytes - have))
        if start + m.nbytes + len(tail) != size:
            return None
        crc = _crc32(tail, _crc32(buf, _crc32(prefix[:start])))
        if crc != zinfo.CRC:
            return None
    except (InputError, *_CORRUPT):
        return None
    return buf.view(m.dtype).reshape(m.shape, order="F" if m.fortran else "C")


def _read_member(zf: zipfile.ZipFile, path: Path, key: str) -> np.ndarray:
    """Read one array (header checked first, so a lying header allocates nothing)."""
    try:
        zinfo = _entry(zf, path, key)
        arr = _read_stored(zf, path, key, zinfo)
        if arr is not None:
            return arr
        with zf.open(zinfo) as fh:
            m = _header(fh, path, key, zinfo)
            raw = fh.read(m.nbytes)
            fh.read()  # to the end, so the zip CRC is checked
    except InputError:
        raise
    except _CORRUPT as err:
        raise InputError(path, f"{key!r}: truncated or corrupt data ({err})") from err
    if len(raw) != m.nbytes:
        raise InputError(path, f"{key!r}: truncated ({len(raw)} of {m.nbytes} bytes)")
    arr = np.frombuffer(raw, dtype=m.dtype)
    return arr.reshape(m.shape, order="F" if m.fortran else "C").copy()


def _stream_finite(zf: zipfile.ZipFile, path: Path, key: str) -> None:
    """Check every value of a float array is finite, reading it in bounded chunks."""
    try:
        zinfo = _entry(zf, path, key)
        with zf.open(zinfo) as fh:
            m = _header(fh, path, key, zinfo)
            step = max(m.dtype.itemsize, _CHUNK_BYTES // m.dtype.itemsize * m.dtype.itemsize)
            left = m.nbytes
            while left > 0:
                raw = fh.read(min(step, left))
                if not raw or len(raw) % m.dtype.itemsize:
                    raise InputError(path, f"{key!r}: truncated data")
                if not np.isfinite(np.frombuffer(raw, dtype=m.dtype)).all():
                    raise InputError(path, f"{key!r} contains NaN or Inf")
                left -= len(raw)
            fh.read()
    except InputError:
        raise
    except _CORRUPT as err:
        raise InputError(path, f"{key!r}: truncated or corrupt data ({err})") from err


def _require(keys: set[str], path: Path, key: str) -> None:
    if key not in keys:
        raise InputError(path, f"missing key {key!r} (keys present: {sorted(keys)})")


def _fps_key(keys: set[str], path: Path) -> str:
    for k in FPS_KEYS:
        if k in keys:
            return k
    raise InputError(path, f"missing frame rate key ('mocap_framerate' or 'mocap_frame_rate'); "
                           f"keys present: {sorted(keys)}")


def _check_poses(m: _Member, path: Path) -> tuple[int, str]:
    if m.dtype.kind != "f":
        raise InputError(path, f"'poses' has dtype {m.dtype}, expected floating point")
    if len(m.shape) != 2:
        raise InputError(path, f"'poses' has shape {m.shape}, expected (T, 156) or (T, 165)")
    n, width = m.shape
    if width not in LAYOUT_BY_WIDTH:
        hint = " (plain SMPL, 24 joints; SMPL+H or SMPL-X needed)" if width == 72 else ""
        raise InputError(path, f"'poses' has width {width}{hint}, expected 156 (SMPL+H) "
                               f"or 165 (SMPL-X)")
    if n < 2:
        raise InputError(path, f"{n} frame(s); a sequence needs at least 2")
    return n, LAYOUT_BY_WIDTH[width]


def _check_trans(m: _Member, path: Path, n: int) -> None:
    if m.dtype.kind != "f":
        raise InputError(path, f"'trans' has dtype {m.dtype}, expected floating point")
    if m.shape != (n, 3):
        raise InputError(path, f"'trans' has shape {m.shape}, expected ({n}, 3) like 'poses'")


def _as_fps(value: np.ndarray, path: Path, key: str) -> float:
    if value.size != 1 or value.dtype.kind not in "fiu":
        raise InputError(path, f"{key!r} is {value.dtype} of shape {value.shape}, expected a number")
    fps = float(value.reshape(()))
    if not math.isfinite(fps) or fps <= 0 or fps > MAX_FPS:
        raise InputError(path, f"frame rate {key}={fps!r} is not in (0, {MAX_FPS:g}]")
    return fps


def _stored_gender(value: np.ndarray) -> str:
    g = value.reshape(()).item()
    return repr(g) if isinstance(g, bytes) else str(g)


def _as_gender(value: np.ndarray, path: Path) -> str:
    if value.size != 1 or value.dtype.kind not in "SU":
        raise InputError(path, f"'gender' is {value.dtype} of shape {value.shape}, expected a string")
    g = value.reshape(()).item()
    if isinstance(g, bytes):
        try:
            g = g.decode("utf-8")
        except UnicodeDecodeError as err:
            raise InputError(path, f"'gender' bytes {g!r} are not text") from err
    g = g.strip().strip("\x00").lower()
    if g not in GENDERS:
        raise InputError(path, f"unknown gender {g!r}, expected one of {GENDERS}")
    return g


def _as_betas(value: np.ndarray, path: Path) -> np.ndarray:
    if value.ndim == 2 and value.shape[0] == 1:
        value = value[0]  # some exports keep a batch axis
    if value.ndim != 1 or value.size == 0 or value.dtype.kind not in "fiu":
        raise InputError(path, f"'betas' is {value.dtype} of shape {value.shape}, "
                               f"expected a 1-D numeric array")
    betas = value.astype(np.float64)
    if not np.isfinite(betas).all():
        raise InputError(path, "'betas' contains NaN or Inf")
    return betas


def _read_small_members(zf, path: Path):
    """Checks every key and header, reads the small members:
    (T, layout, fps, gender, betas, stored gender)."""
    keys = _keys(zf)
    for key in ("poses", "trans", "betas", "gender"):
        _require(keys, path, key)
    fps_key = _fps_key(keys, path)
    n, layout = _check_poses(_member_header(zf, path, "poses"), path)
    _check_trans(_member_header(zf, path, "trans"), path, n)
    fps = _as_fps(_read_member(zf, path, fps_key), path, fps_key)
    raw_gender = _read_member(zf, path, "gender")
    gender = _as_gender(raw_gender, path)
    betas = _as_betas(_read_member(zf, path, "betas"), path)
    return n, layout, fps, gender, betas, _stored_gender(raw_gender)


# --- read_sequence's direct path: the archive np.savez writes, read with pread --------------
# zipfile builds a ZipInfo per member and reads through seek/read on a buffer copy of the
# file; for the common archive (every member stored, no comment, no zip64 records) the
# central directory is a few hundred bytes at the end, and each array can be read straight
# into its final buffer. ~0.25 ms less a sequence of 440 frames. Anything unusual returns
# None and the zipfile path reads the file again and words the error.
_EOCD = struct.Struct(zipfile.structEndArchive)
_CDIR = struct.Struct(zipfile.structCentralDir)
_LOCAL = struct.Struct(zipfile.structFileHeader)
_DIRECT = hasattr(os, "pread") and hasattr(os, "preadv")  # not on Windows


def _direct_directory(fd: int, size: int):
    """{member name: (local header offset, size, CRC-32, name bytes)} and the directory's
    offset, or None unless every member is stored and the layout is the plain one."""
    n = min(size, _HEADER_PREFIX)
    tail = os.pread(fd, n, size - n)
    if len(tail) != n or n < _EOCD.size:
        return None
    sig, disk, cd_disk, n_here, n_all, cd_size, cd_off, comment = _EOCD.unpack_from(tail, n - _EOCD.size)
    if (sig != zipfile.stringEndArchive or disk or cd_disk or n_here != n_all or comment
            or cd_off + cd_size != size - _EOCD.size or cd_size > n - _EOCD.size
            or tail[n - _EOCD.size - 20: n - _EOCD.size - 16] == zipfile.stringEndArchive64Locator):
        return None
    cd = tail[n - _EOCD.size - cd_size: n - _EOCD.size]
    members, pos = {}, 0
    for _ in range(n_all):
        if pos + _CDIR.size > len(cd):
            return None
        f = _CDIR.unpack_from(cd, pos)
        flags, method, crc, csize, usize, n_name, n_extra, n_comment, offset = (
            f[5], f[6], f[9], f[10], f[11], f[12], f[13], f[14], f[18])
        # stored, not encrypted nor patched, no zip64 sizes
        if (f[0] != zipfile.stringCentralDir or method != zipfile.ZIP_STORED or flags & 0x61
                or f[3] > zipfile.MAX_EXTRACT_VERSION or csize != usize or 0xFFFFFFFF in (usize, offset)):
            return None
        raw = cd[pos + _CDIR.size: pos + _CDIR.size + n_name]
        try:
            name = raw.decode("utf-8" if flags & 0x800 else "cp437")
        except UnicodeDecodeError:
            return None
        extra, at = cd[pos + _CDIR.size + n_name: pos + _CDIR.size + n_name + n_extra], 0
        while len(extra) - at >= 4:  # the framing zipfile checks (no zip64 field is used)
            at += 4 + struct.unpack_from("<H", extra, at + 2)[0]
        if name in members or at > len(extra) or "\x00" in name:  # zipfile cuts names at NUL
            return None
        members[name] = (offset, usize, crc, raw)
        pos += _CDIR.size + n_name + n_extra + n_comment
    return (members, cd_off) if pos == cd_size else None


def _direct_array(fd: int, entry: tuple, end: int):
    """One stored member's array, read into its own buffer and CRC-checked; None when
    anything is unusual."""
    offset, usize, crc, raw = entry
    first = os.pread(fd, min(end - offset, _LOCAL.size + len(raw) + 64 + _HEADER_PREFIX), offset)
    if len(first) < _LOCAL.size:
        return None
    f = _LOCAL.unpack_from(first)
    rel = _LOCAL.size + f[zipfile._FH_FILENAME_LENGTH] + f[zipfile._FH_EXTRA_FIELD_LENGTH]
    if (f[0] != zipfile.stringFileHeader or first[_LOCAL.size: _LOCAL.size + len(raw)] != raw
            or f[zipfile._FH_FILENAME_LENGTH] != len(raw) or offset + rel + usize > end):
        return None
    head = first[rel: rel + usize]
    if head[:8] != b"\x93NUMPY\x01\x00" or len(head) < 10:
        return None
    n_head = 10 + struct.unpack_from("<H", head, 8)[0]
    m = _NPY_HEADER.fullmatch(head, 10, n_head)
    if m is None:
        return None
    shape, fortran, dtype = _matched_header(m)
    nbytes = math.prod(shape) * dtype.itemsize
    if dtype.hasobject or n_head + nbytes > usize:
        return None
    buf = np.empty(nbytes, dtype=np.uint8)
    have = min(len(head) - n_head, nbytes)
    buf[:have] = np.frombuffer(head, dtype=np.uint8, count=have, offset=n_head)
    start = offset + rel + n_head
    if have < nbytes and os.preadv(fd, [memoryview(buf)[have:]], start + have) != nbytes - have:
        return None
    rest = usize - n_head - nbytes  # bytes after the array (numpy writes none)
    trailing = head[n_head + nbytes:] if have == nbytes else b""
    if len(trailing) < rest:
        trailing = os.pread(fd, rest, start + nbytes)
    if len(trailing) != rest or _crc32(trailing, _crc32(buf, _crc32(head[:n_head]))) != crc:
        return None
    return buf.view(dtype).reshape(shape, order="F" if fortran else "C")


def _read_sequence_direct(path: Path):
    """``read_sequence``'s result through the direct path, or None (the zipfile path decides).
    The same members, the same checks in the same order, the same values."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        found = _direct_directory(fd, os.fstat(fd).st_size)
        if found is None:
            return None
        members, end = found
        keys = {n[:-4] for n in members if n.endswith(".npy")}
        if not {"poses", "trans", "betas", "gender"} <= keys:
            return None
        arrays = {}
        for key in ("poses", "trans", _fps_key(keys, path), "gender", "betas"):
            arrays[key] = _direct_array(fd, members[key + ".npy"], end)
            if arrays[key] is None:
                return None
    except (InputError, *_CORRUPT):
        return None
    finally:
        os.close(fd)
    poses, trans = arrays.pop("poses"), arrays.pop("trans")
    try:
        n, layout = _check_poses(_Member("poses", poses.shape, False, poses.dtype, 0), path)
        _check_trans(_Member("trans", trans.shape, False, trans.dtype, 0), path, n)
        raw_gender = arrays.pop("gender")
        betas = _as_betas(arrays.pop("betas"), path)
        (fps_key, fps_value), = arrays.items()
        fps = _as_fps(fps_value, path, fps_key)
        gender = _as_gender(raw_gender, path)
    except InputError:
        return None
    poses = poses.astype(np.float64, copy=False)
    trans = trans.astype(np.float64, copy=False)
    if not (np.isfinite(poses).all() and np.isfinite(trans).all()):
        return None
    return AmassSequence(str(path), poses, trans, betas, gender, fps, layout, _stored_gender(raw_gender))


def sequence_info(path, *, check_values: bool = False) -> AmassInfo:
    """Frame count, frame rate, gender and layout from headers and small members only.

    The pose array is never loaded: its shape comes from the ``.npy`` header. ``trans`` (T, 3) is
    small and checked for NaN/Inf; ``check_values=True`` also streams ``poses`` through a
    NaN/Inf check in bounded chunks (reads the whole file, still no (T, 156) allocation).
    """
    path = Path(path)
    with _open_zip(path) as zf:
        n, layout, fps, gender, betas, stored = _read_small_members(zf, path)
        if not np.isfinite(_read_member(zf, path, "trans")).all():
            raise InputError(path, "'trans' contains NaN or Inf")
        if check_values:
            _stream_finite(zf, path, "poses")
    return AmassInfo(str(path), n, fps, gender, layout, int(betas.shape[0]), stored)


def read_sequence(path) -> AmassSequence:
    """Read and validate a whole sequence. ``poses`` (T, 156|165) float64, ``trans`` (T, 3)."""
    path = Path(path)
    if _DIRECT:
        seq = _read_sequence_direct(path)
        if seq is not None:
            return seq
    with _open_zip(path, whole=True) as zf:
        n, layout, fps, gender, betas, stored = _read_small_members(zf, path)
        poses = _read_member(zf, path, "poses").astype(np.float64, copy=False)
        trans = _read_member(zf, path, "trans").astype(np.float64, copy=False)
    for key, arr in (("poses", poses), ("trans", trans)):
        bad = ~np.isfinite(arr)
        if bad.any():
            frame = int(np.argwhere(bad)[0, 0])
            raise InputError(path, f"{key!r} contains NaN or Inf (first at frame {frame})")
    return AmassSequence(str(path), poses, trans, betas, gender, fps, layout, stored)


def write_sequence(path, poses, trans, betas, gender, fps, *, layout: str = "smplh") -> Path:
    """Write a sequence atomically in the AMASS layout (used by ``synth`` and tests).

    ``layout="smplh"``: SMPL+H G ``*_poses.npz`` keys (poses (T, 156), trans, betas, gender,
    mocap_framerate, dmpls (T, 8) zeros). ``layout="smplx"``: SMPL-X G ``*_stageii.npz`` keys
    (poses (T, 165), mocap_frame_rate, surface_model_type, num_betas). Values are written as
    given (NaNs included: synth makes faulty files on purpose); shapes must agree.
    """
    path = Path(path)
    if layout not in WIDTH_BY_LAYOUT:
        raise ValueError(f"layout must be 'smplh' or 'smplx', got {layout!r}")
    poses = np.asarray(poses, dtype=np.float64)
    trans = np.asarray(trans, dtype=np.float64)
    betas = np.asarray(betas, dtype=np.float64)
    width = WIDTH_BY_LAYOUT[layout]
    if poses.ndim != 2 or poses.shape[1] != width:
        raise ValueError(f"poses must be (T, {width}) for {layout}, got {poses.shape}")
    if trans.shape != (poses.shape[0], 3):
        raise ValueError(f"trans must be ({poses.shape[0]}, 3), got {trans.shape}")
    if betas.ndim != 1:
        raise ValueError(f"betas must be 1-D, got {betas.shape}")
    if isinstance(gender, bytes):
        gender = gender.decode("utf-8")
    if gender.lower() not in GENDERS:
        raise ValueError(f"gender must be one of {GENDERS}, got {gender!r}")
    arrays = {"poses": poses, "trans": trans, "betas": betas, "gender": np.array(gender)}
    if layout == "smplh":
        arrays["mocap_framerate"] = np.array(float(fps))
        arrays["dmpls"] = np.zeros((poses.shape[0], 8))
    else:
        arrays["mocap_frame_rate"] = np.array(float(fps))
        arrays["surface_model_type"] = np.array("smplx")
        arrays["num_betas"] = np.array(betas.shape[0])
    return write_npz(path, arrays)


def write_npz(path, arrays: dict, compressed: bool = False) -> Path:
    """Write an ``.npz`` atomically and reproducibly: fixed zip timestamps (np.savez stamps
    the current time), no pickled members, temp name in the same folder, then rename."""
    path = Path(path)
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with atomic_output(path) as tmp, zipfile.ZipFile(tmp, mode="w", compression=method) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = method
            with zf.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(arr), allow_pickle=False)
    return path
