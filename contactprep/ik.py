"""Analytic leg geometry on MMM joints for the foot clean-up: the rigid foot placed where it
best meets its heel and toe targets, and two-bone IK (hip-knee-ankle) that keeps the thigh and
shin lengths. Pure numpy functions; arrays are (N, 3) per frame unless a docstring says
otherwise; y is up.
"""
from __future__ import annotations

import numpy as np

_EPS = 1e-9
_UP = np.array([0.0, 1.0, 0.0])


def _unit(v, fallback):
    """Rows of (N, 3) ``v`` normalised; rows too short to have a direction take ``fallback``'s
    (already unit) rows."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = n > _EPS
    return np.where(ok, v / np.where(ok, n, 1.0), fallback)


def _any_perpendicular(e):
    """(N, 3) unit vectors perpendicular to the (N, 3) unit vectors ``e``."""
    helper = np.where(np.abs(e[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    return _unit(np.cross(e, helper), helper)


def _rotate_between(u0, u1, v):
    """Apply to (N, 3) ``v`` the smallest rotation taking unit ``u0`` to unit ``u1`` (N, 3).

    Rodrigues' formula with the unnormalised axis ``u0 x u1``; for opposite directions (no
    unique smallest rotation) a half turn about an axis perpendicular to ``u0``.
    """
    axis = np.cross(u0, u1)
    c = np.sum(u0 * u1, axis=-1, keepdims=True)
    flipped = c[:, 0] < -1.0 + 1e-9
    denom = np.where(flipped[:, None], 1.0, 1.0 + c)
    out = v * c + np.cross(axis, v) + axis * np.sum(axis * v, axis=-1, keepdims=True) / denom
    if flipped.any():
        k = _any_perpendicular(u0[flipped])
        vf = v[flipped]
        out[flipped] = 2.0 * k * np.sum(k * vf, axis=-1, keepdims=True) - vf
    return out


# Where heel and toe are both held, the foot takes the pins' spacing only within this
# fraction of the raw frame's heel-toe distance.
MAX_FOOT_STRETCH = 0.1


def place_foot(ankle, heel, toe, heel_target, toe_target, heel_weight, toe_weight,
               both_held=None, turn=None):
    """Move a foot rigidly towards its heel and toe targets, frame by frame.

    ``ankle``, ``heel``, ``toe``, ``heel_target``, ``toe_target``: (N, 3); ``heel_weight``,
    ``toe_weight``: (N,) >= 0, not both 0 on a frame. Returns ``(ankle, heel, toe)`` (N, 3).
    ``both_held`` (N,) in [0, 1] or None: how far the heel-toe distance moves from the raw
    frame's towards the targets' (1: the targets' spacing, so both are met exactly), on
    frames where the two differ by at most ``MAX_FOOT_STRETCH`` of the raw distance.
    ``turn`` (N,) in [0, 1] or None (1): how far the foot turns from the raw heel->toe
    direction towards the targets' (0: it is only moved, not turned).

    The raw heel-toe distance L is kept: the new heel and toe lie on the line through the
    two targets, their weighted centre at the targets' weighted centre, which minimises
    ``w_h |heel - heel_target|^2 + w_t |toe - toe_target|^2`` for a segment of length L (a
    joint of weight 0 only gives the direction; when the targets are L apart both are met).
    The ankle keeps its place relative to the foot under the smallest rotation turning the
    raw heel->toe direction into the new one, so all three foot bones keep their lengths;
    where ``both_held`` changes the heel-toe distance (never beyond what the heel-ankle-toe
    triangle allows), the ankle is then put back at its raw distances from heel and toe
    (``two_bone_ik`` on the foot's triangle), so only heel-toe changes.
    """
    wh = np.asarray(heel_weight, dtype=np.float64)[:, None]
    wt = np.asarray(toe_weight, dtype=np.float64)[:, None]
    span = toe - heel
    raw_length = length = np.linalg.norm(span, axis=-1, keepdims=True)
    stretched = np.zeros(len(span), dtype=bool)  # frames whose foot takes another length
    if both_held is not None:
        # Heel and toe both held: the foot takes the targets' own spacing (the pins' raw
        # foot length), not this frame's, so both are met.
        s = np.asarray(both_held, dtype=np.float64)[:, None]
        spacing = np.linalg.norm(toe_target - heel_target, axis=-1, keepdims=True)
        # Pins no foot of this length could meet (two stances' pins, a prediction that holds
        # a gliding foot): keep the raw length and only fit it between them.
        s = s * (np.abs(spacing - length) <= MAX_FOOT_STRETCH * length)
        stretched = s[:, 0] > 0
        # ... and only as far as the heel-ankle-toe triangle still closes (a flat foot, its
        # ankle near the heel-toe line, has little slack): the ankle's bones keep their lengths.
        side_h = np.linalg.norm(ankle - heel, axis=-1, keepdims=True)
        side_t = np.linalg.norm(toe - ankle, axis=-1, keepdims=True)
        length = np.clip(length + s * (spacing - length), np.abs(side_h - side_t),
                         (side_h + side_t) * (1 - 1e-9))
        length = np.where(stretched[:, None], length, raw_length)
    u1 = _unit(toe_target - heel_target, _unit(span, np.broadcast_to(_UP, span.shape)))
    u0 = _unit(span, u1)  # a heel on its toe has no direction: then no rotation
    if turn is not None:
        # Only part of the turn: two fading targets pulled towards different stances' pins
        # can point anywhere, even backwards; the raw direction is then the safer guess.
        k = np.asarray(turn, dtype=np.float64)[:, None]
        u1 = _unit(u0 + k * (u1 - u0), u1)
    total = wh + wt
    centre = (wh * heel_target + wt * toe_target) / total
    new_heel = centre - (wt / total) * length * u1
    new_toe = centre + (wh / total) * length * u1
    new_ankle = new_heel + _rotate_between(u0, u1, ankle - heel)
    if stretched.any():
        # Where the foot took another length, the ankle goes back to its raw distances from
        # heel and toe both (the triangle on the new heel-toe side, bent as the raw one is).
        f = stretched
        rigid_toe = new_heel[f] + raw_length[f] * u1[f]
        new_ankle[f] = two_bone_ik(new_heel[f], new_ankle[f], rigid_toe, new_toe[f])[0]
    return new_ankle, new_heel, new_toe


def two_bone_ik(hip, knee, ankle, target, pole_hint=None):
    """Analytic two-bone IK: the knee and ankle that put the leg's end on ``target``.

    ``hip``, ``knee``, ``ankle``, ``target``: (N, 3); the bone lengths are the raw frame's
    own ``|knee - hip|`` and ``|ankle - knee|``. ``pole_hint`` (N, 3) or None: a direction
    the knee bends towards where the raw leg is (nearly) straight, mixed in as the raw bend
    falls under a tenth of the thigh (default: none; a straight leg then bends towards any
    perpendicular). Returns ``(knee (N, 3), ankle (N, 3), unreachable (N,) bool)``.

    The knee bends the way the raw knee does: towards its offset from the raw hip-ankle line,
    made perpendicular to the new hip-target axis (with the hint's share above). A
    target farther than thigh + shin (or nearer than their difference) is unreachable: the
    leg is then fully extended (folded) along the hip->target direction, so the returned
    ankle is the reachable point nearest the target. Bone lengths hold on every frame.
    """
    hip, knee, ankle, target = (np.asarray(x, dtype=np.float64) for x in (hip, knee, ankle, target))
    l1 = np.linalg.norm(knee - hip, axis=-1)
    l2 = np.linalg.norm(ankle - knee, axis=-1)
    e = _unit(target - hip, _unit(ankle - hip, np.broadcast_to(-_UP, hip.shape)))
    dist = np.linalg.norm(target - hip, axis=-1)
    lo, hi = np.abs(l1 - l2), l1 + l2
    tol = 1e-9 * np.maximum(hi, 1.0)
    unreachable = (dist > hi + tol) | (dist < lo - tol)
    d = np.clip(dist, lo, hi)
    # Knee on the hip->target axis at x, at r from it (law of cosines).
    x = np.where(d > _EPS, (l1 ** 2 - l2 ** 2 + d ** 2) / (2.0 * np.where(d > _EPS, d, 1.0)), 0.0)
    x = np.clip(x, -l1, l1)
    # At full extension or fold the knee is on the axis; say so exactly rather than through
    # sqrt of a rounding error.
    r = np.where((d >= hi) | (d <= lo), 0.0, np.sqrt(np.maximum(l1 ** 2 - x ** 2, 0.0)))
    # Bending direction: the raw knee's offset from the raw hip->ankle line (not from the new
    # axis: a nearly straight raw leg's knee - hip, projected off a turned axis, can point
    # backwards). Where the raw leg is nearly straight (offset under a tenth of the thigh) the
    # hint (the foot's forward direction) is mixed in, so the knee bends forward as it folds.
    raw_axis = _unit(ankle - hip, e)
    bend = (knee - hip) - np.sum((knee - hip) * raw_axis, axis=-1, keepdims=True) * raw_axis
    if pole_hint is not None:
        hint = np.asarray(pole_hint, dtype=np.float64)
        hint = hint - np.sum(hint * e, axis=-1, keepdims=True) * e
        hn = np.linalg.norm(hint, axis=-1, keepdims=True)
        hint = np.where(hn > _EPS, hint / np.where(hn > _EPS, hn, 1.0), 0.0)
        short = np.maximum(0.1 * l1[:, None] - np.linalg.norm(bend, axis=-1, keepdims=True), 0.0)
        bend = bend + short * hint
    perp = bend - np.sum(bend * e, axis=-1, keepdims=True) * e
    ok = np.linalg.norm(perp, axis=-1) > 1e-6 * np.maximum(l1, _EPS)
    pole = np.where(ok[:, None], perp / np.where(ok, np.linalg.norm(perp, axis=-1), 1.0)[:, None],
                    _any_perpendicular(e))
    new_knee = hip + x[:, None] * e + r[:, None] * pole
    new_ankle = hip + d[:, None] * e
    return new_knee, new_ankle, unreachable


__all__ = ["place_foot", "two_bone_ik"]
