"""APE / AVE (TEMOS's ``ComputeMetrics``) and CWV (the report's contact metric), the sampling
protocols of the report's Tables 1-4, and the evaluation of a checkpoint on shards.

DESIGN.md §4. Metric inputs are MMM joints in millimetres, y up, ``(B, T, 21, 3)`` padded,
with a list of lengths; results are in metres (TEMOS divides MMM units by 1000) and metres
per second. As TEMOS's evaluation does, both motions are first rebuilt through the feature
transform and its inverse (``features.joints_to_features`` then ``features.rebuild_motion``:
trajectory starting at 0, heading 0 at frame 0, floor at 0). Where we differ from TEMOS's
code (both fixes of bugs): each sequence is cut to its length first, so padding never enters
its floor estimate; the heading comes from the hips and shoulders, not the knees and elbows
TEMOS's shifted indices pick (``heading_joints=features.TEMOS_HEADING_JOINTS`` restores it,
to compare with published numbers). The angle-wrap fix of the features changes no metric.

Definitions, per sequence of length T (sums over frames, then pooled):
- APE_root: ||root_gen - root_ref|| (root = trajectory x, z and root height), averaged
  over all frames of all sequences; APE_traj: the same on the 2-D ground trajectory;
  APE_mean_pose: per local joint (the 20 root-relative heading-frame joints of the
  features), averaged over frames, then the mean over the 20 joints; APE_mean_joints: the
  same on the 21 global joints.
- AVE_*: per sequence, the per-coordinate temporal variance sum((x - mean)^2) / (T - 1) of
  each quantity; the L2 distance between the generated and the reference variance vectors;
  averaged over sequences (and, for the two "mean" keys, over joints).
- CWV_j = (1/T) sum_t c_t^j ||v_t^j|| per sequence, v the generated joint's velocity by
  central differences (x[t+1] - x[t-1]) / 2 * fps (one-sided at the two ends), c the
  ground-truth label; averaged over the sequences that have labels (records the labeller
  marked ``discard`` count as unlabelled: they still enter APE/AVE). Columns in the
  report's order: left toe (LF), right toe (RF), left heel (LMrot), right heel (RMrot),
  which is NOT the FOOT_JOINTS channel order (LMrot, RMrot, LF, RF): see ``CWV_CHANNELS``.

Protocols (the report's rows): (i) one random sample per text (the first of the N drawn);
(ii) N samples per text, every metric averaged over the N; (iii) N samples per text, per
text the sample with the lowest APE root joint kept; "mean": the mean of the text's latent
distribution (no noise).
"""
from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from . import features as feat
from .io import InputError, atomic_output
from .skeletons import FOOT_JOINTS, FOOT_MMM_INDICES, KITML_FPS, MMM_JOINTS

METRIC_KEYS = (
    "APE_root", "APE_traj", "APE_mean_pose", "APE_mean_joints",
    "AVE_root", "AVE_traj", "AVE_mean_pose", "AVE_mean_joints",
)
# Column headers of the report's tables, in order.
METRIC_COLUMNS = ("root j", "glob. traj.", "mean loc.", "mean glob")
CWV_COLUMNS = ("left toe", "right toe", "left heel", "right heel")
# Report column -> FOOT_JOINTS channel: left toe = LF, right toe = RF, left heel = LMrot, ...
CWV_CHANNELS = tuple(FOOT_JOINTS.index(n) for n in ("LF", "RF", "LMrot", "RMrot"))  # (2, 3, 0, 1)
PROTOCOLS = ("i", "ii", "iii", "mean")
PROTOCOL_LABELS = {"i": "(i)", "ii": "(ii)", "iii": "(iii)", "mean": "mean"}
MM_PER_METRE = 1000.0  # TEMOS's factor for MMM joints in its evaluation
GENERATED_FPS = 12.5
LOCAL_JOINT_NAMES = MMM_JOINTS[1:]

