"""The synthetic universe: layouts, smplx parity, planted feet, faults, determinism, CLI."""
import json
import zipfile
from collections import Counter

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from contactprep import body, synth
from contactprep.cli import main
from contactprep.io import InputError, amass, kitml
from contactprep.manifest import load_manifest
from contactprep.skeletons import FOOT_SMPL_INDICES, MMM_JOINTS, SMPLH_HEEL_VERTICES, SMPLH_PARENTS
from contactprep.synth import gaits, motion, rotations
from contactprep.synth.legs import shaped_skeleton
from contactprep.synth.texts import describe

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


# ---------------------------------------------------------------- edges a wrong version passed (synth)
@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """3 clean motions and one per fault."""
    out = tmp_path_factory.mktemp("small")
    summary = synth.make_universe(out, n_motions=3, seed=1, with_faults=True, progress=False)
    expected = json.loads((out / "truth" / "expected.json").read_text())
    return out, summary, expected


def _amass_path(out, i):
    return out / "amass" / str(np.load(out / "truth" / f"{i}.npz")["amass_path"])


def _fk(kind, fps, seconds, seed, model=None):
    model = model or synth.synthetic_model()
    poses, trans, betas, c, info = motion.generate(kind, fps, seconds, np.random.default_rng(seed), model)
    joints = body.joints_from_poses(model, poses, trans, betas).astype(np.float64)
    return joints, c.astype(bool), info, poses, trans


def _body_dirs(joints):
    """Body-left (hip line) and forward ground directions per frame, from the joints alone."""
    left = joints[:, 1] - joints[:, 2]
    left[:, 2] = 0.0
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    return left, np.cross(left, [0.0, 0.0, 1.0])


# ------------------------------------------------------------------------------ universe
def test_mmm_files_hold_temos_joints_in_mmm_units_y_up(small):
    """KIT-ML joints = TEMOS's SMPL-H -> MMM map, (x, y, z) -> (x, z, -y), 640 units per
    metre. Catches swapped heels and metres-or-mm without the axis change (the test in
    test_synth compares the file with mmm_from_fk itself)."""
    out, _, expected = small
    i = sorted(k for k, s in expected["status"].items() if s == "matched")[0]
    seq = amass.read_sequence(_amass_path(out, i))
    model = body.load_model(body.find_model_file(out / "body_models", seq.gender))
    joints, heels = body.joints_and_heels(model, seq.poses, seq.trans, seq.betas)
    mmm = kitml.read_fke(out / "kitml" / f"{i}_fke.csv")

    def to_mmm(p):
        p = np.asarray(p, dtype=np.float64)
        return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1) * 640.0

    for name, src in (("root", joints[:, 0]), ("LA", joints[:, 7]), ("RF", joints[:, 11]),
                      ("LMrot", heels[:, 0]), ("RMrot", heels[:, 1])):
        np.testing.assert_allclose(mmm[:, MMM_JOINTS.index(name)], to_mmm(src), atol=0.05, err_msg=name)


def test_each_fault_is_the_documented_edit(small):
    """5 NaN frames, MMM exactly LENGTH_OFFSET = 3 frames short, the really missing
    '125/TPose 1' id, 99999 outside the manifest, nb_annotations one too many."""
    out, _, expected = small
    manifest = load_manifest()
    by_fault = {f: i for i, f in expected["faults"].items()}
    i = by_fault["length_mismatch"]
    n = amass.sequence_info(_amass_path(out, i)).n_frames
    assert kitml.count_fke_frames(out / "kitml" / f"{i}_fke.csv") == n - 3
    assert expected["length_offsets"] == {i: 3}
    with np.load(_amass_path(out, by_fault["nan_poses"])) as z:
        assert int(np.isnan(z["poses"]).any(axis=1).sum()) == 5
    i = by_fault["amass_missing"]
    assert manifest[i].known_missing and manifest[i].amass_path == "125/TPose 1_poses.npz"
    assert not _amass_path(out, i).exists()
    assert by_fault["not_in_manifest"] == "99999" and "99999" not in manifest
    for fault, n_more in (("kitml_invalid", 1), ("no_annotations", 0)):
        i = by_fault[fault]
        texts = json.loads((out / "kitml" / f"{i}_annotations.json").read_text())
        meta = json.loads((out / "kitml" / f"{i}_meta.json").read_text())
        assert meta["nb_annotations"] == len(texts) + n_more, fault
        assert (texts == []) == (fault == "no_annotations"), fault


