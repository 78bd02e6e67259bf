"""Foot plans: stances with really planted feet, swings between them.

Each stance has up to three phases, with the ground-truth contact of that foot's heel channel
(the ankle joint, HuMoR's heel) and toe channel (the toe joint) known by construction:

- *strike*: the foot rotates to flat either about the ankle (heel strike, toes up first:
  heel in contact, toe not yet) or about the toe joint (toe strike, heel up first: toe only);
- *flat*: ankle and toe joint both fixed (both in contact);
- *push-off*: the foot rotates about the toe joint, heel rising (toe only).

The planted joint of every phase is at a fixed world position, so its speed is zero to
float32 precision (about 1e-6 m per frame) and its height is the flat-foot height of that
joint (ankle about 8.6 cm, toe joint about 3 cm above the floor for the neutral shape).
Swings interpolate between stances with a minimum-jerk profile plus a lift.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactprep.synth.legs import Skeleton
from contactprep.synth.rotations import facing, minjerk, rot


@dataclass(frozen=True)
class Strike:
    """Touch-down: over ``duration`` s the foot rotates from ``pitch`` to flat, about the ankle
    (heel strike: pitch > 0 is toes up; only the heel is in contact) or, ``on_toe``, about the
    toe joint (toe strike: pitch < 0 is heel up; only the toe is in contact)."""

    duration: float = 0.0
    pitch: float = 0.0
    on_toe: bool = False


@dataclass(frozen=True)
class PushOff:
    """Lift-off: over the last ``duration`` s of the stance the foot rotates about the toe
    joint from flat to ``pitch`` (heel up); only the toe is in contact."""

    duration: float = 0.0
    pitch: float = 0.0


@dataclass(frozen=True)
class Stance:
    """One stance of a foot, from ``t_on`` to ``t_off`` (s), flat-footed at ground position
    ``xy`` (the flat-foot ankle) with ``heading`` between its strike and its push-off."""

    t_on: float
    t_off: float
    xy: np.ndarray            # (2,) metres
    heading: float
    strike: Strike = Strike()
    push: PushOff = PushOff()
    lift: float = 0.06        # swing height after this stance, metres
    kick: bool = False        # the swing after this stance is a kick


@dataclass(frozen=True)
class FootTrack:
    """A foot's state at times ``t (T,)``."""

    ankle: np.ndarray     # (T, 3) world ankle position
    g: np.ndarray         # (T, 3, 3) foot rotation, rest frame -> world
    heel: np.ndarray      # (T,) bool, heel channel (ankle joint) in contact
    toe: np.ndarray       # (T,) bool, toe channel (toe joint) in contact
    stance: np.ndarray    # (T,) bool, in a stance (else swinging)
    heading: np.ndarray   # (T,)
    swing_u: np.ndarray   # (T,) progress 0..1 through the swing, -1 in stance
    kick: np.ndarray      # (T,) bool, in a kicking swing


@dataclass(frozen=True)
class _Columns:
    """A foot's stances as arrays ``(n,)``, one entry per stance."""

    t_on: np.ndarray
    t_off: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    strike_time: np.ndarray
    strike_pitch: np.ndarray
    toe_first: np.ndarray
    push_time: np.ndarray
    push_pitch: np.ndarray
    lift: np.ndarray
    kick: np.ndarray


def _columns(stances) -> _Columns:
    def col(get, dtype=np.float64):
        return np.array([get(st) for st in stances], dtype=dtype)

    return _Columns(t_on=col(lambda s: s.t_on), t_off=col(lambda s: s.t_off),
                    x=col(lambda s: s.xy[0]), y=col(lambda s: s.xy[1]),
                    heading=col(lambda s: s.heading),
                    strike_time=col(lambda s: s.strike.duration),
                    strike_pitch=col(lambda s: s.strike.pitch),
                    toe_first=col(lambda s: s.strike.on_toe, bool),
                    push_time=col(lambda s: s.push.duration),
                    push_pitch=col(lambda s: s.push.pitch),
                    lift=col(lambda s: s.lift), kick=col(lambda s: s.kick, bool))


