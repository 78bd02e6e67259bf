"""Foot contacts from SMPL body joints: HuMoR's velocity + height heuristic.

``detect_contacts(joints, fps)`` labels the four foot channels ``FOOT_JOINTS`` =
(LMrot, RMrot, LF, RF) from SMPL joints 7, 8 (ankles, or the heel vertices) and 10, 11
(toe bases), on a ``(T, 22, 3)`` z-up metre sequence at its own frame rate.

Two presets:

``"humor"`` (default) is HuMoR's ``determine_floor_height_and_contacts`` frame for frame,
quirks and arithmetic included:

- speed is the per-frame displacement ``||x[t+1] - x[t]||`` (metres per *frame*), the last
  value repeated, computed in the input's dtype with numpy's ``norm`` rounding;
- the floor is the smallest median among the DBSCAN(eps=0.005, min_samples=3) groups of the
  static toe heights (both toes, left then right), looping over every label including the
  noise label -1; ties go to the first group in label order (-1, 0, 1, ...);
- float32 joints are compared with float32 thresholds (numpy >= 2 scalar rules, which is
  what HuMoR's own code does on today's numpy); medians follow ``np.median`` rounding;
- our own 1-D DBSCAN reproduces scikit-learn's labels exactly (``dbscan_1d``).

``"metric"`` is the same idea with frame-rate independent units: central-difference speed in
metres per second, thresholds in m/s and seconds, noise points kept out of the floor, a
frame bounding an interval where the joint rested counts as static (the "rest rule", see
``_central_speed``), a speed hysteresis, and an optional minimum contact duration (see
``METRIC`` for the defaults and ``BENCHMARKS.md`` for the measurements behind them).

Heel source: ``heel="ankle"`` (SMPL joints 7/8) is HuMoR's and the report's; ``heel="vertex"``
takes the SMPL-H heel vertices 3387/6787 (``heel_vertices``), the point TEMOS maps to MMM
LMrot/RMrot. Those vertices sit on the sole, about 7 cm below the ankle joint and ~2.5 cm
below the toe-joint floor, so the default 0.08 m heel threshold (HuMoR's ankle value, kept in
both presets for comparability) lets a slow heel count as planted up to ~10 cm above its rest
height instead of ~3 cm for the ankle: the speed test does most of the work. ``"humor"``
keeps 0.08 for both sources; ``"metric"`` uses 0.04 for the vertex (measured better on the
synthetic ground truth, BENCHMARKS.md). ``heel_height_thresh`` overrides either.

Everything is vectorised numpy; the only sort is over the static toe samples of the sequence.
"""
from dataclasses import asdict, dataclass, fields, replace
import math

import numpy as np

from .skeletons import FOOT_JOINTS, FOOT_SMPL_INDICES, N_SMPL_BODY

PELVIS = 0
# The joints the detector reads (and checks): the pelvis and the four foot joints. A caller
# may pose only these (``body.joints_from_poses(..., only=CONTACT_JOINTS)``).
CONTACT_JOINTS = (PELVIS,) + tuple(FOOT_SMPL_INDICES)
HEEL_SOURCES = ("ankle", "vertex")
# How each preset measures foot speed (the "speed" and "speed_unit" settings).
_SPEED = {"humor": ("forward", "m/frame"), "metric": ("central", "m/s")}
_METRIC_ONLY = ("release_speed_thresh", "rest_speed_thresh", "min_contact_s")
_NOT_THRESHOLDS = ("preset", "heel", "speed", "speed_unit")  # a preset fixes these
# Heights may be negative; speeds, sizes and durations may not.
_SIGNED = ("floor_height_offset", "heel_height_thresh", "toe_height_thresh",
           "terrain_height_thresh", "root_height_thresh")


