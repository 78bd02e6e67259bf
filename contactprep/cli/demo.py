"""``contactprep demo``: the whole pipeline on synthetic data, over contactprep.demo.run_demo."""
from __future__ import annotations

import click

from contactprep.cli._options import cannot_write
from contactprep.io import InputError


@click.command(name="demo", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default="contactprep-demo",
              show_default=True,
              help="Folder for everything the demo writes (a previous demo's folder is cleared; "
                   "another non-empty folder is refused).")
@click.option("--motions", type=click.IntRange(min=4), default=None,
              help="Synthetic motions to make  [default: 128; 16 with --quick].")
@click.option("--epochs", type=click.IntRange(min=1), default=None,
              help="Training epochs  [default: 60; 4 with --quick].")
@click.option("--quick", is_flag=True,
              help="The shortest setting (CI): 16 motions, 4 epochs, 2 evaluation samples; "
                   "about 15 s.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Seed of every stage.")
@click.option("--quiet", is_flag=True,
              help="Only the step lines and the results: no progress bars or training log.")
def command(out_dir, motions, epochs, quick, seed, quiet):
    """Run synth -> match -> label -> train -> evaluate -> plot-contacts -> generate on
    synthetic data, from nothing, on the CPU.

    Prints each step, its time and where its output is, then the metrics table and the
    paths of the contact figure and the animation. The default settings take about a
    minute on 2 CPU cores (--quick: about 15 s). The model is tiny and briefly trained:
    it shows that the pipeline works, not what a real run reaches.
    """
    from contactprep.demo import run_demo

    try:
        run_demo(out_dir, motions=motions, epochs=epochs, quick=quick, seed=seed,
                 echo=click.echo, progress=not quiet)
    except InputError as err:
        raise click.ClickException(str(err)) from None
    except OSError as err:  # the demo reads only what it wrote: this is --out unwritable
        raise cannot_write(err, out_dir) from None
