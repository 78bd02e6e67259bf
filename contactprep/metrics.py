"""The report's metrics: APE / AVE (TEMOS's ``ComputeMetrics``), CWV (the report's contact
metric), the two protocols that compute them, and the sampling rows of its Tables 1-4.

Metric inputs are MMM joints in millimetres, y up; results are in TEMOS's metres (MMM units
/ 1000) and metres per second. Both motions are rebuilt through the feature transform and its
inverse (``features.joints_to_features`` then ``features.rebuild_motion``: trajectory from 0,
heading 0 at frame 0, floor at 0) before they are compared, as TEMOS's evaluation does.

Two protocols (``PROTOCOLS_BY_NAME``), both with TEMOS's formulas:

- ``"temos"`` (the default): what TEMOS's ``sample.py`` + ``evaluate.py`` compute, so the
  numbers sit beside the published tables. Generated 12.5 fps motions are upsampled to 100 Hz
  with TEMOS's blend (``features.upsample``) and compared with the KIT-ML joints at 100 Hz;
  each motion is rebuilt whole and then both are cut to the shorter length (so frames past
  the cut still enter each motion's floor estimate); the heading comes from the knees and
  elbows (``features.TEMOS_HEADING_JOINTS``: TEMOS's shifted indices); float32 arithmetic
  and accumulation as TEMOS's; the description of a text is the first on split ``test`` and
  TEMOS's seeded random pick on other splits (``description_index``).
- ``"contactprep"``: the same formulas with TEMOS's evaluation bugs fixed: motions compared at
  the model's 12.5 fps (the frames it really generated, no interpolated ones), cut to the
  common length before rebuilding (the floor comes from compared frames only), the heading
  from the hips and shoulders, float64, always the first description.

Definitions, per sequence of length T (sums over frames, then pooled over sequences):
- APE_root: ||root_gen - root_ref|| (root = trajectory x, z and root height), averaged over
  all frames of all sequences; APE_traj: the same on the 2-D ground trajectory;
  APE_mean_pose: per local joint (the 20 root-relative heading-frame joints of the
  features), averaged over frames, then the mean over the 20 joints; APE_mean_joints: the
  same on the 21 global joints.
- AVE_*: per sequence, the per-coordinate temporal variance sum((x - mean)^2) / (T - 1) of
  each quantity; the L2 distance between the generated and the reference variance vectors;
  averaged over sequences (and, for the two "mean" keys, over joints).
- CWV_j = (1/T) sum_t c_t^j ||v_t^j|| per sequence, in both protocols at the model's 12.5 fps
  (a 100 Hz sample is read at every 8th frame, which are the model's frames for a TEMOS
  upsampled file), v the generated joint's velocity by central differences (x[t+1] -
  x[t-1]) / 2 * fps (one-sided at the two ends), c the ground-truth label; averaged over the
  sequences that have labels (records the labeller marked ``discard`` count as unlabelled:
  they still enter APE/AVE). Columns in the report's order: left toe (LF), right toe (RF),
  left heel (LMrot), right heel (RMrot), which is NOT the FOOT_JOINTS channel order (LMrot,
  RMrot, LF, RF): see ``CWV_CHANNELS``. The report prints rows (i)/(ii) of its Tables 2-3 in
  MMM millimetres per 12.5 fps frame (``CWV_REPORT_FACTOR`` = 80 times our m/s) and row (iii)
  1000 times smaller (0.08 times our m/s): ``cwv_report_units``.

Sampling rows (the report's): (i) one random sample per text (sample 0, or the one-sample
folder); (ii) N samples per text, the mean of the N per-sample aggregates (TEMOS's
``evaluate.py``); (iii) per text the sample with the lowest summed APE root joint (TEMOS's
``ComputeMetricsBest``); "mean": the mean of the text's latent distribution (no noise).
"""
from __future__ import annotations

