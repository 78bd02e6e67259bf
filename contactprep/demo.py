"""The whole pipeline on synthetic data, from nothing (``contactprep demo``).

Runs, with the library APIs a notebook would call, in this order:

1. ``synth.make_universe``      a small KIT-ML + AMASS + SMPL-H universe (with ground truth)
2. ``match.match_all``          KIT-ML <-> AMASS pairs -> ``matches.jsonl``
3. ``label.label_all``          HuMoR contacts -> HDF5 shards
4. ``train.train``              a small TEMOS + contact loss, on the CPU
5. ``evaluate.evaluate_checkpoint``  APE / AVE / CWV tables -> ``eval/metrics.md``
6. ``plots.plot_contacts``      the report's Figure 4 for labelled motions -> ``contacts.png``
7. ``generate.generate_from_checkpoint``  a motion from a sentence, with its animation, and
   ``plots.plot_clean_feet``: its feet before and after ``cleanup.clean_feet``, and after
   ``footfit.fit_clean`` (``generate --clean-feet``'s clean-up; the first is ``--pinned``'s)

Everything goes under one folder (default ``contactprep-demo``). A folder that a previous
demo made (it holds a ``.contactprep-demo`` marker) is cleared first; any other non-empty
folder is refused, so the demo never deletes files it did not write.

Sizes: the default settings (128 motions, 60 epochs of a 2-layer model of width 64 at
learning rate 1e-3) take 49-54 s on 2 CPU cores (median 53 s, benchmarks/pipeline_timings.py,
2026-12-24), well inside 5 minutes; ``quick=True`` (16 motions, 4 epochs, 2 evaluation
samples) is the CI setting, about 15 s.
TEMOS's own learning rate (1e-4) suits its 6-layer model; the tiny demo model learns
visibly faster at 1e-3 (validation loss 0.53-0.54 instead of 0.72-0.73 after 60 epochs,
seeds 0 and 1 on the demo's shards, 2026-12-24). The model
is far too small and trained far too briefly to move like a person: the demo shows the
pipeline works end to end, not what a real training run reaches. Training runs on one
thread (see ``run_demo``).
"""
from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from contactprep.io import InputError

MARKER = ".contactprep-demo"
DEFAULT_OUT = "contactprep-demo"
# Our files inside the demo folder (only these are removed when the demo is rerun).
OUTPUTS = ("universe", "matches.jsonl", "shards", "run", "eval", "contacts.png",
           "contacts_grid.png", "generated", "generated_contacts.png", "generated_clean_feet.png",
           "generated_clean_feet_fit.png", "generated.glb")

# A model small enough to train in minutes on 2 CPU cores (TEMOS's is 256 wide, 6 layers).
DEMO_MODEL = {"latent_dim": 64, "ff_size": 128, "num_layers": 2, "num_heads": 4, "dropout": 0.1}


@dataclass
class DemoSettings:
    motions: int = 128        # synthetic motions (KIT-ML ids from the bundled manifest)
    epochs: int = 60          # training epochs
    batch_size: int = 16
    lr: float = 1e-3
    eval_samples: int = 10    # samples per text for protocols (ii)/(iii)
    gen_seconds: float = 4.0  # length of the generated motion
    seed: int = 0
    model: dict = field(default_factory=lambda: dict(DEMO_MODEL))


def settings_for(motions=None, epochs=None, quick=False, seed=0) -> DemoSettings:
    """The default settings, or the CI ones with ``quick``; ``motions``/``epochs`` override."""
    s = DemoSettings(seed=seed)
    if quick:
        s.motions, s.epochs, s.eval_samples, s.gen_seconds = 16, 4, 2, 2.0
    if motions is not None:
        s.motions = int(motions)
    if epochs is not None:
        s.epochs = int(epochs)
    if s.motions < 4:
        raise ValueError(f"the demo needs at least 4 motions, got {s.motions}")
    if s.epochs < 1:
        raise ValueError(f"epochs must be >= 1, got {s.epochs}")
    return s


