"""Figure 4 (contact plots) and the GLB export: plotted arrays are the shard's; files written."""
import json
import struct
import sys
import types

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.colors import to_hex
from matplotlib.markers import MarkerStyle

from contactprep import plots
from contactprep.cleanup import clean_feet
from contactprep.cli.plot_contacts import command as plot_cli
from contactprep.io import InputError
from contactprep.skeletons import FOOT_JOINTS, FOOT_LABELS, FOOT_MMM_INDICES, MMM_UNITS_PER_METRE


def make_record(ident="00007", T=120, seed=0, texts=("a person walks forward", "someone walks")):
    rng = np.random.default_rng(seed)
    joints = rng.normal(0, 300, size=(T, 21, 3)).astype(np.float32)
    heights = rng.uniform(0, 0.3, size=(T, 4)).astype(np.float32)
    contacts = (heights < 0.08).astype(np.uint8)
    return types.SimpleNamespace(id=ident, mmm_joints=joints, contacts=contacts,
                                 foot_heights=heights, texts=list(texts), n_frames=T,
                                 attrs={"amass_fps": 120.0, "n_frames": T})


def standing_joints(T=30, walk_mm_per_frame=15.0):
    """(T, 21, 3) crude MMM skeleton, mm, y up, feet 20-30 mm above y=0, walking along z."""
    rest = np.array([[0, 900, 0], [0, 1050, 0], [0, 1250, 0], [0, 1450, 0], [0, 1600, 0],
                     [-180, 1400, 0], [-200, 1130, 0], [-210, 870, 0],
                     [180, 1400, 0], [200, 1130, 0], [210, 870, 0],
                     [-100, 900, 0], [-100, 480, 0], [-100, 80, 0], [-100, 30, -50], [-100, 20, 120],
                     [100, 900, 0], [100, 480, 0], [100, 80, 0], [100, 30, -50], [100, 20, 120]],
                    dtype=np.float64)
    j = np.repeat(rest[None], T, axis=0)
    j[:, :, 2] += np.arange(T)[:, None] * walk_mm_per_frame
    return j.astype(np.float32)


# ----------------------------------------------------------------- plotted arrays

def test_plot_data_equals_record_arrays():
    rec = make_record(T=57)
    d = plots.contact_plot_data(rec)
    np.testing.assert_array_equal(d["heights"], rec.foot_heights)
    np.testing.assert_array_equal(d["contacts"], rec.contacts.astype(bool))
    assert d["contacts"].dtype == bool
    np.testing.assert_allclose(d["times"], np.arange(57) / 100.0)  # KIT-ML timeline
    assert d["times"].shape == (57,) and d["heights"].shape == (57, 4)
    assert d["title"] == "a person walks forward"
    assert d["id"] == "00007"
    assert tuple(d["joints"]) == FOOT_JOINTS and tuple(d["labels"]) == FOOT_LABELS
    assert d["labels"] == ("left heel", "right heel", "left toe", "right toe")


def test_plot_data_equals_arrays_read_back_from_a_shard(tmp_path):
    from contactprep import open_shards
    from contactprep.io.shards import write_shard

    recs = [make_record(ident=f"0001{i}", T=40 + i, seed=i) for i in range(2)]
    for r in recs:
        r.attrs = {"amass_path": f"KIT/x/{r.id}_poses.npz", "amass_fps": 100.0,
                   "amass_frames": r.n_frames, "n_frames": r.n_frames, "floor_height": 0.01,
                   "discard": False, "split": "train", "gtest": False, "status": "matched"}
    write_shard(tmp_path / "shard-00000.h5", recs, {"preset": "humor"})
    shard = open_shards(tmp_path)
    for r in recs:
        d = plots.contact_plot_data(shard[r.id])
        np.testing.assert_array_equal(d["heights"], r.foot_heights)
        np.testing.assert_array_equal(d["contacts"], r.contacts.astype(bool))
        np.testing.assert_allclose(d["times"], np.arange(r.n_frames) / 100.0)
        assert d["title"] == r.texts[0] and d["id"] == r.id


