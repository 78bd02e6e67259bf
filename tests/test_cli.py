"""The CLI basics: ``contactprep --help`` lists every stage; ``contactprep match`` through
click.testing, and once through the installed console script in a subprocess."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from contactprep.cli import main
from contactprep.io import amass, kitml
from contactprep.match import STATUSES

STAGES = ["synth", "match", "label", "train", "evaluate", "generate", "plot-contacts", "demo"]
T = 40


@pytest.fixture(scope="module")
def universe(tmp_path_factory):
    """Three ids of the bundled table: one matched, one 5 frames short, one not in the table."""
    root = tmp_path_factory.mktemp("cli")
    kdir, adir = root / "kitml", root / "amass"
    kitml.write_motion(kdir, "00001", np.zeros((T, 21, 3)), ["a person walks forward"])
    kitml.write_motion(kdir, "00002", np.zeros((T - 5, 21, 3)), ["a person walks"])
    kitml.write_motion(kdir, "99999", np.zeros((T, 21, 3)), ["not in the table"])
    for name in ("WalkingStraightForward01", "WalkingStraightForward02"):  # 00001, 00002
        amass.write_sequence(adir / f"KIT/4/{name}_poses.npz", np.zeros((T, 156)),
                             np.zeros((T, 3)), np.zeros(16), "male", 100.0)
    return root, kdir, adir


def _status(out_file):
    return {json.loads(ln)["id"]: json.loads(ln)["status"]
            for ln in Path(out_file).read_text().splitlines()}


def test_help_lists_every_stage_in_order():
    res = CliRunner().invoke(main, ["--help"])
    assert res.exit_code == 0, res.output
    stages, other = res.output.split("Commands (run in this order):")[1].split("Other commands:")
    assert [ln.split()[0] for ln in stages.splitlines() if ln.strip()] == STAGES
    assert [ln.split()[0] for ln in other.splitlines() if ln.strip()] == ["compare", "export"]


def test_match_help():
    res = CliRunner().invoke(main, ["match", "--help"])
    assert res.exit_code == 0
    for opt in ("--kitml", "--amass", "--manifest", "--ids", "--out", "--strict",
                "--length-tolerance", "--quiet"):
        assert opt in res.output


def test_match_writes_records_and_summary(universe, tmp_path):
    root, kdir, adir = universe
    out = tmp_path / "m.jsonl"
    res = CliRunner().invoke(main, ["match", "--kitml", str(kdir), "--amass", str(adir),
                                    "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    assert _status(out) == {"00001": "matched", "00002": "length_mismatch",
                            "99999": "not_in_manifest"}
    counts = {ln.split()[0]: int(ln.split()[1]) for ln in res.output.splitlines()
              if ln.split() and ln.split()[0] in STATUSES}
    assert counts == {s: {"matched": 1, "length_mismatch": 1, "not_in_manifest": 1}.get(s, 0)
                      for s in STATUSES}
    assert "usable: 1 motions" in res.output and "wrote 3 records" in res.output


def test_match_default_out_tolerance_and_ids(universe, tmp_path, monkeypatch):
    root, kdir, adir = universe
    ids = tmp_path / "ids.txt"
    ids.write_text("00002\n")
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(main, ["match", "--kitml", str(kdir), "--amass", str(adir),
                                    "--ids", str(ids), "--length-tolerance", "5", "--strict"])
    assert res.exit_code == 0, res.output  # matched_resampled counts as matched
    assert _status(tmp_path / "matches.jsonl") == {"00002": "matched_resampled"}


def test_match_strict_fails_when_something_did_not_match(universe, tmp_path):
    root, kdir, adir = universe
    res = CliRunner().invoke(main, ["match", "--kitml", str(kdir), "--amass", str(adir),
                                    "--out", str(tmp_path / "m.jsonl"), "--strict"])
    assert res.exit_code == 1
    assert (tmp_path / "m.jsonl").is_file()  # the table is written anyway


def test_match_own_manifest(universe, tmp_path):
    root, kdir, adir = universe
    table = tmp_path / "own.tsv"
    table.write_text("kitml_id\tidentifier\tamass_path\tsplit\tgtest\tknown_missing\n"
                     "99999\tcmu\t4/WalkingStraightForward01_poses.npz\t-\t0\t0\n")
    out = tmp_path / "m.jsonl"
    res = CliRunner().invoke(main, ["match", "--kitml", str(kdir), "--amass", str(adir),
                                    "--manifest", str(table), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert _status(out) == {"00001": "not_in_manifest", "00002": "not_in_manifest",
                            "99999": "matched"}  # found through the cmu fallback: KIT last


def test_match_bad_inputs(universe, tmp_path):
    root, kdir, adir = universe
    runner = CliRunner()
    res = runner.invoke(main, ["match", "--kitml", str(tmp_path / "none"), "--amass", str(adir)])
    assert res.exit_code == 2 and "does not exist" in res.output
    bad = tmp_path / "bad.tsv"
    bad.write_text("id\tpath\n")
    res = runner.invoke(main, ["match", "--kitml", str(kdir), "--amass", str(adir),
                               "--manifest", str(bad), "--out", str(tmp_path / "m.jsonl")])
    assert res.exit_code == 1 and str(bad) in res.output and "header" in res.output
    assert not (tmp_path / "m.jsonl").exists()
    res = runner.invoke(main, ["match", "--kitml", str(kdir), "--amass", str(adir),
                               "--length-tolerance", "-1"])
    assert res.exit_code == 2


def _console_script():
    exe = Path(sys.executable).with_name("contactprep")
    found = exe if exe.is_file() else shutil.which("contactprep")
    assert found, "the contactprep console script is not installed beside the interpreter"
    return str(found)


def test_installed_console_script(universe, tmp_path):
    root, kdir, adir = universe
    script = _console_script()
    res = subprocess.run([script, "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and all(s in res.stdout for s in STAGES)
    out = tmp_path / "m.jsonl"
    res = subprocess.run([script, "match", "--kitml", str(kdir), "--amass", str(adir),
                          "--out", str(out), "--strict"], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 1, res.stderr  # --strict: two ids did not match
    assert "length_mismatch" in res.stdout and "usable: 1 motions" in res.stdout
    assert _status(out)["00001"] == "matched"


def test_an_unwritable_out_is_a_message_not_a_traceback(tmp_path):
    """--out inside a file: synth and match say they cannot write there (exit 1, naming the
    path) instead of a traceback; an empty KIT-ML folder is an error, not an empty table."""
    from click.testing import CliRunner

    from contactprep.cli import main

    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    u = tmp_path / "u"
    assert CliRunner().invoke(main, ["synth", "--out", str(u), "--motions", "2", "--quiet"]).exit_code == 0
    for args in (["synth", "--out", str(afile / "sub"), "--motions", "2", "--quiet"],
                 ["match", "--kitml", str(u / "kitml"), "--amass", str(u / "amass"), "--quiet",
                  "--out", str(afile / "m.jsonl")]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
        assert "Error: cannot write" in r.output and str(afile) in r.output, r.output
    r = CliRunner().invoke(main, ["match", "--kitml", str(u), "--amass", str(u / "amass"),
                                  "--out", str(tmp_path / "m.jsonl")])
    assert r.exit_code == 1 and "is it the KIT-ML folder itself" in r.output, r.output