def prepare_folder(out_dir) -> Path:
    """Create the demo folder, or clear a previous demo's outputs in it.

    Raises InputError for a non-empty folder that no demo made (no marker file).
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists():
        raise InputError(out, "folder is not empty and was not made by `contactprep demo`; "
                              "choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUTS:
        p = out / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
    (out / MARKER).write_text("made by `contactprep demo`; rerunning the demo clears this folder\n")
    return out


def run_demo(out_dir=DEFAULT_OUT, *, motions=None, epochs=None, quick=False, seed=0,
             echo=print, progress=True) -> dict:
    """Run the seven stages in ``out_dir``; print each step, its time and its output.

    Returns a dict: ``out_dir``, ``steps`` (list of {name, seconds, output}), ``metrics_table``
    (Markdown text), ``metrics`` (path of metrics.md), ``metrics_json``, ``figure`` (PNG of
    labelled contacts), ``animation`` (GIF/MP4 of a generated motion), ``checkpoint``,
    ``generated_figure`` (PNG of the generated motion's predicted contacts), ``glb`` (3-D
    view of 7 evenly spaced frames of it, or None when trimesh is missing),
    ``clean_feet_figure`` (PNG of its feet before and after foot clean-up, or None without
    predicted contacts), ``clean_feet_fit_figure`` (the same after the fitted clean-up),
    ``seconds`` (total),
    ``results`` (evaluate's full result dict).
    """
    import torch

    s = settings_for(motions, epochs, quick, seed)
    out = prepare_folder(out_dir)
    # One thread: a small model gains little from more, and on a busy machine OpenMP
    # threads competing for cores made training 3x slower (measured).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run(out, s, echo, progress)
    finally:
        torch.set_num_threads(threads)


@dataclass
class _Demo:
    """What the seven steps share: the settings, the paths, and each step's results."""

    out: Path
    s: DemoSettings
    echo: object
    progress: bool
    steps: list = field(default_factory=list)
    shard_set: object = None
    checkpoint: Path | None = None
    results: dict | None = None
    metrics_md: Path | None = None
    metrics_json: Path | None = None
    plotted_id: str | None = None
    animation: Path | None = None
    glb: Path | None = None
    clean_figure: Path | None = None
    fit_figure: Path | None = None

    def path(self, name: str) -> Path:
        return self.out / name


def _synth(d: _Demo):
    from contactprep import synth

    synth.make_universe(d.path("universe"), n_motions=d.s.motions, seed=d.s.seed, progress=d.progress)
    return d.path("universe"), f"{d.s.motions} motions, SMPL-H body models, AMASS and KIT-ML files"


def _match(d: _Demo):
    from contactprep import match

    uni = d.path("universe")
    recs = match.match_all(uni / "kitml", uni / "amass", progress=d.progress)
    match.write_matches(d.path("matches.jsonl"), recs)
    n_ok = sum(r["status"] in match.MATCHED for r in recs)
    return d.path("matches.jsonl"), f"{n_ok} of {len(recs)} matched"


def _label(d: _Demo):
    from contactprep import label
    from contactprep.io.shards import open_shards

    uni = d.path("universe")
    summary = label.label_all(d.path("matches.jsonl"), uni / "kitml", uni / "amass",
                              uni / "body_models", d.path("shards"), workers=1,
                              progress=d.progress, quiet=not d.progress,
                              log=lambda msg: d.echo(f"      {msg}"))
    d.shard_set = open_shards(d.path("shards"))
    return d.path("shards"), f"{len(summary.labelled)} motions labelled"


def _train(d: _Demo):
    from contactprep import train

    s = d.s
    res = train.train(d.path("shards"), d.path("run"), epochs=s.epochs, batch_size=s.batch_size,
                      lr=s.lr, seed=s.seed, device="cpu", quiet=not d.progress,
                      model_config=s.model, log_every=5)
    d.checkpoint = Path(res["best"] or res["last"])
    return d.checkpoint, (f"{res['steps']} steps, {res['n_train']} train / {res['n_val']} val "
                          f"motions, model {s.model['num_layers']} layers x {s.model['latent_dim']}")


def _evaluate(d: _Demo):
    from contactprep import evaluate

    split = "test" if d.shard_set.split("test") else "val"
    d.results = evaluate.evaluate_checkpoint(d.checkpoint, d.shard_set, split=split,
                                             samples=d.s.eval_samples, seed=d.s.seed,
                                             progress=d.progress)
    d.metrics_md, d.metrics_json = evaluate.write_results(d.results, d.path("eval"))
    return d.metrics_md, f"{d.results['n_sequences']} {split} motions, {d.s.eval_samples} samples per text"


def _plot(d: _Demo):
    from contactprep import plots

    ids = d.shard_set.ids
    d.plotted_id = _walking_id(d.shard_set) or ids[0]
    plots.plot_contacts(d.shard_set[d.plotted_id], d.path("contacts.png"))
    grid = plots.pick_ids(ids, 4, seed=d.s.seed)
    plots.plot_contacts([d.shard_set[i] for i in grid], d.path("contacts_grid.png"))
    return d.path("contacts.png"), f"motion {d.plotted_id}; a grid of {len(grid)} in {d.path('contacts_grid.png')}"


def _generate(d: _Demo):
    import numpy as np

    from contactprep import footfit, generate, plots

    gen_dir, text = d.path("generated"), d.shard_set[d.plotted_id].texts[0]
    index = generate.generate_from_checkpoint(d.checkpoint, [text], gen_dir, samples=1,
                                              seconds=d.s.gen_seconds, seed=d.s.seed,
                                              progress=d.progress)
    entry = index["motions"][0]
    joints = np.load(gen_dir / entry["joints"], allow_pickle=False)
    probs = np.load(gen_dir / entry["contacts"], allow_pickle=False) if entry.get("contacts") else None
    plots.plot_contacts(plots.motion_plot_data(joints, probs, fps=index["fps"], title=text,
                                               ident="generated motion"),
                        d.path("generated_contacts.png"))
    if probs is not None:  # clean-up needs the predicted contacts
        d.clean_figure = plots.plot_clean_feet(joints, probs, d.path("generated_clean_feet.png"),
                                               fps=index["fps"], title=text)
        fitted = footfit.fit_clean(joints, probs, fps=index["fps"])
        d.fit_figure = plots.plot_clean_feet(joints, probs, d.path("generated_clean_feet_fit.png"),
                                             cleaned_mm=fitted, fps=index["fps"],
                                             title=f"{text} (fitted clean-up)")
    try:
        d.glb = plots.export_glb(joints, probs, d.path("generated.glb"),
                                 frames=f"0:{len(joints)}:{max(1, len(joints) // 6)}", spread=0.0)
    except ImportError:
        pass
    d.animation = gen_dir / entry["animation"] if entry.get("animation") else None
    return d.animation or gen_dir, f'"{text}"'


STEPS = (("synth", _synth), ("match", _match), ("label", _label), ("train", _train),
         ("evaluate", _evaluate), ("plot-contacts", _plot), ("generate", _generate))


def _run(out, s, echo, progress):
    d = _Demo(out, s, echo, progress)
    t_start = time.perf_counter()
    for n, (name, fn) in enumerate(STEPS, 1):
        echo(f"[{n}/{len(STEPS)}] {name} ...")
        t0 = time.perf_counter()
        where, note = fn(d)
        dt = time.perf_counter() - t0
        d.steps.append({"name": name, "seconds": dt, "output": str(where)})
        echo(f"[{n}/{len(STEPS)}] {name}: {dt:.1f} s{' - ' + note if note else ''} -> {where}")
    total = time.perf_counter() - t_start
    table = d.metrics_md.read_text(encoding="utf-8")
    _print_summary(d, table, total)
    return {"out_dir": str(out), "steps": d.steps, "metrics_table": table,
            "metrics": str(d.metrics_md), "metrics_json": str(d.metrics_json),
            "figure": str(d.path("contacts.png")), "generated_figure": str(d.path("generated_contacts.png")),
            "animation": _str(d.animation), "checkpoint": str(d.checkpoint), "glb": _str(d.glb),
            "clean_feet_figure": _str(d.clean_figure), "clean_feet_fit_figure": _str(d.fit_figure),
            "seconds": total, "results": d.results}


def _str(path):
    return None if path is None else str(path)


def _print_summary(d: _Demo, table: str, total: float) -> None:
    echo = d.echo
    echo("")
    echo(table.rstrip())
    echo("")
    echo(f"done in {total:.0f} s")
    echo(f"  figure:    {d.path('contacts.png')}")
    echo(f"  animation: {d.animation}")
    echo(f"  predicted contacts of the generated motion: {d.path('generated_contacts.png')}")
    echo(f"  feet before/after clean-up: {d.clean_figure or 'skipped (no predicted contacts)'}")
    echo(f"    and the fitted clean-up:  {d.fit_figure or 'skipped (no predicted contacts)'}")
    echo(f"  metrics:   {d.metrics_md}")
    echo(f"  3-D view:  {d.glb if d.glb else 'skipped (needs: pip install contactprep[glb])'}")


def _walking_id(shard_set):
    """The first labelled id whose description mentions walking (a clear Figure 4), or None."""
    for rid in shard_set.ids:
        texts = shard_set[rid].texts
        if texts and "walk" in texts[0].lower():
            return rid
    return None


__all__ = ["run_demo", "settings_for", "prepare_folder", "DemoSettings", "DEMO_MODEL"]