@dataclass(frozen=True)
class ContactConfig:
    """The detector's settings: a preset, the heel source and every threshold.

    Start from a preset (``HUMOR``, ``METRIC``, or ``ContactConfig.named(preset, heel)``,
    which also gives the heel vertex its "metric" threshold) and change it with
    ``dataclasses.replace``; every instance is validated (ValueError). The defaults are
    HuMoR's constants (process_amass_data.py, names in the comments). Speeds are metres per
    frame in "humor", metres per second in "metric"; "metric"'s own three settings are None
    in "humor". ``as_dict()`` is the form shards store.
    """

    preset: str = "humor"
    heel: str = "ankle"                  # "ankle": SMPL joints 7/8; "vertex": 3387/6787
    speed: str = "forward"               # ||x[t+1]-x[t]||, last value repeated; or "central"
    speed_unit: str = "m/frame"
    floor_speed_thresh: float = 0.005    # FLOOR_VEL_THRESH: a static toe, for the floor
    floor_height_offset: float = 0.01    # FLOOR_HEIGHT_OFFSET (only in humor_returned_floor)
    contact_speed_thresh: float = 0.005  # CONTACT_VEL_THRESH: enter contact below this speed
    release_speed_thresh: float | None = None  # leave contact at or above this speed
    rest_speed_thresh: float | None = None     # a frame next to a slower interval is static
    heel_height_thresh: float = 0.08     # CONTACT_ANKLE_HEIGHT_THRESH
    toe_height_thresh: float = 0.04      # CONTACT_TOE_HEIGHT_THRESH
    terrain_height_thresh: float = 0.04  # TERRAIN_HEIGHT_THRESH
    root_height_thresh: float = 0.04     # ROOT_HEIGHT_THRESH
    cluster_size_thresh: float = 0.25    # CLUSTER_SIZE_THRESH: group size > int(0.25 * fps)
    dbscan_eps: float = 0.005            # metres: a height tolerance, rate independent
    dbscan_min_samples: int = 3
    floor_use_noise: bool = True         # HuMoR's floor loop includes DBSCAN's noise label -1
    min_contact_s: float | None = None   # drop contact runs shorter than this (seconds)

    def __post_init__(self):
        if self.preset not in _SPEED:
            raise ValueError(f"preset must be one of {tuple(_SPEED)}; got {self.preset!r}")
        if self.heel not in HEEL_SOURCES:
            raise ValueError(f"heel must be one of {HEEL_SOURCES}; got {self.heel!r}")
        if (self.speed, self.speed_unit) != _SPEED[self.preset]:
            raise ValueError(f"preset {self.preset!r} measures speed as {_SPEED[self.preset]}; "
                             f"got {(self.speed, self.speed_unit)}")
        metric = self.preset == "metric"
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _NOT_THRESHOLDS:
                continue
            if f.name in _METRIC_ONLY and value is None and metric:
                raise ValueError(f"preset 'metric' needs {f.name}; got None")
            if f.name in _METRIC_ONLY and value is not None and not metric:
                raise ValueError(f"{f.name} is a setting of preset 'metric' only; got "
                                 f"{value!r} for preset {self.preset!r}")
            if value is not None:  # frozen: the normalised value replaces the given one
                object.__setattr__(self, f.name, _checked(f.name, value))
        if metric and self.release_speed_thresh < self.contact_speed_thresh:
            raise ValueError("release_speed_thresh must be >= contact_speed_thresh")

    @classmethod
    def named(cls, preset: str = "humor", heel: str = "ankle", **thresholds) -> "ContactConfig":
        """A preset by name for a heel source, with some thresholds changed.

        In "metric" the heel vertex gets ``METRIC_VERTEX_HEEL_HEIGHT`` unless
        ``heel_height_thresh`` is given. ValueError for an unknown preset, heel or threshold.
        """
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {tuple(PRESETS)}; got {preset!r}")
        config = replace(PRESETS[preset], heel=heel)
        if preset == "metric" and heel == "vertex":
            config = replace(config, heel_height_thresh=METRIC_VERTEX_HEEL_HEIGHT)
        allowed = sorted(config.thresholds())
        for key in thresholds:
            if key not in allowed:
                raise ValueError(f"unknown threshold {key!r} for preset {preset!r}; "
                                 f"allowed: {allowed}")
        return replace(config, **thresholds)

    def thresholds(self) -> dict:
        """The settings a preset may change (all but preset, heel and the speed measure)."""
        return {k: v for k, v in self.as_dict().items() if k not in _NOT_THRESHOLDS}

    def as_dict(self) -> dict:
        """Every setting in field order, "metric"'s own ones only in "metric" (as stored)."""
        return {k: v for k, v in asdict(self).items() if v is not None}