from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from . import cleanup
from . import features as feat
from .io.kitml import KITML_FPS
from .skeletons import FOOT_JOINTS, MM_PER_METRE, MMM_JOINTS, MODEL_FPS

METRIC_KEYS = (
    "APE_root", "APE_traj", "APE_mean_pose", "APE_mean_joints",
    "AVE_root", "AVE_traj", "AVE_mean_pose", "AVE_mean_joints",
)
# Column headers of the report's tables, in order.
METRIC_COLUMNS = ("root j", "glob. traj.", "mean loc.", "mean glob")
CWV_COLUMNS = ("left toe", "right toe", "left heel", "right heel")
# Report column -> FOOT_JOINTS channel: left toe = LF, right toe = RF, left heel = LMrot, ...
CWV_CHANNELS = tuple(FOOT_JOINTS.index(n) for n in ("LF", "RF", "LMrot", "RMrot"))  # (2, 3, 0, 1)
PROTOCOLS = ("i", "ii", "iii", "mean")  # the sampling rows
PROTOCOL_LABELS = {"i": "(i)", "ii": "(ii)", "iii": "(iii)", "mean": "mean"}
# m/s -> the report's MMM millimetres per 12.5 fps frame (its rows (i)/(ii)).
CWV_REPORT_FACTOR = MM_PER_METRE / MODEL_FPS
TEMOS_SAMPLE_SEED = 1234  # TEMOS's sample.yaml seed (it only reaches the first description)
LOCAL_JOINT_NAMES = MMM_JOINTS[1:]

# Per-sequence statistics: sums over frames for APE, per-sequence distances for AVE.
_SEQ_KEYS = ("APE_root", "APE_traj", "APE_pose", "APE_joints",
             "AVE_root", "AVE_traj", "AVE_pose", "AVE_joints")


# --------------------------------------------------------------------------- protocols

@dataclass(frozen=True)
class Protocol:
    """How generated and reference motions are compared (module docstring)."""

    name: str
    heading_joints: tuple  # (LH, RH, LS, RS)-like indices for the feature round trip
    compare_fps: float     # rate of the compared frames: KIT-ML's 100 Hz or the model's 12.5
    rebuild_whole: bool    # rebuild each motion whole, then cut (TEMOS); else cut, then rebuild
    float32: bool          # TEMOS's float32 arithmetic and accumulation (else float64)
    description: str       # "temos": TEMOS's rule (description_index); "first": always the first

    @property
    def dtype(self) -> torch.dtype:
        return torch.float32 if self.float32 else torch.float64


PROTOCOLS_BY_NAME = {
    "temos": Protocol("temos", feat.TEMOS_HEADING_JOINTS, KITML_FPS, True, True, "temos"),
    "contactprep": Protocol("contactprep", feat.HEADING_JOINTS, MODEL_FPS, False, False, "first"),
}
DEFAULT_PROTOCOL = "temos"


def get_protocol(protocol: str | Protocol = DEFAULT_PROTOCOL) -> Protocol:
    """A Protocol from its name ("temos", "contactprep") or itself."""
    if isinstance(protocol, Protocol):
        return protocol
    try:
        return PROTOCOLS_BY_NAME[str(protocol)]
    except KeyError:
        raise ValueError(f"unknown protocol {protocol!r}; expected one of "
                         f"{', '.join(PROTOCOLS_BY_NAME)}") from None


def description_index(split: str, n_texts: int, k: int, n_samples: int, position: int,
                      seed: int = TEMOS_SAMPLE_SEED) -> int:
    """Which of an id's ``n_texts`` descriptions TEMOS's ``sample.py`` gives its sample k.

    On split "test": the first. On any other split (gtest included) the dataset draws
    ``np.random.randint(n_texts)`` from numpy's global state each time it loads the id, which
    ``sample.py`` re-seeds with the sample index k after loading and before sampling: so
    sample k >= 1 draws the first number of seed k - 1, and sample 0 of every id but the first
    (``position`` > 0 in the split's order) the first number of seed n_samples - 1. Sample 0
    of the first id draws from TEMOS's start-up state (its ``seed``, 1234, after the data
    module's own draws): here the first number of ``seed``.
    """
    if n_texts < 1:
        raise ValueError("an id needs at least one description")
    if split == "test" or n_texts == 1:
        return 0
    state = k - 1 if k > 0 else (n_samples - 1 if position > 0 else seed)
    return int(np.random.RandomState(state).randint(n_texts))


