"""The training loop: TEMOS + foot-contact loss on labelled shards.

Read top to bottom. :class:`TrainConfig` holds a run's settings; :func:`run` sets up in
named steps (processes, resume point, seeds, data, text cache, model and optimiser,
loaders, metrics) and hands over to :func:`_loop`: epochs of :func:`train_step`, after
each one :func:`validate` (every loss term and APE of the root joint in metres) and the
checkpoints ``best.pt`` / ``last.pt`` (model.checkpoint, written atomically), plus
``metrics.jsonl`` (and TensorBoard events when the ``tensorboard`` package is installed).
:func:`train` is the keyword-argument front door that builds the TrainConfig.

Where the run is (epoch, batch in the epoch, step, best validation loss) lives in one
:class:`Progress`, saved in every checkpoint with the optimizer and every RNG, so
``resume=True`` continues exactly: N steps straight and N/2 + resume + N/2 give identical
weights (single process; tests check it). Ctrl-C is held until the step it lands in is done
(:class:`_CtrlC`), so an interrupted run's last.pt is such a point too.

Multi-GPU / multi-process: ``torchrun --nproc-per-node N -m contactprep train ...``;
DistributedDataParallel (NCCL on CUDA, gloo on CPU), the batch sampler splits each global
batch of ``batch_size * N`` samples across ranks (``batch_size`` is per process).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
import torch.distributed as dist

from contactprep.data import (BucketBatchSampler, Collate, MotionData, MotionDataset,
                              channel_mean_bce, feature_stats, load_motions,
                              refuse_unused_manifest, text_constant_bce, to_device)
from contactprep.features import features_to_joints
from contactprep.io import InputError, atomic_output
from contactprep.model.checkpoint import (CHECKPOINT_FORMAT, Checkpoint, atomic_torch_save,
                                          copy_checkpoint, load_checkpoint, read_training_state,
                                          save_checkpoint)
from contactprep.model.contact_loss import (DEFAULT_CONTACT_LOSS, ContactLoss, contact_loss_from_spec,
                                            reference_foot_speed)
from contactprep.model.temos import (CONTACT_TERMS, LOSS_TERMS, TemosConfig, build_model, temos_losses,
                                     weighted_total)
from contactprep.model.text import DEFAULT_TEXT_ENCODER, FrozenTextEncoder
from contactprep.runtime import (autocast, gather_rng_states, resolve_device, rng_state,
                                 seed_everything, set_rng_state, setup_distributed)
from contactprep.skeletons import MM_PER_METRE

# Model settings a resumed run must share with its checkpoint.
_RESUME_MUST_MATCH = ("nfeats", "n_contacts", "latent_dim", "ff_size", "num_layers", "num_heads",
                      "dropout", "activation", "text_hidden", "text_encoder", "contact_weight",
                      "contact_loss", "reference")
# Loop settings likewise: the optimizer state carries the old lr, and the epoch in progress is
# replayed batch by batch from a sampler built with the seed and batch size (and world size).
_RESUME_LOOP_MUST_MATCH = ("lr", "seed", "batch_size")


# --------------------------------------------------------------------------------------
# The settings, the position, the logs
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainConfig:
    """A run's settings, the options of ``contactprep train``.

    ``out_dir``: run folder (best.pt, last.pt, metrics.jsonl, train.log); an existing
    last.pt needs ``resume=True`` (continue it) or another folder. ``epochs`` /
    ``max_steps``: stop at whichever comes first (both counted from the run's start, across
    resumes). ``batch_size`` is per process. ``contact_loss``: a preset name of
    contact_loss.CONTACT_LOSS_PRESETS, with overrides if any (``contact_loss_from_spec``:
    ``"normalised:velocity_weight=0.02"``), or a ContactLoss; ``contact_weight`` multiplies its
    weights (0: plain TEMOS, 64 outputs, no contact head). ``text_encoder``: hub id, local
    folder, or a loaded model.text.FrozenTextEncoder; ``cache_dir`` keeps its encodings on
    disk. ``model_config``: overrides of TemosConfig fields (latent_dim, ff_size,
    num_layers, num_heads, dropout). ``reference``: the TEMOS-way implementation (stock
    layers, random batches, per-step text encoding; slower, for the benchmark).
    ``log_every``: training steps per metrics line; ``quiet``: nothing on the terminal."""

    out_dir: Path
    epochs: int = 1000
    max_steps: int | None = None
    batch_size: int = 32
    lr: float = 1e-4
    contact_loss: str | ContactLoss = DEFAULT_CONTACT_LOSS
    contact_weight: float = 1.0
    seed: int = 0
    device: str = "auto"
    text_encoder: str | FrozenTextEncoder = DEFAULT_TEXT_ENCODER
    cache_dir: str | None = None
    model_config: dict | None = None
    reference: bool = False
    resume: bool = False
    num_workers: int = 0
    log_every: int = 10
    quiet: bool = False

    def __post_init__(self):
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        # refused here, before a run folder is made, not by the optimiser after it
        _check_contact_weight(self.contact_weight)
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be a finite number > 0, got {self.lr!r}")

    @property
    def last_path(self) -> Path:
        return self.out_dir / "last.pt"

    @property
    def best_path(self) -> Path:
        return self.out_dir / "best.pt"

    def loop_record(self, world: int) -> dict:
        """The loop settings as a checkpoint keeps them (``train_config``)."""
        return {"epochs": self.epochs, "max_steps": self.max_steps, "batch_size": self.batch_size,
                "lr": self.lr, "seed": self.seed, "world_size": world,
                "num_workers": self.num_workers}


@dataclass
class Progress:
    """Where a run is: the sampler position to resume from, the steps done, the best
    validation total so far."""

    epoch: int = 0
    batch_in_epoch: int = 0
    step: int = 0
    best_val: float = math.inf


class MetricsLog:
    """metrics.jsonl (one JSON object a line) + TensorBoard scalars when installed."""

    def __init__(self, out_dir: Path, keep_until_step=None, enabled=True):
        self.path = out_dir / "metrics.jsonl"
        self.enabled = enabled
        self.tb = None
        self.tb_problem = None
        if not enabled:
            return
        if keep_until_step is not None and self.path.exists():
            # Resuming: drop lines an interrupted run logged after its checkpoint.
            lines = [ln for ln in self.path.read_text().splitlines()
                     if ln.strip() and json.loads(ln).get("step", 0) <= keep_until_step]
            with atomic_output(self.path) as tmp:
                tmp.write_text("".join(ln + "\n" for ln in lines))
        elif keep_until_step is None and self.path.exists():
            self.path.unlink()
        self.tb_problem = "pip install tensorboard"
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # the tensorboard package is optional: JSON Lines only
            return
        except Exception as err:  # installed but broken (e.g. a protobuf mismatch): say why
            self.tb_problem = f"installed but failed to import: {type(err).__name__}: {err}"
            return
        self.tb = SummaryWriter(str(out_dir / "tensorboard"))

    def write(self, record: dict) -> None:
        if not self.enabled:
            return
        with open(self.path, "a") as fh:
            fh.write(json.dumps(record) + "\n")
        if self.tb is not None:
            for k, v in record.items():
                if isinstance(v, (int, float)) and k not in ("step", "epoch"):
                    self.tb.add_scalar(f"{record.get('split', 'train')}/{k}", v, record["step"])

    def close(self):
        if self.tb is not None:
            self.tb.close()


def _reporter(out_dir: Path, enabled: bool, quiet: bool) -> Callable[[str], None]:
    """say(msg): a line in train.log and, unless ``quiet``, on stderr (rank 0 only)."""
    def say(msg):
        if enabled:
            with open(out_dir / "train.log", "a") as fh:
                fh.write(msg + "\n")
            if not quiet:
                print(msg, file=sys.stderr, flush=True)
    return say


# --------------------------------------------------------------------------------------
# One step, one validation
# --------------------------------------------------------------------------------------
# CPU training cuts a batch into micro-batches of at most this many decoder tokens (batch x
# frames x 2 branches), e.g. 32 x 200 frames into 4 of 8: the same gradient with a quarter of
# the activations kept for backward, so no layer needs recomputing, and no slower per frame
# (measured: BENCHMARKS.md, round 4). At or below it a batch goes whole.
MICRO_BATCH_TOKENS = 4096
# How each loss term is averaged over the batch, i.e. what a micro-batch's share of it is.
_TERM_SHARE = {"recon_text": "frames", "recon_motion": "frames", "bce_text": "frames",
               "bce_motion": "frames", "vel_text": "speed_frames", "vel_motion": "speed_frames",
               "kl_text": "samples", "kl_motion": "samples", "kl_text_motion": "samples",
               "kl_motion_text": "samples", "latent": "samples"}


def micro_batches(batch: dict, max_tokens: int | None) -> list:
    """Cut ``batch`` (data.collate's dict) into k near-equal micro-batches of at most
    ``max_tokens`` decoder tokens each (k = 1: the batch itself), each trimmed to its own
    longest motion. Returns [(micro-batch, shares)]: a micro-batch's share of each kind of
    denominator the loss terms are averaged over (real frames; frames with a central
    difference, for the speed terms; samples), so that the shares of every kind sum to 1."""
    mask = batch["mask"]
    B, T = mask.shape
    k = 1 if max_tokens is None else min(B, max(1, math.ceil(2 * B * T / max_tokens)))
    if k == 1:
        return [(batch, None)]
    counts = {"frames": mask.sum(), "speed_frames": mask[:, 2:].sum(), "samples": B}
    out, a = [], 0
    for i in range(k):
        b = a + B // k + (i < B % k)
        t = int(batch["lengths"][a:b].max())
        part = {}
        for key, v in batch.items():
            if torch.is_tensor(v) and v.ndim and v.shape[0] == B:
                v = v[a:b]
                if key in ("feats", "contacts", "mask"):
                    v = v[:, :t]
            elif isinstance(v, list) and len(v) == B:
                v = v[a:b]
            part[key] = v
        m = part["mask"]
        shares = {"frames": m.sum() / counts["frames"].clamp_min(1),
                  "speed_frames": m[:, 2:].sum() / counts["speed_frames"].clamp_min(1),
                  "samples": (b - a) / B}
        out.append((part, shares))
        a = b
    return out


def train_step(model, batch, optimizer, *, contact_loss, device, bf16=None,
               micro_tokens="auto") -> dict:
    """Forward, every loss term, backward, AdamW step. ``batch`` already on ``device``;
    ``bf16``: see ``runtime.autocast``; ``micro_tokens``: the micro-batch budget (``"auto"``:
    ``MICRO_BATCH_TOKENS`` on the CPU in the fast mode, else None, one pass). Micro-batches
    accumulate the gradient of the whole batch's loss: each term is scaled by the
    micro-batch's share of its denominator (``micro_batches``). Returns the loss terms of the
    whole batch as a dict of 0-d tensors (detached)."""
    core = model.module if hasattr(model, "module") else model
    if micro_tokens == "auto":
        micro_tokens = (MICRO_BATCH_TOKENS if torch.device(device).type == "cpu"
                        and not core.cfg.reference else None)
    parts = micro_batches(batch, micro_tokens)
    optimizer.zero_grad(set_to_none=True)
    logged = {}
    for i, (part, shares) in enumerate(parts):
        # DDP: gradients are averaged across processes once, with the last micro-batch.
        sync = i == len(parts) - 1 or not hasattr(model, "no_sync")
        with (contextlib.nullcontext() if sync else model.no_sync()):
            with autocast(device, bf16):
                out = model(part)
                losses = temos_losses(out, part, contact_loss=contact_loss,
                                      feature_mean=core.feature_mean, feature_std=core.feature_std)
            if shares is not None:
                losses = {k: v * shares[_TERM_SHARE[k]] for k, v in losses.items() if k != "total"}
                losses["total"] = weighted_total(losses, contact_loss)
            losses["total"].backward()
        for k, v in losses.items():
            logged[k] = logged[k] + v.detach() if k in logged else v.detach()
    optimizer.step()
    return logged


def ape_root_m(core, out, batch) -> torch.Tensor:
    """APE of the root joint per sequence (B,), metres: the text branch decoded from its
    distribution mean vs the ground truth, both rebuilt from features (trajectory from 0)."""
    mask = batch["mask"]
    feats, _ = core.decode(out["mu_text"], mask)
    mean, std = core.feature_mean, core.feature_std
    gen = features_to_joints(feats.float() * std + mean)[..., 0, :]  # (B, T, 3) mm
    ref = features_to_joints(batch["feats"].float() * std + mean)[..., 0, :]
    err = torch.linalg.vector_norm(gen - ref, dim=-1) * mask  # (B, T)
    return err.sum(1) / mask.sum(1) / MM_PER_METRE


@torch.no_grad()
def validate(model, loader, *, contact_loss, device, seed=0, world=1) -> dict:
    """Mean of every loss term over the validation set (weighted by batch size) and
    ``ape_root_m``. Eval mode; latents drawn from a generator seeded with ``seed`` so the
    global RNG (and thus an exact resume) is untouched."""
    core = model.module if hasattr(model, "module") else model
    was_training = core.training
    core.eval()
    gen = torch.Generator(device=device).manual_seed(seed)
    sums, n = {}, 0
    for batch in loader:
        batch = to_device(batch, device)
        with autocast(device):
            out = core(batch, generator=gen)
            losses = temos_losses(out, batch, contact_loss=contact_loss,
                                  feature_mean=core.feature_mean, feature_std=core.feature_std)
        B = batch["mask"].shape[0]
        for k, v in losses.items():
            sums[k] = sums.get(k, 0.0) + float(v) * B
        sums["ape_root_m"] = sums.get("ape_root_m", 0.0) + float(ape_root_m(core, out, batch).sum())
        n += B
    if world > 1:  # ranks validated disjoint parts: add them up
        # The same keys on every rank, even one that got no validation batch.
        keys = sorted(LOSS_TERMS + (CONTACT_TERMS if core.cfg.n_contacts else ()) + ("ape_root_m",))
        # On the process group's own device: NCCL reduces CUDA tensors only.
        t = torch.tensor([sums.get(k, 0.0) for k in keys] + [n], dtype=torch.float64,
                         device=device)
        dist.all_reduce(t)
        sums, n = dict(zip(keys, t[:-1].tolist())), int(t[-1].item())
    core.train(was_training)
    return {k: v / max(n, 1) for k, v in sums.items()}


# --------------------------------------------------------------------------------------
# The contact loss of a run
# --------------------------------------------------------------------------------------
def _check_contact_weight(scale) -> None:
    if not (math.isfinite(scale) and scale >= 0):  # (NaN would pass a "< 0" test)
        raise ValueError(f"contact_weight must be a finite number >= 0, got {scale!r}")


def resolve_contact_loss(contact_loss, scale, train_items, resumed=None) -> ContactLoss | None:
    """The run's ContactLoss: a preset spec (``contact_loss_from_spec``) or a ContactLoss,
    its weights multiplied by ``scale`` (``--contact-weight``); None (plain TEMOS, no contact
    head) when that leaves no weight. A loss in the "reference" unit gets its reference speed from ``train_items``
    (contact_loss.reference_foot_speed), or, when resuming, from the checkpoint's loss
    (``resumed``, its config dict) so the run goes on with the same number."""
    _check_contact_weight(scale)
    if isinstance(contact_loss, str):
        loss = contact_loss_from_spec(contact_loss, scale=scale)
    elif isinstance(contact_loss, ContactLoss):
        loss = contact_loss.scaled(scale)
    else:
        raise TypeError(f"contact_loss must be a preset name or a ContactLoss, got {contact_loss!r}")
    if not loss.active:
        return None
    if loss.unit == "reference" and loss.reference_speed is None:
        ref = (resumed or {}).get("reference_speed") or reference_foot_speed(train_items)
        loss = dataclasses.replace(loss, reference_speed=float(ref))
    return loss


def describe_contact_loss(loss: ContactLoss) -> str:
    unit = (f"foot speed / {loss.reference_speed:.3f} m/s (the training set's RMS foot speed)"
            if loss.unit == "reference" else f"foot speed in {loss.unit}")
    body = "" if loss.trajectory_gradient else " (no gradient on the trajectory: feet, not body)"
    return (f"contact loss {loss.name!r}: {loss.bce_weight:g} x BCE + {loss.velocity_weight:g} x "
            f"sum_j p_j ({unit})^{loss.power}{body}")


# --------------------------------------------------------------------------------------
# Set-up, in the order run() takes the steps (the order fixes how the seeded RNG is used)
# --------------------------------------------------------------------------------------
@dataclass
class _Data:
    """The motions of a run: train/val items and datasets normalised with mean/std (64,)."""

    motions: MotionData
    train_set: MotionDataset
    val_set: MotionDataset
    mean: torch.Tensor
    std: torch.Tensor

    @property
    def counts(self) -> dict:
        return {"train": len(self.train_set), "val": len(self.val_set),
                "skipped": dict(self.motions.skipped)}


@dataclass
class _Run:
    """What the loop works with, once set up."""

    cfg: TrainConfig
    rank: int
    world: int
    device: torch.device
    say: Callable[[str], None]
    model: torch.nn.Module  # the Temos itself
    net: torch.nn.Module  # what steps run through: the model, or DDP around it
    optimizer: torch.optim.Optimizer
    contact_loss: ContactLoss | None
    model_record: dict  # the checkpoint's "config"
    data: _Data
    sampler: BucketBatchSampler  # the train loader's: set_epoch picks the epoch and batch
    loader: torch.utils.data.DataLoader
    val_loader: torch.utils.data.DataLoader
    metrics: MetricsLog
    ctrl_c: _CtrlC


def _open_run_folder(cfg: TrainConfig, main: bool) -> Checkpoint | None:
    """Create the run folder; the checkpoint to resume from, or None for a new run."""
    if main:
        cfg.out_dir.mkdir(parents=True, exist_ok=True)
        for path in (cfg.last_path, cfg.best_path):  # a killed run's half-written files
            for tmp in cfg.out_dir.glob(f".{path.name}.*.tmp"):
                tmp.unlink(missing_ok=True)
    if cfg.last_path.exists() and not cfg.resume:
        raise InputError(cfg.last_path, "this run folder already has a checkpoint: pass --resume "
                                        "to continue it, or choose another --out")
    if cfg.resume and cfg.last_path.exists():
        last = read_training_state(cfg.last_path)
        if main:
            _finish_best(cfg, last)
        return last
    if cfg.resume:
        # Allowed (a job killed before its first checkpoint reruns with the same command), but
        # said on the terminal even with --quiet: a mistyped --out must not pass unnoticed.
        print(f"--resume: no checkpoint at {cfg.last_path}: starting a new run", file=sys.stderr,
              flush=True)
    return None


def _finish_best(cfg: TrainConfig, last: Checkpoint) -> None:
    """best.pt is made from last.pt after it is written (``_loop``); a run killed in between
    has a last.pt that is the run's best (its own validation, not a Ctrl-C's copy of an
    earlier one) and a best.pt whose total is not. Finish that copy."""
    if last.interrupted or not last.val or last.val.get("total") != last.best_val:
        return
    if cfg.best_path.exists() and os.path.samefile(cfg.best_path, cfg.last_path):
        return
    try:
        best = torch.load(cfg.best_path, map_location="cpu", weights_only=True)
        stale = (best.get("val") or {}).get("total") != last.best_val
    except Exception:  # missing or unreadable: made again from last.pt
        stale = True
    if stale:
        copy_checkpoint(cfg.last_path, cfg.best_path)


def _load_data(shards, manifest, resumed: Checkpoint | None, say, progress: bool) -> _Data:
    """Features once per motion; the training split's mean/std (a resumed run's own)."""
    motions = load_motions(shards, manifest=manifest, progress=progress)
    say(motions.summary())
    train_items, val_items = motions.splits["train"], motions.splits["val"]
    if not train_items:
        raise InputError(shards if not hasattr(shards, "keys") else "<records>",
                         "no labelled training motions (split 'train', 10..500 frames)")
    if resumed is not None:  # the run's normalisation, not a recomputed one
        mean, std = resumed.feature_mean, resumed.feature_std
    else:
        mean, std = feature_stats(train_items)
    return _Data(motions, MotionDataset(train_items, mean, std), MotionDataset(val_items, mean, std),
                 mean, std)


def _text_encoder(cfg: TrainConfig, data: _Data, device, say, progress: bool) -> FrozenTextEncoder:
    """The frozen text encoder with every description of the run encoded once."""
    if isinstance(cfg.text_encoder, FrozenTextEncoder):  # already loaded (notebooks, tests)
        text = cfg.text_encoder.to(device)
    else:
        text = FrozenTextEncoder(cfg.text_encoder, device=device, cache_dir=cfg.cache_dir)
    n_new = text.precompute(data.train_set.all_texts() + data.val_set.all_texts(), progress=progress)
    say(f"text encoder {text.name!r}: {len(text)} descriptions cached ({n_new} encoded now)")
    if not cfg.reference:
        text.release()  # the cache is complete; the language model is not needed any more
    return text


def _build_model(cfg: TrainConfig, data: _Data, text, contact_loss, device):
    """(model on ``device``, AdamW, the checkpoint's "config" dict). Same init on every
    rank (seeded before); DDP broadcasts it too."""
    temos_cfg = TemosConfig(**(cfg.model_config or {}),
                            n_contacts=4 if contact_loss is not None else 0,
                            text_hidden=text.hidden_size, text_encoder=text.name,
                            reference=cfg.reference)
    record = dict(temos_cfg.to_dict(), contact_weight=float(cfg.contact_weight),
                  contact_loss=contact_loss.to_dict() if contact_loss is not None else None)
    model = build_model(temos_cfg)
    model.set_normalisation(data.mean, data.std)
    model.attach_text_model(text)
    model.to(device)
    return model, torch.optim.AdamW(model.parameters(), lr=cfg.lr), record


def _check_resumable(ckpt: Checkpoint, model_record: dict, loop_record: dict, path) -> None:
    """InputError naming every setting a resume would change that it must not."""
    old, old_loop, world = ckpt.config, ckpt.train_config, loop_record["world_size"]
    diffs = [f"{k}: {old.get(k)!r} -> {model_record.get(k)!r}" for k in _RESUME_MUST_MATCH
             if old.get(k) != model_record.get(k)]
    diffs += [f"{k}: {old_loop[k]!r} -> {loop_record[k]!r}" for k in _RESUME_LOOP_MUST_MATCH
              if k in old_loop and old_loop[k] != loop_record[k]]
    if ckpt.batch_in_epoch and old_loop.get("world_size", world) != world:
        diffs.append(f"world_size: {old_loop['world_size']} -> {world} in the middle of "
                     f"epoch {ckpt.epoch} (change it only at an epoch boundary)")
    if "contact_loss" not in old:
        diffs.append("the checkpoint predates --contact-loss (its loss was contact_weight x "
                     "(BCE + p|v|)); evaluate and generate still read it")
    if diffs:
        raise InputError(path, "cannot resume with different settings: " + "; ".join(diffs))


def _restore(ckpt: Checkpoint | None, model, optimizer, rank: int, world: int, seed: int) -> Progress:
    """Weights, optimizer, RNG and position of ``ckpt``; a new run's per-rank seeds."""
    if ckpt is None:
        torch.manual_seed(seed + 1000 * rank)  # dropout streams differ across ranks
        return Progress()
    model.load_state_dict(ckpt.model)
    optimizer.load_state_dict(ckpt.optimizer)
    progress = Progress(ckpt.epoch, ckpt.batch_in_epoch, ckpt.step, ckpt.best_val)
    ranks = ckpt.rng_ranks
    set_rng_state(ranks[rank] if len(ranks) == world else ckpt.rng)
    if len(ranks) != world and rank:  # another world size: fresh streams for the new ranks
        torch.manual_seed(seed + 1000 * rank + progress.step)
    return progress


def _loaders(cfg: TrainConfig, data: _Data, text, rank: int, world: int, device):
    """(train sampler, train loader, val loader): bucketed training batches split across
    ranks; validation in a fixed order with the first description of each motion."""
    sampler = BucketBatchSampler(data.train_set.lengths, cfg.batch_size, seed=cfg.seed,
                                 bucketed=not cfg.reference, num_replicas=world, rank=rank)
    collate = Collate(None if cfg.reference else text)
    loader_gen = torch.Generator().manual_seed(cfg.seed)  # keeps DataLoader off the global RNG
    loader = torch.utils.data.DataLoader(data.train_set, batch_sampler=sampler, collate_fn=collate,
                                         num_workers=cfg.num_workers, generator=loader_gen,
                                         pin_memory=device.type == "cuda")
    val_sampler = BucketBatchSampler(data.val_set.lengths, cfg.batch_size, seed=cfg.seed,
                                     shuffle=False, random_text=False, num_replicas=world,
                                     rank=rank, pad_replicas=False)
    val_loader = torch.utils.data.DataLoader(data.val_set, batch_sampler=val_sampler,
                                             collate_fn=collate, num_workers=0,
                                             generator=torch.Generator())
    return sampler, loader, val_loader


def _describe_model(model, contact_loss, device, world: int) -> str:
    cfg = model.cfg
    n_params = sum(p.numel() for p in model.parameters())
    head = ("on, " + describe_contact_loss(contact_loss) if cfg.n_contacts
            else "off (plain TEMOS)")
    return (f"model: {n_params / 1e6:.2f} M parameters, {cfg.num_layers} layers, latent "
            f"{cfg.latent_dim}, {'reference (TEMOS-way)' if cfg.reference else 'fast'} mode, "
            f"contact head {head}, device {device}{', %d processes' % world if world > 1 else ''}")


def _bce_bars(val_items, contact_loss, say) -> tuple[float, float]:
    """The val BCE of predicting each contact channel's mean, and of each description's own
    channel means (data.channel_mean_bce, data.text_constant_bce); NaN without a contact head
    or val motions."""
    if contact_loss is None:
        return math.nan, math.nan
    bars = channel_mean_bce(val_items), text_constant_bce(val_items)
    if val_items:
        say(f"val contact BCE of predicting each channel's mean (the bar for bce_*): {bars[0]:.4f}; "
            f"each description's own channel means (the best constant per motion): {bars[1]:.4f}")
    return bars


def contact_head_verdict(val: dict, channel_bar: float, text_bar: float) -> str:
    """One line on what the contact head has learned: a validation's ``bce_text`` (nats; the
    text branch decides, it is what ``generate`` samples; ``bce_motion`` is shown beside it)
    against two bars of the same val motions. ``channel_bar`` (data.channel_mean_bce): each
    channel's mean over all of them. ``text_bar`` (data.text_constant_bce): for each
    description, its motions' own channel means, the best prediction that is constant over a
    motion's frames (fitted on the val labels; with one motion per description, each
    motion's own contact shares). Below it, the head's contacts change with the frames, as
    steps do; between the two, it tells motions apart no better than a constant per motion.
    ``validate`` weighs batches by their size and the bars weigh every frame alike: the same
    where validation is one batch, close otherwise. "" without ``bce_text`` or the bars (no
    contact head, no val motions)."""
    bce_t, bce_m = val.get("bce_text"), val.get("bce_motion", math.nan)
    if bce_t is None or not (math.isfinite(channel_bar) and math.isfinite(text_bar)):
        return ""
    head = (f"contact head, last val bce_text {bce_t:.4f} (bce_motion {bce_m:.4f}) against the "
            f"bars {channel_bar:.4f} (each channel's mean) and {text_bar:.4f} (each "
            f"description's own means): ")
    if not math.isfinite(bce_t):
        return head + "not a number: the training diverged"
    if bce_t < text_bar:
        return head + ("below both: its contacts change with the frames, as steps do, which "
                       "is what generate --clean-feet holds")
    if bce_t < channel_bar:
        return head + ("between them: it tells motions apart (standing from walking) no better "
                       "than a constant per motion, so its generated contacts may not follow "
                       "the steps and generate --clean-feet has little to hold; more optimiser "
                       "steps may help")
    return head + ("not below the channel means: too few optimiser steps, or, where the "
                   "training bce_text in metrics.jsonl is far lower, a head fitted to the "
                   "training motions (try best.pt)")


def _open_metrics(cfg: TrainConfig, resumed_step: int | None, main: bool, say) -> MetricsLog:
    """metrics.jsonl (a resumed run keeps its lines up to ``resumed_step``), TensorBoard."""
    metrics = MetricsLog(cfg.out_dir, keep_until_step=resumed_step, enabled=main)
    say(f"metrics: {metrics.path}" + (f" and TensorBoard {cfg.out_dir / 'tensorboard'}"
                                      if metrics.tb else f" (TensorBoard: {metrics.tb_problem})"))
    return metrics


# --------------------------------------------------------------------------------------
# Checkpoint, validation, the loop
# --------------------------------------------------------------------------------------
def _save(r: _Run, p: Progress, path: Path, val: dict, interrupted=False) -> None:
    """Write a checkpoint of the run at ``p`` (every rank's RNG gathered; rank 0 writes)."""
    rngs = gather_rng_states(r.world)
    if r.rank != 0:
        return
    save_checkpoint(Checkpoint(
        model=r.model.state_dict(), config=r.model_record, train_config=r.cfg.loop_record(r.world),
        feature_mean=r.model.feature_mean.detach().cpu().clone(),
        feature_std=r.model.feature_std.detach().cpu().clone(),
        optimizer=r.optimizer.state_dict(), rng=rngs[0], rng_ranks=rngs, epoch=p.epoch,
        batch_in_epoch=p.batch_in_epoch, step=p.step, best_val=p.best_val, val=val or {},
        data=r.data.counts, interrupted=interrupted), path)


def _validate_and_log(r: _Run, p: Progress) -> tuple[dict, bool]:
    """Validate and log it -> (validation, whether its total is the best so far, which is
    then recorded in ``p``); ({}, False) without val data."""
    if not len(r.data.val_set):
        return {}, False
    val = validate(r.net, r.val_loader, contact_loss=r.contact_loss, device=r.device,
                   seed=r.cfg.seed, world=r.world)
    r.metrics.write({"split": "val", "epoch": p.epoch, "step": p.step, **val})
    r.say(f"epoch {p.epoch} step {p.step}: val total {val['total']:.4f} recon_text "
          f"{val['recon_text']:.4f} ape_root {val['ape_root_m']:.3f} m")
    better = val["total"] < p.best_val
    if better:
        p.best_val = val["total"]
    return val, better


@dataclass
class _Window:
    """Sums over the training steps since the last metrics line."""

    losses: dict = field(default_factory=dict)
    n: int = 0
    wait_s: float = 0.0  # waiting for the loader
    total_s: float = 0.0

    def add(self, values: dict, wait_s: float, total_s: float) -> None:
        for k, v in values.items():
            self.losses[k] = self.losses.get(k, 0.0) + v
        self.n, self.wait_s, self.total_s = self.n + 1, self.wait_s + wait_s, self.total_s + total_s

    def record(self, r: _Run, p: Progress) -> dict:
        return {"split": "train", "epoch": p.epoch, "step": p.step,
                **{k: v / self.n for k, v in self.losses.items()},
                "lr": r.optimizer.param_groups[0]["lr"],
                "data_wait_share": self.wait_s / max(self.total_s, 1e-12),
                "samples_per_s": self.n * r.cfg.batch_size * r.world / max(self.total_s, 1e-12)}


class _CtrlC:
    """Ctrl-C during training, held until the step it lands in is done.

    A KeyboardInterrupt raised mid-step would leave a state no step boundary has: the RNG
    advanced by the step's dropout and noise, perhaps the weights updated before the step
    is counted; last.pt from there does not resume exactly. So the first Ctrl-C only sets
    ``pressed``; the loop stops at the next boundary (``check``) and writes last.pt there.
    The previous handler is back at once: a second Ctrl-C stops mid-step, without writing.
    Signals reach the main thread only; elsewhere, or where SIGINT is ignored, this does
    nothing."""

    def __init__(self, say, world: int, device: torch.device):
        self.say, self.world, self.device, self.pressed, self._old = say, world, device, False, None

    def __enter__(self):
        # (a process started to ignore SIGINT, as nohup and `cmd &` do, keeps ignoring it)
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)

    def _handle(self, signum, frame):
        self.pressed = True
        signal.signal(signal.SIGINT, self._old)
        self.say("Ctrl-C: finishing this step, then writing last.pt (Ctrl-C again stops at "
                 "once, without writing)")

    def check(self) -> None:
        """Raise _Stop where any rank was interrupted (one collective a step when world > 1:
        every rank must stop at the same step, or the checkpoint's gather waits forever)."""
        pressed = self.pressed
        if self.world > 1:
            flag = torch.tensor([float(pressed)], device=self.device)
            dist.all_reduce(flag, op=dist.ReduceOp.MAX)
            pressed = bool(flag.item())
        if pressed:
            raise _Stop


