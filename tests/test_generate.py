"""Generation: shapes, seeding, files, index, animation."""
import json
import sys

import numpy as np
import pytest
import torch

from contactprep import features as F
from contactprep import generate as G
from contactprep.cleanup import clean_feet
from contactprep.footfit import fit_clean, fit_clean_many


class WalkModel:
    """Stands in for a trained model with its ``sample`` method: a walk along +z whose
    speed is perturbed by fact * noise from the generator; contact logits likewise."""

    def __init__(self, contacts=True):
        self.contacts = contacts

    def sample(self, texts, lengths, *, fact=1.0, mean=False, generator=None):
        B, T = len(texts), max(lengths)
        body = torch.zeros(21, 3)
        body[:, 1] = torch.linspace(50, 1600, 21)
        body[[11, 5], 0], body[[16, 8], 0] = -100.0, 100.0  # hips/shoulders: heading 0
        j = body.repeat(T, 1, 1)
        j[..., 2] += 15.0 * torch.arange(T, dtype=torch.float32)[:, None]
        feats = F.joints_to_features(j).repeat(B, 1, 1)
        noise = torch.zeros(B, 1) if mean else torch.randn(B, 1, generator=generator)
        feats[..., 62] += fact * noise  # sideways velocity
        logits = torch.randn(B, T, 4, generator=generator) if self.contacts and not mean else None
        if self.contacts and mean:
            logits = torch.zeros(B, T, 4)
        return feats, logits


def test_frames_for():
    assert G.frames_for() == 62  # 5 s at 12.5 fps, rounded
    assert G.frames_for(seconds=2) == 25
    assert G.frames_for(frames=7) == 7
    with pytest.raises(ValueError):
        G.frames_for(frames=7, seconds=1)
    with pytest.raises(ValueError, match=r"need at least 2 frames, got 1"):
        G.frames_for(frames=1)
    # --seconds too short is said in seconds: 0.05 s is round(0.625) = 1 frame; 2 are 0.16 s
    with pytest.raises(ValueError, match=r"^0.05 s is 1 frame\(s\) at 12.5 fps; need at least 2 \(0.16 s\)$"):
        G.frames_for(seconds=0.05)
    assert G.frames_for(seconds=0.16) == 2
    assert G.frames_for(frames=5000, max_frames=5000) == 5000
    with pytest.raises(ValueError, match=r"5001 frames \(400.08 s\) is more than the model's 5000"):
        G.frames_for(frames=5001, max_frames=5000)


@pytest.mark.parametrize("command", ["evaluate", "generate"])
def test_an_unknown_device_is_a_usage_error(command, tmp_path):
    from click.testing import CliRunner

    from contactprep.cli import main

    ckpt = tmp_path / "m.pt"
    ckpt.write_bytes(b"")
    args = {"evaluate": ["evaluate", "--checkpoint", str(ckpt), "--shards", str(tmp_path)],
            "generate": ["generate", "a person walks", "--checkpoint", str(ckpt)]}[command]
    res = CliRunner().invoke(main, args + ["--device", "gpu"])
    assert res.exit_code == 2 and "Invalid value for '--device'" in res.output
    assert "Traceback" not in res.output


def test_generate_shapes_and_seed_repeatable():
    texts = ["a person walks", "a person walks backwards"]
    a = G.generate_motions(WalkModel(), texts, samples=3, frames=9, seed=5, batch_size=4, progress=False)
    assert [(r["text_index"], r["sample"]) for r in a] == [(t, k) for t in range(2) for k in range(3)]
    assert all(r["joints"].shape == (9, 21, 3) and r["joints"].dtype == np.float32 for r in a)
    assert all(r["contact_prob"].shape == (9, 4) and (0 <= r["contact_prob"]).all()
               and (r["contact_prob"] <= 1).all() for r in a)
    b = G.generate_motions(WalkModel(), texts, samples=3, frames=9, seed=5, batch_size=4, progress=False)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x["joints"], y["joints"])
        np.testing.assert_array_equal(x["contact_prob"], y["contact_prob"])
    c = G.generate_motions(WalkModel(), texts, samples=3, frames=9, seed=6, batch_size=4, progress=False)
    assert not np.array_equal(a[0]["joints"], c[0]["joints"])
    # Rebuilt from features: starts at the origin, walks +z at 15 mm/frame plus noise on x.
    np.testing.assert_allclose(a[0]["joints"][:, 0, 2], 15.0 * np.arange(9), atol=1e-3)
    assert a[0]["joints"][0, 0, 0] == 0
    # fact 0: every sample the same
    d = G.generate_motions(WalkModel(), texts[:1], samples=2, frames=9, fact=0.0, progress=False)
    np.testing.assert_array_equal(d[0]["joints"], d[1]["joints"])


