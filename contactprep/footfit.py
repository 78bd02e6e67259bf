"""Foot clean-up by fitting: every frame's foot placement chosen at once, by minimising the
contact-weighted foot speed itself, each foot moved as one rigid body.

:func:`cleanup.clean_feet` pins each predicted stance at one place chosen by rule (the median
of its raw contact frames, moved into the legs' reach) and fades in and out of it. Where a
generated model steps, that leaves several times what the legs' reach allows
(``cleanup.slide_floor``): the pin is chosen before the reach of every held frame is known,
and the fades cut a run's short swings. :func:`fit_feet` solves for the whole motion instead.

Variables, per leg and frame: an ankle offset ``d`` (3) and a rotation ``r`` (3, axis-angle)
of the raw heel and toe about the ankle; per frame a pelvis drop ``u`` in ``[0, max_drop]``.
Lengths are in units of L, the legs' median thigh + shin (``max_drop`` as
``cleanup.MAX_DROP``: 0.1 L), and time in frames, so the problem is the same step for step
whatever the joints' units, and whatever the frame rate but for one floor (``ACC_FLOOR``,
in legs per second^2, below). The joints they give:

- hip' = hip - u up (the root and everything above the legs come down with it);
- ankle = hip' + (raw ankle + d - hip') min(1, reach / |raw ankle + d - hip'|): the leg's
  reach (thigh + shin of that frame, or the raw hip-ankle distance where a straight leg
  rounds longer) is a hard constraint, not a penalty;
- heel, toe = ankle + R(r) (raw joint - raw ankle): the foot is rigid, its bones exact;
- the knee by two-bone IK (``ik.two_bone_ik``) with the frame's own thigh and shin.

Objective, a sum of terms without units (each over a scale of the raw motion itself, or a
floor); x the
four foot joints, s their speeds (central differences, sqrt(|v|^2 + eps^2), eps = ``EPS`` = 3e-4
L a frame), w the contact probabilities where they are >= 0.2 (``SOFT_THRESHOLD``) and 0 below,
where the head says swing:

    sum_c mean_t w s / (the same of the raw motion)        the contact-weighted foot speed
    + smooth (sum_j mean_t |D2(x_j - x_raw,j)|^2 + 100 mean_t |D2 u|^2) / A
        the corrections' second differences over A = max(a raw foot joint's mean squared
        one, (ACC_FLOOR / fps^2)^2): no jumps, and no pull on frames nobody moves (the drop
        weighs more: it moves the whole upper body)
    + 10 mean_tc relu(s - s_max)^2 / s_max^2
        no foot faster than the raw motion's fastest (a swing is not whipped to win stance
        frames)
    + BAND mean_tc (relu(y - y_hi)^2 + relu(y_lo - y)^2) / (0.1 L)^2,  BAND = 10
        each foot joint between its lowest raw height and its grounded ceiling
        (``slide_floor``'s: the higher of its raw height and its highest on a frame at
        p >= 0.5); soft: on the stepping samples no foot ends more than 6 mm above it
    + 0.1 mean |d|^2 / L^2        ties broken towards the raw motion

``smooth`` = 0.01 (``SMOOTH``): on the stepping models of BENCHMARKS.md ("Round 19") the
fitted motions then jerk (mean |second difference| of all joints) about as much as the pinned
clean-up's, at or below it on most; without the term the pelvis drop jumps its whole cap in
a frame.

Why A has a floor, ``ACC_FLOOR`` = 3 legs/s^2 (0.019 L a frame^2 at 12.5 fps, 2.4 m/s^2 for a
0.8 m leg): a gliding foot has almost no second differences of its own (on the small models'
gliding walks and runs, RMS 0.002-0.007 L a frame^2, against 0.03-0.11 where they step), and
measured against those alone every correction's bend weighed tens to thousands of times more
than on a stepping motion. Holding such a foot then cost more than its sliding, and the fit's
optimum slid: on the constructed stance of ``tests/test_footfit.py`` (a foot held for 20
frames while the body travels 0.76 m) the fit left 184 / 219 / 272 / 326 mm/s of the raw 900
at 800 / 1600 / 3000 / 6000 steps, nearer the raw the longer it ran. With the floor it leaves
0.9-1.0 mm/s at 800-3000 steps: held, its optimum found. The gliding walks of BENCHMARKS.md
"Round 25" keep up to 65 % less of their sliding (the walkthrough model's five 0.72-0.84 ->
0.64-0.76), held near the ends of a long predicted stance and moved at up to the raw top
speed in between, at a cost in smoothness (on three of them the joints' mean |second
difference| is 2.6-3.3 mm a frame^2 against the raw 1.1-1.4); every stepping motion there is
above the floor, so their fits are unchanged to the bit. ``EPS``^2 stays under A as a last
floor, for frame rates so high that ACC_FLOOR / fps^2 rounds to nothing.

Adam, ``STEPS`` steps with a cosine decay from a start (the raw motion, d = r = u = 0, or a
clean-up's placement), deterministic on CPU (float64). The problem is not convex (the
reach's sphere, the rotations), so a start matters: from the raw motion, a stance the legs can
hold only with the pelvis down may end in a foot that slides at half the body's pace where
the pinned clean-up holds it. Started from the pinned placement it usually ends below it, but
not always (a pinned foot that moves faster than the speed cap allows is slowed into
sliding): :func:`fit_clean` therefore keeps the better of the two.

What it keeps: every bone's length on every frame (the thigh and shin by IK, the foot rigid);
the root's ground path (x, z). A leg with no probability at or above 0.2 and no pelvis drop
comes back bit for bit (the placement is written as raw + corrections that are exactly 0
there, so their gradient is exactly 0 and they stay); and so does the whole motion where no
foot has one. What it does not: hold a stance at one exact place (a contact frame's speed is
small, not 0); keep swing frames near a stance as they were (the corrections fade out
smoothly rather than within the pinned clean-up's three frames: on eight stepping samples the
foot joints moved 87 mm on average on frames below 0.2, the pinned clean-up's 82 mm); keep the
pelvis up far from the stances that need it down (the drop is smooth, not a pull back to 0);
give one answer whatever the input's rounding. The problem is not convex and Adam amplifies
rounding: the same motion moved 1.2 m along the floor (its float32 coordinates rounded afresh,
~1e-4 mm) comes back with joints up to 66 mm apart (the median motion's largest difference
0.8-6.1 mm over four folders of ten generated motions; contact-frame feet 0-5 mm apart on
average) at the same contact-weighted speed to 0.3 % of the raw (BENCHMARKS.md "Round 28",
``benchmarks/clean_feet.py --shifted``); the pinned clean-up moves by at most 0.002 mm there.
The fit starts from the pinned placement worked out in float64, whatever the input's dtype:
the pins hold ankles a millionth of a leg inside the reach, and rounded to float32 they fall
either side of its edge, a kink of the objective where the gradient jumps, so Adam's first
steps (near sign steps) went either way; that start left ten times the spread (up to 13 cm,
medians 24-68 mm). So a float32 motion gets the fit of the same motion in float64, to the
rounding of its output. A mirrored, quarter-turned or
time-reversed motion, whose coordinates round alike, gives the mirrored, turned or reversed
fit to 1e-12 mm after 60 steps (``tests/test_symmetry.py``), 1e-5 mm after 200 and 0.2-0.6
mm after 800: the order of its sums' rounding, amplified in turn.
:func:`fit_clean` is the clean-up that ``generate --clean-feet`` and ``evaluate --clean-feet``
run (``--pinned``: :func:`cleanup.clean_feet` alone): the pinned clean-up, the fit started from
it, and of the two the one that slides less (the pinned clean-up itself returns the raw motion
where it would slide more). It costs about 1.1 s a 5 s motion alone on one CPU core
(benchmarks/clean_feet.py --timing, 2026-12-24), against milliseconds for
:func:`cleanup.clean_feet`; :func:`fit_many` and :func:`fit_clean_many` (what ``generate``
and ``evaluate`` call) solve many motions together,
one Adam run for as many as fill ``BATCH_FRAMES`` padded frames (sorted by length, each
padded to the batch's longest), each motion's loss its own over its own frames: the same
motions as one at a time (to the bit in BENCHMARKS.md's runs), about 0.1 s a generated
motion on 2 cores for an evaluation split (BENCHMARKS.md "Round 20").
"""
from __future__ import annotations