# Per-sequence statistics: sums over frames for APE, per-sequence distances for AVE.
_SEQ_KEYS = ("APE_root", "APE_traj", "APE_pose", "APE_joints",
             "AVE_root", "AVE_traj", "AVE_pose", "AVE_joints")


# --------------------------------------------------------------------------- metrics

def _as_batch(x, name) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
    t = t.detach().to(torch.float64)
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


def _rebuild(joints_mm: torch.Tensor, heading_joints=feat.HEADING_JOINTS):
    """One unpadded motion (T, 21, 3) mm -> (joints (T,21,3), local (T,20,3), root (T,3),
    trajectory (T,2)) in metres, as TEMOS's ComputeMetrics.transform returns them."""
    m = feat.rebuild_motion(feat.joints_to_features(joints_mm, heading_joints=heading_joints))
    return (m.joints / MM_PER_METRE, m.local_joints / MM_PER_METRE,
            m.root / MM_PER_METRE, m.trajectory / MM_PER_METRE)


def _variance(x: torch.Tensor) -> torch.Tensor:
    """Per-coordinate temporal variance over dim 0 with the T - 1 denominator."""
    return ((x - x.mean(0)) ** 2).sum(0) / (x.shape[0] - 1)


def rebuild_references(reference, lengths, heading_joints=feat.HEADING_JOINTS) -> list[tuple]:
    """``_rebuild`` of each reference motion, cut to its length (to reuse across samples)."""
    ref = _as_batch(reference, "reference")
    lengths = _check_lengths(lengths, ref.shape[0], ref.shape[1])
    return [_rebuild(ref[i, :n], heading_joints) for i, n in enumerate(lengths)]


def sequence_stats(generated, reference, lengths, *, rebuilt_reference=None,
                   heading_joints=feat.HEADING_JOINTS) -> dict[str, np.ndarray]:
    """Per-sequence statistics that the metrics pool (float64 numpy, metres):
    ``APE_root`` (B,), ``APE_traj`` (B,) sums over frames of the distances; ``APE_pose``
    (B, 20), ``APE_joints`` (B, 21) per-joint sums over frames; ``AVE_root`` (B,),
    ``AVE_traj`` (B,), ``AVE_pose`` (B, 20), ``AVE_joints`` (B, 21) variance distances;
    ``n_frames`` (B,). Inputs as in ``compute_metrics``; ``rebuilt_reference`` optionally
    ``rebuild_references(reference, lengths)`` computed once for many samples."""
    gen = _as_batch(generated, "generated")
    ref = _as_batch(reference, "reference")
    if gen.shape[0] != ref.shape[0]:
        raise ValueError(f"generated has {gen.shape[0]} motions, reference {ref.shape[0]}")
    lengths = _check_lengths(lengths, gen.shape[0], min(gen.shape[1], ref.shape[1]))
    refs = (rebuilt_reference if rebuilt_reference is not None
            else rebuild_references(ref, lengths, heading_joints))
    out = {k: [] for k in _SEQ_KEYS}
    for i, n in enumerate(lengths):
        jg, pg, rg, tg = _rebuild(gen[i, :n], heading_joints)
        jr, pr, rr, tr = refs[i]
        out["APE_root"].append(torch.linalg.vector_norm(rg - rr, dim=-1).sum())
        out["APE_traj"].append(torch.linalg.vector_norm(tg - tr, dim=-1).sum())
        out["APE_pose"].append(torch.linalg.vector_norm(pg - pr, dim=-1).sum(0))
        out["APE_joints"].append(torch.linalg.vector_norm(jg - jr, dim=-1).sum(0))
        out["AVE_root"].append(torch.linalg.vector_norm(_variance(rg) - _variance(rr)))
        out["AVE_traj"].append(torch.linalg.vector_norm(_variance(tg) - _variance(tr)))
        out["AVE_pose"].append(torch.linalg.vector_norm(_variance(pg) - _variance(pr), dim=-1))
        out["AVE_joints"].append(torch.linalg.vector_norm(_variance(jg) - _variance(jr), dim=-1))
    stats = {k: torch.stack(v).numpy() for k, v in out.items()}
    stats["n_frames"] = np.asarray(lengths, dtype=np.int64)
    return stats


