"""The training loop: TEMOS + foot-contact loss on labelled shards.

Read top to bottom: :func:`train` sets up (distributed, seeds, data, text cache, model,
optimiser, resume), then loops epochs of :func:`train_step`, validates each epoch
(:func:`validate`: every loss term and APE of the root joint in metres) and writes
``best.pt`` / ``last.pt`` atomically, plus ``metrics.jsonl`` (and TensorBoard events when
the ``tensorboard`` package is installed).

Checkpoints are plain dicts that ``torch.load(path, weights_only=True)`` reads:
``model`` (state dict), ``config`` (model sizes, ``n_contacts``, ``text_encoder``,
``text_hidden``, ``contact_weight`` (the scale), ``contact_loss`` (the ContactLoss as a dict:
preset name, weights, power, unit, reference speed; None for plain TEMOS)),
``feature_mean`` / ``feature_std`` (64,), ``feature_layout``, ``train_config``,
``optimizer``, ``rng`` (torch / cuda / numpy /
python states, per rank in ``rng_ranks``), ``epoch`` + ``batch_in_epoch`` (the sampler
position to resume from), ``step``, ``best_val``, ``val`` (last validation), ``data``
(counts), ``interrupted``. ``resume=True`` restores all of it, so N steps straight and
N/2 + resume + N/2 give identical weights (single process; tests check it).

Multi-GPU / multi-process: ``torchrun --nproc-per-node N -m contactprep train ...``;
DistributedDataParallel (NCCL on CUDA, gloo on CPU), the batch sampler splits each global
batch of ``batch_size * N`` samples across ranks (``batch_size`` is per process).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import random
import sys
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from contactprep import __version__
from contactprep.data import (BucketBatchSampler, Collate, MotionDataset, channel_mean_bce,
                              feature_stats, load_motions, to_device)
from contactprep.features import FEATURE_LAYOUT, features_to_joints
from contactprep.io import InputError, atomic_output
from contactprep.model.contact_loss import (DEFAULT_CONTACT_LOSS, ContactLoss, contact_loss_preset,
                                            reference_foot_speed)
from contactprep.model.temos import (CONTACT_TERMS, LOSS_TERMS, TemosConfig,
                                     build_model, temos_losses)
from contactprep.model.text import DEFAULT_TEXT_ENCODER, FrozenTextEncoder, TextEncoderError
from contactprep.skeletons import MM_PER_METRE

log = logging.getLogger("contactprep.train")

CHECKPOINT_FORMAT = "contactprep-temos-v1"
# Model settings a resumed run must share with its checkpoint.
_RESUME_MUST_MATCH = ("nfeats", "n_contacts", "latent_dim", "ff_size", "num_layers", "num_heads",
                      "dropout", "activation", "text_hidden", "text_encoder", "contact_weight",
                      "contact_loss", "reference")
# Loop settings likewise: the optimizer state carries the old lr, and the epoch in progress is
# replayed batch by batch from a sampler built with the seed and batch size (and world size).
_RESUME_LOOP_MUST_MATCH = ("lr", "seed", "batch_size")


# --------------------------------------------------------------------------------------
# Small helpers: devices, distributed, RNG, atomic files
# --------------------------------------------------------------------------------------
def resolve_device(device: str) -> torch.device:
    """'auto' -> cuda when available else cpu; 'cpu' / 'cuda' / 'cuda:N' as given."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda asked for, but no CUDA device is available")
    return dev


def _setup_distributed(device: torch.device):
    """(rank, world_size, device) from torchrun's environment; single process otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, device
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", os.environ["RANK"]))
    if device.type == "cuda":
        device = torch.device("cuda", local)
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return rank, world, device


def rng_state() -> dict:
    """Every RNG the loop touches, as weights_only-loadable values."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]),
                  int(np_state[3]), float(np_state[4])],
        "python": [py_state[0], list(py_state[1]), py_state[2]],
    }


