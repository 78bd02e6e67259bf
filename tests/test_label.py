"""``contactprep label``: timeline, exact wiring, determinism, faults, kills, reruns, locks, parts."""
import atexit
import contextlib
import copy
import dataclasses
import fcntl
import json
import multiprocessing
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from contactprep import body, label, label_pool, match, open_shards, synth
from contactprep.cli import main
from contactprep.contacts import HUMOR, METRIC, PRESETS, detect_contacts
from contactprep.io import amass, kitml
from contactprep.io import locks as L
from contactprep.io import shards as S
from contactprep.manifest import load_manifest

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------ pure parts

def test_timeline_indices():
    np.testing.assert_array_equal(label.timeline_indices(4, 4), [0, 1, 2, 3])
    np.testing.assert_array_equal(label.timeline_indices(5, 3), [0, 2, 4])
    np.testing.assert_array_equal(label.timeline_indices(3, 5), [0, 1, 1, 2, 2])  # halves up
    np.testing.assert_array_equal(label.timeline_indices(7, 1), [0])
    rng = np.random.default_rng(0)
    for _ in range(200):
        na, nk = (int(x) for x in rng.integers(2, 400, size=2))
        want = [int(Fraction(k * (na - 1), nk - 1) + Fraction(1, 2)) for k in range(nk)]
        got = label.timeline_indices(na, nk)
        assert got.tolist() == want and got[0] == 0 and got[-1] == na - 1
    with pytest.raises(ValueError):
        label.timeline_indices(0, 3)


def test_parts():
    assert label.parse_part("2/8") == (2, 8) and label.parse_part("1/1") == (1, 1)
    for bad in ("0/2", "3/2", "2", "a/b", "1/0"):
        with pytest.raises(ValueError):
            label.parse_part(bad)
    ids = [f"{i:05d}" for i in range(1, 400)]
    parts = [[i for i in ids if label.in_part(i, (k, 3))] for k in (1, 2, 3)]
    assert sorted(sum(parts, [])) == ids                     # every id in exactly one part
    # balanced: the part of an id is a fixed function of the id, so the counts are exact
    assert [len(p) for p in parts] == [136, 136, 127]


# ----------------------------------------------------------------------- a tiny universe

LENGTHS = [150, 260, 173, 311, 120, 205, 230, 190, 140]


@pytest.fixture(scope="module")
def universe(tmp_path_factory):
    """9 KIT-ML ids with AMASS sequences; statuses and faults set on purpose:

    - index 2: KIT-ML has 40 more frames than AMASS -> matched_resampled (tolerance 50)
    - index 4: NaN poses written after matching -> a label error
    - index 6: its AMASS file is missing -> skipped (match status amass_missing)
    - index 7: gender 'neutral' and no neutral body model -> a label error
    - index 8: KIT-ML CSV damaged after matching (non-numeric cell) -> a label error
    """
    root = tmp_path_factory.mktemp("universe")
    for g in ("male", "female"):
        synth.make_body_model(root / "body_models/smplh" / g / "model.npz", g, seed=3)
    man = load_manifest()
    ids = [k for k, e in sorted(man.items()) if e.identifier == "kit"][: len(LENGTHS)]
    rng = np.random.default_rng(11)
    for i, (kid, t) in enumerate(zip(ids, LENGTHS, strict=True)):
        poses = rng.normal(size=(t, 156)) * 0.05
        phase = np.linspace(0, 6 * np.pi, t)
        poses[:, 3 * 1 + 0] = 0.4 * np.sin(phase)            # swing the legs
        poses[:, 3 * 2 + 0] = -0.4 * np.sin(phase)
        trans = np.stack([np.linspace(0, 2, t), np.zeros(t), 0.93 + 0.01 * np.sin(phase)], 1)
        still = t // 3  # stand still first (feet planted), then move (feet off)
        poses[:still], trans[:still] = poses[still], trans[still]
        gender = "neutral" if i == 7 else ("male", "female")[i % 2]
        if i != 6:
            amass.write_sequence(root / "amass/KIT" / man[kid].amass_path, poses, trans,
                                 rng.normal(size=16) * 0.3, gender, 100.0 + 20 * (i == 3))
        if i == 4:
            poses[50, 7] = np.nan
            nan_seq = (root / "amass/KIT" / man[kid].amass_path, poses, trans, gender)
        tk = t + 40 if i == 2 else t
        kitml.write_motion(root / "kitml", kid, rng.normal(size=(tk, 21, 3)) * 400,
                           [f"a person does thing {i}", "ünïcode ✓"][: 1 + i % 2])
    recs = match.match_all(root / "kitml", root / "amass", length_tolerance=50, progress=False)
    match.write_matches(root / "matches.jsonl", recs)
    # damaged after matching (match reads them and would refuse them)
    path, poses, trans, gender = nan_seq
    amass.write_sequence(path, poses, trans, np.zeros(16), gender, 100.0)
    fke = kitml.paths(root / "kitml", ids[8])[0]
    lines = fke.read_text().splitlines()
    lines[5] = lines[5].replace(",", ",oops,", 1)
    fke.write_text("\n".join(lines) + "\n")
    return {"root": root, "ids": ids, "records": {r["id"]: r for r in recs}}


def run_label(u, out, **kw):
    r = u["root"]
    kw.setdefault("shard_size", 2)
    return label.label_all(r / "matches.jsonl", r / "kitml", r / "amass", r / "body_models", out,
                           progress=False, quiet=True, log=lambda m: None, **kw)


def label_args(u, out, *extra):
    r = u["root"]
    return ["label", "--matches", str(r / "matches.jsonl"), "--kitml", str(r / "kitml"),
            "--amass", str(r / "amass"), "--body-models", str(r / "body_models"), "--out",
            str(out), "--shard-size", "2", "--quiet", *extra]


@pytest.fixture(scope="module")
def reference(universe, tmp_path_factory):
    """One uninterrupted run with default settings: the result every other run must equal."""
    out = tmp_path_factory.mktemp("reference")
    return out, run_label(universe, out)


def shard_bytes(out):
    return {p.name: p.read_bytes() for p in S.shard_files(out)}


def assert_same_data(a, b):
    sa, sb = open_shards(a), open_shards(b)
    assert sa.ids == sb.ids
    for rid in sa.ids:
        x, y = sa[rid], sb[rid]
        for name in ("mmm_joints", "contacts", "foot_heights"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name))
        assert x.texts == y.texts and x.attrs == y.attrs


# --------------------------------------------------------------------------------- tests

