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


def pinned_option(cost: str):
    """--pinned, and the hidden --fit that scripts written before the fit became the default
    still pass (it asks for what is now the default)."""
    def decorate(f):
        f = click.option("--fit", is_flag=True, hidden=True)(f)
        return click.option("--pinned", is_flag=True,
                            help="With --clean-feet: the pinned clean-up alone (each predicted "
                                 "stance held at one place where the leg reaches it, milliseconds "
                                 "a motion) instead of the fitted one, which starts from it and "
                                 f"keeps the better ({cost}).")(f)
    return decorate


def clean_choice(clean_feet: bool, pinned: bool, fit: bool = False):
    """--clean-feet [--pinned] -> the library's ``clean_feet`` argument: False, "fit" (the
    default clean-up) or "pin"; --pinned (or --fit) without --clean-feet is refused."""
    for flag, given in (("--pinned", pinned), ("--fit", fit)):
        if given and not clean_feet:
            raise click.UsageError(f"{flag} is a way to clean the feet: it goes with --clean-feet")
    if pinned and fit:
        raise click.UsageError("--pinned and --fit are two clean-ups: give one (the fit is the default)")
    return ("pin" if pinned else "fit") if clean_feet else False