class _Stop(Exception):
    """Ctrl-C, taken at a step boundary (see _CtrlC)."""


def _train_epoch(r: _Run, p: Progress, bar, window: _Window) -> _Window:
    """The rest of epoch ``p.epoch`` from batch ``p.batch_in_epoch``, or up to max_steps.
    Returns the metrics window (a new one after each line written)."""
    cfg = r.cfg
    r.sampler.set_epoch(p.epoch, start_batch=p.batch_in_epoch)  # resumes mid-epoch
    t_prev = time.perf_counter()
    for batch in r.loader:
        t_got = time.perf_counter()
        batch = to_device(batch, r.device)
        losses = train_step(r.net, batch, r.optimizer, contact_loss=r.contact_loss, device=r.device)
        p.step += 1
        p.batch_in_epoch += 1
        values = dict(zip(losses, torch.stack(list(losses.values())).float().tolist()))
        now = time.perf_counter()
        window.add(values, wait_s=t_got - t_prev, total_s=now - t_prev)
        t_prev = now
        bar.update(1)
        bar.set_postfix(loss=f"{values['total']:.4f}", epoch=p.epoch)
        if window.n == cfg.log_every or p.step == cfg.max_steps:
            r.metrics.write(window.record(r, p))
            window = _Window()
        if cfg.max_steps is not None and p.step >= cfg.max_steps:
            break
        r.ctrl_c.check()
    return window


