"""``contactprep train``: a thin wrapper over :func:`contactprep.train.run`.

Multi-GPU / multi-process: ``torchrun --nproc-per-node N -m contactprep train ...``
(``--batch-size`` is per process).
"""
from __future__ import annotations

import math
import os

import click

from contactprep.cli._options import cannot_write, device_option
from contactprep.io import InputError
from contactprep.model.contact_loss import (CONTACT_LOSS_PRESETS, DEFAULT_CONTACT_LOSS,
                                            contact_loss_from_spec)
from contactprep.model.text import DEFAULT_TEXT_ENCODER


def _open_source(path):
    """The records to train on (a separate function so tests can hand in-memory records)."""
    from contactprep.io.shards import open_shards

    return open_shards(path)


def _check_contact_loss(ctx, param, value):
    """Refuse a wrong --contact-loss before any data is read."""
    try:
        contact_loss_from_spec(value)
    except ValueError as err:
        raise click.BadParameter(str(err)) from None
    return value


@click.command("train", context_settings={"show_default": True})
@click.option("--shards", "shards_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="Shard folder written by `contactprep label`.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Run folder: best.pt, last.pt, metrics.jsonl, train.log.")
@click.option("--epochs", default=1000, type=click.IntRange(min=1), help="Epochs (TEMOS's trainer config: max_epochs 1001).")
@click.option("--max-steps", default=None, type=click.IntRange(min=1),
              help="Stop after this many optimiser steps in total (default: no limit).")
@click.option("--batch-size", default=32, type=click.IntRange(min=1), help="Batch size per process.")
@click.option("--lr", default=1e-4, type=float, help="AdamW learning rate.")
@click.option("--contact-loss", default=DEFAULT_CONTACT_LOSS, callback=_check_contact_loss,
              metavar="[" + "|".join(sorted(CONTACT_LOSS_PRESETS)) + "][:FIELD=VALUE,...]",
              help="The contact loss. normalised: BCE + contact-weighted squared foot speed in "
                   "units of the training set's RMS foot speed (unit-free weights, calibrated "
                   "on synthetic data: README); report: the report's literal 1e-6 x (BCE + "
                   "c|v|, v in mm per frame), which leaves the motion as plain TEMOS learns "
                   "it; humor: HuMoR's 0.01 x BCE + 0.01 x c|v|^2 (v in m/s). FIELD=VALUE "
                   "changes one of the preset's fields, e.g. normalised:velocity_weight=0.02,"
                   "trajectory_gradient=0 (the velocity term then moves feet, not the body).")
@click.option("--contact-weight", default=1.0, type=click.FloatRange(min=0),
              help="Multiplies both weights of --contact-loss; 0 trains plain TEMOS (64 "
                   "outputs, no contact head).")
@click.option("--seed", default=0, type=int, help="Seed: same seed + data on CPU -> same curve.")
@device_option("auto", " (bf16 autocast), else cpu")
@click.option("--text-encoder", default=DEFAULT_TEXT_ENCODER,
              help="Hugging Face encoder (hub id or local folder), frozen. The default is the "
                   "offline package; the report used distilbert-base-uncased.")
@click.option("--cache-dir", default=None, type=click.Path(file_okay=False),
              help="Keep encoded descriptions on disk here (keyed by encoder and text hash).")
@click.option("--manifest", default=None, type=click.Path(exists=True, dir_okay=False),
              help="Splits for records without attrs['split'] (default: the bundled table). "
                   "Shards from `contactprep label` carry their own: there it is refused.")
@click.option("--resume", is_flag=True,
              help="Continue RUN/last.pt exactly where it stopped (same model, --lr, --seed and "
                   "--batch-size; --epochs / --max-steps may change).")
@click.option("--num-workers", default=0, type=click.IntRange(min=0),
              help="DataLoader workers (features are in memory: 0 is usually fastest).")
@click.option("--latent-dim", default=256, type=click.IntRange(min=2), help="Model width.")
@click.option("--ff-size", default=1024, type=click.IntRange(min=1), help="Feed-forward width.")
@click.option("--num-layers", default=6, type=click.IntRange(min=1), help="Layers per transformer.")
@click.option("--num-heads", default=4, type=click.IntRange(min=1), help="Attention heads.")
@click.option("--dropout", default=0.1, type=click.FloatRange(0, 1, max_open=True), help="Dropout.")
@click.option("--log-every", default=10, type=click.IntRange(min=1), help="Steps per metrics line.")
@click.option("--reference", is_flag=True,
              help="TEMOS-way implementation (stock layers, random batches): slower, for comparison.")
@click.option("--quiet", is_flag=True, help="No progress bar or log lines on the terminal.")
def command(shards_dir, out_dir, epochs, max_steps, batch_size, lr, contact_loss, contact_weight,
            seed, device, text_encoder, cache_dir, manifest, resume,
            num_workers, latent_dim, ff_size, num_layers, num_heads, dropout, log_every,
            reference, quiet):
    """Train TEMOS with the foot-contact loss on labelled shards.

    Validates every epoch (every loss term, APE of the root joint in metres), keeps
    best.pt and last.pt (written atomically; Ctrl-C finishes its step and writes last.pt;
    twice stops at once) and logs metrics.jsonl. --resume continues weights, optimiser,
    RNG and data position exactly. It ends by saying where the contact head's val BCE sits
    against two bars: each channel's mean, and each description's own means (the best
    constant per motion); below both, its contacts follow the frames.
    """
    from contactprep.manifest import load_manifest
    from contactprep.model.text import TextEncoderError
    from contactprep.train import TrainConfig, run

    if latent_dim % num_heads:
        raise click.BadParameter(f"--latent-dim {latent_dim} is not divisible by --num-heads {num_heads}")
    try:
        cfg = TrainConfig(
            out_dir=out_dir, epochs=epochs, max_steps=max_steps, batch_size=batch_size, lr=lr,
            contact_loss=contact_loss, contact_weight=contact_weight, seed=seed, device=device,
            text_encoder=text_encoder, cache_dir=cache_dir, reference=reference, resume=resume,
            num_workers=num_workers, log_every=log_every, quiet=quiet,
            model_config={"latent_dim": latent_dim, "ff_size": ff_size, "num_layers": num_layers,
                          "num_heads": num_heads, "dropout": dropout})
        source = _open_source(shards_dir)
        summary = run(cfg, source, manifest=load_manifest(manifest) if manifest else None)
    except (InputError, TextEncoderError, ValueError) as err:
        raise click.ClickException(str(err)) from err
    except OSError as err:
        raise cannot_write(err, out_dir) from None
    if int(os.environ.get("RANK", "0")) != 0:  # torchrun: one report, from rank 0
        return
    best = summary["best_val"]
    best = f"best val total {best:.5g}; " if math.isfinite(best) else ""
    click.echo(f"{summary['steps']} steps, {summary['epochs_done']} epochs done; {best}"
               f"checkpoints in {out_dir}")
    if quiet and summary["contact_head"]:  # otherwise the log lines have shown it
        click.echo(summary["contact_head"])
    if summary["interrupted"]:
        click.echo(f"interrupted: resume with  contactprep train --shards {shards_dir} "
                   f"--out {out_dir} --resume")
        click.get_current_context().exit(130)
