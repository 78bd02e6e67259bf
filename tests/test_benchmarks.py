"""The benchmark scripts of this session's sections in BENCHMARKS.md run, in their smallest
settings, and print what their sections quote (a figure per line, the closing key=value).

Timing and quality figures themselves are not asserted here: they come from full runs on
a stated machine (BENCHMARKS.md). These runs keep the scripts from rotting."""
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_script(name, *args, timeout=300, env=None):
    env = dict(os.environ, OMP_NUM_THREADS="1", **(env or {}))
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / name), *args], cwd=ROOT,
                         env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, res.stdout + res.stderr
    return res.stdout


def _load_bench(name):
    spec = importlib.util.spec_from_file_location(f"{name}_bench", ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def table(out, first, row_names):
    """A markdown table the script printed: {row name: {column: cell}}, the header row the
    one whose first cell is ``first``, the rows those whose first cell matches ``row_names``."""
    header = re.search(rf"^\| {first} \| (.*) \|$", out, re.M).group(1).split(" | ")
    return {m.group(1): dict(zip(header, m.group(2).split(" | "), strict=True))
            for m in re.finditer(rf"^\| ({row_names}) \| (.*) \|$", out, re.M)}


def test_eval_protocols_quick():
    out = run_script("eval_protocols.py", "--quick")
    rows = [m.groups() for m in re.finditer(r"^\| \((i|ii|iii)\) \| (APE_\w+|AVE_\w+) \| "
                                             r"([0-9.]+) \| ([0-9.]+) \|", out, re.M)]
    assert len(rows) == 24  # 3 rows x 8 metrics, each scored under both protocols
    assert re.search(r"^max_gap=[0-9.]+$", out, re.M)


def test_contact_weight_quick():
    out = run_script("contact_weight.py", "--quick")
    rows = table(out, "weight", r"[0-9.e-]+")
    assert set(rows) == {"0", "0.1"}
    zero, weighted = rows["0"], rows["0.1"]
    assert zero["bce_text"] == "nan" and zero["contact_share"] == "0"  # plain TEMOS
    assert 0 < float(weighted["bce_motion"]) < 1 and float(weighted["contact_share"]) > 0
    bar = float(re.search(r"channel means: ([0-9.]+)", out).group(1))
    assert 0.3 < bar < 0.7  # ln 2 is the most a channel can cost


def test_pipeline_timings_quick():
    out = run_script("pipeline_timings.py", "--quick")
    for stage in ("synth --motions 100", "match, 107 ids, NaN/Inf scan",
                  "match, 107 ids, --header-only", "demo --quick"):
        assert re.search(rf"^{re.escape(stage)}.* median +[0-9.]+ s wall", out, re.M), out


def test_train_epoch_cpu_smoke():
    out = run_script("train_epoch.py", "--device", "cpu", "--motions", "16", "--warmup", "1",
                     "--tiny")
    assert re.search(r"^\(a\) fast +epoch +[0-9.]+ s, 1 steps", out, re.M), out
    assert re.search(r"^\(b\) reference +epoch +[0-9.]+ s, 1 steps", out, re.M), out
    assert re.search(r"^speed-up \(a\)/\(b\): [0-9.]+x$", out, re.M)
    assert re.search(r"^train_epoch_s=[0-9.]+$", out, re.M)


def test_contact_effect_quick():
    out = run_script("contact_effect.py", "--quick")
    rows = table(out, "config", "plain|normalised")
    assert set(rows) == {"plain", "normalised"}
    plain, default = rows["plain"], rows["normalised"]
    assert plain["f1"] == "nan" and 0 <= float(default["f1"]) <= 1  # no head on plain TEMOS
    for p in ("i", "ii", "iii"):
        assert float(plain[f"cwv_{p}"]) > 0 and float(default[f"ape_{p}"]) > 0
    for row in (plain, default):
        # CWV (ii) is the mean over the test motions, so it lies between its two kind groups'.
        lo, hi = sorted((float(row["cwv_loco"]), float(row["cwv_inplace"])))
        assert lo - 1e-3 <= float(row["cwv_ii"]) <= hi + 1e-3 and lo > 0
        assert float(row["travel_loco"]) > 0 and float(row["drift"]) >= 0
    assert plain["cwv_clean"] == "nan"  # nothing to clean with
    assert float(default["cwv_clean"]) > 0 and float(default["ape_clean"]) > 0
    ratio = float(re.search(r"^cwv_ratio=([0-9.]+)$", out.strip().splitlines()[-1]).group(1))
    assert ratio == pytest.approx(float(default["cwv_ii"]) / float(plain["cwv_ii"]), rel=0.02)


def test_scale_quick():
    """The scale script's points, fits and --part halves: the two halves of a 2-job array
    label every motion and frame of the whole, once."""
    out = run_script("scale.py", "--quick", timeout=600)
    cover = next(ln for ln in out.splitlines() if ln.startswith("parts cover:"))
    motions, frames = cover.removeprefix("parts cover: ").split(" motions, ")
    for side in (motions, frames.removesuffix(" frames")):
        parts, whole = side.split(" = ")
        assert sum(int(x) for x in parts.split(" + ")) == int(whole) > 0
    assert float(out.strip().splitlines()[-1].split("=")[1]) > 0  # label_frames_per_s_2w
    assert "train step: seconds = " in out


def test_shard_codec_quick():
    """Our coder's rewrite equals label's bytes, and worker-side zlib level 1 chunks are what
    HDF5's gzip 1 + shuffle filters make (the same size)."""
    out = run_script("shard_codec.py", "--quick", timeout=600)
    assert "our rewrite equals label's bytes: True" in out
    rows = dict(re.findall(r"^\| ([\w+@]+) \| ([0-9.]+) \|", out, re.M))
    assert set(rows) == {"ours", "zlib1+shuffle@workers", "gzip1+shuffle", "lzf+shuffle"}
    assert rows["zlib1+shuffle@workers"] == rows["gzip1+shuffle"]
    assert re.search(r"^codec_label_gain_pct=-?[0-9.]+$", out.strip().splitlines()[-1])


def test_humor_side_by_side_quick(tmp_path):
    """The harness around HuMoR's script, with a stand-in for the script (tests may not
    depend on a HuMoR checkout): it is called with HuMoR's arguments, from HuMoR's layout,
    once per round, on the sampled sequences only, and the ratio is the medians'."""
    fake = tmp_path / "humor" / "humor" / "scripts" / "process_amass_data.py"
    fake.parent.mkdir(parents=True)
    fake.write_text(
        "import argparse, glob, os, sys\n"
        "import viz.utils  # the harness's stub: HuMoR's script imports it at the top\n"
        "ap = argparse.ArgumentParser()\n"
        "for a in ('--amass-root', '--out', '--smplh-root'): ap.add_argument(a)\n"
        "ap.add_argument('--datasets', nargs='+')\n"
        "c = ap.parse_args()\n"
        "assert os.path.isdir(os.path.join(c.smplh_root, 'male'))\n"
        "for d in c.datasets:\n"
        "    for f in glob.glob(os.path.join(c.amass_root, d, '*', '*_poses.npz')):\n"
        "        o = os.path.join(c.out, d, *f.split(os.sep)[-2:])\n"
        "        os.makedirs(os.path.dirname(o), exist_ok=True)\n"
        "        open(o[:-4] + '_1_frames_30_fps.npz', 'wb').close()\n"
        "with open(os.path.join(c.out, '..', 'calls.txt'), 'a') as fh:\n"
        "    fh.write(' '.join(sorted(c.datasets)) + '\\n')\n")
    # HuMoR's own script needs scikit-learn and opencv, which the harness checks for first;
    # the stand-in needs neither, so empty modules of those names satisfy the check.
    stubs = tmp_path / "stubs"
    (stubs / "sklearn").mkdir(parents=True)
    (stubs / "sklearn" / "__init__.py").write_text("")
    (stubs / "cv2.py").write_text("")
    path = os.pathsep.join([str(stubs)] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    out = run_script("humor_side_by_side.py", "--humor", str(tmp_path / "humor"), "--quick",
                     "--work", str(tmp_path / "w"), env={"PYTHONPATH": path})
    m = re.search(r"^\S+, \d+ CPUs, load [0-9.]+; ours: 300 motions, (\d+) AMASS frames; "
                  r"HuMoR: 60 of them, (\d+) frames$", out, re.M)
    assert m and 0 < int(m.group(2)) < int(m.group(1)), out
    assert len(list((tmp_path / "w" / "humor_out").rglob("*.npz"))) == 60
    assert (tmp_path / "w" / "calls.txt").read_text().count("\n") == 1  # --quick: 1 round
    rates = re.search(r"^ours \(--workers 2\): ([0-9,]+), ([0-9,]+) frames/s, median ([0-9,]+); "
                      r"HuMoR's script: ([0-9,]+), median ([0-9,]+)$", out, re.M)
    assert rates, out
    ours_a, ours_b, ours_med, humor, humor_med = (int(g.replace(",", "")) for g in rates.groups())
    assert abs(ours_med - (ours_a + ours_b) / 2) <= 1  # the median of two, as printed
    ratio = float(re.search(r"^humor_ratio=([0-9.]+)$", out.strip().splitlines()[-1]).group(1))
    assert ratio == pytest.approx(ours_med / humor_med, rel=0.01)


def test_train_small_quick_against_itself():
    """Racing this checkout against itself: both trees' runs timed, and the same checkpoints."""
    out = run_script("train_small.py", "--quick", "--against", str(ROOT))
    for tree in ("this", "against"):
        assert re.search(rf"^  {tree} +.*: median +[0-9.]+ s wall", out, re.M), out
    assert "same checkpoints: yes" in out and re.search(r"^train_small_s=[0-9.]+$", out, re.M)


def test_synth_speed_quick():
    out = run_script("synth_speed.py", "--quick")
    assert re.search(r"^this \(.*\): median [0-9,]+ frames/s \(min [0-9,]+, max [0-9,]+\)$", out, re.M), out
    assert re.search(r"^synth_frames_per_s=[0-9]+$", out, re.M)


def test_clean_feet_branches_reads_both_branches_of_a_trained_model(tmp_path):
    """``clean_feet.py --branches``: a row per travelling train/val motion (walks here, about 1 m/s
    for 2-3 s; standing and jumping in place are skipped), each branch with its distance and
    its two floors, the floor never above the grounded one (that bound only narrows the
    clean-ups), both within [0, 1]; the text draws seeded, so a rerun repeats them; one
    motion's rows equal what the model and ``cleanup`` give here directly (the reconstruction
    de-normalised, the draw seeded by the id: a swap of the branches shows in their
    distances); a model with no contact head is refused by name."""
    from test_train import make_records, run, tiny_text_encoder

    bench = _load_bench("clean_feet")
    recs = make_records(4, seed=4, min_frames=200, max_frames=300)
    text = tiny_text_encoder(tmp_path / "text")
    run(recs, tmp_path / "c", text, max_steps=2)
    rows = bench.branches(tmp_path / "c" / "last.pt", recs)
    travelling = [r for r in recs.values() if r.texts[0] in ("a person walks forward", "a person walks backwards")]
    assert sorted(r["id"] for r in rows) == sorted(r.id for r in travelling)
    for row in rows:
        assert row["travel"] >= 1.0 and {row["split"]} <= {"train", "val"}
        for b in ("motion", "text"):
            floor, grounded = row[b]["floors"]
            assert 0.0 <= floor <= grounded + 1e-9 <= 1.0 + 1e-9, (row["id"], b, floor, grounded)
            assert row[b]["travel"] >= 0 and 0 <= row[b]["contact"] <= 1
    again = bench.branches(tmp_path / "c" / "last.pt", recs)
    assert [(r["description"], r["text"]) for r in again] == [(r["description"], r["text"]) for r in rows]
    # One motion rebuilt here: the reconstruction de-normalised, the draw seeded by its id.
    import zlib

    import torch

    from contactprep import cleanup
    from contactprep.data import load_motions
    from contactprep.features import features_to_joints
    from contactprep.model.checkpoint import load_checkpoint

    model, _ = load_checkpoint(tmp_path / "c" / "last.pt")
    item = next(it for its in load_motions(recs).splits.values() for it in its if it.id == rows[0]["id"])
    mask = torch.ones(1, item.n_frames, dtype=torch.bool)
    with torch.no_grad():
        mu, _ = model.encode_motion(((item.feats - model.feature_mean) / model.feature_std)[None], mask)
        f, c = model.decode(mu, mask)
        rec = features_to_joints(f * model.feature_std + model.feature_mean)[0], torch.sigmoid(c[0])
        f, c = model.sample([item.texts[0]], [item.n_frames],
                            generator=torch.Generator().manual_seed(zlib.crc32(item.id.encode())))
        txt = features_to_joints(f)[0], torch.sigmoid(c[0])
    for name, (j, pr) in (("motion", rec), ("text", txt)):
        j, pr = j.numpy().astype(np.float64), pr.numpy().astype(np.float64)
        raw = cleanup.contact_weighted_speed(j, pr, 12.5).sum()
        want = tuple(cleanup.slide_floor(j, pr, fps=12.5, ceiling=g).sum() / raw for g in (False, True))
        assert rows[0][name]["floors"] == pytest.approx(want, rel=1e-9, abs=1e-12), name
        assert rows[0][name]["contact"] == float(np.mean(pr >= 0.5))
        assert rows[0][name]["travel"] == pytest.approx(
            np.linalg.norm(np.diff(j[:, 0, [0, 2]], axis=0), axis=-1).sum() / 1000, rel=1e-12)
    run(recs, tmp_path / "p", text, max_steps=1, contact_weight=0.0)
    with pytest.raises(SystemExit, match="no contact head"):
        bench.branches(tmp_path / "p" / "last.pt", recs)


def test_clean_feet_generated_fit_prints_both_clean_ups_and_a_summary(tmp_path):
    """``clean_feet.py --generated G --fit``: each motion's line has the fitted clean-up's cws
    as ``footfit.fit_clean`` gives it here, and the last line sums up both clean-ups."""
    import numpy as np

    from contactprep.cleanup import clean_feet, cleanup_effect
    from contactprep.footfit import fit_clean
    from test_cleanup import sliding_motion

    want, binary, lift, fit_lift = {}, {}, {}, {}
    for name, slide in (("a", 6.0), ("b", 3.0)):
        j, p = sliding_motion(slide=slide)
        np.save(tmp_path / f"{name}.raw_joints.npy", j.astype(np.float32))
        np.save(tmp_path / f"{name}.contacts.npy", p.astype(np.float32))
        j, p = j.astype(np.float32).astype(np.float64), p.astype(np.float32)
        fitted = fit_clean(j, p)
        want[name] = cleanup_effect(j, fitted, p, 12.5)["slide_ratio"]
        fit_lift[name] = (fitted[:, [14, 19, 15, 20], 1] - j[:, [14, 19, 15, 20], 1])[p >= 0.5].max()
        on = (p >= 0.5).astype(np.float64)  # the binary reading: frames in contact weigh 1
        binary[name] = cleanup_effect(j, clean_feet(j, p), on, 12.5)["slide_ratio"]
        rise = clean_feet(j, p)[:, [14, 19, 15, 20], 1] - j[:, [14, 19, 15, 20], 1]  # FOOT_JOINTS order
        lift[name] = rise[p >= 0.5].max()
        assert not np.isclose(binary[name], cleanup_effect(j, clean_feet(j, p), p, 12.5)["slide_ratio"])
    out = run_script("clean_feet.py", "--generated", str(tmp_path), "--fit")
    lines = out.strip().splitlines()
    for name, ratio in want.items():
        line = next(ln for ln in lines if ln.startswith(name + " "))
        assert f"| fit cws {ratio:6.3f}" in line, line
        assert f"  lift {fit_lift[name]:5.1f} mm  jerk" in line, line
        assert f" binary {binary[name]:6.3f} " in line, line
        assert f" lift {lift[name]:5.1f} mm" in line, line
    m = re.match(r"^2 motions: cws pinned median [0-9.]+ \([0-9.]+-[0-9.]+\), fitted ([0-9.]+) "
                 r"\(([0-9.]+)-([0-9.]+)\); fitted <= 0.2 on ([0-2]), pinned on [0-2]; fit: [0-9.]+ s "
                 r"in all, median [0-9.]+ s \([0-9.]+-[0-9.]+\) a motion$", lines[-2])
    assert m, lines[-2]
    together = re.match(r"^solved together \(fit_clean_many\): [0-9.]+ s, [0-9.]+x faster than one at a "
                        r"time; the same motions to ([0-9.e-]+) mm$", lines[-1])
    assert together and float(together.group(1)) < 0.05, lines[-1]
    got = [float(g) for g in m.groups()[:3]]
    assert got == [round(float(np.median(list(want.values()))), 3), round(min(want.values()), 3),
                   round(max(want.values()), 3)]
    assert int(m.group(4)) == sum(r <= 0.2 for r in want.values())


def test_clean_feet_shifted_compares_each_clean_up_with_itself_moved_along_the_floor(tmp_path):
    """``clean_feet.py --generated G --shifted``: per motion and clean-up the largest joint
    difference between the motion cleaned where it is and cleaned 1.2 m away (moved back), as
    computed here, then a summary line per clean-up."""
    import numpy as np

    from contactprep.cleanup import clean_feet
    from contactprep.footfit import fit_clean_many
    from test_symmetry import walk

    j, p = walk(T=30)
    j, p = j.astype(np.float32), p.astype(np.float32)
    np.save(tmp_path / "w.raw_joints.npy", j)
    np.save(tmp_path / "w.contacts.npy", p)
    shift = np.array([1000.0, 0.0, -700.0], dtype=np.float32)
    pinned = (clean_feet(j + shift, p).astype(np.float64) - shift) - clean_feet(j, p)
    fitted = ((fit_clean_many([j + shift], [p])[0].astype(np.float64) - shift)
              - fit_clean_many([j], [p])[0])
    out = run_script("clean_feet.py", "--generated", str(tmp_path), "--shifted").strip().splitlines()
    for kind, diff in (("pinned", pinned), ("fitted", fitted)):
        line = next(ln for ln in out if ln.startswith("w ") and f" {kind}: " in ln)
        assert f"largest joint difference {np.linalg.norm(diff, axis=-1).max():7.2f} mm" in line, line
        assert any(ln.startswith(f"{kind}, 1 motions: largest joint difference median ") for ln in out), out
    assert np.linalg.norm(pinned, axis=-1).max() < 0.01  # float32 rounding, no more


def test_clean_feet_batching_times_both_batchings_and_finds_them_equal():
    """``clean_feet.py --batching``: the motions counted as asked, both batchings timed, and
    the padded batches' motions the same as one batch a length's."""
    out = run_script("clean_feet.py", "--batching", "--texts", "2", "--samples", "2", "--repeats", "1")
    lines = out.strip().splitlines()
    head = re.match(r"^4 motions \(2 lengths x 2\), (\d+) frames; batches of up to 16384 padded frames \(before: one a length, up to 64 motions\)$",
                    lines[0])
    assert head and 4 * 25 <= int(head.group(1)) <= 4 * 125, lines[0]
    for line, name in zip(lines[1:3], ("padded", "by length")):
        assert re.match(rf"^ *{name}: median +[0-9.]+ s \([0-9.]+-[0-9.]+\), +\d+ ms a motion$", line), line
    last = re.match(r"^padded batches [0-9.]+x faster than one batch a length; the same motions to "
                    r"([0-9.e-]+) mm$", lines[3])
    assert last and float(last.group(1)) < 1e-6, lines[3]


def test_clean_feet_timing_times_each_stage_over_the_motions_asked():
    """``clean_feet.py --timing``: a line per stage, its median inside its range and the
    total the sum of the per-motion medians to the printed rounding (at least the median)."""
    out = run_script("clean_feet.py", "--timing", "--motions", "2", "--repeats", "1")
    lines = out.strip().splitlines()
    assert lines[0] == "2 motions of 62 frames (5 s at 12.5 fps), one at a time, one thread, median of 1 runs each"
    for line, name in zip(lines[1:], ("clean_feet", "fit_clean", "floors")):
        m = re.match(rf"^ *{name}: median +([0-9.]+) s a motion \(([0-9.]+)-([0-9.]+)\), ([0-9.]+) s in all$", line)
        assert m, line
        med, lo, hi, total = map(float, m.groups())
        assert lo <= med <= hi and 0 < hi
        assert abs(total - 2 * med) <= 0.01 + 1e-9  # two motions: their sum is twice their median
    assert len(lines) == 4


def test_kitml_parse_compares_both_paths_on_the_same_files():
    """``kitml_parse.py --quick``: both paths read the same 24 files to equal arrays each
    round, and the ratio is the medians' (the printed ms a file) to rounding."""
    from contactprep.io import kitml

    if kitml._fke is None:
        pytest.fail("the compiled KIT-ML parser is not built: this install has no C compiler")
    out = run_script("kitml_parse.py", "--quick")
    lines = out.strip().splitlines()
    assert re.match(r"^24 files, [0-9.]+ MB, \d+ frames \(mean \d+ kB a file\)$", lines[0]), lines[0]
    rounds = [ln for ln in lines if ln.startswith("round ")]
    assert len(rounds) == 3 and all(ln.endswith("arrays equal: True") for ln in rounds)
    ms = [float(re.search(r", ([0-9.]+) ms a file$", ln).group(1)) for ln in lines
          if ln.startswith(("compiled:", "pyarrow:"))]
    ratio = float(re.match(r"^pyarrow path / compiled: ([0-9.]+)x", lines[-1]).group(1))
    assert len(ms) == 2 and abs(ratio - ms[1] / ms[0]) <= 0.05 * ratio + 0.02


def test_floor_crosscheck_agrees_with_the_certified_floor_or_names_its_dependency(tmp_path):
    """``floor_crosscheck.py G``: with cvxpy, one row per motion whose ``clean`` is the pinned
    clean-up's ratio and whose ``floor`` is ``slide_floor``'s, the interior-point optimum
    (``indep``) at or above the certified floor and close to it, ``coupled`` at or above
    ``indep``; without cvxpy, a message that names it and exit status 1."""
    import numpy as np

    from contactprep.cleanup import clean_feet, cleanup_effect
    from test_cleanup import sliding_motion

    j, p = sliding_motion()
    np.save(tmp_path / "a.raw_joints.npy", j)
    np.save(tmp_path / "a.contacts.npy", p)
    if importlib.util.find_spec("cvxpy") is None:
        res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "floor_crosscheck.py"), str(tmp_path)],
                             cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert res.returncode == 1
        assert res.stdout.strip() == "this cross-check needs cvxpy (with its Clarabel solver): pip install cvxpy"
        return
    out = run_script("floor_crosscheck.py", str(tmp_path))
    row = next(ln for ln in out.splitlines() if ln.startswith("a "))
    cells = re.findall(r"-?[0-9]+\.[0-9]+", row)
    clean, g_floor, g_indep, g_coupled, f_floor, f_indep, f_coupled = map(float, cells)
    assert clean == round(cleanup_effect(j, clean_feet(j, p, fps=12.5), p, 12.5)["slide_ratio"], 3)
    for floor, indep, coupled in ((g_floor, g_indep, g_coupled), (f_floor, f_indep, f_coupled)):
        assert floor <= indep + 1e-3 and indep - floor <= 0.02 and indep <= coupled + 1e-3
    assert f_floor <= g_floor + 1e-3  # the ceiling only adds constraints


