"""Training data from labelled shards: features once per motion, length-bucketed batches.

``load_motions(source)`` reads any ``Mapping[id, record]`` (a ``ShardSet`` from
``contactprep.io.shards.open_shards`` or in-memory records with ``mmm_joints (T, 21, 3)``
mm y up at 100 Hz, ``contacts (T, 4)``, ``texts``, ``attrs``) or a shard directory, keeps the
records of the wanted splits that carry labels, subsamples joints and contacts alike to
12.5 fps (every ``subsample_step(100) = 8``-th frame from frame 0), keeps 10..500 frames
(train/val) and computes the 64 TEMOS features of each motion once. ``MotionDataset``
normalises them with the training split's mean/std; ``BucketBatchSampler`` groups similar
lengths (shuffled buckets, every sample exactly once per epoch, deterministic by seed and
epoch, split across DDP ranks like ``DistributedSampler``); ``Collate`` pads.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from os import PathLike

import numpy as np
import torch

from contactprep.features import N_FEATURES, joints_to_features, subsample_step
from contactprep.io.kitml import KITML_FPS
from contactprep.skeletons import MODEL_FPS

log = logging.getLogger("contactprep.data")

MIN_FRAMES, MAX_FRAMES = 10, 500  # TEMOS's train/val length filter, frames at 12.5 fps


@dataclass
class MotionItem:
    """One motion ready for training (12.5 fps)."""

    id: str
    split: str
    feats: torch.Tensor  # (T, 64) float32, un-normalised TEMOS features (mm feature space)
    contacts: torch.Tensor  # (T, 4) float32 0/1, FOOT_JOINTS order
    texts: list[str]

    @property
    def n_frames(self) -> int:
        return int(self.feats.shape[0])


@dataclass
class MotionData:
    """What ``load_motions`` returns: items per split and the counts of what was left out."""

    splits: dict[str, list[MotionItem]]
    skipped: dict[str, int] = field(default_factory=dict)  # reason -> number of records

    def summary(self) -> str:
        used = ", ".join(f"{s} {len(v)}" for s, v in self.splits.items())
        left = ", ".join(f"{k} {v}" for k, v in sorted(self.skipped.items()) if v) or "none"
        return f"motions used: {used}; left out: {left}"


def open_records(source) -> Mapping:
    """A shard directory (opened as KIT-ML records) or a Mapping of records, as given."""
    if isinstance(source, (str, PathLike)):
        from contactprep.io.shards import open_shards

        return open_shards(source, dataset="kitml")
    if not isinstance(source, Mapping):
        raise TypeError(f"expected a shard directory or a Mapping of records, got {type(source).__name__}")
    return source


def record_split(record, manifest) -> str:
    """'train' | 'val' | 'test' | '-': ``attrs['split']``, else the manifest's split."""
    split = (getattr(record, "attrs", None) or {}).get("split")
    if split:
        return str(split)
    if manifest is None:
        from contactprep.manifest import load_manifest

        manifest = load_manifest()
    entry = manifest.get(str(record.id))
    return entry.split if entry is not None else "-"


def refuse_unused_manifest(source) -> None:
    """Raise ValueError when every record of ``source`` carries its own ``attrs['split']``.

    ``label`` writes each record's split from match's table, so a manifest handed to
    training on its shards would change nothing, while the user who passed it expects it to.
    Reads the shard index's facts where the source has them (no array is read)."""
    records = open_records(source)
    info = getattr(records, "info", None)
    if info is not None:
        split_of = lambda i: info(i).get("split")  # noqa: E731
    else:
        split_of = lambda i: (getattr(records[i], "attrs", None) or {}).get("split")  # noqa: E731
    if len(records) and all(split_of(i) for i in records):
        name = source if isinstance(source, (str, PathLike)) else getattr(records, "dir", "the source")
        raise ValueError(f"--manifest: every record of {name} carries its own split (label "
                         f"wrote it from the match table), so the table would change nothing; "
                         f"to split otherwise, match and label with --manifest")


