"""The bundled KIT-ML -> AMASS manifest: the facts of TEMOS and AMASS-Annotation-Unifier
(data_manifest/README.md), loaded as package data; and a user's table in the same format."""
from importlib import resources

import pytest

from contactprep.manifest import ManifestError
from contactprep.manifest import COLUMNS, FALLBACK_ORDER, load_manifest, split_ids


@pytest.fixture(scope="module")
def manifest():
    return load_manifest()


def test_package_data_via_importlib_resources():
    pkg = resources.files("contactprep.data_manifest")
    for name in ("kitml_amass.tsv", "README.md", "LICENSE-TEMOS",
                 "LICENSE-AMASS-Annotation-Unifier"):
        assert pkg.joinpath(name).is_file(), name
    readme = pkg.joinpath("README.md").read_text("utf-8")
    for lic in ("LICENSE-TEMOS", "LICENSE-AMASS-Annotation-Unifier"):
        body = pkg.joinpath(lic).read_text("utf-8").strip()
        assert body.startswith("MIT License") and body in readme  # licence text included
    assert "TEMOS" in readme and "AMASS-Annotation-Unifier" in readme


def test_all_ids_and_known_missing(manifest):
    assert len(manifest) == 3911
    assert list(manifest) == sorted(manifest)
    assert all(len(k) == 5 and k.isdigit() for k in manifest)
    assert sum(e.known_missing for e in manifest.values()) == 210
    assert {e.identifier for e in manifest.values()} == {"kit", "cmu"}


def test_split_sizes_disjoint_and_gtest_in_test(manifest):
    sizes = {s: len(split_ids(manifest, s)) for s in ("train", "val", "test", "gtest")}
    assert sizes == {"train": 1784, "val": 566, "test": 587, "gtest": 520}
    train, val, test, gtest = (set(split_ids(manifest, s)) for s in ("train", "val", "test", "gtest"))
    assert not (train & val) and not (train & test) and not (val & test)
    assert gtest <= test
    assert sum(e.split == "-" for e in manifest.values()) == 974
    assert len(train | val | test) + 974 == 3911
    with pytest.raises(ValueError, match="unknown split"):
        split_ids(manifest, "dev")


def test_known_rows_and_fallback_order(manifest):
    e = manifest["02489"]
    assert (e.identifier, e.amass_path) == ("cmu", "139/139_13_poses.npz")
    assert e.candidates() == ("CMU/139/139_13_poses.npz", "EKUT/139/139_13_poses.npz",
                              "KIT/139/139_13_poses.npz")
    t = manifest["01583"]  # a name with a space, and one of the known missing
    assert t.amass_path == "125/TPose 1_poses.npz" and t.known_missing
    assert t.candidates()[0] == "KIT/125/TPose 1_poses.npz"
    assert FALLBACK_ORDER == {"kit": ("KIT", "CMU", "EKUT"), "cmu": ("CMU", "EKUT", "KIT")}
    for entry in manifest.values():
        assert not entry.amass_path.startswith("/") and ".." not in entry.amass_path.split("/")
        assert entry.amass_path.endswith("_poses.npz")
        assert entry.splits == ((() if entry.split == "-" else (entry.split,))
                                + (("gtest",) if entry.gtest else ()))


def _table(tmp_path, *rows, header="\t".join(COLUMNS)):
    path = tmp_path / "own.tsv"
    path.write_text("\n".join(["# my table", header, *rows]) + "\n", encoding="utf-8")
    return path


def test_user_manifest(tmp_path):
    path = _table(tmp_path, "00001\tkit\t1/a b_poses.npz\ttrain\t0\t0",
                  "", "00002\tcmu\t2/x_poses.npz\t-\t0\t1")
    m = load_manifest(path)
    assert list(m) == ["00001", "00002"]
    assert m["00002"].known_missing and m["00002"].split == "-"
    assert m["00001"].candidates()[1] == "CMU/1/a b_poses.npz"


