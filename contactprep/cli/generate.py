"""``contactprep generate``: a thin wrapper over :mod:`contactprep.generate`."""
from __future__ import annotations

import click

from contactprep.io import InputError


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
@click.option("--device", default="cpu", type=click.Choice(["cpu", "cuda", "auto"]),
              help="auto = cuda when available.")
@click.option("--no-animation", is_flag=True, help="Write only the .npy files.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def command(texts, checkpoint, texts_file, samples, fact, frames, seconds, out_dir, seed,
            batch_size, device, no_animation, quiet):
    """Generate motions for each TEXT: joints (T, 21, 3) MMM mm y up .npy, contact
    probabilities (T, 4) .npy and an animation (MP4 with ffmpeg, GIF otherwise) with the feet
    coloured by predicted contact; index.json lists the files."""
    from contactprep import generate as gen

    if frames is not None and seconds is not None:
        raise click.UsageError("give --frames or --seconds, not both")
    try:
        sentences = list(texts) + (gen.read_texts(texts_file) if texts_file else [])
        if not sentences:
            raise click.UsageError("give at least one TEXT or --texts FILE")
        index = gen.generate_from_checkpoint(
            checkpoint, sentences, out_dir, samples=samples, frames=frames, seconds=seconds,
            fact=fact, seed=seed, batch_size=batch_size, device=device,
            animation=not no_animation, progress=not quiet)
    except (InputError, ValueError) as err:
        raise click.ClickException(str(err)) from err
    for m in index["motions"]:
        files = ", ".join(m[k] for k in ("joints", "contacts", "animation") if k in m)
        click.echo(f"[{m['text_index']}.{m['sample']}] {m['text']!r}: {m['frames']} frames -> {files}")
    click.echo(f"wrote {len(index['motions'])} motions to {out_dir} (index.json)")