import numpy as np
import torch

from .cleanup import (CONTACT_THRESHOLD, LEGS, MAX_DROP, SOFT_THRESHOLD, _leg_reach, clean_feet,
                      contact_weighted_speed)
from .ik import _UP, two_bone_ik
from .skeletons import MODEL_FPS, N_MMM

SMOOTH = 0.01
# The smoothness term's scale is never below this foot acceleration, in legs per second^2
# (module docstring): a gliding raw foot has too little of its own to measure bends against.
ACC_FLOOR = 3.0
# The pelvis drop's second differences weigh this much more than a foot joint's: the drop
# moves the whole upper body, where a jerk shows most.
DROP_SMOOTH = 100.0
STEPS = 800
# The height band's weight: 100 or 1000 keep the feet nearer their ceilings (within 1.1 and
# 0.1 mm on the stepping samples, against 6 mm) but leave more sliding (BENCHMARKS.md "Round 19").
BAND = 10.0
# |v| is taken as sqrt(|v|^2 + EPS^2), EPS in legs a frame (3 mm/s at 12.5 fps for a 0.8 m
# leg): smooth at 0, far below any visible slide; of 1e-4, 3e-4 and 1e-3 the one that left
# the least on stepping motions (BENCHMARKS.md, "Round 19").
EPS = 3e-4
# Adam's step sizes, per step: ankle offsets and pelvis drop in units of L, rotations in radians.
LR_OFFSET, LR_DROP, LR_ROTATION = 0.006, 0.002, 0.01

