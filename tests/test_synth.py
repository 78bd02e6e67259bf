"""The synthetic universe: layouts, smplx parity, planted feet, faults, determinism, CLI."""
import json
import zipfile

import numpy as np
import pytest
from click.testing import CliRunner

from contactprep import body, synth
from contactprep.cli import main
from contactprep.io import amass, kitml
from contactprep.manifest import load_manifest
from contactprep.skeletons import FOOT_SMPL_INDICES, SMPLH_PARENTS

N_CLEAN = 8
SEED = 3


@pytest.fixture(scope="module")
def universe(tmp_path_factory):
    out = tmp_path_factory.mktemp("universe")
    summary = synth.make_universe(out, n_motions=N_CLEAN, seed=SEED, with_faults=True, progress=False)
    expected = json.loads((out / "truth" / "expected.json").read_text())
    return out, summary, expected


def clean_ids(expected):
    return sorted(i for i, s in expected["status"].items() if s == "matched")


def planted_errors(joints, contacts, rest_height):
    """Worst speed (m/frame) and height deviation (m) of the foot joints while in contact."""
    feet = joints[:, list(FOOT_SMPL_INDICES)].astype(np.float64)
    c = contacts.astype(bool)
    both = c[1:] & c[:-1]
    speed = np.linalg.norm(np.diff(feet, axis=0), axis=-1)
    worst_speed = speed[both].max(initial=0.0)
    worst_height = max((np.abs(feet[c[:, k], k, 2] - rest_height[k]).max(initial=0.0) for k in range(4)))
    return worst_speed, worst_height


def flat_heights(model, betas):
    """Heights above the floor of ankle and toe joint of a flat foot, in FOOT_JOINTS order."""
    rest = model.rest_joints(betas)
    sole = model.shaped_vertices([3387, 6787], betas)[:, 1].mean()
    return rest[[7, 8, 10, 11], 1] - sole


def test_body_model_layout(universe):
    out, _, _ = universe
    for g in ("male", "female", "neutral"):
        with np.load(out / "body_models" / "smplh" / g / "model.npz", allow_pickle=False) as z:
            shapes = {k: z[k].shape for k in z.files}
            assert shapes == {"v_template": (6890, 3), "f": (13776, 3), "J_regressor": (52, 6890),
                              "kintree_table": (2, 52), "weights": (6890, 52),
                              "posedirs": (6890, 3, 459), "shapedirs": (6890, 3, 16), "J": (52, 3)}
            assert np.array_equal(z["kintree_table"][0, 1:], SMPLH_PARENTS[1:])
            assert z["f"].dtype.kind == "i" and z["f"].min() >= 0 and z["f"].max() < 6890
            assert np.allclose(z["weights"].sum(1), 1.0)
            assert np.allclose(z["J_regressor"] @ z["v_template"], z["J"])
    heights = {g: np.ptp(np.load(out / "body_models" / "smplh" / g / "model.npz")["v_template"][:, 1])
               for g in ("male", "female", "neutral")}
    assert heights["female"] < heights["neutral"] < heights["male"]
    assert 1.6 < heights["female"] and heights["male"] < 1.8


def test_layout_ids_and_splits(universe):
    out, summary, expected = universe
    manifest = load_manifest()
    ids = clean_ids(expected)
    assert len(ids) == N_CLEAN and summary["n_faults"] == len(synth.FAULTS)
    assert {expected["splits"][i] for i in ids} == {"train", "val", "test"}
    assert synth.universe.split_counts(N_CLEAN) == {"train": 4, "val": 2, "test": 2}
    subs = {expected["subdatasets"][i] for i in ids}
    assert {"KIT", "CMU", "EKUT"} <= subs
    spaced = False
    for i in ids:
        sub = expected["subdatasets"][i]
        entry = manifest[i]
        path = out / "amass" / sub / entry.amass_path
        spaced |= " " in path.name
        info = amass.sequence_info(path)
        assert info.fps == {"KIT": 100.0, "CMU": 120.0, "EKUT": 100.0}[sub] == expected["fps"][i]
        assert (sub == "CMU") == (entry.identifier == "cmu")
        assert kitml.count_fke_frames(out / "kitml" / f"{i}_fke.csv") == info.n_frames
        texts, meta = kitml.read_texts(out / "kitml", i)
        assert 1 <= len(texts) <= 3 and all(t.strip() for t in texts)
        assert meta["source"]["database"]["identifier"] == entry.identifier
        truth = np.load(out / "truth" / f"{i}.npz")
        assert truth["contacts"].shape == (info.n_frames, 4) and truth["contacts"].dtype == np.uint8
        assert str(truth["kind"]) == expected["kinds"][i]
    assert spaced
    assert set(expected["faults"].values()) == set(synth.FAULTS)


