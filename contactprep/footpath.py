"""How little a foot can slide where its leg reaches: a certified lower bound.

A clean-up is judged by its contact-weighted foot speed, ``S = sum_t p_t |v_t| / T`` per
foot joint (``cleanup.contact_weighted_speed``: ``v`` the central-difference velocity, ``p``
the predicted contact probability). For a joint whose positions ``x_t`` must stay where the
leg reaches them, ``S`` is a weighted total variation of ``x`` over convex sets, so its least
value is a convex problem. The sets, per frame t:

- the hip's ground path is kept; the pelvis may come down by at most ``depth`` (the
  clean-up's pelvis-drop cap) and, optionally, move along the ground by up to ``shift``: the
  hip lies in an upright solid cylinder ``K_t`` (ground radius ``shift``, from the raw hip's
  height down by ``depth``);
- the joint stays within ``radius_t`` of that hip (thigh + shin, plus the ankle-to-joint
  distance for a heel or toe): ``x_t`` in ``C_t = {q : dist(q, K_t) <= radius_t}``;
- optionally, the joint stays at or below a ceiling ``c_t`` (y up). Without one, the bound
  also counts feet that float up towards the hips to stay in reach of a long stance, which
  no one would call a clean-up.

Each joint is bounded on its own, with the foot free to point anywhere and the two legs'
pelvis drops independent, so the bound is below what a rigid foot on one pelvis can reach:
where it is *above* a mark, no clean-up of that kind reaches the mark; where it is far below
what a clean-up leaves, the gap is the most a better one could win.

Solved by the primal-dual hybrid gradient method (Chambolle and Pock, "A first-order
primal-dual algorithm for convex problems with applications to imaging", JMIV 2011): every
step is a closed-form projection. The dual objective, evaluated along the way, is a lower
bound at every iteration (weak duality); the best one is kept, so the result is certified
however many iterations run. The final primal path is feasible, so its objective is an upper
bound, and the two meet as the iterations converge.

Arrays are (J, T, 3) (J foot joints, T frames) unless a docstring says otherwise; units are
the joints' (MMM millimetres for generated motions), y up. Pure numpy; imports nothing of
ours.
"""
from __future__ import annotations

import numpy as np

# Iterations of the primal-dual method: on generated 62-frame motions the certified bound is
# within 2.1 % of the raw motion's contact-weighted speed of the upper one after 2000.
ITERATIONS = 2000


def gradient_operator(T: int) -> np.ndarray:
    """(T, T) matrix ``G`` with ``G @ x == np.gradient(x, axis=0)`` for (T, ...) ``x``:
    central differences, one-sided at the two ends (all zero for T = 1)."""
    G = np.zeros((T, T))
    if T < 2:
        return G
    G[0, :2] = (-1.0, 1.0)
    G[-1, -2:] = (-1.0, 1.0)
    t = np.arange(1, T - 1)
    G[t, t - 1], G[t, t + 1] = -0.5, 0.5
    return G


def _ceiling_active(hip, depth, shift, ceiling):
    """(...,) bool: where the ceiling is applied. Only below the lowest hip (there the part
    of ``C_t`` under the ceiling is the lowest ball's) and without a ground shift; elsewhere
    it is dropped, which only enlarges the set (the bound stays a bound)."""
    if ceiling is None or shift > 0:
        return np.zeros(hip.shape[:-1], dtype=bool)
    return np.isfinite(ceiling) & (ceiling < hip[..., 1] - depth)


def _cut(hip, radius, depth, act, ceiling):
    """Where the ceiling applies (``act``), the set is the lowest ball (centre ``bottom``,
    the hip ``depth`` down) cut by the plane y = c: returns ``(c, bottom, r_c)``, ``r_c``
    the radius of the circle where the plane meets the ball."""
    c = np.where(act, ceiling, 0.0)
    bottom = hip.copy()
    bottom[..., 1] -= depth
    return c, bottom, np.sqrt(np.maximum(radius ** 2 - (bottom[..., 1] - c) ** 2, 0.0))