# Padded frames solved together at most (fit_many): 256 motions of 64 frames, about 460 MB at
# its peak. Larger batches keep both cores busy: a 5 s motion's step costs 0.20 ms at 64
# motions a batch, 0.13 ms at 256, 0.11 ms at 512 (BENCHMARKS.md "Round 20").
BATCH_FRAMES = 16384

_LEG_JOINTS = ("knee", "ankle", "heel", "toe")


def _rotate(r, v):
    """Rodrigues: axis-angle ``r`` (..., 3) applied to ``v`` (..., 3); exact identity at r = 0."""
    theta = torch.sqrt((r * r).sum(-1, keepdim=True) + 1e-24)
    k = r / theta
    c, s = torch.cos(theta), torch.sin(theta)
    return v * c + torch.cross(k, v, dim=-1) * s + k * (k * v).sum(-1, keepdim=True) * (1 - c)


def _gradient(x):
    """np.gradient along dim -2 (frames): central differences, one-sided at the ends."""
    return torch.cat([x[..., 1:2, :] - x[..., :1, :], (x[..., 2:, :] - x[..., :-2, :]) / 2,
                      x[..., -1:, :] - x[..., -2:-1, :]], dim=-2)


def _second(x):
    return x[..., 2:, :] - 2 * x[..., 1:-1, :] + x[..., :-2, :]


def _start(raw, start, L, cap):
    """The variables (d, r, u) in units of L that put the rigid feet where ``start`` (a clean-up
    of ``raw`` that moves the legs and lowers everything above them, as ``clean_feet`` does)
    has its ankles, turned by the smallest rotation from the raw heel->toe direction to
    ``start``'s; legs ``start`` left alone start at 0 exactly."""
    T = len(raw)
    d, r = np.zeros((2, T, 3)), np.zeros((2, T, 3))
    u = np.clip((raw[:, 0, 1] - start[:, 0, 1]) / L, 0.0, cap)
    for side, leg in enumerate(LEGS):
        same = np.all(start[:, [leg[k] for k in _LEG_JOINTS]] == raw[:, [leg[k] for k in _LEG_JOINTS]],
                      axis=(1, 2))
        d[side] = (start[:, leg["ankle"]] - raw[:, leg["ankle"]]) / L
        a = raw[:, leg["toe"]] - raw[:, leg["heel"]]
        b = start[:, leg["toe"]] - start[:, leg["heel"]]
        a, b = (x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12) for x in (a, b))
        axis = np.cross(a, b)
        sin, cos = np.linalg.norm(axis, axis=-1, keepdims=True), np.sum(a * b, axis=-1, keepdims=True)
        r[side] = axis / np.maximum(sin, 1e-12) * np.arctan2(sin, cos)
        d[side][same], r[side][same] = 0.0, 0.0
    return d, r, u