# --------------------------------------------------------------------------- metrics

def _as_batch(x, name, dtype=torch.float64) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
    t = t.detach().to(dtype)
    if t.ndim != 4 or t.shape[-2:] != (21, 3):
        raise ValueError(f"{name}: expected (B, T, 21, 3) MMM joints, got {tuple(t.shape)}")
    return t


def _check_lengths(lengths, B, T):
    lengths = [int(n) for n in lengths]
    if len(lengths) != B:
        raise ValueError(f"{len(lengths)} lengths for a batch of {B}")
    for n in lengths:
        if not 2 <= n <= T:
            raise ValueError(f"length {n} outside 2..{T} (the variance needs 2 frames)")
    return lengths


def _rebuild(joints_mm: torch.Tensor, proto: Protocol) -> tuple:
    """One motion (T, 21, 3) mm -> (joints (T,21,3), local (T,20,3), root (T,3), trajectory
    (T,2)) in metres, as TEMOS's ComputeMetrics.transform returns them (all T frames)."""
    j = torch.as_tensor(joints_mm).to(proto.dtype)
    m = feat.rebuild_motion(feat.joints_to_features(j, heading_joints=proto.heading_joints))
    return (m.joints / MM_PER_METRE, m.local_joints / MM_PER_METRE,
            m.root / MM_PER_METRE, m.trajectory / MM_PER_METRE)


def _variance(x: torch.Tensor) -> torch.Tensor:
    """Per-coordinate temporal variance over dim 0 with the T - 1 denominator."""
    return ((x - x.mean(0)) ** 2).sum(0) / (x.shape[0] - 1)


def _pair_stats(gen: tuple, ref: tuple, n: int) -> dict:
    """Statistics of one pair of rebuilt motions over their first n frames (tensors)."""
    jg, pg, rg, tg = (a[:n] for a in gen)
    jr, pr, rr, tr = (a[:n] for a in ref)
    norm = torch.linalg.vector_norm
    return {
        "APE_root": norm(rg - rr, dim=-1).sum(), "APE_traj": norm(tg - tr, dim=-1).sum(),
        "APE_pose": norm(pg - pr, dim=-1).sum(0), "APE_joints": norm(jg - jr, dim=-1).sum(0),
        "AVE_root": norm(_variance(rg) - _variance(rr)), "AVE_traj": norm(_variance(tg) - _variance(tr)),
        "AVE_pose": norm(_variance(pg) - _variance(pr), dim=-1),
        "AVE_joints": norm(_variance(jg) - _variance(jr), dim=-1),
    }


def _compare(gen, ref, n: int, proto: Protocol, ref_rebuilt=None) -> dict:
    """Pair statistics of two unpadded-or-longer motions over n frames, by the protocol's
    rule: rebuild whole then cut (TEMOS), or cut then rebuild. ``ref_rebuilt``: the
    reference's whole rebuild, reused across samples (rebuild_whole only)."""
    if proto.rebuild_whole:
        return _pair_stats(_rebuild(gen, proto), ref_rebuilt or _rebuild(ref, proto), n)
    return _pair_stats(_rebuild(gen[:n], proto), _rebuild(ref[:n], proto), n)


def _stack_stats(per_seq: list[dict], lengths) -> dict[str, np.ndarray]:
    stats = {k: torch.stack([s[k] for s in per_seq]).numpy() for k in _SEQ_KEYS}
    stats["n_frames"] = np.asarray(lengths, dtype=np.int64)
    return stats