def test_match_reaches_the_expected_statuses(universe):
    from contactprep import match

    out, _, expected = universe
    records = match.match_all(out / "kitml", out / "amass", progress=False)
    assert {r["id"]: r["status"] for r in records} == expected["status"]
    ekut = [r for r in records if r["subdataset"] == "EKUT"]
    assert ekut and all(r["subdatasets_tried"] == ["KIT", "CMU", "EKUT"] for r in ekut)
    offset = max(expected["length_offsets"].values())
    loose = match.match_all(out / "kitml", out / "amass", progress=False, length_tolerance=offset)
    resampled = {r["id"] for r in loose if r["status"] == "matched_resampled"}
    assert resampled == set(expected["length_offsets"])
    header_only = match.match_all(out / "kitml", out / "amass", progress=False, check_values=False)
    assert {r["id"] for r in header_only if r["status"] == "matched"} == \
        set(clean_ids(expected)) | set(expected["label_errors_header_only"])


def test_output_loads_with_smplx_and_equals_fast_path(universe):
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    out, _, expected = universe
    manifest = load_manifest()
    ids = clean_ids(expected)
    picks = [next(i for i in ids if expected["subdatasets"][i] == "CMU"),
             next(i for i in ids if expected["subdatasets"][i] == "KIT")]
    for i in picks:
        seq = amass.read_sequence(out / "amass" / expected["subdatasets"][i] / manifest[i].amass_path)
        path = body.find_model_file(out / "body_models", seq.gender)
        model = body.load_model(path)
        layer = body.smplx_layer(path, seq.gender, num_betas=16)
        joints, heels = body.joints_and_heels(model, seq.poses, seq.trans, seq.betas)
        part = slice(0, None, 4)   # smplx skins all 6890 vertices: every 4th frame is enough
        ref_joints, ref_heels = body.joints_smplx(layer, seq.poses[part], seq.trans[part], seq.betas)
        assert np.abs(joints[part] - ref_joints).max() < 1e-5
        assert np.abs(heels[part] - ref_heels).max() < 1e-5
        mmm = kitml.read_fke(out / "kitml" / f"{i}_fke.csv")
        assert np.abs(mmm - synth.mmm_from_fk(joints, heels)).max() < 1e-3   # MMM units (mm)
        # The feet are on the floor: the lowest toe joint is at flat-foot toe height.
        truth = np.load(out / "truth" / f"{i}.npz")["contacts"].astype(bool)
        speed, height = planted_errors(joints, truth, flat_heights(model, seq.betas))
        assert speed < 1e-4 and height < 1e-4


def test_every_kind_has_planted_stance_feet():
    model = synth.synthetic_model("female", seed=2)
    for k, kind in enumerate(synth.KINDS):
        for fps in (30.0, 120.0):
            rng = np.random.default_rng(100 + k)
            poses, trans, betas, contacts = synth.make_sequence(kind, fps, 4.0, rng, model)
            n = int(round(4.0 * fps))
            assert poses.shape == (n, 156) and trans.shape == (n, 3) and betas.shape == (16,)
            assert contacts.shape == (n, 4) and contacts.dtype == np.uint8 and contacts.max() <= 1
            joints = body.joints_from_poses(model, poses, trans, betas)
            speed, height = planted_errors(joints, contacts, flat_heights(model, betas))
            assert speed < 1e-4, (kind, fps)       # planted: no drift (float32 FK noise only)
            assert height < 1e-4, (kind, fps)
            assert contacts.sum() > 0
            # Nothing sinks into the floor: toe joints never below their flat-foot height.
            assert joints[:, [10, 11], 2].min() > flat_heights(model, betas)[2:].min() - 2e-3
            c = contacts.astype(bool)
            if kind in ("stand", "crouch"):
                assert c.all()
            if kind in ("run", "jump"):
                assert (~c.any(axis=1)).sum() > 0.05 * fps          # flight phases
            if kind in ("walk", "walk_backwards"):
                assert c.any(axis=1).all() and not c.all()           # always a foot down
            if kind != "stand" and kind != "crouch":
                # Swinging feet do move.
                feet = joints[:, list(FOOT_SMPL_INDICES)]
                v = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * fps
                assert v[~c[1:]].max() > 0.5


def test_same_motion_at_any_frame_rate():
    model = synth.synthetic_model()
    for kind in ("walk", "run", "walk_backwards", "jump"):
        a = synth.make_sequence(kind, 30.0, 3.0, np.random.default_rng(9), model)
        b = synth.make_sequence(kind, 120.0, 3.0, np.random.default_rng(9), model)
        assert np.allclose(a[0], b[0][::4], atol=1e-9) and np.allclose(a[1], b[1][::4], atol=1e-12)
        assert np.array_equal(a[2], b[2]) and np.array_equal(a[3], b[3][::4])


