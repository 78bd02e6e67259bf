"""``contactprep label``: a thin wrapper over :func:`contactprep.label.label_all`."""
from __future__ import annotations

import click

from contactprep.cli import exit_fast
from contactprep.cli._options import KITML_HELP, input_folder
from contactprep.io import InputError


def _part(ctx, param, value):
    from contactprep.label import parse_part

    try:
        return parse_part(value)
    except ValueError as err:
        raise click.BadParameter(str(err)) from None


@click.command("label", context_settings={"show_default": True})
@click.option("--matches", required=True, type=click.Path(exists=True, dir_okay=False),
              help="Match table written by `contactprep match`.")
@input_folder("--kitml", "kitml_dir", KITML_HELP + " Not needed for a HumanML3D match table.",
              required=False)
@input_folder("--amass", "amass_dir", "AMASS root the match table's paths are relative to.")
@input_folder("--body-models", "body_models_dir",
              "Folder with smplh/{male,female,neutral}/model.npz (AMASS layout) or "
              "smplh/SMPLH_{MALE,FEMALE,NEUTRAL}.npz.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Shard folder (created): shard-*.h5, index.json, report.jsonl.")
@click.option("--workers", default=1, type=click.IntRange(min=1),
              help="Worker processes (output is identical for any number).")
@click.option("--preset", default="humor", type=click.Choice(["humor", "metric"]),
              help="humor: HuMoR's rule exactly; metric: frame-rate independent thresholds.")
@click.option("--heel", default="ankle", type=click.Choice(["ankle", "vertex"]),
              help="Heel channels from the SMPL ankle joints (HuMoR) or the heel vertices.")
@click.option("--shard-size", default=64, type=click.IntRange(min=1),
              help="Motions per shard file: each shard takes the next N motions to label, in id "
                   "order (fewer where one failed).")
@click.option("--part", default="1/1", callback=_part, metavar="K/N",
              help="Label only part K of N (job arrays; every part may share one --out).")
@click.option("--overwrite", is_flag=True,
              help="Start fresh: delete this run's earlier shards (all shards, index and "
                   "report without --part) instead of resuming.")
@click.option("--strict", is_flag=True, help="Exit with status 1 if any id failed.")
@click.option("--quiet", is_flag=True, help="No progress bar or progress lines (errors and "
                                            "the summary are still printed).")
def command(matches, kitml_dir, amass_dir, body_models_dir, out_dir, workers, preset, heel,
            shard_size, part, overwrite, strict, quiet):
    """Label foot contacts of every matched motion and write self-contained HDF5 shards.

    Per motion: AMASS sequence -> SMPL-H forward kinematics at its own frame rate ->
    HuMoR's contact heuristic on the four foot joints (LMrot, RMrot, LF, RF) -> the KIT-ML
    frame timeline, stored with the KIT-ML joints and descriptions. A HumanML3D match table
    (`match --dataset humanml3d`) gives each motion on HumanML3D's 20 fps timeline with its
    joints, plus its mirror M<name>. A rerun resumes: motions already in complete shards are
    kept, the rest (earlier errors included) is labelled.
    """
    from contactprep.contacts import ContactConfig
    from contactprep.label import LabelError, format_summary, label_all

    try:
        summary = label_all(matches, kitml_dir, amass_dir, body_models_dir, out_dir,
                            workers=workers, contact_config=ContactConfig.named(preset, heel),
                            shard_size=shard_size, part=part, overwrite=overwrite,
                            progress=not quiet, quiet=quiet,
                            log=lambda msg: click.echo(msg, err=True))
    except (InputError, LabelError) as err:
        raise click.ClickException(str(err)) from err
    except OSError as err:  # disk full, permissions: no traceback, the message says it
        raise click.ClickException(f"cannot write into {out_dir}: {err}") from err
    exit_fast()  # every shard is flushed and renamed, the report written, the pool joined
    click.echo(format_summary(summary))
    if summary.errors and not (summary.labelled or summary.already):
        # Nothing usable at all: a setup mistake (wrong --body-models, --amass), not bad files.
        raise click.ClickException(f"no motion could be labelled ({len(summary.errors)} errors, "
                                   "listed above and in report.jsonl)")
    if strict and summary.errors:
        click.get_current_context().exit(1)
