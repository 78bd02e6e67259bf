"""The shaped body's rest geometry and analytic two-link leg IK.

For each leg the knee angle (about the knee's x axis) that gives the hip-ankle distance is
solved in closed form, the hip rotation aims the leg at the ankle target with the knee towards
the foot's heading, and the ankle rotation gives the foot its planned orientation; toe joints
keep zero rotation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contactprep.skeletons import SMPLH_HEEL_VERTICES
from contactprep.synth.rotations import rot, unit

_KNEE_MIN_BEND = np.radians(6.0)    # knees never quite locked
_KNEE_MAX_BEND = np.radians(140.0)


@dataclass(frozen=True)
class Leg:
    """Rest geometry of one leg (y-up rest frame, metres).

    With the knee rotated by ``phi`` about its x axis, ``thigh . Rx(phi) shin`` is
    ``c0 + r cos(phi - phi0)``, so the hip-ankle distance is
    ``sqrt(base + 2 (c0 + r cos(phi - phi0)))``.
    """

    hip: np.ndarray         # (3,) hip joint relative to the pelvis joint
    thigh: np.ndarray       # (3,) hip -> knee
    shin: np.ndarray        # (3,) knee -> ankle
    foot: np.ndarray        # (3,) ankle -> toe joint
    ankle_rest: np.ndarray  # (3,) ankle relative to the pelvis joint
    base: float             # |thigh|^2 + |shin|^2
    c0: float
    r: float
    phi0: float
    reach_max: float        # hip-ankle distance at the least knee bend
    reach_min: float        # ... and at the most


def _hip_ankle_distance(base, c0, r, phi0, bend) -> float:
    """Hip-ankle distance with the knee bent by ``bend`` (rad) from straight (see :class:`Leg`)."""
    phi = phi0 + bend
    return float(np.sqrt(base + 2 * (c0 + r * np.cos(phi - phi0))))


def knee_angle(leg: Leg, d) -> np.ndarray:
    """Knee rotation (about x) that puts the ankle at distance ``d (T,)`` from the hip."""
    cosv = (0.5 * (d * d - leg.base) - leg.c0) / leg.r
    return leg.phi0 + np.arccos(np.clip(cosv, -1.0, 1.0))


def _leg(J, hip, knee, ankle, toe) -> Leg:
    """The :class:`Leg` of the rest joints ``J (52, 3)`` with these joint indices."""
    u1, u2 = J[knee] - J[hip], J[ankle] - J[knee]
    base, c0 = u1 @ u1 + u2 @ u2, u1[0] * u2[0]
    a = u1[1] * u2[1] + u1[2] * u2[2]
    b = u1[2] * u2[1] - u1[1] * u2[2]
    r, phi0 = float(np.hypot(a, b)), float(np.arctan2(b, a))
    return Leg(hip=J[hip] - J[0], thigh=u1, shin=u2, foot=J[toe] - J[ankle],
               ankle_rest=J[ankle] - J[0], base=base, c0=c0, r=r, phi0=phi0,
               reach_max=_hip_ankle_distance(base, c0, r, phi0, _KNEE_MIN_BEND),
               reach_min=_hip_ankle_distance(base, c0, r, phi0, _KNEE_MAX_BEND))


@dataclass(frozen=True)
class Skeleton:
    """Rest geometry of one shaped body, as the leg IK and the planners need it."""

    J: np.ndarray       # (52, 3) rest joints, y up
    sole_y: float       # rest height of the soles (the heel vertices)
    ankle_h: float      # flat-foot ankle height above the floor
    stand_z: float      # pelvis height with rest legs
    legs: tuple         # (left, right) Leg


def shaped_skeleton(model, betas) -> Skeleton:
    """The :class:`Skeleton` of ``model`` (a :class:`~contactprep.body.BodyModel`) shaped by
    ``betas``."""
    J = model.rest_joints(betas)
    heels = model.shaped_vertices(list(SMPLH_HEEL_VERTICES), betas)
    sole_y = float(heels[:, 1].mean())
    return Skeleton(J=J, sole_y=sole_y, ankle_h=float(J[[7, 8], 1].mean() - sole_y),
                    stand_z=float(J[0, 1] - sole_y),
                    legs=(_leg(J, 1, 4, 7, 10), _leg(J, 2, 5, 8, 11)))


def leg_ik(sk: Skeleton, side: int, hip_w, ankle_w, g_foot, knee_dir, g_root):
    """Analytic two-link IK. World hip/ankle positions ``(T, 3)``, foot rotation ``(T, 3, 3)``,
    knee direction ``(T, 3)``, root rotation ``(T, 3, 3)``.

    Returns local rotations ``(T, 3, 3)`` of hip, knee and ankle: the knee bends about its x
    axis to make the hip-ankle distance right, the hip rotation aims the leg at the ankle with
    the knee towards ``knee_dir``, and the ankle rotation gives the foot its orientation. The
    ankle lands exactly on target whenever the target is within reach (planners make sure).
    """
    leg = sk.legs[side]
    v = ankle_w - hip_w
    d = np.clip(np.linalg.norm(v, axis=-1), leg.reach_min, leg.reach_max * 1.0000001)
    r_knee = rot(0, knee_angle(leg, d))
    leg_rest = leg.thigh + np.einsum("tij,j->ti", r_knee, leg.shin)    # hip -> ankle, rest
    # Orthonormal frames: (leg direction, knee-forward direction, their cross product).
    a1 = unit(leg_rest)
    fwd = np.array([0.0, 0.0, 1.0])
    a2 = unit(fwd - (a1 @ fwd)[:, None] * a1)
    b1 = unit(v)
    b2 = unit(knee_dir - np.sum(knee_dir * b1, axis=-1, keepdims=True) * b1)
    rest_frame = np.stack([a1, a2, np.cross(a1, a2)], axis=-1)
    world_frame = np.stack([b1, b2, np.cross(b1, b2)], axis=-1)
    g_hip = world_frame @ np.swapaxes(rest_frame, -1, -2)
    g_knee = g_hip @ r_knee
    l_hip = np.swapaxes(g_root, -1, -2) @ g_hip
    l_ankle = np.swapaxes(g_knee, -1, -2) @ g_foot
    return l_hip, r_knee, l_ankle