def test_default_check_quick():
    # The CLI end to end at its defaults (3 steps a model): every mark's row is scored from the
    # files the commands wrote, one clean-up line per generated motion (2 seeds x 2 texts).
    out = run_script("default_check.py", "--universe-seed", "5", "--quick", timeout=600)
    for key in ("cwv", "ape_root", "ave_root"):
        m = re.search(rf"^\| {key} \| ([0-9.]+) / ([0-9.]+) \(([0-9.]+)x\) \| ([0-9.]+) / ([0-9.]+) "
                      rf"\(([0-9.]+)x\) \| ([0-9.]+)x \| <= [0-9.]+x (met|MISSED) \|$", out, re.M)
        assert m, out
        d0, p0, r0, d1, p1, r1, mean = map(float, m.groups()[:7])
        assert r0 == pytest.approx(d0 / p0, abs=0.01) and mean == pytest.approx((d0 + d1) / (p0 + p1), abs=0.01)
    lines = re.findall(r"^  seed [01] \[0\] 'A person (?:walks forward|is running)': ([0-9.]+|nan) / "
                       r"(?:[0-9.]+|nan), floor ([0-9.]+|nan), ", out, re.M)
    assert len(lines) == 4, out
    m = re.search(r"^grounded floor at or below 0.2: ([0-4]) of 4 motions; cleaned to 0.2 or below: "
                  r"([0-4]) of those$", out, re.M)
    assert m, out
    floors = [float(g) for _, g in lines]
    assert int(m.group(1)) == sum(g <= 0.2 for g in floors) >= int(m.group(2))
    assert re.search(r"^marks_met=[0-5]/5$", out.splitlines()[-1])