def test_every_motion_has_its_own_seed(small):
    """Seeds (seed, id): no two motions of a universe share their body shape."""
    out, _, expected = small
    readable = [i for i, f in expected["faults"].items() if f in ("length_mismatch", "no_annotations", "kitml_invalid")]
    readable += [i for i, s in expected["status"].items() if s == "matched"]
    betas = []
    for i in readable:
        with np.load(_amass_path(out, i)) as z:
            betas.append(tuple(np.round(z["betas"], 12)))
    assert len(readable) == 6 and len(set(betas)) == 6


def test_the_summary_counts_the_frames_and_seconds_written(small):
    """frames / seconds: the AMASS frames written, at each motion's own rate (100 or 120 fps)."""
    out, summary, expected = small
    frames = seconds = 0.0
    for i, sub in expected["subdatasets"].items():
        if sub is not None:
            t = np.load(out / "truth" / f"{i}.npz")
            frames += len(t["contacts"])
            seconds += len(t["contacts"]) / {"KIT": 100.0, "EKUT": 100.0, "CMU": 120.0}[sub]
    assert summary["frames"] == frames
    assert summary["seconds"] == pytest.approx(seconds, rel=1e-12)
    assert any(expected["fps"][i] == 120.0 for i in expected["fps"] if expected["subdatasets"][i])


def test_about_thirty_percent_cmu_and_always_some():
    """'about 30% CMU-sourced' (20 motions: 5-7 of them), and a 3-motion universe still has a
    120 fps CMU one."""
    manifest = load_manifest()
    for seed in (0, 1):
        ms = synth.choose_motions(manifest, 20, seed)
        n_cmu = sum(m.subdataset == "CMU" for m in ms)
        assert 5 <= n_cmu <= 7, n_cmu
        assert Counter(m.split for m in ms) == {"train": 12, "val": 4, "test": 4}
        small3 = synth.choose_motions(manifest, 3, seed)
        assert sum(m.fps == 120.0 for m in small3) >= 1


def test_synth_refuses_an_empty_universe(tmp_path):
    """0 clean motions is only for the faults alone; without them nothing is written."""
    with pytest.raises(synth.MotionCountError, match="empty universe"):
        synth.make_universe(tmp_path / "u", n_motions=0, progress=False)
    assert not (tmp_path / "u").exists()


def test_synth_refuses_a_linked_folder_of_its_own(tmp_path):
    """A linked amass/ (e.g. to a real AMASS download) is refused with InputError, its files
    untouched."""
    real = tmp_path / "real_amass"
    real.mkdir()
    (real / "keep.npz").write_bytes(b"real")
    out = tmp_path / "u"
    out.mkdir()
    (out / "amass").symlink_to(real, target_is_directory=True)
    with pytest.raises(InputError, match="is a link"):
        synth.make_universe(out, n_motions=1, progress=False)
    assert (real / "keep.npz").read_bytes() == b"real"


