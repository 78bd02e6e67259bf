"""``contactprep evaluate``: a thin wrapper over :mod:`contactprep.evaluate`."""
from __future__ import annotations

import click

from contactprep.io import InputError


@click.command("evaluate", context_settings={"show_default": True})
@click.option("--checkpoint", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Checkpoint written by `contactprep train` (e.g. RUN/best.pt).")
@click.option("--shards", type=click.Path(exists=True, file_okay=False), default=None,
              help="Shard folder written by `contactprep label` (reference motions, labels).")
@click.option("--split", type=click.Choice(["test", "gtest", "val"]), default="test",
              help="Ids to evaluate: the test split, TEMOS's gtest list (the published "
                   "tables' test set, a subset of test), or the validation split.")
@click.option("--samples", default=10, type=click.IntRange(min=1),
              help="Samples per text for protocols (ii) and (iii); (i) is the first.")
@click.option("--fact", default=1.0, type=float,
              help="Scale of the sampling noise (the report uses 1, 3 and 5).")
@click.option("--mean", is_flag=True, help="Add the distribution-mean protocol (no noise).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None,
              help="Folder for metrics.md and metrics.json (default: next to the checkpoint, "
                   "eval-SPLIT-fFACT[-labelled][-temos-heading]/).")
@click.option("--batch-size", default=32, type=click.IntRange(min=1), help="Texts per model call.")
@click.option("--seed", default=0, type=int, help="Seed of the sampling noise.")
@click.option("--device", default="cpu", type=click.Choice(["cpu", "cuda", "auto"]),
              help="auto = cuda when available.")
@click.option("--labelled-only", is_flag=True,
              help="Only motions with contact labels, APE/AVE included (the report's Tables "
                   "2-3: its 472 labelled test motions).")
@click.option("--temos-heading", is_flag=True,
              help="Rebuild motions with the knee/elbow heading TEMOS's code really uses "
                   "(to compare with published numbers); default: hips and shoulders.")
@click.option("--compare", nargs=2, type=click.Path(exists=True), default=None,
              metavar="RUN_A RUN_B",
              help="Instead of evaluating: print two evaluations (metrics.json or their "
                   "folders) side by side with B - A.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def command(checkpoint, shards, split, samples, fact, mean, out_dir, batch_size, seed, device,
            labelled_only, temos_heading, compare, quiet):
    """APE, AVE and CWV of a checkpoint in the layout of the report's Tables 1-4.

    Protocols: (i) one random sample per text, (ii) the average over --samples samples,
    (iii) the best of them by APE root joint, and with --mean the distribution mean.
    APE/AVE in metres (TEMOS's ComputeMetrics: both motions rebuilt from features), CWV in
    metres per second on the ids with contact labels.
    """
    from pathlib import Path

    from contactprep import evaluate as ev

    if compare:
        try:
            a, b = ev.read_results(compare[0]), ev.read_results(compare[1])
        except InputError as err:
            raise click.ClickException(str(err)) from err
        click.echo(f"A = {compare[0]}\nB = {compare[1]}\n")
        click.echo(ev.compare_tables(a, b, "A", "B"))
        return
    if checkpoint is None or shards is None:
        raise click.UsageError("--checkpoint and --shards are required (or use --compare A B)")
    try:
        res = ev.evaluate_checkpoint(checkpoint, shards, split=split, samples=samples, fact=fact,
                                     mean=mean, batch_size=batch_size, seed=seed, device=device,
                                     progress=not quiet, labelled_only=labelled_only,
                                     temos_heading=temos_heading)
    except (InputError, ValueError) as err:
        raise click.ClickException(str(err)) from err
    if out_dir is None:
        name = (f"eval-{split}-f{fact:g}" + ("-labelled" if labelled_only else "")
                + ("-temos-heading" if temos_heading else ""))
        out_dir = Path(checkpoint).resolve().parent / name
    md, js = ev.write_results(res, out_dir)
    click.echo(ev.markdown_tables(res))
    click.echo(f"wrote {md} and {js}")