def sequence_stats(generated, reference, lengths, *, protocol=DEFAULT_PROTOCOL) -> dict[str, np.ndarray]:
    """Per-sequence statistics that the metrics pool (numpy, metres; float32 under the
    "temos" protocol): ``APE_root`` (B,), ``APE_traj`` (B,) sums over frames of the
    distances; ``APE_pose`` (B, 20), ``APE_joints`` (B, 21) per-joint sums over frames;
    ``AVE_root`` (B,), ``AVE_traj`` (B,), ``AVE_pose`` (B, 20), ``AVE_joints`` (B, 21) variance
    distances; ``n_frames`` (B,). Inputs as in ``compute_metrics``."""
    proto = get_protocol(protocol)
    gen = _as_batch(generated, "generated", proto.dtype)
    ref = _as_batch(reference, "reference", proto.dtype)
    if gen.shape[0] != ref.shape[0]:
        raise ValueError(f"generated has {gen.shape[0]} motions, reference {ref.shape[0]}")
    lengths = _check_lengths(lengths, gen.shape[0], min(gen.shape[1], ref.shape[1]))
    return _stack_stats([_compare(gen[i], ref[i], n, proto) for i, n in enumerate(lengths)], lengths)


def _pool(values: np.ndarray, proto: Protocol) -> torch.Tensor:
    """Sum over sequences (dim 0) one by one in the protocol's dtype: TEMOS's running
    float32 ``+=`` of each sequence's statistic."""
    t = torch.as_tensor(values).to(proto.dtype)
    acc = torch.zeros(t.shape[1:], dtype=proto.dtype)
    for row in t:
        acc = acc + row
    return acc


def aggregate_stats(stats: Mapping[str, np.ndarray], protocol=DEFAULT_PROTOCOL) -> dict:
    """Pool per-sequence statistics into TEMOS's metrics: the 8 ``METRIC_KEYS`` (floats, m)
    plus ``per_joint``: ``APE_pose``/``AVE_pose`` (20 local joints) and ``APE_joints``/
    ``AVE_joints`` (21 joints) as {joint name: metres}."""
    proto = get_protocol(protocol)
    count = torch.tensor(int(np.sum(stats["n_frames"])))
    count_seq = torch.tensor(len(stats["n_frames"]))
    sums = {k: _pool(stats[k], proto) for k in _SEQ_KEYS}
    # TEMOS's compute(): the "mean" keys average the per-joint sums, then divide.
    out = {
        "APE_root": sums["APE_root"] / count, "APE_traj": sums["APE_traj"] / count,
        "APE_mean_pose": sums["APE_pose"].mean() / count,
        "APE_mean_joints": sums["APE_joints"].mean() / count,
        "AVE_root": sums["AVE_root"] / count_seq, "AVE_traj": sums["AVE_traj"] / count_seq,
        "AVE_mean_pose": sums["AVE_pose"].mean() / count_seq,
        "AVE_mean_joints": sums["AVE_joints"].mean() / count_seq,
    }
    out = {k: float(v) for k, v in out.items()}
    per = {"APE_pose": sums["APE_pose"] / count, "APE_joints": sums["APE_joints"] / count,
           "AVE_pose": sums["AVE_pose"] / count_seq, "AVE_joints": sums["AVE_joints"] / count_seq}
    out["per_joint"] = {k: dict(zip(LOCAL_JOINT_NAMES if k.endswith("pose") else MMM_JOINTS,
                                    map(float, v))) for k, v in per.items()}
    return out


