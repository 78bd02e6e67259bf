"""``contactprep compare``: two evaluations side by side (a thin wrapper over
:func:`contactprep.evaluate.compare_tables`)."""
from __future__ import annotations

import click

from contactprep.io import InputError


@click.command("compare")
@click.argument("run_a", type=click.Path(exists=True))
@click.argument("run_b", type=click.Path(exists=True))
def command(run_a, run_b):
    """Print two evaluations (their metrics.json, or the folders holding them) side by side,
    with B - A for every metric, and the settings that change the numbers (protocol, split,
    samples, fact, mean, seed, labelled-only, clean-up) where they differ; batch size and
    device are left out (they change the numbers only by float rounding).

    \b
    contactprep evaluate --checkpoint runs/plain/last.pt --shards shards --out eval/plain
    contactprep evaluate --checkpoint runs/contact/last.pt --shards shards --out eval/contact
    contactprep compare eval/plain eval/contact
    """
    from contactprep import evaluate as ev

    try:
        a, b = ev.read_results(run_a), ev.read_results(run_b)
    except InputError as err:
        raise click.ClickException(str(err)) from err
    click.echo(f"A = {run_a}\nB = {run_b}\n")
    click.echo(ev.compare_tables(a, b, "A", "B"))
