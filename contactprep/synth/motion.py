"""Plans -> AMASS poses: pelvis heights that keep planted feet in reach, leg IK, axis-angle.

The pelvis height is the plan's nominal height lowered wherever a planted foot would
otherwise be out of reach (so legs straighten at heel strike and the pelvis dips in double
support); it follows that limit at a bounded vertical speed, coming down before a strike
rather than dropping on its frame, so the motion is continuous at every frame rate; swinging
feet are pulled into reach. Local rotations are converted to axis-angle in
the AMASS SMPL+H layout ``(T, 156)`` (hands: a fixed relaxed curl), ``trans`` = planned
pelvis position minus the shaped rest pelvis joint. Forward kinematics of the written poses
(:func:`contactprep.body.joints_from_poses`, equal to smplx) reproduces the planned feet.
Contacts are per frame in FOOT_JOINTS order: left heel, right heel, left toe, right toe
(MMM LMrot, RMrot, LF, RF).
"""
from __future__ import annotations

import numpy as np

from contactprep.skeletons import N_SMPL_BODY, N_SMPLH_JOINTS
from contactprep.synth.body_model import synthetic_model
from contactprep.synth.feet import FootTrack, eval_foot
from contactprep.synth.gaits import Pelvis, Plan, make_plan
from contactprep.synth.legs import Skeleton, leg_ik, shaped_skeleton
from contactprep.synth.rotations import facing, ground_dirs, keyframes, minjerk, rot, rotvec

BLOCK = 10000  # frames synthesised at once (bounded memory for long sequences)
# A foot's reach limit starts at its strike and ends at its lift: followed as it is, it
# moves the pelvis ~10 cm in one frame. The pelvis follows it at up to V_PELVIS instead,
# seeing it up to H_PELVIS ahead and behind (V_PELVIS x H_PELVIS is above any such step),
# on a grid of absolute times, so no frame rate enters.
V_PELVIS = 0.5   # m/s
H_PELVIS = 0.3   # s
GRID_PELVIS = 0.01  # s
_LEGS = ((1, 4, 7), (2, 5, 8))  # hip, knee, ankle joints of the left and right leg


def _root_rotation(pel: Pelvis) -> np.ndarray:
    """Pelvis rotation ``(T, 3, 3)``, rest frame -> world: heading, then the rest-frame tilts."""
    tilt = rot(1, pel.yaw) @ rot(0, pel.lean) @ rot(2, pel.roll)
    return facing(pel.heading) @ tilt


def _pelvis_limit(sk: Skeleton, plan: Plan, times, feet=None, pel=None) -> np.ndarray:
    """Highest pelvis z keeping every planted foot within reach, ``(T,)``."""
    if feet is None:
        feet = [eval_foot(sk, s, plan.feet[s], times) for s in (0, 1)]
    if pel is None:
        # Only the pelvis' ground position and orientation matter here, not its height.
        pel = plan.pelvis(times, lambda x: np.zeros(len(x)))
    g0 = _root_rotation(pel)
    lim = np.full(len(times), np.inf)
    for s in (0, 1):
        leg = sk.legs[s]
        c = g0 @ leg.hip
        h2 = np.sum((feet[s].ankle[:, :2] - (pel.xy + c[:, :2])) ** 2, axis=-1)
        reach = np.sqrt(np.maximum(leg.reach_max ** 2 - h2, 0.0))
        z = feet[s].ankle[:, 2] + reach - c[:, 2]
        lim = np.where(feet[s].stance, np.minimum(lim, z), lim)
    return lim