def load_motions(source, *, splits=("train", "val"), manifest=None, min_frames=MIN_FRAMES,
                 max_frames=MAX_FRAMES, filter_splits=("train", "val"), keep_discarded=False,
                 progress=False) -> MotionData:
    """Read, subsample and featurise the motions of ``splits``.

    Records without contact labels (missing/ill-shaped ``contacts``), without descriptions,
    or discarded by the labeller (HuMoR's terrain flag; ``keep_discarded`` keeps them) are
    left out and counted, as are records of splits not asked for and, for the splits in
    ``filter_splits``, motions outside ``min_frames..max_frames`` frames at 12.5 fps.
    ``manifest`` (id -> Entry, default the bundled one) gives splits to records without
    ``attrs['split']``; manifest ids of ``splits`` absent from the source are counted too.
    """
    from tqdm.auto import tqdm

    records = open_records(source)
    if manifest is None:
        from contactprep.manifest import load_manifest

        manifest = load_manifest()
    out = {s: [] for s in splits}
    skipped = {"not_in_splits": 0, "no_labels": 0, "no_texts": 0, "discarded": 0,
               "too_short": 0, "too_long": 0}
    for rid in tqdm(sorted(records), desc="features", disable=None if progress else True, leave=False):
        rec = records[rid]
        split = record_split(rec, manifest)
        if split not in out:
            skipped["not_in_splits"] += 1
            continue
        joints = np.asarray(rec.mmm_joints, dtype=np.float32)
        contacts = getattr(rec, "contacts", None)
        if contacts is None or np.shape(contacts) != (joints.shape[0], 4) or joints.shape[0] == 0:
            skipped["no_labels"] += 1
            continue
        attrs = getattr(rec, "attrs", None) or {}
        if attrs.get("discard", False) and not keep_discarded:
            skipped["discarded"] += 1
            continue
        texts = [t for t in (getattr(rec, "texts", None) or []) if isinstance(t, str) and t.strip()]
        if not texts:
            skipped["no_texts"] += 1
            continue
        step = subsample_step(attrs.get("kitml_fps") or KITML_FPS, MODEL_FPS)  # 100 Hz -> every 8th
        joints, contacts = joints[::step], np.asarray(contacts)[::step]
        n = joints.shape[0]
        if split in filter_splits and n < min_frames:
            skipped["too_short"] += 1
            continue
        if split in filter_splits and n > max_frames:
            skipped["too_long"] += 1
            continue
        feats = joints_to_features(torch.from_numpy(joints).double()).float()  # (T, 64)
        out[split].append(MotionItem(str(rid), split, feats,
                                     torch.as_tensor(contacts, dtype=torch.float32), texts))
    present = set(records)
    for s in splits:  # manifest ids of the split that the source has no record for
        skipped[f"{s}_ids_not_in_source"] = sum(
            1 for k, e in manifest.items() if e.split == s and k not in present)
    data = MotionData(out, skipped)
    log.info(data.summary())
    return data