# --------------------------------------------------------------------------------- gaits
def test_gait_timing_is_as_documented():
    """walk: cycle 1.2 s at 0.95 m/s down to 1.0 s at 1.45 m/s (+-2 %); run: 0.78 -> 0.66 s
    over 2.6-3.6 m/s; first left strike 5-15 % of a cycle in; right foot half a cycle after
    the left; walking backwards at 0.65x the walk's speed, the last left strike (in forward
    time) 5-15 % of a cycle before the end."""
    sk = shaped_skeleton(synth.synthetic_model(), np.zeros(16))
    secs = 4.0
    for kind, (v0, v1), (c0, c1) in (("walk", (0.95, 1.45), (1.2, 1.0)), ("run", (2.6, 3.6), (0.78, 0.66)),
                                     ("walk_backwards", (0.65 * 0.95, 0.65 * 1.45), (None, None))):
        for seed in range(5):
            p = gaits.make_plan(kind, np.random.default_rng(seed), sk, secs)
            left = np.array([st.t_on for st in p.feet[0]])
            right = np.array([st.t_on for st in p.feet[1]])
            tc = float(np.diff(left).mean())
            v = p.info["speed"]
            assert v0 <= v <= v1, (kind, v)
            if c0 is not None:
                nominal = c0 + (c1 - c0) * (v - v0) / (v1 - v0)
                assert abs(tc / nominal - 1) <= 0.02 + 1e-9, (kind, tc, nominal)
            assert ((right[0] - left[0]) % tc) == pytest.approx(tc / 2, abs=1e-9)
            if kind == "walk_backwards":
                lead = secs - left[left <= secs].max()
            else:
                lead = left[left >= 0].min()
            assert 0.05 - 1e-9 <= lead / tc <= 0.15 + 1e-9, (kind, seed, lead / tc)


def test_step_count_is_the_strikes_inside_the_motion():
    """info['steps'] (used in the texts): the foot strikes within the motion, counted here as
    contact onsets of either foot."""
    for kind in ("walk", "run"):
        for seed in (0, 1):
            _, c, info, _, _ = _fk(kind, 100.0, 4.0, seed)
            on = [c[:, [s, s + 2]].any(axis=1) for s in (0, 1)]
            onsets = sum(int((f[1:] & ~f[:-1]).sum()) for f in on)
            assert info["steps"] == onsets, (kind, seed)


def test_feet_toe_out_from_the_path():
    """Each stance of a walk points toe_out (2-8 degrees) outwards from the path: left foot
    anticlockwise of the heading, right foot clockwise."""
    sk = shaped_skeleton(synth.synthetic_model(), np.zeros(16))
    for seed in range(3):
        p = gaits.make_plan("walk", np.random.default_rng(seed), sk, 3.0)
        for side, sign in ((0, 1.0), (1, -1.0)):
            for st in p.feet[side]:
                mid = np.array([0.5 * (st.t_on + st.t_off)])
                phi = p.pelvis(mid, lambda x: np.zeros(len(x))).heading[0]
                out = sign * (st.heading - phi)
                assert np.radians(2) - 1e-9 <= out <= np.radians(8) + 1e-9, (seed, side, np.degrees(out))


def test_left_foot_stays_on_the_body_s_left():
    """The left ankle is on the left of the right one (along the hip line) in every frame."""
    for kind in ("walk", "stand", "turn", "run"):
        joints, _, _, _, _ = _fk(kind, 30.0, 3.0, 2)
        left, _ = _body_dirs(joints)
        assert (np.einsum("ti,ti->t", joints[:, 7] - joints[:, 8], left) > 0.05).all(), kind


def test_arms_swing_against_the_legs_and_hang_down():
    """At a left heel strike (left leg forward) the right arm is forward and the left arm back;
    arms hang (wrists well below the shoulders), never raised."""
    for kind in ("walk", "run"):
        joints, c, _, _, _ = _fk(kind, 100.0, 3.0, 1)
        _, fwd = _body_dirs(joints)
        strikes = np.nonzero(c[1:, 0] & ~c[:-1, 0])[0] + 1
        assert len(strikes) >= 2
        for i in strikes:
            assert np.dot(joints[i, 21] - joints[i, 17], fwd[i]) > 0.03, (kind, i)
            assert np.dot(joints[i, 20] - joints[i, 16], fwd[i]) < -0.03, (kind, i)
    for kind in ("stand", "walk"):
        joints, _, _, _, _ = _fk(kind, 30.0, 3.0, 0)
        assert (joints[:, 16, 2] - joints[:, 20, 2] > 0.3).all() and (joints[:, 17, 2] - joints[:, 21, 2] > 0.3).all()


