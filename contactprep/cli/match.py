"""``contactprep match``: a thin wrapper over :func:`contactprep.match.match_all`."""
from __future__ import annotations

import click
from click.core import ParameterSource

from contactprep.cli._options import KITML_HELP, cannot_write, input_folder, need_kitml
from contactprep.io import InputError


@click.command("match", context_settings={"show_default": True})
@click.option("--dataset", default="kitml", type=click.Choice(["kitml", "humanml3d"]),
              help="kitml: KIT-ML ids through the manifest; humanml3d: the rows of "
                   "HumanML3D's index.csv (its trims and crops at 20 fps).")
@input_folder("--kitml", "kitml_dir", KITML_HELP + " Needed for --dataset kitml.",
              required=False)
@input_folder("--amass", "amass_dir", "AMASS root holding KIT/, CMU/, EKUT/ (SMPL+H G "
              "release; for HumanML3D its sub-datasets under their old or new names).")
@click.option("--index", "index_file", type=click.Path(exists=True, dir_okay=False),
              default=None, help="HumanML3D index.csv (source_path,start_frame,end_frame,"
                                 "new_name) instead of the bundled one (--dataset humanml3d).")
@click.option("--manifest", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Own KIT-ML -> AMASS table (data_manifest/README.md format) "
                   "instead of the bundled one.")
@click.option("--ids", "ids_file", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Match only these ids (a file, one id per line). Default: every id in --kitml.")
@click.option("--out", default="matches.jsonl", type=click.Path(dir_okay=False),
              help="Output JSON Lines file, one record per id.")
@click.option("--length-tolerance", default=0, type=click.IntRange(min=0),
              help="Frame-count difference still accepted (status matched_resampled).")
@click.option("--check-values/--header-only", default=True,
              help="Scan every AMASS pose array for NaN/Inf (streamed), or read headers only.")
@click.option("--strict", is_flag=True,
              help="Exit with status 1 if any id did not match (HumanML3D's HumanAct12 motions, "
                   "never in AMASS, do not count).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def command(dataset, kitml_dir, amass_dir, index_file, manifest, ids_file, out,
            length_tolerance, check_values, strict, quiet):
    """Pair each KIT-ML motion (or HumanML3D index row) with its AMASS sequence and compare
    frame counts.

    Writes one record per id (status, AMASS path relative to --amass, frame counts, frame
    rates, durations, reason) and prints a count per status.
    """
    from contactprep import match

    if dataset == "kitml":
        need_kitml(kitml_dir, "KIT-ML matching")
        if index_file:
            raise click.UsageError("--index is for --dataset humanml3d")
    else:
        given = [f for f, v in (("--kitml", kitml_dir), ("--manifest", manifest),
                                ("--ids", ids_file)) if v]
        source = click.get_current_context().get_parameter_source("length_tolerance")
        if source is not ParameterSource.DEFAULT:  # given, even as 0
            given.append("--length-tolerance")
        if given:
            raise click.UsageError(f"{', '.join(given)}: not used with --dataset humanml3d "
                                   f"(its index names the AMASS files and frames)")
    try:
        if dataset == "kitml":
            ids = match.read_ids_file(ids_file) if ids_file else None
            records = match.match_all(kitml_dir, amass_dir, manifest=manifest, ids=ids,
                                      length_tolerance=length_tolerance, progress=not quiet,
                                      check_values=check_values)
        else:
            records = match.match_humanml3d(amass_dir, index_file, progress=not quiet,
                                            check_values=check_values)
        match.write_matches(out, records)
    except InputError as err:
        raise click.ClickException(str(err)) from err
    except OSError as err:
        raise cannot_write(err, out) from err
    # One line per id that cannot be used, naming the file and the problem (also in --out).
    # HumanAct12 motions are not AMASS motions by design: counted in the summary, not failures.
    failed = [r for r in records if r["status"] not in match.MATCHED and r["status"] != "humanact12"]
    for r in failed:
        click.echo(f"{r['id']} {r['status']}: {r['reason']}", err=True)
    click.echo(match.format_summary(records))
    click.echo(f"wrote {len(records)} records to {out}")
    if strict and failed:
        click.get_current_context().exit(1)
