"""`contactprep demo --quick` end to end: synth -> ... -> generate, from nothing."""
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from contactprep import demo, evaluate, footfit, generate, plots, train
from contactprep.cli.demo import command as demo_cli
from contactprep.demo import MARKER, _Demo, prepare_folder, settings_for
from contactprep.io import InputError
from test_plots import make_record, standing_joints

STAGES = ("synth", "match", "label", "train", "evaluate", "plot-contacts", "generate")


def test_demo_quick_end_to_end(tmp_path):
    out = tmp_path / "demo"
    res = CliRunner().invoke(demo_cli, ["--out", str(out), "--quick", "--quiet"])
    assert res.exit_code == 0, res.output + repr(res.exception)
    text = res.output
    # every stage announced in order, with its time and output
    done = re.findall(r"^\[(\d)/7\] ([a-z-]+): (\d+\.\d) s .*-> (.+)$", text, flags=re.M)
    assert [(int(n), name) for n, name, _, _ in done] == list(enumerate(STAGES, start=1))
    # the metrics table, printed and saved
    metrics = out / "eval" / "metrics.md"
    table = metrics.read_text()
    for block in ("Average Positional Error (m)", "Average Variance Error (m)",
                  "Contact Weighted Velocity (m/s)"):
        assert block in table and block in text
    assert re.search(r"^\| \(iii\) \| \d+\.\d{3} \|", table, flags=re.M)
    # the figure and the animation exist, are non-empty, and their paths are printed
    figure = out / "contacts.png"
    assert figure.read_bytes().startswith(b"\x89PNG") and figure.stat().st_size > 10_000
    m = re.search(r"^  animation: (.+)$", text, flags=re.M)
    animation = Path(m.group(1))  # absolute: --out was
    assert animation.suffix in (".gif", ".mp4") and animation.stat().st_size > 1000
    assert animation.parent == out / "generated"
    assert re.search(rf"^  figure: +{re.escape(str(figure))}$", text, flags=re.M)
    assert (out / "run" / "best.pt").stat().st_size > 0
    assert (out / "generated_contacts.png").stat().st_size > 0
    clean = out / "generated_clean_feet.png"
    assert clean.read_bytes().startswith(b"\x89PNG")
    assert re.search(rf"^  feet before/after clean-up: {re.escape(str(clean))}$", text, flags=re.M)
    fitted = out / "generated_clean_feet_fit.png"
    assert fitted.read_bytes().startswith(b"\x89PNG")
    assert re.search(rf"^    and the fitted clean-up:  {re.escape(str(fitted))}$", text, flags=re.M)