def test_walks_move_the_way_the_body_faces():
    """walk: the pelvis moves towards the body's front; walk_backwards: towards its back."""
    for kind, sign in (("walk", 1.0), ("walk_backwards", -1.0), ("run", 1.0)):
        joints, _, _, _, _ = _fk(kind, 30.0, 3.0, 3)
        _, fwd = _body_dirs(joints)
        step = np.einsum("ti,ti->t", np.diff(joints[:, 0], axis=0), fwd[1:])
        assert (sign * step > 0).mean() > 0.95, kind


def test_turn_faces_the_way_its_info_says_leading_with_that_side():
    """The root's heading (scipy, from the axis-angle) changes by info['angle'] degrees, and
    the foot on the turning side (left for anticlockwise) lifts first."""
    angles = []
    for seed in range(4):
        _, c, info, poses, _ = _fk("turn", 30.0, 4.0, seed)
        f = Rotation.from_rotvec(poses[:, :3]).apply([0.0, 0.0, 1.0])
        yaw = np.unwrap(np.arctan2(f[:, 1], f[:, 0]))
        assert np.degrees(yaw[-1] - yaw[0]) == pytest.approx(info["angle"], abs=1e-6)
        lift = [int(np.argmax(~c[:, [s, s + 2]].all(axis=1))) for s in (0, 1)]
        first = 0 if info["angle"] > 0 else 1
        assert lift[first] < lift[1 - first], (seed, info, lift)
        angles.append(info["angle"])
    assert min(angles) < 0 < max(angles)


def test_jump_lands_forward_by_its_distance():
    """A forward jump's feet land info['distance'] ahead along the body's facing."""
    for seed in (0, 1):
        joints, _, info, _, _ = _fk("jump", 30.0, 3.0, seed)
        assert info["distance"] > 0.2
        _, fwd = _body_dirs(joints)
        for j in (7, 8, 10, 11):
            assert np.dot(joints[-1, j] - joints[0, j], fwd[0]) == pytest.approx(info["distance"], abs=1e-4)


def test_the_jump_s_flight_is_ballistic():
    """In flight (no foot in contact) the pelvis falls at g: its second difference over frames
    is -9.81 m/s^2 x dt^2 (a pelvis held to a planted foot's reach limit, which the gaits
    follow at a bounded speed, would fly flatter)."""
    fps = 100.0
    for seed in (0, 1):
        _, c, _, _, trans = _fk("jump", fps, 4.0, seed)
        air = np.flatnonzero(~c.any(axis=1))
        assert len(air) > 20 and np.all(np.diff(air) == 1)
        dd = np.diff(trans[air, 2], 2)
        np.testing.assert_allclose(dd, -9.81 / fps ** 2, rtol=0, atol=1e-9)


def test_kick_uses_the_leg_its_info_names():
    """The kicking foot (info['side']) leaves the ground; the other one stays planted."""
    for seed in range(3):
        _, c, info, _, _ = _fk("kick", 30.0, 3.0, seed)
        s = 0 if info["side"] == "left" else 1
        assert c[:, [1 - s, 3 - s]].all() and not c[:, [s, s + 2]].all(), (seed, info)


def test_crouch_lowers_the_pelvis_by_its_depth():
    """Squats go 0.22-0.38 m down, sitting 0.35-0.45 m: the pelvis drops at least 0.22 m."""
    for seed in range(3):
        _, _, info, _, trans = _fk("crouch", 30.0, 5.0, seed)
        assert np.ptp(trans[:, 2]) >= 0.22 - 1e-3, (seed, info)


