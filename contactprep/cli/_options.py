"""Click options that several commands share (same flag, same checks, same help)."""
from __future__ import annotations

import click

KITML_HELP = "KIT-ML folder (XXXXX_fke.csv, _meta.json, _annotations.json)."


def input_folder(flag: str, dest: str, text: str):
    """A required option naming an existing folder (Click refuses a file or a missing path)."""
    return click.option(flag, dest, required=True, help=text,
                        type=click.Path(exists=True, file_okay=False, dir_okay=True))
