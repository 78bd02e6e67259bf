"""HumanML3D: match over its index, label on its timeline (plain + mirror), export.

The expected joints are computed here from the rules of HumanML3D's raw_pose_processing
(SMPL+H male model if the stored gender is the text 'male', else female; first 10 betas;
poses[::int(fps / 20)]; @ [[1,0,0],[0,0,1],[0,1,0]]; trims; [start:end]; x negated; the
mirror swaps left/right chains) with a forward kinematics written in this file (scipy
rotations on the synthetic model's arrays), not with contactprep's.
"""
from __future__ import annotations

import copy
import json
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from contactprep import humanml3d as H
from contactprep import label
from contactprep.body import joints_and_heels, joints_from_poses, load_model
from contactprep.cli import main
from contactprep.contacts import detect_contacts
from contactprep.io import amass, shards
from contactprep.io.humanml3d import parse_index
from contactprep.match import match_humanml3d, format_summary
from contactprep.synth import make_body_model, make_sequence, synthetic_model

M_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, 1, 0]])
RIGHT = [2, 5, 8, 11, 14, 17, 19, 21]
LEFT = [1, 4, 7, 10, 13, 16, 18, 20]

# name: (AMASS path written on disk, index source_path, fps, seconds, gender, start, end,
#        expected status, expected trim, expected step, expected frames)
CASES = {
    "000000": ("KIT/3/walk_a_poses.npz", "./pose_data/KIT/3/walk_a_poses.npy",
               100.0, 4.0, "male", 5, 60, "matched", 0, 5, 55),
    # today's name on disk, the old one in the index: 3 s trim, a negative end (drops one)
    "000001": ("HDM05/bk/walk_b_poses.npz", "./pose_data/MPI_HDM05/bk/walk_b_poses.npy",
               120.0, 5.0, "female", 2, -1, "matched", 60, 6, 37),
    "000002": ("Eyes_Japan_Dataset/aita/turn_c_poses.npz",
               "./pose_data/Eyes_Japan_Dataset/aita/turn_c_poses.npy",
               60.0, 4.5, "male", 0, 30, "matched", 60, 3, 30),
    # 59.94 fps: HumanML3D's int(59.94 / 20) = 2, so every 2nd frame
    "000003": ("TotalCapture/s1/walk_d_poses.npz", "./pose_data/TotalCapture/s1/walk_d_poses.npy",
               59.94, 3.0, "male", 10, 50, "matched", 20, 2, 40),
    "000004": ("PosePrior/03099/stand_e_poses.npz", "./pose_data/MPI_Limits/03099/stand_e_poses.npy",
               100.0, 3.0, "neutral", 0, 40, "matched", 20, 5, 40),
    # old name on disk, today's name in the index: the 0.5 s trim still applies
    "000005": ("Transitions_mocap/m1/jump_f_poses.npz",
               "./pose_data/Transitions/m1/jump_f_poses.npy",
               120.0, 2.5, "female", 5, 35, "matched", 10, 6, 30),
    # gender stored as bytes: HumanML3D's `bdata['gender'] == 'male'` is False -> female model
    "000006": ("BioMotionLab_NTroje/rub001/walk_g_poses.npz",
               "./pose_data/BioMotionLab_NTroje/rub001/walk_g_poses.npy",
               100.0, 2.0, b"male", 0, 30, "matched", 0, 5, 30),
    "000007": (None, "./pose_data/humanact12/humanact12/P01G01R01F0001T0064A0101.npy",
               0, 0, None, 0, -1, "humanact12", None, None, None),
    # the index asks for more frames than the file has after the trim
    "000008": ("MoSh/50002/run_h_poses.npz", "./pose_data/MPI_mosh/50002/run_h_poses.npy",
               100.0, 2.0, "male", 0, 41, "length_mismatch", 0, 5, 40),
    "000009": (None, "./pose_data/CMU/01/missing_poses.npy", 0, 0, None, 0, 10,
               "amass_missing", None, None, None),
}
KINDS = ["walk", "walk", "turn", "walk", "stand", "jump", "walk", "", "run", ""]


