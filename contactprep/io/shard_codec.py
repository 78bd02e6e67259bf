"""Compressing a shard's arrays into the HDF5 chunks it stores (shuffle + deflate).

The writer compresses each (F, ...) array itself (:func:`encode_array`) and copies the
finished chunks into the file (``write_direct_chunk``). The chunks are exactly what HDF5's
standard shuffle + deflate filters decode (each chunk padded to full size, byte-shuffled,
zlib-compressed), and the datasets are declared with those filters (:data:`HDF5_FILTERS`),
so any HDF5 reader reads them. Floats are deflated byte plane by byte plane
(:func:`deflate_planes`): on a 1500-motion synth universe the three arrays code in 0.5-0.6
ms a motion to 130 MB, where plain zlib level 1 over whole chunks takes 2.0 ms to 84 MB
(BENCHMARKS.md, Round 9). Deterministic: the bytes depend on the data only.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

try:  # zlib-ng's Adler-32 runs ~4x zlib's: the same checksum, so the same bytes
    from zlib_ng.zlib_ng import adler32 as _adler32
except ImportError:  # a platform without its wheel: zlib's, slower
    from zlib import adler32 as _adler32

CHUNK_FRAMES = 2048      # frames per chunk: 2048 x 252 B = 516 kB for mmm_joints
GZIP_LEVEL = 1           # deflate level (floats: plane by plane, see deflate_planes)
# How every array dataset is declared: the filters that decode the chunks encode_array makes.
HDF5_FILTERS = {"compression": "gzip", "compression_opts": GZIP_LEVEL, "shuffle": True}
PLANE_MAX_BITS = 6.4     # code a float byte plane only when it should shrink by >= 20%
_ZLIB_HEADER = b"\x78\x01"  # deflate, 32 KiB window, "fastest" flag: (0x7801 % 31 == 0)


@dataclass
class EncodedArray:
    """One array as HDF5 chunks: ``chunks`` [(time offset, compressed bytes)], ``chunk`` the
    chunk shape (``min(T, CHUNK_FRAMES)`` frames), ``dtype`` a numpy dtype string."""

    shape: tuple
    dtype: str
    chunk: tuple
    chunks: list


def encode_array(arr: np.ndarray) -> EncodedArray:
    """(T, ...) array -> its chunks, each padded to full size, byte-shuffled and compressed."""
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
            out.append((start, deflate_planes(raw, size)))
        else:  # 0/1 contacts: long runs, where LZ77 is what compresses (HDF5's own settings)
            z = zlib.compressobj(GZIP_LEVEL, zlib.DEFLATED, 15, 8, zlib.Z_DEFAULT_STRATEGY)
            out.append((start, z.compress(raw) + z.flush()))
    return EncodedArray(tuple(arr.shape), arr.dtype.str, chunk, out)


def plane_bits(plane: np.ndarray) -> float:
    """Shannon entropy (bits per byte) of a byte plane, from every 16th byte of long ones."""
    sample = plane[::16] if plane.size >= 1 << 16 else plane
    counts = np.bincount(sample, minlength=256)
    p = counts[counts > 0] / sample.size
    return float(-(p * np.log2(p)).sum())


def deflate_planes(raw: bytes, size: int) -> bytes:
    """One zlib stream of a shuffled float chunk, byte plane by byte plane.

    After shuffling, a chunk is ``size`` planes (byte k of every value). The sign/exponent
    plane of coordinates is very repetitive; the low mantissa planes of real data are close
    to random, and entropy-coding them costs ~0.6 us per frame each for nothing. So each
    plane is coded on its own: deflate level 1 when its estimated entropy is <=
    PLANE_MAX_BITS, stored otherwise. (Level 1's LZ77 finds the exponent plane's period, a
    frame's 63 coordinates: on the joints of a 1500-motion synth universe those planes come
    out 4.1x smaller and 3x faster than with the run-length + Huffman coding ``Z_RLE`` used
    before; foot heights 1.3x smaller at the same speed.) The raw-deflate pieces are joined
    with sync flushes (byte-aligned, no back-references between them) under one zlib header
    and Adler-32: a standard zlib stream, so HDF5's deflate filter decodes it.
    Deterministic: the choice depends on the data only.
    """
    n = len(raw) // size
    planes = np.frombuffer(raw, dtype=np.uint8).reshape(size, n)
    view = memoryview(raw)
    parts = [_ZLIB_HEADER]
    for k in range(size):
        if plane_bits(planes[k]) <= PLANE_MAX_BITS:
            z = zlib.compressobj(GZIP_LEVEL, zlib.DEFLATED, -15, 8, zlib.Z_DEFAULT_STRATEGY)
        else:
            z = zlib.compressobj(0, zlib.DEFLATED, -15)
        parts.append(z.compress(view[k * n:(k + 1) * n]))
        parts.append(z.flush(zlib.Z_FINISH if k == size - 1 else zlib.Z_SYNC_FLUSH))
    parts.append(_adler32(raw).to_bytes(4, "big"))
    return b"".join(parts)


__all__ = ["CHUNK_FRAMES", "GZIP_LEVEL", "HDF5_FILTERS", "PLANE_MAX_BITS", "EncodedArray",
           "encode_array", "plane_bits", "deflate_planes"]
