"""``contactprep export``: labels in another dataset's own layout (a wrapper over
:func:`contactprep.humanml3d.export`)."""
from __future__ import annotations

import click

from contactprep.io import InputError


@click.group("export")
def command():
    """Write shard labels in another dataset's own layout."""


@command.command("humanml3d", context_settings={"show_default": True})
@click.option("--shards", "shard_dir", required=True,
              type=click.Path(exists=True, file_okay=False),
              help="Shard folder labelled from a `match --dataset humanml3d` table.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output folder: contacts/<name>.npy, new_joint_vecs/ (with --vecs), "
                   "export_report.json.")
@click.option("--vecs", "vecs_dir", default=None, type=click.Path(exists=True, file_okay=False),
              help="Your HumanML3D new_joint_vecs folder: copies with columns 259-262 (foot "
                   "contacts) replaced by ours go to OUT/new_joint_vecs; nothing else changes.")
@click.option("--copy-unlabelled", is_flag=True,
              help="With --vecs: also copy, unchanged, the vector files we have no labels for "
                   "(HumanAct12 motions, errors), so OUT/new_joint_vecs is a complete folder.")
@click.option("--strict", is_flag=True, help="Exit with status 1 if any motion failed.")
def humanml3d(shard_dir, out_dir, vecs_dir, copy_unlabelled, strict):
    """Contacts on HumanML3D's new_joint_vecs timeline: (T - 1, 4) float32 per motion, in its
    column order (left ankle, left foot, right ankle, right foot), its last frame dropped
    as motion_representation drops it.
    """
    from contactprep.humanml3d import export

    if copy_unlabelled and vecs_dir is None:  # it copies from --vecs: without it, nothing
        raise click.UsageError("--copy-unlabelled copies motions from --vecs: give --vecs")
    try:
        summary = export(shard_dir, out_dir, vecs_dir, copy_unlabelled=copy_unlabelled,
                         log=lambda msg: click.echo(msg, err=True))
    except InputError as err:
        raise click.ClickException(str(err)) from err
    except OSError as err:
        raise click.ClickException(f"cannot write into {out_dir}: {err}") from err
    click.echo("\n".join(summary.lines()))
    if strict and summary.errors:
        click.get_current_context().exit(1)
