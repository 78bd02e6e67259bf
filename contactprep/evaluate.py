"""APE / AVE (TEMOS's ``ComputeMetrics``) and CWV (the report's contact metric), the sampling
rows of the report's Tables 1-4, and the evaluation of a checkpoint or of a sample folder.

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

import json
import math
import os
import sys
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from . import cleanup
from . import features as feat
from .io import InputError, atomic_output
from .io.kitml import KITML_FPS
from .skeletons import FOOT_JOINTS, FOOT_MMM_INDICES, MM_PER_METRE, MMM_JOINTS, MODEL_FPS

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

def record_has_labels(record) -> bool:
    """Whether a shard record carries usable contact labels (present, one row per frame,
    not discarded by the labeller)."""
    c = getattr(record, "contacts", None)
    if c is None:
        return False
    c = np.asarray(c)
    attrs = getattr(record, "attrs", {}) or {}
    return (c.ndim == 2 and c.shape[1] == 4 and c.shape[0] == len(record.mmm_joints)
            and c.shape[0] > 0 and not bool(attrs.get("discard", False)))


def record_in_split(record, split: str, manifest=None) -> bool:
    """split 'train' | 'val' | 'test' by ``attrs['split']`` (else the manifest's, as
    ``data.record_split``); 'gtest' by ``attrs['gtest']`` (else the manifest's)."""
    from .data import record_split

    attrs = getattr(record, "attrs", None) or {}
    if split == "gtest":
        if "gtest" in attrs:
            return bool(attrs["gtest"])
        if manifest is None:
            from .manifest import load_manifest
            manifest = load_manifest()
        entry = manifest.get(str(record.id))
        return bool(entry is not None and entry.gtest)
    return record_split(record, manifest) == split


def record_step(record) -> int:
    """Subsampling step of a record's MMM joints to the model's 12.5 fps. The joints in the
    shards are KIT-ML frames (100 Hz, ``attrs['kitml_fps']`` if given): step 8."""
    attrs = getattr(record, "attrs", {}) or {}
    return feat.subsample_step(attrs.get("kitml_fps") or KITML_FPS, MODEL_FPS)


def load_eval_set(records: Mapping, split: str = "gtest", max_frames: int | None = None,
                  labelled_only: bool = False) -> dict:
    """The evaluation set from any Mapping id -> record (ShardSet or in-memory).

    Returns {"ids" (sorted), "texts" (every description of each id), "joints" (list of
    (T_i, 21, 3) float32 KIT-ML joints, mm, 100 Hz), "contacts" (list of (T_i, 4) uint8 at
    100 Hz, or None), "steps" (KIT-ML frames per model frame, 8), "skipped": {reason: count}}.
    Motions of fewer than 2 model frames or without descriptions are skipped; with
    ``labelled_only`` also those without contact labels (the report's Tables 2-3 are on the
    labelled test motions only, APE/AVE included). ``max_frames``: at most this many model
    frames per motion.
    """
    ids, texts, joints, contacts, steps = [], [], [], [], []
    skipped = {"no_text": 0, "too_short": 0}
    if labelled_only:
        skipped["unlabelled"] = 0
    # A ShardSet answers splits from its index without opening shards.
    fast = callable(getattr(records, "split", None)) and hasattr(records, "index")
    manifest = None
    for rid in sorted(records.split(split) if fast else records):
        rec = records[rid]
        if not fast:
            attrs = getattr(rec, "attrs", None) or {}
            needs = "gtest" not in attrs if split == "gtest" else not attrs.get("split")
            if needs and manifest is None:  # read the bundled manifest once, only if needed
                from .manifest import load_manifest
                manifest = load_manifest()
            if not record_in_split(rec, split, manifest):
                continue
        rec_texts = [t for t in (getattr(rec, "texts", None) or []) if isinstance(t, str) and t.strip()]
        if not rec_texts:
            skipped["no_text"] += 1
            continue
        step = record_step(rec)
        j = np.asarray(rec.mmm_joints, dtype=np.float32)
        if max_frames is not None:
            j = j[: max_frames * step]
        if len(j[::step]) < 2:
            skipped["too_short"] += 1
            continue
        c = None
        if record_has_labels(rec):
            c = np.asarray(rec.contacts, dtype=np.uint8)[: len(j)]
        elif labelled_only:
            skipped["unlabelled"] += 1
            continue
        ids.append(str(rid))
        texts.append(rec_texts)
        joints.append(j)
        contacts.append(c)
        steps.append(step)
    return {"ids": ids, "texts": texts, "joints": joints, "contacts": contacts, "steps": steps,
            "skipped": skipped}


# --------------------------------------------------------------------------- sampling a split

def check_checkpoint(ckpt: Mapping, path) -> None:
    """InputError naming both layouts when the checkpoint's features are not ours (the
    check load_checkpoint makes)."""
    from .model.checkpoint import check_feature_layout
    check_feature_layout(ckpt, path)


def sample_joints(model, texts, lengths, *, fact=1.0, mean=False, generator=None, noise=None):
    """One call of the model: -> (joints (B, T, 21, 3) float64 mm y up, contact
    probabilities (B, T, 4) or None). Uses ``model.sample``; ``noise`` (B, D) is passed on
    only when given."""
    extra = {} if noise is None else {"noise": noise}
    with torch.no_grad():
        feats, logits = model.sample(list(texts), [int(n) for n in lengths], fact=fact, mean=mean,
                                     generator=generator, **extra)
    joints = feat.features_to_joints(feats.detach().to("cpu", torch.float64))
    probs = None if logits is None else torch.sigmoid(logits.detach().float().cpu())
    return joints, probs


def sample_noise(n_seq: int, dim: int, samples: int, seed: int) -> list[torch.Tensor]:
    """Latent noise per sample k: (n_seq, dim) standard normal, row i for sequence i, from
    a CPU generator seeded by (seed, k). So sample k of a text depends on the seed, k and the
    text's place in the evaluation set only, not on --batch-size or --samples: row (i) is the
    same whatever N rows (ii)/(iii) use."""
    out = []
    for k in range(samples):
        g = torch.Generator().manual_seed(int(seed) * 1_000_003 + k)
        out.append(torch.randn(n_seq, dim, generator=g))
    return out


def sample_split(model, eval_set: dict, *, split="gtest", samples=10, fact=1.0, mean=False,
                 batch_size=32, seed=0, device="cpu", progress=True, description="temos",
                 clean_feet=False) -> dict:
    """Generate TEMOS-format samples of every motion of ``eval_set`` (``load_eval_set``).

    Sample k of a motion has the motion's length at the model's 12.5 fps (ceil(T / 8)), the
    description ``description_index`` picks ("temos") or the first ("first"), and noise from
    ``sample_noise`` (models without ``cfg.latent_dim`` draw from one generator seeded with
    ``seed``); its 12.5 fps joints, with ``clean_feet`` first cleaned with its own predicted
    contacts (``cleanup.clean_feet``), are upsampled to 100 Hz with TEMOS's blend. Returns {"samples": {id: [N (T', 21, 3) float32]}, "mean":
    {id: array} or None, "texts": {id: [N texts]}}, T' = (ceil(T / 8) - 1) * 8 + 1.
    """
    from tqdm import tqdm

    from .train import resolve_device

    if samples < 1:
        raise ValueError("samples must be >= 1")
    ids = eval_set["ids"]
    n_seq = len(ids)
    if n_seq == 0:
        raise ValueError("the evaluation set is empty")
    frames = [len(j[::s]) for j, s in zip(eval_set["joints"], eval_set["steps"])]
    order = np.argsort(frames, kind="stable")
    batches = [order[i: i + batch_size] for i in range(0, n_seq, batch_size)]
    device = resolve_device(str(device))
    gen = torch.Generator(device=device).manual_seed(int(seed))
    dim = getattr(getattr(model, "cfg", None), "latent_dim", None)
    noise = sample_noise(n_seq, dim, samples, seed) if dim else None

    def text(i, k):
        ts = eval_set["texts"][i]
        if description == "first":
            return ts[0]
        return ts[description_index(split, len(ts), k, samples, i)]

    bar = tqdm(total=len(batches) * (samples + int(mean)), desc="sample", unit="batch",
               disable=not progress or not sys.stderr.isatty())

    def run(k):  # k None: the distribution mean
        out = {}
        for idx in batches:
            eps = None if (k is None or noise is None) else noise[k][torch.as_tensor(idx)]
            joints, probs = sample_joints(model, [text(i, k or 0) for i in idx], [frames[i] for i in idx],
                                          fact=fact, mean=k is None, generator=gen, noise=eps)
            for b, i in enumerate(idx):
                j = joints[b, : frames[i]].numpy().astype(np.float32)
                if clean_feet:
                    j = clean_with_contacts(j, None if probs is None else probs[b, : frames[i]].numpy())
                step = eval_set["steps"][i]
                out[ids[i]] = feat.upsample(j, MODEL_FPS, MODEL_FPS * step).astype(np.float32)
            bar.update(1)
        return out

    per_k = [run(k) for k in range(samples)]
    mean_set = run(None) if mean else None
    bar.close()
    return {"samples": {kid: [p[kid] for p in per_k] for kid in ids}, "mean": mean_set,
            "texts": {kid: [text(i, k) for k in range(samples)] for i, kid in enumerate(ids)}}


def clean_with_contacts(joints, contact_prob):
    """``cleanup.clean_feet`` of one generated motion (n, 21, 3) with its (n, 4) predicted
    contacts; a model without a contact head (plain TEMOS) has none to clean with."""
    if contact_prob is None:
        raise ValueError("clean-feet needs the model's predicted contacts, and this checkpoint "
                         "has no contact head (trained with --contact-weight 0)")
    return cleanup.clean_feet(joints, contact_prob)


def _eval_references(eval_set: dict) -> tuple[dict, dict]:
    return (dict(zip(eval_set["ids"], eval_set["joints"])),
            dict(zip(eval_set["ids"], eval_set["contacts"])))


def evaluate_model(model, eval_set: dict, *, split="gtest", samples=10, fact=1.0, mean=False,
                   batch_size=32, seed=0, device="cpu", progress=True, protocol=DEFAULT_PROTOCOL,
                   clean_feet=False) -> dict:
    """``sample_split`` then ``score_samples``: the rows for ``model`` on ``eval_set``.
    Returns ``score_samples``'s dict plus "skipped" and "texts" (the descriptions used)."""
    proto = get_protocol(protocol)
    drawn = sample_split(model, eval_set, split=split, samples=samples, fact=fact, mean=mean,
                         batch_size=batch_size, seed=seed, device=device, progress=progress,
                         description=proto.description, clean_feet=clean_feet)
    refs, cons = _eval_references(eval_set)
    res = score_samples(drawn["samples"], refs, cons, protocol=proto, mean=drawn["mean"],
                        step=eval_set["steps"][0])
    res["skipped"] = dict(eval_set.get("skipped", {}))
    res["texts"] = drawn["texts"]
    return res


def _open_records(shards):
    if isinstance(shards, (str, os.PathLike)):
        from .io.shards import open_shards
        return open_shards(shards, dataset="kitml"), str(shards)
    return shards, "<in-memory records>"


def load_split_model(checkpoint, shards, *, split="gtest", device="cpu", max_frames=None,
                     labelled_only=False):
    """(model, checkpoint dict, eval set, shards description) for a split of shards; the
    evaluation set is checked first: an empty one is a mistake to report before loading."""
    from .model.checkpoint import load_checkpoint
    from .runtime import resolve_device

    records, shards_desc = _open_records(shards)
    eval_set = load_eval_set(records, split, max_frames=max_frames, labelled_only=labelled_only)
    if not eval_set["ids"]:
        left = ", ".join(f"{k} {v}" for k, v in eval_set["skipped"].items() if v) or "none"
        what = f"{split!r} motions with contact labels" if labelled_only else f"{split!r} motions"
        raise InputError(shards_desc, f"no usable {what} to evaluate (left out: {left}); "
                                      f"is it the right --split?")
    model, ckpt = load_checkpoint(checkpoint, device=resolve_device(str(device)))
    if hasattr(model, "eval"):
        model.eval()
    return model, ckpt, eval_set, shards_desc


def _protocol_config(proto: Protocol) -> dict:
    d = asdict(proto)
    d["heading_joints"] = [MMM_JOINTS[i] for i in proto.heading_joints]
    return d


def evaluate_checkpoint(checkpoint, shards, *, split="gtest", samples=10, fact=1.0, mean=False,
                        batch_size=32, seed=0, device="cpu", progress=True, max_frames=None,
                        labelled_only=False, protocol=DEFAULT_PROTOCOL, clean_feet=False) -> dict:
    """Evaluate a checkpoint on shards (a directory or any Mapping of records). Returns the
    full result: rows, counts, ids, the checkpoint path and the configuration (the protocol
    included). ``labelled_only``: only motions with contact labels (the report's Tables 2-3);
    ``protocol``: "temos" (default) or "contactprep" (module docstring); ``clean_feet``: score
    the motions after ``cleanup.clean_feet`` with their own predicted contacts."""
    proto = get_protocol(protocol)
    model, ckpt, eval_set, shards_desc = load_split_model(
        checkpoint, shards, split=split, device=device, max_frames=max_frames,
        labelled_only=labelled_only)
    res = evaluate_model(model, eval_set, split=split, samples=samples, fact=fact, mean=mean,
                         batch_size=batch_size, seed=seed, device=device, progress=progress,
                         protocol=proto, clean_feet=clean_feet)
    res["checkpoint"] = str(Path(checkpoint).resolve())
    res["shards"] = shards_desc
    res["configuration"] = {
        "protocol": proto.name, "protocol_settings": _protocol_config(proto),
        "split": split, "samples": samples, "fact": fact, "mean": mean, "batch_size": batch_size,
        "seed": seed, "device": str(device), "fps": MODEL_FPS, "units": "m, m/s",
        "labelled_only": bool(labelled_only), "clean_feet": bool(clean_feet),
        "feature_layout": feat.FEATURE_LAYOUT, "cwv_columns": list(CWV_COLUMNS),
        "model_config": _jsonable(ckpt.get("config", {})),
        "checkpoint_epoch": _jsonable(ckpt.get("epoch")), "checkpoint_step": _jsonable(ckpt.get("step")),
    }
    return res


# --------------------------------------------------------------------------- sample folders

def split_keyids(split: str, ids_file=None, manifest=None) -> list[str]:
    """The ids of a split in TEMOS's order (its kit-splits files are sorted): from
    ``ids_file`` (one id per line, e.g. a TEMOS kit-splits file) when given, else the
    bundled manifest's (or ``manifest``'s)."""
    if ids_file is not None:
        p = Path(ids_file)
        try:
            ids = [ln.strip() for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip()]
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(p, f"cannot read the id list ({err})") from None
        if not ids:
            raise InputError(p, "the id list is empty")
        return ids
    from .manifest import load_manifest, split_ids

    return split_ids(manifest if manifest is not None else load_manifest(), split)


def evaluate_motions(motions, kitml, *, split="gtest", ids_file=None, shards=None,
                     protocol=DEFAULT_PROTOCOL, manifest=None) -> dict:
    """Score sample folders in TEMOS's format (``io.temos_samples``) against KIT-ML.

    motions: one folder or a list of at most two, one per layout: ``<id>.npy`` (one sample:
    row (i)) and/or ``<id>_<k>.npy`` (N samples: rows (ii) and (iii), and (i) from k = 0 when
    no one-sample folder is given). The references are the KIT-ML joints
    (``<kitml>/<id>_fke.csv``, 100 Hz) of every id of the split (or of ``ids_file``); CWV on
    the ids that ``shards`` holds with labels. A missing or bad file is an InputError naming
    it. Returns the rows as ``score_samples`` does, with "configuration" and "motions"."""
    from .io.kitml import paths, read_fke
    from .io.temos_samples import read_sample_folder

    proto = get_protocol(protocol)
    folders = [motions] if isinstance(motions, (str, os.PathLike)) else list(motions)
    if not 1 <= len(folders) <= 2:
        raise ValueError("give one or two sample folders (one per layout)")
    keyids = split_keyids(split, ids_file, manifest)
    layouts = {}
    for folder in folders:
        n, sets = read_sample_folder(folder, keyids)
        kind = "single" if n == 0 else "multi"
        if kind in layouts:
            raise InputError(folder, f"a second {kind}-sample folder (the first: {layouts[kind][0]})")
        layouts[kind] = (str(folder), sets)
    refs = {kid: read_fke(paths(kitml, kid)[0]) for kid in keyids}
    contacts, step = {}, feat.subsample_step(KITML_FPS, MODEL_FPS)
    if shards is not None:
        records, _ = _open_records(shards)
        for kid in keyids:
            rec = records.get(kid)
            if rec is not None and record_has_labels(rec):
                if len(rec.contacts) != len(refs[kid]):
                    raise InputError(paths(kitml, kid)[0], f"{len(refs[kid])} frames, but the "
                                     f"shards' labels of {kid} have {len(rec.contacts)}")
                contacts[kid] = np.asarray(rec.contacts, dtype=np.uint8)
                step = record_step(rec)
    single = layouts.get("single", (None, None))[1]
    multi = layouts.get("multi", (None, None))[1]
    res = score_samples(multi, refs, contacts, protocol=proto,
                        single={k: v[0] for k, v in single.items()} if single else None, step=step)
    res["motions"] = {kind: path for kind, (path, _) in layouts.items()}
    res["configuration"] = {
        "protocol": proto.name, "protocol_settings": _protocol_config(proto), "split": split,
        "ids_file": None if ids_file is None else str(ids_file), "samples": res["n_samples"],
        "kitml": str(kitml), "shards": None if shards is None else str(shards),
        "units": "m, m/s", "cwv_columns": list(CWV_COLUMNS),
    }
    return res


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, torch.Tensor):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    return str(x)