def test_plot_data_fps_and_missing_description():
    rec = make_record(T=10, texts=())
    d = plots.contact_plot_data(rec, fps=12.5)
    np.testing.assert_allclose(d["times"], np.arange(10) * 0.08)
    assert d["title"] == "(no description)"
    rec.attrs = {"dataset": "humanml3d", "fps": 20.0}  # a HumanML3D record: its own 20 fps
    np.testing.assert_allclose(plots.contact_plot_data(rec)["times"], np.arange(10) * 0.05)
    np.testing.assert_allclose(plots.contact_plot_data(rec, fps=12.5)["times"], np.arange(10) * 0.08)
    # its channels are SMPL joints 7, 8, 10, 11: ankles and toes, not MMM heels
    d = plots.contact_plot_data(rec)
    assert d["labels"] == ("left ankle", "right ankle", "left toe", "right toe")
    assert d["joints"] == ("SMPL 7", "SMPL 8", "SMPL 10", "SMPL 11")
    rec.attrs = {}
    assert plots.contact_plot_data(rec)["labels"][:2] == ("left heel", "right heel")


def test_plot_data_rejects_inconsistent_record():
    rec = make_record(T=10)
    rec.contacts = rec.contacts[:9]
    with pytest.raises(ValueError, match="contacts has shape"):
        plots.contact_plot_data(rec)
    rec = make_record(T=10)
    rec.foot_heights = rec.foot_heights[:, :3]
    with pytest.raises(ValueError, match="expected \\(T, 4\\)"):
        plots.contact_plot_data(rec)
    with pytest.raises(ValueError, match="fps"):
        plots.contact_plot_data(make_record(), fps=0)


def test_heights_from_generated_joints_floor_is_lowest_foot_sample():
    j = standing_joints(T=5).astype(np.float64)
    j[3, 15, 1] = -64.0  # left toe dips 64 mm below y=0 on frame 3: that is the floor
    j[:, 0, 1] = -5000.0  # a non-foot joint below never moves the floor
    heights, floor = plots.foot_heights_from_joints(j)
    assert floor == pytest.approx(-64.0 / MMM_UNITS_PER_METRE)
    expected = (j[:, list(FOOT_MMM_INDICES), 1] + 64.0) / MMM_UNITS_PER_METRE
    np.testing.assert_allclose(heights, expected)
    assert heights.shape == (5, 4) and heights.min() == 0.0
    # FOOT_JOINTS order: LMrot (14), RMrot (19), LF (15), RF (20)
    assert heights[0, 0] == pytest.approx((30 + 64) / MMM_UNITS_PER_METRE)
    assert heights[0, 2] == pytest.approx((20 + 64) / MMM_UNITS_PER_METRE)


def test_motion_plot_data_thresholds_at_half():
    j = standing_joints(T=4)
    probs = np.array([[0.5, 0.49999, 1.0, 0.0]] * 4)
    d = plots.motion_plot_data(j, probs, title="walk")
    np.testing.assert_array_equal(d["contacts"], np.array([[True, False, True, False]] * 4))
    np.testing.assert_allclose(d["times"], np.arange(4) / 12.5)  # generated motions: 12.5 fps
    assert d["title"] == "walk"
    assert not plots.motion_plot_data(j, None)["contacts"].any()
    with pytest.raises(ValueError, match="contact probabilities have shape"):
        plots.motion_plot_data(j, probs[:3])
    with pytest.raises(ValueError, match="expected \\(T, 21, 3\\)"):
        plots.motion_plot_data(j[:, :20], None)


def test_load_motion_npy_errors_name_the_file(tmp_path):
    jp, cp = tmp_path / "joints.npy", tmp_path / "contacts.npy"
    np.save(jp, standing_joints(T=6))
    np.save(cp, np.zeros((5, 4)))
    with pytest.raises(InputError, match="contacts.npy.*expected \\(6, 4\\)"):
        plots.load_motion_npy(jp, cp)
    with pytest.raises(InputError, match="missing.npy: file not found"):
        plots.load_motion_npy(tmp_path / "missing.npy")
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    with pytest.raises(InputError, match="bad.npy"):
        plots.load_motion_npy(tmp_path / "bad.npy")


def test_pick_ids_is_repeatable_distinct_and_sorted():
    ids = [f"{i:05d}" for i in range(50)]
    a = plots.pick_ids(ids, 7, seed=3)
    assert a == plots.pick_ids(list(reversed(ids)), 7, seed=3)  # index order does not matter
    assert len(set(a)) == 7 and set(a) <= set(ids) and a == sorted(a)
    assert plots.pick_ids(ids, 7, seed=4) != a
    assert plots.pick_ids(ids[:3], 10) == ids[:3]