def _check(raw, p, start, smooth, steps, max_drop, fps):
    if raw.ndim != 3 or raw.shape[1:] != (N_MMM, 3):
        raise ValueError(f"joints must be (T, {N_MMM}, 3), got shape {raw.shape}")
    if p.shape != (len(raw), 4):
        raise ValueError(f"contact_prob must be ({len(raw)}, 4), got shape {p.shape}")
    if not (np.isfinite(raw).all() and np.isfinite(p).all()):
        raise ValueError("joints and contact_prob must be finite")
    if start is not None and (np.shape(start) != raw.shape or not np.isfinite(start).all()):
        raise ValueError(f"start must be finite and shaped as the joints, {raw.shape}; got "
                         f"shape {np.shape(start)}")
    if not (smooth >= 0 and int(steps) == steps and steps >= 0
            and (max_drop is None or max_drop >= 0)
            and isinstance(fps, (int, float, np.number)) and np.isfinite(fps) and fps > 0):
        raise ValueError(f"need smooth >= 0, steps a whole number >= 0, max_drop >= 0 or None and "
                         f"fps > 0; got {smooth}, {steps}, {max_drop}, {fps}")


def _problem(raw, p, start, max_drop, floor_p, fps):
    """One motion's fixed data and starting variables (numpy, units of L), or None where there
    is nothing to fit (fewer than 3 frames, nothing weighed)."""
    T = len(raw)
    if T < 3 or not (p >= floor_p).any():
        return None
    # Everything is solved in units of the legs' median thigh + shin (L), per frame: the
    # same problem, step for step, whatever the joints' units, and whatever the frame rate
    # but for ACC_FLOOR.
    hips, reach = _leg_reach(raw, short=0.0)
    L = float(np.median(reach))
    # Never short of where the raw ankle is (a straight leg, to rounding): the clamp must not
    # move a foot nobody asked to move.
    ankles = np.stack([raw[:, leg["ankle"]] for leg in LEGS], axis=1)
    reach = np.maximum(reach, np.linalg.norm(ankles - hips, axis=-1))
    legs = {k: np.stack([raw[:, leg[k]] for leg in LEGS]) / L for k in ("hip", "ankle", "heel", "toe")}
    foot = np.stack([legs["heel"], legs["toe"]], axis=1)  # (2 legs, 2 joints, T, 3)
    prob = np.stack([[p[:, leg["heel_channel"]], p[:, leg["toe_channel"]]] for leg in LEGS])
    prob = prob * (prob >= floor_p)  # (2, 2, T); below floor_p the head says "swing": no pull
    height = foot[..., 1]
    stance_top = np.where(prob >= CONTACT_THRESHOLD, height, -np.inf).max(-1, keepdims=True)
    speed = np.sqrt((np.gradient(foot, axis=-2) ** 2).sum(-1) + EPS ** 2)
    s_raw = float((prob * speed).mean(-1).sum())
    if not s_raw > 0:
        return None
    second = foot[..., 2:, :] - 2 * foot[..., 1:-1, :] + foot[..., :-2, :]
    cap = np.inf if max_drop is None else max_drop
    if start is None:
        d, r, u = np.zeros((2, T, 3)), np.zeros((2, T, 3)), np.zeros(T)
    else:
        d, r, u = _start(raw, np.asarray(start, dtype=np.float64), L, cap)
    return {"L": L, "hip": legs["hip"], "ankle": legs["ankle"], "foot": foot,
            "offsets": foot - legs["ankle"][:, None], "reach": (reach.T / L)[..., None],
            "prob": prob, "y_hi": np.maximum(height, stance_top), "y_lo": height.min(-1, keepdims=True),
            "s_raw": s_raw, "s_max": float(speed.max()),
            "acc_ref": max(float((second ** 2).sum(-1).mean()), (ACC_FLOOR / fps ** 2) ** 2, EPS ** 2),
            "cap": cap, "d": d, "r": r, "u": u}


# The arrays of a problem that run over frames, and the frame axis of each: a batch pads them
# to its longest motion.
_FRAMED = {"hip": 1, "ankle": 1, "foot": 2, "offsets": 2, "reach": 1, "prob": 2, "y_hi": 2,
           "d": 1, "r": 1, "u": 0}


def _pad(q, T):
    """Problem ``q`` padded to ``T`` frames: the geometry repeats its last frame (finite, in
    reach), the probabilities and variables are 0 there (nothing weighed, nothing moved)."""
    out = dict(q)
    for k, axis in _FRAMED.items():
        a = q[k]
        width = [(0, 0)] * a.ndim
        width[axis] = (0, T - a.shape[axis])
        zero = k in ("prob", "d", "r", "u")
        out[k] = np.pad(a, width, mode="constant" if zero else "edge")
    return out


