"""The ``contactprep`` command: one Click command per pipeline stage, one module each.

Sub-commands are imported only when run, so ``contactprep --help`` stays instant (torch and
the text encoder load only for the stages that need them).
"""
from __future__ import annotations

import importlib

import click

# command name -> (module under contactprep.cli, one-line help shown by --help)
COMMANDS = {
    "synth": ("synth", "Make a small synthetic KIT-ML + AMASS + SMPL-H universe."),
    "match": ("match", "Pair each KIT-ML motion with its AMASS sequence."),
    "label": ("label", "Label foot contacts (HuMoR's heuristic) and write HDF5 shards."),
    "train": ("train", "Train TEMOS with the foot-contact loss on labelled shards."),
    "evaluate": ("evaluate", "APE/AVE/CWV tables of a checkpoint (the report's Tables 1-4)."),
    "generate": ("generate", "Generate motions from sentences, with contacts and animations."),
    "plot-contacts": ("plot_contacts", "Plot foot heights over time coloured by contact."),
    "demo": ("demo", "Run the whole pipeline on synthetic data, from nothing."),
}

# Not stages of the KIT-ML run: listed apart.
EXTRA_COMMANDS = {
    "compare": ("compare", "Two evaluations side by side, with B - A."),
    "export": ("export", "Write labels in another dataset's layout."),
}


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        return list(COMMANDS) + list(EXTRA_COMMANDS)

    def get_command(self, ctx, name):
        entry = COMMANDS.get(name) or EXTRA_COMMANDS.get(name)
        if entry is None:
            return None
        module = importlib.import_module(f"contactprep.cli.{entry[0]}")
        return module.command

    def format_commands(self, ctx, formatter):
        # Short help from the table above: listing commands must not import them all.
        with formatter.section("Commands (run in this order)"):
            formatter.write_dl([(name, helptext) for name, (_, helptext) in COMMANDS.items()])
        with formatter.section("Other commands"):
            formatter.write_dl([(name, helptext) for name, (_, helptext) in EXTRA_COMMANDS.items()])


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="contactprep")
def main():
    """Foot-contact labels for KIT-ML from AMASS, and a TEMOS trainer that uses them.

    \b
    A typical run:
      contactprep match --kitml KIT-ML --amass AMASS --out matches.jsonl
      contactprep label --matches matches.jsonl --kitml KIT-ML --amass AMASS \\
                        --body-models BODY_MODELS --out shards/
      contactprep train --shards shards/ --out runs/contact
      contactprep evaluate --checkpoint runs/contact/last.pt --shards shards/
    Try it all on synthetic data first:  contactprep demo

    \b
    HumanML3D (its timeline, its mirrors; no KIT-ML folder):
      contactprep match --dataset humanml3d --amass AMASS --out m.jsonl
      contactprep label --matches m.jsonl --amass AMASS --body-models BODY_MODELS --out S
      contactprep export humanml3d --shards S --out DIR [--vecs new_joint_vecs]
    """


# A command whose outputs are all closed and flushed (``label``: shards fsynced, the report
# written, the pool joined) may end the process without the interpreter's teardown, which
# frees ~370 modules and every object: 50-100 ms after a 3 s label run, measured.
_EXIT_FAST = False


def exit_fast() -> None:
    """Ask :func:`run` to end the process without the interpreter's teardown once the
    command returns (or fails with its message). Only the console script does; Click's
    test runner, which calls ``main`` in the caller's process, does not."""
    global _EXIT_FAST
    _EXIT_FAST = True


def run() -> None:
    """The console script (``contactprep``, ``python -m contactprep``): ``main`` as Click
    runs it, then, if the command asked for it (:func:`exit_fast`) and no other thread
    runs (daemon threads aside, which the interpreter does not wait for either), the atexit
    callbacks, the flushed stdout/stderr and ``os._exit`` with the same exit status."""
    import atexit
    import os
    import sys
    import threading

    try:
        main()
    except SystemExit as err:
        others = [t for t in threading.enumerate()  # the interpreter would wait for them
                  if t is not threading.main_thread() and not t.daemon]
        if not _EXIT_FAST or others:
            raise
        code = err.code
    else:  # main() in standalone mode always ends in SystemExit
        return
    if code is not None and not isinstance(code, int):  # as the interpreter words it
        print(code, file=sys.stderr)
        code = 1
    getattr(atexit, "_run_exitfuncs", lambda: None)()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed pipe: the interpreter would not report it either
            pass
    os._exit(code or 0)