def test_write_generations_files_and_index(tmp_path):
    res = G.generate_motions(WalkModel(), ["a person walks", "jumps!"], samples=1, frames=5,
                             seed=1, progress=False)
    index = G.write_generations(res, tmp_path / "out", animation=True, progress=False)
    on_disk = json.loads((tmp_path / "out" / "index.json").read_text())
    assert on_disk == json.loads(json.dumps(index))
    assert len(on_disk["motions"]) == 2
    fmt = G.animation_format()
    for m, r in zip(on_disk["motions"], res):
        joints = np.load(tmp_path / "out" / m["joints"], allow_pickle=False)
        np.testing.assert_array_equal(joints, r["joints"])
        probs = np.load(tmp_path / "out" / m["contacts"], allow_pickle=False)
        np.testing.assert_array_equal(probs, r["contact_prob"])
        assert m["animation"].endswith("." + fmt) and (tmp_path / "out" / m["animation"]).stat().st_size > 0
    assert on_disk["motions"][1]["joints"] == "001_s0_jumps.joints.npy"
    assert not list((tmp_path / "out").glob(".*"))  # no temporary files left


def test_no_contacts_and_no_animation(tmp_path):
    res = G.generate_motions(WalkModel(contacts=False), ["walk"], samples=1, frames=4, progress=False)
    assert res[0]["contact_prob"] is None
    index = G.write_generations(res, tmp_path, animation=False, progress=False)
    assert set(index["motions"][0]) == {"text", "text_index", "sample", "frames", "joints"}


def test_a_rerun_into_the_same_folder_replaces_the_run_before(tmp_path):
    """Fewer samples and no clean-up the second time: the first run's files under the same
    names (sample 1, the raw motion, the animation) go; a file no index lists stays."""
    out = tmp_path / "out"
    first = G.generate_motions(WalkModel(), ["a person walks"], samples=2, frames=5, seed=1,
                               progress=False)
    for r in first:
        r["raw_joints"] = r["joints"] + 1.0  # as --clean-feet writes it
    G.write_generations(first, out, animation=True, progress=False)
    (out / "notes.txt").write_text("mine")
    second = G.generate_motions(WalkModel(), ["a person walks"], samples=1, frames=5, seed=2,
                                progress=False)
    index = G.write_generations(second, out, animation=False, progress=False)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["index.json", "notes.txt", index["motions"][0]["joints"], index["motions"][0]["contacts"]])
    np.testing.assert_array_equal(np.load(out / index["motions"][0]["joints"]), second[0]["joints"])


def test_a_split_rerun_replaces_the_sample_folder(tmp_path):
    """generate --split writes through replace_sample_folder: 3 samples, then 2 into the same
    folder leaves exactly the 2 (evaluate counts files); a folder of someone else's .npy
    files is refused."""
    from contactprep.io import InputError
    from contactprep.io.temos_samples import folder_layout, replace_sample_folder

    folder = tmp_path / "s"
    three = {k: [np.full((4, 21, 3), i, np.float32) for i in range(3)] for k in ("00001", "00002")}
    replace_sample_folder(folder, three, marker="samples.json")
    (folder / "samples.json").write_text("{}")
    two = {"00001": three["00001"][:2]}
    replace_sample_folder(folder, two, marker="samples.json")
    assert sorted(p.name for p in folder.glob("*.npy")) == ["00001_0.npy", "00001_1.npy"]
    assert folder_layout(folder, ["00001"]) == 2
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    np.save(theirs / "00001_0.npy", three["00001"][0])
    with pytest.raises(InputError, match="no samples.json: not a folder this command wrote"):
        replace_sample_folder(theirs, two, marker="samples.json")
    assert sorted(p.name for p in theirs.iterdir()) == ["00001_0.npy"]