def compute_metrics(generated, reference, lengths, *, protocol=DEFAULT_PROTOCOL) -> dict[str, float]:
    """TEMOS's APE/AVE of generated vs reference motions, in metres: exactly the 8
    ``METRIC_KEYS`` as floats.

    generated, reference: (B, T, 21, 3) MMM joints, mm, y up (tensors or arrays; the two T may
    differ); lengths: B ints (2..min T), the frames compared. By default this is TEMOS's
    ``ComputeMetrics.update`` + ``compute`` on these arrays: each motion is rebuilt over all
    the frames it is given (padding included, as TEMOS does) and then cut to its length, with
    the knee/elbow heading, in float32. ``protocol="contactprep"`` cuts first, uses the
    hips/shoulders heading and float64.
    """
    agg = aggregate_stats(sequence_stats(generated, reference, lengths, protocol=protocol), protocol)
    return {k: agg[k] for k in METRIC_KEYS}


def foot_speeds(generated, lengths, fps=MODEL_FPS) -> list[np.ndarray]:
    """Speed of the 4 foot joints (FOOT_JOINTS order), m/s, central differences (one-sided
    at the ends): (B, T, 21, 3) mm -> list of B arrays (T_i, 4)."""
    gen = _as_batch(generated, "generated")
    lengths = _check_lengths(lengths, gen.shape[0], gen.shape[1])
    return [cleanup.foot_speeds(gen[i, :n].numpy(), fps) / MM_PER_METRE for i, n in enumerate(lengths)]


def contact_weighted_velocity_per_sequence(generated, contacts, lengths, fps=MODEL_FPS) -> np.ndarray:
    """CWV of each sequence, m/s, report column order (``CWV_COLUMNS``): -> (B, 4).

    generated: (B, T, 21, 3) mm y up; contacts: (B, T, 4) labels (0/1, or probabilities) in
    FOOT_JOINTS order; lengths: B ints."""
    c = np.asarray(contacts.detach().cpu() if isinstance(contacts, torch.Tensor) else contacts,
                   dtype=np.float64)
    if c.ndim != 3 or c.shape[-1] != 4:
        raise ValueError(f"contacts: expected (B, T, 4), got {c.shape}")
    speeds = foot_speeds(generated, lengths, fps)
    if c.shape[0] != len(speeds) or c.shape[1] < max(len(s) for s in speeds):
        raise ValueError(f"contacts {c.shape} do not cover the motions' lengths")
    per_seq = np.stack([(c[i, : len(s)] * s).mean(0) for i, s in enumerate(speeds)])
    return per_seq[:, list(CWV_CHANNELS)]


def contact_weighted_velocity(generated, contacts, lengths, fps=MODEL_FPS) -> np.ndarray:
    """The report's CWV averaged over sequences: (4,) m/s, columns left toe, right toe,
    left heel, right heel (``CWV_COLUMNS``). Arguments as in
    ``contact_weighted_velocity_per_sequence``."""
    return contact_weighted_velocity_per_sequence(generated, contacts, lengths, fps).mean(0)


def cwv_report_units(cwv_m_s, row: str):
    """CWV in our m/s -> the units the report prints: rows (i)/(ii) in MMM millimetres per
    12.5 fps frame (x 80), row (iii) 1000 times smaller (x 0.08). Same shape."""
    factor = CWV_REPORT_FACTOR / (MM_PER_METRE if row == "iii" else 1.0)
    return np.asarray(cwv_m_s, dtype=np.float64) * factor


# --------------------------------------------------------------------------- sampling rows

def _cwv_summary(cwv: np.ndarray | None) -> list[float] | None:
    """Mean over the labelled rows of a (n, 4) array with NaN rows for unlabelled ones."""
    if cwv is None:
        return None
    rows = cwv[~np.isnan(cwv).any(axis=1)]
    return rows.mean(0).tolist() if len(rows) else None


