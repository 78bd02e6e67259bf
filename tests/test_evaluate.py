"""APE/AVE/CWV on hand-computable motions, under both protocols; sampling rows; tables and
files; checkpoint evaluation end to end. TEMOS's own numbers: tests/test_temos_protocol.py."""
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from contactprep import evaluate as E
from contactprep.io import InputError
from contactprep.io.temos_samples import (folder_layout, read_sample, replace_sample_folder,
                                          write_sample_folder)
from contactprep.skeletons import MMM_JOINTS

# Standing MMM body (mm, y up) whose heading is 0 (right side at +x): rebuilt motions keep
# its world orientation, so trajectories compare in world coordinates.
BODY = np.array([{
    "root": (0, 950, 0), "BP": (0, 1050, 0), "BT": (0, 1250, 0), "BLN": (0, 1450, 0),
    "BUN": (0, 1600, 10), "LS": (-180, 1400, 0), "LE": (-200, 1150, 0), "LW": (-210, 900, 30),
    "RS": (180, 1400, 0), "RE": (200, 1150, 0), "RW": (210, 900, 30), "LH": (-100, 900, 0),
    "LK": (-100, 500, 20), "LA": (-100, 80, 0), "LMrot": (-100, 40, -40), "LF": (-100, 30, 120),
    "RH": (100, 900, 0), "RK": (100, 500, 20), "RA": (100, 80, 0), "RMrot": (100, 40, -40),
    "RF": (100, 30, 120)}[n] for n in MMM_JOINTS], dtype=np.float64)


def standing(T):
    return np.repeat(BODY[None], T, axis=0)


def translating(T, v, axis=0):
    """The body gliding along world x (axis 0) or z (axis 2) at v mm per frame: (T, 21, 3)."""
    j = standing(T)
    j[..., axis] += v * np.arange(T)[:, None]
    return j


def batch(motions, T=None):
    """Pad a list of (T_i, 21, 3) motions with garbage to (B, T, 21, 3), with lengths."""
    T = T or max(len(m) for m in motions) + 3
    out = np.full((len(motions), T, 21, 3), 1e4)
    for i, m in enumerate(motions):
        out[i, : len(m)] = m
    return out, [len(m) for m in motions]


# Tolerances: the "contactprep" protocol computes in float64 (relative 1e-9 holds with room);
# "temos" in TEMOS's float32, whose rounding of millimetre coordinates of a few metres
# (ulp 2.4e-4 mm at 2 m) accumulates to a few 1e-7 relative over these short motions.
REL = {"contactprep": 1e-9, "temos": 2e-6}
BOTH = pytest.mark.parametrize("protocol", ["temos", "contactprep"])


def random_motion(rng, T):
    j = standing(T) + rng.normal(0, 30, (T, 21, 3))
    j[..., 0] += np.cumsum(rng.normal(0, 10, T))[:, None]
    return j


@BOTH
def test_identical_motions_give_zero(protocol):
    rng = np.random.default_rng(0)
    ref, lengths = batch([random_motion(rng, 12), random_motion(rng, 20)])
    m = E.compute_metrics(ref, ref.copy(), lengths, protocol=protocol)
    assert list(m) == list(E.METRIC_KEYS)
    for k, v in m.items():
        assert v == 0.0, k  # the same arithmetic on the same numbers


def test_the_default_protocol_is_temos():
    assert E.DEFAULT_PROTOCOL == "temos"
    p = E.get_protocol()
    assert p.heading_joints == E.feat.TEMOS_HEADING_JOINTS and p.float32 and p.rebuild_whole
    assert p.compare_fps == 100.0 and p.description == "temos"
    q = E.get_protocol("contactprep")
    assert q.heading_joints == E.feat.HEADING_JOINTS and not q.float32 and not q.rebuild_whole
    assert q.compare_fps == 12.5 and q.description == "first"
    with pytest.raises(ValueError, match="unknown protocol"):
        E.get_protocol("other")


@BOTH
def test_rigid_ground_shift_or_turn_vanishes(protocol):
    """Rebuilt motions start at 0 with heading 0: a constant shift/turn is not an error (up to
    float32 rounding of 3 m coordinates, ulp 2.4e-7 m, under "temos")."""
    rng = np.random.default_rng(1)
    ref = random_motion(rng, 15)
    c, s = math.cos(2.0), math.sin(2.0)
    moved = ref.copy()
    moved[..., 0] = ref[..., 0] * c + ref[..., 2] * s + 3000
    moved[..., 2] = -ref[..., 0] * s + ref[..., 2] * c - 500
    moved[..., 1] += 40  # and the floor
    m = E.compute_metrics(moved[None], ref[None], [15], protocol=protocol)
    assert max(m.values()) < (1e-9 if protocol == "contactprep" else 1e-6)


@BOTH
def test_growing_offset_gives_its_mean_as_traj_ape_and_known_variance_as_ave(protocol):
    """gen glides at v mm/frame, ref stands still: the offset at frame t is v*t, so
    APE_traj = sum_t v t / sum T (metres) and AVE_traj = v^2 T (T + 1) / 12 per sequence."""
    v, lengths = 20.0, [10, 17]
    gen, _ = batch([translating(n, v) for n in lengths])
    ref, _ = batch([standing(n) for n in lengths], T=gen.shape[1])
    m = E.compute_metrics(gen, ref, lengths, protocol=protocol)
    ape = sum(v * n * (n - 1) / 2 for n in lengths) / sum(lengths) / 1000
    ave = np.mean([v**2 * n * (n + 1) / 12 for n in lengths]) / 1e6
    rel = REL[protocol]
    assert m["APE_traj"] == pytest.approx(ape, rel=rel)
    assert m["APE_root"] == pytest.approx(ape, rel=rel)  # root heights agree
    assert m["APE_mean_joints"] == pytest.approx(ape, rel=rel)  # every joint carries it
    assert m["APE_mean_pose"] == pytest.approx(0, abs=1e-12)  # local poses identical
    assert m["AVE_traj"] == pytest.approx(ave, rel=rel)
    assert m["AVE_root"] == pytest.approx(ave, rel=rel)
    assert m["AVE_mean_joints"] == pytest.approx(ave, rel=rel)
    assert m["AVE_mean_pose"] == pytest.approx(0, abs=1e-12)