@pytest.fixture(scope="module")
def universe(tmp_path_factory):
    root = tmp_path_factory.mktemp("hml3d")
    bm = root / "body_models"
    for g in ("male", "female"):
        make_body_model(bm / "smplh" / g / "model.npz", g, seed=0)
    seqs = {}
    for (name, case), kind in zip(CASES.items(), KINDS):
        path, _, fps, seconds, gender = case[:5]
        if path is None:
            continue
        rng = np.random.default_rng(int(name))
        g = gender.decode() if isinstance(gender, bytes) else gender
        poses, trans, betas, _ = make_sequence(kind, fps, seconds, rng, synthetic_model(g))
        amass.write_npz(root / "amass" / path, {
            "poses": poses, "trans": trans, "betas": betas, "gender": np.array(gender),
            "mocap_framerate": np.array(fps), "dmpls": np.zeros((len(poses), 8))})
        seqs[name] = (poses, trans, betas, fps)
    lines = ["source_path,start_frame,end_frame,new_name"]
    lines += [f"{c[1]},{c[5]},{c[6]},{n}.npy" for n, c in CASES.items()]
    index = root / "index.csv"
    index.write_text("\n".join(lines) + "\n")
    return root, index, bm, seqs


def _fk_body(model_path, poses, trans, betas):
    """SMPL-H body joints (T, 22, 3), z up, float64: regressed shaped rest joints, then the
    kinematic chain with scipy rotations (first 10 betas)."""
    m = np.load(model_path)
    v = m["v_template"] + m["shapedirs"][:, :, :10] @ betas[:10]
    rest = m["J_regressor"] @ v
    parents = m["kintree_table"][0].astype(np.int64)
    t = len(poses)
    rot = Rotation.from_rotvec(poses[:, :66].reshape(-1, 3)).as_matrix().reshape(t, 22, 3, 3)
    glob = np.empty((t, 22, 3, 3))
    pos = np.empty((t, 22, 3))
    glob[:, 0], pos[:, 0] = rot[:, 0], rest[0] + trans
    for j in range(1, 22):
        p = parents[j]
        glob[:, j] = glob[:, p] @ rot[:, j]
        pos[:, j] = pos[:, p] + np.einsum("tik,k->ti", glob[:, p], rest[j] - rest[p])
    return pos


def _expected_native(name, n_native):
    c = CASES[name]
    step, trim = c[9], c[8]
    return np.arange(n_native)[::step][trim:][c[5]:c[6]]


def test_index_rules():
    assert H.parse_source("./pose_data/MPI_HDM05/bk/x_poses.npy") == H.Source(
        "amass", "MPI_HDM05", ("MPI_HDM05/bk/x_poses.npz", "HDM05/bk/x_poses.npz"), 60)
    assert H.parse_source("./pose_data/Transitions/a/b_poses.npy").trim_frames == 10
    assert H.parse_source("./pose_data/PosePrior/a/b_poses.npy").trim_frames == 20
    assert H.parse_source("./pose_data/KIT/3/a_poses.npy").candidates == ("KIT/3/a_poses.npz",)
    assert H.parse_source("./pose_data/humanact12/humanact12/x.npy").kind == "humanact12"
    assert H.parse_source("/elsewhere/x.npy") is None
    assert [H.subsample_step(f) for f in (120, 100, 60, 59.94, 50, 30, 19.9)] == [6, 5, 3, 2, 2, 1, 0]
    # frame k of motion 000001 (120 fps, 3 s trim, [2:-1]) is native frame (60 + 2 + k) * 6
    idx = H.native_frames(600, 6, 60, 2, -1)
    assert idx[0] == 372 and idx[-1] == 98 * 6 and len(idx) == 37
    assert H.body_model_gender("male") == "male"
    assert [H.body_model_gender(g) for g in ("female", "neutral", "b'male'", "Male")] == ["female"] * 4
    with pytest.raises(Exception, match="line 3: new_name"):
        parse_index("source_path,start_frame,end_frame,new_name\na,0,1,x.npy\nb,0,1,x.npy\n", "F")
    with pytest.raises(Exception, match="not integers"):
        parse_index("source_path,start_frame,end_frame,new_name\na,0,z,x.npy\n", "F")
    from contactprep.io import InputError
    with pytest.raises(InputError, match="F: malformed CSV .*field larger than field limit"):
        parse_index("source_path,start_frame,end_frame,new_name\n" + "a" * 200000 + ",0,1,x.npy\n", "F")