def _checked(key: str, value):
    """One threshold as stored: bool, positive int or finite float (>= 0 unless signed)."""
    if key == "floor_use_noise":
        return bool(value)
    if key == "dbscan_min_samples":
        if int(value) != value or value < 1:
            raise ValueError(f"dbscan_min_samples must be a positive integer; got {value!r}")
        return int(value)
    v = float(value)
    signed = key in _SIGNED
    if not math.isfinite(v) or (v < 0 and not signed):
        raise ValueError(f"{key} must be a finite number{'' if signed else ' >= 0'}; "
                         f"got {value!r}")
    return v


HUMOR = ContactConfig()
# Defaults measured on motions with ground truth sampled at 30/60/100/120 fps
# (contactprep.synth and tests' synthetic gaits; benchmarks/contacts_framerate.py,
# BENCHMARKS.md): 0.5 m/s is HuMoR's 0.005 m/frame at KIT's 100 fps and is at or near the
# best F1 at 100 fps (0.3 m/s: worse under jitter, 0.8 m/s: slow strides lose contacts);
# leaving contact only at 0.6 m/s keeps 2 mm joint jitter from breaking contacts; the
# rest rule takes synth running's 30-vs-120 fps agreement from 0.956 to 0.988; a minimum
# contact duration never helped (jitter splits contacts into short runs that it then
# drops), so it is off. The heights, cluster size (seconds) and DBSCAN are HuMoR's.
METRIC = ContactConfig(
    "metric", speed="central", speed_unit="m/s",  # |x[t+1]-x[t-1]| * fps / 2, one-sided ends
    floor_speed_thresh=0.5, contact_speed_thresh=0.5, release_speed_thresh=0.6,
    rest_speed_thresh=0.1, floor_use_noise=False,  # noise counts only when no cluster exists
    min_contact_s=0.0)
PRESETS = {"humor": HUMOR, "metric": METRIC}

# heel="vertex" in "metric": the heel vertex sits on the sole, below the toe joint that sets
# the floor, so it gets the toe's 0.04 m (synth walk F1 0.933 -> 0.947 at 100 fps; "humor"
# keeps HuMoR's 0.08 for either source)
METRIC_VERTEX_HEEL_HEIGHT = 0.04


@dataclass
class Contacts:
    """Contact labels of one sequence.

    floor_height: the floor the height thresholds use (smallest DBSCAN group median of the
        static toe heights; 0.0 when no toe is ever static). HuMoR returns this minus 0.01:
        see ``humor_returned_floor``.
    contacts: (T, 4) bool, columns ``FOOT_JOINTS`` = (LMrot, RMrot, LF, RF).
    foot_heights: (T, 4) float32, metres above ``floor_height`` (same columns).
    discard: HuMoR's terrain flag (stairs / platforms).
    config: the ContactConfig used (preset, heel source and every threshold).
    n_static: number of static toe samples the floor was estimated from (0: floor = 0.0).
    dtype: the dtype the comparisons ran in ("float32" or "float64").
    """

    floor_height: float
    contacts: np.ndarray
    foot_heights: np.ndarray
    discard: bool
    config: ContactConfig
    n_static: int = 0
    dtype: str = "float64"

    @property
    def humor_returned_floor(self):
        """What HuMoR's function returns: floor - 0.01 in the comparison dtype, or 0.0."""
        if self.n_static == 0:
            return 0.0
        t = np.dtype(self.dtype).type  # float32 -> float -> float32 round-trips exactly
        return float(t(self.floor_height) - t(self.config.floor_height_offset))

    @property
    def columns(self):
        return FOOT_JOINTS