@BOTH
def test_shift_from_frame_k_on_gives_shift_times_share_of_frames(protocol):
    """gen = ref until frame k, then displaced on the ground by d: APE_traj = d (T - k) / T."""
    T, k, d = 20, 8, 300.0
    ref = standing(T)
    gen = ref.copy()
    gen[k:, :, 2] += d
    m = E.compute_metrics(gen[None], ref[None], [T], protocol=protocol)
    assert m["APE_traj"] == pytest.approx(d * (T - k) / T / 1000, rel=REL[protocol])
    # variance of a step of height d: d^2 k (T - k) / (T (T - 1))
    assert m["AVE_traj"] == pytest.approx(d**2 * k * (T - k) / (T * (T - 1)) / 1e6, rel=REL[protocol])


def test_padding_enters_the_floor_only_under_temos():
    """TEMOS's ComputeMetrics rebuilds the padded arrays it is given, so a "floor" 100 m down
    in a's padding lowers a's floor estimate; the contactprep protocol cuts first."""
    rng = np.random.default_rng(2)
    a, b = random_motion(rng, 9), random_motion(rng, 9)
    padded_a, lengths = batch([a], T=30)
    padded_a[0, 9:, :, 1] = -1e5
    padded_b, _ = batch([b], T=30)
    assert E.compute_metrics(padded_a, padded_b, lengths, protocol="contactprep") == pytest.approx(
        E.compute_metrics(a[None], b[None], [9], protocol="contactprep"), rel=1e-12)
    temos = E.compute_metrics(padded_a, padded_b, lengths)
    assert temos["APE_root"] > 90  # metres: a's root now stands ~100 m above its floor
    assert temos["APE_traj"] == pytest.approx(
        E.compute_metrics(a[None], b[None], [9])["APE_traj"], rel=1e-6)  # heights only


def test_cwv_constant_speed_in_report_order():
    """The body glides at 10 mm/frame at 12.5 fps = 0.125 m/s. Labels (FOOT_JOINTS order
    LMrot, RMrot, LF, RF): LF always in contact, RMrot for 5 of 20 frames, others never."""
    T, v = 20, 10.0
    gen = translating(T, v, axis=2)[None]
    c = np.zeros((1, T, 4))
    c[0, :, 2] = 1  # LF = left toe
    c[0, :5, 1] = 1  # RMrot = right heel
    cwv = E.contact_weighted_velocity(gen, c, [T], fps=12.5)
    speed = v * 12.5 / 1000
    np.testing.assert_allclose(cwv, [speed, 0, 0, speed * 5 / T], rtol=1e-12)
    assert E.CWV_COLUMNS == ("left toe", "right toe", "left heel", "right heel")
    # Per-sequence values, then the mean over sequences; padding ignored.
    gen2, lengths = batch([translating(T, v, 2), translating(10, 2 * v, 2)])
    c2 = np.ones((2, gen2.shape[1], 4))
    per = E.contact_weighted_velocity_per_sequence(gen2, c2, lengths)
    np.testing.assert_allclose(per, [[speed] * 4, [2 * speed] * 4], rtol=1e-12)
    np.testing.assert_allclose(E.contact_weighted_velocity(gen2, c2, lengths), [1.5 * speed] * 4)


def _rows(samples, ref, lengths, contacts=None, labelled=None, mean_sample=None,
          protocol="contactprep"):
    """protocol_results on in-memory batches (sample k of every text per batch)."""
    def cwv(gen):
        if contacts is None:
            return None
        c = E.contact_weighted_velocity_per_sequence(gen, contacts, lengths)
        if labelled is not None:
            c[~np.asarray(labelled)] = np.nan
        return c

    stats = [E.sequence_stats(s, ref, lengths, protocol=protocol) for s in samples]
    mean = None if mean_sample is None else E.sequence_stats(mean_sample, ref, lengths, protocol=protocol)
    return E.protocol_results(stats, None if contacts is None else [cwv(s) for s in samples],
                              mean, None if mean_sample is None else cwv(mean_sample),
                              protocol=protocol)


def test_rows_best_never_exceeds_average_and_match_compute_metrics():
    rng = np.random.default_rng(3)
    lengths = [8, 14, 11]
    ref, _ = batch([random_motion(rng, n) for n in lengths])
    samples = [batch([random_motion(rng, n) for n in lengths], T=ref.shape[1])[0] for _ in range(4)]
    contacts = rng.integers(0, 2, (3, ref.shape[1], 4))
    res = _rows(samples, ref, lengths, contacts=contacts, labelled=[True, False, True],
                mean_sample=samples[2])
    per = [E.compute_metrics(s, ref, lengths, protocol="contactprep") for s in samples]
    assert {k: res["i"][k] for k in E.METRIC_KEYS} == pytest.approx(per[0])
    for k in E.METRIC_KEYS:
        assert res["ii"][k] == pytest.approx(np.mean([p[k] for p in per]))
    assert res["iii"]["APE_root"] <= res["ii"]["APE_root"] + 1e-12
    assert res["iii"]["APE_root"] <= min(p["APE_root"] for p in per) + 1e-12
    assert {k: res["mean"][k] for k in E.METRIC_KEYS} == pytest.approx(per[2])
    # CWV only over the labelled rows, and (iii) uses the chosen sample of each text.
    rows = [0, 2]
    cw = [E.contact_weighted_velocity_per_sequence(s, contacts, lengths) for s in samples]
    np.testing.assert_allclose(res["i"]["CWV"], cw[0][rows].mean(0))
    np.testing.assert_allclose(res["ii"]["CWV"], np.mean([c[rows].mean(0) for c in cw], 0))
    best = res["iii"]["best_sample"]
    np.testing.assert_allclose(res["iii"]["CWV"], np.mean([cw[best[r]][r] for r in rows], 0))


