"""TEMOS's evaluation protocol: its upsampler, the common-length cut, best-of-N, the
description rule, and `evaluate --motions` against what TEMOS's own code returns on the
vendored golden set (tests/data/temos_protocol_golden, MIT, TEMOS)."""
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from contactprep import evaluate as E
from contactprep.cli import main
from contactprep.features import upsample
from contactprep.io import InputError
from contactprep.io.temos_samples import read_sample_folder, write_sample_folder
from contactprep.skeletons import MMM_JOINTS

GOLDEN = Path(__file__).parent / "data" / "temos_protocol_golden"
EXPECTED = json.loads((GOLDEN / "expected.json").read_text())


@pytest.fixture()
def golden_ids(tmp_path):
    """The golden ids as a TEMOS kit-splits style list (the golden set has 10 of gtest's 520)."""
    p = tmp_path / "ids"
    p.write_text("".join(f"{i}\n" for i in EXPECTED["ids"]))
    return p


# --------------------------------------------------------------------------- golden set

def _assert_rows_equal_temos(res, rows=("i", "ii", "iii")):
    """TEMOS's numbers to 1e-6 relative: both compute in float32 with the same operations;
    the measured gap is 0 for (i) and below 3e-7 for (ii)/(iii) (summation order)."""
    for row in rows:
        for k in E.METRIC_KEYS:
            assert res[row][k] == pytest.approx(EXPECTED[row][k], rel=1e-6), (row, k)


def test_evaluate_motions_reproduces_temos_on_the_golden_set(golden_ids):
    res = E.evaluate_motions([GOLDEN / "samples", GOLDEN / "samples_multi"], GOLDEN / "kitml",
                             ids_file=golden_ids)
    _assert_rows_equal_temos(res)
    assert res["ids"] == EXPECTED["ids"] and res["n_samples"] == EXPECTED["n_samples"] == 10
    assert res["configuration"]["protocol"] == "temos"
    # The multi folder alone: (i) is its k = 0, which equals the one-sample folder here.
    alone = E.evaluate_motions(GOLDEN / "samples_multi", GOLDEN / "kitml", ids_file=golden_ids)
    _assert_rows_equal_temos(alone)
    # The one-sample folder alone gives row (i) only, as TEMOS's one-sample run does.
    single = E.evaluate_motions(GOLDEN / "samples", GOLDEN / "kitml", ids_file=golden_ids)
    assert set(E.PROTOCOLS) & set(single) == {"i"}
    _assert_rows_equal_temos(single, rows=("i",))


def test_the_contactprep_protocol_gives_other_numbers_on_the_golden_set(golden_ids):
    """The test above would not notice a protocol switch if the two agreed: they differ by
    about 1 % (APE) to 20 % (AVE of the local pose) here."""
    ours = E.evaluate_motions(GOLDEN / "samples_multi", GOLDEN / "kitml", ids_file=golden_ids,
                              protocol="contactprep")
    for row in ("i", "ii", "iii"):
        gaps = [abs(ours[row][k] / EXPECTED[row][k] - 1) for k in E.METRIC_KEYS]
        assert max(gaps) > 0.1 and min(gaps) > 1e-3, row


def test_cli_motions_writes_the_checkpoint_layout(golden_ids, tmp_path):
    out = tmp_path / "eval"
    r = CliRunner().invoke(main, ["evaluate", "--motions", str(GOLDEN / "samples_multi"),
                                  "--kitml", str(GOLDEN / "kitml"), "--ids", str(golden_ids),
                                  "--out", str(out)])
    assert r.exit_code == 0, r.output
    res = json.loads((out / "metrics.json").read_text())
    _assert_rows_equal_temos(res)
    assert "protocol temos" in r.output and "| (iii) |" in r.output
    # Usage mistakes are named.
    r = CliRunner().invoke(main, ["evaluate", "--motions", str(GOLDEN / "samples"), "--out", str(out)])
    assert r.exit_code != 0 and "--kitml" in r.output