def test_labels_equal_the_pipeline_by_hand(universe, reference):
    out, summary = reference
    u, ids = universe, universe["ids"]
    good = [ids[i] for i in (0, 1, 2, 3, 5)]
    assert summary.labelled == good and sorted(summary.errors) == [ids[4], ids[7], ids[8]]
    assert list(summary.skipped) == [ids[6]]
    assert u["records"][ids[2]]["status"] == "matched_resampled"
    ss = open_shards(out)
    assert ss.ids == good
    assert ss.config == json.loads(json.dumps(label.label_config(HUMOR)))
    models = {}
    for rid in good:
        m = u["records"][rid]
        seq = amass.read_sequence(u["root"] / "amass" / m["amass_path"])
        if seq.gender not in models:
            models[seq.gender] = body.load_model(
                body.find_model_file(u["root"] / "body_models", seq.gender))
        joints = body.joints_from_poses(models[seq.gender], seq.poses, seq.trans, seq.betas)
        c = detect_contacts(joints, seq.fps)
        mmm = kitml.read_fke(kitml.paths(u["root"] / "kitml", rid)[0])
        na, nk = seq.n_frames, len(mmm)
        idx = [int(Fraction(k * (na - 1), nk - 1) + Fraction(1, 2)) for k in range(nk)]
        rec = ss[rid]
        np.testing.assert_array_equal(rec.mmm_joints, mmm)
        np.testing.assert_array_equal(rec.contacts, c.contacts[idx].astype(np.uint8))
        np.testing.assert_array_equal(rec.foot_heights, c.foot_heights[idx])
        assert rec.texts == kitml.read_annotations(kitml.paths(u["root"] / "kitml", rid)[1])
        e = load_manifest()[rid]
        assert rec.attrs == {
            "amass_path": m["amass_path"], "amass_fps": seq.fps, "amass_frames": na,
            "n_frames": nk, "floor_height": c.floor_height, "discard": c.discard,
            "split": e.split, "gtest": e.gtest, "status": m["status"], "gender": seq.gender,
            "kitml_fps": 100.0}
        assert 0 < rec.contacts.sum() < rec.contacts.size  # planted while still, not while moving
    assert ss[ids[2]].n_frames == LENGTHS[2] + 40 and ss[ids[3]].attrs["amass_fps"] == 120.0


# Label quality end to end: synth universe -> match -> label (library), scored per channel
# against truth/ (the contacts synth built the motions from, per AMASS frame; KIT-ML has the
# same frame count here, so the timeline is the identity).
SCORED_MOTIONS = 12
# Measured per-channel F1 (LMrot, RMrot, LF, RF) pooled over the 12 motions (seed 0). The
# inputs are fixed, so these are exact numbers for this code; F1_MARGIN, 5e-4, is about two
# frames of ~3700-4000 contact frames per channel: it absorbs the 4-decimal rounding and a
# last-bit difference of another numpy build flipping a frame at a threshold, while a
# one-frame shift moves two channels or more by >= 1.4e-3 and a heel/toe threshold step by >= 1e-3
# (both asserted or tried), so a wrong pipeline cannot stay inside it.
LABEL_F1 = {"humor": [0.9823, 0.9793, 0.9744, 0.9722],
            "metric": [0.9814, 0.9781, 0.9758, 0.9741]}
F1_MARGIN = 5e-4


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """A 12-motion synth universe labelled with both presets: shards, truth per id."""
    root = tmp_path_factory.mktemp("scored")
    u = root / "u"
    synth.make_universe(u, n_motions=SCORED_MOTIONS, seed=0, progress=False)
    recs = match.match_all(u / "kitml", u / "amass", progress=False)
    out = {}
    for preset in LABEL_F1:
        label.label_all(recs, u / "kitml", u / "amass", u / "body_models", root / preset,
                        contact_config=PRESETS[preset], progress=False, quiet=True,
                        log=lambda m: None)
        out[preset] = open_shards(root / preset)
    truth = {i: np.load(u / "truth" / f"{i}.npz")["contacts"].astype(bool)
             for i in out["humor"].ids}
    return out, truth


def pooled_f1(shards, truth, shift=0, channels=(0, 1, 2, 3)):
    """(4,) F1 per channel over all motions; ``shift`` moves the labels by that many frames
    (np.roll), ``channels`` reorders the label columns."""
    tp, wrong = np.zeros(4), np.zeros(4)
    for rid, t in truth.items():
        p = np.roll(shards[rid].contacts.astype(bool), shift, axis=0)[:, list(channels)]
        assert p.shape == t.shape, rid
        tp += (p & t).sum(0)
        wrong += (p != t).sum(0)
    return 2 * tp / (2 * tp + wrong)


@pytest.mark.parametrize("preset", sorted(LABEL_F1))
def test_labels_score_against_the_synthetic_truth(scored, preset):
    shards, truth = scored
    ss = shards[preset]
    assert ss.ids == sorted(truth) and len(truth) == SCORED_MOTIONS
    assert ss.config["preset"] == preset
    want = np.array(LABEL_F1[preset])
    np.testing.assert_allclose(pooled_f1(ss, truth), want, atol=F1_MARGIN, rtol=0)
    # Frame alignment: the same labels one frame late or early leave the pinned window on
    # two channels or more (the heels of `metric` one frame early: by 5e-4 only), so the pin
    # above is what catches a one-frame misalignment.
    for shift in (1, -1):
        assert (np.abs(pooled_f1(ss, truth, shift) - want) > 2 * F1_MARGIN).sum() >= 2, shift


def test_label_channels_are_foot_joints_order(scored):
    """Columns are FOOT_JOINTS = (LMrot, RMrot, LF, RF), in the shard attributes and in the
    data: scored against the truth, each channel matches its own truth column better than
    any other (left/right exchanged: F1 ~0.65; heel/toe: ~0.94, heel and toe share the
    flat-foot phase) by far more than the pinned margin."""
    from contactprep.skeletons import FOOT_JOINTS, FOOT_MMM_INDICES, MMM_JOINTS

    shards, truth = scored
    assert FOOT_JOINTS == ("LMrot", "RMrot", "LF", "RF")
    assert [MMM_JOINTS[i] for i in FOOT_MMM_INDICES] == list(FOOT_JOINTS)
    ss = shards["humor"]
    f = S.shard_files(ss.dir)[0]
    import h5py
    with h5py.File(f, "r") as h:
        assert list(h.attrs["foot_joints"]) == list(FOOT_JOINTS)
        assert list(h.attrs["foot_mmm_indices"]) == list(FOOT_MMM_INDICES) == [14, 19, 15, 20]
    own = pooled_f1(ss, truth)
    for perm in ((1, 0, 3, 2), (2, 3, 0, 1), (3, 2, 1, 0)):
        other = pooled_f1(ss, truth, channels=perm)
        assert (other < own - 0.02).all(), (perm, other)
    # and the heights agree with the channels: a planted heel (ankle joint) sits higher
    # than a planted toe joint
    h = np.concatenate([ss[i].foot_heights[truth[i].all(1)] for i in truth])
    assert (np.median(h[:, :2], 0) > np.median(h[:, 2:], 0) + 0.03).all()