def feature_stats(items: list[MotionItem]) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std (64,) float32 over every frame of ``items`` (the training split). A
    dimension that (nearly) never varies, std < 1e-3 in its units (mm, rad), gets std 1:
    dividing float32 rounding noise by its own tiny std would turn it into unit noise."""
    if not items:
        raise ValueError("no training motions to compute the feature mean/std from")
    allf = torch.cat([it.feats for it in items]).double()  # (sum T, 64)
    mean = allf.mean(0)
    std = allf.std(0) if allf.shape[0] > 1 else torch.ones(N_FEATURES, dtype=torch.float64)
    std = torch.where(std < 1e-3, torch.ones_like(std), std)
    return mean.float(), std.float()


def channel_mean_bce(items: list[MotionItem]) -> float:
    """BCE (nats, mean over the 4 channels) of predicting each contact channel's frame mean
    over ``items``: the bar a contact head has to beat (it equals the channels' entropy)."""
    if not items:
        return math.nan
    p = torch.cat([it.contacts for it in items]).double().mean(0).clamp(1e-6, 1 - 1e-6)
    return float((-(p * p.log() + (1 - p) * (1 - p).log())).mean())


def text_constant_bce(items: list[MotionItem]) -> float:
    """BCE (nats, mean over the 4 channels and every frame) of predicting, for each motion,
    the contact channels' frame means over the ``items`` with the same first description
    (the one validation reads): the best a contact head can do knowing only the text, with
    no sense of timing. Never above ``channel_mean_bce`` (which ignores the text too)."""
    if not items:
        return math.nan
    groups: dict[str, list[torch.Tensor]] = {}
    for it in items:
        groups.setdefault(it.texts[0], []).append(it.contacts)
    total, frames = 0.0, 0
    for contacts in groups.values():
        c = torch.cat(contacts).double()
        p = c.mean(0).clamp(1e-6, 1 - 1e-6)
        total += float((-(p * p.log() + (1 - p) * (1 - p).log())).mean()) * c.shape[0]
        frames += c.shape[0]
    return total / frames


class MotionDataset(torch.utils.data.Dataset):
    """Normalised motions. Index with ``i`` (first description) or ``(i, u)`` (description
    ``u % n_texts``: the sampler's seeded random pick). Items are dicts: id, feats (T, 64)
    normalised, contacts (T, 4), text."""

    def __init__(self, items: list[MotionItem], mean, std):
        self.ids = [it.id for it in items]
        self.texts = [it.texts for it in items]
        self.lengths = [it.n_frames for it in items]
        mean, std = torch.as_tensor(mean), torch.as_tensor(std)
        self.feats = [(it.feats - mean) / std for it in items]  # normalised once
        self.contacts = [it.contacts for it in items]

    def __len__(self):
        return len(self.ids)

    def __getitem__(self, key):
        i, u = key if isinstance(key, tuple) else (key, 0)
        texts = self.texts[i]
        return {"id": self.ids[i], "feats": self.feats[i], "contacts": self.contacts[i],
                "text": texts[u % len(texts)]}

    def all_texts(self) -> list[str]:
        return sorted({t for ts in self.texts for t in ts})


class BucketBatchSampler:
    """Batches of dataset keys ``(index, u)``: similar lengths together, deterministic.

    Epoch ``e`` with seed ``s``: a permutation from ``np.random.default_rng([s, e])``; with
    ``num_replicas`` R > 1 it is padded by repeating its start to a multiple of R (the
    ``DistributedSampler`` rule; ``pad_replicas=False``: not padded, for validation, where
    every sample counts once and a rank may run one batch fewer). ``bucketed``: chunks of
    ``bucket_batches`` global batches (``batch_size * R`` samples) are sorted by length, cut
    into global batches, and the batches shuffled; otherwise the permutation is cut in order
    (random batches, the TEMOS way). Rank r takes every R-th element of each global batch, so
    (padded) all ranks run the same number of batches of similar lengths. ``u`` picks the
    description (random per epoch when ``random_text``, else 0 = the first). With R = 1 every sample appears exactly once.
    ``set_epoch(e, start_batch=k)`` skips the first k batches (exact resume).
    """

    def __init__(self, lengths, batch_size, *, seed=0, shuffle=True, bucketed=True,
                 random_text=True, num_replicas=1, rank=0, pad_replicas=True, bucket_batches=50,
                 drop_last=False):
        if batch_size < 1 or not (0 <= rank < num_replicas):
            raise ValueError(f"bad batch_size {batch_size} / rank {rank} of {num_replicas}")
        self.lengths = np.asarray(lengths, dtype=np.int64)
        self.batch_size, self.seed = int(batch_size), int(seed)
        self.shuffle, self.bucketed, self.random_text = shuffle, bucketed, random_text
        self.num_replicas, self.rank, self.pad_replicas = num_replicas, rank, pad_replicas
        self.bucket_batches, self.drop_last = bucket_batches, drop_last
        self.epoch, self.start_batch = 0, 0

    def set_epoch(self, epoch: int, start_batch: int = 0):
        self.epoch, self.start_batch = int(epoch), int(start_batch)

    def global_batches(self, epoch: int) -> tuple[list[np.ndarray], np.ndarray]:
        """(list of global batches of indices, per-index text pick u) for one epoch."""
        n, R = len(self.lengths), self.num_replicas
        rng = np.random.default_rng([self.seed, epoch])
        order = rng.permutation(n) if self.shuffle else np.arange(n)
        u = rng.integers(0, 2**31 - 1, size=n) if self.random_text else np.zeros(n, np.int64)
        if R > 1 and self.pad_replicas and n % R:
            order = np.concatenate([order, np.resize(order, R - n % R)])
        G = self.batch_size * R
        if self.bucketed:
            chunk = G * self.bucket_batches
            batches = []
            for c in range(0, len(order), chunk):
                part = order[c:c + chunk]
                part = part[np.argsort(self.lengths[part], kind="stable")]
                batches += [part[i:i + G] for i in range(0, len(part), G)]
            if self.shuffle:
                batches = [batches[i] for i in rng.permutation(len(batches))]
        else:
            batches = [order[i:i + G] for i in range(0, len(order), G)]
        if self.drop_last:
            batches = [b for b in batches if len(b) == G]
        return batches, u

    def _rank_batches(self):
        batches, u = self.global_batches(self.epoch)
        R = self.num_replicas
        mine = [b[self.rank::R] for b in batches]
        return [b for b in mine if len(b)], u

    def __iter__(self):
        mine, u = self._rank_batches()
        for b in mine[self.start_batch:]:
            yield [(int(i), int(u[i])) for i in b]

    def __len__(self):
        return max(0, self.batches_per_epoch() - self.start_batch)

    def batches_per_epoch(self) -> int:
        """Batches this rank runs in a whole epoch (the same every epoch)."""
        return len(self._rank_batches()[0])


class Collate:
    """Pads a list of dataset items into a batch dict:

    feats (B, T, 64) normalised, zero padded; contacts (B, T, 4); lengths (B,) long;
    mask (B, T) bool (True = real frame); texts list[str]; ids list[str]; and, when
    ``text_states`` is given (a model.text.FrozenTextEncoder with every text precomputed),
    text_hidden (B, L, H) float32 + text_mask (B, L) bool from its cache.
    """

    def __init__(self, text_states=None):
        self.text_states = text_states

    def __call__(self, items):
        lengths = torch.tensor([it["feats"].shape[0] for it in items])
        feats = torch.nn.utils.rnn.pad_sequence([it["feats"] for it in items], batch_first=True)
        contacts = torch.nn.utils.rnn.pad_sequence([it["contacts"] for it in items], batch_first=True)
        mask = torch.arange(feats.shape[1])[None, :] < lengths[:, None]
        batch = {"feats": feats, "contacts": contacts, "lengths": lengths, "mask": mask,
                 "texts": [it["text"] for it in items], "ids": [it["id"] for it in items]}
        if self.text_states is not None:
            batch["text_hidden"], batch["text_mask"] = self.text_states.encode(batch["texts"])
        return batch


def to_device(batch: dict, device) -> dict:
    """Tensors of a batch moved to ``device`` (non-blocking); lists untouched."""
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in batch.items()}


def padding_share(lengths_per_batch) -> float:
    """Fraction of padded frames when batches of these lengths are padded to their max."""
    real = sum(sum(b) for b in lengths_per_batch)
    total = sum(len(b) * max(b) for b in lengths_per_batch)
    return 1.0 - real / total if total else 0.0


__all__ = ["MotionItem", "MotionData", "load_motions", "open_records", "record_split", "feature_stats",
           "channel_mean_bce", "text_constant_bce",
           "MotionDataset", "BucketBatchSampler", "Collate", "to_device", "padding_share",
           "MIN_FRAMES", "MAX_FRAMES"]