def aggregate_stats(stats: Mapping[str, np.ndarray]) -> dict:
    """Pool per-sequence statistics into TEMOS's metrics: the 8 ``METRIC_KEYS`` (floats, m)
    plus ``per_joint``: ``APE_pose``/``AVE_pose`` (20 local joints) and ``APE_joints``/
    ``AVE_joints`` (21 joints) as {joint name: metres}."""
    count = float(np.sum(stats["n_frames"]))
    count_seq = float(len(stats["n_frames"]))
    ape_pose = np.sum(stats["APE_pose"], 0) / count
    ape_joints = np.sum(stats["APE_joints"], 0) / count
    ave_pose = np.sum(stats["AVE_pose"], 0) / count_seq
    ave_joints = np.sum(stats["AVE_joints"], 0) / count_seq
    return {
        "APE_root": float(np.sum(stats["APE_root"]) / count),
        "APE_traj": float(np.sum(stats["APE_traj"]) / count),
        "APE_mean_pose": float(ape_pose.mean()),
        "APE_mean_joints": float(ape_joints.mean()),
        "AVE_root": float(np.sum(stats["AVE_root"]) / count_seq),
        "AVE_traj": float(np.sum(stats["AVE_traj"]) / count_seq),
        "AVE_mean_pose": float(ave_pose.mean()),
        "AVE_mean_joints": float(ave_joints.mean()),
        "per_joint": {
            "APE_pose": dict(zip(LOCAL_JOINT_NAMES, map(float, ape_pose))),
            "APE_joints": dict(zip(MMM_JOINTS, map(float, ape_joints))),
            "AVE_pose": dict(zip(LOCAL_JOINT_NAMES, map(float, ave_pose))),
            "AVE_joints": dict(zip(MMM_JOINTS, map(float, ave_joints))),
        },
    }


def compute_metrics(generated, reference, lengths, *, heading_joints=feat.HEADING_JOINTS) -> dict[str, float]:
    """TEMOS's APE/AVE of generated vs reference motions, in metres.

    generated, reference: (B, T, 21, 3) MMM joints, mm, y up, padded (tensors or arrays);
    lengths: B ints (2..T). Returns exactly the 8 ``METRIC_KEYS`` as floats.
    ``heading_joints=features.TEMOS_HEADING_JOINTS`` rebuilds with the knee/elbow heading
    TEMOS's code really uses (its published numbers); the default is the hips/shoulders.
    """
    agg = aggregate_stats(sequence_stats(generated, reference, lengths, heading_joints=heading_joints))
    return {k: agg[k] for k in METRIC_KEYS}


def foot_speeds(generated, lengths, fps=GENERATED_FPS) -> list[np.ndarray]:
    """Speed of the 4 foot joints (FOOT_JOINTS order), m/s, central differences (one-sided
    at the ends): (B, T, 21, 3) mm -> list of B arrays (T_i, 4)."""
    gen = _as_batch(generated, "generated")
    lengths = _check_lengths(lengths, gen.shape[0], gen.shape[1])
    out = []
    for i, n in enumerate(lengths):
        feet = gen[i, :n][:, list(FOOT_MMM_INDICES)]  # (n, 4, 3)
        vel = torch.gradient(feet, dim=0)[0] * float(fps)  # mm per second
        out.append((torch.linalg.vector_norm(vel, dim=-1) / MM_PER_METRE).numpy())
    return out


def contact_weighted_velocity_per_sequence(generated, contacts, lengths, fps=GENERATED_FPS) -> np.ndarray:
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