def test_prepare_folder_clears_only_a_demo_folder(tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    with pytest.raises(InputError, match="not made by `contactprep demo`"):
        prepare_folder(foreign)
    assert (foreign / "thesis.tex").read_text() == "precious"

    demo = prepare_folder(tmp_path / "demo")
    (demo / "shards").mkdir()
    (demo / "shards" / "old.h5").write_bytes(b"x")
    (demo / "contacts.png").write_bytes(b"x")
    (demo / "notes.txt").write_text("kept")  # not a demo output: left alone
    prepare_folder(demo)
    assert sorted(p.name for p in demo.iterdir()) == sorted([MARKER, "notes.txt"])


def test_an_unwritable_out_is_a_message(tmp_path):
    (tmp_path / "afile").write_text("")
    r = CliRunner().invoke(demo_cli, ["--quick", "--quiet", "--out", str(tmp_path / "afile" / "sub")])
    assert r.exit_code == 1 and r.output.startswith("Error: cannot write ") and "Not a directory" in r.output


def test_settings():
    assert (settings_for().motions, settings_for().epochs) == (128, 60)
    q = settings_for(quick=True)
    assert (q.motions, q.epochs, q.eval_samples) == (16, 4, 2)
    assert settings_for(quick=True, motions=8, epochs=2).motions == 8
    with pytest.raises(ValueError, match="at least 4 motions"):
        settings_for(motions=3)


# ---------------------------------------------------------------- edges a wrong version passed (demo)
class FakeShards:
    """open_shards' interface as the demo uses it: ids, [id], split(name)."""

    def __init__(self, texts, test=()):
        self.recs = {f"{i:05d}": make_record(ident=f"{i:05d}", T=20, seed=i,
                                             texts=t if isinstance(t, tuple) else (t,))
                     for i, t in enumerate(texts)}
        self.ids = sorted(self.recs)
        self.test = list(test)

    def __getitem__(self, rid):
        return self.recs[rid]

    def split(self, name):
        return self.test if name == "test" else [i for i in self.ids if i not in self.test]


# 00001 is the first whose first description mentions walking (in any case)
TEXTS = ("a person jumps", ("A man Walks in a circle", "someone turns"), "someone waves",
         "a person sits", "a man kicks", "a person walks back")


def _demo(tmp_path, shards=None, **kw):
    return _Demo(tmp_path, settings_for(quick=True), lambda *a: None, False,
                 shard_set=shards or FakeShards(TEXTS), **kw)


@pytest.fixture
def plot_calls(monkeypatch):
    """plot_contacts / plot_clean_feet recorded instead of drawn."""
    calls = []

    def record(name):
        def call(*a, **kw):
            calls.append((name, a, kw))
            return a[-1]
        return call

    monkeypatch.setattr(plots, "plot_contacts", record("contacts"))
    monkeypatch.setattr(plots, "plot_clean_feet", record("clean_feet"))
    return calls


def test_plot_step_draws_the_first_walking_motion_and_a_grid_of_four(tmp_path, plot_calls):
    """Catches the promised contacts_grid.png not drawn, and "walk" looked for case-sensitively
    or in another description than the first."""
    d = _demo(tmp_path)
    where, _ = demo._plot(d)
    assert where == tmp_path / "contacts.png" and d.plotted_id == "00001"
    (_, one, _), (_, grid, _) = plot_calls
    assert one == (d.shard_set["00001"], tmp_path / "contacts.png")
    assert grid[1] == tmp_path / "contacts_grid.png"
    ids = [r.id for r in grid[0]]
    assert len(set(ids)) == 4 and ids == sorted(ids) and set(ids) <= set(d.shard_set.ids)


@pytest.fixture
def fake_generation(monkeypatch):
    """generate_from_checkpoint writing a 25-frame walk whose left heel is predicted planted;
    returns the texts it was asked for."""
    asked = []

    def fake(ckpt, texts, out_dir, **kw):
        asked.append(list(texts))
        out_dir.mkdir(parents=True, exist_ok=True)
        p = np.tile([0.9, 0.1, 0.2, 0.1], (25, 1)).astype(np.float32)
        np.save(out_dir / "000_s0.joints.npy", standing_joints(T=25))
        np.save(out_dir / "000_s0.contacts.npy", p)
        return {"fps": 12.5, "motions": [{"joints": "000_s0.joints.npy",
                                          "contacts": "000_s0.contacts.npy", "animation": None}]}

    monkeypatch.setattr(generate, "generate_from_checkpoint", fake)
    return asked


def test_generate_step_writes_the_glb_with_the_predicted_contacts(tmp_path, plot_calls, fake_generation):
    """Catches the GLB step skipped, or exported without the predicted contacts, and a
    sentence other than the plotted motion's first description generated."""
    trimesh = pytest.importorskip("trimesh", reason="GLB export is the optional [glb] extra")
    d = _demo(tmp_path)
    d.plotted_id = "00001"
    demo._generate(d)
    assert d.glb == tmp_path / "generated.glb"
    names = set(trimesh.load(d.glb).geometry)
    frames = sorted(n[:10] for n in names if n.endswith("_bones"))
    assert frames[0] == "frame00000" and len(frames) >= 6
    # the left heel (p 0.9) is red in every frame drawn, the other three feet blue
    assert names == {f"{f}_{part}" for f in frames for part in ("bones", "feet_contact", "feet_free")} | {"floor"}
    assert d.clean_figure == tmp_path / "generated_clean_feet.png"
    assert d.fit_figure == tmp_path / "generated_clean_feet_fit.png"
    assert [c[0] for c in plot_calls] == ["contacts", "clean_feet", "clean_feet"]
    # The pinned figure cleans by itself; the fitted one is drawn with fit_clean's motion.
    (_, pinned_args, pinned_kw), (_, fit_args, fit_kw) = plot_calls[1:]
    assert pinned_kw.get("cleaned_mm") is None
    raw, probs = np.load(tmp_path / "generated" / "000_s0.joints.npy"), fit_args[1]
    np.testing.assert_array_equal(fit_kw["cleaned_mm"], footfit.fit_clean(raw, probs, fps=12.5))
    assert not np.array_equal(fit_kw["cleaned_mm"], raw)  # the planted left heel was moved
    assert fake_generation == [["A man Walks in a circle"]]


def test_generate_step_passes_on_glb_errors_other_than_a_missing_trimesh(tmp_path, plot_calls,
                                                                        fake_generation, monkeypatch):
    """Catches ``except ImportError`` widened so that a broken export is silently skipped."""
    def broken(*a, **kw):
        raise ValueError("boom")

    monkeypatch.setattr(plots, "export_glb", broken)
    with pytest.raises(ValueError, match="boom"):
        demo._generate(_demo(tmp_path, plotted_id="00001"))

    def missing(*a, **kw):
        raise ImportError("no trimesh")

    monkeypatch.setattr(plots, "export_glb", missing)
    d = _demo(tmp_path, plotted_id="00001")
    demo._generate(d)
    assert d.glb is None


@pytest.mark.parametrize("test_ids,split", [(("00002",), "test"), ((), "val")])
def test_evaluate_step_uses_the_test_split_when_there_is_one(tmp_path, monkeypatch, test_ids, split):
    """Catches the evaluation always run on the validation split."""
    seen = {}

    def fake_eval(ckpt, shard_set, **kw):
        seen.update(kw, ckpt=ckpt)
        return {"n_sequences": 1}

    monkeypatch.setattr(evaluate, "evaluate_checkpoint", fake_eval)
    monkeypatch.setattr(evaluate, "write_results", lambda res, out: (out / "metrics.md", out / "metrics.json"))
    d = _demo(tmp_path, FakeShards(TEXTS, test=test_ids), checkpoint=tmp_path / "best.pt")
    _, note = demo._evaluate(d)
    assert seen["split"] == split and seen["samples"] == 2 and seen["ckpt"] == tmp_path / "best.pt"
    assert note == f"1 {split} motions, 2 samples per text"


def test_train_step_keeps_the_best_checkpoint_and_falls_back_to_the_last(tmp_path, monkeypatch):
    """Catches the last checkpoint evaluated although a best one was kept."""
    result = {"best": str(tmp_path / "run" / "best.pt"), "last": str(tmp_path / "run" / "last.pt"),
              "steps": 4, "n_train": 12, "n_val": 4}
    monkeypatch.setattr(train, "train", lambda *a, **kw: dict(result))
    d = _demo(tmp_path)
    demo._train(d)
    assert d.checkpoint == tmp_path / "run" / "best.pt"
    result["best"] = None
    demo._train(d)
    assert d.checkpoint == tmp_path / "run" / "last.pt"


def test_run_demo_trains_on_one_thread_and_restores_the_count(tmp_path, monkeypatch):
    """Catches the caller's torch thread count left at 1 after the demo (or after a failure)."""
    before = torch.get_num_threads()
    inside = []

    def fake_run(out, s, echo, progress):
        inside.append(torch.get_num_threads())
        if len(inside) == 2:
            raise RuntimeError("stage failed")
        return {}

    monkeypatch.setattr(demo, "_run", fake_run)
    try:
        torch.set_num_threads(2)
        demo.run_demo(tmp_path / "d", quick=True, echo=lambda *a: None)
        assert torch.get_num_threads() == 2
        with pytest.raises(RuntimeError):
            demo.run_demo(tmp_path / "d", quick=True, echo=lambda *a: None)
        assert torch.get_num_threads() == 2 and inside == [1, 1]
    finally:
        torch.set_num_threads(before)


def test_a_symlinked_output_is_unlinked_and_its_target_kept(tmp_path):
    """Catches rmtree on a symlinked output (an OSError on a rerun, or the user's files gone)."""
    mine = tmp_path / "my_shards"
    mine.mkdir()
    (mine / "precious.h5").write_bytes(b"x")
    d = prepare_folder(tmp_path / "demo")
    (d / "shards").symlink_to(mine, target_is_directory=True)
    prepare_folder(d)
    assert not (d / "shards").exists() and not (d / "shards").is_symlink()
    assert (mine / "precious.h5").read_bytes() == b"x"


def test_settings_refuse_zero_epochs():
    """Catches ``epochs >= 1`` weakened to ``>= 0``."""
    with pytest.raises(ValueError, match="epochs must be >= 1, got 0"):
        settings_for(epochs=0)
    assert settings_for(epochs=1).epochs == 1