def _masks(lengths) -> dict:
    """Frame masks of a batch padded to its longest motion: ``n`` (B,) the lengths, ``valid``
    (B, 1, 1, T) a motion's own frames, ``valid2`` (B, T - 2) its own second differences,
    ``last`` (B, 1, 1, T, 1) its last frame."""
    T = max(lengths)
    n = torch.tensor(lengths, dtype=torch.float64)
    frame = torch.arange(T)
    return {"n": n, "valid": (frame[None] < n[:, None]).double()[:, None, None],
            "valid2": (frame[None, : T - 2] < n[:, None] - 2).double(),
            "last": (frame[None] == n[:, None] - 1)[:, None, None, :, None]}


def _place(t, d, r, u):
    """The placed ankles (B, 2, T, 3) and feet (B, 2 legs, 2 joints, T, 3), units of L, of
    the variables d (B, 2, T, 3), r (B, 2, T, 3), u (B, T) on a batch's tensors ``t``.

    Written as raw + corrections, each exactly 0 where nothing moved: a joint nobody moves
    stays bit for bit, so its gradient is exactly 0 too (Adam would turn a rounding-sized
    gradient into a full step)."""
    v = t["ankle"] + d - (t["hip"] - u[:, None, :, None] * t["up"])
    norm = torch.sqrt(v.pow(2).sum(-1, keepdim=True) + 1e-24)
    # Onto the reach's sphere where beyond it; exactly 0 within it (and on it, to rounding:
    # a straight raw leg does not move).
    shift = d + v * torch.where(norm > t["reach"] * (1 + 1e-9), t["reach"] / norm - 1.0, 0.0)
    turn = _rotate(r[:, :, None], t["offsets"]) - t["offsets"]
    return t["ankle"] + shift, t["foot"] + shift[:, :, None] + turn


def _objective(t, m, d, r, u, smooth):
    """(B,) each motion's objective (the module docstring's sum of terms) at the variables
    (as :func:`_place`), with the batch's tensors ``t`` and masks ``m`` (:func:`_masks`)."""
    _, feet = _place(t, d, r, u)
    n, valid, valid2 = m["n"], m["valid"], m["valid2"]
    # np.gradient over each motion's own frames: one-sided on its last, not central across
    # into the padding.
    back = torch.cat([feet[..., 1:2, :] - feet[..., :1, :], feet[..., 1:, :] - feet[..., :-1, :]], dim=-2)
    speed = torch.sqrt(torch.where(m["last"], back, _gradient(feet)).pow(2).sum(-1) + EPS ** 2)  # (B, 2, 2, T)
    y = feet[..., 1]
    per = (slice(None),) + (None,) * 3  # a per-motion scalar against (B, 2, 2, T)

    def over_t(x):
        # (B, 2, 2, T) -> (B,): the sum over each motion's own frames (padded ones weigh 0) / T.
        return (x * valid).sum((-1, -2, -3)) / n

    return (over_t(t["prob"] * speed) / t["s_raw"]
            + smooth * ((_second(feet - t["foot"]).pow(2).sum(-1) * valid2[:, None, None]).sum((-1, -2, -3))
                        + DROP_SMOOTH * (_second(u[..., None])[..., 0].pow(2) * valid2).sum(-1))
            / (n - 2) / t["acc_ref"]
            + 10 * over_t((torch.relu(speed - t["s_max"][per]) / t["s_max"][per]).pow(2)) / 4
            + BAND * over_t(torch.relu(y - t["y_hi"]).pow(2)
                            + torch.relu(t["y_lo"] - y).pow(2)) / 4 / 0.1 ** 2
            + 0.1 * d.pow(2).sum((-1, -2, -3)) / (2 * n))


def _batch(problems):
    """The tensors of problems padded to the longest (and ``up``, the vertical): (``t``,
    masks, (d, r, u) to solve for)."""
    lengths = [len(q["u"]) for q in problems]
    problems = [_pad(q, max(lengths)) for q in problems]
    t = {k: torch.tensor(np.stack([q[k] for q in problems])) for k in
         ("hip", "ankle", "foot", "offsets", "reach", "prob", "y_hi", "y_lo", "s_raw", "s_max",
          "acc_ref", "cap")}
    t["up"] = torch.tensor(_UP)
    d, r, u = (torch.tensor(np.stack([q[k] for q in problems]), requires_grad=True) for k in "dru")
    return t, _masks(lengths), (d, r, u)