def contact_weighted_velocity(generated, contacts, lengths, fps=GENERATED_FPS) -> np.ndarray:
    """The report's CWV averaged over sequences: (4,) m/s, columns left toe, right toe,
    left heel, right heel (``CWV_COLUMNS``). Arguments as in
    ``contact_weighted_velocity_per_sequence``."""
    return contact_weighted_velocity_per_sequence(generated, contacts, lengths, fps).mean(0)


# --------------------------------------------------------------------------- protocols

def _concat_stats(parts: list[dict]) -> dict:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _select(stats: dict, idx: np.ndarray) -> dict:
    return {k: v[idx] for k, v in stats.items()}


def _cwv_summary(cwv: np.ndarray | None) -> list[float] | None:
    """Mean over the labelled rows of a (n, 4) array with NaN rows for unlabelled ones."""
    if cwv is None:
        return None
    rows = cwv[~np.isnan(cwv).any(axis=1)]
    return rows.mean(0).tolist() if len(rows) else None


def protocol_results(sample_stats: list[dict], sample_cwv: list[np.ndarray] | None = None,
                     mean_stats: dict | None = None, mean_cwv: np.ndarray | None = None) -> dict:
    """Protocols (i), (ii), (iii) [and "mean"] from per-sample, per-sequence statistics.

    sample_stats: N dicts from ``sequence_stats`` (sample k of every text, same texts in the
    same order); sample_cwv: N arrays (n_seq, 4) from ``contact_weighted_velocity_per_sequence``
    with NaN rows for sequences without labels (or None). Returns {protocol: {8 metric keys,
    "per_joint", "CWV": [4 floats] or None}}.
    """
    n = len(sample_stats)
    if n < 1:
        raise ValueError("need at least one sample")
    cwv = sample_cwv if sample_cwv is not None else [None] * n
    res = {}
    res["i"] = {**aggregate_stats(sample_stats[0]), "CWV": _cwv_summary(cwv[0])}

    per = [aggregate_stats(s) for s in sample_stats]
    avg = {k: float(np.mean([p[k] for p in per])) for k in METRIC_KEYS}
    avg["per_joint"] = {g: {j: float(np.mean([p["per_joint"][g][j] for p in per])) for j in names}
                        for g, names in per[0]["per_joint"].items()}
    sums = [_cwv_summary(c) for c in cwv]
    avg["CWV"] = np.mean(sums, 0).tolist() if sums[0] is not None else None
    res["ii"] = avg

    # Best of N per text by APE root joint (per-sequence frame sums: same argmin as the mean).
    best = np.argmin(np.stack([s["APE_root"] for s in sample_stats]), axis=0)  # (n_seq,)
    rows = np.arange(len(best))
    chosen = {k: np.stack([s[k] for s in sample_stats])[best, rows] for k in sample_stats[0]}
    best_cwv = None if cwv[0] is None else np.stack(cwv)[best, rows]
    res["iii"] = {**aggregate_stats(chosen), "CWV": _cwv_summary(best_cwv), "best_sample": best.tolist()}

    if mean_stats is not None:
        res["mean"] = {**aggregate_stats(mean_stats), "CWV": _cwv_summary(mean_cwv)}
    return res


def evaluate_protocols(samples, reference, lengths, contacts=None, labelled=None,
                       mean_sample=None, fps=GENERATED_FPS) -> dict:
    """In-memory protocols: samples = N generated batches (B, T, 21, 3) mm (sample k of every
    text), reference (B, T, 21, 3) mm, lengths B ints, contacts (B, T, 4) FOOT_JOINTS labels
    or None, labelled (B,) bools (which rows have labels; default all), mean_sample an
    optional (B, T, 21, 3). Returns ``protocol_results``'s dict."""
    def cwv_of(gen):
        if contacts is None:
            return None
        c = contact_weighted_velocity_per_sequence(gen, contacts, lengths, fps)
        if labelled is not None:
            c[~np.asarray(labelled, dtype=bool)] = np.nan
        return c

    refs = rebuild_references(reference, lengths)
    stats = [sequence_stats(s, reference, lengths, rebuilt_reference=refs) for s in samples]
    cwvs = [cwv_of(s) for s in samples]
    mean_stats = mean_cwv = None
    if mean_sample is not None:
        mean_stats = sequence_stats(mean_sample, reference, lengths, rebuilt_reference=refs)
        mean_cwv = cwv_of(mean_sample)
    return protocol_results(stats, cwvs if contacts is not None else None, mean_stats, mean_cwv)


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
    return feat.subsample_step(attrs.get("kitml_fps") or KITML_FPS, GENERATED_FPS)


