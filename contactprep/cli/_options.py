"""Click options that several commands share (same flag, same checks, same help)."""
from __future__ import annotations

import click

KITML_HELP = "KIT-ML folder (XXXXX_fke.csv, _meta.json, _annotations.json)."


def input_folder(flag: str, dest: str, text: str, required: bool = True):
    """An option naming an existing folder (Click refuses a file or a missing path)."""
    return click.option(flag, dest, required=required, help=text,
                        type=click.Path(exists=True, file_okay=False, dir_okay=True))


def device_option(default: str, note: str = ""):
    """--device auto|cpu|cuda; auto = cuda when available."""
    return click.option("--device", default=default, type=click.Choice(["auto", "cpu", "cuda"]),
                        help=f"auto = cuda when available{note}.")


def cannot_write(err: OSError, out) -> click.ClickException:
    """The message for an OSError while writing ``out`` (--out inside a file, a read-only
    folder, a full disk): the path the system names, else ``out``, and why; no traceback."""
    return click.ClickException(f"cannot write {err.filename or out}: {err.strerror or err}")


def need_kitml(kitml_dir, why: str) -> None:
    """--kitml is optional only for HumanML3D work: refuse its absence otherwise."""
    if kitml_dir is None:
        raise click.UsageError(f"Missing option '--kitml' ({why}).")


def clean_choice(clean_feet: bool, fit: bool):
    """--clean-feet with --fit: the library's ``clean_feet`` argument (False, True = pinned,
    or "fit"); --fit alone is refused."""
    if fit and not clean_feet:
        raise click.UsageError("--fit is a way to clean the feet: it goes with --clean-feet")
    return "fit" if fit else clean_feet