def _followed_limit(sk: Skeleton, plan: Plan, tau) -> np.ndarray:
    """The reach limit as a pelvis moving at most V_PELVIS up or down can follow it, ``(T,)``:
    ``min over |s| <= H_PELVIS of limit(tau + s) + V_PELVIS |s|``, taken over a grid of
    GRID_PELVIS (linear between its points) and over every strike and lift, where the limit
    is tightest in a notch narrower than the grid."""
    lo, hi = tau.min() - H_PELVIS, tau.max() + H_PELVIS
    # two points more each side: a grid point never misses a neighbour to rounding
    k0, k1 = int(np.floor(lo / GRID_PELVIS)) - 2, int(np.ceil(hi / GRID_PELVIS)) + 2
    grid = np.arange(k0, k1 + 1) * GRID_PELVIS
    lim = np.minimum(_pelvis_limit(sk, plan, grid), 1e3)  # no planted foot: no limit
    env = lim.copy()
    for j in range(1, int(round(H_PELVIS / GRID_PELVIS)) + 1):
        step = V_PELVIS * j * GRID_PELVIS
        env[:-j] = np.minimum(env[:-j], lim[j:] + step)
        env[j:] = np.minimum(env[j:], lim[:-j] + step)
    out = np.interp(tau, grid, env)
    # just inside each stance's ends (1e-6 s), where the exact limit is
    ends = np.array([t for foot in plan.feet for st in foot for t in (st.t_on + 1e-6, st.t_off - 1e-6)])
    ends = ends[(ends > lo) & (ends < hi)]
    if len(ends):
        at = _pelvis_limit(sk, plan, ends)
        gap = np.abs(tau[:, None] - ends[None, :])
        cone = np.where(gap <= H_PELVIS, at[None, :] + V_PELVIS * gap, np.inf).min(axis=1)
        out = np.minimum(out, cone)
    return out


def _kick_path(sk, side, hip, phi, u, height) -> np.ndarray:
    """Ankle target ``(T, 3)`` of a kicking leg at swing progress ``u (T,)``: back-swing, kick
    up to elevation ``height``, retract."""
    leg = sk.legs[side]
    beta = keyframes(u, [0.0, 0.3, 0.6, 1.0], [0.0, -np.radians(25), height, 0.0])
    dist = leg.reach_max * keyframes(u, [0.0, 0.3, 0.6, 1.0], [0.9, 0.8, 0.99, 0.9])
    fwd, _ = ground_dirs(phi)
    direction = np.concatenate([fwd * np.sin(beta)[:, None], -np.cos(beta)[:, None]], axis=-1)
    return hip + direction * dist[:, None]


def _ankle_target(sk, plan: Plan, side, f: FootTrack, hip, pel: Pelvis) -> np.ndarray:
    """Where the IK puts the ankle ``(T, 3)``: the planned foot, blended into the kick path
    during a kick, with swinging feet pulled into reach (planted ones are, by the pelvis
    height)."""
    leg = sk.legs[side]
    target = f.ankle.copy()
    kick = plan.kick
    if kick is not None and kick.side == side and f.kick.any():
        m = f.kick
        u = f.swing_u[m]
        w = (minjerk(u / 0.2) * minjerk((1.0 - u) / 0.2))[:, None]
        path = _kick_path(sk, side, hip[m], pel.heading[m], u, kick.height)
        target[m] = (1.0 - w) * target[m] + w * path
    v = target - hip
    d = np.linalg.norm(v, axis=-1, keepdims=True)
    swing = ~f.stance[:, None]
    return np.where(swing, hip + v * np.clip(d, leg.reach_min, leg.reach_max) / d, target)


def _synthesize(sk: Skeleton, plan: Plan, t, hand_pose):
    """Poses ``(T, 156)``, trans ``(T, 3)`` and contacts ``(T, 4)`` uint8 of a plan at times
    ``t (T,)``."""
    tau = plan.time_map(t) if plan.time_map is not None else t
    feet = [eval_foot(sk, s, plan.feet[s], tau) for s in (0, 1)]
    pel = plan.pelvis(tau, lambda times: _pelvis_limit(sk, plan, times))
    g0 = _root_rotation(pel)
    # the exact limit, and where the plan follows it, the followed one (the exact one still
    # rules by a few mm where the grid's interpolation is above it)
    z = np.minimum(pel.z, _pelvis_limit(sk, plan, tau, feet, pel))
    if plan.follow_limit:
        z = np.minimum(z, _followed_limit(sk, plan, tau))
    pelvis_pos = np.concatenate([pel.xy, z[:, None]], axis=-1)
    n = len(t)
    local = np.broadcast_to(np.eye(3), (n, N_SMPL_BODY, 3, 3)).copy()
    local[:, 0] = g0
    for s, (hip_j, knee_j, ankle_j) in enumerate(_LEGS):
        f = feet[s]
        hip = pelvis_pos + g0 @ sk.legs[s].hip
        target = _ankle_target(sk, plan, s, f, hip, pel)
        fwd, _ = ground_dirs(f.heading)
        knee_dir = np.concatenate([fwd, np.full((n, 1), 0.5)], axis=-1)
        local[:, hip_j], local[:, knee_j], local[:, ankle_j] = leg_ik(
            sk, s, hip, target, f.g, knee_dir, g0)
    for j, r in plan.upper(tau, pel).items():
        local[:, j] = r
    poses = np.zeros((n, 3 * N_SMPLH_JOINTS))
    poses[:, :3 * N_SMPL_BODY] = rotvec(local[:, :N_SMPL_BODY]).reshape(n, -1)
    poses[:, 3 * N_SMPL_BODY:] = hand_pose
    trans = pelvis_pos - sk.J[0]
    contacts = np.stack([feet[0].heel, feet[1].heel, feet[0].toe, feet[1].toe], axis=-1)
    return poses, trans, contacts.astype(np.uint8)


