"""``contactprep plot-contacts``: the report's Figure 4 (and a GLB view), over contactprep.plots."""
from __future__ import annotations

from pathlib import Path

import click
from click.core import ParameterSource

from contactprep.cli._options import cannot_write, clean_choice, pinned_option
from contactprep.io import InputError
from contactprep.skeletons import MODEL_FPS


@click.command(name="plot-contacts", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--shards", "shards_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Folder of HDF5 shards written by `contactprep label`.")
@click.option("--id", "ids", multiple=True, metavar="ID",
              help="KIT-ML id to plot (repeat for several; they share one figure).")
@click.option("--grid", type=click.IntRange(min=1), metavar="N",
              help="Plot N ids drawn at random from the shards, to audit a labelling run.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the --grid draw.")
@click.option("--npy", "npy_path", type=click.Path(dir_okay=False, path_type=Path),
              help="A generated motion instead of shards: MMM joints (T, 21, 3), "
                   "millimetres, y up.")
@click.option("--contacts", "contacts_path", type=click.Path(dir_okay=False, path_type=Path),
              help="With --npy: predicted contact probabilities (T, 4), contact when >= 0.5.")
@click.option("--title", help="With --npy: figure title (default: the file name).")
@click.option("--clean-feet", is_flag=True,
              help="With --npy and --contacts: draw foot heights and speeds before and after "
                   "clean-up (`generate --clean-feet`'s: feet fitted where contact is "
                   "predicted, legs re-solved) side by side instead; --glb then shows the "
                   "cleaned motion.")
@pinned_option("the fit takes about 1 s a 5 s motion")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True),
              help="Frame rate of the plotted frames [default: the shards' own (100 for "
                   "KIT-ML, 20 for HumanML3D), 12.5 for --npy (generated)].")
@click.option("--layout", type=click.Choice(["panels", "overlay"]), default="panels",
              show_default=True, help="A panel per foot joint, or all four in one panel.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              default="contacts.png", show_default=True,
              help="Figure file; the format follows the extension: .png, .svg or .pdf.")
@click.option("--glb", "glb_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write a 3-D view of the (first) motion as GLB: skeleton, floor, feet "
                   "red in contact / blue not. Needs: pip install 'contactprep[glb]'.")
@click.option("--frames", default="0", show_default=True, metavar="A[:B[:S]]",
              help="With --glb: the frame, or Python-style slice of frames (B exclusive), "
                   "e.g. 0:100:20 for a strip of 5.")
@click.option("--spread", type=float, default=0.0, show_default=True,
              help="With --glb: shift each successive frame of a strip by this many metres "
                   "along x (0 = where the motion puts them).")