def test_a_bad_or_missing_sample_file_is_named(golden_ids, tmp_path):
    folder = tmp_path / "s"
    n, sets = read_sample_folder(GOLDEN / "samples_multi", EXPECTED["ids"])
    write_sample_folder(folder, sets)
    victim = folder / f"{EXPECTED['ids'][3]}_7.npy"
    victim.unlink()
    with pytest.raises(InputError) as info:
        E.evaluate_motions(folder, GOLDEN / "kitml", ids_file=golden_ids)
    assert str(victim) in str(info.value) and "missing" in str(info.value)
    np.save(victim, np.zeros((50, 20, 3), np.float32))
    with pytest.raises(InputError, match=r"_7\.npy: sample has shape \(50, 20, 3\)"):
        E.evaluate_motions(folder, GOLDEN / "kitml", ids_file=golden_ids)
    victim.write_bytes(b"not a npy file")
    with pytest.raises(InputError, match="cannot read the sample"):
        E.evaluate_motions(folder, GOLDEN / "kitml", ids_file=golden_ids)
    np.save(victim, np.full((50, 21, 3), np.nan, np.float32))
    with pytest.raises(InputError, match="NaN"):
        E.evaluate_motions(folder, GOLDEN / "kitml", ids_file=golden_ids)
    # Both layouts in one folder, and two folders of one layout, are refused.
    np.save(folder / f"{EXPECTED['ids'][0]}.npy", np.zeros((50, 21, 3), np.float32))
    with pytest.raises(InputError, match="both"):
        E.evaluate_motions(folder, GOLDEN / "kitml", ids_file=golden_ids)
    with pytest.raises(InputError, match="second multi-sample folder"):
        E.evaluate_motions([GOLDEN / "samples_multi"] * 2, GOLDEN / "kitml", ids_file=golden_ids)
    # A reference that is missing is named too.
    with pytest.raises(InputError, match="_fke.csv"):
        E.evaluate_motions(GOLDEN / "samples", tmp_path, ids_file=golden_ids)


def test_sample_folders_round_trip_in_float32(tmp_path):
    sets = {"00001": [np.arange(2 * 63, dtype=np.float64).reshape(2, 21, 3)] * 3,
            "00002": [np.ones((5, 21, 3))] * 3}
    paths = write_sample_folder(tmp_path, sets)
    assert sorted(p.name for p in paths) == [f"0000{i}_{k}.npy" for i in (1, 2) for k in range(3)]
    n, back = read_sample_folder(tmp_path, ["00001", "00002"])
    assert n == 3 and back["00001"][2].dtype == np.float32
    np.testing.assert_array_equal(back["00001"][1], sets["00001"][1])
    write_sample_folder(tmp_path / "one", {"00003": [np.ones((4, 21, 3))]})
    assert (tmp_path / "one" / "00003.npy").is_file()
    assert read_sample_folder(tmp_path / "one", ["00003"])[0] == 0


# --------------------------------------------------------------------------- TEMOS's definitions

def test_upsample_blends_consecutive_frames_on_odd_lengths():
    """step = 8 (12.5 -> 100 fps): between a and b the frames a + s (b - a) / 8, s = 0..7,
    then the last frame: L frames -> (L - 1) * 8 + 1."""
    m = np.array([0.0, 8.0, 24.0])
    np.testing.assert_array_equal(upsample(m), list(range(8)) + list(range(8, 24, 2)) + [24])
    assert upsample(np.array([5.0])).tolist() == [5.0]
    five = np.array([0.0, 16.0, 16.0, -8.0, 0.0])
    expect = np.concatenate([0 + 2 * np.arange(8), [16.0] * 8, 16 - 3 * np.arange(8), -8 + np.arange(8), [0]])
    np.testing.assert_array_equal(upsample(five), expect)
    motion = np.random.default_rng(0).normal(size=(7, 21, 3)).astype(np.float32)
    up = upsample(motion, 12.5, 100)
    assert up.shape == (49, 21, 3) and up.dtype == np.float64  # TEMOS's float64 blend weights
    np.testing.assert_array_equal(up[::8], motion)  # the model's frames come back exactly
    assert upsample(np.zeros((3, 2)), 10, 30).shape == (7, 2)  # step int(30 / 10) = 3
    with pytest.raises(ValueError):
        upsample(np.zeros((3, 2)), 100, 12.5)


def _standing(T, foot_drop_from=None, drop=200.0):
    """A still body (mm, y up; hips and shoulders across x); from frame ``foot_drop_from`` on
    the left toe hangs ``drop`` mm lower than in the first frames."""
    j = np.zeros((T, 21, 3))
    j[..., 1] = np.linspace(30.0, 1600.0, 21)
    for name, x in (("LH", -100), ("RH", 100), ("LS", -180), ("RS", 180), ("LK", -100), ("RK", 100),
                    ("LE", -200), ("RE", 200)):
        j[:, MMM_JOINTS.index(name), 0] = x
    for name in ("LMrot", "LF", "RMrot", "RF"):
        j[:, MMM_JOINTS.index(name), 1] = 30.0
    if foot_drop_from is not None:
        j[foot_drop_from:, MMM_JOINTS.index("LF"), 1] -= drop
    return j