# ----------------------------------------------------------------- figures

MAGIC = {".png": b"\x89PNG\r\n\x1a\n", ".pdf": b"%PDF", ".svg": b"<?xml"}


@pytest.mark.parametrize("ext,layout", [(".png", "panels"), (".svg", "overlay"), (".pdf", "panels")])
def test_plot_contacts_writes_format_by_extension(tmp_path, ext, layout):
    out = plots.plot_contacts(make_record(), tmp_path / "sub" / f"fig{ext}", layout=layout)
    data = out.read_bytes()
    assert out == tmp_path / "sub" / f"fig{ext}"
    assert data.startswith(MAGIC[ext]) and len(data) > 5000
    assert [p.name for p in out.parent.iterdir()] == [f"fig{ext}"]  # no temporary left behind


def test_plot_contacts_grid_of_records_and_prepared_dicts(tmp_path):
    items = [make_record(ident=f"{i:05d}", seed=i) for i in range(3)]
    items.append(plots.motion_plot_data(standing_joints(), np.full((30, 4), 0.7), title="gen"))
    out = plots.plot_contacts(items, tmp_path / "grid.png", layout="overlay")
    assert out.read_bytes().startswith(MAGIC[".png"])


def test_plot_contacts_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown figure format '.jpg'"):
        plots.plot_contacts(make_record(), tmp_path / "f.jpg")
    with pytest.raises(ValueError, match="layout"):
        plots.plot_contacts(make_record(), tmp_path / "f.png", layout="stacked")
    with pytest.raises(ValueError, match="no records"):
        plots.plot_contacts([], tmp_path / "f.png")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------- GLB

def test_parse_frames():
    assert plots.parse_frames(None, 10).tolist() == [0]
    assert plots.parse_frames("3", 10).tolist() == [3]
    assert plots.parse_frames("-1", 10).tolist() == [9]
    assert plots.parse_frames("2:8:3", 10).tolist() == [2, 5]
    assert plots.parse_frames(":3", 10).tolist() == [0, 1, 2]
    assert plots.parse_frames([1, 4], 10).tolist() == [1, 4]
    for bad in ("10", "5:5", "a:b", "1:2:3:4"):
        with pytest.raises(ValueError):
            plots.parse_frames(bad, 10)


def test_export_glb_round_trip(tmp_path):
    trimesh = pytest.importorskip("trimesh", reason="GLB export is the optional [glb] extra")
    j = standing_joints(T=30)
    c = np.zeros((30, 4), dtype=np.uint8)
    c[:10, [0, 2]] = 1  # left heel and toe in contact on frames 0-9
    out = plots.export_glb(j, c, tmp_path / "v.glb", frames="0:30:10")
    assert out.read_bytes()[:4] == b"glTF"
    scene = trimesh.load(out)
    names = set(scene.geometry)
    assert {"frame00000_bones", "frame00010_bones", "frame00020_bones", "floor"} <= names
    assert "frame00000_feet_contact" in names and "frame00010_feet_contact" not in names
    red = list(scene.geometry["frame00000_feet_contact"].visual.material.baseColorFactor[:3])
    blue = list(scene.geometry["frame00010_feet_free"].visual.material.baseColorFactor[:3])
    assert red == [0xD6, 0x27, 0x28] and blue == [0x1F, 0x77, 0xB4]
    # the floor lies at the lowest foot joint: 20 mm -> metres, y up
    floor = scene.geometry["floor"].vertices
    np.testing.assert_allclose(floor[:, 1], 20.0 / MMM_UNITS_PER_METRE, rtol=1e-6)
    # the head joint (1600 mm) is on top: the scene is metres, y up, like glTF
    assert scene.bounds[1][1] > 1600 / MMM_UNITS_PER_METRE
    with pytest.raises(ValueError, match="at most"):
        plots.export_glb(j[[0] * 201], None, tmp_path / "big.glb", frames=":")
    with pytest.raises(ValueError, match=".glb"):
        plots.export_glb(j, c, tmp_path / "v.gltf")


def test_export_glb_without_trimesh_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "trimesh", None)  # makes `import trimesh` fail
    with pytest.raises(ImportError, match=r"pip install 'contactprep\[glb\]'"):
        plots.export_glb(standing_joints(), None, tmp_path / "v.glb")