def load_eval_set(records: Mapping, split: str = "test", max_frames: int | None = None,
                  labelled_only: bool = False) -> dict:
    """The evaluation set from any Mapping id -> record (ShardSet or in-memory).

    Returns {"ids", "texts" (first description), "joints" (list of (T_i, 21, 3) float32 mm at
    12.5 fps), "contacts" (list of (T_i, 4) uint8 or None), "skipped": {reason: count}}.
    Sequences shorter than 2 frames (after subsampling) or without descriptions are skipped;
    with ``labelled_only`` also those without contact labels (the report's Tables 2-3 are on
    the labelled test motions only, APE/AVE included).
    """
    ids, texts, joints, contacts = [], [], [], []
    skipped = {"no_text": 0, "too_short": 0}
    if labelled_only:
        skipped["unlabelled"] = 0
    # A ShardSet answers splits from its index without opening shards.
    fast = callable(getattr(records, "split", None)) and hasattr(records, "index")
    manifest = None
    for rid in (records.split(split) if fast else sorted(records)):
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
        j = np.asarray(rec.mmm_joints, dtype=np.float32)[::step]
        if max_frames is not None:
            j = j[:max_frames]
        if len(j) < 2:
            skipped["too_short"] += 1
            continue
        c = None
        if record_has_labels(rec):
            c = np.asarray(rec.contacts, dtype=np.uint8)[::step][: len(j)]
        elif labelled_only:
            skipped["unlabelled"] += 1
            continue
        ids.append(str(rid))
        texts.append(rec_texts[0])
        joints.append(j)
        contacts.append(c)
    return {"ids": ids, "texts": texts, "joints": joints, "contacts": contacts, "skipped": skipped}


def _pad(arrays: list[np.ndarray], T: int) -> np.ndarray:
    out = np.zeros((len(arrays), T) + arrays[0].shape[1:], dtype=arrays[0].dtype)
    for i, a in enumerate(arrays):
        out[i, : len(a)] = a
    return out


# --------------------------------------------------------------------------- checkpoint eval

def check_checkpoint(ckpt: Mapping, path) -> None:
    """InputError naming both layouts when the checkpoint's features are not ours."""
    layout = ckpt.get("feature_layout")
    if layout != feat.FEATURE_LAYOUT:
        raise InputError(path, f"feature layout {layout!r} of the checkpoint does not match "
                               f"this toolkit's {feat.FEATURE_LAYOUT!r}")