def test_bad_arguments():
    with pytest.raises(ValueError):
        E.compute_metrics(np.zeros((1, 5, 21, 3)), np.zeros((1, 5, 21, 3)), [1])
    with pytest.raises(ValueError):
        E.compute_metrics(np.zeros((1, 5, 20, 3)), np.zeros((1, 5, 20, 3)), [5])
    with pytest.raises(ValueError):
        E.compute_metrics(np.zeros((2, 5, 21, 3)), np.zeros((2, 5, 21, 3)), [5])


def _record(rid, T, split="test", contacts=True, texts=("a person walks",), gtest=False, discard=False):
    j = translating(T, 5.0, 2).astype(np.float32)
    c = np.zeros((T, 4), np.uint8) if contacts else None
    if c is not None:
        c[::2, 2] = 1
    return SimpleNamespace(id=rid, mmm_joints=j, contacts=c, texts=list(texts), foot_heights=None,
                           attrs={"split": split, "gtest": gtest, "discard": discard,
                                  "amass_fps": 120.0})


def test_load_eval_set_from_in_memory_records():
    recs = {
        "00002": _record("00002", 100),
        "00001": _record("00001", 81, contacts=False, gtest=True),
        "00003": _record("00003", 50, split="train"),
        "00004": _record("00004", 60, texts=()),
        "00005": _record("00005", 8),  # 1 frame at 12.5 fps
        "00006": _record("00006", 40, discard=True),
    }
    es = E.load_eval_set(recs, "test")
    assert es["ids"] == ["00001", "00002", "00006"]
    # KIT-ML frames at 100 Hz (TEMOS compares there); 8 KIT-ML frames per model frame.
    assert [len(j) for j in es["joints"]] == [81, 100, 40] and es["steps"] == [8, 8, 8]
    np.testing.assert_array_equal(es["joints"][1], recs["00002"].mmm_joints)
    assert es["contacts"][0] is None and es["contacts"][2] is None
    np.testing.assert_array_equal(es["contacts"][1], recs["00002"].contacts)
    assert es["texts"][0] == ["a person walks"]
    assert es["skipped"] == {"no_text": 1, "too_short": 1}  # 00005: 8 frames = 1 model frame
    assert E.load_eval_set(recs, "gtest")["ids"] == ["00001"]
    assert [len(j) for j in E.load_eval_set(recs, "test", max_frames=4)["joints"]] == [32, 32, 32]


def _fake_result():
    rng = np.random.default_rng(4)
    lengths = [6, 9]
    ref, _ = batch([random_motion(rng, n) for n in lengths])
    samples = [batch([random_motion(rng, n) for n in lengths], T=ref.shape[1])[0] for _ in range(2)]
    res = _rows(samples, ref, lengths, contacts=np.ones((2, ref.shape[1], 4)))
    res.update(n_sequences=2, n_cwv=2, checkpoint="x.pt",
               configuration={"samples": 2, "protocol": "temos", "split": "gtest"})
    return res


def test_tables_files_and_compare(tmp_path):
    res = _fake_result()
    md = E.markdown_tables(res)
    assert "| Average Positional Error (m) | root j | glob. traj. | mean loc. | mean glob |" in md
    assert "| Contact Weighted Velocity (m/s) | left toe | right toe | left heel | right heel |" in md
    assert f"| (iii) | {res['iii']['APE_root']:.3f} |" in md
    assert "CWV on 2 of 2 sequences" in md
    assert "protocol temos" in md
    assert "(x 80)" in md and "(x 0.08)" in md  # the report's units, stated
    md_path, js_path = E.write_results(res, tmp_path / "run")
    assert md_path.read_text() == md
    back = E.read_results(tmp_path / "run")
    assert back["ii"]["AVE_traj"] == pytest.approx(res["ii"]["AVE_traj"])
    assert set(back["i"]["per_joint"]["APE_joints"]) == set(MMM_JOINTS)
    other = json.loads(js_path.read_text())
    other["i"]["APE_root"] += 0.25
    table = E.compare_tables(back, other, "A", "B")
    assert f"| (i) | APE_root | {back['i']['APE_root']:.3f} | {other['i']['APE_root']:.3f} | +0.250 |" in table
    with pytest.raises(E.InputError):
        E.read_results(tmp_path / "nothing")


# --------------------------------------------------------------------------- end to end

