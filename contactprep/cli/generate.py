"""``contactprep generate``: a thin wrapper over :mod:`contactprep.generate`."""
from __future__ import annotations

from pathlib import Path

import click
from click.core import ParameterSource

from contactprep.cli._options import cannot_write, clean_choice, device_option, pinned_option
from contactprep.io import InputError


def _make_out(out_dir) -> None:
    """Create --out before the model runs: a path inside a file or a read-only folder is a
    message now, not a traceback after the sampling."""
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise cannot_write(err, out_dir) from None


@click.command("generate", context_settings={"show_default": True})
@click.argument("texts", nargs=-1)
@click.option("--checkpoint", required=True, type=click.Path(exists=True, dir_okay=False),
              help="Checkpoint written by `contactprep train`.")
@click.option("--texts", "texts_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="More sentences, one per line.")
@click.option("--samples", default=3, type=click.IntRange(min=1), help="Motions per sentence.")
@click.option("--fact", default=1.0, type=float, help="Scale of the sampling noise.")
@click.option("--frames", default=None, type=click.IntRange(min=2),
              help="Motion length in frames at 12.5 fps.")
@click.option("--seconds", default=None, type=click.FloatRange(min=0, min_open=True),
              help="Motion length in seconds (default 5 s when --frames is not given).")
@click.option("--out", "out_dir", default="generated", type=click.Path(file_okay=False),
              help="Output folder.")
@click.option("--seed", default=0, type=int, help="Seed: same seed and arguments, same motions.")
@click.option("--batch-size", default=32, type=click.IntRange(min=1), help="Motions per model call.")
@device_option("cpu")
@click.option("--no-animation", is_flag=True, help="Write only the .npy files.")
@click.option("--clean-feet", is_flag=True,
              help="Clean the feet where the model predicts contact, bone lengths kept: each "
                   "foot placed as a rigid body within its leg's reach, the pelvis down by at "
                   "most 10 % of a leg, fitted to the least contact-weighted foot speed "
                   "(`contactprep.footfit`; the pinned clean-up where that slides less). "
                   "NAME.joints.npy is the cleaned motion, NAME.raw_joints.npy the motion as "
                   "drawn; each motion's line says how much its feet still slide "
                   "(contact-weighted foot speed, cleaned / raw) and the largest change of a "
                   "bone's median length. About 1 s a 5 s motion alone, 0.1-0.25 s a motion "
                   "for many (solved together).")
@pinned_option("on models that step, the fit leaves about half the pinned clean-up's sliding")
@click.option("--floor", is_flag=True,
              help="With --clean-feet: also each motion's floor, a certified lower bound on the "
                   "sliding (cleaned / raw) that any clean-up keeping the hips' ground path, the "
                   "legs' lengths and the 10 % pelvis-drop cap could leave, this one included; "
                   "and the same for clean-ups that also keep each foot at or below its stance "
                   "height (~0.4 s a 5 s motion). A floor close to the clean-up's figure says "
                   "the motion, not the clean-up, keeps the feet sliding.")
@click.option("--split", type=click.Choice(["gtest", "test", "val"]), default=None,
              help="Instead of TEXTS: one TEMOS-format sample folder for every motion of this "
                   "split of --shards (<id>.npy or <id>_<k>.npy at 100 Hz, as TEMOS's sample.py "
                   "writes them; `contactprep evaluate --motions` or TEMOS's evaluate.py score it).")
@click.option("--shards", type=click.Path(exists=True, file_okay=False), default=None,
              help="With --split: the shard folder (lengths and descriptions of the motions).")
@click.option("--protocol", type=click.Choice(["temos", "contactprep"]), default="temos",
              help="With --split: which description each sample gets (temos: TEMOS's rule; "
                   "contactprep: the first), as `contactprep evaluate --protocol` does.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def command(texts, checkpoint, texts_file, samples, fact, frames, seconds, out_dir, seed,
            batch_size, device, no_animation, clean_feet, pinned, fit, floor, split, shards, protocol,
            quiet):
    """Generate motions for each TEXT: joints (T, 21, 3) MMM mm y up .npy, contact
    probabilities (T, 4) .npy and an animation (MP4 with ffmpeg, GIF otherwise) with the feet
    coloured by predicted contact; index.json lists the files. With --split and --shards:
    a TEMOS-format sample folder of the split instead (the same motions `contactprep
    evaluate` scores with the same --samples, --seed, --fact and --protocol).

    \b
    contactprep generate "A person walks forward" --checkpoint runs/contact/last.pt
    contactprep generate --split gtest --shards shards --samples 10 --checkpoint C --out S
    """
    from contactprep import generate as gen

    clean_feet = clean_choice(clean_feet, pinned, fit)
    if floor and (not clean_feet or split is not None):
        raise click.UsageError("--floor goes with --clean-feet and TEXTS (not --split)")
    given = click.get_current_context().get_parameter_source("protocol")
    if split is None and (shards is not None or given is not ParameterSource.DEFAULT):
        raise click.UsageError("--shards and --protocol choose a split's motions and their "
                               "descriptions: they go with --split")
    if split is not None:
        if texts or texts_file or frames is not None or seconds is not None:
            raise click.UsageError("--split samples the split's own descriptions and lengths: "
                                   "no TEXTS, --texts, --frames or --seconds")
        if shards is None:
            raise click.UsageError("--split needs --shards")
        _make_out(out_dir)
        try:
            info = gen.generate_split_samples(checkpoint, shards, out_dir, split=split,
                                              samples=samples, fact=fact, seed=seed,
                                              batch_size=batch_size, device=device,
                                              protocol=protocol, clean_feet=clean_feet,
                                              progress=not quiet)
        except (InputError, ValueError) as err:
            raise click.ClickException(str(err)) from err
        layout = "<id>.npy" if samples == 1 else f"<id>_<k>.npy, k = 0..{samples - 1}"
        click.echo(f"wrote {len(info['ids'])} {split} motions x {samples} sample(s) to {out_dir} "
                   f"({layout}, 100 Hz; keyids.txt, samples.json)")
        return
    if frames is not None and seconds is not None:
        raise click.UsageError("give --frames or --seconds, not both")
    try:
        sentences = list(texts) + (gen.read_texts(texts_file) if texts_file else [])
        if not sentences:
            raise click.UsageError("give at least one TEXT or --texts FILE")
        _make_out(out_dir)
        index = gen.generate_from_checkpoint(
            checkpoint, sentences, out_dir, samples=samples, frames=frames, seconds=seconds,
            fact=fact, seed=seed, batch_size=batch_size, device=device,
            animation=not no_animation, progress=not quiet, clean_feet=clean_feet, floor=floor)
    except (InputError, ValueError) as err:
        raise click.ClickException(str(err)) from err
    for m in index["motions"]:
        files = ", ".join(m[k] for k in ("joints", "raw_joints", "contacts", "animation") if k in m)
        cleaned = ""
        if "clean_feet" in m:
            c = m["clean_feet"]
            slide = "no contact to clean" if c["slide_ratio"] is None else \
                f"foot sliding {c['slide_ratio']:.2f}x the raw motion's"
            if c.get("floor_ratio") is not None:
                slide += (f", floor {c['floor_ratio']:.2f}x ({c['grounded_floor_ratio']:.2f}x "
                          "keeping the feet down)")
            cleaned = f" (clean-up: {slide}; bones within {c['bone_change']:.1%})"
        click.echo(f"[{m['text_index']}.{m['sample']}] {m['text']!r}: {m['frames']} frames -> {files}{cleaned}")
    click.echo(f"wrote {len(index['motions'])} motions to {out_dir} (index.json)")