# ----------------------------------------------------------------- CLI

def test_cli_npy_figure_and_glb(tmp_path):
    jp, cp = tmp_path / "joints.npy", tmp_path / "contacts.npy"
    np.save(jp, standing_joints(T=25))
    np.save(cp, np.tile([0.9, 0.1, 0.6, 0.2], (25, 1)))
    args = ["--npy", str(jp), "--contacts", str(cp), "--out", str(tmp_path / "g.svg")]
    if _has_trimesh():
        args += ["--glb", str(tmp_path / "g.glb"), "--frames", "0:25:12"]
    res = CliRunner().invoke(plot_cli, args)
    assert res.exit_code == 0, res.output
    assert (tmp_path / "g.svg").stat().st_size > 5000
    assert f"figure: {tmp_path / 'g.svg'}" in res.output
    if "--glb" in args:
        assert (tmp_path / "g.glb").read_bytes()[:4] == b"glTF"


def test_cli_shards_ids_and_grid(tmp_path, monkeypatch):
    import contactprep

    records = {f"{i:05d}": make_record(ident=f"{i:05d}", seed=i) for i in range(6)}
    seen = []

    def fake_open_shards(path):
        seen.append(path)
        return records

    monkeypatch.setitem(vars(contactprep), "open_shards", fake_open_shards)
    runner = CliRunner()
    res = runner.invoke(plot_cli, ["--shards", str(tmp_path), "--id", "00002", "--id", "00004",
                                   "--out", str(tmp_path / "two.png")])
    assert res.exit_code == 0, res.output
    assert "plotting 2 motion(s): 00002, 00004" in res.output
    assert (tmp_path / "two.png").stat().st_size > 5000
    res = runner.invoke(plot_cli, ["--shards", str(tmp_path), "--grid", "4", "--seed", "1",
                                   "--out", str(tmp_path / "grid.pdf")])
    assert res.exit_code == 0, res.output
    assert seen == [tmp_path, tmp_path]
    picked = plots.pick_ids(records, 4, seed=1)
    assert f"plotting 4 motion(s): {', '.join(picked)}" in res.output
    res = runner.invoke(plot_cli, ["--shards", str(tmp_path), "--id", "99999"])
    assert res.exit_code != 0 and "no labelled motion with id 99999" in res.output
    res = runner.invoke(plot_cli, ["--shards", str(tmp_path)])
    assert res.exit_code == 2 and "--id ID" in res.output
    res = runner.invoke(plot_cli, ["--id", "00001"])
    assert res.exit_code == 2 and "either --shards" in res.output
    n_opened = len(seen)
    res = runner.invoke(plot_cli, ["--shards", str(tmp_path), "--id", "00002", "--out", "f.jpg"])
    assert res.exit_code == 1 and "unknown figure format '.jpg'" in res.output
    res = runner.invoke(plot_cli, ["--shards", str(tmp_path), "--id", "00002", "--glb", "v.gltf"])
    assert res.exit_code == 1 and "must end in .glb" in res.output
    assert len(seen) == n_opened  # refused before opening the shards


def _has_trimesh():
    try:
        import trimesh  # noqa: F401
    except ImportError:
        return False
    return True


# ----------------------------------------------------------------- clean-up figure

def _sliding_generated(T=30):
    """A bent-leg skeleton walking along z whose left foot slides while predicted planted."""
    from test_cleanup import sliding_motion

    return sliding_motion(T=T)