def _loop(r: _Run, p: Progress) -> tuple[dict, bool]:
    """Train until ``epochs`` or ``max_steps``; validate and write last.pt after each epoch
    (and where max_steps stops it), last.pt on Ctrl-C. -> (last validation, interrupted)."""
    from tqdm.auto import tqdm

    cfg = r.cfg
    steps_per_epoch = r.sampler.batches_per_epoch()
    total_steps = cfg.epochs * steps_per_epoch
    bar = tqdm(total=total_steps if cfg.max_steps is None else min(cfg.max_steps, total_steps),
               initial=p.step, desc="train", unit="step", dynamic_ncols=True,
               disable=True if (cfg.quiet or r.rank != 0) else None)
    window, val, interrupted, saved_step = _Window(), {}, False, None
    r.net.train()
    try:
        with r.ctrl_c:
            if p.step == 0:  # where the curves start
                val, better = _validate_and_log(r, p)
                if better:
                    _save(r, p, cfg.best_path, val)
            while p.epoch < cfg.epochs and (cfg.max_steps is None or p.step < cfg.max_steps):
                r.ctrl_c.check()
                window = _train_epoch(r, p, bar, window)
                if p.batch_in_epoch >= steps_per_epoch:  # the epoch is complete
                    p.epoch, p.batch_in_epoch = p.epoch + 1, 0
                val, best = _validate_and_log(r, p)
                _save(r, p, cfg.last_path, val)
                saved_step = p.step
                if best and r.rank == 0:  # the same checkpoint: best.pt is last.pt's bytes
                    copy_checkpoint(cfg.last_path, cfg.best_path)
    except _Stop:  # at a step boundary: last.pt resumes exactly
        interrupted = True
        if saved_step == p.step:  # pressed during validation: the epoch's last.pt is this state
            r.say(f"interrupted at epoch {p.epoch}, step {p.step}: {cfg.last_path} is written")
        else:
            r.say(f"interrupted at epoch {p.epoch}, step {p.step}: writing {cfg.last_path}")
            _save(r, p, cfg.last_path, val, interrupted=True)
    except KeyboardInterrupt:  # the second Ctrl-C, mid-step: nothing exact to write
        interrupted = True
        r.say(f"stopped mid-step at step {p.step}; {cfg.last_path} is left as the last epoch "
              f"wrote it")
    finally:
        bar.close()
        r.metrics.close()
    return val, interrupted


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------
def run(cfg: TrainConfig, shards, manifest=None) -> dict:
    """Train TEMOS (+ contact head when ``cfg.contact_weight > 0``) and write checkpoints.

    ``shards``: a shard folder or any Mapping id -> record (see contactprep.data);
    ``manifest``: splits for records without ``attrs['split']`` (default: the bundled one);
    refused (ValueError) when every record carries its own, as label's shards do.
    Returns a summary dict: steps, epochs_done, best_val, last_val, interrupted, out_dir /
    last / best paths, n_train, n_val, config, ``model`` (the trained Temos, train mode) and
    ``bce_baseline`` (data.channel_mean_bce of the val split; NaN without a contact head) and
    ``contact_head`` (:func:`contact_head_verdict` of the last validation; "" without a contact
    head or val data)."""
    if manifest is not None:
        refuse_unused_manifest(shards)
    rank, world, device = setup_distributed(resolve_device(str(cfg.device)))
    main, show = rank == 0, rank == 0 and not cfg.quiet
    resumed = _open_run_folder(cfg, main)
    say = _reporter(cfg.out_dir, enabled=main, quiet=cfg.quiet)
    seed_everything(cfg.seed)

    data = _load_data(shards, manifest, resumed, say, progress=show)
    text = _text_encoder(cfg, data, device, say, progress=show)
    old_loss = resumed.config.get("contact_loss") if resumed is not None else None
    contact_loss = resolve_contact_loss(cfg.contact_loss, cfg.contact_weight,
                                        data.motions.splits["train"], old_loss)
    model, optimizer, model_record = _build_model(cfg, data, text, contact_loss, device)
    if resumed is not None:
        _check_resumable(resumed, model_record, cfg.loop_record(world), cfg.last_path)
    progress = _restore(resumed, model, optimizer, rank, world, cfg.seed)
    if resumed is not None:
        say(f"resumed {cfg.last_path} at epoch {progress.epoch}, batch "
            f"{progress.batch_in_epoch}, step {progress.step}")
    net = model if world == 1 else torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None)
    say(_describe_model(model, contact_loss, device, world))
    bce_baseline, text_bar = _bce_bars(data.motions.splits["val"], contact_loss, say)
    sampler, loader, val_loader = _loaders(cfg, data, text, rank, world, device)
    metrics = _open_metrics(cfg, None if resumed is None else progress.step, main, say)

    r = _Run(cfg, rank, world, device, say, model, net, optimizer, contact_loss, model_record,
             data, sampler, loader, val_loader, metrics, _CtrlC(say, world, device))
    val, interrupted = _loop(r, progress)
    # A resumed run with no epoch left to train validates nothing: its last.pt's validation.
    last_val = val or (resumed.val if resumed is not None else {})
    verdict = contact_head_verdict(last_val, bce_baseline, text_bar)
    if verdict:
        say(verdict)
    if world > 1 and dist.is_initialized():
        dist.barrier()
    return {"steps": progress.step, "epochs_done": progress.epoch, "best_val": progress.best_val,
            "last_val": val, "interrupted": interrupted, "out_dir": str(cfg.out_dir),
            "last": str(cfg.last_path),
            "best": str(cfg.best_path) if cfg.best_path.exists() else None,
            "n_train": len(data.train_set), "n_val": len(data.val_set), "config": model_record,
            "model": model, "bce_baseline": bce_baseline, "contact_head": verdict}


def train(shards, out_dir, *, manifest=None, **settings) -> dict:
    """:func:`run` with the settings as keyword arguments: ``train(shards, out_dir,
    epochs=..., batch_size=..., ...)``, any field of :class:`TrainConfig` (defaults there)."""
    return run(TrainConfig(out_dir=out_dir, **settings), shards, manifest=manifest)


__all__ = ["TrainConfig", "Progress", "run", "train", "train_step", "validate", "load_checkpoint",
           "contact_head_verdict",
           "ape_root_m", "resolve_device", "resolve_contact_loss", "describe_contact_loss",
           "rng_state", "set_rng_state", "seed_everything", "atomic_torch_save", "CHECKPOINT_FORMAT"]