def test_the_head_looks_first_to_the_side_its_info_names():
    """stand/look: the head's first turn is to info['look_first'] (rest frame: left is +x)."""
    sk = shaped_skeleton(synth.synthetic_model(), np.zeros(16))
    seen = set()
    for seed in range(12):
        p = gaits.make_plan("stand", np.random.default_rng(seed), sk, 4.0)
        if p.info["variant"] != "look":
            continue
        t = np.linspace(0.0, 4.0, 401)
        face = p.upper(t, None)[15] @ np.array([0.0, 0.0, 1.0])
        yaw = np.arctan2(face[:, 0], face[:, 2])
        first = yaw[np.argmax(np.abs(yaw) > 0.2)]
        assert ("left" if first > 0 else "right") == p.info["look_first"], seed
        seen.add(p.info["look_first"])
    assert seen == {"left", "right"}


# ----------------------------------------------------------------------------- legs, IK
def test_knees_bend_forward_and_never_lock():
    """Knees point forward of the hip-ankle line and bend at least 6 degrees (less 0.1 for
    float32 FK) in every frame."""
    for kind in ("walk", "run", "jump", "kick"):
        joints, _, _, _, _ = _fk(kind, 30.0, 3.0, 5)
        _, fwd = _body_dirs(joints)
        for h, k, a in ((1, 4, 7), (2, 5, 8)):
            thigh, shin = joints[:, k] - joints[:, h], joints[:, a] - joints[:, k]
            cos = np.sum(thigh * shin, 1) / np.linalg.norm(thigh, axis=1) / np.linalg.norm(shin, axis=1)
            assert np.degrees(np.arccos(np.clip(cos, -1, 1))).min() > 5.9, (kind, k)
            ahead = np.einsum("ti,ti->t", joints[:, k] - 0.5 * (joints[:, h] + joints[:, a]), fwd)
            assert (ahead > 0).all(), (kind, k)


# ------------------------------------------------------------------------------ motion
def test_frames_round_to_the_nearest_and_blocks_change_nothing(monkeypatch):
    """T = round(seconds * fps) (2.55 s at 100 fps is 255 frames, although 2.55 * 100 is
    254.99999...); making a sequence in blocks of 7 frames gives the same arrays."""
    assert len(synth.make_sequence("stand", 100.0, 2.55, np.random.default_rng(0))[0]) == 255
    a = synth.make_sequence("walk", 30.0, 1.0, np.random.default_rng(3))
    monkeypatch.setattr(motion, "BLOCK", 7)
    b = synth.make_sequence("walk", 30.0, 1.0, np.random.default_rng(3))
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def test_swinging_feet_move_continuously():
    """Feet do not jump: doubling the frame rate halves the largest per-frame foot step
    (before the pelvis followed its reach limit at a bounded speed, walks and runs dropped
    it ~10 cm on the frame of each strike, and the striking foot snapped into place)."""
    for kind in ("walk", "walk_backwards", "run", "turn", "jump", "kick"):
        steps = []
        for fps in (120.0, 240.0):
            feet = _fk(kind, fps, 3.0, 4)[0][:, [7, 8, 10, 11]]
            steps.append(np.linalg.norm(np.diff(feet, axis=0), axis=-1).max())
        assert steps[1] < 0.6 * steps[0], (kind, steps)