def test_clean_feet_figure_axes_lines_and_data(tmp_path):
    from matplotlib.colors import to_hex

    from contactprep.cleanup import clean_feet, foot_speeds

    j, p = _sliding_generated()
    fig = plots.clean_feet_figure(j, p, title="walk")
    axes = fig.axes
    assert len(axes) == 4
    assert [a.get_title() for a in axes[:2]] == ["before clean-up", "after clean-up"]
    assert axes[0].get_ylabel() == "height above floor (m)" and axes[2].get_ylabel() == "speed (m/s)"
    cleaned = clean_feet(j, p)
    _, floor = plots.foot_heights_from_joints(j)
    expected = [j[:, list(FOOT_MMM_INDICES), 1] / MMM_UNITS_PER_METRE - floor,
                cleaned[:, list(FOOT_MMM_INDICES), 1] / MMM_UNITS_PER_METRE - floor,
                foot_speeds(j) / MMM_UNITS_PER_METRE, foot_speeds(cleaned) / MMM_UNITS_PER_METRE]
    colours = np.where(p >= 0.5, plots.CONTACT_COLOUR, plots.FREE_COLOUR)
    for ax, values in zip(axes, expected):   # row-major: heights before, after; speeds ...
        traces = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == len(j)]
        assert len(traces) == 4 and len(ax.collections) == 4
        for k in range(4):
            np.testing.assert_allclose(traces[k].get_ydata(), values[:, k])
            np.testing.assert_allclose(ax.collections[k].get_offsets()[:, 1], values[:, k])
            faces = [to_hex(c) for c in ax.collections[k].get_facecolors()]
            assert faces == list(colours[:, k])
    # after clean-up the planted left foot is still inside its segment; the raw one slides
    assert expected[3][9:21, [0, 2]].max() < 1e-9 < expected[2][9:21, [0, 2]].min()
    speed_notes = [t.get_text() for ax in axes[2:] for t in ax.texts]
    assert all(n.startswith("contact-weighted speed ") for n in speed_notes) and len(speed_notes) == 2
    out = plots.plot_clean_feet(j, p, tmp_path / "clean.png")
    assert out.read_bytes().startswith(MAGIC[".png"])
    with pytest.raises(ValueError, match="contact probabilities have shape"):
        plots.clean_feet_figure(j, p[:, :3])