def _solve(problems, smooth, steps):
    """Adam on a batch of problems at once, padded to the longest: each motion's loss is its
    own, over its own frames (the batch's is their sum, Adam works element by element, and a
    padded frame gets exactly zero gradient), so a motion ends as it would alone, to
    rounding. -> per problem (ankle (2, T, 3), feet (2, 2, T, 3), drop (T,), moved (2, T)),
    in units of L, each at its own length T."""
    t, m, (d, r, u) = _batch(problems)
    with torch.enable_grad():  # also when called under torch.no_grad()
        opt = torch.optim.Adam([{"params": [d], "lr": LR_OFFSET}, {"params": [r], "lr": LR_ROTATION},
                                {"params": [u], "lr": LR_DROP}])
        # Cosine decay to 0: Adam at a constant rate would end hopping about the optimum by a
        # step's size (mm); decayed, the last steps are fine ones.
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.5 * (1 + np.cos(np.pi * k / steps)))
        for _ in range(int(steps)):
            loss = _objective(t, m, d, r, u, smooth).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            with torch.no_grad():
                u.copy_(torch.minimum(u.clamp(min=0.0), t["cap"][:, None]))

    with torch.no_grad():
        ankle, feet = _place(t, d, r, u)
    moved = (d.detach().abs().sum(-1) + r.detach().abs().sum(-1)) > 0  # (B, 2, T)
    return [(ankle[b, :, :k].numpy(), feet[b, :, :, :k].numpy(), u[b, :k].detach().numpy(),
             moved[b, :, :k].numpy()) for b, k in enumerate(m["n"].long().tolist())]


def _assemble(raw, L, ankle, feet, drop, moved):
    """The fitted motion (T, 21, 3) from a solution in units of L: everything above the legs
    lowered by the drop, each leg re-solved by two-bone IK where its foot moved or its hip
    came down."""
    ankle, feet, drop = ankle * L, feet * L, drop * L
    out = raw.copy()
    upper = [i for i in range(N_MMM) if i not in {leg[k] for leg in LEGS for k in _LEG_JOINTS}]
    out[:, upper] -= drop[:, None, None] * _UP
    for side, leg in enumerate(LEGS):
        g = np.flatnonzero(moved[side] | (drop > 0))
        if not len(g):
            continue
        down = drop[g, None] * _UP  # the raw leg lowered with its hip: same lengths and bend
        hip, knee, ank = (raw[g, leg[k]] - down for k in ("hip", "knee", "ankle"))
        target = ankle[side, g]  # where nothing moved the foot: its raw ankle (within reach)
        new_knee, new_ankle, _ = two_bone_ik(hip, knee, ank, target,
                                             pole_hint=raw[g, leg["toe"]] - raw[g, leg["heel"]])
        shift = new_ankle - target  # ~0: the ankle was placed within reach
        out[g, leg["knee"]], out[g, leg["ankle"]] = new_knee, new_ankle
        out[g, leg["heel"]], out[g, leg["toe"]] = feet[side, 0, g] + shift, feet[side, 1, g] + shift
    return out


def fit_many(joints, probs, *, starts=None, fps=MODEL_FPS, max_drop=MAX_DROP, smooth=SMOOTH,
             steps=STEPS, floor_p=SOFT_THRESHOLD, batch=None) -> list:
    """:func:`fit_feet` of many motions (lists of (T_i, 21, 3) and (T_i, 4); ``starts``: a
    list of starts or None), solved together, sorted by length and padded to each batch's
    longest, as many a batch as fit in ``BATCH_FRAMES`` padded frames (and at most ``batch``
    motions, None: no other limit): the same motions as one at a time (to rounding), several
    times faster. -> list of (T_i, 21, 3) float64."""
    raws = [np.asarray(j, dtype=np.float64) for j in joints]
    ps = [np.asarray(p, dtype=np.float64) for p in probs]
    if len(ps) != len(raws) or (starts is not None and len(starts) != len(raws)):
        raise ValueError(f"{len(raws)} motions but {len(ps)} contact arrays"
                         + ("" if starts is None else f" and {len(starts)} starts"))
    starts = [None] * len(raws) if starts is None else list(starts)
    for raw, p, st in zip(raws, ps, starts):
        _check(raw, p, st, smooth, steps, max_drop, fps)
    out = [raw.copy() for raw in raws]
    if steps == 0:
        return out
    problems = {i: _problem(raws[i], ps[i], starts[i], max_drop, floor_p, fps) for i in range(len(raws))}
    # Sorted by length, so that a batch pads its motions by little.
    ids = sorted((i for i, q in problems.items() if q is not None), key=lambda i: len(raws[i]))
    limit = len(ids) if batch is None else batch
    while ids:
        # Ascending lengths: the next motion is the batch's longest if it joins.
        k = 1
        while k < min(len(ids), limit) and (k + 1) * len(raws[ids[k]]) <= BATCH_FRAMES:
            k += 1
        chunk, ids = ids[:k], ids[k:]
        for i, sol in zip(chunk, _solve([problems[i] for i in chunk], smooth, steps)):
            out[i] = _assemble(raws[i], problems[i]["L"], *sol)
    return out