def test_common_length_cut_comes_after_the_rebuild_under_temos():
    """The sample equals the reference on the reference's 40 frames and has 8 more in which a
    toe hangs 200 mm low. TEMOS rebuilds the whole sample, so that toe sets its floor: with
    TEMOS's softmin (min - log(0.5 + exp(min - max))) the sample's floor is 30 - 200 + ln 2
    and the reference's 30 - ln 1.5, every height differs by 200 - ln 3 mm, and the ground
    trajectory by nothing. The contactprep protocol cuts first: no difference at all."""
    ref = _standing(40)
    sample = _standing(48, foot_drop_from=40)
    res = E.score_samples({"00001": [sample]}, {"00001": ref})
    gap = (200 - np.log(3)) / 1000
    for k in ("APE_root", "APE_mean_pose", "APE_mean_joints"):
        assert res["i"][k] == pytest.approx(gap, rel=1e-5), k
    assert res["i"]["APE_traj"] == 0.0
    assert res["n_sequences"] == 1
    ours = E.score_samples({"00001": [sample]}, {"00001": ref}, protocol="contactprep")
    assert max(ours["i"][k] for k in E.METRIC_KEYS) == 0.0
    # Cut to the shorter one either way round: a longer reference is cut as well.
    flipped = E.score_samples({"00001": [ref]}, {"00001": sample})
    assert flipped["i"]["APE_root"] == pytest.approx(gap, rel=1e-5)


def _gliding(T, v):
    j = _standing(T)
    j[..., 2] += v * np.arange(T)[:, None]
    return j


def test_best_of_n_is_temos_compute_metrics_best():
    """Per id the sample with the lowest summed APE root (the first on ties), frames counted
    from sample 0 as TEMOS's ComputeMetricsBest counts them. A gliding sample at v mm/frame
    against a still reference has summed APE root v n (n - 1) / 2 mm over n frames: sums, so
    a short sample can win with a higher speed (30 mm/frame over 12 frames would beat 10 over
    30); at 100 it loses."""
    nA, nB, short = 30, 20, 12
    refs = {"A": _standing(nA), "B": _standing(nB)}
    samples = {"A": [_gliding(short, 100), _gliding(nA, 10), _gliding(nA, 20)],
               "B": [_gliding(nB, 5), _gliding(nB, 5), _gliding(nB, 40)]}
    res = E.score_samples(samples, refs)  # float32: 1e-6 relative
    assert res["iii"]["best_sample"] == [1, 0]
    summed = 10 * nA * (nA - 1) / 2 + 5 * nB * (nB - 1) / 2
    assert res["iii"]["APE_root"] == pytest.approx(summed / (short + nB) / 1000, rel=1e-6)
    # (ii) is the mean of the per-sample aggregates; (i) is sample 0.
    per = [(100 * short * (short - 1) / 2 + 5 * nB * (nB - 1) / 2) / (short + nB),
           summed / (nA + nB), (20 * nA * (nA - 1) / 2 + 40 * nB * (nB - 1) / 2) / (nA + nB)]
    assert res["i"]["APE_root"] == pytest.approx(per[0] / 1000, rel=1e-6)
    assert res["ii"]["APE_root"] == pytest.approx(np.mean(per) / 1000, rel=1e-6)


def test_cwv_is_read_at_the_model_rate_from_100_hz_files():
    """A model-rate motion gliding 10 mm per 12.5 fps frame (0.125 m/s), upsampled to 100 Hz as
    TEMOS saves it: CWV with the left toe (LF) always in contact is 0.125 m/s in both
    protocols, and the labels are read at every 8th KIT-ML frame."""
    model_frames = _gliding(11, 10.0)
    sample = upsample(model_frames)
    ref = _standing(len(sample) + 5)
    labels = np.zeros((len(ref), 4), np.uint8)
    labels[:, 2] = 1          # LF: left toe, column 0 of the report's order
    labels[1::8, 0] = 1       # LMrot on frames the model never sees: no contribution
    for protocol in ("temos", "contactprep"):
        res = E.score_samples({"x": [sample]}, {"x": ref}, {"x": labels}, protocol=protocol)
        np.testing.assert_allclose(res["i"]["CWV"], [0.125, 0, 0, 0], rtol=1e-6)
        assert res["n_cwv"] == 1
    # Accelerating (z = t^2 mm at model frame t): speeds differ frame to frame, so the mean
    # shows which frames count: all 11 model frames, central differences inside, one-sided
    # at the ends: |gradient(t^2)| = 1, 2, 4, ..., 18, 19 mm per frame.
    accel = _standing(11)
    accel[..., 2] += (np.arange(11.0) ** 2)[:, None]
    expect = np.abs(np.gradient(np.arange(11.0) ** 2)).mean() * 12.5 / 1000
    for protocol in ("temos", "contactprep"):
        res = E.score_samples({"x": [upsample(accel)]}, {"x": ref}, {"x": labels}, protocol=protocol)
        np.testing.assert_allclose(res["i"]["CWV"], [expect, 0, 0, 0], rtol=1e-6)