def protocol_results(sample_stats: list[dict] | None, sample_cwv: list[np.ndarray] | None = None,
                     mean_stats: dict | None = None, mean_cwv: np.ndarray | None = None, *,
                     protocol=DEFAULT_PROTOCOL, single_stats: dict | None = None,
                     single_cwv: np.ndarray | None = None) -> dict:
    """Rows (i), (ii), (iii) [and "mean"] from per-sample, per-sequence statistics.

    sample_stats: N dicts from ``sequence_stats`` (sample k of every text, same texts in the
    same order), or None when only a one-sample set exists; sample_cwv: N arrays (n_seq, 4)
    from ``contact_weighted_velocity_per_sequence`` with NaN rows for sequences without labels
    (or None). ``single_stats``/``single_cwv``: a separate one-sample set for row (i) (TEMOS's
    ``<id>.npy`` folder); else (i) is sample 0. Returns {row: {8 metric keys, "per_joint",
    "CWV": [4 floats] or None}} ("iii" also "best_sample": per text the chosen k).
    """
    proto = get_protocol(protocol)
    if single_stats is None and not sample_stats:
        raise ValueError("need at least one sample")
    res = {}
    if single_stats is None:
        single_stats, single_cwv = sample_stats[0], (sample_cwv[0] if sample_cwv else None)
    res["i"] = {**aggregate_stats(single_stats, proto), "CWV": _cwv_summary(single_cwv)}
    if sample_stats:
        cwv = sample_cwv if sample_cwv is not None else [None] * len(sample_stats)
        per = [aggregate_stats(s, proto) for s in sample_stats]
        # TEMOS: np.mean over the N per-sample float32 aggregates.
        mean_of = (lambda v: float(np.mean(np.asarray(v, dtype=np.float32)))) if proto.float32 \
            else (lambda v: float(np.mean(v)))
        avg = {k: mean_of([p[k] for p in per]) for k in METRIC_KEYS}
        avg["per_joint"] = {g: {j: mean_of([p["per_joint"][g][j] for p in per]) for j in names}
                            for g, names in per[0]["per_joint"].items()}
        sums = [_cwv_summary(c) for c in cwv]
        avg["CWV"] = np.mean(sums, 0).tolist() if sums[0] is not None else None
        res["ii"] = avg
        # Best of N per text by the summed APE root joint (TEMOS's ComputeMetricsBest, first
        # on ties), counting the frames of sample 0 as it does.
        best = np.argmin(np.stack([s["APE_root"] for s in sample_stats]), axis=0)  # (n_seq,)
        rows = np.arange(len(best))
        chosen = {k: np.stack([s[k] for s in sample_stats])[best, rows] for k in _SEQ_KEYS}
        chosen["n_frames"] = sample_stats[0]["n_frames"]
        best_cwv = None if cwv[0] is None else np.stack(cwv)[best, rows]
        res["iii"] = {**aggregate_stats(chosen, proto), "CWV": _cwv_summary(best_cwv),
                      "best_sample": best.tolist()}
    if mean_stats is not None:
        res["mean"] = {**aggregate_stats(mean_stats, proto), "CWV": _cwv_summary(mean_cwv)}
    return res


# --------------------------------------------------------------------------- scoring 100 Hz motions

