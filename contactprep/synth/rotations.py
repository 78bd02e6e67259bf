"""Rotations and smooth profiles for the motion generator (float64, batched over time).

World frame: AMASS's, z up; headings ``psi`` / ``phi`` are angles in the ground plane
(0 = +x, counter-clockwise). Rest frame: SMPL's, y up, facing +z, the body's left at +x.
"""
from __future__ import annotations

import numpy as np


def rot(axis: int, angle) -> np.ndarray:
    """Rotations about a coordinate axis, ``(..., 3, 3)`` for angles ``(...)``."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


UP_Z = rot(0, np.pi / 2)  # SMPL's y-up rest frame -> AMASS's z-up world (+90 deg about x)


def facing(psi) -> np.ndarray:
    """Rest frame -> world ``(..., 3, 3)`` for a body facing heading ``psi``."""
    return rot(2, np.asarray(psi) + np.pi / 2) @ UP_Z


def ground_dirs(phi):
    """Forward and left unit vectors ``(..., 2)`` in the ground plane for heading ``phi``."""
    phi = np.asarray(phi, dtype=np.float64)
    return (np.stack([np.cos(phi), np.sin(phi)], -1), np.stack([-np.sin(phi), np.cos(phi)], -1))


def minjerk(u) -> np.ndarray:
    """Minimum-jerk 0 -> 1 profile on [0, 1] (clipped outside)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def keyframes(t, times, values) -> np.ndarray:
    """Piecewise minimum-jerk interpolation through keyframes (held before/after).

    ``t (T,)``, ``times (K,)`` increasing, ``values (K,)`` or ``(K, D)`` -> ``(T,)`` or ``(T, D)``.
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    s = minjerk((t - times[i]) / np.maximum(times[i + 1] - times[i], 1e-9))
    if values.ndim > 1:
        s = s[..., None]
    return values[i] + (values[i + 1] - values[i]) * s


def unit(v) -> np.ndarray:
    """``v (..., 3)`` scaled to unit length along the last axis."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotvec(mats) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> axis-angle ``(..., 3)`` (angles in [0, pi]).

    Through the quaternion, computed from whichever of w, x, y, z is largest (Shepperd's
    method) so it stays accurate near 180 degrees.
    """
    m = np.asarray(mats, dtype=np.float64)
    r00, r11, r22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    sq = np.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22,
                   1 - r00 - r11 + r22], axis=-1)
    best = np.argmax(sq, axis=-1)
    big = 0.5 * np.sqrt(np.maximum(np.take_along_axis(sq, best[..., None], -1)[..., 0], 1e-300))
    inv = 0.25 / big
    r21, r12, r02 = m[..., 2, 1], m[..., 1, 2], m[..., 0, 2]
    r20, r10, r01 = m[..., 2, 0], m[..., 1, 0], m[..., 0, 1]
    d21, d02, d10 = r21 - r12, r02 - r20, r10 - r01
    s21, s02, s10 = r21 + r12, r02 + r20, r10 + r01
    cases = [
        (big, d21 * inv, d02 * inv, d10 * inv),
        (d21 * inv, big, s10 * inv, s02 * inv),
        (d02 * inv, s10 * inv, big, s21 * inv),
        (d10 * inv, s02 * inv, s21 * inv, big),
    ]
    q = np.zeros(m.shape[:-2] + (4,))
    for c, comps in enumerate(cases):
        sel = best == c
        for i in range(4):
            q[..., i] = np.where(sel, comps[i], q[..., i])
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)                  # w >= 0: angle in [0, pi]
    v = q[..., 1:]
    sin_half = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(sin_half, q[..., 0])
    scale = np.where(sin_half > 1e-12, angle / np.maximum(sin_half, 1e-300),
                     2.0 / np.maximum(q[..., 0], 1e-300))
    return v * scale[..., None]
