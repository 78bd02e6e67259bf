"""``contactprep synth``: a thin wrapper over :func:`contactprep.synth.make_universe`."""
from __future__ import annotations

import click

from contactprep.cli._options import cannot_write
from contactprep.io import InputError


@click.command("synth", context_settings={"show_default": True})
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, dir_okay=True),
              help="Folder to write body_models/, amass/, kitml/ and truth/ into (a universe "
                   "already there is replaced).")
@click.option("--motions", default=24, type=click.IntRange(min=0),
              help="Number of clean motions (ids from the bundled manifest); 0 only with "
                   "--with-faults.")
@click.option("--seed", default=0, type=click.IntRange(min=0), help="Same seed, same data.")
@click.option("--with-faults", is_flag=True,
              help="Add one motion per fault real downloads have: AMASS file missing, frame "
                   "count mismatch, truncated npz, NaN poses, empty annotations, id not in the "
                   "manifest, inconsistent meta.")
@click.option("--quiet", is_flag=True, help="No progress bar and no summary.")
def command(out_dir, motions, seed, with_faults, quiet):
    """Make a small synthetic KIT-ML + AMASS + SMPL-H universe with known foot contacts.

    \b
    Layout (the real datasets' own):
      OUT/body_models/smplh/{male,female,neutral}/model.npz
      OUT/amass/{KIT,CMU,EKUT}/<subject>/<name>_poses.npz
      OUT/kitml/XXXXX_{fke.csv,meta.json,annotations.json}
      OUT/truth/XXXXX.npz (ground-truth contacts), OUT/truth/expected.json
    How the motions are made: the docstring of contactprep.synth.
    """
    from contactprep.synth import MotionCountError, make_universe

    try:
        summary = make_universe(out_dir, n_motions=motions, seed=seed, with_faults=with_faults,
                                progress=not quiet)
    except MotionCountError as err:  # refused before anything is written
        raise click.BadParameter(str(err), param_hint="--motions") from None
    except InputError as err:
        raise click.ClickException(str(err)) from None
    except OSError as err:
        raise cannot_write(err, out_dir) from None
    if quiet:
        return
    counts = ", ".join(f"{k} {v}" for k, v in sorted(summary["status_counts"].items()))
    click.echo(f"wrote {len(summary['ids'])} motions ({summary['n_faults']} with faults) to "
               f"{summary['out']}: {summary['frames']} AMASS frames, "
               f"{summary['seconds'] / 60:.1f} min, in {summary['elapsed_s']:.1f} s")
    click.echo(f"expected match statuses: {counts}")