def test_determinism_and_cli(universe, tmp_path):
    out, _, _ = universe
    again = tmp_path / "again"
    result = CliRunner().invoke(main, ["synth", "--out", str(again), "--motions", str(N_CLEAN),
                                       "--seed", str(SEED), "--with-faults"])
    assert result.exit_code == 0, result.output
    assert "expected match statuses" in result.output and "matched 8" in result.output
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for rel in files:
        if rel.suffix == ".npz" and (out / rel).stat().st_size > 2000 and "body_models" not in rel.parts \
                and "truth" not in rel.parts:
            try:
                with np.load(out / rel) as x, np.load(again / rel) as y:
                    assert x.files == y.files
                    for k in x.files:
                        assert np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f"), (rel, k)
            except (ValueError, OSError, zipfile.BadZipFile):   # the truncated npz fault
                assert (out / rel).stat().st_size == (again / rel).stat().st_size
        else:   # everything synth writes itself is byte-identical
            assert (out / rel).read_bytes() == (again / rel).read_bytes(), rel
    other = tmp_path / "other"
    result = CliRunner().invoke(main, ["synth", "--out", str(other), "--motions", "3", "--seed", "4",
                                       "--quiet"])
    assert result.exit_code == 0 and result.output == ""
    exp = json.loads((other / "truth" / "expected.json").read_text())
    assert len(exp["status"]) == 3 and set(exp["splits"].values()) == {"train", "val", "test"}
    assert set(exp["status"]) != set(json.loads((out / "truth" / "expected.json").read_text())["status"])


def test_faults_leave_the_clean_motions_as_they_are(universe, tmp_path):
    """--with-faults adds its motions; every clean one keeps its kind, duration, gender and
    files (the universe fixture has faults, this one has not)."""
    out, _, expected = universe
    clean = tmp_path / "clean"
    synth.make_universe(clean, n_motions=N_CLEAN, seed=SEED, progress=False)
    alone = json.loads((clean / "truth" / "expected.json").read_text())
    ids = clean_ids(expected)
    assert ids == sorted(alone["status"])
    for key in ("kinds", "genders", "splits", "fps"):
        assert {i: alone[key][i] for i in ids} == {i: expected[key][i] for i in ids}, key
    for i in ids:
        assert (clean / "kitml" / f"{i}_fke.csv").read_bytes() == (out / "kitml" / f"{i}_fke.csv").read_bytes(), i
    with_f = synth.universe.choose_motions(load_manifest(), N_CLEAN, SEED, with_faults=True)
    without = synth.universe.choose_motions(load_manifest(), N_CLEAN, SEED)
    by_id = {m.id: m for m in with_f}
    assert [(m.kind, m.seconds, m.gender, m.amass_rel) for m in without] == [
        (by_id[m.id].kind, by_id[m.id].seconds, by_id[m.id].gender, by_id[m.id].amass_rel) for m in without]


def test_synth_into_a_used_folder_replaces_its_universe(tmp_path):
    out = tmp_path / "u"
    r = CliRunner().invoke(main, ["synth", "--out", str(out), "--motions", "6", "--quiet"])
    assert r.exit_code == 0, r.output
    (out / "matches.jsonl").write_text("mine\n")  # not synth's: kept
    r = CliRunner().invoke(main, ["synth", "--out", str(out), "--motions", "3", "--seed", "5", "--quiet"])
    assert r.exit_code == 0, r.output
    expected = json.loads((out / "truth" / "expected.json").read_text())
    assert sorted(p.name[:5] for p in (out / "kitml").glob("*_fke.csv")) == sorted(expected["status"])
    assert len(expected["status"]) == 3 and (out / "matches.jsonl").read_text() == "mine\n"
    r = CliRunner().invoke(main, ["synth", "--out", str(tmp_path / "neg"), "--seed", "-1"])
    assert r.exit_code == 2 and "-1 is not in the range x>=0" in r.output, r.output
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "thesis.tex").write_text("x")
    r = CliRunner().invoke(main, ["synth", "--out", str(theirs), "--motions", "2", "--quiet"])
    assert r.exit_code == 1 and "holds no synthetic universe" in r.output, r.output
    assert sorted(p.name for p in theirs.iterdir()) == ["thesis.tex"]


def test_descriptions_follow_the_plan():
    rng = np.random.default_rng(0)
    texts = synth.texts.describe("turn", {"angle": -120.0, "steps": 4}, "female", rng, 5)
    assert len(set(texts)) == 5 and all("right" in t or "around" in t for t in texts)
    texts = synth.texts.describe("kick", {"side": "left"}, "male", rng, 3)
    assert all("left" in t or "in front of him" in t for t in texts)
    for kind in synth.KINDS:
        model = synth.synthetic_model()
        info = synth.motion.generate(kind, 30.0, 3.0, np.random.default_rng(1), model)[4]
        assert synth.texts.describe(kind, info, "neutral", np.random.default_rng(2), 2)
    with pytest.raises(ValueError, match="unknown motion kind"):
        synth.make_sequence("dance", 30.0, 2.0, np.random.default_rng(0))