def _shard_record(i, split, T, discard=False):
    """A labelled shard record: a body walking +z at 3 mm per KIT-ML frame (100 Hz)."""
    j = np.zeros((T, 21, 3), np.float32)
    j[..., 1] = np.linspace(30, 1600, 21)
    j[:, [11, 5], 0], j[:, [16, 8], 0] = -100, 100
    j[..., 2] += 3.0 * np.arange(T)[:, None]
    c = np.zeros((T, 4), np.uint8)
    c[::3, 2] = 1
    return SimpleNamespace(
        id=f"{i:05d}", mmm_joints=j, contacts=c, foot_heights=np.zeros((T, 4), np.float32),
        texts=["a person walks forward"],
        attrs=dict(amass_path="KIT/x.npz", amass_fps=100.0, amass_frames=T, n_frames=T,
                   floor_height=0.0, discard=discard, split=split, gtest=split == "test",
                   status="matched"))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """Shards with 4 train / 2 val / 3 test motions and a 2-step tiny model from the trainer."""
    import torch

    from contactprep import train
    from contactprep.io.shards import write_shard

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("e2e")
    splits = ["train"] * 4 + ["val"] * 2 + ["test"] * 3
    recs = [_shard_record(i, s, 100 + 8 * i, discard=(i == 8)) for i, s in enumerate(splits)]
    write_shard(root / "shards" / "shard-00000.h5", recs, {"preset": "humor"})
    train.train(root / "shards", root / "run", max_steps=2, batch_size=4, device="cpu", quiet=True,
                model_config=dict(latent_dim=16, ff_size=32, num_layers=1, num_heads=2))
    return root