# ----------------------------------------------------------------------------------------
# 1-D DBSCAN, label for label equal to sklearn.cluster.DBSCAN(eps, min_samples) on (n, 1)


def _brute_neighbourhoods(x, eps):
    """sklearn's brute-force radius test on (n,) float64: |x|^2 - 2xy + |y|^2 <= eps^2."""
    sq = x * x
    d2 = (sq[:, None] + -2.0 * (x[:, None] * x[None, :])) + sq[None, :]
    return np.maximum(d2, 0.0) <= eps * eps


def _dbscan_small(x, eps, min_samples):
    # Up to 11 points sklearn's NearestNeighbors(auto) goes brute force, whose squared
    # distance decomposition is neither exact nor symmetric at the boundary: replay its
    # depth-first labelling on the exact same neighbourhood matrix.
    n = x.shape[0]
    nb = _brute_neighbourhoods(x, eps)
    core = nb.sum(axis=1) >= min_samples
    labels = np.full(n, -1, dtype=np.intp)
    label = 0
    for start in range(n):
        if labels[start] != -1 or not core[start]:
            continue
        stack = [start]
        while stack:
            i = stack.pop()
            if labels[i] != -1:
                continue
            labels[i] = label
            if core[i]:
                stack.extend(j for j in np.flatnonzero(nb[i]) if labels[j] == -1)
        label += 1
    return labels


def _window_bounds(u, eps):
    """For sorted unique u (U,): inclusive index range of values v with |fl(v - u)| <= eps.

    Returns lo, hi (U,) intp. searchsorted on u +- eps gives the answer up to the rounding
    of the subtraction; a few vectorised nudges make it the exact float64 test.
    """
    n = u.shape[0]
    hi = np.searchsorted(u, u + eps, side="right") - 1
    lo = np.searchsorted(u, u - eps, side="left")
    np.clip(hi, 0, n - 1, out=hi)
    np.clip(lo, 0, n - 1, out=lo)
    while True:  # grow while the next value still passes, shrink while the bound fails
        nxt = np.minimum(hi + 1, n - 1)
        grow = (hi + 1 < n) & ((u[nxt] - u) <= eps)
        shrink = (u[hi] - u) > eps
        if not (grow.any() or shrink.any()):
            break
        hi = hi + grow - shrink
    while True:
        prv = np.maximum(lo - 1, 0)
        grow = (lo > 0) & ((u - u[prv]) <= eps)
        shrink = (u - u[lo]) > eps
        if not (grow.any() or shrink.any()):
            break
        lo = lo - grow + shrink
    return lo, hi


def dbscan_1d(values, eps=0.005, min_samples=3):
    """DBSCAN of 1-D values with scikit-learn's exact labels, in O(n log n).

    values: (n,) float (float32 is measured in float64, as scikit-learn does).
    Returns labels (n,) intp: -1 noise, clusters numbered 0.. in the order of their first
    core point in input order; a border point between two clusters joins the one numbered
    first (sklearn's depth-first order).

    Above 11 points sklearn uses a KD-tree whose radius test is |fl(x - y)| <= eps in
    float64; in sorted order that makes every neighbourhood a contiguous window, clusters
    chains of core values whose gaps pass the test, and noise lies between clusters.
    """
    return _dbscan_1d(np.asarray(values, dtype=np.float64).reshape(-1), eps, min_samples)[0]


