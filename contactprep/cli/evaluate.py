"""``contactprep evaluate``: a thin wrapper over :mod:`contactprep.evaluate`."""
from __future__ import annotations

import click
from click.core import ParameterSource

from contactprep.cli._options import clean_choice, device_option, pinned_option
from contactprep.io import InputError

PROTOCOL_HELP = (
    "temos: what TEMOS's sample.py + evaluate.py compute (12.5 fps samples upsampled to 100 Hz "
    "with its blend and compared with the KIT-ML joints at 100 Hz, knee/elbow heading, float32, "
    "its description rule), so the numbers sit beside the published tables. contactprep: the "
    "same formulas compared at the model's 12.5 fps, cut before the rebuild, hips/shoulders "
    "heading, float64, first description.")


@click.command("evaluate", context_settings={"show_default": True})
@click.option("--checkpoint", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Checkpoint written by `contactprep train`: RUN/last.pt (what TEMOS samples "
                   "from) or RUN/best.pt (lowest validation loss).")
@click.option("--shards", type=click.Path(exists=True, file_okay=False), default=None,
              help="Shard folder written by `contactprep label`: reference motions and labels "
                   "(with --motions: only the labels, for CWV).")
@click.option("--motions", "motion_dirs", multiple=True, type=click.Path(exists=True, file_okay=False),
              help="Instead of a checkpoint: a sample folder in TEMOS's format (<id>.npy, or "
                   "<id>_<k>.npy for k = 0..N-1; (T, 21, 3) MMM joints at 100 Hz, as TEMOS's "
                   "sample.py writes them). Give it twice for a one-sample and an N-sample folder.")
@click.option("--kitml", type=click.Path(exists=True, file_okay=False), default=None,
              help="With --motions: the KIT-ML folder (<id>_fke.csv references at 100 Hz).")
@click.option("--ids", "ids_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="With --motions: evaluate these ids (one per line, e.g. a TEMOS kit-splits "
                   "file) instead of the split's.")
@click.option("--split", type=click.Choice(["gtest", "test", "val"]), default="gtest",
              help="Ids to evaluate: gtest (TEMOS's list, 520 ids: the published tables' test "
                   "set, a subset of test), test (587) or val.")
@click.option("--protocol", type=click.Choice(["temos", "contactprep"]), default="temos",
              help=PROTOCOL_HELP)
@click.option("--samples", default=10, type=click.IntRange(min=1),
              help="Samples per text for rows (ii) and (iii); (i) is the first.")
@click.option("--fact", default=1.0, type=float,
              help="Scale of the sampling noise (the report uses 1, 3 and 5).")
@click.option("--mean", is_flag=True, help="Add the distribution-mean row (no noise).")
@click.option("--clean-feet", is_flag=True,
              help="Clean each generated motion's feet with its own predicted contacts "
                   "(`generate --clean-feet`: the fitted clean-up) before scoring; 520 test "
                   "motions x 10 samples take 7 min on 2 cores.")
@pinned_option("39 s for those 520 x 10")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Folder for metrics.md and metrics.json (default: next to the checkpoint, "
                   "eval-SPLIT-fFACT[-labelled][-contactprep][-clean-fit|-clean]/ (-clean: --pinned); required with --motions).")
@click.option("--batch-size", default=32, type=click.IntRange(min=1), help="Texts per model call.")
@click.option("--seed", default=0, type=int, help="Seed of the sampling noise.")
@device_option("cpu")
@click.option("--labelled-only", is_flag=True,
              help="Only motions with contact labels, APE/AVE included (the report's Tables "
                   "2-3: its 472 labelled test motions).")
@click.option("--compare", nargs=2, default=None, hidden=True)  # moved to `contactprep compare`
@click.option("--quiet", is_flag=True, help="No progress bar.")
def command(checkpoint, shards, motion_dirs, kitml, ids_file, split, protocol, samples, fact, mean,
            clean_feet, pinned, fit, out_dir, batch_size, seed, device, labelled_only, compare, quiet):
    """APE, AVE and CWV in the layout of the report's Tables 1-4, of a checkpoint or of
    sample folders that any program wrote in TEMOS's format.

    Rows: (i) one random sample per text, (ii) the mean of the --samples per-sample
    aggregates, (iii) per text the sample with the lowest APE root joint, and with --mean the
    distribution mean. APE/AVE in TEMOS's metres (MMM units / 1000; both motions rebuilt from
    features), by default under TEMOS's own protocol (--protocol). CWV in metres per second at
    12.5 fps on the ids with contact labels; the report prints rows (i)/(ii) in MMM mm per
    frame (x 80) and row (iii) 1000 times smaller (x 0.08).

    \b
    contactprep evaluate --checkpoint runs/contact/last.pt --shards shards
    contactprep evaluate --motions temos/samples/gtest_multi --kitml data/kitml --out eval/temos
    """
    from pathlib import Path

    from contactprep import evaluate as ev

    if compare:
        raise click.UsageError(f"--compare is now its own command: contactprep compare "
                               f"{compare[0]} {compare[1]}")
    clean_feet = clean_choice(clean_feet, pinned, fit)
    ctx = click.get_current_context()
    given = [f"--{name.replace('_', '-')}" for name in ("samples", "fact", "mean", "batch_size", "seed", "device")
             if ctx.get_parameter_source(name) is not ParameterSource.DEFAULT]
    try:
        if motion_dirs:
            if checkpoint is not None:
                raise click.UsageError("give --checkpoint or --motions, not both")
            if kitml is None or out_dir is None:
                raise click.UsageError("--motions needs --kitml (the references) and --out")
            if clean_feet:
                raise click.UsageError("--clean-feet needs a checkpoint (its predicted contacts)")
            if given:  # the folders hold the samples: nothing is drawn here
                raise click.UsageError(f"{', '.join(given)}: options of sampling a checkpoint; "
                                       "--motions scores the samples its folders hold")
            if labelled_only and shards is None:
                raise click.UsageError("--labelled-only needs --shards (the contact labels)")
            res = ev.evaluate_motions(list(motion_dirs), kitml, split=split, ids_file=ids_file,
                                      shards=shards, protocol=protocol, labelled_only=labelled_only)
        else:
            if checkpoint is None or shards is None:
                raise click.UsageError("give --checkpoint and --shards, or --motions DIR --kitml "
                                       "DIR (to compare two evaluations: contactprep compare A B)")
            if ids_file is not None or kitml is not None:
                raise click.UsageError("--ids and --kitml go with --motions; a checkpoint is "
                                       "scored on --split of --shards")
            res = ev.evaluate_checkpoint(checkpoint, shards, split=split, samples=samples, fact=fact,
                                         mean=mean, batch_size=batch_size, seed=seed, device=device,
                                         progress=not quiet, labelled_only=labelled_only,
                                         protocol=protocol, clean_feet=clean_feet)
    except (InputError, ValueError) as err:
        raise click.ClickException(str(err)) from err
    if out_dir is None:
        name = (f"eval-{split}-f{fact:g}" + ("-labelled" if labelled_only else "")
                + ("-contactprep" if protocol == "contactprep" else "")
                + ("-clean" if clean_feet else "") + ("-fit" if clean_feet == "fit" else ""))
        out_dir = Path(checkpoint).resolve().parent / name
    md, js = ev.write_results(res, out_dir)
    click.echo(ev.markdown_tables(res))
    click.echo(f"wrote {md} and {js}")