def test_animation_draws_physical_metres_like_the_other_figures(tmp_path, monkeypatch):
    """The animation's "height (m)" axis is MMM units / 640, as plot-contacts and the GLB:
    a head 1037 MMM units up is drawn at 1.62 m, not at 1.04 m."""
    from matplotlib import animation

    from contactprep.skeletons import MMM_UNITS_PER_METRE

    drawn = {}

    class Capture:
        def __init__(self, fig, func, frames, **kw):
            drawn["fig"], drawn["func"] = fig, func

        def save(self, path, writer):
            open(path, "wb").close()

    monkeypatch.setattr(animation, "FuncAnimation", Capture)
    j = np.zeros((3, 21, 3))
    j[..., 1] = np.linspace(0.0, 1037.0, 21)  # the top joint at 1037 MMM units
    G.animate_skeleton(j, None, tmp_path / "a.gif")
    drawn["func"](0)
    tops = [max(line.get_data_3d()[2], default=0.0) for line in drawn["fig"].axes[0].lines]
    assert max(tops) == pytest.approx(1037.0 / MMM_UNITS_PER_METRE) == pytest.approx(1.6203, abs=1e-4)


def test_animate_skeleton_gif(tmp_path):
    from PIL import Image

    j = np.zeros((4, 21, 3))
    j[..., 1] = np.linspace(0, 1600, 21)
    j[..., 2] += 30 * np.arange(4)[:, None]
    probs = np.array([[1, 0, 1, 0]] * 4, dtype=float)
    path = G.animate_skeleton(j, probs, tmp_path / "walk.gif", fps=12.5, title="walk")
    with Image.open(path) as im:
        assert im.n_frames == 4
    with pytest.raises(ValueError):
        G.animate_skeleton(j, probs[:2], tmp_path / "bad.gif")
    with pytest.raises(ValueError):
        G.animate_skeleton(j, probs, tmp_path / "bad.avi")


def test_animate_skeleton_mp4(tmp_path, monkeypatch):
    """MP4 through matplotlib's ffmpeg writer; ffmpeg comes from imageio-ffmpeg (the [mp4]
    and [test] extras) when none is installed. The decoded file has one frame per pose."""
    import matplotlib

    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")  # in [test]: also counts frames
    # ffmpeg_available may point matplotlib at imageio-ffmpeg's binary: undone after the test.
    monkeypatch.setitem(matplotlib.rcParams, "animation.ffmpeg_path",
                        matplotlib.rcParams["animation.ffmpeg_path"])
    assert G.ffmpeg_available() and G.animation_format() == "mp4"
    j = np.zeros((6, 21, 3))
    j[..., 1] = np.linspace(0, 1600, 21)
    j[..., 2] += 30 * np.arange(6)[:, None]
    path = G.animate_skeleton(j, np.ones((6, 4)), tmp_path / "walk.mp4", fps=12.5)
    assert path.read_bytes()[4:8] == b"ftyp"  # an MP4 container
    n_frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(path))
    assert n_frames == 6 and seconds == pytest.approx(6 / 12.5, abs=0.05)
    assert not list(tmp_path.glob(".*tmp*"))  # written under a temporary name, then renamed