def _dbscan_1d(x, eps, min_samples):
    """dbscan_1d on (n,) float64; also returns the stable sort order of x (n,) intp."""
    n = x.shape[0]
    eps = float(eps)
    order = np.argsort(x, kind="stable")
    if n == 0:
        return np.empty(0, dtype=np.intp), order
    if n // 2 <= 5:  # sklearn: brute force when n_neighbors (5) >= n_samples // 2
        return _dbscan_small(x, eps, min_samples), order

    xs = x[order]
    new = np.empty(n, dtype=bool)
    new[0] = True
    np.not_equal(xs[1:], xs[:-1], out=new[1:])
    starts = np.flatnonzero(new)                 # first sorted position of each unique value
    u = xs[starts]
    n_u = u.shape[0]
    cum = np.append(starts, n)

    lo, hi = _window_bounds(u, eps)
    core_u = (cum[hi + 1] - cum[lo]) >= min_samples
    label_u = np.full(n_u, -1, dtype=np.intp)
    cores = np.flatnonzero(core_u)
    if cores.size:
        # clusters = runs of core values whose consecutive gaps pass the radius test
        breaks = (u[cores[1:]] - u[cores[:-1]]) > eps
        comp = np.concatenate(([0], np.cumsum(breaks)))
        n_comp = int(comp[-1]) + 1
        # sklearn numbers clusters by their earliest core point in input order
        first_idx_u = np.minimum.reduceat(order, starts)
        comp_first = np.minimum.reduceat(first_idx_u[cores],
                                         np.flatnonzero(np.diff(comp, prepend=-1)))
        rank = np.empty(n_comp, dtype=np.intp)
        rank[np.argsort(comp_first)] = np.arange(n_comp)  # firsts are distinct
        comp_label = rank[comp]
        label_u[cores] = comp_label

        # border values: the nearest core on each side, if inside the window
        border = np.flatnonzero(~core_u)
        if border.size:
            pos = np.searchsorted(cores, border)          # cores[pos-1] < b < cores[pos]
            pl = np.maximum(pos - 1, 0)
            pr = np.minimum(pos, cores.size - 1)
            big = np.iinfo(np.intp).max
            lab_l = np.where((pos > 0) & (cores[pl] >= lo[border]), comp_label[pl], big)
            lab_r = np.where((pos < cores.size) & (cores[pr] <= hi[border]), comp_label[pr], big)
            lab = np.minimum(lab_l, lab_r)
            label_u[border] = np.where(lab == big, -1, lab)

    labels = np.empty(n, dtype=np.intp)
    labels[order] = np.repeat(label_u, np.diff(cum))
    return labels, order


# ----------------------------------------------------------------------------------------
# building blocks


def _forward_speed(p):
    """(T, K, 3) -> (T, K) per-frame speed ||p[t+1]-p[t]|| with the last value repeated.

    Same rounding as np.linalg.norm(axis=-1): ((dx*dx + dy*dy) + dz*dz), sqrt, in p's dtype.
    """
    d = p[1:] - p[:-1]
    s = d[..., 0] * d[..., 0]
    s += d[..., 1] * d[..., 1]
    s += d[..., 2] * d[..., 2]
    out = np.empty((p.shape[0],) + s.shape[1:], dtype=p.dtype)
    np.sqrt(s, out=out[:-1])
    out[-1] = out[-2]
    return out


def _central_speed(p, fps, rest_speed=0.0):
    """(T, K, 3) -> (T, K) speed in m/s: central difference, one-sided at both ends.

    With ``rest_speed`` > 0, a frame that bounds an interval over which the point moved
    slower than that (it rests on one side) gets speed 0: the central difference would
    smear the neighbouring swing frame's motion into the first and last frames of a
    stance, which at 30 fps costs a frame at each end of a 0.15 s running stance.
    """
    d = p[1:] - p[:-1]
    one = np.sqrt(np.einsum("tkc,tkc->tk", d, d))   # one-sided, metres per frame
    c = np.empty_like(p)
    if p.shape[0] > 2:
        np.add(d[1:], d[:-1], out=c[1:-1])
        c[1:-1] *= p.dtype.type(0.5)
    c[0] = d[0]
    c[-1] = d[-1]
    s = np.sqrt(np.einsum("tkc,tkc->tk", c, c))
    s *= p.dtype.type(fps)
    if rest_speed > 0:
        rest = one < p.dtype.type(rest_speed / fps)
        s[:-1][rest] = 0
        s[1:][rest] = 0
    return s