def test_evaluate_cli_end_to_end(tiny_run, tmp_path):
    import torch
    from click.testing import CliRunner

    from contactprep.cli import main
    from contactprep.io.shards import open_shards

    ckpt = tiny_run / "run" / "best.pt"
    args = ["evaluate", "--checkpoint", str(ckpt), "--shards", str(tiny_run / "shards"),
            "--samples", "3", "--mean", "--seed", "7", "--batch-size", "2", "--quiet"]
    r = CliRunner().invoke(main, args + ["--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    for header in ("| Average Positional Error (m) | root j |", "| Average Variance Error (m) | root j |",
                   "| Contact Weighted Velocity (m/s) | left toe | right toe | left heel | right heel |"):
        assert header in r.output
    assert "CWV on 2 of 3 sequences" in r.output  # the discarded one has no usable labels
    res = E.read_results(tmp_path / "a")
    assert (tmp_path / "a" / "metrics.md").read_text() in r.output
    assert res["n_sequences"] == 3 and res["n_cwv"] == 2 and res["ids"] == ["00006", "00007", "00008"]
    assert res["checkpoint"] == str(ckpt.resolve())
    assert res["configuration"]["samples"] == 3 and res["configuration"]["model_config"]["latent_dim"] == 16
    assert set(res) >= {"i", "ii", "iii", "mean"}
    assert res["iii"]["APE_root"] <= res["ii"]["APE_root"] + 1e-12
    assert len(res["i"]["per_joint"]["APE_joints"]) == 21 and len(res["i"]["per_joint"]["AVE_pose"]) == 20

    # The library on the same records, same seed: the same numbers (the noise is seeded per
    # text and sample, so another batch size changes nothing but the model's float32
    # rounding, ~1e-6 relative, which the float32 metrics carry through).
    lib = E.evaluate_checkpoint(ckpt, dict(open_shards(tiny_run / "shards").items()), samples=3,
                                mean=True, seed=7, batch_size=1, progress=False)
    for p in ("i", "ii", "iii", "mean"):
        for k in E.METRIC_KEYS:
            assert lib[p][k] == pytest.approx(res[p][k], rel=1e-5, abs=1e-12)
    same = E.evaluate_checkpoint(ckpt, tiny_run / "shards", samples=3, mean=True, seed=7,
                                 batch_size=2, progress=False)
    for p in ("i", "ii", "iii", "mean"):
        assert {k: same[p][k] for k in E.METRIC_KEYS} == {k: res[p][k] for k in E.METRIC_KEYS}

    # Two runs side by side: a higher noise scale, then `contactprep compare`.
    r2 = CliRunner().invoke(main, args + ["--fact", "3", "--out", str(tmp_path / "b")])
    assert r2.exit_code == 0, r2.output
    b = E.read_results(tmp_path / "b")
    rc = CliRunner().invoke(main, ["compare", str(tmp_path / "a"), str(tmp_path / "b")])
    assert rc.exit_code == 0, rc.output
    moved = CliRunner().invoke(main, ["evaluate", "--compare", str(tmp_path / "a"), str(tmp_path / "b")])
    assert moved.exit_code == 2 and "contactprep compare" in moved.output
    diff = b["i"]["APE_root"] - res["i"]["APE_root"]
    assert f"| (i) | APE_root | {res['i']['APE_root']:.3f} | {b['i']['APE_root']:.3f} | {diff:+.3f} |" in rc.output
    assert "| | fact (differs) | 1.0 | 3.0 | |" in rc.output  # what explains the difference
    assert "seed (differs)" not in rc.output

    # A checkpoint of another feature layout is refused, naming both layouts.
    bad = torch.load(ckpt, weights_only=True)
    bad["feature_layout"] = "other-layout-v9"
    torch.save(bad, tmp_path / "bad.pt")
    rb = CliRunner().invoke(main, ["evaluate", "--checkpoint", str(tmp_path / "bad.pt"),
                                   "--shards", str(tiny_run / "shards"), "--quiet"])
    assert rb.exit_code != 0
    assert "other-layout-v9" in rb.output and "temos-rifke64-v1" in rb.output
    # Options that do not apply to the mode are refused, not silently ignored.
    (tmp_path / "ids.txt").write_text("00006\n")
    motions = ["evaluate", "--motions", str(tmp_path), "--kitml", str(tmp_path), "--out", str(tmp_path / "m")]
    for bad, says in (
            (["--checkpoint", str(ckpt), "--shards", str(tiny_run / "shards"), "--ids", str(tmp_path / "ids.txt")],
             "--ids and --kitml go with --motions"),
            (motions + ["--samples", "7", "--mean"], "--samples, --mean: options of sampling a checkpoint"),
            (motions + ["--labelled-only"], "--labelled-only needs --shards")):
        ru = CliRunner().invoke(main, bad if bad[0] == "evaluate" else ["evaluate", *bad])
        assert ru.exit_code == 2 and says in ru.output, ru.output


def test_temos_protocol_uses_knees_and_elbows():
    """gen's hips/shoulders face +z but its knee/elbow axis is turned 90 degrees; it walks +z
    while ref (ordinary body) walks +x at the same speed. With our heading the rebuilt walks
    differ by 90 degrees (offset sqrt(2) v t); with TEMOS's knee/elbow heading gen is
    rebuilt turned onto ref's direction (offset 0)."""
    T, v = 10, 20.0
    body = BODY.copy()
    for name, z in (("LK", -100), ("RK", 100), ("LE", -200), ("RE", 200)):
        body[MMM_JOINTS.index(name), [0, 2]] = (0, z)
    gen = np.repeat(body[None], T, axis=0)
    gen[..., 2] += v * np.arange(T)[:, None]
    ref = translating(T, v, axis=0)
    ours = E.compute_metrics(gen[None], ref[None], [T], protocol="contactprep")
    assert ours["APE_traj"] == pytest.approx(math.sqrt(2) * v * (T - 1) / 2 / 1000, rel=1e-9)
    temos = E.compute_metrics(gen[None], ref[None], [T])
    assert temos["APE_traj"] == pytest.approx(0, abs=1e-7)  # float32 rounding of 180 mm paths


def test_protocol_i_does_not_depend_on_samples_or_batch_size(tiny_run):
    ckpt, shards = tiny_run / "run" / "best.pt", tiny_run / "shards"
    one = E.evaluate_checkpoint(ckpt, shards, samples=1, seed=5, batch_size=32, progress=False)
    many = E.evaluate_checkpoint(ckpt, shards, samples=4, seed=5, batch_size=32, progress=False)
    small = E.evaluate_checkpoint(ckpt, shards, samples=4, seed=5, batch_size=1, progress=False)
    for k in E.METRIC_KEYS:
        assert many["i"][k] == one["i"][k]  # same draws, same batches: bit-equal
        assert small["i"][k] == pytest.approx(one["i"][k], rel=1e-5, abs=1e-9)
        assert small["ii"][k] == pytest.approx(many["ii"][k], rel=1e-5, abs=1e-9)
    other = E.evaluate_checkpoint(ckpt, shards, samples=1, seed=6, progress=False)
    assert other["i"]["APE_root"] != one["i"]["APE_root"]


def test_protocol_i_is_temos_one_sample_run_with_several_descriptions(tiny_run, tmp_path):
    """With three descriptions per motion, TEMOS's one-sample run and sample 0 of its N-sample
    run may describe a motion differently (its numpy draw is seeded by the previous motion's
    last sample index): row (i) is the one-sample run's, the same for any N, and the rows
    (ii)/(iii) keep the N-sample texts."""
    from contactprep.io.shards import write_shard

    recs = []
    for i in range(6, 9):
        r = _shard_record(i, "test", 100 + 8 * i)
        r.texts = ["a person walks forward", "a person jumps up and down", "someone waves the left hand"]
        recs.append(r)
    write_shard(tmp_path / "shards" / "shard-00000.h5", recs, {"preset": "humor"})
    ckpt = tiny_run / "run" / "best.pt"
    one = E.evaluate_checkpoint(ckpt, tmp_path / "shards", samples=1, seed=5, mean=True, progress=False)
    four = E.evaluate_checkpoint(ckpt, tmp_path / "shards", samples=4, seed=5, mean=True, progress=False)
    first = {kid: E.description_index("gtest", 3, 0, 4, n) for n, kid in enumerate(four["ids"])}
    single = {kid: E.description_index("gtest", 3, 0, 1, n) for n, kid in enumerate(four["ids"])}
    assert first != single  # the case this is about: some motion is described differently
    assert {k: v[0] for k, v in four["texts"].items()} == {k: recs[0].texts[first[k]] for k in first}
    assert four["single_texts"] == {k: recs[0].texts[single[k]] for k in single if single[k] != first[k]}
    assert "single_texts" not in one
    for k in E.METRIC_KEYS:
        assert four["i"][k] == one["i"][k] and four["mean"][k] == one["mean"][k]
    # TEMOS's own workflow: a one-sample and an N-sample folder, scored together, give the
    # checkpoint's rows bit for bit; --labelled-only now restricts --motions too.
    from click.testing import CliRunner

    from contactprep.cli import main
    from contactprep.io.kitml import write_motion

    for r in recs:
        write_motion(tmp_path / "kitml", r.id, r.mmm_joints, r.texts)
    folders = []
    for n in (1, 4):
        folders.append(tmp_path / f"samples{n}")
        res = CliRunner().invoke(main, ["generate", "--split", "gtest", "--shards", str(tmp_path / "shards"),
                                        "--checkpoint", str(ckpt), "--samples", str(n), "--seed", "5",
                                        "--out", str(folders[-1]), "--quiet"])
        assert res.exit_code == 0, res.output
    both = E.evaluate_motions(folders, tmp_path / "kitml", shards=tmp_path / "shards",
                              ids_file=folders[0] / "keyids.txt")
    for row in ("i", "ii", "iii"):
        assert {k: both[row][k] for k in E.METRIC_KEYS} == {k: four[row][k] for k in E.METRIC_KEYS}
        assert both[row]["CWV"] == four[row]["CWV"]
    recs[1].contacts[:] = 0
    recs[1].attrs["discard"] = True  # 00007 loses its labels
    write_shard(tmp_path / "shards" / "shard-00000.h5", recs, {"preset": "humor"})
    labelled = E.evaluate_motions(folders, tmp_path / "kitml", shards=tmp_path / "shards",
                                  ids_file=folders[0] / "keyids.txt", labelled_only=True)
    assert labelled["ids"] == ["00006", "00008"] and labelled["configuration"]["labelled_only"] is True


def test_labelled_only_and_protocol_are_recorded(tiny_run):
    ckpt, shards = tiny_run / "run" / "best.pt", tiny_run / "shards"
    everything = E.evaluate_checkpoint(ckpt, shards, samples=1, progress=False)
    labelled = E.evaluate_checkpoint(ckpt, shards, samples=1, progress=False, labelled_only=True)
    # Test motion 8 carries HuMoR's discard flag: no usable labels.
    assert everything["n_sequences"] == 3 and everything["n_cwv"] == 2
    assert labelled["n_sequences"] == labelled["n_cwv"] == 2
    assert labelled["skipped"]["unlabelled"] == 1 and "00008" not in labelled["ids"]
    assert labelled["configuration"]["labelled_only"] is True
    ours = E.evaluate_checkpoint(ckpt, shards, samples=1, progress=False, protocol="contactprep")
    assert everything["configuration"]["protocol"] == "temos"
    assert everything["configuration"]["protocol_settings"]["heading_joints"] == ["LK", "RK", "LE", "RE"]
    assert ours["configuration"]["protocol"] == "contactprep"
    assert ours["configuration"]["protocol_settings"]["heading_joints"] == ["LH", "RH", "LS", "RS"]
    assert ours["i"]["APE_root"] != everything["i"]["APE_root"]


def test_an_empty_evaluation_set_is_reported_before_loading_the_model(tmp_path):
    from contactprep.io import InputError
    from contactprep.io.shards import write_shard

    write_shard(tmp_path / "shards" / "shard-00000.h5",
                [_shard_record(i, "train", 40) for i in range(2)], {"preset": "humor"})
    with pytest.raises(InputError) as info:  # the checkpoint does not even exist
        E.evaluate_checkpoint(tmp_path / "nope.pt", tmp_path / "shards", split="test",
                              progress=False)
    msg = str(info.value)
    assert str(tmp_path / "shards") in msg and "no usable 'test' motions" in msg
    assert "--split" in msg


def test_generate_split_then_evaluate_motions_equals_evaluating_the_checkpoint(tiny_run, tmp_path):
    """The other direction: `generate --split` writes a TEMOS-format folder (100 Hz, TEMOS's
    file names) of the very motions `evaluate --checkpoint` scores; `evaluate --motions` on it,
    against the KIT-ML files of the same motions, gives the same numbers, bit for bit."""
    from click.testing import CliRunner

    from contactprep.cli import main
    from contactprep.io.kitml import write_motion
    from contactprep.io.shards import open_shards

    ckpt, shards = tiny_run / "run" / "best.pt", tiny_run / "shards"
    records = open_shards(shards)
    for rid in records:  # the KIT-ML folder the shards were made from
        write_motion(tmp_path / "kitml", rid, records[rid].mmm_joints, records[rid].texts)
    for samples, layout in ((3, "{}_2.npy"), (1, "{}.npy")):
        out = tmp_path / f"samples{samples}"
        r = CliRunner().invoke(main, ["generate", "--split", "gtest", "--shards", str(shards),
                                      "--checkpoint", str(ckpt), "--samples", str(samples),
                                      "--seed", "3", "--out", str(out), "--quiet"])
        assert r.exit_code == 0, r.output
        ids = (out / "keyids.txt").read_text().split()
        assert ids == ["00006", "00007", "00008"]
        first = np.load(out / layout.format(ids[0]))
        assert first.dtype == np.float32 and first.shape == ((100 + 48 - 1) // 8 * 8 + 1, 21, 3)
        r = CliRunner().invoke(main, ["evaluate", "--motions", str(out), "--kitml", str(tmp_path / "kitml"),
                                      "--ids", str(out / "keyids.txt"), "--shards", str(shards),
                                      "--out", str(tmp_path / f"eval{samples}")])
        assert r.exit_code == 0, r.output
        folder = E.read_results(tmp_path / f"eval{samples}")
        direct = E.evaluate_checkpoint(ckpt, shards, samples=samples, seed=3, progress=False)
        rows = ("i", "ii", "iii") if samples > 1 else ("i",)
        for row in rows:
            assert {k: folder[row][k] for k in E.METRIC_KEYS} == {k: direct[row][k] for k in E.METRIC_KEYS}
            assert folder[row]["CWV"] == direct[row]["CWV"]
        assert folder["n_cwv"] == direct["n_cwv"] == 2


def test_clean_feet_scores_the_cleaned_motions(tiny_run, monkeypatch):
    """--clean-feet scores sample_split's motions after cleanup.clean_feet with their own
    predicted contacts: the same numbers as scoring those cleaned motions directly."""
    from contactprep import cleanup

    ckpt, shards = tiny_run / "run" / "best.pt", tiny_run / "shards"
    seen = []
    real = cleanup.clean_feet

    def spy(joints, probs):
        seen.append(len(joints))
        return real(joints, probs)

    monkeypatch.setattr(cleanup, "clean_feet", spy)
    res = E.evaluate_checkpoint(ckpt, shards, samples=2, seed=1, progress=False, clean_feet=True)
    assert res["configuration"]["clean_feet"] is True
    assert sorted(seen) == sorted([19, 20, 21] * 2)  # every motion, every sample, 12.5 fps frames
    model, _, eval_set, _ = E.load_split_model(ckpt, shards)
    drawn = E.sample_split(model, eval_set, samples=2, seed=1, progress=False, clean_feet=True)
    refs, cons = E._eval_references(eval_set)
    direct = E.score_samples(drawn["samples"], refs, cons)
    assert {k: res["ii"][k] for k in E.METRIC_KEYS} == {k: direct["ii"][k] for k in E.METRIC_KEYS}
    assert res["configuration"]["clean_feet_method"] == "pin"


def test_the_fitted_clean_up_is_scored_as_its_own(tiny_run, monkeypatch, tmp_path):
    """clean_feet="fit" runs footfit.fit_clean_many on every sample at once, is recorded as such, and
    compare_tables tells it from the pinned clean-up (files from before the fit: pinned)."""
    from contactprep import footfit

    ckpt, shards = tiny_run / "run" / "best.pt", tiny_run / "shards"
    seen = []
    monkeypatch.setattr(footfit, "fit_clean_many",
                        lambda js, ps: [seen.append(len(j)) or np.asarray(j) + 1.0 for j in js])
    res = E.evaluate_checkpoint(ckpt, shards, samples=2, seed=1, progress=False, clean_feet="fit")
    assert sorted(seen) == sorted([19, 20, 21] * 2)
    conf = res["configuration"]
    assert conf["clean_feet"] is True and conf["clean_feet_method"] == "fit"
    assert "feet cleaned (fitted)." in E.markdown_tables(res)
    pinned = {**res, "configuration": {**conf, "clean_feet_method": "pin"}}
    before = {**res, "configuration": {k: v for k, v in conf.items() if k != "clean_feet_method"}}
    assert "| | clean_feet_method (differs) | pin | fit | |" in E.compare_tables(pinned, res)
    assert "clean_feet_method" not in E.compare_tables(before, pinned)  # both pinned
    assert "| | clean_feet_method (differs) | pin | fit | |" in E.compare_tables(before, res)
    with pytest.raises(ValueError, match="clean_feet must be"):
        E.clean_method("yes")
    assert [E.clean_method(v) for v in (np.True_, 1, 0, None, False)] == ["pin", "pin", None, None, None]
    # A TEMOS-format sample folder records its clean-up too.
    import json

    from contactprep import generate as G

    info = G.generate_split_samples(ckpt, shards, tmp_path / "s", samples=1, seed=1, progress=False,
                                    clean_feet="fit")
    saved = json.loads((tmp_path / "s" / "samples.json").read_text())
    assert saved["clean_feet"] is True and saved["clean_feet_method"] == "fit" == info["clean_feet_method"]


# ---------------------------------------------------------------- edges a wrong version passed
def test_labels_of_another_length_are_not_usable():
    rec = SimpleNamespace(mmm_joints=np.zeros((100, 21, 3)), contacts=np.zeros((120, 4), np.uint8), attrs={})
    assert E.record_has_labels(rec) is False
    rec.contacts = np.zeros((100, 4), np.uint8)
    assert E.record_has_labels(rec) is True


def test_labels_are_cut_with_max_frames():
    recs = {"00002": _record("00002", 100)}
    es = E.load_eval_set(recs, "test", max_frames=4)
    assert es["joints"][0].shape == (32, 21, 3) and es["contacts"][0].shape == (32, 4)


def test_noise_of_one_seed_is_not_another_seeds_next_sample():
    a = E.sample_noise(3, 8, 2, seed=5)[1]
    b = E.sample_noise(3, 8, 1, seed=6)[0]
    assert not torch.equal(a, b)
    # the documented scheme: one CPU generator per (seed, k)
    want = torch.randn(3, 8, generator=torch.Generator().manual_seed(5 * 1_000_003 + 1))
    assert torch.equal(a, want)


def test_labels_of_another_length_than_the_kitml_file_are_refused(tmp_path):
    from contactprep.io.kitml import write_motion
    from contactprep.io.shards import write_shard
    from contactprep.io.temos_samples import write_sample_folder

    rec = _shard_record(6, "test", 100)
    write_shard(tmp_path / "shards" / "shard-00000.h5", [rec], {"preset": "humor"})
    write_motion(tmp_path / "kitml", rec.id, rec.mmm_joints[:96], rec.texts)   # 96 frames
    write_sample_folder(tmp_path / "s", {rec.id: [rec.mmm_joints[:96].astype(np.float32)]})
    (tmp_path / "ids").write_text(rec.id + "\n")
    with pytest.raises(InputError, match="96 frames, but the shards' labels of 00006 have 100"):
        E.evaluate_motions(tmp_path / "s", tmp_path / "kitml", shards=tmp_path / "shards",
                           ids_file=tmp_path / "ids")


def test_compare_names_a_clean_feet_difference():
    a, b = _fake_result(), _fake_result()
    a["configuration"]["clean_feet"], b["configuration"]["clean_feet"] = False, True
    assert "| | clean_feet (differs) | False | True | |" in E.compare_tables(a, b)


def test_blank_descriptions_are_not_descriptions():
    recs = {"00001": _record("00001", 40, texts=("   ", "a person walks")),
            "00002": _record("00002", 40, texts=(" \n",))}
    es = E.load_eval_set(recs, "test")
    assert es["ids"] == ["00001"] and es["texts"] == [["a person walks"]]
    assert es["skipped"]["no_text"] == 1


def test_cwv_table_has_four_decimals():
    res = _fake_result()
    md = E.markdown_tables(res)
    c = res["i"]["CWV"]
    assert "| (i) | " + " | ".join(f"{v:.4f}" for v in c) + " |" in md


def test_compare_counts_come_from_each_side():
    a, b = _fake_result(), _fake_result()
    b["n_sequences"], b["n_cwv"] = 5, 4
    t = E.compare_tables(a, b)
    assert "| | n_sequences | 2 | 5 | |" in t and "| | n_cwv | 2 | 4 | |" in t


# ---------------------------------------------------------------- edges a wrong version passed (temos_samples)
def _refused(path, match):
    with pytest.raises(InputError, match=match) as info:
        read_sample(path)
    assert info.value.path == str(path)


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_samples_that_are_not_two_or_more_frames_of_finite_float32_numbers_are_refused(tmp_path):
    """A boolean array is not numbers; one frame is too few for the metrics (at least 2);
    1e39 is finite in float64 but Inf once read as float32, as TEMOS reads it (refused, with
    no numpy overflow warning printed before the message); a zero-byte file (a killed write)
    is unreadable, not a crash; a missing file is called missing."""
    p = tmp_path / "00001.npy"
    np.save(p, np.zeros((5, 21, 3), bool))
    _refused(p, "dtype bool, expected numbers")
    np.save(p, np.zeros((1, 21, 3), np.float32))
    _refused(p, r"1 frame\(s\); the metrics need at least 2")
    big = np.zeros((3, 21, 3))
    big[1, 4, 2] = 1e39
    np.save(p, big)
    _refused(p, "NaN or Inf")
    p.write_bytes(b"")
    _refused(p, "cannot read the sample as a .npy array")
    _refused(tmp_path / "00002.npy", "sample file is missing")
    np.save(p, np.arange(2 * 21 * 3, dtype=np.int16).reshape(2, 21, 3))  # integers are numbers
    assert read_sample(p).dtype == np.float32 and read_sample(p)[1, 20, 2] == 125


def test_folder_layout_refuses_both_layouts_and_neither(tmp_path):
    """One ``<id>_0.npy`` beside ``<id>.npy`` is already two layouts; a folder with neither
    for the first id is an error naming both names (not the one-sample layout, 0)."""
    one = np.zeros((2, 21, 3), np.float32)
    np.save(tmp_path / "00001.npy", one)
    assert folder_layout(tmp_path, ["00001"]) == 0
    np.save(tmp_path / "00001_0.npy", one)
    with pytest.raises(InputError, match="both 00001.npy and 00001_0.npy"):
        folder_layout(tmp_path, ["00001"])
    with pytest.raises(InputError, match=r"00002\.npy: sample file is missing \(nor is there "
                                         r"00002_0\.npy\)"):
        folder_layout(tmp_path, ["00002", "00001"])


def test_written_samples_are_float32_files(tmp_path):
    """TEMOS's sample.py saves float32: the files themselves are float32, not float64 that
    only our reader casts."""
    paths = write_sample_folder(tmp_path, {"00001": [np.ones((3, 21, 3), np.float64)] * 2})
    assert [p.name for p in paths] == ["00001_0.npy", "00001_1.npy"]
    assert all(np.load(p).dtype == np.float32 for p in paths)


def test_a_rerun_from_one_sample_to_several_leaves_one_layout(tmp_path):
    """A one-sample run (``<id>.npy``) and then a 3-sample run into the same folder: the
    first run's ``<id>.npy`` is removed too, or the folder would hold both layouts."""
    folder = tmp_path / "s"
    one = np.zeros((2, 21, 3), np.float32)
    replace_sample_folder(folder, {"00001": [one]}, marker="samples.json")
    (folder / "samples.json").write_text("{}")
    replace_sample_folder(folder, {"00001": [one] * 3}, marker="samples.json")
    assert sorted(p.name for p in folder.glob("*.npy")) == [f"00001_{k}.npy" for k in range(3)]
    assert folder_layout(folder, ["00001"]) == 3


def test_the_library_defaults_are_the_evaluate_commands():
    """A notebook that scores with the library's defaults gets TEMOS's protocol as `contactprep
    evaluate` runs it by default: the same split, samples, noise scale, seed and batches."""
    import inspect

    import click

    from contactprep.cli.evaluate import command

    ctx = click.Context(command)
    cli = {p.name: p.get_default(ctx) for p in command.params}
    for fn in (E.sample_split, E.evaluate_model, E.evaluate_checkpoint):
        kw = inspect.signature(fn).parameters
        for k in ("split", "samples", "fact", "mean", "batch_size", "seed", "clean_feet"):
            assert kw[k].default == cli[k], (fn.__name__, k)
    draw = inspect.signature(E.sample_joints).parameters
    assert (draw["fact"].default, draw["mean"].default) == (cli["fact"], cli["mean"])
    assert inspect.signature(E.evaluate_checkpoint).parameters["labelled_only"].default is cli["labelled_only"]
    assert E.DEFAULT_PROTOCOL == cli["protocol"] == "temos"
    assert inspect.signature(E.sample_split).parameters["description"].default == E.get_protocol(cli["protocol"]).description


def test_a_one_motion_split_is_sampled_and_an_empty_one_refused(tiny_run):
    model, _, eval_set, _ = E.load_split_model(tiny_run / "run" / "best.pt", tiny_run / "shards")
    part = lambda n: {k: (v[:n] if isinstance(v, list) else v) for k, v in eval_set.items()}  # noqa: E731
    one = part(1)
    drawn = E.sample_split(model, one, samples=2, seed=1, progress=False)
    assert list(drawn["samples"]) == one["ids"] and len(drawn["samples"][one["ids"][0]]) == 2
    with pytest.raises(ValueError, match="the evaluation set is empty"):
        E.sample_split(model, part(0), samples=2, progress=False)