@pytest.mark.parametrize("rows,header,words", [
    (["00001\tkit\tx_poses.npz\ttrain\t0\t0"], "id\tpath", "header"),
    (["00001\tkit\tx_poses.npz\ttrain\t0"], None, "5 columns"),
    (["1\tkit\tx_poses.npz\ttrain\t0\t0"], None, "not 5 digits"),
    (["00001\tbmlrub\tx_poses.npz\ttrain\t0\t0"], None, "identifier"),
    (["00001\tkit\tx_poses.npz\tdev\t0\t0"], None, "split"),
    (["00001\tkit\tx_poses.npz\ttrain\tyes\t0"], None, "0 or 1"),
    (["00001\tkit\ta_poses.npz\ttrain\t0\t0", "00001\tkit\tb_poses.npz\ttrain\t0\t0"], None,
     "twice"),
    (["00001\tkit\tx_poses.npz\ttrain\t1\t0"], None, "in gtest but its split is 'train'"),
    # error rows are the file's lines: the comment and the blank line count
    (["# a comment", "", "00001\tkit\tx_poses.npz\tdev\t0\t0"], None, "row 5: split 'dev'"),
])
def test_user_manifest_invalid(tmp_path, rows, header, words):
    path = _table(tmp_path, *rows, header=header or "\t".join(COLUMNS))
    with pytest.raises(ManifestError) as info:
        load_manifest(path)
    assert str(path) in str(info.value) and words in str(info.value)


def test_user_manifest_keeps_escaping_rows_for_match_to_refuse(tmp_path):
    path = _table(tmp_path, "00001\tkit\t../x_poses.npz\ttrain\t0\t0",
                  "00002\tkit\t/abs/x_poses.npz\ttrain\t0\t0")
    m = load_manifest(path)
    assert m["00001"].amass_path == "../x_poses.npz" and m["00002"].amass_path == "/abs/x_poses.npz"


def test_user_manifest_unreadable(tmp_path):
    with pytest.raises(ManifestError, match="cannot read manifest"):
        load_manifest(tmp_path / "absent.tsv")
    empty = tmp_path / "empty.tsv"
    empty.write_text("# only a comment\n")
    with pytest.raises(ManifestError, match="empty"):
        load_manifest(empty)


# ---------------------------------------------------------------- edges a wrong version passed
# ------------------------------------------------------------------- the manifest format
def test_split_gtest_is_not_a_split_value(tmp_path):
    """gtest is its own column; the split column holds train/val/test/- only."""
    path = _table(tmp_path, "00001\tkit\tx_poses.npz\tgtest\t0\t0")
    with pytest.raises(ManifestError, match="split 'gtest'"):
        load_manifest(path)


@pytest.mark.parametrize("split", ["val", "-"])
def test_gtest_needs_the_test_split_whatever_the_other_split(tmp_path, split):
    path = _table(tmp_path, f"00001\tkit\tx_poses.npz\t{split}\t1\t0")
    with pytest.raises(ManifestError, match="in gtest but its split is"):
        load_manifest(path)


def test_a_header_with_the_right_names_in_another_order_is_refused(tmp_path):
    cols = list(COLUMNS)
    cols[0], cols[1] = cols[1], cols[0]
    path = _table(tmp_path, "kit\t00001\tx_poses.npz\ttrain\t0\t0", header="\t".join(cols))
    with pytest.raises(ManifestError) as info:
        load_manifest(path)
    assert info.value.problem.startswith("manifest header is")  # (the path may say "header")


def test_split_ids_are_sorted_whatever_the_table_order(tmp_path):
    path = _table(tmp_path, "00003\tkit\tc_poses.npz\ttrain\t0\t0",
                  "00001\tkit\ta_poses.npz\ttrain\t0\t0", "00002\tkit\tb_poses.npz\tval\t0\t0")
    assert split_ids(load_manifest(path), "train") == ["00001", "00003"]
    assert list(load_manifest(path)) == ["00001", "00002", "00003"]  # "sorted" there too


def test_quote_characters_are_literal_in_a_row(tmp_path):
    """No CSV quoting (data_manifest/README.md: tab-separated, one row a line): a path that
    starts with a double quote is kept as written and does not swallow the next row."""
    path = _table(tmp_path, '00001\tkit\t"odd_poses.npz\ttrain\t0\t0',
                  "00002\tkit\tb_poses.npz\ttrain\t0\t0")
    m = load_manifest(path)
    assert list(m) == ["00001", "00002"]
    assert m["00001"].amass_path == '"odd_poses.npz'