def test_report_lists_every_id(universe, reference):
    out, _ = reference
    ids = universe["ids"]
    rep = label.read_report(out)
    assert sorted(rep) == sorted(ids)
    assert {i: rep[i]["status"] for i in ids} == {
        i: ("skipped" if n == 6 else "error" if n in (4, 7, 8) else "labelled")
        for n, i in enumerate(ids)}
    assert "NaN" in rep[ids[4]]["error"] and "_poses.npz" in rep[ids[4]]["error"]
    assert "neutral" in rep[ids[7]]["error"]
    assert "_fke.csv" in rep[ids[8]]["error"]
    assert rep[ids[6]]["match_status"] == "amass_missing"
    ss = open_shards(out)
    for i in ss.ids:
        assert rep[i]["shard"] == ss.info(i)["shard"]
    # Shards cut the matched ids (skipped ones left out) into runs of --shard-size (2) in id
    # order; a failed motion leaves a gap in its shard, so shard 2 holds ids[5] alone, and
    # ids[7], ids[8] (both failed) make no shard-00003.h5.
    matched = [i for n, i in enumerate(ids) if n != 6]
    assert matched[4:8] == [ids[4], ids[5], ids[7], ids[8]]
    assert {i: rep[i]["shard"] for i in ss.ids} == {
        i: f"shard-{matched.index(i) // 2:05d}.h5" for i in ss.ids}
    assert sorted(p.name for p in out.glob("shard-*.h5")) == [
        f"shard-{k:05d}.h5" for k in sorted({matched.index(i) // 2 for i in ss.ids})]


def test_workers_and_reruns_give_identical_output(universe, reference, tmp_path):
    ref_out, _ = reference
    s = run_label(universe, tmp_path, workers=2)
    assert shard_bytes(tmp_path) == shard_bytes(ref_out)          # independent of --workers
    assert (tmp_path / "index.json").read_bytes() == (ref_out / "index.json").read_bytes()
    assert (tmp_path / "report.jsonl").read_bytes() == (ref_out / "report.jsonl").read_bytes()
    assert len(s.errors) == 3
    # a rerun labels nothing already done, retries the errors, changes no byte
    s2 = run_label(universe, tmp_path)
    assert s2.labelled == [] and s2.already == open_shards(ref_out).ids
    assert sorted(s2.errors) == sorted(s.errors) and s2.shards_written == []
    assert shard_bytes(tmp_path) == shard_bytes(ref_out)
    assert (tmp_path / "report.jsonl").read_bytes() == (ref_out / "report.jsonl").read_bytes()
    # another configuration is refused, --overwrite starts over
    with pytest.raises(label.LabelError, match="another configuration.*preset"):
        run_label(universe, tmp_path, contact_config=METRIC)
    s3 = run_label(universe, tmp_path, contact_config=METRIC, overwrite=True)
    assert s3.labelled == s.labelled and open_shards(tmp_path).config["preset"] == "metric"
    # one threshold changed is another configuration too
    with pytest.raises(label.LabelError, match="another configuration.*toe_height_thresh"):
        run_label(universe, tmp_path,
                  contact_config=dataclasses.replace(METRIC, toe_height_thresh=0.03))


def test_a_rerun_with_a_table_that_now_matches_otherwise_is_refused(universe, reference, tmp_path):
    """Index 2 was labelled as matched_resampled (tolerance 50); a table made without the
    tolerance says length_mismatch for it, one that says plain "matched" disagrees too, and
    one that matches index 0 to another AMASS file as well: the rerun refuses, naming the id,
    what the shards hold and what the table says, instead of reporting "skipped" (or the new
    file) while the shards keep the old record; --overwrite relabels."""
    import shutil

    ref_out, _ = reference
    shutil.copytree(ref_out, tmp_path / "out")
    kid = universe["ids"][2]
    recs = match.read_matches(universe["root"] / "matches.jsonl")
    for status in ("length_mismatch", "matched"):
        table = [dict(r, status=status) if r["id"] == kid else r for r in recs]
        with pytest.raises(label.LabelError, match=rf"1 motion\(s\).*{kid} \(matched_resampled in "
                                                   rf"shard-\d+\.h5, {status} in the table\).*--overwrite"):
            label.label_all(table, universe["root"] / "kitml", universe["root"] / "amass",
                            universe["root"] / "body_models", tmp_path / "out", shard_size=2,
                            progress=False, quiet=True, log=lambda m: None)
    # Matched to another AMASS file, same status: the shard's attributes still say the old one.
    other = universe["ids"][0]
    old_path = next(r["amass_path"] for r in recs if r["id"] == other)
    moved = [dict(r, amass_path="KIT/9/elsewhere_poses.npz") if r["id"] == other else r for r in recs]
    with pytest.raises(label.LabelError, match=rf"{other} \(from {old_path} in shard-\d+\.h5, "
                                               r"KIT/9/elsewhere_poses.npz in the table\)"):
        label.label_all(moved, universe["root"] / "kitml", universe["root"] / "amass",
                        universe["root"] / "body_models", tmp_path / "out", shard_size=2,
                        progress=False, quiet=True, log=lambda m: None)
    s = label.label_all(table, universe["root"] / "kitml", universe["root"] / "amass",
                        universe["root"] / "body_models", tmp_path / "out", shard_size=2,
                        progress=False, quiet=True, log=lambda m: None, overwrite=True)
    assert kid in s.labelled and open_shards(tmp_path / "out").info(kid)["status"] == "matched"


def test_an_index_whose_sections_disagree_is_rebuilt(universe, reference, tmp_path):
    """index.json with an id dropped from "records", or a shard entry that is not one: a
    clear InputError from open_shards, and a rerun of label rebuilds it from the shards."""
    import json
    import shutil

    from contactprep.io import InputError

    ref_out, _ = reference
    for n, edit in enumerate((lambda ix: ix["records"].pop(sorted(ix["records"])[0]),
                              lambda ix: ix["shards"].update({sorted(ix["shards"])[0]: 5}))):
        out = tmp_path / f"out{n}"
        shutil.copytree(ref_out, out)
        ix = json.loads((out / "index.json").read_text())
        edit(ix)
        (out / "index.json").write_text(json.dumps(ix))
        with pytest.raises(InputError, match="malformed index: .*rerun `contactprep label`"):
            open_shards(out)
        run_label(universe, out)
        assert open_shards(out).ids == open_shards(ref_out).ids


def test_part_overwrite_over_another_configuration_says_what_it_removes(universe, reference, tmp_path):
    """--part K/N --overwrite removes only that part's shards: over another configuration's
    shards the refusal says so, instead of advising the --overwrite just given."""
    import shutil

    ref_out, _ = reference
    shutil.copytree(ref_out, tmp_path / "out")
    with pytest.raises(label.LabelError, match="another configuration.*--overwrite with --part "
                                               "removes only this part's shards"):
        run_label(universe, tmp_path / "out", contact_config=METRIC, part="1/2", overwrite=True)


def test_an_empty_match_table_is_refused(universe, tmp_path):
    from contactprep.io import InputError

    (tmp_path / "m.jsonl").write_text("")
    with pytest.raises(InputError, match="m.jsonl.*holds no records"):
        label.label_all(tmp_path / "m.jsonl", universe["root"] / "kitml", universe["root"] / "amass",
                        universe["root"] / "body_models", tmp_path / "out", progress=False, quiet=True)


def test_console_script_exits_fast_with_the_same_status_and_output(universe, reference, tmp_path,
                                                                   monkeypatch, capsys):
    """The console script ends ``label`` with os._exit after the atexit callbacks and flushed
    streams (no interpreter teardown): same outputs, same summary, same exit status."""
    from contactprep import cli

    ref_out, _ = reference
    exits = []

    def fake_exit(code):
        exits.append(code)
        raise SystemExit(code)  # stands in for os._exit: the test process must go on

    monkeypatch.setattr(os, "_exit", fake_exit)
    # (the real callbacks would shut h5py's library down in this test process)
    monkeypatch.setattr(atexit, "_run_exitfuncs", lambda: exits.append("atexit"))
    for extra, status in (((), 0), (("--strict",), 1)):
        out = tmp_path / f"out{status}"
        monkeypatch.setattr(cli, "_EXIT_FAST", False)
        monkeypatch.setattr(sys, "argv", ["contactprep", *label_args(universe, out, *extra)])
        with pytest.raises(SystemExit):
            cli.run()
        assert exits[-2:] == ["atexit", status]
        assert shard_bytes(out) == shard_bytes(ref_out)
        assert (out / "report.jsonl").read_bytes() == (ref_out / "report.jsonl").read_bytes()
        assert "labelled 5 motion(s) this run" in capsys.readouterr().out
    # a command that does not ask for it exits as Click does
    monkeypatch.setattr(cli, "_EXIT_FAST", False)
    monkeypatch.setattr(sys, "argv", ["contactprep", "--help"])
    with pytest.raises(SystemExit) as info:
        cli.run()
    assert info.value.code == 0 and len(exits) == 4
    # in a subprocess, as a user runs it: status and output arrive
    proc = subprocess.run([sys.executable, "-m", "contactprep",
                           *label_args(universe, tmp_path / "sub", "--strict")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "labelled 5 motion(s)" in proc.stdout and "error" in proc.stderr
    assert shard_bytes(tmp_path / "sub") == shard_bytes(ref_out)


DRIVER = textwrap.dedent("""
    import os, signal, sys
    from contactprep.io import shards as S
    from contactprep.cli import main
    mode, n = sys.argv[1], int(sys.argv[2])
    count = [0]
    def die():
        count[0] += 1
        if count[0] == n:
            os.kill(os.getpid(), signal.SIGKILL)
    if mode == "mid_shard":          # after the n-th dataset written into a .partial
        orig = S._write_column
        def patched(f, name, data):
            orig(f, name, data)
            die()
        S._write_column = patched
    elif mode == "before_index":     # shard renamed complete, index.json not yet updated
        orig = S.update_index_entries
        def patched(*a, **k):
            die()
            return orig(*a, **k)
        S.update_index_entries = patched
    main(sys.argv[3:], prog_name="contactprep")
""")


# mid_shard: a shard has 7 datasets, so the 10th is the third of shard 1
@pytest.mark.parametrize("mode,n", [("mid_shard", 10), ("before_index", 2)])
def test_kill_and_rerun(universe, reference, tmp_path, mode, n):
    ref_out, _ = reference
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-c", DRIVER, mode, str(n), *label_args(universe, out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    names = sorted(p.name for p in out.iterdir())
    if mode == "mid_shard":  # shard 0 complete; shard 1 half-written under its temporary name
        assert "shard-00001.h5.partial" in names and "shard-00001.h5" not in names
    else:                    # shard 1 complete on disk but not in the index
        assert "shard-00001.h5" in names
        assert list(json.loads((out / "index.json").read_text())["shards"]) == ["shard-00000.h5"]
    done = open_shards(out)  # what a reader sees meanwhile: only complete shards
    assert done.ids == open_shards(ref_out).ids[:2]
    rerun = CliRunner().invoke(main, label_args(universe, out))
    assert rerun.exit_code == 0, rerun.output
    assert not any(p.name.endswith(".partial") for p in out.iterdir())
    assert shard_bytes(out) == shard_bytes(ref_out)
    assert (out / "report.jsonl").read_bytes() == (ref_out / "report.jsonl").read_bytes()
    assert_same_data(out, ref_out)


def _children(pid):
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid):
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_a_later_shard_done_first_keeps_its_name(universe, reference, tmp_path):
    """A worker may finish shard 1 before another finishes shard 0, and a kill then leaves
    shard 1 alone: the rerun labels shard 0's motions under shard 0's name (the lowest free
    number, not the next after the highest), so the folder equals an uninterrupted run's."""
    ref_out, _ = reference
    out = tmp_path / "out"
    shutil.copytree(ref_out, out)
    (out / "shard-00000.h5").unlink()
    (out / "shard-00002.h5").rename(out / "shard-00002.h5.partial")
    s = run_label(universe, out)
    assert s.shards_written == ["shard-00000.h5", "shard-00002.h5"]
    assert shard_bytes(out) == shard_bytes(ref_out)
    assert_same_data(out, ref_out)


def test_random_kills(universe, reference, tmp_path):
    """SIGKILL at random moments (the whole process group, and the parent alone once its
    workers run: they must not linger), then rerun: the result equals an uninterrupted run.

    Every kill must land: exit status -SIGKILL, after start-up (the run holds label.lock)
    and before completion (the lock, removed when a run ends, is still there). A group kill
    that came too late is retried in a fresh folder (at most 5 tries)."""
    ref_out, _ = reference
    rnd = random.Random(5)
    for trial in range(3):
        for attempt in range(5):
            out = tmp_path / f"t{trial}-{attempt}"
            args = [sys.executable, "-m", "contactprep",
                    *label_args(universe, out, "--workers", "2")]
            proc = subprocess.Popen(args, start_new_session=True, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)
            workers = []
            deadline = time.monotonic() + 60
            if trial < 2:  # labelling takes ~0.15 s here (forked workers)
                while (not (out / "label.lock").exists() and proc.poll() is None
                       and time.monotonic() < deadline):
                    time.sleep(0.002)
                time.sleep(rnd.uniform(0.0, 0.1))
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
            else:
                while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
                    workers = _children(proc.pid)  # forked workers: its only children
                    time.sleep(0.02)
                proc.kill()
            rc = proc.wait(timeout=30)
            if rc == -signal.SIGKILL and (out / "label.lock").exists():
                break
            assert trial < 2, f"the parent was not killed while its workers ran (rc {rc})"
        else:
            pytest.fail(f"trial {trial}: no kill landed while label ran in 5 tries")
        if trial == 2:
            assert len(workers) == 2
            deadline = time.monotonic() + 10
            while any(_alive(w) for w in workers) and time.monotonic() < deadline:
                time.sleep(0.1)
            assert not any(_alive(w) for w in workers), "workers outlived their parent"
        try:  # whatever it left is readable or refused, never wrong
            seen = open_shards(out).ids
            assert set(seen) <= set(open_shards(ref_out).ids)
        except S.InputError:
            pass
        s = run_label(universe, out)
        assert shard_bytes(out) == shard_bytes(ref_out), f"trial {trial}: {s}"
        assert_same_data(out, ref_out)
        assert not (out / "label.lock").exists()


def _dies_on_03(m, settings):
    if m["id"] == "03":
        os._exit(3)  # what the OOM killer does to a worker
    return "ok", m["id"] if settings.kitml_dir == "k" else "settings did not arrive"


def test_a_dying_worker_costs_only_its_motion():
    tasks = [{"id": f"{i:02d}", "amass_path": f"x/{i}.npz"} for i in range(8)]
    settings = label.Settings("k", "a", "b")
    got = list(label_pool.results_pool(tasks, settings, 2, _dies_on_03))
    assert [m["id"] for m, _ in got] == [t["id"] for t in tasks]  # order kept
    for m, res in got:
        if m["id"] == "03":
            assert res[0] == "error" and "worker process died" in res[1] and "x/3.npz" in res[1]
        else:
            assert res == ("ok", m["id"])


def test_a_shard_whose_worker_died_is_labelled_again_motion_by_motion(universe, reference,
                                                                     tmp_path):
    """When a shard's worker dies, label relabels its motions one by one (here in process)
    and writes the shard itself: the same file as an uninterrupted run's, every id
    reported."""
    ref_out, _ = reference
    r = universe["root"]
    records = [m for m in match.read_matches(r / "matches.jsonl") if m["status"] in label.MATCHED]
    config = json.loads(json.dumps(label.label_config(HUMOR)))
    jobs = label._jobs(records[:2], tmp_path, config, "shard-", set(), 2, "kitml")
    settings = label.Settings(str(r / "kitml"), str((r / "amass").resolve()),
                              str(r / "body_models"), HUMOR)
    lines, summary = {}, label.LabelSummary(str(tmp_path))

    class Bar:
        def update(self, n):
            self.n = n

    label._collect([(jobs[0], jobs[0].died())], settings, 1, lines, summary, lambda m: None, Bar())
    assert summary.shards_written == ["shard-00000.h5"] and not summary.errors
    assert summary.labelled == [m["id"] for m in records[:2]]
    assert shard_bytes(tmp_path) == {"shard-00000.h5": shard_bytes(ref_out)["shard-00000.h5"]}
    assert {rid: ln["shard"] for rid, ln in lines.items()} == {
        m["id"]: "shard-00000.h5" for m in records[:2]}


def test_damaged_shard_is_rebuilt(universe, reference, tmp_path):
    ref_out, _ = reference
    run_label(universe, tmp_path)
    p = tmp_path / "shard-00001.h5"
    p.write_bytes(p.read_bytes()[:1000])
    with pytest.raises(S.InputError, match="shard-00001.h5"):
        open_shards(tmp_path)
    s = run_label(universe, tmp_path)
    assert s.shards_removed == ["shard-00001.h5"] and s.labelled == open_shards(ref_out).ids[2:4]
    assert_same_data(tmp_path, ref_out)


def test_lock_refuses_a_second_run(universe, tmp_path):
    tmp_path.mkdir(exist_ok=True)
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent("""
            import sys, time
            from contactprep.io.shards import FileLock
            with FileLock(sys.argv[1], note="test holder"):
                print("held", flush=True)
                time.sleep(60)
        """), str(tmp_path / "label.lock")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        res = CliRunner().invoke(main, label_args(universe, tmp_path))
        assert res.exit_code != 0
        assert "label.lock" in res.output and f"process {holder.pid}" in res.output
        with pytest.raises(label.LabelError, match="label.lock"):
            run_label(universe, tmp_path, part="1/2")    # a part overlaps a full run too
    finally:
        holder.kill()
        holder.wait()
    # the holder died: its lock file remains, and is taken over
    assert (tmp_path / "label.lock").exists()
    s = run_label(universe, tmp_path)
    assert len(s.labelled) == 5 and not (tmp_path / "label.lock").exists()


def test_parts_share_one_folder(universe, reference, tmp_path):
    ref_out, _ = reference
    s1 = run_label(universe, tmp_path, part="1/2")
    lock = S.FileLock(tmp_path / "label-p1of2.lock").acquire()  # part 1 "still running"
    try:
        s2 = run_label(universe, tmp_path, part="2/2")  # a disjoint part may run beside it
        with pytest.raises(label.LabelError, match="label-p1of2.lock"):
            run_label(universe, tmp_path)
    finally:
        lock.release()
    assert sorted(s1.labelled + s2.labelled) == open_shards(ref_out).ids
    names = [p.name for p in S.shard_files(tmp_path)]
    assert names and all(n.startswith(("shard-p1of2-", "shard-p2of2-")) for n in names)
    assert_same_data(tmp_path, ref_out)
    assert sorted(label.read_report(tmp_path)) == sorted(universe["ids"])
    # a full run afterwards finds everything done
    assert run_label(universe, tmp_path).labelled == []


def test_cli_synth_match_label(tmp_path):
    """synth --with-faults -> match (headers only, so NaN poses reach the labeller) -> label
    through the command line: every fault is in report.jsonl, every other motion labelled."""
    u = tmp_path / "u"
    r = CliRunner()
    res = r.invoke(main, ["synth", "--out", str(u), "--motions", "5", "--with-faults", "--quiet"])
    assert res.exit_code == 0, res.output
    res = r.invoke(main, ["match", "--kitml", str(u / "kitml"), "--amass", str(u / "amass"),
                          "--out", str(tmp_path / "m.jsonl"), "--header-only", "--quiet"])
    assert res.exit_code == 0, res.output
    args = ["label", "--matches", str(tmp_path / "m.jsonl"), "--kitml", str(u / "kitml"),
            "--amass", str(u / "amass"), "--body-models", str(u / "body_models"),
            "--out", str(tmp_path / "shards"), "--quiet"]
    res = r.invoke(main, args)
    assert res.exit_code == 0, res.output
    expected = json.loads((u / "truth/expected.json").read_text())
    faults = expected["faults"]
    assert len(faults) == len(synth.FAULTS)
    rep = label.read_report(tmp_path / "shards")
    assert sorted(rep) == sorted(expected["status"])          # every id has its line
    clean = sorted(i for i in expected["status"] if i not in faults)
    assert sorted(i for i, x in rep.items() if x["status"] == "labelled") == clean
    for i, fault in faults.items():
        want = "error" if fault == "nan_poses" else "skipped"  # the labeller meets the NaNs
        assert rep[i]["status"] == want, (fault, rep[i])
    nan_id = next(i for i, f in faults.items() if f == "nan_poses")
    assert "NaN" in rep[nan_id]["error"] and f"error {nan_id}:" in res.output
    assert f"labelled {len(clean)} motion(s)" in res.output and "errors 1" in res.output
    ss = open_shards(tmp_path / "shards")
    assert ss.ids == clean
    for i in clean:  # labels on the AMASS timeline of the truth (equal frame counts here)
        truth = np.load(u / "truth" / f"{i}.npz")["contacts"]
        assert ss[i].contacts.shape == truth.shape and ss[i].attrs["amass_frames"] == len(truth)
        assert ss[i].attrs["split"] == expected["splits"][i]
    # --strict turns the error into exit status 1; the rerun redoes only the failed id
    res = r.invoke(main, args + ["--strict"])
    assert res.exit_code == 1 and "labelled 0 motion(s) this run, 5 already" in res.output


def test_cli_fails_when_nothing_could_be_labelled(tmp_path):
    """A setup mistake (no body models where --body-models points) makes every motion fail:
    the command says so and exits non-zero instead of reporting success."""
    u = tmp_path / "u"
    r = CliRunner()
    assert r.invoke(main, ["synth", "--out", str(u), "--motions", "3", "--quiet"]).exit_code == 0
    res = r.invoke(main, ["match", "--kitml", str(u / "kitml"), "--amass", str(u / "amass"),
                          "--out", str(tmp_path / "m.jsonl"), "--quiet"])
    assert res.exit_code == 0, res.output
    (tmp_path / "empty").mkdir()
    res = r.invoke(main, ["label", "--matches", str(tmp_path / "m.jsonl"), "--kitml",
                          str(u / "kitml"), "--amass", str(u / "amass"), "--body-models",
                          str(tmp_path / "empty"), "--out", str(tmp_path / "shards"), "--quiet"])
    assert res.exit_code == 1, res.output
    assert "no motion could be labelled (3 errors" in res.output
    rep = label.read_report(tmp_path / "shards")
    assert len(rep) == 3 and all(x["status"] == "error" for x in rep.values())


@contextlib.contextmanager
def _another_thread():
    """A second thread of this process, waiting, while the block runs."""
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        yield
    finally:
        stop.set()
        other.join()


def test_workers_fork_beside_tqdms_monitor_not_beside_other_threads(monkeypatch):
    """label_pool.start_method forks where no other thread could hold a lock at the fork.
    tqdm's monitor thread (started by any bar, a disabled one too, so by match_all before
    label_all in one process) does not count; any other thread does, and so does torch."""
    import threading

    from tqdm import tqdm

    monkeypatch.delitem(sys.modules, "torch", raising=False)
    bar = tqdm(range(2), disable=True)  # starts tqdm's monitor
    try:
        assert any(t.name == "tqdm_monitor" for t in threading.enumerate())
        assert label_pool.start_method() == "fork"
        with _another_thread():
            assert label_pool.start_method() == "spawn"
        assert label_pool.start_method() == "fork"
        monkeypatch.setitem(sys.modules, "torch", object())
        assert label_pool.start_method() == "spawn"
    finally:
        bar.close()


# ---------------------------------------------------------------- edges a wrong version passed
def _label_list(u, out, records, **kw):
    r = u["root"]
    kw.setdefault("shard_size", 2)
    return label.label_all(records, r / "kitml", r / "amass", r / "body_models", out,
                           progress=False, quiet=True, log=lambda m: None, **kw)


def _good(u, i):
    return copy.deepcopy(u["records"][u["ids"][i]])


@pytest.mark.parametrize("key", ["kitml_frames", "amass_frames"])
def test_a_frame_count_that_changed_since_matching_is_a_label_error(universe, tmp_path, key):
    """The table says one frame more than the file holds: the motion is refused (an error
    naming the change), not labelled on a timeline the table never checked."""
    rec = _good(universe, 0)
    rec[key] += 1
    s = _label_list(universe, tmp_path, [rec])
    assert s.labelled == [] and list(s.errors) == [rec["id"]]
    assert "the file changed, rerun match" in s.errors[rec["id"]]


def test_a_record_without_a_string_amass_path_is_worded_as_such(universe, tmp_path):
    rec = _good(universe, 0)
    rec["amass_path"] = 5
    s = _label_list(universe, tmp_path, [rec])
    assert "match record has no AMASS path (5)" in s.errors[rec["id"]]


def test_a_path_refused_at_label_time_says_why(universe, tmp_path):
    """An amass_path that would leave the root is refused with resolve_in_root's words, not
    reported as a file that vanished."""
    rec = _good(universe, 0)
    rec["amass_path"] = "../outside_poses.npz"
    s = _label_list(universe, tmp_path, [rec])
    msg = s.errors[rec["id"]]
    assert "refused" in msg and "file not found" not in msg


def test_a_part_of_another_n_holding_its_lock_is_refused(universe, tmp_path):
    """Parts of different N share ids (crc32 % 2 vs % 3): 1/3 must not run beside 1/2."""
    lock = S.FileLock(tmp_path / "label-p1of2.lock").acquire()
    try:
        with pytest.raises(label.LabelError, match="label-p1of2.lock"):
            run_label(universe, tmp_path, part="1/3")
    finally:
        lock.release()


def test_shards_are_cut_in_id_order_whatever_the_table_order(universe, reference, tmp_path):
    ref_out, _ = reference
    records = [universe["records"][i] for i in sorted(universe["records"], reverse=True)]
    _label_list(universe, tmp_path, records)
    assert shard_bytes(tmp_path) == shard_bytes(ref_out)


def test_overwrite_of_a_full_run_starts_a_new_report(universe, tmp_path):
    """--overwrite on a full run deletes the report too: ids of the old table that the new
    one lacks are not reported any more."""
    run_label(universe, tmp_path)
    keep = [_good(universe, 0), _good(universe, 1)]
    _label_list(universe, tmp_path, keep, overwrite=True)
    assert sorted(label.read_report(tmp_path)) == sorted(r["id"] for r in keep)


def test_a_part_run_removes_its_own_leftover_partial(universe, tmp_path):
    tmp_path.mkdir(exist_ok=True)
    mine = tmp_path / f"shard-p1of2-00042.h5{S.PARTIAL_SUFFIX}"
    other = tmp_path / f"shard-p2of2-00042.h5{S.PARTIAL_SUFFIX}"  # another part's: kept
    mine.write_bytes(b"half written")
    other.write_bytes(b"half written")
    run_label(universe, tmp_path, part="1/2")
    assert not mine.exists() and other.exists()


def test_shard_size_zero_is_refused(universe, tmp_path):
    with pytest.raises(ValueError, match="shard_size must be >= 1"):
        run_label(universe, tmp_path, shard_size=0)


def test_frames_per_second_counts_amass_frames():
    """The summary's rate is of AMASS frames (what FK and detection process)."""
    s = label.LabelSummary("out", amass_frames=300, kitml_frames=100, seconds=2.0)
    assert s.frames_per_second == 150.0
    assert label.LabelSummary("out", amass_frames=300).frames_per_second == 0.0


# ---------------------------------------------------------------- edges a wrong version passed (locks)
def _fds_on(path):
    """This process's descriptors open on ``path`` (or on the file it named, since unlinked)."""
    target = os.path.realpath(path)
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            link = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if link in (target, target + " (deleted)"):
            out.append(int(fd))
    return out


def test_a_lock_released_while_waiting_is_taken(tmp_path):
    """wait=5: a lock its holder releases after 0.2 s is taken then, not refused at once.
    Catches ``wait`` ignored."""
    path = tmp_path / "x.lock"
    first = L.FileLock(path).acquire()
    timer = threading.Timer(0.2, first.release)
    timer.start()
    t0 = time.monotonic()
    try:
        with L.FileLock(path, wait=5.0) as second:
            assert second.held and time.monotonic() - t0 >= 0.15
    finally:
        timer.join()


def test_refused_tries_and_a_release_leave_no_descriptor(tmp_path):
    """Waiting 0.1 s on a held lock tries ~10 times: each try's descriptor is closed; a
    release closes the holder's. Catches either descriptor leaked."""
    path = tmp_path / "x.lock"
    holder = L.FileLock(path).acquire()
    assert _fds_on(path) == [holder._fd]
    with pytest.raises(L.LockHeld):
        L.FileLock(path, wait=0.1).acquire()
    assert _fds_on(path) == [holder._fd]
    holder.release()
    assert _fds_on(path) == [] and not holder.held


def test_a_lock_file_unlinked_between_open_and_flock_is_retried(tmp_path, monkeypatch):
    """The previous holder removes the file between our open() and flock(): the flock then
    locks a file nobody else sees, and acquire must start again on the current one.
    Catches the inode check dropped (the lock would be held on the deleted file)."""
    path = tmp_path / "x.lock"
    real = fcntl.flock
    calls = []

    def flock(fd, op):
        calls.append(op)
        if len(calls) == 1:
            os.unlink(path)  # what release() of the holder before us does
        return real(fd, op)
    monkeypatch.setattr(fcntl, "flock", flock)
    lock = L.FileLock(path).acquire()
    monkeypatch.setattr(fcntl, "flock", real)
    try:
        assert len(calls) == 2  # one try on the unlinked file, one on the new file
        assert os.fstat(lock._fd).st_ino == os.stat(path).st_ino
        assert L.lock_is_held(path)
    finally:
        lock.release()


def test_the_holder_s_record_replaces_a_longer_stale_one(tmp_path):
    """A dead holder's record of 1000+ bytes is replaced, not overwritten in part (the rest
    would make the file unreadable JSON). Catches the truncate dropped and the note lost."""
    path = tmp_path / "x.lock"
    path.write_text(json.dumps({"pid": 1, "host": "h", "started": "s", "command": "x" * 1000}))
    with L.FileLock(path, note="label --out y"):
        got = L.read_lock_holder(path)
        assert got is not None and set(got) == {"pid", "host", "started", "command"}
        assert (got["pid"], got["host"], got["command"]) == (os.getpid(), socket.gethostname(),
                                                             "label --out y")
        assert path.read_text().endswith("}\n") and len(path.read_text()) < 200


def test_release_leaves_another_holder_s_file_in_place(tmp_path):
    """A's lock file was removed and B holds a new one at the same path: A's release must
    not remove B's file. Catches the inode comparison dropped from release()."""
    path = tmp_path / "x.lock"
    a = L.FileLock(path).acquire()
    os.unlink(path)
    b = L.FileLock(path).acquire()
    a.release()
    assert path.exists() and L.lock_is_held(path)
    b.release()
    assert not path.exists()


def test_releasing_twice_is_harmless(tmp_path):
    """Catches release() without its "not held" early return (it would fstat None)."""
    path = tmp_path / "x.lock"
    with L.FileLock(path) as lock:
        lock.release()
        assert not lock.held
    lock.release()
    assert not path.exists()


def test_a_holder_whose_record_is_unreadable_is_another_process(tmp_path):
    """A held lock whose file is not JSON (a holder that has not written its record yet, or
    garbage): the refusal says "another process". Catches read_lock_holder letting the
    JSON error out, and the message naming process None on None."""
    path = tmp_path / "x.lock"
    with L.FileLock(path):
        path.write_text("{half a rec")
        assert L.read_lock_holder(path) is None
        with pytest.raises(L.LockHeld) as err:
            L.FileLock(path).acquire()
        assert str(err.value) == f"{path} is held by another process"
        assert err.value.holder == {}


# ---------------------------------------------------------------- edges a wrong version passed (label_pool)
def _step(m, settings):
    """0 is slow (still running when 1 kills its worker), 1 dies, 2 raises when asked."""
    if m["id"] == 0:
        time.sleep(0.5)
    if m["id"] == 1:
        os._exit(3)  # what the OOM killer does to a worker
    if m["id"] == 2 and settings == "raise":
        raise ValueError("task 2 failed")
    return m["id"] * 10


def _tasks(n):
    return [{"id": i, "amass_path": f"x/{i}.npz"} for i in range(n)]


def test_a_crash_blames_only_the_killer_and_keeps_the_order_past_the_window():
    """40 tasks, 2 workers: the window holds 16, so 24 wait when task 1 kills its worker
    while the parent waits on the slow task 0. Every task comes back once, in order; only
    task 1 is reported, through ``died``. Catches: the suspects' loop falling through to new
    tasks between two reruns (out of order), the pool not rebuilt after the crash (task 0
    blamed), the default message used instead of ``died``."""
    died = []
    got = list(label_pool.results_pool(_tasks(40), None, 2, _step,
                                       died=lambda m: died.append(m["id"]) or ("died", m["id"])))
    assert [m["id"] for m, _ in got] == list(range(40))
    assert [r for _, r in got] == [0, ("died", 1)] + [10 * i for i in range(2, 40)]
    assert died == [1]


def test_a_task_s_exception_during_the_reruns_reaches_the_caller():
    """An exception raised by a task is not a dead worker: after a crash, the rerun of task 2
    raises its ValueError to the caller instead of reporting it as died (catching every
    exception around the reruns)."""
    seen = []
    with pytest.raises(ValueError, match="task 2 failed"):
        for m, r in label_pool.results_pool(_tasks(6), "raise", 2, _step):
            seen.append((m["id"], r[0] if isinstance(r, tuple) else r))
    assert seen == [(0, 0), (1, "error")]


def _logged(m, settings):
    with open(Path(settings) / "calls", "a") as fh:
        fh.write(f"{m}\n")
    if m == 0:
        raise ValueError("task 0 failed")
    return m


def test_a_task_that_raises_is_not_run_again(tmp_path):
    """An exception in a task stops the results there: it is not taken for a crash, which
    would rebuild the pool and run the task (and the others in flight) a second time."""
    with pytest.raises(ValueError, match="task 0 failed"):
        list(label_pool.results_pool([0, 1, 2, 3], str(tmp_path), 2, _logged))
    calls = (tmp_path / "calls").read_text().split()
    assert calls.count("0") == 1 and all(calls.count(c) == 1 for c in calls)


def _nap(m, settings):
    time.sleep(0.3)
    return m


def test_closing_the_results_early_stops_the_workers():
    """label closes the generator when it stops early (Ctrl-C, an error): the pool is shut
    down then and there, no worker process is left running (the ``finally`` dropped)."""
    before = set(multiprocessing.active_children())
    results = label_pool.results_pool(list(range(8)), None, 2, _nap)
    assert next(results) == (0, 0)
    assert len(set(multiprocessing.active_children()) - before) == 2
    results.close()
    assert set(multiprocessing.active_children()) - before == set()


ORPHAN = """
import os, sys, time
from pathlib import Path
from contactprep import label_pool

def wait(m, folder):
    (Path(folder) / str(os.getpid())).touch()
    time.sleep(60)

if __name__ == "__main__":
    for _ in label_pool.results_pool([0, 1], sys.argv[1], 2, wait):
        pass
"""


def test_workers_leave_when_the_parent_is_killed_while_they_wait(tmp_path):
    """Workers busy with a long task (or idle on the task queue) when their parent is
    SIGKILLed exit within a moment (the watchdog thread of ``_init_worker``): without it, or
    with a watchdog that only returns, they would outlive the parent."""
    proc = subprocess.Popen([sys.executable, "-c", ORPHAN, str(tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = []
    try:
        deadline = time.monotonic() + 30
        while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
            workers = [int(p.name) for p in tmp_path.iterdir()]
            time.sleep(0.02)
        assert len(workers) == 2, "the workers did not start"
        proc.kill()
        proc.wait(timeout=30)
        deadline = time.monotonic() + 5
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(w) for w in workers), "workers outlived their parent"
    finally:
        if proc.poll() is None:
            proc.kill()
        for w in workers:
            if _alive(w):
                os.kill(w, 9)


def _parent_alive(m, settings):
    return label_pool.parent_alive()


def test_parent_alive_is_true_in_a_worker_of_a_live_parent():
    """parent_alive compares the worker's parent pid with the one it was given (not its own
    pid: a worker would then take itself for an orphan and quit before writing its shard,
    which label's motion-by-motion fallback hides)."""
    assert label_pool.parent_alive()  # outside a pool
    assert [r for _, r in label_pool.results_pool([0, 1], None, 2, _parent_alive)] == [True, True]


class _FakeTorch:
    threads = None

    def set_num_threads(self, n):
        self.threads = n


def _threads(m, settings):
    from threadpoolctl import threadpool_info

    return (sys.modules["torch"].threads,
            [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"])


def test_a_worker_runs_one_blas_and_one_torch_thread(monkeypatch):
    """Workers are the parallelism: each sets torch's threads (when torch is loaded) and
    BLAS's to 1, whatever the parent had (here 2 BLAS threads, inherited by the fork)."""
    from threadpoolctl import threadpool_limits

    monkeypatch.setitem(sys.modules, "torch", _FakeTorch())
    monkeypatch.setattr(label_pool, "start_method", lambda: "fork")  # the fake lives here only
    with threadpool_limits(2, user_api="blas"):
        (_, (torch_threads, blas)), = label_pool.results_pool([0], None, 1, _threads)
    assert torch_threads == 1
    assert blas and set(blas) == {1}


def test_another_thread_means_spawn_even_before_tqdm_is_imported(monkeypatch):
    """Without tqdm's monitor module loaded, every other thread still counts (not: no
    monitor class, so no thread counts)."""
    monkeypatch.delitem(sys.modules, "torch", raising=False)
    monkeypatch.delitem(sys.modules, "tqdm._monitor", raising=False)
    with _another_thread():
        assert label_pool.start_method() == "spawn"
