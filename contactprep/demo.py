"""The whole pipeline on synthetic data, from nothing (``contactprep demo``).

Runs, with the library APIs a notebook would call, in this order:

1. ``synth.make_universe``      a small KIT-ML + AMASS + SMPL-H universe (with ground truth)
2. ``match.match_all``          KIT-ML <-> AMASS pairs -> ``matches.jsonl``
3. ``label.label_all``          HuMoR contacts -> HDF5 shards
4. ``train.train``              a small TEMOS + contact loss, on the CPU
5. ``evaluate.evaluate_checkpoint``  APE / AVE / CWV tables -> ``eval/metrics.md``
6. ``plots.plot_contacts``      the report's Figure 4 for labelled motions -> ``contacts.png``
7. ``generate.generate_from_checkpoint``  a motion from a sentence, with its animation, and
   ``plots.plot_clean_feet``: its feet before and after ``cleanup.clean_feet``

Everything goes under one folder (default ``contactprep-demo``). A folder that a previous
demo made (it holds a ``.contactprep-demo`` marker) is cleared first; any other non-empty
folder is refused, so the demo never deletes files it did not write.

Sizes: the default settings (128 motions, 60 epochs of a 2-layer model of width 64 at
learning rate 1e-3) take 56-80 s on 2 CPU cores (median 65 s, benchmarks/pipeline_timings.py),
well inside 5 minutes; ``quick=True`` (16 motions, 4 epochs, 2 evaluation samples) is the CI
setting, about 10 s.
TEMOS's own learning rate (1e-4) suits its 6-layer model; the tiny demo model learns
visibly faster at 1e-3 (validation loss 0.44 instead of 0.62 after 60 epochs). The model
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
           "generated.glb")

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
    view of 6 frames of it, or None when trimesh is missing), ``clean_feet_figure`` (PNG of
    its feet before and after foot clean-up, or None without predicted contacts),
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


def _run(out, s, echo, progress):
    import numpy as np

    from contactprep import evaluate, generate, label, match, plots, synth, train
    from contactprep.io.shards import open_shards

    steps: list[dict] = []
    t_start = time.perf_counter()
    quiet = not progress

    def step(n, name, fn):
        echo(f"[{n}/7] {name} ...")
        t0 = time.perf_counter()
        result, where, note = fn()
        dt = time.perf_counter() - t0
        steps.append({"name": name, "seconds": dt, "output": str(where)})
        echo(f"[{n}/7] {name}: {dt:.1f} s{' - ' + note if note else ''} -> {where}")
        return result

    # 1. synthetic universe ------------------------------------------------------------
    uni = out / "universe"

    def do_synth():
        summary = synth.make_universe(uni, n_motions=s.motions, seed=s.seed, progress=progress)
        return summary, uni, f"{s.motions} motions, SMPL-H body models, AMASS and KIT-ML files"
    step(1, "synth", do_synth)

    # 2. match ---------------------------------------------------------------------------
    matches_path = out / "matches.jsonl"

    def do_match():
        recs = match.match_all(uni / "kitml", uni / "amass", progress=progress)
        match.write_matches(matches_path, recs)
        n_ok = sum(r["status"] in match.MATCHED for r in recs)
        return recs, matches_path, f"{n_ok} of {len(recs)} matched"
    step(2, "match", do_match)

    # 3. label ---------------------------------------------------------------------------
    shards_dir = out / "shards"

    def do_label():
        summary = label.label_all(matches_path, uni / "kitml", uni / "amass", uni / "body_models",
                                  shards_dir, workers=1, progress=progress, quiet=quiet,
                                  log=lambda msg: echo(f"      {msg}"))
        return summary, shards_dir, f"{len(summary.labelled)} motions labelled"
    step(3, "label", do_label)
    shard_set = open_shards(shards_dir)

    # 4. train ---------------------------------------------------------------------------
    run_dir = out / "run"

    def do_train():
        res = train.train(shards_dir, run_dir, epochs=s.epochs, batch_size=s.batch_size,
                          lr=s.lr, seed=s.seed, device="cpu", quiet=quiet, model_config=s.model,
                          log_every=5)
        ckpt = res["best"] or res["last"]
        note = (f"{res['steps']} steps, {res['n_train']} train / {res['n_val']} val motions, "
                f"model {s.model['num_layers']} layers x {s.model['latent_dim']}")
        return res, ckpt, note
    train_res = step(4, "train", do_train)
    checkpoint = Path(train_res["best"] or train_res["last"])

    # 5. evaluate ------------------------------------------------------------------------
    eval_dir = out / "eval"

    def do_evaluate():
        split = "test" if shard_set.split("test") else "val"
        res = evaluate.evaluate_checkpoint(checkpoint, shard_set, split=split,
                                           samples=s.eval_samples, seed=s.seed,
                                           progress=progress)
        md, js = evaluate.write_results(res, eval_dir)
        return (res, md, js), md, (f"{res['n_sequences']} {split} motions, "
                                   f"{s.eval_samples} samples per text")
    eval_res, metrics_md, metrics_json = step(5, "evaluate", do_evaluate)

    # 6. plot-contacts -------------------------------------------------------------------
    figure = out / "contacts.png"

    def do_plot():
        ids = shard_set.ids
        first = _walking_id(shard_set) or ids[0]
        plots.plot_contacts(shard_set[first], figure)
        grid = plots.pick_ids(ids, 4, seed=s.seed)
        plots.plot_contacts([shard_set[i] for i in grid], out / "contacts_grid.png")
        note = f"motion {first}; a grid of {len(grid)} in {out / 'contacts_grid.png'}"
        return first, figure, note
    plotted_id = step(6, "plot-contacts", do_plot)

    # 7. generate ------------------------------------------------------------------------
    gen_dir = out / "generated"
    text = shard_set[plotted_id].texts[0]

    def do_generate():
        index = generate.generate_from_checkpoint(checkpoint, [text], gen_dir, samples=1,
                                                  seconds=s.gen_seconds, seed=s.seed,
                                                  progress=progress)
        entry = index["motions"][0]
        joints = np.load(gen_dir / entry["joints"], allow_pickle=False)
        probs = (np.load(gen_dir / entry["contacts"], allow_pickle=False)
                 if entry.get("contacts") else None)
        plots.plot_contacts(plots.motion_plot_data(joints, probs, fps=index["fps"], title=text,
                                                   ident="generated motion"),
                            out / "generated_contacts.png")
        clean_fig = None
        if probs is not None:  # clean-up needs the predicted contacts
            clean_fig = plots.plot_clean_feet(joints, probs, out / "generated_clean_feet.png",
                                              fps=index["fps"], title=text)
        glb = None
        try:
            glb = plots.export_glb(joints, probs, out / "generated.glb",
                                   frames=f"0:{len(joints)}:{max(1, len(joints) // 6)}",
                                   spread=0.0)
        except ImportError:
            pass
        anim = gen_dir / entry["animation"] if entry.get("animation") else None
        return (anim, glb, clean_fig), anim or gen_dir, f'"{text}"'
    animation, glb, clean_figure = step(7, "generate", do_generate)

    total = time.perf_counter() - t_start
    table = metrics_md.read_text(encoding="utf-8")
    echo("")
    echo(table.rstrip())
    echo("")
    echo(f"done in {total:.0f} s")
    echo(f"  figure:    {figure}")
    echo(f"  animation: {animation}")
    echo(f"  predicted contacts of the generated motion: {out / 'generated_contacts.png'}")
    echo(f"  feet before/after clean-up: {clean_figure or 'skipped (no predicted contacts)'}")
    echo(f"  metrics:   {metrics_md}")
    echo(f"  3-D view:  {glb if glb else 'skipped (needs: pip install contactprep[glb])'}")
    return {"out_dir": str(out), "steps": steps, "metrics_table": table,
            "metrics": str(metrics_md), "metrics_json": str(metrics_json),
            "figure": str(figure), "generated_figure": str(out / "generated_contacts.png"),
            "animation": None if animation is None else str(animation),
            "checkpoint": str(checkpoint), "glb": None if glb is None else str(glb),
            "clean_feet_figure": None if clean_figure is None else str(clean_figure),
            "seconds": total, "results": eval_res}


def _walking_id(shard_set):
    """The first labelled id whose description mentions walking (a clear Figure 4), or None."""
    for rid in shard_set.ids:
        texts = shard_set[rid].texts
        if texts and "walk" in texts[0].lower():
            return rid
    return None


__all__ = ["run_demo", "settings_for", "prepare_folder", "DemoSettings", "DEMO_MODEL"]
