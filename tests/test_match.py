"""match: a hand-built KIT-ML + AMASS universe reaching every status, with exact counts;
safe path resolution; the JSON Lines table; and (when synth exists) synth's fault universe."""
import json
import os
from pathlib import Path

import numpy as np
import pytest

from contactprep import match
from contactprep.io import InputError, amass, kitml
from contactprep.manifest import COLUMNS, load_manifest

# id, identifier, amass_path, split, gtest, known_missing
ROWS = [
    ("00001", "kit", "1/walk_poses.npz", "train", 0, 0),
    ("00002", "kit", "2/a b_poses.npz", "test", 1, 0),        # only in EKUT: last fallback
    ("00003", "cmu", "3/03_01_poses.npz", "val", 0, 0),       # in CMU, 120 fps
    ("00004", "kit", "4/near_poses.npz", "train", 0, 0),      # 2 frames off
    ("00005", "kit", "5/far_poses.npz", "train", 0, 0),       # 10 frames off
    ("00006", "kit", "6/gone_poses.npz", "-", 0, 1),          # nowhere
    ("00007", "kit", "7/cut_poses.npz", "train", 0, 0),       # truncated npz
    ("00008", "cmu", "8/nan_poses.npz", "train", 0, 0),       # NaN poses
    ("00009", "kit", "9/escape_poses.npz", "train", 0, 0),    # symlink out of the root
    ("00010", "kit", "10/ok_poses.npz", "train", 0, 0),       # KIT-ML meta inconsistent
    ("00011", "kit", "11/ok_poses.npz", "train", 0, 0),       # KIT-ML fke with 1 frame
    ("00012", "kit", "12/ok_poses.npz", "train", 0, 0),       # no annotations
    ("00013", "kit", "13/loop_poses.npz", "train", 0, 0),     # symlink loop
    ("00014", "kit", "14/alias_poses.npz", "test", 0, 0),     # symlink inside the root: fine
    ("00015", "cmu", "15/72dim_poses.npz", "train", 0, 0),    # plain SMPL file
    ("00016", "kit", "16/ok_poses.npz", "train", 0, 0),       # listed, no KIT-ML files
]
NOT_IN_MANIFEST = "99999"

EXPECTED = {
    "00001": "matched", "00002": "matched", "00003": "matched", "00014": "matched",
    "00004": "matched_resampled", "00005": "length_mismatch", "00006": "amass_missing",
    "00007": "amass_invalid", "00008": "amass_invalid", "00009": "amass_invalid",
    "00013": "amass_invalid", "00015": "amass_invalid",
    "00010": "kitml_invalid", "00011": "kitml_invalid",
    "00012": "no_annotations", NOT_IN_MANIFEST: "not_in_manifest",
}
T = 60