def _median(v):
    """np.median of (n,) v, n > 0, with its rounding: mean of the middle pair in v's dtype."""
    n = v.shape[0]
    k = n // 2
    if n % 2:
        return np.partition(v, k)[k]
    p = np.partition(v, (k - 1, k))
    return (p[k - 1] + p[k]) / v.dtype.type(2)


def _run_filter(mask, min_len):
    """Drop True runs shorter than min_len frames, per column. mask (T, K) bool."""
    if min_len <= 1:
        return mask
    t, k = mask.shape
    pad = np.zeros((t + 2, k), dtype=np.int8)
    pad[1:-1] = mask
    edges = np.diff(pad, axis=0)                   # +1 at run starts, -1 one past run ends
    out = mask.copy()
    for j in range(k):                             # loop over 4 channels, not frames
        st = np.flatnonzero(edges[:, j] == 1)
        en = np.flatnonzero(edges[:, j] == -1)
        short = (en - st) < min_len
        if short.any():
            cover = np.zeros(t + 1, dtype=np.int32)
            np.add.at(cover, st[short], 1)
            np.add.at(cover, en[short], -1)
            out[:, j] &= np.cumsum(cover[:-1]) == 0
    return out


def _hysteresis(enter, leave):
    """Contact state per column: on where ``enter``, off where ``leave``, else unchanged.

    enter, leave (T, K) bool (enter implies not leave). Starts off. Vectorised: each frame
    takes the state of the last frame that decided it.
    """
    t = enter.shape[0]
    decided = enter | leave
    idx = np.where(decided, np.arange(t)[:, None], -1)
    np.maximum.accumulate(idx, axis=0, out=idx)
    state = np.take_along_axis(enter, np.maximum(idx, 0), axis=0)
    return state & (idx >= 0)