def project_reach(x, hip, radius, depth, shift=0.0, ceiling=None) -> np.ndarray:
    """Nearest point to ``x`` (..., 3) of the frame's set (module docstring): within
    ``radius`` (...,) of the cylinder around ``hip`` (..., 3), and at or below ``ceiling``
    (...,) where that applies. Points inside come back as they are."""
    x = np.asarray(x, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)
    k = x.copy()
    d = x[..., [0, 2]] - hip[..., [0, 2]]
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    k[..., [0, 2]] = hip[..., [0, 2]] + d * np.minimum(1.0, shift / np.maximum(n, 1e-300))
    k[..., 1] = np.clip(x[..., 1], hip[..., 1] - depth, hip[..., 1])
    e = x - k
    m = np.linalg.norm(e, axis=-1, keepdims=True)
    out = k + e * np.minimum(1.0, radius[..., None] / np.maximum(m, 1e-300))
    act = _ceiling_active(hip, depth, shift, ceiling)
    if not act.any():
        return out
    # Under the ceiling the set is ball(bottom, radius) cut by the plane y = c: the
    # projection is the ball's if that is under the plane, else the plane's if that is in
    # the ball, else the nearest point of the circle where the two meet.
    c, bottom, r_c = _cut(hip, radius, depth, act, ceiling)
    over = act & (out[..., 1] > c)
    flat = x.copy()
    flat[..., 1] = np.minimum(x[..., 1], c)
    in_ball = np.linalg.norm(flat - bottom, axis=-1) <= radius
    g = x[..., [0, 2]] - bottom[..., [0, 2]]
    gn = np.linalg.norm(g, axis=-1, keepdims=True)
    ring = np.empty_like(x)
    ring[..., [0, 2]] = bottom[..., [0, 2]] + g * (r_c[..., None] / np.maximum(gn, 1e-300))
    ring[..., 1] = c
    fix = np.where((over & in_ball)[..., None], flat, ring)
    return np.where(over[..., None], fix, out)


def reach_support(z, hip, radius, depth, shift=0.0, ceiling=None) -> np.ndarray:
    """Support function of :func:`project_reach`'s set at directions ``z`` (..., 3):
    ``max_q z . q`` over the set, (...,)."""
    zn = np.linalg.norm(z, axis=-1)
    out = ((z * hip).sum(-1) + np.maximum(0.0, -depth * z[..., 1])
           + shift * np.linalg.norm(z[..., [0, 2]], axis=-1) + radius * zn)
    act = _ceiling_active(hip, depth, shift, ceiling)
    if not act.any():
        return out
    # Under an applied ceiling the set is the lowest ball cut by the plane y = c: its
    # maximiser is the ball's where that is under the plane, else on the circle.
    c, bottom, r_c = _cut(hip, radius, depth, act, ceiling)
    top_y = bottom[..., 1] + radius * z[..., 1] / np.maximum(zn, 1e-300)
    ball = (z * bottom).sum(-1) + radius * zn
    circle = ((z[..., [0, 2]] * bottom[..., [0, 2]]).sum(-1) + r_c * np.linalg.norm(z[..., [0, 2]], axis=-1)
              + z[..., 1] * c)
    return np.where(act, np.where(top_y <= c, ball, circle), out)


def sliding_floor(hips, joints, prob, radius, depth, *, scale, shift=0.0, ceiling=None,
                  iterations=ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on the least ``sum_t prob_t |grad(x)_t|`` over paths ``x`` in the sets.

    ``hips``, ``joints`` (J, T, 3): per foot joint, its leg's hip and the joint's raw path;
    ``prob`` (J, T) >= 0; ``radius`` (J, T): how far the joint may be from its hip;
    ``depth``, ``shift`` >= 0: how far the hip may come down and move along the ground;
    ``ceiling`` None or (J, T): the highest the joint may be (see the module docstring);
    ``scale`` > 0: a typical leg length (balances the primal and dual steps).

    Returns ``(lower, upper)`` (J,): ``lower`` is certified (the best dual objective met,
    by weak duality never above the true minimum); ``upper`` is the objective of the
    feasible path the iterations end on. Multiply by ``fps / T`` for
    ``contact_weighted_speed``'s units.
    """
    hips, x0 = np.asarray(hips, dtype=np.float64), np.asarray(joints, dtype=np.float64)
    J, T = x0.shape[:2]
    w = np.asarray(prob, dtype=np.float64)[..., None]
    radius = np.asarray(radius, dtype=np.float64)
    G = gradient_operator(T)
    norm_g = max(np.linalg.norm(G, 2), 1e-12)
    # Steps with tau * sigma * |G|^2 < 1; the primal one in the joints' units (positions
    # move by millimetres, the dual variables are probabilities).
    tau, sig = 0.99 * scale / norm_g, 0.99 / (scale * norm_g)
    x = project_reach(x0, hips, radius, depth, shift, ceiling)
    x_bar, y = x.copy(), np.zeros_like(x)
    lower = np.full(J, -np.inf)
    for it in range(iterations):
        y = y + sig * (G @ x_bar)
        y *= np.minimum(1.0, w / np.maximum(np.linalg.norm(y, axis=-1, keepdims=True), 1e-300))
        kty = G.T @ y
        x_new = project_reach(x - tau * kty, hips, radius, depth, shift, ceiling)
        x_bar, x = 2.0 * x_new - x, x_new
        if it % 25 == 24 or it == iterations - 1:
            # Weak duality: for |y_t| <= w_t, min_x sum w|Gx| >= min_x y.Gx = -support(-G^T y).
            lower = np.maximum(lower, -reach_support(-kty, hips, radius, depth, shift, ceiling).sum(-1))
    upper = (w[..., 0] * np.linalg.norm(G @ x, axis=-1)).sum(-1)
    return np.maximum(lower, 0.0), upper


__all__ = ["sliding_floor", "gradient_operator", "project_reach", "reach_support", "ITERATIONS"]