def test_mp4_without_ffmpeg_says_what_to_install(tmp_path, monkeypatch):
    from matplotlib import animation

    monkeypatch.setattr(animation.FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    assert G.animation_format() == "gif"
    j = np.zeros((2, 21, 3))
    with pytest.raises(RuntimeError, match=r"MP4 needs ffmpeg .*contactprep\[mp4\]"):
        G.animate_skeleton(j, None, tmp_path / "x.mp4")
    assert not (tmp_path / "x.mp4").exists()


def test_read_texts(tmp_path):
    p = tmp_path / "t.txt"
    p.write_text("a person walks\n\n  a person jumps \n")
    assert G.read_texts(p) == ["a person walks", "a person jumps"]
    (tmp_path / "e.txt").write_text("\n")
    with pytest.raises(G.InputError):
        G.read_texts(tmp_path / "e.txt")


def test_generate_cli_end_to_end(tmp_path):
    """A 2-step tiny model from the trainer, then `contactprep generate` twice."""
    from types import SimpleNamespace

    from click.testing import CliRunner

    from contactprep import train
    from contactprep.cli import main

    torch.set_num_threads(1)
    recs = {}
    for i, split in enumerate(["train"] * 3 + ["val"]):
        T = 100 + 8 * i
        j = np.zeros((T, 21, 3), np.float32)
        j[..., 1] = np.linspace(30, 1600, 21)
        j[..., 2] += 3.0 * np.arange(T)[:, None]
        recs[f"{i:05d}"] = SimpleNamespace(
            id=f"{i:05d}", mmm_joints=j, contacts=np.zeros((T, 4), np.uint8), texts=["a person walks"],
            foot_heights=np.zeros((T, 4), np.float32), attrs={"split": split, "discard": False})
    train.train(recs, tmp_path / "run", max_steps=1, batch_size=4, device="cpu", quiet=True,
                model_config=dict(latent_dim=16, ff_size=32, num_layers=1, num_heads=2))
    (tmp_path / "texts.txt").write_text("a person jumps\n")
    args = ["generate", "A person is walking backwards", "--texts", str(tmp_path / "texts.txt"),
            "--checkpoint", str(tmp_path / "run" / "best.pt"), "--samples", "2", "--seconds", "0.4",
            "--seed", "3", "--quiet"]
    r = CliRunner().invoke(main, args + ["--out", str(tmp_path / "a"), "--no-animation"])
    assert r.exit_code == 0, r.output
    index = json.loads((tmp_path / "a" / "index.json").read_text())
    assert [(m["text"], m["sample"], m["frames"]) for m in index["motions"]] == [
        ("A person is walking backwards", 0, 5), ("A person is walking backwards", 1, 5),
        ("a person jumps", 0, 5), ("a person jumps", 1, 5)]
    j0 = np.load(tmp_path / "a" / index["motions"][0]["joints"], allow_pickle=False)
    c0 = np.load(tmp_path / "a" / index["motions"][0]["contacts"], allow_pickle=False)
    assert j0.shape == (5, 21, 3) and c0.shape == (5, 4) and ((c0 >= 0) & (c0 <= 1)).all()
    # Same seed -> same motions; animations written this time.
    r2 = CliRunner().invoke(main, args + ["--out", str(tmp_path / "b")])
    assert r2.exit_code == 0, r2.output
    index_b = json.loads((tmp_path / "b" / "index.json").read_text())
    for ma, mb in zip(index["motions"], index_b["motions"]):
        np.testing.assert_array_equal(np.load(tmp_path / "a" / ma["joints"]), np.load(tmp_path / "b" / mb["joints"]))
        assert (tmp_path / "b" / mb["animation"]).stat().st_size > 0
    # --clean-feet: the same draws, cleaned; the raw motion beside them.
    r4 = CliRunner().invoke(main, args + ["--out", str(tmp_path / "c"), "--no-animation", "--clean-feet"])
    assert r4.exit_code == 0, r4.output
    index_c = json.loads((tmp_path / "c" / "index.json").read_text())
    assert index_c["config"]["clean_feet"] is True
    for ma, mc in zip(index["motions"], index_c["motions"]):
        np.testing.assert_array_equal(np.load(tmp_path / "a" / ma["joints"]),
                                      np.load(tmp_path / "c" / mc["raw_joints"]))
        assert set(mc["clean_feet"]) == {"slide_ratio", "bone_change"}
    # each line says what the clean-up did to that motion, as index.json records it
    lines = [ln for ln in r4.output.splitlines() if ln.startswith("[")]
    assert len(lines) == len(index_c["motions"])
    for ln, mc in zip(lines, index_c["motions"]):
        c = mc["clean_feet"]
        slide = "no contact to clean" if c["slide_ratio"] is None else \
            f"foot sliding {c['slide_ratio']:.2f}x the raw motion's"
        assert ln.endswith(f"(clean-up: {slide}; bones within {c['bone_change']:.1%})"), ln
    # --floor: each motion's floor as well, on its line and in index.json; the same draws
    r5 = CliRunner().invoke(main, args + ["--out", str(tmp_path / "d"), "--no-animation",
                                          "--clean-feet", "--floor"])
    assert r5.exit_code == 0, r5.output
    index_d = json.loads((tmp_path / "d" / "index.json").read_text())
    assert index_d["config"]["floor"] is True and index_c["config"]["floor"] is False
    lines = [ln for ln in r5.output.splitlines() if ln.startswith("[")]
    for ln, mc, md in zip(lines, index_c["motions"], index_d["motions"]):
        c = md["clean_feet"]
        assert {k: c[k] for k in mc["clean_feet"]} == mc["clean_feet"]
        if c["slide_ratio"] is not None:
            assert f"foot sliding {c['slide_ratio']:.2f}x the raw motion's, floor " \
                   f"{c['floor_ratio']:.2f}x ({c['grounded_floor_ratio']:.2f}x keeping the " \
                   f"feet down); bones" in ln, ln
    # --clean-feet is the fit (footfit.fit_clean_many on the raw draws), recorded as such;
    # --pinned: the same draws through cleanup.clean_feet; the hidden --fit of older scripts
    # asks for the default
    assert index_c["config"]["clean_feet_method"] == "fit"
    raws = [np.load(tmp_path / "c" / mc["raw_joints"]) for mc in index_c["motions"]]
    probs = [np.load(tmp_path / "c" / mc["contacts"]) for mc in index_c["motions"]]
    for mc, w in zip(index_c["motions"], fit_clean_many(raws, probs)):
        np.testing.assert_array_equal(np.load(tmp_path / "c" / mc["joints"]), w)
    r9 = CliRunner().invoke(main, args + ["--out", str(tmp_path / "f"), "--no-animation",
                                          "--clean-feet", "--pinned"])
    assert r9.exit_code == 0, r9.output
    index_f = json.loads((tmp_path / "f" / "index.json").read_text())
    assert index_f["config"]["clean_feet"] is True and index_f["config"]["clean_feet_method"] == "pin"
    for mc, mf, raw, prob in zip(index_c["motions"], index_f["motions"], raws, probs):
        np.testing.assert_array_equal(raw, np.load(tmp_path / "f" / mf["raw_joints"]))
        np.testing.assert_array_equal(np.load(tmp_path / "f" / mf["joints"]), clean_feet(raw, prob))
    r11 = CliRunner().invoke(main, args + ["--out", str(tmp_path / "g"), "--no-animation",
                                           "--clean-feet", "--fit"])
    assert r11.exit_code == 0, r11.output
    for mc, mg in zip(index_c["motions"], json.loads((tmp_path / "g" / "index.json").read_text())["motions"]):
        np.testing.assert_array_equal(np.load(tmp_path / "g" / mg["joints"]), np.load(tmp_path / "c" / mc["joints"]))
    for bad, says in ((["--pinned"], "--pinned is a way to clean the feet"),
                      (["--fit"], "--fit is a way to clean the feet"),
                      (["--clean-feet", "--pinned", "--fit"], "--pinned and --fit are two clean-ups")):
        r10 = CliRunner().invoke(main, args + ["--out", str(tmp_path / "e"), *bad])
        assert r10.exit_code == 2 and says in r10.output, r10.output
    for bad in (["--floor"], ["--floor", "--clean-feet", "--split", "gtest"]):
        r6 = CliRunner().invoke(main, args + ["--out", str(tmp_path / "e"), *bad])
        assert r6.exit_code == 2 and "--floor goes with --clean-feet and TEXTS" in r6.output
    for bad in (["--shards", str(tmp_path)], ["--protocol", "temos"]):  # not silently ignored
        r7 = CliRunner().invoke(main, args + ["--out", str(tmp_path / "e"), *bad])
        assert r7.exit_code == 2 and "they go with --split" in r7.output
    assert not (tmp_path / "e").exists()
    (tmp_path / "afile").write_text("")
    for mode in ([], ["--split", "test", "--shards", str(tmp_path)]):  # --out inside a file
        cmd = (args[:1] + args[4:6] + mode) if mode else args
        r8 = CliRunner().invoke(main, cmd + ["--out", str(tmp_path / "afile" / "sub")])
        assert r8.exit_code == 1 and r8.output.startswith("Error: cannot write ") \
            and "Not a directory" in r8.output, r8.output
    r3 = CliRunner().invoke(main, args[:1] + args[4:6])  # no TEXT at all
    assert r3.exit_code != 0 and "at least one TEXT" in r3.output


def test_clean_feet_keeps_the_draws_and_cleans_with_their_contacts(tmp_path):
    """clean_feet: "joints" is cleanup.clean_feet(raw, contacts) exactly, "raw_joints" is the
    motion drawn without the flag (same seed), written as NAME.raw_joints.npy beside
    NAME.joints.npy; a model without a contact head is refused with the reason."""
    from contactprep.cleanup import clean_feet, cleanup_effect, contact_weighted_speed, slide_floor

    kw = dict(samples=2, frames=12, seed=4, progress=False)
    plain = G.generate_motions(WalkModel(), ["a person walks"], **kw)
    clean = G.generate_motions(WalkModel(), ["a person walks"], clean_feet=True, **kw)
    for a, b in zip(plain, clean):
        np.testing.assert_array_equal(b["raw_joints"], a["joints"])
        np.testing.assert_array_equal(b["contact_prob"], a["contact_prob"])
        np.testing.assert_array_equal(b["joints"], clean_feet(a["joints"], a["contact_prob"]))
        assert b["clean_feet"] == cleanup_effect(b["raw_joints"], b["joints"], b["contact_prob"])
    index = G.write_generations(clean, tmp_path, animation=False, progress=False)
    m = index["motions"][1]
    np.testing.assert_array_equal(np.load(tmp_path / m["raw_joints"]), clean[1]["raw_joints"])
    np.testing.assert_array_equal(np.load(tmp_path / m["joints"]), clean[1]["joints"])
    assert m["joints"].endswith(".joints.npy") and m["raw_joints"].endswith(".raw_joints.npy")
    assert m["clean_feet"] == {k: round(v, 6) for k, v in clean[1]["clean_feet"].items()}
    with pytest.raises(ValueError, match="no contact head"):
        G.generate_motions(WalkModel(contacts=False), ["a person walks"], clean_feet=True, **kw)
    # floor: the same motions, and each one's floor is cleanup.slide_floor's ratio exactly
    floored = G.generate_motions(WalkModel(), ["a person walks"], clean_feet=True, floor=True, **kw)
    for a, b in zip(clean, floored):
        np.testing.assert_array_equal(b["joints"], a["joints"])
        assert {k: b["clean_feet"][k] for k in a["clean_feet"]} == a["clean_feet"]
        raw, p = b["raw_joints"], b["contact_prob"]
        c = b["clean_feet"]
        assert c["floor_ratio"] == slide_floor(raw, p).sum() / contact_weighted_speed(raw, p).sum()
        assert c["grounded_floor_ratio"] == (slide_floor(raw, p, ceiling=True).sum()
                                             / contact_weighted_speed(raw, p).sum())
        assert 0 <= c["floor_ratio"] <= min(c["slide_ratio"], c["grounded_floor_ratio"]) + 1e-9
    with pytest.raises(ValueError, match="floor needs clean_feet"):
        G.generate_motions(WalkModel(), ["a person walks"], floor=True, **kw)
    # "fit": the same draws through footfit.fit_clean; "pin" is True's clean-up
    fitted = G.generate_motions(WalkModel(), ["a person walks"], clean_feet="fit", **kw)
    pinned = G.generate_motions(WalkModel(), ["a person walks"], clean_feet="pin", **kw)
    want = fit_clean_many([a["raw_joints"] for a in clean], [a["contact_prob"] for a in clean])
    for a, b, c, w in zip(clean, fitted, pinned, want):
        np.testing.assert_array_equal(b["raw_joints"], a["raw_joints"])
        np.testing.assert_array_equal(b["joints"], w)
        # one at a time: the same motion, to rounding
        np.testing.assert_allclose(b["joints"], fit_clean(a["raw_joints"], a["contact_prob"]), atol=0.05)
        np.testing.assert_array_equal(c["joints"], a["joints"])
    with pytest.raises(ValueError, match="clean_feet must be True, False or one of pin, fit"):
        G.generate_motions(WalkModel(), ["a person walks"], clean_feet="median", **kw)


# ---------------------------------------------------------------- edges a wrong version passed (generate)
def test_seconds_round_to_the_nearest_frame():
    # 1.1 s at 12.5 fps is 13.75 frames: 14, not 13; 0.9 s is 11.25: 11.
    assert G.frames_for(seconds=1.1) == 14
    assert G.frames_for(seconds=0.9) == 11


def test_the_samples_of_one_batch_are_different_draws():
    res = G.generate_motions(WalkModel(), ["a person walks"], samples=3, frames=6, seed=0,
                             batch_size=8, progress=False)
    x = [r["joints"] for r in res]
    assert not np.array_equal(x[0], x[1]) and not np.array_equal(x[1], x[2])
    assert not np.array_equal(x[0], x[2])
    p = [r["contact_prob"] for r in res]
    assert not np.array_equal(p[0], p[1])


class ModeModel(WalkModel, torch.nn.Module):
    """WalkModel as a module that records whether it was in training mode when sampled."""

    def __init__(self):
        torch.nn.Module.__init__(self)
        WalkModel.__init__(self)
        self.modes = []

    def sample(self, *a, **kw):
        self.modes.append(self.training)
        return WalkModel.sample(self, *a, **kw)


def test_a_model_left_in_training_mode_is_sampled_in_eval_mode():
    m = ModeModel().train()
    G.generate_motions(m, ["a person walks"], samples=2, frames=4, batch_size=1, progress=False)
    assert m.modes == [False, False]


def test_a_nan_clean_up_effect_is_written_as_null(tmp_path):
    res = G.generate_motions(WalkModel(), ["a person walks"], samples=1, frames=4, progress=False)
    res[0]["clean_feet"] = {"slide_ratio": float("nan"), "max_bone_change": 0.12345678}
    G.write_generations(res, tmp_path, animation=False, progress=False)

    def refuse(c):
        raise AssertionError(f"index.json is not strict JSON: {c}")

    index = json.loads((tmp_path / "index.json").read_text(), parse_constant=refuse)
    assert index["motions"][0]["clean_feet"] == {"slide_ratio": None, "max_bone_change": 0.123457}


def test_a_rerun_removes_only_plain_names_the_index_lists(tmp_path):
    res = G.generate_motions(WalkModel(), ["a person walks"], samples=1, frames=4, progress=False)
    G.write_generations(res, tmp_path, animation=False, progress=False)
    index = json.loads((tmp_path / "index.json").read_text())
    index["motions"].append({"joints": "elsewhere/mine.npy", "raw_joints": "../mine2.npy"})
    (tmp_path / "index.json").write_text(json.dumps(index))
    (tmp_path / "mine.npy").write_bytes(b"user's")
    (tmp_path / "mine2.npy").write_bytes(b"user's")
    G.write_generations(res, tmp_path, animation=False, progress=False)
    assert (tmp_path / "mine.npy").read_bytes() == b"user's"
    assert (tmp_path / "mine2.npy").read_bytes() == b"user's"


def test_a_long_sentence_still_gives_short_file_names(tmp_path):
    text = "a person walks forward slowly and then " * 10  # 390 characters
    res = G.generate_motions(WalkModel(), [text], samples=1, frames=4, progress=False)
    index = G.write_generations(res, tmp_path, animation=False, progress=False)
    name = index["motions"][0]["joints"]
    # NNN_sK_ + a slug of at most 40 characters + .joints.npy
    assert name.startswith("000_s0_a-person-walks-forward") and len(name) <= 7 + 40 + len(".joints.npy")
    assert (tmp_path / name).is_file()


def test_a_checkpoint_config_does_not_set_the_frame_rate(tmp_path, monkeypatch):
    # The model's frames are MODEL_FPS whatever its config holds: an "fps" key there once
    # set --seconds' frame count and the index's rate while the clean-up ran at 12.5 fps.
    import contactprep.model.checkpoint as ck

    monkeypatch.setattr(ck, "load_checkpoint",
                        lambda path, device="cpu": (WalkModel(), {"config": {"fps": 25.0}}))
    index = G.generate_from_checkpoint(tmp_path / "c.pt", ["a person walks"], tmp_path / "g",
                                       samples=1, seconds=2.0, animation=False, progress=False,
                                       clean_feet="pin")
    assert index["fps"] == 12.5 and index["config"]["frames"] == 25
    assert np.load(tmp_path / "g" / index["motions"][0]["joints"]).shape == (25, 21, 3)


def test_the_library_defaults_are_the_commands():
    """A notebook that calls the library with its defaults gets what `contactprep generate`
    gives with its own, and a split's sample folder is what `evaluate` scores by default."""
    import inspect

    import click

    from contactprep.cli.generate import command
    from contactprep.evaluate import evaluate_checkpoint

    ctx = click.Context(command)
    cli = {p.name: p.get_default(ctx) for p in command.params}
    for fn in (G.generate_motions, G.generate_from_checkpoint):
        kw = inspect.signature(fn).parameters
        for k in ("samples", "fact", "seed", "batch_size", "clean_feet"):
            assert kw[k].default == cli[k], (fn.__name__, k)
    assert inspect.signature(G.generate_motions).parameters["frames"].default == G.frames_for()
    checkpoint_kw = inspect.signature(G.generate_from_checkpoint).parameters
    assert checkpoint_kw["animation"].default is (not cli["no_animation"])
    assert checkpoint_kw["floor"].default is cli["floor"] is False
    assert inspect.signature(G.write_generations).parameters["animation"].default is True
    split_kw = inspect.signature(G.generate_split_samples).parameters
    eval_kw = inspect.signature(evaluate_checkpoint).parameters
    for k in ("split", "samples", "fact", "seed", "batch_size", "clean_feet"):
        assert split_kw[k].default == eval_kw[k].default, k


@pytest.mark.parametrize("bad", [{"samples": 0}, {"batch_size": 0}])
def test_no_samples_or_an_empty_batch_is_refused(bad):
    with pytest.raises(ValueError, match="samples and batch_size must be >= 1"):
        G.generate_motions(WalkModel(), ["a person walks"], frames=4, progress=False, **bad)


def test_write_generations_makes_its_folder_and_records_no_checkpoint_as_null(tmp_path):
    res = G.generate_motions(WalkModel(), ["a person walks"], samples=1, frames=4, progress=False)
    out = tmp_path / "a" / "b"  # neither exists yet
    index = G.write_generations(res, out, animation=False, progress=False)
    on_disk = json.loads((out / "index.json").read_text())
    assert on_disk["checkpoint"] is None and index["checkpoint"] is None and on_disk["config"] == {}
    assert (out / index["motions"][0]["joints"]).is_file()


def test_a_rerun_after_a_listed_file_was_deleted_still_writes(tmp_path):
    """The run before listed a file the user has since removed: replacing that run must not
    fail on it."""
    first = G.generate_motions(WalkModel(), ["a person walks"], samples=2, frames=4, progress=False)
    index = G.write_generations(first, tmp_path, animation=False, progress=False)
    (tmp_path / index["motions"][1]["joints"]).unlink()
    again = G.write_generations(first[:1], tmp_path, animation=False, progress=False)
    assert (tmp_path / again["motions"][0]["joints"]).is_file()
    assert not (tmp_path / index["motions"][1]["contacts"]).exists()


def test_a_checkpoint_config_caps_the_frames(tmp_path, monkeypatch):
    import contactprep.model.checkpoint as ck

    monkeypatch.setattr(ck, "load_checkpoint",
                        lambda path, device="cpu": (WalkModel(), {"config": {"max_frames": 30}}))
    with pytest.raises(ValueError, match=r"^31 frames \(2.48 s\) is more than the model's 30 \(2.4 s at 12.5 fps\)$"):
        G.generate_from_checkpoint(tmp_path / "c.pt", ["a person walks"], tmp_path / "g", frames=31,
                                   animation=False, progress=False)
    index = G.generate_from_checkpoint(tmp_path / "c.pt", ["a person walks"], tmp_path / "g", frames=30,
                                       samples=1, animation=False, progress=False)
    assert index["config"]["frames"] == 30