def test_mirror_swaps_exactly():
    j = np.arange(2 * 22 * 3, dtype=np.float32).reshape(2, 22, 3)
    m = H.mirror_joints(j)
    assert np.array_equal(m[:, 7], j[:, 8] * [-1, 1, 1]) and np.array_equal(m[:, 10], j[:, 11] * [-1, 1, 1])
    assert np.array_equal(m[:, 0], j[:, 0] * [-1, 1, 1]) and np.array_equal(m[:, 12], j[:, 12] * [-1, 1, 1])
    assert np.array_equal(H.mirror_joints(m), j)
    c = np.array([[1, 0, 0, 0], [0, 1, 1, 0]])
    assert H.mirror_feet(c).tolist() == [[0, 1, 0, 0], [1, 0, 0, 1]]
    # new_joint_vecs order: left ankle, left foot, right ankle, right foot; last frame dropped
    assert H.vec_contacts(np.array([[1, 0, 0, 0], [0, 1, 0, 0], [1, 1, 1, 1]])).tolist() == \
        [[1, 0, 0, 0], [0, 0, 1, 0]]


def test_match_statuses_and_frames(universe):
    root, index, _, _ = universe
    recs = {r["id"]: r for r in match_humanml3d(root / "amass", index, progress=False)}
    assert sorted(recs) == sorted(CASES)
    for name, c in CASES.items():
        r = recs[name]
        assert r["status"] == c[7], (name, r)
        assert r["dataset"] == "humanml3d" and r["source_path"] == c[1]
        if c[7] in ("matched", "length_mismatch"):
            assert (r["trim_frames"], r["step"], r["frames"]) == (c[8], c[9], c[10]), name
            assert r["amass_path"] == c[0]
    assert recs["000001"]["subdatasets_tried"] == ["MPI_HDM05", "HDM05"]
    assert recs["000005"]["subdatasets_tried"] == ["Transitions", "Transitions_mocap"]
    assert [recs[n]["body_model"] for n in ("000000", "000001", "000004", "000006")] == \
        ["male", "female", "female", "female"]
    assert "[0:41]" in recs["000008"]["reason"] and "40 after dropping" in recs["000008"]["reason"]
    text = format_summary(list(recs.values()))
    rows = dict(ln.split() for ln in text.splitlines()[2:7])
    assert rows == {"matched": "7", "length_mismatch": "1", "amass_missing": "1",
                    "amass_invalid": "0", "humanact12": "1"}
    assert "usable: 7 motions (and their 7 mirrors)" in text