def foot_ankle(sk: Skeleton, side, flat, psi, pitch, toe_pivot) -> np.ndarray:
    """Ankle position ``(T, 3)`` of a foot planted at ``flat`` (the flat-foot ankle position)
    when pitched by ``pitch`` about the ankle, or about the toe joint where ``toe_pivot``."""
    h = facing(psi)
    d = sk.legs[side].foot
    toe_flat = flat + h @ d
    pitched = toe_flat - np.einsum("tij,tjk,k->ti", h, rot(0, -pitch), d)
    return np.where(np.asarray(toe_pivot)[..., None], pitched, flat)


def _swing(sk, side, s: _Columns, k, t, flat):
    """Ankle ``(T, 3)``, heading, pitch and progress ``(T,)`` of a foot swinging from stance
    ``k`` to the next one (valid where the foot is not in stance)."""
    n = len(s.t_on)
    k1 = np.minimum(k + 1, n - 1)
    t0, t1 = s.t_off[k], s.t_on[k1]
    us = np.clip((t - t0) / np.maximum(t1 - t0, 1e-9), 0.0, 1.0)
    m = minjerk(us)[:, None]
    flat1 = np.stack([s.x[k1], s.y[k1], np.full(len(t), sk.ankle_h)], axis=-1)
    start = foot_ankle(sk, side, flat, s.heading[k], s.push_pitch[k], np.ones(len(t), bool))
    end = foot_ankle(sk, side, flat1, s.heading[k1], s.strike_pitch[k1], s.toe_first[k1])
    ankle = start + (end - start) * m
    ankle[:, 2] += s.lift[k] * np.sin(np.pi * us)
    psi = s.heading[k] + (s.heading[k1] - s.heading[k]) * m[:, 0]
    pitch = s.push_pitch[k] + (s.strike_pitch[k1] - s.push_pitch[k]) * m[:, 0]
    return ankle, psi, pitch, us


def eval_foot(sk: Skeleton, side: int, stances, t) -> FootTrack:
    """The state of foot ``side`` (0 left, 1 right) following ``stances`` at times ``t (T,)``."""
    s = _columns(stances)
    k = np.clip(np.searchsorted(s.t_on, t, side="right") - 1, 0, len(stances) - 1)
    in_stance = (t < s.t_off[k]) | (t < s.t_on[0])
    flat = np.stack([s.x[k], s.y[k], np.full(len(t), sk.ankle_h)], axis=-1)
    u = t - s.t_on[k]
    strike = in_stance & (u < s.strike_time[k])
    push = in_stance & ~strike & (t > s.t_off[k] - s.push_time[k])
    toe_strike = strike & s.toe_first[k]
    pitch = np.zeros(len(t))
    pitch = np.where(strike, s.strike_pitch[k]
                     * (1.0 - minjerk(u / np.maximum(s.strike_time[k], 1e-9))), pitch)
    w = (t - (s.t_off[k] - s.push_time[k])) / np.maximum(s.push_time[k], 1e-9)
    pitch = np.where(push, s.push_pitch[k] * minjerk(w), pitch)
    psi = s.heading[k].copy()
    ankle = foot_ankle(sk, side, flat, psi, pitch, push | toe_strike)
    heel = in_stance & ~push & ~toe_strike
    toe = in_stance & ~(strike & ~toe_strike)

    sw = ~in_stance
    if sw.any():
        a_sw, psi_sw, pitch_sw, us = _swing(sk, side, s, k, t, flat)
        ankle = np.where(sw[:, None], a_sw, ankle)
        psi = np.where(sw, psi_sw, psi)
        pitch = np.where(sw, pitch_sw, pitch)
        swing_u = np.where(sw, us, -1.0)
        kick = sw & s.kick[k]
    else:
        swing_u = np.full(len(t), -1.0)
        kick = np.zeros(len(t), bool)
    g = facing(psi) @ rot(0, -pitch)
    return FootTrack(ankle=ankle, g=g, heel=heel, toe=toe, stance=in_stance, heading=psi,
                     swing_u=swing_u, kick=kick)