def _floor_and_terrain(toe_z, toe_static, root_z, fps, cfg, dt):
    """Floor height and terrain flag from static toe heights (HuMoR's steps 2-3).

    toe_z (T, 2), toe_static (T, 2) bool, root_z (T,), all in dtype dt; cfg a ContactConfig.
    Returns (floor as a dt scalar, discard bool, number of static toe samples).
    """
    t = toe_z.shape[0]
    # both toes concatenated: left toe's static frames, then right toe's
    sel_l = np.flatnonzero(toe_static[:, 0])
    sel_r = np.flatnonzero(toe_static[:, 1])
    heights = np.concatenate((toe_z[sel_l, 0], toe_z[sel_r, 1]))
    frames = np.concatenate((sel_l, sel_r))
    n = heights.shape[0]
    if n == 0:
        return dt(0.0), False, 0

    labels, order = _dbscan_1d(heights.astype(np.float64), cfg.dbscan_eps,
                               cfg.dbscan_min_samples)
    g = labels + 1                                 # 0 = noise, clusters 1..: np.unique order
    if not cfg.floor_use_noise and g.max() > 0:
        g = np.where(g > 0, g, -1)                 # noise leaves the floor estimate
    # group medians of the toe heights: sort by (group, height) reusing the height order
    gs = g[order]
    perm = order[np.argsort(gs, kind="stable")]
    sizes_all = np.bincount(g[g >= 0])
    ids = np.flatnonzero(sizes_all)                # groups present, in label order
    sizes = sizes_all[ids]                         # members, not unique frames
    start = np.cumsum(sizes) - sizes + (n - int(sizes.sum()))  # dropped noise sorts first
    v = heights[perm]
    toe_med = (v[start + (sizes - 1) // 2] + v[start + sizes // 2]) / dt(2)

    def root_median(k):  # pelvis median over the group's unique frames
        mask = np.zeros(t, dtype=bool)
        mask[frames[g == ids[k]]] = True
        return _median(root_z[mask])

    best = int(np.argmin(toe_med))                 # first on ties, as HuMoR's strict <
    floor = toe_med[best]
    # terrain: a big group well above the floor whose pelvis is higher too
    cand = np.flatnonzero((toe_med > floor + dt(cfg.terrain_height_thresh))
                          & (sizes > int(cfg.cluster_size_thresh * fps)))
    discard = False
    if cand.size:
        limit = root_median(best) + dt(cfg.root_height_thresh)
        discard = any(root_median(k) > limit for k in cand)
    return floor, discard, n


# ----------------------------------------------------------------------------------------
# public API


def _check_inputs(joints, fps, heel, heel_vertices):
    j = np.asarray(joints)
    if j.ndim != 3 or j.shape[1] != N_SMPL_BODY or j.shape[2] != 3:
        raise ValueError(f"joints must have shape (T, {N_SMPL_BODY}, 3) (SMPL body joints, "
                         f"z up, metres); got {j.shape}")
    if not (np.issubdtype(j.dtype, np.floating) or np.issubdtype(j.dtype, np.integer)):
        raise ValueError(f"joints must be real numbers; got dtype {j.dtype}")
    if j.shape[0] < 2:
        raise ValueError(f"need at least 2 frames to measure foot speed; got {j.shape[0]}")
    if j.dtype != np.float32:
        j = j.astype(np.float64)  # HuMoR's arithmetic is float32 for float32 input only
    # one reduction catches NaN/Inf cheaply (an overflowing sum of huge finite values falls
    # through to the elementwise test, which also locates the bad frames); only the joints
    # read count (the others may be NaN: not posed)
    used = j[:, list(CONTACT_JOINTS)]
    with np.errstate(over="ignore", invalid="ignore"):
        total = np.add.reduce(used, axis=None)
    if not np.isfinite(total) and not np.isfinite(used).all():
        bad = np.flatnonzero(~np.isfinite(used).all(axis=(1, 2)))
        raise ValueError(f"joints contain NaN or Inf in {bad.size} frame(s), first at frame "
                         f"{int(bad[0])}")

    fps_arr = np.asarray(fps)
    if fps_arr.ndim != 0 or fps_arr.dtype == bool or not (
            np.issubdtype(fps_arr.dtype, np.floating) or np.issubdtype(fps_arr.dtype, np.integer)):
        raise ValueError(f"fps must be a positive number; got {fps!r}")
    fps_f = float(fps_arr)
    if not math.isfinite(fps_f) or fps_f <= 0:
        raise ValueError(f"fps must be a finite number > 0; got {fps_f}")

    hv = None
    if heel == "vertex":
        if heel_vertices is None:
            raise ValueError("heel='vertex' needs heel_vertices (T, 2, 3): SMPL-H vertices "
                             "3387 (left) and 6787 (right)")
        hv = np.asarray(heel_vertices)
        if hv.shape != (j.shape[0], 2, 3):
            raise ValueError(f"heel_vertices must have shape ({j.shape[0]}, 2, 3); "
                             f"got {hv.shape}")
        hv = hv.astype(j.dtype, copy=False)
        if not np.isfinite(hv).all():
            raise ValueError("heel_vertices contain NaN or Inf")
    elif heel_vertices is not None:
        raise ValueError("heel_vertices given but heel='ankle'; pass heel='vertex' to use them")
    return j, fps_f, hv


def detect_contacts(joints, fps, config: ContactConfig | None = None, *, heel_vertices=None,
                    **by_name):
    """Foot contacts of one sequence.

    joints: (T, 22, 3) SMPL body joints, z up, metres, at the sequence's own frame rate
        (float32 is computed in float32, as HuMoR does; anything else in float64). Only
        ``CONTACT_JOINTS`` (pelvis, ankles, feet) are read; the other rows may be NaN.
    fps: the sequence's frame rate (> 0).
    config: the detector's settings (default ``HUMOR``: HuMoR's rule exactly; ``METRIC``:
        frame-rate independent). Its heel source "ankle" is SMPL joints 7/8 (HuMoR's),
        "vertex" takes ``heel_vertices`` (T, 2, 3): SMPL-H vertices 3387/6787, the point
        TEMOS maps to MMM LMrot/RMrot.
    by_name: instead of ``config``, ``preset=``, ``heel=`` and thresholds by name, as
        ``ContactConfig.named`` takes them (a shorthand for scripts).
    Returns Contacts: contacts (T, 4) bool and foot_heights (T, 4) float32 in FOOT_JOINTS
    order (LMrot, RMrot, LF, RF), floor_height, discard, config.
    """
    if config is None:
        config = ContactConfig.named(**by_name) if by_name else HUMOR
    elif by_name:
        raise TypeError(f"detect_contacts takes config or {sorted(by_name)}, not both")
    cfg = config
    j, fps_f, hv = _check_inputs(joints, fps, cfg.heel, heel_vertices)
    dt = j.dtype.type

    feet = j[:, list(FOOT_SMPL_INDICES), :]                    # (T, 4, 3): heels then toes
    if hv is not None:
        feet[:, 0:2] = hv
    if cfg.speed == "forward":
        speed = _forward_speed(feet)
    else:
        speed = _central_speed(feet, fps_f, cfg.rest_speed_thresh)
    toe_speed = speed[:, 2:4]
    toe_z = feet[:, 2:4, 2]
    root_z = j[:, PELVIS, 2]

    floor, discard, n_static = _floor_and_terrain(
        toe_z, toe_speed < dt(cfg.floor_speed_thresh), root_z, fps_f, cfg, dt)

    heights = feet[..., 2] - floor                       # (T, 4) in dtype, as HuMoR
    height_thr = np.array([cfg.heel_height_thresh] * 2 + [cfg.toe_height_thresh] * 2,
                          dtype=j.dtype)
    low = heights < height_thr
    contacts = (speed < dt(cfg.contact_speed_thresh)) & low
    if cfg.preset == "metric":
        if cfg.release_speed_thresh > cfg.contact_speed_thresh:
            leave = (speed >= dt(cfg.release_speed_thresh)) | ~low
            contacts = _hysteresis(contacts, leave)
        min_frames = int(math.ceil(cfg.min_contact_s * fps_f - 1e-9))
        contacts = _run_filter(contacts, min_frames)

    return Contacts(
        floor_height=float(floor),
        contacts=contacts,
        foot_heights=heights.astype(np.float32, copy=False),
        discard=discard,
        config=cfg,
        n_static=int(n_static),
        dtype=str(j.dtype),
    )


def agreement_across_rates(labels, seconds: float) -> tuple[float, float]:
    """How far the labels of one motion sampled at several rates agree. ``labels``: rate ->
    (T_r, 4) contacts of the same ``seconds`` of motion. Each rate is read at the slowest
    rate's frame times (its nearest frame) and every pair of rates compared: -> (the worst
    pair's share of equal (frame, channel) labels, its share of frames equal on all 4)."""
    rates = sorted(labels)
    grid = np.arange(int(seconds * rates[0])) / rates[0]
    on_grid = {r: labels[r][np.minimum(np.round(grid * r).astype(int), len(labels[r]) - 1)]
               for r in rates}
    pairs = [on_grid[a] == on_grid[b] for i, a in enumerate(rates) for b in rates[i + 1:]]
    return min(p.mean() for p in pairs), min(p.all(axis=1).mean() for p in pairs)


__all__ = ["Contacts", "ContactConfig", "HUMOR", "METRIC", "PRESETS", "CONTACT_JOINTS",
           "detect_contacts", "dbscan_1d", "agreement_across_rates"]