def sample_joints(model, texts, lengths, *, fact=1.0, mean=False, generator=None, noise=None):
    """One call of the model: -> (joints (B, T, 21, 3) float64 mm y up, contact
    probabilities (B, T, 4) or None). Uses ``model.sample`` (owner E's contract); ``noise``
    (B, D) is passed on only when given."""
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
    text's place in the evaluation set only, not on --batch-size or --samples: protocol (i)
    is the same whatever N (ii)/(iii) use."""
    out = []
    for k in range(samples):
        g = torch.Generator().manual_seed(int(seed) * 1_000_003 + k)
        out.append(torch.randn(n_seq, dim, generator=g))
    return out


def evaluate_model(model, eval_set: dict, *, samples=10, fact=1.0, mean=False, batch_size=32,
                   seed=0, fps=GENERATED_FPS, device="cpu", progress=True,
                   heading_joints=feat.HEADING_JOINTS) -> dict:
    """Run the protocols for ``model`` on ``eval_set`` (from ``load_eval_set``).

    Batches are formed from length-sorted sequences. A contactprep model (``cfg.latent_dim``)
    gets its noise from ``sample_noise``; other models with the ``sample`` contract draw from
    one generator seeded with ``seed``. ``heading_joints``: features.TEMOS_HEADING_JOINTS
    rebuilds both motions with TEMOS's knee/elbow heading. Returns ``protocol_results``'s
    dict plus "n_sequences", "n_cwv" (sequences with labels), "skipped"."""
    from tqdm import tqdm

    if samples < 1:
        raise ValueError("samples must be >= 1")
    n_seq = len(eval_set["ids"])
    if n_seq == 0:
        raise ValueError("the evaluation set is empty")
    order = np.argsort([len(j) for j in eval_set["joints"]], kind="stable")
    from .train import resolve_device

    device = resolve_device(str(device))
    gen = torch.Generator(device=device).manual_seed(int(seed))
    dim = getattr(getattr(model, "cfg", None), "latent_dim", None)
    noise = sample_noise(n_seq, dim, samples, seed) if dim else None
    stats = [[] for _ in range(samples)]
    cwvs = [[] for _ in range(samples)]
    mean_stats, mean_cwvs = [], []
    batches = [order[i: i + batch_size] for i in range(0, n_seq, batch_size)]
    bar = tqdm(total=len(batches) * (samples + int(mean)), desc="evaluate", unit="batch",
               disable=not progress or not sys.stderr.isatty())

    for idx in batches:
        lengths = [len(eval_set["joints"][i]) for i in idx]
        T = max(lengths)
        ref = _pad([eval_set["joints"][i] for i in idx], T)
        cons = [eval_set["contacts"][i] for i in idx]
        labelled = np.array([c is not None for c in cons])
        cpad = _pad([c if c is not None else np.zeros((n, 4), np.uint8) for c, n in zip(cons, lengths)], T)
        texts = [eval_set["texts"][i] for i in idx]
        ref_rebuilt = rebuild_references(ref, lengths, heading_joints)

        def run(mean_flag, k=None):
            eps = None if (mean_flag or noise is None) else noise[k][torch.as_tensor(idx)]
            joints, _ = sample_joints(model, texts, lengths, fact=fact, mean=mean_flag,
                                      generator=gen, noise=eps)
            s = sequence_stats(joints, ref, lengths, rebuilt_reference=ref_rebuilt,
                               heading_joints=heading_joints)
            c = contact_weighted_velocity_per_sequence(joints, cpad, lengths, fps)
            c[~labelled] = np.nan
            bar.update(1)
            return s, c

        for k in range(samples):
            s, c = run(False, k)
            stats[k].append(s)
            cwvs[k].append(c)
        if mean:
            s, c = run(True)
            mean_stats.append(s)
            mean_cwvs.append(c)
    bar.close()

    # Back to the eval set's order (ids sorted), so "best_sample" lines up with "ids".
    inv = np.empty(n_seq, dtype=np.int64)
    inv[np.concatenate(batches)] = np.arange(n_seq)
    stats = [_select(_concat_stats(s), inv) for s in stats]
    cwvs = [np.concatenate(c)[inv] for c in cwvs]
    ms = _select(_concat_stats(mean_stats), inv) if mean else None
    mc = np.concatenate(mean_cwvs)[inv] if mean else None
    n_cwv = int(sum(c is not None for c in eval_set["contacts"]))
    res = protocol_results(stats, cwvs if n_cwv else None, ms, mc)
    res["n_sequences"] = n_seq
    res["n_cwv"] = n_cwv
    res["skipped"] = dict(eval_set.get("skipped", {}))
    return res


def evaluate_checkpoint(checkpoint, shards, *, split="test", samples=10, fact=1.0, mean=False,
                        batch_size=32, seed=0, device="cpu", progress=True, max_frames=None,
                        labelled_only=False, temos_heading=False) -> dict:
    """Evaluate a checkpoint on shards (a directory or any Mapping of records). Returns the
    full result: protocols, counts, ids, the checkpoint path and the configuration.
    ``labelled_only``: only motions with contact labels (the report's Tables 2-3);
    ``temos_heading``: rebuild motions with TEMOS's knee/elbow heading (its published code)."""
    from .train import load_checkpoint, resolve_device

    if isinstance(shards, (str, os.PathLike)):
        from .io.shards import open_shards
        records = open_shards(shards)
        shards_desc = str(shards)
    else:
        records, shards_desc = shards, "<in-memory records>"
    # The evaluation set first: an empty one is a mistake to report before loading a model.
    eval_set = load_eval_set(records, split, max_frames=max_frames, labelled_only=labelled_only)
    if not eval_set["ids"]:
        left = ", ".join(f"{k} {v}" for k, v in eval_set["skipped"].items() if v) or "none"
        what = f"{split!r} motions with contact labels" if labelled_only else f"{split!r} motions"
        raise InputError(shards_desc, f"no usable {what} to evaluate (left out: {left}); "
                                      f"is it the right --split?")
    device = resolve_device(str(device))
    model, ckpt = load_checkpoint(checkpoint, device=device)
    check_checkpoint(ckpt, checkpoint)
    if hasattr(model, "eval"):
        model.eval()
    heading = feat.TEMOS_HEADING_JOINTS if temos_heading else feat.HEADING_JOINTS
    res = evaluate_model(model, eval_set, samples=samples, fact=fact, mean=mean,
                         batch_size=batch_size, seed=seed, device=device, progress=progress,
                         heading_joints=heading)
    res["ids"] = eval_set["ids"]
    res["checkpoint"] = str(Path(checkpoint).resolve())
    res["shards"] = shards_desc
    res["configuration"] = {
        "split": split, "samples": samples, "fact": fact, "mean": mean, "batch_size": batch_size,
        "seed": seed, "device": str(device), "fps": GENERATED_FPS, "units": "m, m/s",
        "labelled_only": bool(labelled_only),
        "heading": "temos (knees, elbows)" if temos_heading else "hips, shoulders",
        "feature_layout": feat.FEATURE_LAYOUT, "cwv_columns": list(CWV_COLUMNS),
        "model_config": _jsonable(ckpt.get("config", {})),
        "checkpoint_epoch": _jsonable(ckpt.get("epoch")), "checkpoint_step": _jsonable(ckpt.get("step")),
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
    if res.get("checkpoint") and cfg:
        lines += [f"Checkpoint `{res['checkpoint']}`: {res.get('n_sequences')} {cfg.get('split')} "
                  f"sequences, {cfg.get('samples')} samples per text, fact {cfg.get('fact')}, "
                  f"seed {cfg.get('seed')}.", ""]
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
        lines.append(f"CWV on {n_cwv} of {res.get('n_sequences')} sequences that have contact labels.")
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


COMPARE_SETTINGS = ("split", "samples", "fact", "mean", "seed", "labelled_only", "heading")


__all__ = [
    "METRIC_KEYS", "CWV_COLUMNS", "CWV_CHANNELS", "PROTOCOLS", "compute_metrics", "sequence_stats",
    "aggregate_stats", "foot_speeds", "contact_weighted_velocity",
    "contact_weighted_velocity_per_sequence", "protocol_results", "evaluate_protocols",
    "load_eval_set", "record_has_labels", "evaluate_model", "evaluate_checkpoint",
    "check_checkpoint", "sample_joints", "sample_noise", "markdown_tables", "write_results",
    "read_results",
    "compare_tables",
]