@pytest.fixture(scope="module")
def labelled(universe):
    root, index, bm, _ = universe
    runner = CliRunner()
    res = runner.invoke(main, ["match", "--dataset", "humanml3d", "--index", str(index),
                               "--amass", str(root / "amass"), "--out", str(root / "m.jsonl"),
                               "--quiet"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["label", "--matches", str(root / "m.jsonl"), "--amass",
                               str(root / "amass"), "--body-models", str(bm), "--out",
                               str(root / "S"), "--preset", "humor", "--heel", "ankle", "--quiet"])
    assert res.exit_code == 0, res.output
    assert "labelled 7 motion(s) this run" in res.output and "skipped 3, errors 0" in res.output
    return root / "S"


def test_label_joints_equal_humanml3d_rules(universe, labelled):
    root, _, bm, seqs = universe
    s = shards.open_shards(labelled)
    matched = [n for n, c in CASES.items() if c[7] == "matched"]
    assert sorted(s.ids) == sorted(matched + ["M" + n for n in matched])
    for name in matched:
        poses, trans, betas, fps = seqs[name]
        c = CASES[name]
        step, trim = c[9], c[8]
        gender = "male" if c[4] == "male" else "female"
        j = _fk_body(bm / "smplh" / gender / "model.npz", poses[::step], trans[::step], betas)
        j = (j @ M_UP)[trim:][c[5]:c[6]]
        j[..., 0] *= -1
        jm = j.copy()
        jm[..., 0] *= -1
        jm[:, RIGHT + LEFT] = jm[:, LEFT + RIGHT]
        rec, mir = s[name], s["M" + name]
        assert rec.mmm_joints is None and rec.joints.shape == (c[10], 22, 3)
        assert np.abs(rec.joints - j).max() < 1e-4, name
        assert np.abs(mir.joints - jm).max() < 1e-4, name
        assert rec.attrs["dataset"] == "humanml3d" and rec.attrs["mirrored"] is False
        assert mir.attrs["mirrored"] is True and rec.attrs["body_model"] == gender
        assert rec.texts == []


def test_label_contacts_native_rate_mapped(universe, labelled):
    root, _, bm, seqs = universe
    s = shards.open_shards(labelled)
    seen = set()
    for name, c in CASES.items():
        if c[7] != "matched":
            continue
        poses, trans, betas, fps = seqs[name]
        gender = "male" if c[4] == "male" else "female"
        model = load_model(bm / "smplh" / gender / "model.npz", posedirs=False)
        det = detect_contacts(joints_from_poses(model, poses, trans, betas[:10]), fps,
                              preset="humor")
        idx = _expected_native(name, len(poses))
        rec, mir = s[name], s["M" + name]
        assert np.array_equal(rec.contacts, det.contacts[idx].astype(np.uint8)), name
        assert np.array_equal(rec.foot_heights, det.foot_heights[idx].astype(np.float32))
        assert np.array_equal(mir.contacts, rec.contacts[:, [1, 0, 3, 2]])
        assert np.array_equal(mir.foot_heights, rec.foot_heights[:, [1, 0, 3, 2]])
        seen |= set(np.unique(rec.contacts).tolist())
    assert seen == {0, 1}
    import h5py
    with h5py.File(shards.shard_files(labelled)[0]) as f:
        assert int(f.attrs["schema_version"]) == 3 and list(f.attrs["datasets"]) == ["humanml3d"]
        assert "joints" in f and "mmm_joints" not in f
        assert json.loads(f.attrs["config"])["dataset"] == "humanml3d"


def test_label_resumes_and_heel_vertex(universe, labelled, tmp_path):
    root, _, bm, seqs = universe
    res = CliRunner().invoke(main, ["label", "--matches", str(root / "m.jsonl"), "--amass",
                                    str(root / "amass"), "--body-models", str(bm), "--out",
                                    str(labelled), "--quiet"])
    assert res.exit_code == 0 and "0 motion(s) this run, 7 already in shards" in res.output
    res = CliRunner().invoke(main, ["label", "--matches", str(root / "m.jsonl"), "--amass",
                                    str(root / "amass"), "--body-models", str(bm), "--out",
                                    str(tmp_path / "V"), "--preset", "metric", "--heel",
                                    "vertex", "--quiet"])
    assert res.exit_code == 0, res.output
    poses, trans, betas, fps = seqs["000001"]
    model = load_model(bm / "smplh" / "female" / "model.npz")
    j, hv = joints_and_heels(model, poses, trans, betas[:10])
    det = detect_contacts(j, fps, preset="metric", heel="vertex", heel_vertices=hv)
    rec = shards.open_shards(tmp_path / "V")["000001"]
    assert np.array_equal(rec.contacts, det.contacts[_expected_native("000001", len(poses))])


def test_export_vecs(labelled, tmp_path):
    s = shards.open_shards(labelled)
    vecs = tmp_path / "vecs"
    vecs.mkdir()
    rng = np.random.default_rng(0)
    given = {}
    for rid in s.ids:
        v = rng.normal(size=(s[rid].n_frames - 1, 263)).astype(np.float32)
        given[rid] = v
        np.save(vecs / f"{rid}.npy", v)
    np.save(vecs / "000002.npy", given["000002"][:-1])          # one row short: an error
    np.save(vecs / "000007.npy", np.zeros((5, 263), np.float32))  # HumanAct12: no labels
    res = CliRunner().invoke(main, ["export", "humanml3d", "--shards", str(labelled), "--out",
                                    str(tmp_path / "out"), "--vecs", str(vecs),
                                    "--copy-unlabelled"])
    assert res.exit_code == 0, res.output
    assert "000002" in res.output and "28 rows" in res.output
    out = tmp_path / "out"
    for rid in s.ids:
        c = np.load(out / "contacts" / f"{rid}.npy")
        rec = s[rid]
        assert c.dtype == np.float32 and c.shape == (rec.n_frames - 1, 4)
        assert np.array_equal(c, rec.contacts[:-1][:, [0, 2, 1, 3]])
        if rid == "000002":  # an error: copied as it was (the folder is complete), and listed
            assert np.array_equal(np.load(out / "new_joint_vecs" / "000002.npy"), given[rid][:-1])
            continue
        v = np.load(out / "new_joint_vecs" / f"{rid}.npy")
        assert v.dtype == np.float32 and v.shape == given[rid].shape
        assert np.array_equal(v[:, 259:263], c)
        assert np.array_equal(v[:, :259].view(np.uint32), given[rid][:, :259].view(np.uint32))
    assert np.array_equal(np.load(out / "new_joint_vecs" / "000007.npy"), np.zeros((5, 263)))
    report = json.loads((out / "export_report.json").read_text())
    assert list(report["errors"]) == ["000002"] and report["copied_unchanged"] == ["000002", "000007"]
    assert sorted(p.stem for p in (out / "new_joint_vecs").glob("*.npy")) == sorted(p.stem for p in vecs.glob("*.npy"))


def test_velocity_contacts_rule():
    j = np.zeros((4, 22, 3))
    j[1:, 7, 0] = [0.0, 0.05, 0.05]   # left ankle: still, moves 0.05 m (0.0025 m^2), still
    c = H.velocity_contacts(j)
    assert c.shape == (3, 4) and c[:, 0].tolist() == [1.0, 0.0, 1.0] and c[:, 1:].all()
    # Strictly below the threshold, as HumanML3D's foot_detect: a squared step of exactly
    # 0.25 m^2 (0.5 m, exact in binary) is not planted at threshold 0.25, just above it is.
    j[1:, 7, 0] = [0.0, 0.5, 0.5]
    assert H.velocity_contacts(j, threshold=0.25)[:, 0].tolist() == [1.0, 0.0, 1.0]
    assert H.velocity_contacts(j, threshold=0.25 + 1e-12)[:, 0].tolist() == [1.0, 1.0, 1.0]


def test_kitml_tables_unchanged_by_dataset_option(tmp_path):
    res = CliRunner().invoke(main, ["match", "--dataset", "humanml3d", "--amass", str(tmp_path),
                                    "--kitml", str(tmp_path), "--out", str(tmp_path / "m")])
    assert res.exit_code == 2 and "--kitml: not used with --dataset humanml3d" in res.output
    res = CliRunner().invoke(main, ["match", "--amass", str(tmp_path), "--out", str(tmp_path / "m")])
    assert res.exit_code == 2 and "Missing option '--kitml'" in res.output


def test_benchmark_script_quick():
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, str(root / "benchmarks" / "humanml3d_contacts.py"),
                          "--quick"], cwd=root, capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert res.returncode == 0, res.stdout + res.stderr
    rows = {ln.split(" | ")[0][2:]: ln.split(" | ")[1:3] for ln in res.stdout.splitlines()
            if ln.startswith("| ") and not ln.startswith("| labels")}
    assert set(rows) == {"humor", "metric", "humanml3d"} and rows["humanml3d"][0] == "1.000"
    assert 0.5 < float(rows["humor"][0]) < 1 and 0.5 < float(rows["humor"][1]) <= 1