def test_freshness_flags_a_figure_only_when_code_it_runs_changed(tmp_path, capsys):
    fresh = _load_bench("freshness")
    repo = tmp_path / "r"
    files = {
        "contactprep/__init__.py": "",
        "contactprep/a.py": '"""A."""\nfrom . import b\n\ndef f():\n    return b.g() + 1\n',
        "contactprep/b.py": '"""B."""\n\ndef g():\n    """Two."""\n    return 2  # two\n',
        "contactprep/c.py": "X = 1\n",
        "contactprep/cli/__init__.py": "from contactprep import c\n",
        "contactprep/sub/__init__.py": "",
        "contactprep/sub/d.py": "K = 1\n",
        "benchmarks/x.py": "from contactprep.a import f\nfrom contactprep.sub.d import K\nprint(f() + K)\n",
        "benchmarks/y.py": 'import subprocess, sys\nsubprocess.run([sys.executable, "-m", "contactprep"])\n',
        "benchmarks/_helper.py": "",
        "BENCHMARKS.md": "# B\n\n`python benchmarks/x.py`: 3\n\n`y.py`: 1 s\n",
    }

    def git(*args):
        subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)

    def commit(changes, msg):
        for rel, text in changes.items():
            (repo / rel).parent.mkdir(parents=True, exist_ok=True)
            (repo / rel).write_text(text)
        git("add", "-A")
        git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", msg)

    repo.mkdir()
    git("init", "-q")
    commit(files, "all")

    def report(*names):
        fresh.main(list(names), root=repo)
        return capsys.readouterr().out

    rel = lambda paths: [p.relative_to(repo).as_posix() for p in paths]  # noqa: E731
    assert rel(fresh.measured_files(repo, repo / "benchmarks/x.py")) == [
        "benchmarks/x.py", "contactprep/__init__.py", "contactprep/a.py", "contactprep/b.py",
        "contactprep/sub/__init__.py", "contactprep/sub/d.py"]  # a package's __init__ runs too
    assert rel(fresh.measured_files(repo, repo / "benchmarks/y.py")) == [
        "benchmarks/y.py", "contactprep/__init__.py", "contactprep/c.py", "contactprep/cli/__init__.py"]
    out = report()
    assert "x.py: figure of" in out and "y.py: figure of" in out and "_helper" not in out
    assert out.splitlines()[-1] == "stale=0/2"
    # docstrings and comments, and code neither script runs, leave both fresh
    commit({"contactprep/b.py": '"""B, said better."""\n\ndef g():\n    """2."""\n    return 2\n'}, "doc")
    commit({"contactprep/a.py": files["contactprep/a.py"] + "\ndef h():\n    return 0\n"}, "h")
    assert report("x").splitlines()[-1] == "stale=1/1"  # a.py's code did change
    commit({"contactprep/a.py": files["contactprep/a.py"]}, "no h")
    assert report("x").splitlines()[-1] == "stale=0/1"  # back to the figure's code
    # a change of what b.py computes makes x's figure stale and y's not; the commits listed
    # are those since the figure that touched b.py
    commit({"contactprep/b.py": '"""B."""\n\ndef g():\n    return 3\n'}, "g is three")
    out = report("x", "y")
    lines = {ln.split(":")[0]: ln for ln in out.splitlines() if ln.endswith((")", "fresh"))}
    assert lines["x.py"].endswith("STALE: code changed in contactprep/b.py; 2 commit(s)")
    assert lines["y.py"].endswith("fresh")
    assert " g is three" in out and " doc" in out and " no h" not in out
    assert out.splitlines()[-1] == "stale=1/2"
    # a sentence naming x is not a figure of it; a new figure on its line is
    noted = files["BENCHMARKS.md"] + "\nSince then `benchmarks/x.py` was not rerun.\n"
    commit({"BENCHMARKS.md": noted}, "x not rerun")
    assert report("x").splitlines()[-1] == "stale=1/1"
    commit({"BENCHMARKS.md": noted.replace("x.py`: 3", "x.py`: 4")}, "x rerun")
    commit({"contactprep/c.py": "X = 2\n"}, "c")
    out = report()
    assert "STALE: code changed in contactprep/c.py; 1 commit(s)" in out
    assert out.splitlines()[-1] == "stale=1/2"
    with pytest.raises(SystemExit, match="no such benchmark script: z"):
        fresh.main(["z"], root=repo)


def test_freshness_figure_lines_are_records_not_mentions():
    pattern = re.compile(_load_bench("freshness").figure_line("clean_feet.py"))
    records = ["### Foot clean-up (`benchmarks/clean_feet.py`)", "| `clean_feet.py` | 0.5 |",
               "**`clean_feet.py --fit`** (08:00): 0.3", "`clean_feet.py --timing` (40 motions)",
               "Command: `python benchmarks/clean_feet.py --generated G`, 2 s"]
    mentions = ["Since then `benchmarks/clean_feet.py` was not rerun.", "As clean_feet.py says, 0.2",
                "| `clean_feetXpy` |"]  # the dot is a dot
    assert [bool(pattern.search(r)) for r in records] == [True] * 5
    assert [bool(pattern.search(m)) for m in mentions] == [False] * 3