def test_description_rule():
    """TEMOS's sample.py: on "test" the first description; elsewhere numpy's global draw
    randint(n) made right after seed(k - 1) for sample k >= 1, after seed(N - 1) for sample 0
    of later ids (the last seed the previous id set), after seed(1234) for the very first.
    The literals are numpy's legacy generator: np.random.seed(s); np.random.randint(n)."""
    assert [E.description_index("test", 5, k, 10, p) for k in range(3) for p in range(2)] == [0] * 6
    assert E.description_index("gtest", 1, 4, 10, 3) == 0
    # seed 1 -> randint(5) = 3; seed 8 -> randint(4) = 3; seed 9 -> randint(3) = 2.
    assert E.description_index("gtest", 5, 2, 10, 7) == 3
    assert E.description_index("gtest", 4, 9, 10, 0) == 3
    assert E.description_index("gtest", 3, 0, 10, 5) == 2       # seed N - 1 = 9
    assert E.description_index("gtest", 4, 0, 1, 5) == 0        # one sample: seed 0 -> 0
    assert E.description_index("gtest", 3, 0, 10, 0) == 2       # the first id: seed 1234
    assert E.description_index("val", 7, 1, 10, 0) == 4         # seed 0 -> randint(7) = 4
    with pytest.raises(ValueError):
        E.description_index("gtest", 0, 0, 1, 0)


def test_cwv_in_the_reports_units():
    """Rows (i)/(ii) of the report's Tables 2-3 are MMM mm per 12.5 fps frame (m/s x 1000 /
    12.5 = x 80: its plain TEMOS 1.8 is 0.0225 m/s); row (iii) is printed 1000 times smaller."""
    np.testing.assert_allclose(E.cwv_report_units([0.0225, 0.1], "i"), [1.8, 8.0], rtol=1e-12)
    np.testing.assert_allclose(E.cwv_report_units(0.0225, "ii"), 1.8, rtol=1e-12)
    np.testing.assert_allclose(E.cwv_report_units(0.025, "iii"), 0.002, rtol=1e-12)


# ---------------------------------------------------------------- edges a wrong version passed
# M16: a motion of exactly 2 model frames still gets its CWV
def test_cwv_of_a_two_model_frame_sample():
    model = _standing(2)
    model[1, :, 2] += 10.0                       # 10 mm per 12.5 fps frame = 0.125 m/s
    sample = upsample(model)                     # 9 frames at 100 Hz
    ref = _standing(9)
    labels = np.zeros((9, 4), np.uint8)
    labels[:, 2] = 1                             # LF = left toe, report column 0
    for protocol in ("temos", "contactprep"):
        res = E.score_samples({"x": [sample]}, {"x": ref}, {"x": labels}, protocol=protocol)
        assert res["i"]["CWV"] == pytest.approx([0.125, 0, 0, 0], rel=1e-6)


# M19: the end frames' speeds are one-sided first differences
def test_cwv_end_frames_are_one_sided():
    gen = _standing(3)
    gen[:, :, 2] += np.array([0.0, 10.0, 30.0])[:, None]   # 10 then 20 mm per frame
    c = np.zeros((1, 3, 4))
    c[0, 0, 2] = 1                               # LF in contact at frame 0 only
    c[0, 2, 3] = 1                               # RF in contact at frame 2 only
    cwv = E.contact_weighted_velocity(gen[None], c, [3], fps=12.5)
    # frame 0: (10 - 0) mm/frame; frame 2: (30 - 10); x 12.5 fps / 1000, / T = 3
    np.testing.assert_allclose(cwv, [10 * 12.5 / 1000 / 3, 20 * 12.5 / 1000 / 3, 0, 0], rtol=1e-12)


# M21: row (ii) is TEMOS's float32 np.mean of the per-sample aggregates, bit for bit
def test_row_ii_is_a_float32_mean_under_temos():
    def stats(v):
        z = lambda *s: np.zeros((1,) + s, np.float32)  # noqa: E731
        return {"APE_root": np.float32([v]), "APE_traj": z(), "APE_pose": z(20), "APE_joints": z(21),
                "AVE_root": z(), "AVE_traj": z(), "AVE_pose": z(20), "AVE_joints": z(21),
                "n_frames": np.array([1])}
    tiny = 2.0 ** -24
    res = E.protocol_results([stats(1.0), stats(tiny), stats(tiny)], protocol="temos")
    # float32: 1 + 2^-24 rounds (to even) to 1, twice; 1 / 3 in float32 = 0.3333333432674408
    assert res["ii"]["APE_root"] == 0.3333333432674408
    # (float64 would give (1 + 2^-23) / 3 = 0.33333337306976318)