@contextmanager
def _one_thread():
    """torch on one thread for the block: scoring is thousands of small-tensor operations,
    which intra-op threads only slow down (measured: 0.7 s against 10 s for the golden set on
    a loaded 2-core machine, and 1.4 s on a free one)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def score_samples(samples: Mapping[str, list] | None, references: Mapping[str, np.ndarray],
                  contacts: Mapping[str, np.ndarray | None] | None = None, *,
                  protocol=DEFAULT_PROTOCOL, single: Mapping[str, np.ndarray] | None = None,
                  mean: Mapping[str, np.ndarray] | None = None, step: int = 8) -> dict:
    """The rows for motions in TEMOS's sample format, as TEMOS's ``evaluate.py`` loop does.

    samples: {id: [N arrays (T, 21, 3)]} at 100 Hz (sample k of each id), or None;
    references: {id: (T_ref, 21, 3)} KIT-ML joints at 100 Hz (every id of ``samples``);
    contacts: {id: (T_ref, 4) FOOT_JOINTS labels at 100 Hz, or None}; single: {id: array}, a
    one-sample set for row (i); mean: {id: array} for the "mean" row; step: KIT-ML frames
    per model frame (8: 100 Hz -> 12.5 fps). Each pair is cut to the common length, and
    compared at 100 Hz ("temos") or at every step-th frame ("contactprep"); CWV always at
    every step-th frame (module docstring). Ids are scored in sorted order. Returns
    ``protocol_results``'s dict plus "ids", "n_sequences", "n_cwv", "n_samples".
    """
    proto = get_protocol(protocol)
    sets = samples if samples is not None else single
    if not sets:
        raise ValueError("no samples to score")
    ids = sorted(sets)
    contacts = contacts or {}
    sub = 1 if proto.compare_fps >= KITML_FPS else step
    rebuilt = {}

    def score(kid, motion):
        ref = references[kid]
        gen = torch.as_tensor(np.asarray(motion, dtype=np.float32)).to(proto.dtype)
        r = torch.as_tensor(np.asarray(ref, dtype=np.float32)).to(proto.dtype)
        g_cmp, r_cmp = gen[::sub], r[::sub]
        n = min(len(g_cmp), len(r_cmp))
        if n < 2:
            raise ValueError(f"{kid}: {n} common frame(s); the metrics need 2")
        if proto.rebuild_whole and kid not in rebuilt:
            rebuilt[kid] = _rebuild(r_cmp, proto)
        s = _compare(g_cmp, r_cmp, n, proto, rebuilt.get(kid))
        n12 = min(len(gen[::step]), len(r[::step]))
        c = contacts.get(kid)
        cwv = np.full(4, np.nan)
        if c is not None and n12 >= 2:
            cwv = contact_weighted_velocity_per_sequence(
                gen[::step][None, :n12], np.asarray(c)[::step][None, :n12], [n12],
                KITML_FPS / step)[0]
        return s, n, cwv

    def score_set(motions: Mapping[str, np.ndarray]):
        out = [score(kid, motions[kid]) for kid in ids]
        return _stack_stats([o[0] for o in out], [o[1] for o in out]), np.stack([o[2] for o in out])

    n_samples = 0 if samples is None else len(samples[ids[0]])
    if samples is not None and any(len(samples[kid]) != n_samples for kid in ids):
        raise ValueError("every id needs the same number of samples")
    with _one_thread():
        per_k = [score_set({kid: samples[kid][k] for kid in ids}) for k in range(n_samples)]
        one = score_set(single) if single is not None else (None, None)
        avg = score_set(mean) if mean is not None else (None, None)
    n_cwv = int(sum(contacts.get(kid) is not None for kid in ids))
    res = protocol_results([p[0] for p in per_k] or None,
                           [p[1] for p in per_k] if n_cwv and per_k else None,
                           avg[0], avg[1] if n_cwv else None, protocol=proto,
                           single_stats=one[0], single_cwv=one[1] if n_cwv else None)
    res.update(ids=ids, n_sequences=len(ids), n_cwv=n_cwv, n_samples=n_samples or 1)
    return res


# --------------------------------------------------------------------------- shards -> eval set


__all__ = [
    "METRIC_KEYS", "METRIC_COLUMNS", "CWV_COLUMNS", "CWV_CHANNELS", "CWV_REPORT_FACTOR", "PROTOCOLS",
    "PROTOCOL_LABELS", "Protocol", "PROTOCOLS_BY_NAME", "DEFAULT_PROTOCOL", "get_protocol",
    "description_index", "compute_metrics", "sequence_stats", "aggregate_stats", "foot_speeds",
    "contact_weighted_velocity", "contact_weighted_velocity_per_sequence", "cwv_report_units",
    "protocol_results", "score_samples",
]
