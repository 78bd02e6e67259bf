"""Foot clean-up: pin a generated motion's feet where its own contact head says "contact".

A text-to-motion model predicts, with every motion, the probability that each foot joint
touches the floor (FOOT_JOINTS order: left heel, right heel, left toe, right toe). Where
that probability stays at or above a threshold, the joint should not move; generated feet
still slide there. :func:`clean_feet` removes the slide on MMM joints alone (no body
model), by moving the feet, lowering the pelvis where the legs fall short, and re-solving
the legs:

1. **Segments.** For each foot channel, every run of consecutive frames with
   ``prob >= threshold`` is a contact segment; two runs with only frames at
   ``prob >= 0.2`` (``soft_threshold``) between them are one (a flicker of the prediction,
   not a step).
2. **Pins, one placement per foot** (:func:`foot_pins`). Each segment's pin starts at the
   per-coordinate median of the joint's raw positions over its contact frames (a segment
   bridged over lower ones may lift the foot there): ground position (x, z) and height (y)
   alike. The median, not the first frame, because the first and last frames of
   a predicted segment are the least certain, and because it halves the largest correction
   a steady slide needs. The height is held as it is, not snapped to y = 0: MMM's heel and
   toe joints sit a few centimetres above the floor even when planted. Where a heel and a
   toe segment share frames (foot flat), their pins are made one rigid placement: every
   pair of a stance (heel and toe segments chained by shared frames, as when a toe stays
   down while the heel lifts and lands again) at the raw foot's own offset toe - heel over
   its shared frames, the stance as a whole where its pins are nearest their medians, so a
   rigid foot meets both joints in every pair. The pins of one stance are then moved
   together along the ground, as little as it takes, to where the legs (hips as they are)
   reach them on every frame, where such a place exists.
3. **Holding and blending** (:func:`hold_corrections`). A segment's frames, and the frame
   on each side of it, are held exactly at the pin: the speed of a frame is a central
   difference over its two neighbours, so a segment's first and last frames are only still
   if their neighbours are. Over ``blend_frames`` frames further out the joint is drawn
   towards the pin with a raised-cosine weight (``w * pin + (1 - w) * raw``), raised to
   ``(p - 0.2) / (threshold - 0.2)`` on frames next to the segment whose probability is in
   [0.2, threshold) (they count in the contact-weighted speed as much as the head believes
   in them); a run of such frames with no segment in it is drawn, with the same weights,
   towards its own median. Nothing jumps; where two segments' pulls overlap (a short swing, a flicker of
   the prediction) both pull, weights summing to at most 1.
4. **Foot.** Heel and toe of one foot are placed together as a rigid body with the raw
   frame's own foot geometry, put where it best meets both targets, a held joint
   (weight 1) outweighing a fading one without bound so it is met exactly; where both are
   held the foot takes its pins' spacing, so both are exact (the ankle keeping its raw
   distances from heel and toe). Where one is held the foot
   turns to point from one target to the other, unless that leaves the raw direction by
   more than 60 degrees (a fading target leaning towards another stance's pin); where both
   only fade it is moved without turning (they can point anywhere). The ankle follows by
   the smallest rotation that turns the raw heel->toe direction into the new one.
5. **Pelvis.** Where a placed ankle is farther from its hip than thigh + shin, the root
   and everything above the legs (hips included) come straight down, rigidly, by the least
   amount that brings both ankles in reach (:func:`drop_to_reach`), at most ``max_drop``
   times the legs' median thigh + shin. The drop over time is a running maximum smoothed
   with a raised cosine (:func:`smooth_above`): never less than needed, no jumps, zero far
   from where it is needed. The root's ground trajectory (x, z) is never changed.
6. **Leg.** Analytic two-bone IK moves the knee so the (lowered) hip reaches the new
   ankle with the raw frame's own thigh and shin lengths, the knee bending the way the raw
   knee does (its offset from the raw hip-ankle line; towards the toes where the raw leg is
   nearly straight); a leg whose foot is free but whose hip came down keeps its raw ankle
   and bends more. An ankle still out of reach is brought, at its own height, along the
   ground towards the hip until the fully extended leg reaches it (a held foot then slides
   on the floor rather than being lifted off it by a leg stretched along the hip->pin
   line; where its height alone is out of reach, as under a hip that hops, the leg points
   straight down and the foot rises by that gap only), and the whole foot is shifted with
   the ankle, so the foot's bones keep their lengths.

7. **The least sliding.** Steps 1-6 run twice, with the soft rules of steps 1 and 3 and
   without them, and the motion keeps the try whose contact-weighted foot speed
   (:func:`contact_weighted_speed`, with its own probabilities) is lower; if both exceed the
   raw motion's, the raw motion comes back unchanged. The soft rules help where the
   prediction dips inside a stance the leg can hold (walking); where a blurred prediction
   bridges strides the leg cannot hold (a generated run whose p never leaves 0.2-0.5), the
   foot would be dragged after an unreachable pin and slide more than it did.

Every bone keeps its raw length on every frame, except heel-toe on frames where heel and toe
are both held: the foot then takes its pins' spacing (the raw heel-toe distance's median
over the motion), and the ankle sits at its raw distances from both on that new side. Where
nothing is held and the pelvis is not lowered, every joint is copied, bit for bit.

Units are whatever the joints are in (the toolkit's generated motions: MMM millimetres, y
up, floor at y = 0, 12.5 fps); y must be up. Pure numpy; imports only ``skeletons``, the leg
geometry of ``ik`` and, for :func:`slide_floor`, ``footpath``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import footpath
from .ik import _EPS, _UP, _unit, place_foot, two_bone_ik
from .skeletons import FOOT_JOINTS, FOOT_MMM_INDICES, MMM_BONES, MODEL_FPS, N_MMM

CONTACT_THRESHOLD = 0.5
# Fade length when blend_frames is not given: about a quarter second, 3 frames at 12.5 fps,
# short next to a 0.4-0.7 s stance yet long enough that the fade is not a one-frame step.
DEFAULT_BLEND_SECONDS = 0.24
# Frames next to a segment with p in [SOFT_THRESHOLD, threshold) are pulled part-way.
SOFT_THRESHOLD = 0.2
# The pelvis comes down at most this fraction of thigh + shin (8 cm for a 0.8 m leg): enough
# for a held foot at heel strike or push-off, small next to a generated motion's own error.
MAX_DROP = 0.1
# Frames held on each side of a segment: one, the reach of a central difference.
HOLD_MARGIN = 1

# Per leg: MMM indices of hip, knee, ankle, heel, toe, and the FOOT_JOINTS channels of its
# heel and toe.
LEGS = (
    {"name": "left", "hip": 11, "knee": 12, "ankle": 13, "heel": 14, "toe": 15,
     "heel_channel": FOOT_JOINTS.index("LMrot"), "toe_channel": FOOT_JOINTS.index("LF")},
    {"name": "right", "hip": 16, "knee": 17, "ankle": 18, "heel": 19, "toe": 20,
     "heel_channel": FOOT_JOINTS.index("RMrot"), "toe_channel": FOOT_JOINTS.index("RF")},
)


@dataclass(frozen=True)
class FootCleanup:
    """What :func:`clean_feet_details` did.

    ``joints`` (T, 21, 3): the cleaned motion, dtype of the input. ``weights`` (T, 4) in
    [0, 1], FOOT_JOINTS order: how strongly each foot joint was held (1 in its contact
    segments, the fades outside, 0 where untouched).
    ``targets`` (T, 4, 3): where each foot joint was asked to be (its raw position where the
    weight is 0). ``unreachable`` (T, 2) bool, legs (left, right): the ankle the feet asked
    for was out of the leg's reach on that frame, so the foot stops short of its pin: at the
    pin's height where the extended leg reaches it (step 6 of the module docstring). ``segments``: per channel, a tuple of
    ``(start, stop)`` frame ranges (stop exclusive). ``blend_frames``: the fade length used.
    ``pelvis_drop`` (T,) >= 0: how far the root and everything above the legs came straight
    down on each frame (joint units). ``soft``: the try kept used the soft rules (step 7 of
    the module docstring); ``kept_raw``: every try slid more than the raw motion, which came
    back unchanged (no segments, weights 0); a tie keeps the try.
    """

    joints: np.ndarray
    weights: np.ndarray
    targets: np.ndarray
    unreachable: np.ndarray
    segments: tuple
    blend_frames: int
    pelvis_drop: np.ndarray
    soft: bool = True
    kept_raw: bool = False


def contact_segments(prob, threshold=CONTACT_THRESHOLD, bridge=None) -> tuple:
    """Runs of contact in one channel: (T,) probabilities -> tuple of (start, stop), stop
    exclusive, for every maximal run of consecutive frames with ``prob >= threshold``.

    ``bridge``: None, or a lower probability: two runs separated only by frames with
    ``prob >= bridge`` are one run (a dip of the prediction that never says "in the air"
    is a flicker, not a step)."""
    p = np.asarray(prob)
    on = p >= threshold
    edges = np.diff(np.concatenate([[False], on, [False]]).astype(np.int8))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    runs = [[int(a), int(b)] for a, b in zip(starts, stops)]
    if bridge is not None:
        merged = runs[:1]
        for a, b in runs[1:]:
            if (p[merged[-1][1]:a] >= bridge).all():
                merged[-1][1] = b
            else:
                merged.append([a, b])
        runs = merged
    return tuple((a, b) for a, b in runs)


def _fade(n: int) -> np.ndarray:
    """(n,) raised-cosine weights for the 1st..n-th frame away from a held frame: from just
    under 1 down to just over 0, so weight 1 inside and 0 beyond join without a step."""
    k = np.arange(1, n + 1, dtype=np.float64)
    return 0.5 * (1.0 + np.cos(np.pi * k / (n + 1)))


def reachable_pin(pin, centres, radii, iterations=60):
    """Move ``pin`` (3,) the least, in the ground plane only, so that it lies within
    ``radii`` (N,) of every one of ``centres`` (N, 3) (a point each frame of a segment can
    reach), by cyclic projection onto the discs the balls cut at the pin's height.

    Returns the moved pin (3,), its height unchanged; the input itself when it already
    fits. Where no point fits every disc, the projections settle on a compromise.
    """
    pin = np.array(pin, dtype=np.float64)
    dy = pin[1] - centres[:, 1]
    disc = np.sqrt(np.maximum(radii ** 2 - dy ** 2, 0.0))  # radius at the pin's height
    for _ in range(iterations):
        gap = np.hypot(pin[0] - centres[:, 0], pin[2] - centres[:, 2]) - disc
        worst = int(np.argmax(gap))
        if gap[worst] <= 1e-9 * max(float(radii[worst]), 1.0):
            break
        toward = centres[worst, [0, 2]] - pin[[0, 2]]
        pin[[0, 2]] += toward * (gap[worst] / np.linalg.norm(toward))
    return pin


def _shoulders(prob, segments, threshold, soft_threshold) -> tuple[np.ndarray, tuple]:
    """Soft hold weights: (T,) prob -> ``(weights (T,), soft_runs)``.

    ``(p - soft_threshold) / (threshold - soft_threshold)`` on the frames just outside a
    segment whose probability stays in [soft_threshold, threshold) (consecutive, from the
    segment's edge outwards), and on every run of such frames with no segment in it
    (``soft_runs``, as :func:`contact_segments`); 0 elsewhere. Those frames count in the
    contact-weighted speed, so they are drawn towards a pin as strongly as the contact head
    believes in them."""
    p = np.asarray(prob, dtype=np.float64)
    T = len(p)
    out = np.zeros(T)
    if soft_threshold is None or soft_threshold >= threshold:
        return out, ()
    ramp = np.clip((p - soft_threshold) / (threshold - soft_threshold), 0.0, 1.0)
    for a, b in segments:
        for frames in (range(a - 1, -1, -1), range(b, T)):
            for t in frames:
                if not soft_threshold <= p[t] < threshold:
                    break
                out[t] = ramp[t]
    runs = tuple((a, b) for a, b in contact_segments(p, soft_threshold) if (p[a:b] < threshold).all())
    for a, b in runs:
        out[a:b] = ramp[a:b]
    return out, runs


def hold_corrections(positions, segments, blend_frames, reach=None, *, pins=None,
                     soft=None, margin=0, soft_runs=()) -> tuple[np.ndarray, np.ndarray]:
    """Offsets that pin one joint over its contact segments, and how strongly it is held.

    ``positions`` (T, 3) raw joint positions; ``segments`` as :func:`contact_segments`;
    ``blend_frames`` >= 0. Returns ``(offsets (T, 3), weights (T,))``, the held position
    being ``positions + offsets``. Inside a segment that is the segment's pin and the
    weight is 1; the pin is ``pins[i]`` ((3,) per segment) when given, else the segment's
    per-coordinate median. Within ``blend_frames`` frames before/after a segment the held
    position is ``w * pin + (1 - w) * raw`` with the raised-cosine weight ``w`` of
    :func:`_fade` (after ``margin`` frames held at weight 1), raised to ``soft[t]`` ((T,) in [0, 1], e.g. :func:`_shoulders`) where
    that is larger: a foot eases into and out of its pin. ``soft_runs``: (start, stop)
    ranges outside every segment, each drawn towards its own per-coordinate median with
    weight ``soft[t]``. Where the weights of two segments (or runs) overlap both pull,
    scaled down to sum to 1 if they exceed it. Elsewhere the offset and weight are 0.

    ``reach``: None, or ``(centres (T, 3), radii (T,))``: the joint can only be within
    ``radii[t]`` of ``centres[t]`` on frame t (the hip's reach, carried to this joint); each
    pin is then moved in the ground plane, as little as it takes, to where every frame of
    its segment reaches it (:func:`reachable_pin`).
    """
    pos = np.asarray(positions, dtype=np.float64)
    T = len(pos)
    if pins is None:
        pins = [np.median(pos[a:b], axis=0) for a, b in segments]
    pins = [np.asarray(pin, dtype=np.float64) for pin in pins]
    if reach is not None:
        pins = [reachable_pin(pin, reach[0][a:b], reach[1][a:b])
                for pin, (a, b) in zip(pins, segments)]
    soft = np.zeros(T) if soft is None else np.asarray(soft, dtype=np.float64)
    pull = np.zeros((T, 3))   # sum of w * pin over the segments that reach a frame
    w = np.zeros(T)
    fade = np.concatenate([np.ones(margin), _fade(blend_frames)])
    for (a, b), pin in zip(segments, pins):
        pull[a:b] = pin
        w[a:b] = 1.0
    free = w < 1.0  # fades never weaken a frame that a segment holds
    bounds = [0] + [x for seg in segments for x in seg] + [T]
    for i, ((a, b), pin) in enumerate(zip(segments, pins)):
        # A segment's own pull reaches no further than the next segment's edge.
        lo_lim, hi_lim = bounds[2 * i], bounds[2 * i + 3]
        ws = np.zeros(T)
        n = min(len(fade), a)               # before: frame a-1 gets fade[0]
        ws[a - n:a] = fade[:n][::-1]
        n_after = min(len(fade), T - b)     # after: frame b gets fade[0]
        ws[b:b + n_after] = fade[:n_after]
        side = np.zeros(T, dtype=bool)
        side[lo_lim:a] = True
        side[b:hi_lim] = True
        ws = np.where(side, np.maximum(ws, soft), ws) * free
        pull += ws[:, None] * pin
        w += ws
    for a, b in soft_runs:
        # A run the head never calls "contact" but never calls "air" either: held at its
        # median only as strongly as ``soft`` says, frame by frame.
        ws = soft[a:b] * free[a:b]
        pull[a:b] += ws[:, None] * np.median(pos[a:b], axis=0)
        w[a:b] += ws
    over = w > 1.0
    pull[over] /= w[over, None]
    w[over] = 1.0
    # Frames of a segment hold exactly the pin (w = 1 and pull = pin there).
    off = pull - w[:, None] * pos
    return off, w


def _check(joints, contact_prob, blend_frames, fps):
    j = np.asarray(joints)
    if j.ndim != 3 or j.shape[1:] != (N_MMM, 3) or len(j) < 1:
        raise ValueError(f"joints must be (T, {N_MMM}, 3) MMM joints, got shape {j.shape}")
    if not np.issubdtype(j.dtype, np.floating):
        j = j.astype(np.float64)
    p = np.asarray(contact_prob, dtype=np.float64)
    if p.shape != (len(j), len(FOOT_JOINTS)):
        raise ValueError(f"contact_prob must be (T, 4) = ({len(j)}, 4) for {len(j)} frames "
                         f"(FOOT_JOINTS order), got shape {p.shape}")
    if not (np.isfinite(j).all() and np.isfinite(p).all()):
        raise ValueError("joints and contact_prob must be finite (no NaN or Inf)")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    if blend_frames is None:
        blend_frames = int(round(DEFAULT_BLEND_SECONDS * fps))
    if int(blend_frames) != blend_frames or blend_frames < 0:
        raise ValueError(f"blend_frames must be a whole number >= 0, got {blend_frames}")
    return j, p, int(blend_frames)


def foot_pins(heel, toe, heel_segments, toe_segments, reach=None, *, heel_on=None,
              toe_on=None) -> tuple[list, list]:
    """One consistent placement per foot: heel and toe pins that a rigid foot can meet.

    ``heel``, ``toe`` (T, 3) raw positions; ``*_segments`` as :func:`contact_segments`;
    ``heel_on``, ``toe_on`` (T,) bool or None: the frames predicted in contact. Returns
    ``(heel_pins, toe_pins)``, lists of (3,) per segment. Each pin starts at the
    per-coordinate median of its segment's frames in contact (all of them without ``*_on``:
    a segment bridged over frames of lower probability, where the raw foot may be lifted,
    is held where the foot stood, not in the air). Where a heel and a toe segment share frames (the foot
    flat), the two medians come from different frames and need not be a foot's length
    apart, so both joints could not be met at once. The segments linked so, chained (a toe
    held while the heel lifts and lands again links two heel segments), are then replaced
    by the nearest pins (least squares, one translation of the whole chain) in which every
    linked pair's offset toe - heel is the raw foot's own over its shared frames (the
    per-coordinate median there, scaled to the heel-toe distance's median over all frames),
    so every pair is met exactly with the foot at that length.

    ``reach``: None, or ``(heel_centres (T, 3), toe_centres (T, 3), radii (T,))``: on frame
    t the heel (toe) can only be within ``radii[t]`` of ``heel_centres[t]``
    (``toe_centres[t]``). The pins of one stance (segments of both joints chained by shared
    frames) are then moved together along the ground, as little as it takes for every
    frame of the stance to reach them (:func:`reachable_pin`), so the foot keeps its shape.
    """
    def stood(x, on, a, b):
        frames = x[a:b] if on is None else x[a:b][on[a:b]]
        return np.median(frames if len(frames) else x[a:b], axis=0)

    heel_pins = [stood(heel, heel_on, a, b) for a, b in heel_segments]
    toe_pins = [stood(toe, toe_on, a, b) for a, b in toe_segments]
    foot_length = np.median(np.linalg.norm(toe - heel, axis=-1))
    # Links: heel and toe segments that share frames, each with the foot's offset toe - heel
    # there. The foot's length is the median over the whole motion, not over the shared
    # frames (a generated foot's heel-toe distance varies by +-10 %, and a stance's own
    # median would move the bone's median by up to 2 %); also, a per-coordinate median of a
    # turning vector is short.
    links = {}
    for i, (ha, hb) in enumerate(heel_segments):
        for k, (ta, tb) in enumerate(toe_segments):
            lo, hi = max(ha, ta), min(hb, tb)
            if lo < hi:
                v = np.median(toe[lo:hi] - heel[lo:hi], axis=0)
                links[("h", i), ("t", k)] = v * (foot_length / max(np.linalg.norm(v), _EPS))
    neighbours = {}
    for (h, t), v in links.items():
        neighbours.setdefault(h, []).append((t, v))
        neighbours.setdefault(t, []).append((h, -v))
    # Stances: the linked segments, chained. Segments of one joint never overlap, so the
    # links form a forest (a toe held while the heel lifts and lands links two heel
    # segments through it, never in a cycle), and each stance has exactly one set of pins
    # whose every linked pair is the foot's offset apart: its members' offsets from the
    # first, summed along the links, plus one translation, the least-squares one (the mean
    # of the medians less the offsets).
    pins = {**{("h", i): q for i, q in enumerate(heel_pins)}, **{("t", k): q for k, q in enumerate(toe_pins)}}
    stances, seen = [], set()
    for start in neighbours:
        if start in seen:
            continue
        offset, queue = {start: np.zeros(3)}, [start]
        seen.add(start)
        while queue:
            node = queue.pop()
            for other, v in neighbours[node]:
                if other not in seen:
                    seen.add(other)
                    offset[other] = offset[node] + v
                    queue.append(other)
        shift = np.mean([pins[m] - o for m, o in offset.items()], axis=0)
        for m, o in offset.items():
            pins[m] = shift + o
        stances.append(list(offset))
    if reach is not None:
        stances += [[m] for m in pins if m not in seen]  # segments linked to none
        heel_centres, toe_centres, radii = reach
        segments = {"h": heel_segments, "t": toe_segments}
        centres_of = {"h": heel_centres, "t": toe_centres}
        for members in stances:
            ref = pins[members[0]]
            # Every member's frames, carried to the reference pin by the member's pin offset.
            centres = [centres_of[kind][slice(*segments[kind][m])] - (pins[kind, m] - ref)
                       for kind, m in members]
            rs = [radii[slice(*segments[kind][m])] for kind, m in members]
            delta = reachable_pin(ref, np.concatenate(centres), np.concatenate(rs)) - ref
            for m in members:
                pins[m] = pins[m] + delta
    return ([pins[("h", i)] for i in range(len(heel_segments))],
            [pins[("t", k)] for k in range(len(toe_segments))])


def drop_to_reach(hip, target, reach) -> np.ndarray:
    """How far each hip must come straight down to reach its target: (N,) >= 0.

    ``hip``, ``target`` (N, 3), ``reach`` (N,) (thigh + shin). The least ``d`` with
    ``|hip - (0, d, 0) - target| <= reach``; where the target is farther than ``reach``
    in the ground plane no drop suffices and the hip's height above the target is given
    (the drop that comes nearest)."""
    h = np.hypot(hip[:, 0] - target[:, 0], hip[:, 2] - target[:, 2])
    v = hip[:, 1] - target[:, 1]
    return np.maximum(v - np.sqrt(np.maximum(reach ** 2 - h ** 2, 0.0)), 0.0)


def smooth_above(x, half_width) -> np.ndarray:
    """A smooth curve never below ``x``: (T,) -> (T,).

    A running maximum over +-``half_width`` frames, then a raised-cosine average over the
    same window: every frame's average covers only frames whose running maximum is at
    least its own value, so the result is >= ``x`` everywhere, and it rises and falls
    over ``2 * half_width + 1`` frames instead of jumping. Zero where ``x`` is zero
    for more than ``2 * half_width`` frames around."""
    x = np.asarray(x, dtype=np.float64)
    k = int(half_width)
    if k <= 0 or not x.any():
        return x.copy()
    pad = np.pad(x, k, mode="edge")
    m = np.lib.stride_tricks.sliding_window_view(pad, 2 * k + 1).max(axis=1)
    kernel = 0.5 * (1.0 + np.cos(np.pi * np.arange(-k, k + 1) / (k + 1)))
    kernel /= kernel.sum()
    out = np.convolve(np.pad(m, k, mode="edge"), kernel, mode="valid")
    return np.maximum(out, x)  # rounding only


def _leg_reach(raw, short=1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Hips (T, 2, 3) and thigh + shin (T, 2) per leg of LEGS, ``short`` of it short (the
    clean-up's: a pin on the edge then counts as reachable; the floor's: 0, the full leg)."""
    hips = np.stack([raw[:, leg["hip"]] for leg in LEGS], axis=1)
    reach = np.stack([(np.linalg.norm(raw[:, leg["knee"]] - raw[:, leg["hip"]], axis=-1)
                       + np.linalg.norm(raw[:, leg["ankle"]] - raw[:, leg["knee"]], axis=-1))
                      for leg in LEGS], axis=1) * (1 - short)
    return hips, reach


def _all_pins(raw, segments, hips, reach, on) -> list:
    """``foot_pins`` of both feet, indexed by foot channel; ``on`` (T, 4): in contact."""
    pins = [None] * 4
    for side, leg in enumerate(LEGS):
        hc, tc = leg["heel_channel"], leg["toe_channel"]
        # The foot moves as a whole: a joint at its pin puts the ankle at
        # pin + (ankle - joint), which the hip reaches within thigh + shin.
        centres = [hips[:, side] - (raw[:, leg["ankle"]] - raw[:, leg[k]]) for k in ("heel", "toe")]
        pins[hc], pins[tc] = foot_pins(raw[:, leg["heel"]], raw[:, leg["toe"]], segments[hc],
                                       segments[tc], (*centres, reach[:, side]),
                                       heel_on=on[:, hc], toe_on=on[:, tc])
    return pins


def _place_feet(raw, weights, targets) -> list:
    """Per leg: (frames with something held, (ankle, heel, toe) placed there)."""
    feet = []
    for leg in LEGS:
        hc, tc = leg["heel_channel"], leg["toe_channel"]
        f = np.flatnonzero((weights[:, hc] > 0) | (weights[:, tc] > 0))
        ankle, heel, toe = (raw[f, leg[k]] for k in ("ankle", "heel", "toe"))
        # w / (1 - w): a held joint (w = 1) outweighs a fading one without bound, so it is
        # met exactly; two held joints have consistent pins (foot_pins) and both are.
        wh, wt = (weights[f, c] / (1.0 - weights[f, c] + 1e-9) for c in (hc, tc))
        held_h, held_t = weights[f, hc] >= 1.0, weights[f, tc] >= 1.0
        # Both held: two pins of one stance, so the foot takes their spacing and direction.
        # One held: the other's target is a blend that may lean towards another stance's
        # pin, so the turn fades out as the targets' direction leaves the raw one by more
        # than 60 degrees (none past 90). Both fading: moved without turning.
        agree = np.sum(_unit(targets[f, tc] - targets[f, hc], _UP[None])
                       * _unit(toe - heel, _UP[None]), axis=-1)
        turn = np.where(held_h & held_t, 1.0, (held_h | held_t) * np.clip(2.0 * agree, 0.0, 1.0))
        feet.append((f, place_foot(ankle, heel, toe, targets[f, hc], targets[f, tc], wh, wt,
                                   both_held=held_h & held_t, turn=turn)))
    return feet


def _at_height_in_reach(hip, target, reach) -> np.ndarray:
    """``target`` (N, 3), or where it is farther than ``reach`` (N,) from ``hip`` (N, 3), the
    point at its height nearest it that the hip reaches (pulled along the ground towards
    the hip): a held foot the leg cannot reach stays at its stance height and slides,
    rather than being lifted off the floor by a leg stretched along the hip->pin line.
    Where the height alone is out of reach, the point at that height straight below (above)
    the hip: the straight leg then points at it and the foot rises only by the gap, the
    same limit the pull reaches as the gap grows to the reach (no jump between the two)."""
    off = target - hip
    # two_bone_ik's own tolerance: a target it would call reachable is left as it is.
    far = np.linalg.norm(off, axis=-1) > reach + 1e-9 * np.maximum(reach, 1.0)
    # A hair outside the reach (1e-7 of it), so two_bone_ik extends the leg fully, knee on
    # the axis, and the ankle lands within 1e-7 of the height gap of the asked height.
    ground = np.sqrt(np.maximum((reach * (1.0 + 1e-7)) ** 2 - off[:, 1] ** 2, 0.0))
    flat = np.linalg.norm(off[:, [0, 2]], axis=-1)
    pull = far & (flat > _EPS)
    out = target.copy()
    scale = np.minimum(ground[pull] / flat[pull], 1.0)  # never pushed outwards
    out[pull, 0] = hip[pull, 0] + off[pull, 0] * scale
    out[pull, 2] = hip[pull, 2] + off[pull, 2] * scale
    return out


def _solve_legs(raw, out, feet, drop) -> np.ndarray:
    """Re-solve each leg (in ``out``, in place) where its foot is held or the hips came
    down; a lowered hip over a free foot keeps the raw ankle. Returns the (T, 2) frames
    whose placed ankle stayed out of reach."""
    unreachable = np.zeros((len(raw), 2), dtype=bool)
    for side, (leg, (f, (ankle_t, heel_t, toe_t))) in enumerate(zip(LEGS, feet)):
        g = np.union1d(f, np.flatnonzero(drop > 0))
        if not len(g):
            continue
        hip, knee, ankle, heel, toe = (raw[g, leg[k]] for k in ("hip", "knee", "ankle", "heel", "toe"))
        a_t, h_t, t_t = ankle.copy(), heel.copy(), toe.copy()
        at = np.searchsorted(g, f)
        a_t[at], h_t[at], t_t[at] = ankle_t, heel_t, toe_t
        down = drop[g, None] * _UP  # the raw leg lowered with its hip: same lengths and bend
        aim = _at_height_in_reach(hip - down, a_t, np.linalg.norm(knee - hip, axis=-1)
                                  + np.linalg.norm(ankle - knee, axis=-1))
        # A straight raw leg bends its knee towards the toes.
        new_knee, new_ankle, unreachable[g, side] = two_bone_ik(hip - down, knee - down, ankle - down,
                                                                aim, pole_hint=toe - heel)
        unreachable[g, side] |= np.any(aim != a_t, axis=-1)
        shift = new_ankle - a_t  # zero where reachable; else the foot follows the ankle
        out[g, leg["knee"]] = new_knee
        out[g, leg["ankle"]] = new_ankle
        out[g, leg["heel"]] = h_t + shift
        out[g, leg["toe"]] = t_t + shift
    return unreachable


def clean_feet_details(joints_mm, contact_prob, *, threshold=CONTACT_THRESHOLD,
                       blend_frames=None, fps=MODEL_FPS, soft_threshold=SOFT_THRESHOLD,
                       max_drop=MAX_DROP, margin=HOLD_MARGIN) -> FootCleanup:
    """:func:`clean_feet` with everything it decided (see :class:`FootCleanup`).

    ``joints_mm`` (T, 21, 3) MMM joints, y up; ``contact_prob`` (T, 4) in FOOT_JOINTS order;
    ``blend_frames`` None: ``round(0.24 * fps)``. ValueError names a wrong shape.
    """
    j, p, blend = _check(joints_mm, contact_prob, blend_frames, fps)
    if int(margin) != margin or margin < 0:
        raise ValueError(f"margin must be a whole number >= 0, got {margin}")
    if max_drop is not None and not max_drop >= 0:
        raise ValueError(f"max_drop must be >= 0 or None, got {max_drop}")
    raw = j.astype(np.float64)
    args = (raw, p, j.dtype, threshold, blend, max_drop, int(margin))
    tries = [_clean(*args, soft_threshold)]
    if soft_threshold is not None and ((p >= soft_threshold) & (p < threshold)).any():
        tries.append(_clean(*args, None))  # (with no p in [soft, threshold) both are one)
    # Step 7: the least sliding of the tries, or the raw motion when every try slides more.
    sliding = [float(contact_weighted_speed(t.joints, p, fps).sum()) for t in tries]
    best = tries[int(np.argmin(sliding))]
    if min(sliding) > float(contact_weighted_speed(raw, p, fps).sum()):
        T = len(raw)
        return FootCleanup(joints=j.copy() if j.dtype.kind == "f" else raw, weights=np.zeros((T, 4)),
                           targets=raw[:, list(FOOT_MMM_INDICES)].copy(),
                           unreachable=np.zeros((T, 2), dtype=bool), segments=((),) * 4,
                           blend_frames=blend, pelvis_drop=np.zeros(T), soft=soft_threshold is not None,
                           kept_raw=True)
    return best


def _clean(raw, p, dtype, threshold, blend, max_drop, margin, soft_threshold) -> FootCleanup:
    """Steps 1-6 of the module docstring with one ``soft_threshold`` (None: no soft rules)."""
    segments = tuple(contact_segments(p[:, c], threshold, soft_threshold) for c in range(4))
    soft = [_shoulders(p[:, c], segments[c], threshold, soft_threshold) for c in range(4)]
    hips, reach = _leg_reach(raw)
    pins = _all_pins(raw, segments, hips, reach, p >= threshold)
    cap = np.inf if max_drop is None else max_drop * np.median(reach)

    weights = np.zeros((len(raw), 4))
    targets = raw[:, list(FOOT_MMM_INDICES)].copy()
    for leg in LEGS:
        for c, joint in ((leg["heel_channel"], leg["heel"]), (leg["toe_channel"], leg["toe"])):
            off, weights[:, c] = hold_corrections(raw[:, joint], segments[c], blend,
                                                  pins=pins[c], soft=soft[c][0], margin=margin,
                                                  soft_runs=soft[c][1])
            targets[:, c] += off
    feet = _place_feet(raw, weights, targets)
    # The pelvis comes down so the placed ankles are in the legs' reach: the least drop per
    # frame (capped), then smoothed without ever falling below it.
    need = np.zeros(len(raw))
    for side, (f, (ankle_t, _, _)) in enumerate(feet):
        need[f] = np.maximum(need[f], drop_to_reach(hips[f, side], ankle_t, reach[f, side]))
    drop = smooth_above(np.minimum(need, cap), max(blend, 1))
    out = raw.copy()
    upper = [i for i in range(N_MMM) if i not in
             {leg[k] for leg in LEGS for k in ("knee", "ankle", "heel", "toe")}]
    out[:, upper] -= drop[:, None, None] * _UP
    unreachable = _solve_legs(raw, out, feet, drop)
    # float32 -> float64 -> float32 is exact, so untouched joints come back bit for bit.
    cleaned = out.astype(dtype, copy=False)
    return FootCleanup(joints=cleaned, weights=weights, targets=targets, unreachable=unreachable,
                       segments=segments, blend_frames=blend, pelvis_drop=drop,
                       soft=soft_threshold is not None, kept_raw=False)


def clean_feet(joints_mm, contact_prob, *, threshold=CONTACT_THRESHOLD, blend_frames=None,
               fps=MODEL_FPS, soft_threshold=SOFT_THRESHOLD, max_drop=MAX_DROP,
               margin=HOLD_MARGIN) -> np.ndarray:
    """Pin the feet of a motion where its predicted contacts say so, and re-solve the legs.

    joints_mm: (T, 21, 3) MMM joints (generated motions: millimetres, y up, floor y = 0).
    contact_prob: (T, 4) contact probabilities in FOOT_JOINTS order (LMrot, RMrot, LF, RF:
        left heel, right heel, left toe, right toe); a frame is in contact when
        ``prob >= threshold``.
    blend_frames: frames over which a pin fades in before and out after each contact
        segment; None: ``round(0.24 * fps)`` (3 at 12.5 fps). 0: no fade.
    fps: the motion's frame rate; only sets the default ``blend_frames``.
    soft_threshold: frames next to a segment with ``soft_threshold <= prob < threshold`` are
        pulled towards its pin with weight ``(prob - soft) / (threshold - soft)`` (a run of
        such frames with no segment: towards its median), and two segments with only such
        frames between them are one (0.2); None: none of this.
    max_drop: the most the pelvis may come down, as a fraction of the legs' median
        thigh + shin (0.1); 0: never; None: no limit.
    margin: frames on each side of a segment held at its pin as well (1: its first and
        last frames' central-difference speed is 0); 0: only the segment.

    Returns (T, 21, 3), same dtype as ``joints_mm`` (float input; integers come back
    float64). Each foot is held at one rigid placement per stance (see the module
    docstring), the pelvis lowered where the legs could not reach, and the knee and ankle
    re-solved by two-bone IK with the frame's own bone lengths; of the tries with and
    without the soft rules, the one with the lower contact-weighted foot speed is kept, and
    the input itself if both slide more. With every probability below ``soft_threshold``
    (below ``threshold`` when it is None) the result equals the input. Raises ValueError
    for wrong shapes or non-finite values.
    """
    return clean_feet_details(joints_mm, contact_prob, threshold=threshold, blend_frames=blend_frames,
                              fps=fps, soft_threshold=soft_threshold, max_drop=max_drop,
                              margin=margin).joints


def foot_speeds(joints_mm, fps=MODEL_FPS) -> np.ndarray:
    """Speed of the four foot joints: (T, 21, 3) -> (T, 4) in joint units per second,
    FOOT_JOINTS order; central differences, one-sided at the ends (0 for a 1-frame motion)."""
    j = np.asarray(joints_mm, dtype=np.float64)
    if j.ndim != 3 or j.shape[1:] != (N_MMM, 3):
        raise ValueError(f"joints must be (T, {N_MMM}, 3), got shape {j.shape}")
    feet = j[:, list(FOOT_MMM_INDICES)]
    if len(feet) < 2:
        return np.zeros(feet.shape[:2])
    return np.linalg.norm(np.gradient(feet, axis=0), axis=-1) * float(fps)


def contact_weighted_speed(joints_mm, contact_prob, fps=MODEL_FPS) -> np.ndarray:
    """Foot sliding: (4,) ``sum_t prob[t, c] * speed[t, c] / T`` per foot channel (FOOT_JOINTS
    order), in joint units per second; the report's CWV with predicted probabilities as the
    contact weights. joints_mm (T, 21, 3), contact_prob (T, 4)."""
    speed = foot_speeds(joints_mm, fps)
    p = np.asarray(contact_prob, dtype=np.float64)
    if p.shape != speed.shape:
        raise ValueError(f"contact_prob must be {speed.shape}, got shape {p.shape}")
    return (p * speed).mean(axis=0)


def slide_floor(joints_mm, contact_prob, *, fps=MODEL_FPS, max_drop=MAX_DROP, max_shift=0.0,
                threshold=CONTACT_THRESHOLD, ceiling=False, iterations=footpath.ITERATIONS) -> np.ndarray:
    """The least contact-weighted foot speed any leg-only clean-up could leave: a certified
    lower bound (4,) on :func:`contact_weighted_speed` (FOOT_JOINTS order, joint units per
    second; :func:`footpath.sliding_floor`).

    "Leg-only": the hips' ground path is kept (or moved by at most ``max_shift``), the
    pelvis comes down by at most ``max_drop`` (both fractions of the legs' median thigh +
    shin, as :func:`clean_feet`'s), and each foot joint stays within thigh + shin + its raw
    distance from the ankle of the hip. :func:`clean_feet` is one of these, so the floor is
    never above what it leaves. ``ceiling``: also no foot joint above the higher of its raw
    height and its highest raw height on a predicted-contact frame (``p >= threshold``): a
    foot held where it stands, never lifted towards the hip to stay in reach. A tighter
    bound for that grounded kind of clean-up, which :func:`clean_feet` is not always (it may
    pin a stance bridged over lifted frames at their median, or, where even the pin's height
    is out of the lowered hip's reach, let the foot follow the ankle up); ignored with any ``max_shift`` > 0. Divide ``floor.sum()`` by
    the raw motion's ``contact_weighted_speed(...).sum()``: where the ratio is above a mark,
    no such clean-up reaches it. joints_mm (T, 21, 3), contact_prob (T, 4)."""
    j, p, _ = _check(joints_mm, contact_prob, 0, fps)
    raw = j.astype(np.float64)
    hips, reach = _leg_reach(raw, short=0.0)
    scale = float(np.median(reach))
    depth = 10.0 * scale if max_drop is None else max_drop * scale
    T = len(raw)
    H, X, R, C = np.zeros((4, T, 3)), np.zeros((4, T, 3)), np.zeros((4, T)), np.zeros((4, T))
    for side, leg in enumerate(LEGS):
        for c, k in ((leg["heel_channel"], "heel"), (leg["toe_channel"], "toe")):
            H[c], X[c] = raw[:, leg["hip"]], raw[:, leg[k]]
            R[c] = reach[:, side] + np.linalg.norm(raw[:, leg[k]] - raw[:, leg["ankle"]], axis=-1)
            height = raw[:, leg[k], 1]
            stance = height[p[:, c] >= threshold]
            C[c] = np.maximum(height, stance.max()) if len(stance) else height
    lower, _ = footpath.sliding_floor(H, X, p.T, R, depth, scale=scale, shift=max_shift * scale,
                                      ceiling=C if ceiling else None, iterations=iterations)
    return lower * float(fps) / T


def median_bone_lengths(joints_mm) -> np.ndarray:
    """Median length over frames of each MMM bone (MMM_BONES order): (T, 21, 3) -> (20,)."""
    j = np.asarray(joints_mm, dtype=np.float64)
    return np.array([np.median(np.linalg.norm(j[:, a] - j[:, b], axis=-1)) for a, b in MMM_BONES])


def cleanup_effect(raw_mm, cleaned_mm, contact_prob, fps=MODEL_FPS, *, floor=False) -> dict:
    """What a clean-up did to one motion: ``slide_ratio``, its contact-weighted foot speed
    (:func:`contact_weighted_speed`, summed over the 4 channels) cleaned / raw (0 = every
    foot still where the head says contact; nan where the raw motion has none to weigh), and
    ``bone_change``, the largest relative change of a bone's median length. With ``floor``
    also ``floor_ratio``: :func:`slide_floor` of the raw motion over the same raw sum, the
    least ``slide_ratio`` any leg-only clean-up could reach (this one included), and
    ``grounded_floor_ratio``, the same for clean-ups that keep the feet at or below their
    stance heights (``ceiling=True``); nan likewise; ~0.4 s for 62 frames (benchmarks/clean_feet.py --timing)."""
    before = float(contact_weighted_speed(raw_mm, contact_prob, fps).sum())
    after = float(contact_weighted_speed(cleaned_mm, contact_prob, fps).sum())
    bones = median_bone_lengths(cleaned_mm) / median_bone_lengths(raw_mm) - 1
    out = {"slide_ratio": after / before if before > 0 else float("nan"),
           "bone_change": float(np.abs(bones).max())}
    if floor:
        for key, ceiling in (("floor_ratio", False), ("grounded_floor_ratio", True)):
            out[key] = (float(slide_floor(raw_mm, contact_prob, fps=fps, ceiling=ceiling).sum())
                        / before if before > 0 else float("nan"))
    return out


__all__ = ["clean_feet", "cleanup_effect", "median_bone_lengths", "clean_feet_details", "slide_floor",
           "FootCleanup", "contact_segments", "hold_corrections", "reachable_pin", "foot_pins", "drop_to_reach", "smooth_above",
           "place_foot", "two_bone_ik", "foot_speeds", "contact_weighted_speed", "LEGS",
           "CONTACT_THRESHOLD", "DEFAULT_BLEND_SECONDS", "SOFT_THRESHOLD", "MAX_DROP",
           "HOLD_MARGIN"]