def test_cli_clean_feet_figure(tmp_path):
    j, p = _sliding_generated()
    jp, cp = tmp_path / "m.joints.npy", tmp_path / "m.contacts.npy"
    np.save(jp, j.astype(np.float32))
    np.save(cp, p.astype(np.float32))
    out = tmp_path / "fig.png"
    res = CliRunner().invoke(plot_cli, ["--npy", str(jp), "--contacts", str(cp), "--clean-feet",
                                        "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert f"figure: {out}" in res.output and out.read_bytes().startswith(MAGIC[".png"])
    res = CliRunner().invoke(plot_cli, ["--npy", str(jp), "--clean-feet", "--out", str(out)])
    assert res.exit_code == 2 and "--clean-feet needs --contacts" in res.output
    res = CliRunner().invoke(plot_cli, ["--shards", str(tmp_path), "--id", "1", "--clean-feet"])
    assert res.exit_code == 2 and "go with --npy" in res.output


def test_plot_contacts_refuses_options_that_would_do_nothing(tmp_path):
    from click.testing import CliRunner

    from contactprep.cli import main

    base = ["plot-contacts", "--shards", str(tmp_path), "--id", "00001", "--out", str(tmp_path / "c.png")]
    for extra, says in ((["--frames", "0:10"], "--frames without --glb"),
                        (["--spread", "2"], "--spread without --glb"),
                        (["--seed", "3"], "--seed without --grid")):
        r = CliRunner().invoke(main, base + extra)
        assert r.exit_code == 2 and "would do nothing" in r.output and says in r.output, r.output


# ---------------------------------------------------------------- edges a wrong version passed (plots)
RED, BLUE = "#d62728", "#1f77b4"
U = 480.0 / 0.75  # MMM units per metre (640)

# Five frames at 20 fps; per-joint contact shares 60 / 40 / 20 / 80 %.
HEIGHTS = np.array([[0.00, 0.10, 0.20, 0.40],
                    [0.01, 0.11, 0.21, 0.30],
                    [0.02, 0.12, 0.22, 0.20],
                    [0.03, 0.13, 0.23, 0.10],
                    [0.04, 0.14, 0.24, 0.00]])
CONTACTS = np.array([[1, 0, 0, 1],
                     [1, 1, 0, 1],
                     [1, 1, 0, 1],
                     [0, 0, 0, 1],
                     [0, 0, 1, 0]], dtype=np.uint8)


def _record(dataset=None):
    attrs = {"fps": 20.0} if dataset is None else {"fps": 20.0, "dataset": dataset}
    return types.SimpleNamespace(id="00042", contacts=CONTACTS, foot_heights=HEIGHTS,
                                 texts=["a person walks"], attrs=attrs)


@pytest.fixture
def drawn(monkeypatch):
    """The figures plot_contacts builds, kept instead of saved (nothing is written)."""
    figs = []

    def keep(fig, out_path, fmt, dpi):
        figs.append(fig)
        return out_path

    monkeypatch.setattr(plots, "_save_figure", keep)
    return figs


def _colours(collection):
    return [to_hex(c) for c in collection.get_facecolors()]


def _hand_colours(k):
    return [RED if c else BLUE for c in CONTACTS[:, k]]


# ------------------------------------------------------------------------ Figure 4
def test_each_panel_draws_its_own_joint_red_in_contact_with_its_share_and_label(drawn, tmp_path):
    """Catches: colours swapped, contacts a frame late, a panel coloured by another joint's
    contacts, joint labels permuted, the share printed as "not in contact"."""
    plots.plot_contacts(_record(), tmp_path / "f.png")
    (cell,) = drawn[0].subfigs
    axes = cell.axes
    assert len(axes) == 4
    labels = ["left heel\n(LMrot)", "right heel\n(RMrot)", "left toe\n(LF)", "right toe\n(RF)"]
    shares = ["60% in contact", "40% in contact", "20% in contact", "80% in contact"]
    for k, ax in enumerate(axes):
        (dots,) = ax.collections
        np.testing.assert_allclose(dots.get_offsets(), np.c_[np.arange(5) * 0.05, HEIGHTS[:, k]])
        assert _colours(dots) == _hand_colours(k)
        assert ax.get_ylabel() == labels[k]
        assert [t.get_text() for t in ax.texts] == [shares[k]]


def test_a_grid_s_titles_lead_with_the_id_a_single_figure_s_do_not(drawn, tmp_path):
    """Catches the id left out of a grid cell's title (the way to find the motion again)."""
    plots.plot_contacts([_record(), _record()], tmp_path / "g.png")
    plots.plot_contacts(_record(), tmp_path / "f.png")
    grid, single = drawn
    assert [c.get_suptitle() for c in grid.subfigs[:2]] == ["00042: \u201ca person walks\u201d"] * 2
    assert single.subfigs[0].get_suptitle() == "\u201ca person walks\u201d"


def test_the_height_axis_shows_every_sample_with_a_band_above(drawn, tmp_path):
    """Catches a y range that cuts the top samples off (lo - 4 %, hi + 25 % of the span)."""
    plots.plot_contacts(_record(), tmp_path / "f.png")
    # heights span 0 .. 0.40 m: (0 - 0.016, 0.40 + 0.10)
    for ax in drawn[0].subfigs[0].axes:
        assert ax.get_ylim() == pytest.approx((-0.016, 0.5))


def test_overlay_marks_each_joint_with_the_legend_s_marker_and_labels(drawn, tmp_path):
    """Catches: one marker for all joints, MMM labels in a HumanML3D legend, heights
    rescaled in the overlay panel."""
    plots.plot_contacts(_record("humanml3d"), tmp_path / "f.svg", layout="overlay")
    (ax,) = drawn[0].subfigs[0].axes
    assert len(ax.collections) == 4
    for k, (dots, m) in enumerate(zip(ax.collections, "os^v")):
        np.testing.assert_allclose(dots.get_offsets()[:, 1], HEIGHTS[:, k])
        assert _colours(dots) == _hand_colours(k)
        style = MarkerStyle(m)
        np.testing.assert_allclose(dots.get_paths()[0].vertices,
                                   style.get_path().transformed(style.get_transform()).vertices)
    (legend,) = drawn[0].legends
    shapes = {t.get_text(): h.get_marker() for t, h in zip(legend.get_texts(), legend.legend_handles)}
    assert {k: shapes[k] for k in ("left ankle", "right ankle", "left toe", "right toe")} == \
        {"left ankle": "o", "right ankle": "s", "left toe": "^", "right toe": "v"}
    assert "left heel" not in shapes


def test_motion_plot_data_times_follow_the_given_fps():
    """Catches times computed at the toolkit's 12.5 fps whatever the motion's rate."""
    d = plots.motion_plot_data(standing_joints(T=4), None, fps=20)
    np.testing.assert_allclose(d["times"], [0.0, 0.05, 0.10, 0.15])
    assert d["fps"] == 20.0


# --------------------------------------------------------------------- clean-up figure
def test_clean_feet_figure_at_25_fps_with_a_lowered_cleaned_motion():
    """Speeds at the given fps, the raw floor for both columns, each column's own
    contact-weighted speed (summed over the joints) and the figure's threshold for colours.
    Raw: walking 15 mm a frame along z; cleaned: the same pose standing, 64 mm lower."""
    raw = standing_joints(T=10)
    cleaned = standing_joints(T=10, walk_mm_per_frame=0.0)
    cleaned[:, :, 1] -= 64.0
    p = np.tile([0.9, 0.4, 0.6, 0.2], (10, 1))
    fig = plots.clean_feet_figure(raw, p, cleaned_mm=cleaned, fps=25, threshold=0.3)
    h_before, h_after, v_before, v_after = fig.axes
    # foot y: heels 30 mm, toes 20 mm -> floor 20 mm
    before = np.array([10.0, 10.0, 0.0, 0.0]) / U
    after = np.array([30 - 64 - 20, 30 - 64 - 20, 20 - 64 - 20, 20 - 64 - 20]) / U
    speed = 15.0 * 25 / U  # 0.5859375 m/s
    colours = [RED, RED, RED, BLUE]  # 0.9, 0.4, 0.6 >= 0.3 > 0.2
    for ax, values in ((h_before, before), (h_after, after), (v_before, [speed] * 4),
                       (v_after, [0.0] * 4)):
        assert len(ax.collections) == 4
        for k, dots in enumerate(ax.collections):
            np.testing.assert_allclose(dots.get_offsets(), np.c_[np.arange(10) * 0.04, np.full(10, values[k])],
                                       atol=1e-12)
            assert set(_colours(dots)) == {colours[k]}
    # (0.9 + 0.4 + 0.6 + 0.2) * 0.5859375 = 1.23046875
    assert [t.get_text() for t in v_before.texts] == ["contact-weighted speed 1.230 m/s"]
    assert [t.get_text() for t in v_after.texts] == ["contact-weighted speed 0.000 m/s"]
    assert v_before.get_xlabel().endswith("25 fps")


def test_clean_feet_figure_cleans_with_its_threshold():
    """Catches the figure's own clean-up run at the default 0.5 instead of ``threshold``."""
    from test_cleanup import sliding_motion

    j, p = sliding_motion(T=30)
    strict = clean_feet(j, p, threshold=0.95)
    assert not np.allclose(strict, clean_feet(j, p))  # the threshold matters here
    fig = plots.clean_feet_figure(j, p, threshold=0.95)
    _, floor = plots.foot_heights_from_joints(j)
    for k, dots in enumerate(fig.axes[1].collections):
        np.testing.assert_allclose(dots.get_offsets()[:, 1], strict[:, (14, 19, 15, 20)[k], 1] / U - floor)


# ------------------------------------------------------------------------------- GLB
def _read_glb(path):
    """(JSON document, {mesh name: (N, 3) float32 POSITION}) from a GLB's two chunks."""
    b = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", b, 0)
    assert (magic, version, length) == (b"glTF", 2, len(b))
    n, kind = struct.unpack_from("<I4s", b, 12)
    assert kind == b"JSON"
    doc = json.loads(b[20:20 + n])
    m, kind = struct.unpack_from("<I4s", b, 20 + n)
    assert kind == b"BIN\x00"
    blob = b[28 + n:28 + n + m]
    assert all(set(node) <= {"name", "mesh"} for node in doc["nodes"])  # no transforms
    pos = {}
    for mesh in doc["meshes"]:
        (prim,) = mesh["primitives"]
        acc = doc["accessors"][prim["attributes"]["POSITION"]]
        assert (acc["componentType"], acc["type"]) == (5126, "VEC3")
        start = doc["bufferViews"][acc["bufferView"]].get("byteOffset", 0) + acc.get("byteOffset", 0)
        pos[mesh["name"]] = np.frombuffer(blob, "<f4", count=3 * acc["count"], offset=start).reshape(-1, 3)
    return doc, pos


def _centre(v):
    # an icosphere is symmetric about each axis plane through its centre
    return (v.min(axis=0) + v.max(axis=0)) / 2


def test_glb_feet_sit_on_their_joints_in_metres_coloured_per_frame(tmp_path):
    """Catches: millimetres / 1000 instead of MMM units / 640, spheres on the SMPL foot
    indices, the spread by frame number instead of strip position or along z, contacts
    taken a frame early, floats cast to bool (0.3 -> contact), 0.5 not a contact, the grey
    of the bones getting lighter along the strip."""
    pytest.importorskip("trimesh", reason="GLB export is the optional [glb] extra")
    j = standing_joints(T=30)  # walks 15 mm a frame along z
    c = np.zeros((30, 4))
    c[0] = [0.5, 0.3, 0.49, 0.0]   # frame 0: left heel only (0.5 is contact)
    c[9] = [1.0, 1.0, 1.0, 1.0]    # frame 9, not drawn
    c[10] = [0.0, 0.0, 0.0, 0.8]   # frame 10: right toe only
    c[20] = [0.0, 0.0, 0.7, 0.0]   # frame 20: left toe only
    doc, pos = _read_glb(plots.export_glb(j, c, tmp_path / "v.glb", frames="0:30:10", spread=1.0))
    assert [n["name"] for n in doc["nodes"]] == [
        "frame00000_bones", "frame00000_feet_contact", "frame00000_feet_free",
        "frame00010_bones", "frame00010_feet_contact", "frame00010_feet_free",
        "frame00020_bones", "frame00020_feet_contact", "frame00020_feet_free", "floor"]
    # joint (mm) of the one contact sphere + strip position n * 1 m along x
    expected = {"frame00000_feet_contact": np.array([-100, 30, -50]) / U,             # LMrot 14
                "frame00010_feet_contact": np.array([100, 20, 120 + 150]) / U + [1, 0, 0],  # RF 20
                "frame00020_feet_contact": np.array([-100, 20, 120 + 300]) / U + [2, 0, 0]}  # LF 15
    for name, centre in expected.items():
        np.testing.assert_allclose(_centre(pos[name]), centre, atol=1e-6)
        assert np.ptp(pos[name], axis=0).max() <= 2 * 0.035 + 1e-6   # one sphere of radius 35 mm
    # free spheres of frame 10: LMrot, RMrot, LF; three equal spheres, so the vertex mean
    # is the mean of their centres: (-100 + 100 - 100, 30 + 30 + 20, 100 + 100 + 270) / 3
    np.testing.assert_allclose(pos["frame00010_feet_free"].mean(axis=0),
                               np.array([-100, 80, 470]) / 3 / U + [1, 0, 0], atol=1e-6)
    red = [doc["materials"][m["primitives"][0]["material"]]["pbrMetallicRoughness"]["baseColorFactor"]
           for m in doc["meshes"] if m["name"].endswith("_contact")]
    np.testing.assert_allclose(red, [[0xD6 / 255, 0x27 / 255, 0x28 / 255, 1.0]] * 3)
    # bones grey, darker along the strip: 170, 170 - 110 / 2, 170 - 110
    grey = [doc["materials"][m["primitives"][0]["material"]]["pbrMetallicRoughness"]["baseColorFactor"]
            for m in doc["meshes"] if m["name"].endswith("_bones")]
    np.testing.assert_allclose(grey, [[g / 255] * 3 + [1.0] for g in (170, 115, 60)])


def test_glb_floor_is_the_lowest_foot_joint_of_the_whole_motion(tmp_path):
    """Catches the floor put at the lowest point of the frames drawn, not of the motion."""
    pytest.importorskip("trimesh", reason="GLB export is the optional [glb] extra")
    j = standing_joints(T=30).astype(np.float64)
    j[25, 15, 1] = -64.0  # the left toe dips on frame 25, which is not drawn
    _, pos = _read_glb(plots.export_glb(j, None, tmp_path / "v.glb", frames="0:21:10"))
    np.testing.assert_allclose(pos["floor"][:, 1], -0.1, atol=1e-7)
    assert "frame00000_feet_contact" not in pos and len(pos) == 3 * 2 + 1


def test_glb_takes_exactly_max_glb_frames(tmp_path, monkeypatch):
    """Catches "at most MAX_GLB_FRAMES" (200) turned into "fewer than"."""
    pytest.importorskip("trimesh", reason="GLB export is the optional [glb] extra")
    monkeypatch.setattr(plots, "MAX_GLB_FRAMES", 3)  # the limit as the code reads it, but quick
    doc, _ = _read_glb(plots.export_glb(standing_joints(T=3), None, tmp_path / "v.glb", frames=":"))
    assert len(doc["nodes"]) == 3 * 2 + 1   # bones and free feet per frame, one floor
    with pytest.raises(ValueError, match="4 frames selected.*at most 3"):
        plots.export_glb(standing_joints(T=4), None, tmp_path / "w.glb", frames=":")