def _hand_pose(rng) -> np.ndarray:
    """A relaxed, slightly curled hand pose for both hands, ``(90,)`` axis-angle."""
    curl = np.zeros((2, 15, 3))
    for h, sign in ((0, -1.0), (1, 1.0)):
        for f in range(4):                       # index, middle, pinky, ring: curl about z
            base = rng.uniform(0.1, 0.35)
            curl[h, 3 * f:3 * f + 3, 2] = sign * base * np.array([1.0, 1.2, 0.8])
        curl[h, 12:15, 1] = sign * rng.uniform(0.0, 0.2)  # thumb
    return curl.reshape(-1)


def random_betas(rng, n: int = 16) -> np.ndarray:
    """Body shape coefficients ``(n,)`` as AMASS subjects have them (clipped normal)."""
    return np.clip(rng.normal(scale=0.8, size=n), -2.0, 2.0)


def make_sequence(kind: str, fps: float, seconds: float, rng, model=None, *, betas=None):
    """One synthetic motion of ``kind`` (see ``KINDS``) at ``fps`` for ``seconds``.

    ``rng``: a ``numpy.random.Generator`` (the motion depends only on its state, the kind and
    ``seconds``, not on ``fps``: the same seed at another rate samples the same continuous
    motion). ``model``: the body model the poses are planned for (default: the synthetic
    neutral one). Returns ``poses (T, 156)`` float64 (AMASS SMPL+H layout), ``trans (T, 3)``
    float64 metres z up, ``betas (16,)`` float64 and the ground-truth ``contacts (T, 4)`` uint8
    in FOOT_JOINTS order (left heel = left ankle, right heel, left toe, right toe), with
    ``T = round(seconds * fps)`` frames at times ``i / fps``. 20-40k frames per second.
    Sequences are made in blocks of BLOCK frames, so 200k frames take about 0.6 GB; gait
    longer than a minute follows a circle of 10-20 m rather than walking kilometres away.
    """
    if fps <= 0 or not np.isfinite(fps):
        raise ValueError(f"fps must be positive, got {fps}")
    if seconds <= 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    poses, trans, betas, contacts, _ = generate(kind, fps, seconds, rng, model, betas)
    return poses, trans, betas, contacts


def generate(kind, fps, seconds, rng, model=None, betas=None):
    """:func:`make_sequence` without its argument checks, plus the plan's facts (``info``:
    speed, turn angle, ...) for the descriptions: ``(poses, trans, betas, contacts, info)``."""
    model = synthetic_model() if model is None else model
    betas = random_betas(rng) if betas is None else np.asarray(betas, dtype=np.float64)
    sk = shaped_skeleton(model, betas)
    plan = make_plan(kind, rng, sk, float(seconds))
    hand = _hand_pose(rng)
    n = max(2, int(round(seconds * fps)))
    t = np.arange(n) / float(fps)
    # Every frame depends on its time only, so long sequences are made a block at a time.
    parts = [_synthesize(sk, plan, t[a:a + BLOCK], hand) for a in range(0, n, BLOCK)]
    poses, trans, contacts = (np.concatenate(p) for p in zip(*parts))
    return poses, trans, betas, contacts, plan.info