def set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    n = state["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    p = state["python"]
    random.setstate((p[0], tuple(p[1]), p[2]))


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def atomic_torch_save(obj, path: Path) -> None:
    """torch.save to a temporary name in the same folder, flushed to disk, then renamed."""
    with atomic_output(path, fsync=True) as tmp:
        torch.save(obj, tmp)


def remove_stale_temporaries(out_dir: Path) -> None:
    """Temporary checkpoint files a killed run left behind (never complete: delete them)."""
    for name in ("last.pt", "best.pt"):
        for tmp in Path(out_dir).glob(f".{name}.*.tmp"):
            tmp.unlink(missing_ok=True)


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
            tmp = self.path.with_name(".metrics.jsonl.tmp")
            tmp.write_text("".join(ln + "\n" for ln in lines))
            os.replace(tmp, self.path)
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


# --------------------------------------------------------------------------------------
# One step, one validation
# --------------------------------------------------------------------------------------
def _autocast(device: torch.device, bf16: bool | None = None):
    """bf16 autocast: by default on CUDA, nothing on CPU; ``bf16=True`` asks for it on the
    CPU too (the CUDA path's arithmetic, tested there: tests/test_accel.py)."""
    if device.type == "cuda" if bf16 is None else bf16:
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return nullcontext()


def train_step(model, batch, optimizer, *, contact_loss, device, bf16=None) -> dict:
    """Forward, every loss term, backward, AdamW step. ``batch`` already on ``device``;
    ``bf16``: see ``_autocast``. Returns the loss terms as a dict of 0-d tensors (detached)."""
    core = model.module if hasattr(model, "module") else model
    with _autocast(device, bf16):
        out = model(batch)
        losses = temos_losses(out, batch, contact_loss=contact_loss,
                              feature_mean=core.feature_mean, feature_std=core.feature_std)
    optimizer.zero_grad(set_to_none=True)
    losses["total"].backward()
    optimizer.step()
    return {k: v.detach() for k, v in losses.items()}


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
        with _autocast(device):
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
# Checkpoints
# --------------------------------------------------------------------------------------
def load_checkpoint(path, device="cpu", *, text_encoder=None, cache_dir=None, reference=False):
    """Load a checkpoint for generation/evaluation -> (model in eval mode on ``device`` with
    its text encoder attached, checkpoint dict). ``text_encoder`` overrides where the
    encoder is loaded from (e.g. a local copy of the checkpoint's). InputError naming both
    sides when the feature layout or the text encoder does not match this toolkit's."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise InputError(path, f"not a checkpoint written by contactprep train "
                               f"({_refusal(err)})") from err
    if not isinstance(ckpt, dict) or "model" not in ckpt or "config" not in ckpt:
        raise InputError(path, "not a contactprep checkpoint (no 'model'/'config' entries)")
    layout = ckpt.get("feature_layout")
    if layout != FEATURE_LAYOUT:
        raise InputError(path, f"feature layout {layout!r} of the checkpoint does not match "
                               f"this contactprep's {FEATURE_LAYOUT!r}")
    cfg = dict(ckpt["config"], reference=reference)
    trained_with = cfg.get("text_encoder")
    name = text_encoder or trained_with
    if text_encoder and text_encoder != trained_with and not Path(text_encoder).expanduser().is_dir():
        raise InputError(path, f"checkpoint was trained with text encoder {trained_with!r}, "
                               f"not {text_encoder!r}")
    device = resolve_device(str(device))
    try:
        text = FrozenTextEncoder(name, device=device, cache_dir=cache_dir)
    except TextEncoderError as err:
        raise InputError(path, f"needs text encoder {trained_with!r}: {err}") from err
    if text.hidden_size != cfg.get("text_hidden"):
        raise InputError(path, f"text encoder {name!r} has hidden size {text.hidden_size}, the "
                               f"checkpoint's {trained_with!r} had {cfg.get('text_hidden')}")
    model = build_model(cfg)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as err:
        raise InputError(path, f"weights do not fit the model its config describes ({err})") from err
    model.attach_text_model(text)
    model.to(device).eval()
    return model, ckpt


def _refusal(err: Exception) -> str:
    # Not torch's own text: it suggests weights_only=False, i.e. running the file's code.
    return (f"torch.load(weights_only=True) refused it: {type(err).__name__}; files that "
            "need unpickling are never loaded")


def _read_resume_checkpoint(path: Path) -> dict:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise InputError(path, f"cannot resume from this checkpoint ({_refusal(err)})") from err


# --------------------------------------------------------------------------------------
# The contact loss of a run
# --------------------------------------------------------------------------------------
def resolve_contact_loss(contact_loss, scale, train_items, resumed=None) -> ContactLoss | None:
    """The run's ContactLoss: a preset name or a ContactLoss, its weights multiplied by
    ``scale`` (``--contact-weight``); None (plain TEMOS, no contact head) when that leaves no
    weight. A loss in the "reference" unit gets its reference speed from ``train_items``
    (contact_loss.reference_foot_speed), or, when resuming, from the checkpoint's loss
    (``resumed``, its config dict) so the run goes on with the same number."""
    if scale < 0:
        raise ValueError(f"contact_weight must be >= 0, got {scale!r}")
    if isinstance(contact_loss, str):
        loss = contact_loss_preset(contact_loss, scale=scale)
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
    return (f"contact loss {loss.name!r}: {loss.bce_weight:g} x BCE + {loss.velocity_weight:g} x "
            f"sum_j p_j ({unit})^{loss.power}")


# --------------------------------------------------------------------------------------
# The loop
# --------------------------------------------------------------------------------------
def train(shards, out_dir, *, epochs=1000, max_steps=None, batch_size=32, lr=1e-4,
          contact_loss=DEFAULT_CONTACT_LOSS, contact_weight=1.0, seed=0, device="auto",
          text_encoder=DEFAULT_TEXT_ENCODER,
          resume=False, num_workers=0, quiet=False, cache_dir=None, manifest=None,
          model_config=None, reference=False, log_every=10) -> dict:
    """Train TEMOS (+ contact head when ``contact_weight > 0``) and write checkpoints.

    ``contact_loss``: a preset name of contact_loss.CONTACT_LOSS_PRESETS or a ContactLoss;
    ``contact_weight`` multiplies its weights (0: plain TEMOS, 64 outputs, no contact head).

    ``shards``: a shard folder or any Mapping id -> record (see contactprep.data).
    ``text_encoder``: hub id, local folder, or a loaded model.text.FrozenTextEncoder.
    ``out_dir``: run folder (best.pt, last.pt, metrics.jsonl, train.log). An existing
    last.pt needs ``resume=True`` (continue it) or another folder. ``epochs`` / ``max_steps``:
    stop at whichever comes first (both counted from the run's start, across resumes).
    ``model_config``: overrides of TemosConfig fields (latent_dim, ff_size, num_layers,
    num_heads, dropout). ``reference``: the TEMOS-way implementation
    (stock layers, random batches, per-step text encoding; slower, for the benchmark).
    Returns a summary dict: steps, epochs_done, best_val, last_val, interrupted, out_dir /
    last / best paths, n_train, n_val, config, ``model`` (the trained Temos, train mode) and
    ``bce_baseline`` (data.channel_mean_bce of the val split; NaN without a contact head).
    """
    out_dir = Path(out_dir)
    device = resolve_device(str(device))
    rank, world, device = _setup_distributed(device)
    main = rank == 0
    if main:
        out_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(out_dir)
    last_path, best_path = out_dir / "last.pt", out_dir / "best.pt"
    if last_path.exists() and not resume:
        raise InputError(last_path, "this run folder already has a checkpoint: pass --resume to "
                                    "continue it, or choose another --out")
    ckpt = _read_resume_checkpoint(last_path) if (resume and last_path.exists()) else None

    def say(msg):
        if main:
            with open(out_dir / "train.log", "a") as fh:
                fh.write(msg + "\n")
            if not quiet:
                print(msg, file=sys.stderr, flush=True)

    if resume and ckpt is None:
        # Allowed (a job killed before its first checkpoint reruns with the same command), but
        # said on the terminal even with --quiet: a mistyped --out must not pass unnoticed.
        print(f"--resume: no checkpoint at {last_path}: starting a new run", file=sys.stderr,
              flush=True)

    seed_everything(seed)

    # ---- data: features once per motion, mean/std of the training split ----------------
    data = load_motions(shards, manifest=manifest, progress=main and not quiet)
    say(data.summary())
    train_items, val_items = data.splits["train"], data.splits["val"]
    if not train_items:
        raise InputError(shards if not hasattr(shards, "keys") else "<records>",
                         "no labelled training motions (split 'train', 10..500 frames)")
    if ckpt is not None:  # the run's normalisation, not a recomputed one
        mean, std = ckpt["feature_mean"], ckpt["feature_std"]
    else:
        mean, std = feature_stats(train_items)
    train_set, val_set = MotionDataset(train_items, mean, std), MotionDataset(val_items, mean, std)

    # ---- frozen text encoder: every description encoded once ----------------------------
    if isinstance(text_encoder, FrozenTextEncoder):  # an already loaded one (notebooks, tests)
        text = text_encoder.to(device)
    else:
        text = FrozenTextEncoder(text_encoder, device=device, cache_dir=cache_dir)
    n_new = text.precompute(train_set.all_texts() + val_set.all_texts(), progress=main and not quiet)
    say(f"text encoder {text.name!r}: {len(text)} descriptions cached ({n_new} encoded now)")
    if not reference:
        text.release()  # the cache is complete; the language model is not needed any more

    # ---- model + optimiser ---------------------------------------------------------------
    contact_loss = resolve_contact_loss(contact_loss, contact_weight, train_items,
                                        (ckpt or {}).get("config", {}).get("contact_loss"))
    n_contacts = 4 if contact_loss is not None else 0
    cfg = TemosConfig(**(model_config or {}), n_contacts=n_contacts, text_hidden=text.hidden_size,
                      text_encoder=text.name, reference=reference)
    config = dict(cfg.to_dict(), contact_weight=float(contact_weight),
                  contact_loss=contact_loss.to_dict() if contact_loss is not None else None)
    model = build_model(cfg)  # same init on every rank (seeded above); DDP also broadcasts
    model.set_normalisation(mean, std)
    model.attach_text_model(text)
    model.to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr)
    train_config = {"epochs": epochs, "max_steps": max_steps, "batch_size": batch_size, "lr": lr,
                    "seed": seed, "world_size": world, "num_workers": num_workers}
    epoch, batch_in_epoch, step, best_val = 0, 0, 0, math.inf
    if ckpt is not None:
        diffs = [f"{k}: {ckpt['config'].get(k)!r} -> {config.get(k)!r}" for k in _RESUME_MUST_MATCH
                 if ckpt["config"].get(k) != config.get(k)]
        old_loop = ckpt.get("train_config") or {}
        diffs += [f"{k}: {old_loop[k]!r} -> {train_config[k]!r}" for k in _RESUME_LOOP_MUST_MATCH
                  if k in old_loop and old_loop[k] != train_config[k]]
        if ckpt["batch_in_epoch"] and old_loop.get("world_size", world) != world:
            diffs.append(f"world_size: {old_loop['world_size']} -> {world} in the middle of "
                         f"epoch {ckpt['epoch']} (change it only at an epoch boundary)")
        if "contact_loss" not in ckpt["config"]:
            diffs.append("the checkpoint predates --contact-loss (its loss was contact_weight x "
                         "(BCE + p|v|)); evaluate and generate still read it")
        if diffs:
            raise InputError(last_path, "cannot resume with different settings: " + "; ".join(diffs))
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        epoch, batch_in_epoch, step = ckpt["epoch"], ckpt["batch_in_epoch"], ckpt["step"]
        best_val = ckpt["best_val"]
        ranks = ckpt.get("rng_ranks") or []
        set_rng_state(ranks[rank] if len(ranks) == world else ckpt["rng"])
        if len(ranks) != world and rank:
            torch.manual_seed(seed + 1000 * rank + step)
        say(f"resumed {last_path} at epoch {epoch}, batch {batch_in_epoch}, step {step}")
    else:
        torch.manual_seed(seed + 1000 * rank)  # dropout streams differ across ranks
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    n_params = sum(p.numel() for p in model.parameters())
    say(f"model: {n_params / 1e6:.2f} M parameters, {cfg.num_layers} layers, latent {cfg.latent_dim}, "
        f"{'reference (TEMOS-way)' if reference else 'fast'} mode, contact head "
        f"{'on, ' + describe_contact_loss(contact_loss) if n_contacts else 'off (plain TEMOS)'}, "
        f"device {device}"
        f"{', %d processes' % world if world > 1 else ''}")
    bce_baseline = channel_mean_bce(val_items) if n_contacts else math.nan
    if n_contacts and val_items:
        say(f"val contact BCE of predicting each channel's mean (the bar for bce_*): "
            f"{bce_baseline:.4f}")

    # ---- loaders ---------------------------------------------------------------------
    sampler = BucketBatchSampler(train_set.lengths, batch_size, seed=seed, bucketed=not reference,
                                 num_replicas=world, rank=rank)
    collate = Collate(None if reference else text)
    loader_gen = torch.Generator().manual_seed(seed)  # keeps DataLoader off the global RNG
    loader = torch.utils.data.DataLoader(train_set, batch_sampler=sampler, collate_fn=collate,
                                         num_workers=num_workers, generator=loader_gen,
                                         pin_memory=device.type == "cuda")
    val_sampler = BucketBatchSampler(val_set.lengths, batch_size, seed=seed, shuffle=False,
                                     random_text=False, num_replicas=world, rank=rank,
                                     pad_replicas=False)
    val_loader = torch.utils.data.DataLoader(val_set, batch_sampler=val_sampler, collate_fn=collate,
                                             num_workers=0, generator=torch.Generator())
    steps_per_epoch = sampler.batches_per_epoch()
    total_steps = epochs * steps_per_epoch if max_steps is None else min(max_steps, epochs * steps_per_epoch)

    metrics = MetricsLog(out_dir, keep_until_step=step if ckpt is not None else None, enabled=main)
    say(f"metrics: {metrics.path}" + (f" and TensorBoard {out_dir / 'tensorboard'}" if metrics.tb
                                       else f" (TensorBoard: {metrics.tb_problem})"))
    data_counts = {"train": len(train_set), "val": len(val_set), "skipped": dict(data.skipped)}

    def checkpoint(path, val, interrupted=False):
        rngs = [rng_state()]
        if world > 1:
            rngs = [None] * world
            dist.all_gather_object(rngs, rng_state())
        if not main:
            return
        atomic_torch_save({
            "format": CHECKPOINT_FORMAT, "contactprep_version": __version__,
            "model": model.state_dict(), "config": config, "train_config": train_config,
            "feature_mean": model.feature_mean.detach().cpu().clone(),
            "feature_std": model.feature_std.detach().cpu().clone(),
            "feature_layout": FEATURE_LAYOUT, "optimizer": optimizer.state_dict(),
            "rng": rngs[0], "rng_ranks": rngs, "epoch": epoch, "batch_in_epoch": batch_in_epoch,
            "step": step, "best_val": best_val, "val": val or {}, "data": data_counts,
            "interrupted": interrupted,
        }, path)

    def run_validation():
        nonlocal best_val
        if not len(val_set):
            return {}
        val = validate(net, val_loader, contact_loss=contact_loss, device=device, seed=seed,
                       world=world)
        metrics.write({"split": "val", "epoch": epoch, "step": step, **val})
        say(f"epoch {epoch} step {step}: val total {val['total']:.4f} recon_text "
            f"{val['recon_text']:.4f} ape_root {val['ape_root_m']:.3f} m")
        if val["total"] < best_val:
            best_val = val["total"]
            checkpoint(best_path, val)
        return val

    from tqdm.auto import tqdm

    bar = tqdm(total=total_steps, initial=step, desc="train", unit="step", dynamic_ncols=True,
               disable=True if (quiet or not main) else None)
    window, window_n, t_wait, t_total = {}, 0, 0.0, 0.0
    val, interrupted = {}, False
    net.train()
    try:
        if step == 0:  # where the curves start
            val = run_validation()
        while epoch < epochs and (max_steps is None or step < max_steps):
            sampler.set_epoch(epoch, start_batch=batch_in_epoch)  # resumes mid-epoch exactly
            t_prev = time.perf_counter()
            for batch in loader:
                t_got = time.perf_counter()
                batch = to_device(batch, device)
                losses = train_step(net, batch, optimizer, contact_loss=contact_loss, device=device)
                step += 1
                batch_in_epoch += 1
                values = dict(zip(losses, torch.stack(list(losses.values())).float().tolist()))
                now = time.perf_counter()
                t_wait, t_total = t_wait + (t_got - t_prev), t_total + (now - t_prev)
                t_prev = now
                for k, v in values.items():
                    window[k] = window.get(k, 0.0) + v
                window_n += 1
                bar.update(1)
                bar.set_postfix(loss=f"{values['total']:.4f}", epoch=epoch)
                if window_n == log_every or step == max_steps:
                    metrics.write({"split": "train", "epoch": epoch, "step": step,
                                   **{k: v / window_n for k, v in window.items()},
                                   "lr": optimizer.param_groups[0]["lr"],
                                   "data_wait_share": t_wait / max(t_total, 1e-12),
                                   "samples_per_s": window_n * batch_size * world / max(t_total, 1e-12)})
                    window, window_n, t_wait, t_total = {}, 0, 0.0, 0.0
                if max_steps is not None and step >= max_steps:
                    break
            if batch_in_epoch >= steps_per_epoch:  # the epoch is complete
                epoch, batch_in_epoch = epoch + 1, 0
            val = run_validation()  # each epoch, and where max_steps stops the run
            checkpoint(last_path, val)
    except KeyboardInterrupt:
        interrupted = True
        say(f"interrupted at epoch {epoch}, step {step}: writing {last_path}")
        checkpoint(last_path, val, interrupted=True)
    finally:
        bar.close()
        metrics.close()
    if world > 1 and dist.is_initialized():
        dist.barrier()
    return {"steps": step, "epochs_done": epoch, "best_val": best_val, "last_val": val,
            "interrupted": interrupted, "out_dir": str(out_dir), "last": str(last_path),
            "best": str(best_path) if best_path.exists() else None,
            "n_train": len(train_set), "n_val": len(val_set), "config": config, "model": model,
            "bce_baseline": bce_baseline}


__all__ = ["train", "train_step", "validate", "load_checkpoint", "ape_root_m", "resolve_device",
           "resolve_contact_loss", "describe_contact_loss",
           "rng_state", "set_rng_state", "seed_everything", "atomic_torch_save", "CHECKPOINT_FORMAT"]
