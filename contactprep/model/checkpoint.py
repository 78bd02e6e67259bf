"""Checkpoints: what a training run writes, and the one loader evaluate and generate use.

On disk a checkpoint is a plain dict that ``torch.load(path, weights_only=True)`` reads
(files that would need unpickling are refused, never run). Its keys are the fields of
:class:`Checkpoint`; :data:`CHECKPOINT_FORMAT` names the format and changes only when the
keys do (the loaders then keep reading the older one).

- :func:`save_checkpoint` writes one atomically (a killed run never leaves half a file);
- :func:`read_training_state` reads one back to resume a run;
- :func:`load_checkpoint` gives a ready model for generation and evaluation, after checking
  the feature layout and the text encoder against this toolkit's.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path

import torch

from contactprep import __version__
from contactprep.features import FEATURE_LAYOUT
from contactprep.io import InputError, atomic_output, fsync_dir
from contactprep.model.temos import build_model
from contactprep.model.text import FrozenTextEncoder, TextEncoderError
from contactprep.runtime import resolve_device

CHECKPOINT_FORMAT = "contactprep-temos-v1"


@dataclass(kw_only=True)
class Checkpoint:
    """One checkpoint of a training run; fields in the order they are written.

    ``config``: the model's settings (TemosConfig as a dict, with ``n_contacts``,
    ``text_encoder``, ``text_hidden``) plus ``contact_weight`` (the scale) and
    ``contact_loss`` (the ContactLoss as a dict: preset name, weights, power, unit,
    reference speed; None for plain TEMOS). ``train_config``: the loop's (epochs,
    max_steps, batch_size, lr, seed, world_size, num_workers). ``rng``: rank 0's RNG states
    (runtime.rng_state), ``rng_ranks`` every rank's. ``epoch`` + ``batch_in_epoch``: the
    sampler position to resume from. ``val``: the last validation; ``data``: the counts of
    motions used and skipped."""

    format: str = CHECKPOINT_FORMAT
    contactprep_version: str = __version__
    model: dict
    config: dict
    train_config: dict = field(default_factory=dict)
    feature_mean: torch.Tensor  # (64,)
    feature_std: torch.Tensor  # (64,)
    feature_layout: str = FEATURE_LAYOUT
    optimizer: dict
    rng: dict
    rng_ranks: list = field(default_factory=list)
    epoch: int
    batch_in_epoch: int
    step: int
    best_val: float
    val: dict = field(default_factory=dict)
    data: dict = field(default_factory=dict)
    interrupted: bool = False

    def to_dict(self) -> dict:
        """The on-disk dict (shallow: the tensors and state dicts are not copied)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict, path) -> "Checkpoint":
        """A checkpoint read from ``path``; keys older files lack get their defaults,
        a missing required one is an InputError naming it."""
        required = [f.name for f in fields(cls) if f.default is MISSING
                    and f.default_factory is MISSING]
        missing = [k for k in required if d.get(k) is None]
        if missing:
            raise InputError(path, f"cannot resume from this checkpoint (no {', '.join(missing)})")
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names and v is not None})


def save_checkpoint(ckpt: Checkpoint, path) -> None:
    """Write ``ckpt`` to ``path`` atomically and flushed to disk."""
    atomic_torch_save(ckpt.to_dict(), Path(path))


def atomic_torch_save(obj, path: Path) -> None:
    """torch.save to a temporary name in the same folder, flushed to disk, then renamed."""
    with atomic_output(path, fsync=True) as tmp:
        torch.save(obj, tmp)


def copy_checkpoint(src, dst) -> None:
    """Make ``dst`` the same checkpoint as the finished file ``src``, atomically: a hard link
    where the file system has them (nothing is written again: checkpoints are only ever
    replaced by a rename, never rewritten in place, so ``dst`` keeps these bytes when ``src``
    is next replaced), else a copy flushed to disk. ``train`` writes ``best.pt`` this way
    when the epoch's ``last.pt`` is also the best: on small data sets, where an epoch is a
    step or two, a second ``torch.save`` an epoch cost as much as a third of the run."""
    src, dst = Path(src), Path(dst)
    if dst.exists() and os.path.samefile(src, dst):
        return  # (a rename of a link over its own file would do nothing and leave the link)
    tmp = dst.parent / f".{dst.name}.{os.getpid()}.link.tmp"  # removed by train on restart
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)  # no chmod: it would change src's mode too
        os.replace(tmp, dst)
        fsync_dir(dst.parent)
    except OSError:  # no hard links here (FAT, some network shares): copy the bytes
        tmp.unlink(missing_ok=True)
        with atomic_output(dst, fsync=True) as out:
            shutil.copyfile(src, out)


def _refusal(err: Exception) -> str:
    # Not torch's own text: it suggests weights_only=False, i.e. running the file's code.
    return (f"torch.load(weights_only=True) refused it: {type(err).__name__}; files that "
            "need unpickling are never loaded")


def read_training_state(path) -> Checkpoint:
    """A run's ``last.pt`` read back to resume it (InputError when it cannot be)."""
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise InputError(path, f"cannot resume from this checkpoint ({_refusal(err)})") from err
    if not isinstance(d, dict):
        raise InputError(path, "cannot resume from this checkpoint (not a dict)")
    return Checkpoint.from_dict(d, path)


def check_feature_layout(ckpt, path) -> None:
    """InputError naming both layouts when the checkpoint's features are not ours."""
    layout = ckpt.get("feature_layout")
    if layout != FEATURE_LAYOUT:
        raise InputError(path, f"feature layout {layout!r} of the checkpoint does not match "
                               f"this contactprep's {FEATURE_LAYOUT!r}")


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
    check_feature_layout(ckpt, path)
    cfg = dict(ckpt["config"], reference=reference)
    device = resolve_device(str(device))
    text = _checkpoint_text_encoder(path, cfg, text_encoder, device, cache_dir)
    model = build_model(cfg)
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as err:
        raise InputError(path, f"weights do not fit the model its config describes ({err})") from err
    model.attach_text_model(text)
    model.to(device).eval()
    return model, ckpt


def _checkpoint_text_encoder(path, cfg: dict, override, device, cache_dir) -> FrozenTextEncoder:
    """The frozen encoder a checkpoint was trained with (or ``override``, a local folder or
    the same name), checked to have the hidden size its weights expect."""
    trained_with = cfg.get("text_encoder")
    name = override or trained_with
    if override and override != trained_with and not Path(override).expanduser().is_dir():
        raise InputError(path, f"checkpoint was trained with text encoder {trained_with!r}, "
                               f"not {override!r}")
    try:
        text = FrozenTextEncoder(name, device=device, cache_dir=cache_dir)
    except TextEncoderError as err:
        raise InputError(path, f"needs text encoder {trained_with!r}: {err}") from err
    if text.hidden_size != cfg.get("text_hidden"):
        raise InputError(path, f"text encoder {name!r} has hidden size {text.hidden_size}, the "
                               f"checkpoint's {trained_with!r} had {cfg.get('text_hidden')}")
    return text


__all__ = ["CHECKPOINT_FORMAT", "Checkpoint", "save_checkpoint", "read_training_state",
           "load_checkpoint", "check_feature_layout", "atomic_torch_save", "copy_checkpoint"]