def test_kitml_stages_refuse_humanml3d_shards(labelled):
    from contactprep.io import InputError

    with pytest.raises(InputError, match="holds humanml3d records; this needs kitml shards"):
        shards.open_shards(labelled, dataset="kitml")
    assert len(shards.open_shards(labelled, dataset="humanml3d")) == 14


def test_vec_contact_columns_on_humanml3d_sample():
    """HumanML3D's own sample: columns 259-262 are (left ankle, left foot, right ankle,
    right foot) under the 0.002 m^2 rule, row t from frames t -> t + 1 of the motion."""
    from pathlib import Path

    d = Path(__file__).parent / "data" / "humanml3d_sample"
    joints = np.load(d / "012314_new_joints.npy")     # recovered from the vectors: T - 1 rows
    vecs = np.load(d / "012314_new_joint_vecs.npy")
    assert joints.shape == (170, 22, 3) and vecs.shape == (170, 263)
    ours = H.velocity_contacts(joints)                  # rows 0..168 (row 169 needs frame 170)
    assert np.array_equal(ours, vecs[:-1, 259:263])
    swapped = ours[:, [2, 3, 0, 1]]
    assert (swapped == vecs[:-1, 259:263]).mean() < 0.7


def test_match_strict_does_not_count_humanact12_motions(universe, tmp_path):
    """HumanAct12 motions are never in AMASS: summarised, not reported as failures; --strict
    fails here only for the motions that really did not match."""
    root, index, _, _ = universe
    res = CliRunner().invoke(main, [
        "match", "--dataset", "humanml3d", "--index", str(index), "--amass", str(root / "amass"),
        "--out", str(tmp_path / "m.jsonl"), "--quiet", "--strict"])
    failed = [ln.split()[0] for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 1 and sorted(failed) == sorted(
        n for n, c in CASES.items() if c[7] not in ("matched", "humanact12")), res.stderr
    assert "humanact12" in res.stdout  # in the summary


def test_plot_contacts_of_humanml3d_shards(labelled, tmp_path):
    """Drawn on the records' own 20 fps axis; --glb (MMM joints) is refused with the reason."""
    from contactprep import plots

    rec = shards.open_shards(labelled)[sorted(shards.open_shards(labelled).ids)[0]]
    d = plots.contact_plot_data(rec)
    assert d["fps"] == 20.0 and d["times"][1] == pytest.approx(0.05)
    res = CliRunner().invoke(main, ["plot-contacts", "--shards", str(labelled), "--grid", "1",
                                    "--out", str(tmp_path / "c.png"), "--glb", str(tmp_path / "c.glb")])
    assert res.exit_code == 2 and "HumanML3D" in res.output and "SMPL joints only" in res.output
    assert not (tmp_path / "c.png").exists() and not (tmp_path / "c.glb").exists()  # refused first
    assert d["labels"][0] == "left ankle" and d["joints"][0] == "SMPL 7"  # not the MMM heel


def test_export_copy_unlabelled_needs_vecs(labelled, tmp_path):
    res = CliRunner().invoke(main, ["export", "humanml3d", "--shards", str(labelled), "--out",
                                    str(tmp_path / "ex"), "--copy-unlabelled"])
    assert res.exit_code == 2 and "give --vecs" in res.output and not (tmp_path / "ex").exists()


# ---------------------------------------------------------------- edges a wrong version passed
MATCHED = {n: c[10] for n, c in CASES.items() if c[7] == "matched"}  # name -> frames


def _label(u, out, records, **kw):
    root, _, bm, _ = u
    return label.label_all(records, None, root / "amass", bm, out, progress=False, quiet=True,
                           log=lambda m: None, **kw)


def _records(u):
    root, index, _, _ = u
    return match_humanml3d(root / "amass", index, progress=False)


def test_shard_size_counts_a_motion_and_its_mirror_as_two(universe, tmp_path):
    s = _label(universe, tmp_path, _records(universe), shard_size=2)
    # 7 matched motions, 2 records each, 2 records a shard: one motion (and its mirror) a shard
    assert len(s.shards_written) == len(MATCHED) == 7
    where = shards.read_index(tmp_path)["index"]  # id -> shard name
    for name in s.shards_written:
        ids = sorted(i for i, n in where.items() if n == name)
        assert len(ids) == 2 and ids[1] == "M" + ids[0]


def test_summary_frames_include_the_mirrors_and_report_the_motion_s_own(universe, tmp_path):
    s = _label(universe, tmp_path, _records(universe))
    assert s.kitml_frames == 2 * sum(MATCHED.values()) == 2 * 262
    report = label.read_report(tmp_path)
    assert {n: report[n]["n_frames"] for n in MATCHED} == MATCHED


def test_a_record_whose_frame_count_no_longer_fits_is_refused(universe, tmp_path):
    recs = [copy.deepcopy(r) for r in _records(universe) if r["id"] == "000000"]
    recs[0]["frames"] += 1  # 56: the file gives 55
    s = _label(universe, tmp_path, recs)
    assert s.labelled == [] and "the file changed, rerun match" in s.errors["000000"]


# ---------------------------------------------------------------- edges a wrong version passed (humanml3d)
def test_only_pose_data_paths_with_a_sub_dataset_and_a_npy_file_are_sources():
    # <sub-dataset>/<...>.npy is needed: a file straight under pose_data has no sub-dataset.
    assert H.parse_source("./pose_data/KIT.npy") is None
    assert H.parse_source("./pose_data/KIT/3/a_poses.npz") is None
    assert H.parse_source("./pose_data/KIT/3/a_poses.txt") is None
    assert H.parse_source("./pose_data/KIT/a_poses.npy").candidates == ("KIT/a_poses.npz",)


class FakeShards:
    """open_shards' interface as export uses it: ids, info(id), [id]."""

    def __init__(self, recs):
        self.recs = recs
        self.ids = sorted(recs)

    def info(self, rid):
        return {"dataset": "humanml3d"}

    def __getitem__(self, rid):
        c = np.asarray(self.recs[rid], dtype=np.float32)
        return SimpleNamespace(n_frames=len(c), contacts=c)


def _export(monkeypatch, tmp_path, recs, vecs):
    monkeypatch.setattr(shards, "open_shards", lambda d: FakeShards(recs))
    vdir = tmp_path / "vecs"
    vdir.mkdir()
    for rid, rows in vecs.items():
        np.save(vdir / f"{rid}.npy", np.zeros((rows, 263), np.float32))
    return H.export(tmp_path / "shards", tmp_path / "out", vdir)


def test_a_one_frame_motion_is_an_error_not_an_empty_file(monkeypatch, tmp_path):
    s = _export(monkeypatch, tmp_path, {"a": [[1, 0, 0, 0]], "b": [[1, 0, 0, 1], [0, 1, 1, 0]]},
                {"a": 0, "b": 1})
    assert list(s.errors) == ["a"] and "1 frame(s)" in s.errors["a"]
    assert s.written == ["b"] and not (tmp_path / "out" / "contacts" / "a.npy").exists()
    # b: 2 frames -> 1 row, (LMrot, LF, RMrot, RF) = (1, 0, 0, 1) in columns 259..262
    assert np.load(tmp_path / "out" / "new_joint_vecs" / "b.npy")[0, 259:263].tolist() == [1, 0, 0, 1]


def test_a_vector_file_with_a_row_too_many_is_an_error_of_that_motion(monkeypatch, tmp_path):
    three = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]
    s = _export(monkeypatch, tmp_path, {"a": three, "b": three}, {"a": 3, "b": 2})
    assert list(s.errors) == ["a"] and "3 rows" in s.errors["a"] and "expected 2 rows" in s.errors["a"]
    assert s.vecs_written == ["b"] and not (tmp_path / "out" / "new_joint_vecs" / "a.npy").exists()
    report = json.loads((tmp_path / "out" / "export_report.json").read_text())
    assert list(report["errors"]) == ["a"]