# --------------------------------------------------------------------------- rotations
def test_rotation_helpers_agree_with_scipy():
    """rot = scipy's rotation about that axis; rotvec = scipy's as_rotvec (angle in [0, pi]),
    also near 180 degrees; minjerk goes 0 -> 1/2 -> 1."""
    rng = np.random.default_rng(0)
    ang = rng.uniform(-np.pi, np.pi, 50)
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = 1.0
        np.testing.assert_allclose(rotations.rot(axis, ang), Rotation.from_rotvec(ang[:, None] * e).as_matrix(),
                                   atol=1e-12)
    r = Rotation.random(500, rng=np.random.default_rng(1))
    np.testing.assert_allclose(rotations.rotvec(r.as_matrix()), r.as_rotvec(), atol=1e-9)
    near = Rotation.from_rotvec(rng.normal(size=(200, 3)) * 0.01 + [0.0, 0.0, 0.0])
    big = Rotation.from_rotvec((np.pi - 0.01) * np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.6, 0.8, 0]]))
    for s in (near, big, Rotation.from_rotvec([[-3.0, 0, 0], [0, -3.0, 0], [0, 0, -3.0]])):
        np.testing.assert_allclose(rotations.rotvec(s.as_matrix()), s.as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(rotations.minjerk(np.array([0.0, 0.5, 1.0])), [0.0, 0.5, 1.0], atol=1e-15)


# -------------------------------------------------------------------------- body model
def test_body_model_is_built_as_documented():
    """Regressed joints = the designed rest skeleton; heel vertices 3 cm behind the ankles at
    sole height; shape directions keep the heels on the sole; pose blend shapes only for the
    knees, elbows and ankles (blocks j - 1 of R_j - I); women's hips wider, men's shoulders
    wider."""
    widths = {}
    for g in ("male", "female", "neutral"):
        a = synth.body_model_arrays(g, 0)
        rest = synth.rest_skeleton(g)
        np.testing.assert_allclose(a["J_regressor"] @ a["v_template"], rest, atol=1e-12)
        for v, ankle in zip(SMPLH_HEEL_VERTICES, (7, 8)):
            np.testing.assert_allclose(a["v_template"][v], [rest[ankle, 0], -1.165, rest[ankle, 2] - 0.03],
                                       atol=1e-12)
            assert np.abs(a["shapedirs"][v, 1]).max() < 1e-12
        blocks = {b for b in range(51) if np.any(a["posedirs"][:, :, 9 * b:9 * b + 9])}
        assert blocks == {3, 4, 17, 18, 6, 7}
        widths[g] = (rest[1, 0] - rest[2, 0], rest[16, 0] - rest[17, 0])
    assert widths["female"][0] > widths["neutral"][0] > widths["male"][0]
    assert widths["male"][1] > widths["neutral"][1] > widths["female"][1]


def test_synthetic_model_is_the_model_of_its_seed():
    """synthetic_model(g, seed) holds body_model_arrays(g, seed), also after another seed's
    model was made (its cache is keyed by the seed)."""
    betas = np.linspace(-1.0, 1.0, 16)
    for seed in (0, 5):
        m = synth.synthetic_model("male", seed)
        a = synth.body_model_arrays("male", seed)
        np.testing.assert_allclose(m.shaped_vertices([0, 100, 3387], betas),
                                   a["v_template"][[0, 100, 3387]] + a["shapedirs"][[0, 100, 3387]] @ betas,
                                   atol=1e-12)


# ------------------------------------------------------------------------------- texts
def _all(kind, info, gender="neutral"):
    return set(describe(kind, info, gender, np.random.default_rng(0), 50))


def test_descriptions_state_pace_curve_amount_and_direction():
    """The facts in the texts: pace (slow < 1.1 < normal < 1.35 < brisk m/s), curve side
    (anticlockwise = left), turn amount to the nearest 45 degrees, forward jumps, the look
    order."""
    walk = dict(omega=0.0, steps=6)
    assert any("slowly" in t for t in _all("walk", dict(walk, speed=1.0)))
    assert any("briskly" in t for t in _all("walk", dict(walk, speed=1.4)))
    assert any("at a normal pace" in t for t in _all("walk", dict(walk, speed=1.2)))
    assert any("curving to the left" in t for t in _all("walk", dict(walk, speed=1.2, omega=0.1)))
    assert any("curving to the right" in t for t in _all("walk", dict(walk, speed=1.2, omega=-0.1)))
    assert any("in a straight line" in t for t in _all("walk", dict(walk, speed=1.2, omega=0.02)))
    assert any("about 135 degrees to the left" in t for t in _all("turn", {"angle": 120.0, "steps": 4}))
    assert any("about 90 degrees to the right" in t for t in _all("turn", {"angle": -100.0, "steps": 4}))
    assert any("jumps forward" in t for t in _all("jump", {"distance": 0.5}))
    assert not any("forward" in t for t in _all("jump", {"distance": 0.05}))
    assert any("looks to the right and then to the left" in t
               for t in _all("stand", {"variant": "look", "look_first": "right"}))