def command(shards_dir, ids, grid, seed, npy_path, contacts_path, title, clean_feet, pinned, fit, fps, layout,
            out_path, glb_path, frames, spread):
    """Plot foot-joint heights over time coloured by contact (red in contact, blue not).

    \b
    From labelled shards (heights and labels as stored; 100 Hz KIT-ML timeline):
      contactprep plot-contacts --shards shards/ --id 00080 --out c.png
      contactprep plot-contacts --shards shards/ --grid 9 --seed 1 --out audit.pdf
    From a generated motion (floor = its lowest foot joint sample):
      contactprep plot-contacts --npy gen/joints.npy --contacts gen/contacts.npy
    The same motion before and after foot clean-up (the fitted one; add --pinned for the pinned one):
      contactprep plot-contacts --npy gen/joints.npy --contacts gen/contacts.npy --clean-feet
    A 3-D view as well:
      contactprep plot-contacts --shards shards/ --id 00080 --glb c.glb --frames 0:200:25
    """
    from contactprep import plots

    if (shards_dir is None) == (npy_path is None):
        raise click.UsageError("give either --shards (with --id or --grid) or --npy")
    given = click.get_current_context().get_parameter_source
    unused = [f"--{n} without --{needs}" for n, needs, value in
              (("frames", "glb", glb_path), ("spread", "glb", glb_path), ("seed", "grid", grid))
              if value is None and given(n) is not ParameterSource.DEFAULT]
    method = clean_choice(clean_feet, pinned, fit)
    if clean_feet and given("layout") is not ParameterSource.DEFAULT:
        unused.append("--layout with --clean-feet (its figure has a layout of its own)")
    if unused:  # said, not silently ignored
        raise click.UsageError(f"these options would do nothing: {'; '.join(unused)}")
    try:
        plots.figure_format(out_path)  # refuse a bad name before any work
        if glb_path is not None and glb_path.suffix.lower() != ".glb":
            raise ValueError(f"{glb_path}: a GLB file must end in .glb")
        if npy_path is not None:
            if ids or grid:
                raise click.UsageError("--id/--grid go with --shards, not --npy")
            joints, probs = plots.load_motion_npy(npy_path, contacts_path)
            if clean_feet:
                if probs is None:
                    raise click.UsageError("--clean-feet needs --contacts (the predicted contacts)")
                if method == "fit":
                    from contactprep.footfit import fit_clean as clean
                else:
                    from contactprep.cleanup import clean_feet as clean

                rate = MODEL_FPS if fps is None else fps
                cleaned = clean(joints, probs, fps=rate)
                written = plots.plot_clean_feet(joints, probs, out_path, cleaned_mm=cleaned,
                                                fps=rate, title=title or npy_path.stem)
                click.echo(f"figure: {written}")
                if glb_path is not None:
                    glb = plots.export_glb(cleaned, probs, glb_path, frames=frames, spread=spread)
                    click.echo(f"glb: {glb}")
                return
            data = plots.motion_plot_data(
                joints, probs, fps=MODEL_FPS if fps is None else fps,
                title=title or npy_path.stem, ident=npy_path.stem)
            items, glb_source = [data], (joints, probs)
        else:
            if contacts_path is not None or title is not None or clean_feet:
                raise click.UsageError("--contacts/--title/--clean-feet go with --npy")
            items, glb_source = _shard_records(shards_dir, ids, grid, seed)
            if glb_path is not None and glb_source[0] is None:  # before any file is written
                raise click.UsageError("--glb draws MMM joints, and these shard records (HumanML3D) "
                                       "hold SMPL joints only")
            click.echo(f"plotting {len(items)} motion(s): {', '.join(r.id for r in items)}")
        written = plots.plot_contacts(items, out_path, layout=layout, fps=fps)
        click.echo(f"figure: {written}")
        if glb_path is not None:
            glb = plots.export_glb(glb_source[0], glb_source[1], glb_path, frames=frames,
                                   spread=spread)
            click.echo(f"glb: {glb}")
    except InputError as err:
        raise click.ClickException(str(err)) from None
    except (ValueError, ImportError) as err:
        raise click.ClickException(str(err)) from None
    except OSError as err:
        raise cannot_write(err, out_path) from None


def _shard_records(shards_dir, ids, grid, seed):
    from contactprep import open_shards
    from contactprep.plots import pick_ids

    if not ids and not grid:
        raise click.UsageError("with --shards, give --id ID (repeatable) or --grid N")
    if ids and grid:
        raise click.UsageError("give --id or --grid, not both")
    shards = open_shards(shards_dir)
    known = list(getattr(shards, "ids", None) or shards.keys())
    if grid:
        ids = pick_ids(known, grid, seed)
    else:
        known_set = set(known)
        missing = [i for i in ids if i not in known_set]
        if missing:
            raise click.ClickException(f"{shards_dir}: no labelled motion with id "
                                       f"{', '.join(missing)} ({len(known)} ids in the shards)")
    records = [shards[i] for i in ids]
    first = records[0]
    # (HumanML3D records hold SMPL joints, no MMM ones: --glb says so when it is asked for)
    return records, (getattr(first, "mmm_joints", None), first.contacts)