# --------------------------------------------------------------------------- tables and files

def _fmt(x, digits):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def markdown_tables(res: Mapping) -> str:
    """The report's layout: an APE block, an AVE block and (when labels exist) a CWV block,
    rows (i)/(ii)/(iii)[/mean]. Metres and metres per second."""
    rows = [p for p in PROTOCOLS if p in res]
    lines = []
    cfg = res.get("configuration") or {}
    if cfg:
        source = (f"Checkpoint `{res['checkpoint']}`" if res.get("checkpoint")
                  else "Samples " + ", ".join(f"`{v}`" for v in (res.get("motions") or {}).values()))
        lines += [f"{source}: {res.get('n_sequences')} {cfg.get('split')} sequences, "
                  f"{cfg.get('samples')} sample(s) per text"
                  + (f", fact {cfg.get('fact')}, seed {cfg.get('seed')}" if "seed" in cfg else "")
                  + f"; protocol {cfg.get('protocol', DEFAULT_PROTOCOL)}"
                  + (", feet cleaned" if cfg.get("clean_feet") else "") + ".", ""]
    for block, title in (("APE", "Average Positional Error (m)"), ("AVE", "Average Variance Error (m)")):
        keys = [f"{block}_root", f"{block}_traj", f"{block}_mean_pose", f"{block}_mean_joints"]
        lines += [f"| {title} | " + " | ".join(METRIC_COLUMNS) + " |",
                  "|---|" + "---:|" * 4]
        lines += [f"| {PROTOCOL_LABELS[p]} | " + " | ".join(_fmt(res[p][k], 3) for k in keys) + " |"
                  for p in rows]
        lines.append("")
    n_cwv = res.get("n_cwv")
    if any(res[p].get("CWV") is not None for p in rows):
        lines += ["| Contact Weighted Velocity (m/s) | " + " | ".join(CWV_COLUMNS) + " |",
                  "|---|" + "---:|" * 4]
        for p in rows:
            c = res[p].get("CWV") or [None] * 4
            lines.append(f"| {PROTOCOL_LABELS[p]} | " + " | ".join(_fmt(v, 4) for v in c) + " |")
        lines.append("")
        lines.append(f"CWV on {n_cwv} of {res.get('n_sequences')} sequences that have contact labels, "
                     f"in m/s at 12.5 fps; the report's Tables 2-3 print rows (i)/(ii) in MMM mm "
                     f"per 12.5 fps frame (x {CWV_REPORT_FACTOR:g}) and row (iii) 1000 times "
                     f"smaller (x {CWV_REPORT_FACTOR / MM_PER_METRE:g}).")
    else:
        lines.append(f"CWV: no contact labels among the {res.get('n_sequences')} sequences.")
    return "\n".join(lines) + "\n"