def fit_feet(joints_mm, contact_prob, *, fps=MODEL_FPS, max_drop=MAX_DROP, smooth=SMOOTH,
             steps=STEPS, floor_p=SOFT_THRESHOLD, start=None) -> np.ndarray:
    """The fitted clean-up of one motion (module docstring): (T, 21, 3) MMM joints, y up, with
    (T, 4) contact probabilities in FOOT_JOINTS order -> (T, 21, 3) float64. ``fps``: the
    motion's frame rate (it sets ``ACC_FLOOR`` per frame^2). ``max_drop``: the
    pelvis drop's cap, a fraction of L (None: none); ``smooth``, ``steps``: the docstring's;
    ``floor_p``: probabilities below it weigh 0; ``start``: a clean-up of the same motion (as
    ``cleanup.clean_feet`` returns it; of the motion in float64, as :func:`fit_clean` makes it,
    so that float32 has not moved its ankles across the reach's edge) whose ankles, foot
    directions and pelvis drop the fit starts from (None: the raw motion). A motion of fewer
    than 3 frames, or with no probability at or above ``floor_p``, comes back unchanged.
    ValueError names a wrong shape, a non-finite value or a bad setting."""
    return fit_many([joints_mm], [contact_prob], starts=None if start is None else [start],
                    fps=fps, max_drop=max_drop, smooth=smooth, steps=steps, floor_p=floor_p,
                    batch=1)[0]


def fit_clean_many(joints, probs, *, fps=MODEL_FPS, max_drop=MAX_DROP, smooth=SMOOTH,
                   steps=STEPS, batch=None) -> list:
    """:func:`fit_clean` of many motions (lists as :func:`fit_many`'s), the fits solved
    together (:func:`fit_many`): the same results, several times faster."""
    js = [np.asarray(j) for j in joints]
    pinned = [clean_feet(j, p, fps=fps, max_drop=max_drop) for j, p in zip(js, probs)]
    # The fit starts from the pinned placement at its own precision (module docstring): the
    # pins hold ankles a millionth of a leg inside the reach, float32 rounds them to either
    # side of its edge, a kink of the objective, and Adam's first steps went either way.
    starts = [pin if j.dtype == np.float64 else clean_feet(j.astype(np.float64), p, fps=fps, max_drop=max_drop)
              for j, p, pin in zip(js, probs, pinned)]
    fitted = fit_many(js, probs, starts=starts, fps=fps, max_drop=max_drop, smooth=smooth,
                      steps=steps, batch=batch)
    out = []
    for pin, fit, p in zip(pinned, fitted, probs):
        fit = fit.astype(pin.dtype, copy=False)  # compared as returned
        slide = [float(contact_weighted_speed(m, p, fps).sum()) for m in (pin, fit)]
        out.append(fit if slide[1] < slide[0] else pin)
    return out


def fit_clean(joints_mm, contact_prob, *, fps=MODEL_FPS, max_drop=MAX_DROP, smooth=SMOOTH,
              steps=STEPS) -> np.ndarray:
    """:func:`cleanup.clean_feet` (which keeps the raw motion where it would slide more), then
    :func:`fit_feet` started from its placement; of the two, the one with the lower
    contact-weighted foot speed (:func:`cleanup.contact_weighted_speed`, every probability
    weighing). (T, 21, 3) in the input's float dtype (integers: float64)."""
    return fit_clean_many([joints_mm], [contact_prob], fps=fps, max_drop=max_drop, smooth=smooth,
                          steps=steps, batch=1)[0]


__all__ = ["fit_feet", "fit_clean", "fit_many", "fit_clean_many", "SMOOTH", "ACC_FLOOR", "STEPS", "EPS",
           "DROP_SMOOTH", "BAND", "BATCH_FRAMES"]