def write_manifest(path, rows=ROWS):
    lines = ["# test manifest", "\t".join(COLUMNS)]
    lines += ["\t".join(str(c) for c in r) for r in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _seq(path, t, fps=100.0, width=156, nan=False):
    rng = np.random.default_rng(t)
    poses = rng.normal(size=(t, 156)) * 0.1
    if nan:
        poses[t // 2, 10] = np.nan
    if width != 156:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, poses=np.zeros((t, width)), trans=np.zeros((t, 3)), betas=np.zeros(10),
                 gender=np.array("male"), mocap_framerate=np.array(fps))
        return path
    return amass.write_sequence(path, poses, rng.normal(size=(t, 3)), np.zeros(16), "male", fps)


def build_universe(root: Path):
    """KIT-ML folder, AMASS root, outside folder and manifest for ROWS (see comments there)."""
    kdir, adir, outside = root / "kitml", root / "amass", root / "outside"
    joints = np.zeros((T, 21, 3), np.float32)
    for kid, *_ in ROWS:
        if kid != "00016":
            kitml.write_motion(kdir, kid, joints, ["a person walks", "someone moves"])
    kitml.write_motion(kdir, NOT_IN_MANIFEST, joints, ["not in the table"])
    # 00004/00005: KIT-ML lengths differ from AMASS
    kitml.write_motion(kdir, "00004", np.zeros((T + 2, 21, 3)), ["near"])
    kitml.write_motion(kdir, "00005", np.zeros((T + 10, 21, 3)), ["far"])
    kitml.write_motion(kdir, "00010", joints, ["one", "two"], {"nb_annotations": 5})
    kitml.write_motion(kdir, "00011", np.zeros((1, 21, 3)), ["short"])
    kitml.write_motion(kdir, "00012", joints, [])

    _seq(adir / "KIT/1/walk_poses.npz", T)
    _seq(adir / "EKUT/2/a b_poses.npz", T)
    _seq(adir / "CMU/3/03_01_poses.npz", T, fps=120.0)
    _seq(adir / "KIT/3/03_01_poses.npz", T + 5)  # later in the cmu order: never reached
    _seq(adir / "KIT/4/near_poses.npz", T)
    _seq(adir / "KIT/5/far_poses.npz", T)
    cut = _seq(adir / "KIT/7/cut_poses.npz", T)
    cut.write_bytes(cut.read_bytes()[:-200])
    _seq(adir / "CMU/8/nan_poses.npz", T, nan=True)
    _seq(outside / "escape_poses.npz", T)
    (adir / "KIT/9").mkdir(parents=True)
    os.symlink(outside / "escape_poses.npz", adir / "KIT/9/escape_poses.npz")
    for n in ("10", "11", "12", "16"):
        _seq(adir / f"KIT/{n}/ok_poses.npz", T)
    (adir / "KIT/13").mkdir(parents=True)
    os.symlink("loop_poses.npz", adir / "KIT/13/loop_poses.npz")
    (adir / "KIT/14").mkdir(parents=True)
    os.symlink("../1/walk_poses.npz", adir / "KIT/14/alias_poses.npz")
    _seq(adir / "CMU/15/72dim_poses.npz", T, width=72)
    manifest = write_manifest(root / "manifest.tsv")
    return kdir, adir, manifest


@pytest.fixture(scope="module")
def universe(tmp_path_factory):
    return build_universe(tmp_path_factory.mktemp("universe"))


@pytest.fixture(scope="module")
def records(universe):
    kdir, adir, manifest = universe
    return match.match_all(kdir, adir, manifest=manifest, ids=list(EXPECTED),
                           length_tolerance=3, progress=False)


def test_every_status_reached_with_exact_counts(records):
    got = {r["id"]: r["status"] for r in records}
    assert got == EXPECTED
    s = match.summarize(records)
    assert s["counts"] == {"matched": 4, "matched_resampled": 1, "length_mismatch": 1,
                           "amass_missing": 1, "amass_invalid": 5, "kitml_invalid": 2,
                           "no_annotations": 1, "not_in_manifest": 1}
    assert set(s["counts"]) == set(match.STATUSES)
    assert s["total"] == 16 and s["matched"] == 5
    # 4 matched motions of T frames and one of T + 2, at 100 Hz
    assert s["hours_matched"] == pytest.approx((4 * T + T + 2) / 100 / 3600)


def test_records_are_sorted_and_complete(records):
    assert [r["id"] for r in records] == sorted(EXPECTED)
    for r in records:
        assert set(match.FIELDS) <= set(r)
        assert r["kitml_fps"] == 100.0
        assert (r["reason"] is None) == (r["status"] == "matched")
        json.dumps(r)  # JSON-able


def _by_id(records):
    return {r["id"]: r for r in records}


def test_fallback_order_and_fields(records):
    r = _by_id(records)
    assert r["00001"]["subdatasets_tried"] == ["KIT"] and r["00001"]["subdataset"] == "KIT"
    assert r["00002"]["subdatasets_tried"] == ["KIT", "CMU", "EKUT"]
    assert r["00002"]["amass_path"] == "EKUT/2/a b_poses.npz"
    # cmu: CMU first, so the KIT copy of 00003 (T + 5 frames) is never used
    c = r["00003"]
    assert c["subdatasets_tried"] == ["CMU"] and c["amass_path"] == "CMU/3/03_01_poses.npz"
    assert (c["amass_frames"], c["amass_fps"], c["kitml_frames"]) == (T, 120.0, T)
    assert c["amass_seconds"] == pytest.approx(T / 120) and c["kitml_seconds"] == T / 100
    assert (c["split"], c["gtest"], c["gender"], c["layout"]) == ("val", False, "male", "smplh")
    assert r["00006"]["subdatasets_tried"] == ["KIT", "CMU", "EKUT"]
    assert r["00006"]["amass_path"] is None and "known missing" in r["00006"]["reason"]
    # the symlink inside the root keeps the path the table gave
    assert r["00014"]["amass_path"] == "KIT/14/alias_poses.npz"


def test_reasons_name_the_problem(records):
    r = _by_id(records)
    assert "difference 2 <= tolerance 3" in r["00004"]["reason"]
    assert "KIT-ML has 70 frames, AMASS 60" in r["00005"]["reason"]
    assert "truncated or corrupt" in r["00007"]["reason"]
    assert "NaN" in r["00008"]["reason"]
    assert "outside the AMASS root" in r["00009"]["reason"]
    assert r["00009"]["amass_path"] is None
    assert "cannot resolve" in r["00013"]["reason"]
    assert "plain SMPL" in r["00015"]["reason"]
    assert "nb_annotations is 5" in r["00010"]["reason"]
    assert "at least 2" in r["00011"]["reason"]
    assert r["00012"]["reason"] == "the annotation list is empty"
    # the AMASS side of a no_annotations motion is still resolved
    assert r["00012"]["amass_frames"] == T
    assert r[NOT_IN_MANIFEST]["subdatasets_tried"] == [] and r[NOT_IN_MANIFEST]["kitml_frames"] == T


def test_listed_id_without_kitml_files(universe):
    kdir, adir, manifest = universe
    (rec,) = match.match_all(kdir, adir, manifest=manifest, ids=["00016"], progress=False)
    assert rec["status"] == "kitml_invalid" and "00016_fke.csv: file not found" in rec["reason"]


def test_default_ids_are_the_kitml_folder(universe):
    kdir, adir, manifest = universe
    recs = match.match_all(kdir, adir, manifest=manifest, progress=False)
    assert [r["id"] for r in recs] == sorted(set(EXPECTED) - {"00016"})
    # tolerance 0: the 2-frame difference is a mismatch too
    assert _by_id(recs)["00004"]["status"] == "length_mismatch"


@pytest.mark.parametrize("extra,tolerance,status", [
    (0, 0, "matched"), (1, 0, "length_mismatch"), (1, 1, "matched_resampled"),
    (1, 3, "matched_resampled"), (3, 3, "matched_resampled"), (4, 3, "length_mismatch")])
def test_length_rule_at_its_edges(tmp_path, extra, tolerance, status):
    """Equal counts match; any difference, even one frame, is resampled within the tolerance
    (inclusive) and a mismatch beyond it."""
    kitml.write_motion(tmp_path / "kitml", "00004", np.zeros((T + extra, 21, 3)), ["near"])
    _seq(tmp_path / "amass/KIT/4/near_poses.npz", T)
    (rec,) = match.match_all(tmp_path / "kitml", tmp_path / "amass", ids=["00004"], progress=False,
                             manifest=write_manifest(tmp_path / "manifest.tsv"),
                             length_tolerance=tolerance)
    assert rec["status"] == status


def test_header_only_mode_misses_nan_poses(universe):
    kdir, adir, manifest = universe
    (rec,) = match.match_all(kdir, adir, manifest=manifest, ids=["00008"], progress=False,
                             check_values=False)
    assert rec["status"] == "matched"


def test_manifest_as_mapping_and_bundled(universe, tmp_path):
    kdir, adir, manifest = universe
    table = load_manifest(manifest)
    (rec,) = match.match_all(kdir, adir, manifest=table, ids=["00001"], progress=False)
    assert rec["status"] == "matched"
    # bundled table: 00001 is KIT/4/WalkingStraightForward01_poses.npz, absent here
    (rec,) = match.match_all(kdir, adir, ids=["00001"], progress=False)
    assert rec["status"] == "amass_missing"
    assert rec["reason"].startswith("none of KIT/4/WalkingStraightForward01_poses.npz")


def test_bad_arguments(universe, tmp_path):
    kdir, adir, manifest = universe
    with pytest.raises(InputError, match="KIT-ML folder not found"):
        match.match_all(tmp_path / "no", adir, manifest=manifest)
    with pytest.raises(InputError, match="AMASS folder not found"):
        match.match_all(kdir, tmp_path / "no", manifest=manifest)
    with pytest.raises(ValueError, match="length_tolerance"):
        match.match_all(kdir, adir, manifest=manifest, length_tolerance=-1)
    # No motion at all (a parent folder given as --kitml, an empty one) is an error, not an
    # empty table that every later stage accepts.
    with pytest.raises(InputError, match="is it the KIT-ML folder itself"):
        match.match_all(kdir.parent, adir, manifest=manifest)
    with pytest.raises(InputError, match="an empty id list"):
        match.match_all(kdir, adir, manifest=manifest, ids=[])


def test_odd_kitml_files_are_that_id_s_problem_not_the_batch_s(tmp_path):
    """A 5000-digit number, lists nested 10^5 deep, a lone surrogate in a description and a
    file name that is not UTF-8: each is that id's kitml_invalid, naming the file; the other
    ids are matched and the table is written."""
    root = tmp_path / "u"
    kdir, adir, manifest = build_universe(root)
    (kdir / "00001_meta.json").write_text('{"nb_annotations": ' + "9" * 5000 + "}")
    (kdir / "00002_annotations.json").write_text("[" * 100000 + "]" * 100000)
    (kdir / "00003_annotations.json").write_text('["a person walks \\ud800 forward", "x"]')
    odd = os.fsencode(kdir) + b"/0008\xe9" + kitml.FKE_SUFFIX.encode()
    with open(odd, "wb") as fh:
        fh.write(b"1,2\n")
    recs = {r["id"]: r for r in match.match_all(kdir, adir, manifest=manifest)}
    for kid, words in (("00001", "00001_meta.json: unreadable JSON (ValueError"),
                       ("00002", "00002_annotations.json: unreadable JSON (RecursionError"),
                       ("00003", "00003_annotations.json: item 0 is not valid Unicode")):
        assert recs[kid]["status"] == "kitml_invalid" and words in recs[kid]["reason"], recs[kid]
    assert recs["0008\\xe9"]["status"] == "not_in_manifest"  # outranks kitml_invalid
    match.write_matches(tmp_path / "m.jsonl", list(recs.values()))
    assert len(match.read_matches(tmp_path / "m.jsonl")) == len(recs)
    assert recs["00006"]["status"] != "kitml_invalid"


@pytest.mark.parametrize("rel", ["../outside/escape_poses.npz", "/etc/passwd", "KIT/../../x",
                                 "KIT\\1\\walk_poses.npz", "", "~/x_poses.npz"])
def test_resolve_refuses_escaping_names(universe, rel):
    _, adir, _ = universe
    path, why = match.resolve_in_root(adir.resolve(), rel)
    assert path is None and "refused" in why


def test_resolve_inside_root(universe):
    _, adir, _ = universe
    root = adir.resolve()
    assert match.resolve_in_root(root, "KIT/1/walk_poses.npz") == \
        (root / "KIT/1/walk_poses.npz", None)
    assert match.resolve_in_root(root, "KIT/1/none_poses.npz") == (None, None)
    path, why = match.resolve_in_root(root, "KIT/1")
    assert path is None and "not a regular file" in why


def test_symlinked_directory_escaping_root(tmp_path):
    root = tmp_path / "amass"
    (root / "KIT").mkdir(parents=True)
    _seq(tmp_path / "elsewhere" / "x_poses.npz", 10)
    os.symlink(tmp_path / "elsewhere", root / "KIT" / "7")
    path, why = match.resolve_in_root(root.resolve(), "KIT/7/x_poses.npz")
    assert path is None and "outside the AMASS root" in why


def test_write_read_matches_roundtrip(records, tmp_path):
    out = match.write_matches(tmp_path / "sub" / "m.jsonl", records)
    assert match.read_matches(out) == records
    assert os.listdir(out.parent) == ["m.jsonl"]
    lines = out.read_text("utf-8").splitlines()
    assert len(lines) == len(records) and json.loads(lines[0])["id"] == records[0]["id"]


@pytest.mark.parametrize("content,words", [
    ("not json\n", ["line 1", "invalid JSON"]),
    ('{"id": "00001", "status": "great"}\n', ["unknown status 'great'"]),
    ('{"status": "matched"}\n', ["no string 'id'"]),
    ('{"id": "1", "status": "matched"}\n\n[1]\n', ["line 3"]),
])
def test_read_matches_invalid(tmp_path, content, words):
    path = tmp_path / "m.jsonl"
    path.write_text(content)
    with pytest.raises(InputError) as info:
        match.read_matches(path)
    assert str(path) in str(info.value)
    for w in words:
        assert w in str(info.value)


def test_read_matches_refuses_an_unknown_dataset(tmp_path):
    p = tmp_path / "m.jsonl"
    p.write_text('{"id": "00001", "status": "matched", "dataset": "kit"}\n')
    with pytest.raises(InputError, match="line 1: unknown dataset 'kit'"):
        match.read_matches(p)


def test_read_ids_file(tmp_path):
    p = tmp_path / "ids.txt"
    p.write_text("00002\n# comment\n\n00001  # trailing\n00002\n")
    assert match.read_ids_file(p) == ["00002", "00001"]
    p.write_text("00001\n../etc\n")
    with pytest.raises(InputError, match="not a KIT-ML id"):
        match.read_ids_file(p)
    p.write_text("\ufeff00003\n00001\n", encoding="utf-8")  # saved with a BOM
    assert match.read_ids_file(p) == ["00003", "00001"]
    p.write_text("# nothing\n\n")
    with pytest.raises(InputError, match="holds no ids"):
        match.read_ids_file(p)


def test_format_summary(records):
    text = match.format_summary(records)
    lines = text.splitlines()
    row = {ln.split()[0]: ln.split()[1] for ln in lines if ln.split() and ln.split()[0] in
           match.STATUSES}
    assert row == {k: str(v) for k, v in match.summarize(records)["counts"].items()}
    assert "total" in text and "usable: 5 motions" in text


# --- synth's fault universe (contactprep.synth) -------------------------------------------

@pytest.fixture(scope="module")
def synth_universe(tmp_path_factory):
    from contactprep import synth

    out = tmp_path_factory.mktemp("synth")
    summary = synth.make_universe(out, n_motions=6, seed=3, with_faults=True, progress=False)
    expected = json.loads((out / "truth" / "expected.json").read_text("utf-8"))
    return out, summary, expected


def test_synth_with_faults_statuses_equal_truth(synth_universe):
    out, summary, expected = synth_universe
    recs = match.match_all(out / "kitml", out / "amass", progress=False)
    got = {r["id"]: r["status"] for r in recs}
    assert got == expected["status"]
    assert set(got.values()) == set(expected["status"].values())
    assert match.summarize(recs)["counts"] == {s: summary["status_counts"].get(s, 0)
                                               for s in match.STATUSES}
    for r in recs:
        if r["status"] == "matched":
            assert r["subdataset"] == expected["subdatasets"][r["id"]]
            assert r["amass_fps"] == expected["fps"][r["id"]]
            assert r["kitml_frames"] == r["amass_frames"]
            assert r["gender"] == expected["genders"][r["id"]]


def test_synth_with_faults_tolerance_and_header_only(synth_universe):
    out, _, expected = synth_universe
    (short_id, offset), = expected["length_offsets"].items()
    nan_ids = [k for k, f in expected["faults"].items() if f == "nan_poses"]
    recs = _by_id(match.match_all(out / "kitml", out / "amass", ids=[short_id] + nan_ids,
                                  length_tolerance=offset, progress=False, check_values=False))
    assert recs[short_id]["status"] == "matched_resampled"
    assert recs[short_id]["amass_frames"] - recs[short_id]["kitml_frames"] == offset
    assert nan_ids and all(recs[i]["status"] == "matched" for i in nan_ids)


# ---------------------------------------------------------------- edges a wrong version passed
def _one(tmp_path, rows, kid, **kw):
    (rec,) = match.match_all(tmp_path / "kitml", tmp_path / "amass", ids=[kid], progress=False,
                             manifest=write_manifest(tmp_path / "manifest.tsv", rows), **kw)
    return rec


def test_no_annotations_outranks_a_missing_amass_file(tmp_path):
    (tmp_path / "amass").mkdir()
    kitml.write_motion(tmp_path / "kitml", "00001", np.zeros((T, 21, 3)), [])
    rec = _one(tmp_path, [("00001", "kit", "1/none_poses.npz", "train", 0, 0)], "00001")
    assert rec["status"] == "no_annotations"
    assert rec["reason"] == "the annotation list is empty"


@pytest.mark.parametrize("amass_side", ["missing", "invalid"])
def test_kitml_invalid_outranks_the_amass_side(tmp_path, amass_side):
    (tmp_path / "amass").mkdir()
    # nb_annotations 5 for a list of 2: the KIT-ML files disagree
    kitml.write_motion(tmp_path / "kitml", "00001", np.zeros((T, 21, 3)), ["a", "b"],
                       {"nb_annotations": 5})
    if amass_side == "invalid":
        cut = _seq(tmp_path / "amass/KIT/1/x_poses.npz", T)
        cut.write_bytes(cut.read_bytes()[:-200])
    rec = _one(tmp_path, [("00001", "kit", "1/x_poses.npz", "train", 0, 0)], "00001")
    assert rec["status"] == "kitml_invalid"
    assert "nb_annotations is 5" in rec["reason"]


def test_a_refused_candidate_does_not_stop_the_fallback(tmp_path):
    """KIT's copy is a symlink out of the root (refused); CMU, next in the kit order, has a
    good one: that one is used."""
    kitml.write_motion(tmp_path / "kitml", "00001", np.zeros((T, 21, 3)), ["walk"])
    _seq(tmp_path / "outside/x_poses.npz", T)
    (tmp_path / "amass/KIT/1").mkdir(parents=True)
    os.symlink(tmp_path / "outside/x_poses.npz", tmp_path / "amass/KIT/1/x_poses.npz")
    _seq(tmp_path / "amass/CMU/1/x_poses.npz", T)
    rec = _one(tmp_path, [("00001", "kit", "1/x_poses.npz", "train", 0, 0)], "00001")
    assert rec["status"] == "matched"
    assert rec["subdatasets_tried"] == ["KIT", "CMU"]
    assert rec["amass_path"] == "CMU/1/x_poses.npz"


def test_a_sibling_folder_sharing_the_root_s_name_prefix_is_outside(tmp_path):
    """root .../amass; a symlink to .../amass_other/x: the string starts like the root but the
    file is not inside it."""
    root = tmp_path / "amass"
    (root / "KIT/1").mkdir(parents=True)
    _seq(tmp_path / "amass_other/x_poses.npz", 10)
    os.symlink(tmp_path / "amass_other/x_poses.npz", root / "KIT/1/x_poses.npz")
    path, why = match.resolve_in_root(root.resolve(), "KIT/1/x_poses.npz")
    assert path is None and "outside the AMASS root" in why


@pytest.mark.parametrize("path,words", [("/abs/x_poses.npz", "is absolute; refused"),
                                        ("../x_poses.npz", "contains '..'")])
def test_an_unsafe_manifest_path_is_amass_invalid_and_nothing_is_tried(tmp_path, path, words):
    (tmp_path / "amass").mkdir()
    kitml.write_motion(tmp_path / "kitml", "00001", np.zeros((T, 21, 3)), ["walk"])
    rec = _one(tmp_path, [("00001", "kit", path, "train", 0, 0)], "00001")
    assert rec["status"] == "amass_invalid"
    assert words in rec["reason"]
    assert rec["subdatasets_tried"] == []


def test_records_carry_the_manifest_gtest_flag_not_known_missing(tmp_path):
    (tmp_path / "amass").mkdir()
    rows = [("00001", "kit", "1/a_poses.npz", "test", 1, 0),   # gtest, present
            ("00002", "kit", "2/b_poses.npz", "-", 0, 1)]      # known missing, not gtest
    for kid in ("00001", "00002"):
        kitml.write_motion(tmp_path / "kitml", kid, np.zeros((T, 21, 3)), ["walk"])
    _seq(tmp_path / "amass/KIT/1/a_poses.npz", T)
    recs = {r["id"]: r for r in match.match_all(
        tmp_path / "kitml", tmp_path / "amass", progress=False,
        manifest=write_manifest(tmp_path / "manifest.tsv", rows))}
    assert (recs["00001"]["split"], recs["00001"]["gtest"]) == ("test", True)
    assert (recs["00002"]["split"], recs["00002"]["gtest"]) == ("-", False)