def _atomic_write_text(path: Path, text: str) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_results(res: Mapping, out_dir) -> tuple[Path, Path]:
    """Write ``metrics.md`` (tables) and ``metrics.json`` (everything) atomically."""
    out = Path(out_dir)
    md, js = out / "metrics.md", out / "metrics.json"
    _atomic_write_text(md, markdown_tables(res))
    _atomic_write_text(js, json.dumps(_jsonable(res), indent=1) + "\n")
    return md, js


def read_results(path) -> dict:
    """metrics.json (or a folder holding one) -> dict; InputError when missing/malformed."""
    p = Path(path)
    if p.is_dir():
        p = p / "metrics.json"
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(p, "no metrics.json here (run `contactprep evaluate --out DIR` first)") from None
    except (OSError, ValueError) as e:
        raise InputError(p, f"cannot read evaluation results: {e}") from None
    if not isinstance(data, dict) or not any(p_ in data for p_ in PROTOCOLS):
        raise InputError(p, "not an evaluation result (no protocol entries)")
    return data


def compare_tables(a: Mapping, b: Mapping, name_a="A", name_b="B") -> str:
    """Two evaluations side by side per protocol and metric, with B - A."""
    lines = [f"| protocol | metric | {name_a} | {name_b} | {name_b} - {name_a} |",
             "|---|---|---:|---:|---:|"]
    for p in PROTOCOLS:
        if p not in a and p not in b:
            continue
        pa, pb = a.get(p, {}), b.get(p, {})
        items = [(k, pa.get(k), pb.get(k), 3) for k in METRIC_KEYS]
        ca, cb = pa.get("CWV") or [None] * 4, pb.get("CWV") or [None] * 4
        items += [(f"CWV {c}", ca[i], cb[i], 4) for i, c in enumerate(CWV_COLUMNS)]
        for k, va, vb, d in items:
            if va is None and vb is None:
                continue
            diff = None if va is None or vb is None else vb - va
            lines.append(f"| {PROTOCOL_LABELS[p]} | {k} | {_fmt(va, d)} | {_fmt(vb, d)} | "
                         f"{'-' if diff is None else f'{diff:+.{d}f}'} |")
    for key in ("n_sequences", "n_cwv"):
        lines.append(f"| | {key} | {a.get(key, '-')} | {b.get(key, '-')} | |")
    # Settings that make two tables incomparable (or explain a difference): shown when they differ.
    conf_a, conf_b = a.get("configuration") or {}, b.get("configuration") or {}
    for key in COMPARE_SETTINGS:
        va, vb = conf_a.get(key, "-"), conf_b.get(key, "-")
        if va != vb:
            lines.append(f"| | {key} (differs) | {va} | {vb} | |")
    return "\n".join(lines) + "\n"


COMPARE_SETTINGS = ("protocol", "split", "samples", "fact", "mean", "seed", "labelled_only", "clean_feet")


__all__ = [
    "METRIC_KEYS", "CWV_COLUMNS", "CWV_CHANNELS", "PROTOCOLS", "Protocol", "PROTOCOLS_BY_NAME",
    "DEFAULT_PROTOCOL", "get_protocol", "description_index", "compute_metrics", "sequence_stats",
    "aggregate_stats", "foot_speeds", "contact_weighted_velocity",
    "contact_weighted_velocity_per_sequence", "cwv_report_units", "protocol_results",
    "score_samples", "load_eval_set", "record_has_labels", "sample_split", "evaluate_model",
    "evaluate_checkpoint", "evaluate_motions", "split_keyids", "check_checkpoint",
    "sample_joints", "sample_noise", "markdown_tables", "write_results", "read_results",
    "compare_tables",
]
