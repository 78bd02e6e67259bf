"""The CLI basics: ``contactprep --help`` lists every stage; ``contactprep match`` through
click.testing, and once through the installed console script in a subprocess."""
import json
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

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


# ---------------------------------------------------------------- edges a wrong version passed (cli)
class Recorder:
    """Stands in for a library function: records the arguments, returns ``result``."""

    def __init__(self, result=None, raises=None):
        self.calls, self.result, self.raises = [], result, raises

    def __call__(self, *args, **kwargs):
        self.calls.append(SimpleNamespace(args=args, kwargs=kwargs))
        if self.raises is not None:
            raise self.raises
        return self.result

    @property
    def kw(self):
        assert len(self.calls) == 1, self.calls
        return self.calls[0].kwargs


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


# ------------------------------------------------------------------------------ match
@pytest.fixture
def match_lib(monkeypatch):
    from contactprep import match

    rec = Recorder(result=[{"id": "00001", "status": "matched", "reason": None, "kitml_seconds": 2.0}])
    monkeypatch.setattr(match, "match_all", rec)
    monkeypatch.setattr(match, "match_humanml3d", rec)
    monkeypatch.setattr(match, "write_matches", lambda out, records: None)
    return rec


def test_match_quiet_and_header_only_reach_the_library(match_lib, tmp_path):
    r = invoke("match", "--kitml", tmp_path, "--amass", tmp_path, "--out", tmp_path / "m.jsonl",
               "--quiet", "--header-only")
    assert r.exit_code == 0, r.output
    assert match_lib.kw["progress"] is False and match_lib.kw["check_values"] is False
    match_lib.calls.clear()
    r = invoke("match", "--kitml", tmp_path, "--amass", tmp_path, "--out", tmp_path / "m.jsonl")
    assert r.exit_code == 0, r.output
    assert match_lib.kw["progress"] is True and match_lib.kw["check_values"] is True


def test_match_refuses_kitml_options_with_humanml3d_and_the_index_with_kitml(match_lib, tmp_path):
    table = tmp_path / "own.tsv"
    table.write_text("x\n")
    for extra, says in ((["--manifest", table], "--manifest: not used with --dataset humanml3d"),
                        (["--ids", table], "--ids: not used with --dataset humanml3d"),
                        (["--length-tolerance", "2"], "--length-tolerance: not used with"),
                        (["--length-tolerance", "0"], "--length-tolerance: not used with")):  # given
        r = invoke("match", "--dataset", "humanml3d", "--amass", tmp_path, "--out", tmp_path / "m", *extra)
        assert r.exit_code == 2 and says in r.output, r.output
    r = invoke("match", "--kitml", tmp_path, "--amass", tmp_path, "--index", table, "--out", tmp_path / "m")
    assert r.exit_code == 2 and "--index is for --dataset humanml3d" in r.output, r.output
    assert match_lib.calls == []  # refused before any matching


# ------------------------------------------------------------------------------ label
def _summary(**kw):
    from contactprep.label import LabelSummary

    return LabelSummary(out_dir="S", **kw)


@pytest.fixture
def label_setup(monkeypatch, tmp_path):
    from contactprep import label

    rec = Recorder(result=_summary(labelled=["00001"]))
    monkeypatch.setattr(label, "label_all", rec)
    (tmp_path / "m.jsonl").write_text("")
    args = ["label", "--matches", tmp_path / "m.jsonl", "--amass", tmp_path, "--body-models", tmp_path,
            "--out", tmp_path / "S"]
    return rec, args


def test_label_options_reach_label_all(label_setup):
    rec, args = label_setup
    r = invoke(*args, "--workers", "3", "--shard-size", "5", "--part", "2/4", "--overwrite", "--quiet",
               "--preset", "metric", "--heel", "vertex")
    assert r.exit_code == 0, r.output
    kw = rec.kw
    assert (kw["workers"], kw["shard_size"], kw["overwrite"]) == (3, 5, True)
    assert kw["part"] == (2, 4) and kw["quiet"] is True and kw["progress"] is False
    from contactprep.contacts import ContactConfig
    assert kw["contact_config"] == ContactConfig.named("metric", "vertex")


def test_label_defaults(label_setup):
    rec, args = label_setup
    r = invoke(*args)
    assert r.exit_code == 0, r.output
    kw = rec.kw
    assert (kw["workers"], kw["shard_size"], kw["overwrite"], kw["part"]) == (1, 64, False, (1, 1))
    assert kw["quiet"] is False and kw["progress"] is True


def test_label_exit_status_follows_what_was_usable(label_setup):
    rec, args = label_setup
    # A rerun: nothing new labelled, the rest already in shards, one id still failing. Not a
    # setup mistake: exit 0, and 1 only with --strict.
    rec.result = _summary(already=["00001", "00002"], errors={"00003": "NaN poses"})
    r = invoke(*args)
    assert r.exit_code == 0 and "no motion could be labelled" not in r.output, r.output
    assert invoke(*args, "--strict").exit_code == 1
    # --strict without any error: success.
    rec.result = _summary(labelled=["00001"])
    r = invoke(*args, "--strict")
    assert r.exit_code == 0, r.output
    # Errors and nothing usable at all: the message, exit 1 even without --strict.
    rec.result = _summary(errors={"00001": "x", "00002": "y"})
    r = invoke(*args)
    assert r.exit_code == 1 and "no motion could be labelled (2 errors" in r.output


def test_label_disk_error_is_a_message_naming_out(label_setup, tmp_path):
    rec, args = label_setup
    rec.raises = OSError(28, "No space left on device")
    r = invoke(*args)
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
    assert f"Error: cannot write into {tmp_path / 'S'}" in r.output and "No space left" in r.output


# ------------------------------------------------------------------------------ train
@pytest.fixture
def train_setup(monkeypatch, tmp_path):
    import contactprep.train as T
    from contactprep.cli import train as cli_train

    rec = Recorder(result={"steps": 7, "epochs_done": 1, "best_val": 0.5, "interrupted": False,
                           "contact_head": "contact head, last val bce_text 0.3 ...: between them"})
    monkeypatch.setattr(T, "run", rec)
    opened = []
    monkeypatch.setattr(cli_train, "_open_source", lambda path: opened.append(path) or {})
    args = ["train", "--shards", tmp_path, "--out", tmp_path / "run"]
    return rec, opened, args


def test_train_options_reach_the_config(train_setup, tmp_path):
    rec, _, args = train_setup
    r = invoke(*args, "--contact-weight", "0", "--cache-dir", tmp_path / "c", "--ff-size", "48",
               "--latent-dim", "24", "--num-layers", "2", "--num-heads", "3", "--dropout", "0.25",
               "--reference", "--lr", "3e-4", "--seed", "5", "--max-steps", "9", "--epochs", "4")
    assert r.exit_code == 0, r.output
    cfg = rec.calls[0].args[0]
    assert cfg.contact_weight == 0.0 and cfg.cache_dir == str(tmp_path / "c") and cfg.reference is True
    assert (cfg.lr, cfg.seed, cfg.max_steps, cfg.epochs) == (3e-4, 5, 9, 4)
    assert cfg.model_config == {"latent_dim": 24, "ff_size": 48, "num_layers": 2, "num_heads": 3,
                                "dropout": 0.25}
    assert "7 steps, 1 epochs done; best val total 0.5; checkpoints in" in r.output


def test_train_says_what_the_contact_head_learned_when_quiet(train_setup):
    # Without --quiet the run's own log lines (stderr) carry the verdict; with it, the summary.
    rec, _, args = train_setup
    verdict = rec.result["contact_head"]
    assert verdict in invoke(*args, "--quiet").output
    assert verdict not in invoke(*args).output
    rec.result["contact_head"] = ""  # plain TEMOS: no line
    out = invoke(*args, "--quiet").output
    assert out.count("\n") == 1 and "epochs done" in out


def test_train_defaults_are_the_documented_ones(train_setup):
    # README: "the trainer's own defaults (1000 epochs, lr 1e-4, batch 32)"
    rec, _, args = train_setup
    assert invoke(*args).exit_code == 0
    cfg = rec.calls[0].args[0]
    assert (cfg.epochs, cfg.lr, cfg.batch_size, cfg.contact_weight) == (1000, 1e-4, 32, 1.0)
    assert cfg.max_steps is None and cfg.cache_dir is None and cfg.reference is False
    assert cfg.model_config == {"latent_dim": 256, "ff_size": 1024, "num_layers": 6, "num_heads": 4,
                                "dropout": 0.1}


def test_train_refuses_a_width_the_heads_do_not_divide_before_reading_data(train_setup):
    rec, opened, args = train_setup
    r = invoke(*args, "--latent-dim", "30", "--num-heads", "4")
    assert r.exit_code == 2 and "--latent-dim 30 is not divisible by --num-heads 4" in r.output
    assert opened == [] and rec.calls == []
    r = invoke(*args, "--dropout", "1")
    assert r.exit_code == 2 and "Invalid value for '--dropout'" in r.output


def test_train_interrupted_exits_130_with_the_resume_command(train_setup, tmp_path):
    rec, _, args = train_setup
    rec.result = {"steps": 3, "epochs_done": 0, "best_val": float("inf"), "interrupted": True}
    r = invoke(*args)
    assert r.exit_code == 130, r.output
    assert f"interrupted: resume with  contactprep train --shards {tmp_path} --out {tmp_path / 'run'} " \
           "--resume" in r.output
    assert "best val" not in r.output  # no finite validation loss yet


# --------------------------------------------------------------------------- evaluate
@pytest.fixture
def eval_setup(monkeypatch, tmp_path):
    from contactprep import evaluate as ev

    ck = Recorder(result={"rows": "ck"})
    mo = Recorder(result={"rows": "mo"})
    written = []
    monkeypatch.setattr(ev, "evaluate_checkpoint", ck)
    monkeypatch.setattr(ev, "evaluate_motions", mo)
    monkeypatch.setattr(ev, "write_results", lambda res, out: written.append(out) or ("M.md", "M.json"))
    monkeypatch.setattr(ev, "markdown_tables", lambda res: "TABLES")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "best.pt").write_bytes(b"")
    (tmp_path / "shards").mkdir()
    return ck, mo, written


def test_evaluate_checkpoint_options_and_default_out(eval_setup, tmp_path):
    ck, _, written = eval_setup
    base = ["evaluate", "--checkpoint", tmp_path / "run" / "best.pt", "--shards", tmp_path / "shards"]
    r = invoke(*base)
    assert r.exit_code == 0, r.output
    kw = ck.kw
    assert (kw["samples"], kw["fact"], kw["split"], kw["protocol"]) == (10, 1.0, "gtest", "temos")
    assert kw["labelled_only"] is False and kw["clean_feet"] is False and kw["device"] == "cpu"
    assert written == [(tmp_path / "run" / "eval-gtest-f1").resolve()]
    ck.calls.clear()
    r = invoke(*base, "--labelled-only", "--fact", "3", "--split", "test", "--protocol", "contactprep",
               "--clean-feet", "--quiet")
    assert r.exit_code == 0, r.output
    kw = ck.kw
    assert kw["labelled_only"] is True and kw["fact"] == 3.0 and kw["clean_feet"] == "fit"
    assert kw["progress"] is False and kw["split"] == "test" and kw["protocol"] == "contactprep"
    assert written[-1] == (tmp_path / "run" / "eval-test-f3-labelled-contactprep-clean-fit").resolve()
    assert "TABLES" in r.output and "wrote M.md and M.json" in r.output
    for flags, method, folder in ((["--pinned"], "pin", "eval-gtest-f1-clean"),
                                  (["--fit"], "fit", "eval-gtest-f1-clean-fit")):
        ck.calls.clear()
        r = invoke(*base, "--clean-feet", *flags, "--quiet")
        assert r.exit_code == 0, r.output
        assert ck.kw["clean_feet"] == method
        assert written[-1] == (tmp_path / "run" / folder).resolve()
    for flag in ("--pinned", "--fit"):
        r = invoke(*base, flag)
        assert r.exit_code == 2 and f"{flag} is a way to clean the feet" in r.output


def test_evaluate_motions_refusals_and_protocol(eval_setup, tmp_path):
    ck, mo, _ = eval_setup
    motions = ["evaluate", "--motions", tmp_path / "shards", "--kitml", tmp_path, "--out", tmp_path / "e"]
    for extra, says in ((["--checkpoint", tmp_path / "run" / "best.pt"], "give --checkpoint or --motions, not both"),
                        (["--clean-feet"], "--clean-feet needs a checkpoint"),
                        (["--device", "cpu"], "--device: options of sampling a checkpoint")):
        r = invoke(*motions, *extra)
        assert r.exit_code == 2 and says in r.output, r.output
    assert mo.calls == [] and ck.calls == []
    r = invoke(*motions, "--protocol", "contactprep", "--split", "val")
    assert r.exit_code == 0, r.output
    assert mo.kw["protocol"] == "contactprep" and mo.kw["split"] == "val"


def test_evaluate_a_value_error_is_a_message(eval_setup, tmp_path):
    ck, _, _ = eval_setup
    ck.raises = ValueError("checkpoint has 64 features, shards 263")
    r = invoke("evaluate", "--checkpoint", tmp_path / "run" / "best.pt", "--shards", tmp_path / "shards")
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit)
    assert "Error: checkpoint has 64 features, shards 263" in r.output


# --------------------------------------------------------------------------- generate
@pytest.fixture
def gen_setup(monkeypatch, tmp_path):
    from contactprep import generate as gen

    motions = [{"text_index": 0, "sample": k, "text": "a person walks", "frames": 62,
                "joints": f"m{k}.joints.npy", "contacts": f"m{k}.contacts.npy"} for k in range(2)]
    texts = Recorder(result={"motions": motions})
    split = Recorder(result={"ids": ["00001", "00002"]})
    monkeypatch.setattr(gen, "generate_from_checkpoint", texts)
    monkeypatch.setattr(gen, "generate_split_samples", split)
    (tmp_path / "c.pt").write_bytes(b"")
    return texts, split, ["generate", "--checkpoint", tmp_path / "c.pt", "--out", tmp_path / "g"]


def test_generate_defaults_and_what_the_summary_counts(gen_setup):
    texts, _, base = gen_setup
    r = invoke(*base, "a person walks")
    assert r.exit_code == 0, r.output
    kw = texts.kw
    assert kw["samples"] == 3 and kw["animation"] is True and kw["frames"] is None and kw["seconds"] is None
    assert r.output.splitlines()[-1].startswith("wrote 2 motions to")  # the index's motions, not the texts
    texts.calls.clear()
    assert invoke(*base, "a person walks", "--no-animation").exit_code == 0
    assert texts.kw["animation"] is False


def test_generate_refuses_frames_with_seconds_and_split_without_shards(gen_setup, tmp_path):
    texts, split, base = gen_setup
    r = invoke(*base, "a person walks", "--frames", "20", "--seconds", "2")
    assert r.exit_code == 2 and "give --frames or --seconds, not both" in r.output
    for extra in (["--frames", "20"], ["--seconds", "2"]):
        r = invoke(*base, "--split", "gtest", "--shards", tmp_path, *extra)
        assert r.exit_code == 2 and "no TEXTS, --texts, --frames or --seconds" in r.output, r.output
    r = invoke(*base, "--split", "gtest")
    assert r.exit_code == 2 and "--split needs --shards" in r.output
    assert texts.calls == [] and split.calls == []


def test_generate_split_passes_the_protocol(gen_setup, tmp_path):
    _, split, base = gen_setup
    r = invoke(*base, "--split", "test", "--shards", tmp_path, "--protocol", "contactprep", "--samples", "4")
    assert r.exit_code == 0, r.output
    assert split.kw["protocol"] == "contactprep" and split.kw["split"] == "test" and split.kw["samples"] == 4
    assert "wrote 2 test motions x 4 sample(s)" in r.output and "<id>_<k>.npy, k = 0..3" in r.output


# ----------------------------------------------------------------------- plot-contacts
@pytest.fixture
def plot_setup(monkeypatch, tmp_path):
    from test_plots import make_record, standing_joints

    import contactprep
    from contactprep import plots

    records = {f"{i:05d}": make_record(ident=f"{i:05d}", seed=i) for i in range(3)}
    monkeypatch.setitem(vars(contactprep), "open_shards", lambda path: records)
    drawn, cleaned, glbs = Recorder(result=tmp_path / "f.png"), Recorder(result=tmp_path / "f.png"), \
        Recorder(result=tmp_path / "v.glb")
    monkeypatch.setattr(plots, "plot_contacts", drawn)
    monkeypatch.setattr(plots, "plot_clean_feet", cleaned)
    monkeypatch.setattr(plots, "export_glb", glbs)
    jp, cp = tmp_path / "j.npy", tmp_path / "c.npy"
    np.save(jp, standing_joints(T=12))
    np.save(cp, np.tile([0.9, 0.1, 0.6, 0.2], (12, 1)))
    return drawn, cleaned, glbs, jp, cp


def test_plot_contacts_refuses_what_does_not_go_together(plot_setup, tmp_path):
    drawn, cleaned, _, jp, cp = plot_setup
    for args, says in ((["--shards", tmp_path, "--npy", jp, "--id", "00001"], "give either --shards"),
                       (["--shards", tmp_path, "--id", "00001", "--grid", "2"], "give --id or --grid, not both"),
                       (["--npy", jp, "--contacts", cp, "--clean-feet", "--layout", "overlay"],
                        "--layout with --clean-feet")):
        r = invoke("plot-contacts", *args, "--out", tmp_path / "f.png")
        assert r.exit_code == 2 and says in r.output, r.output
    assert drawn.calls == [] and cleaned.calls == []


def test_plot_contacts_fps_and_spread_reach_the_drawing(plot_setup, tmp_path):
    drawn, cleaned, glbs, jp, cp = plot_setup
    r = invoke("plot-contacts", "--shards", tmp_path, "--id", "00001", "--fps", "50",
               "--glb", tmp_path / "v.glb", "--spread", "0.5", "--out", tmp_path / "f.png")
    assert r.exit_code == 0, r.output
    assert drawn.kw["fps"] == 50.0 and glbs.kw["spread"] == 0.5
    r = invoke("plot-contacts", "--npy", jp, "--contacts", cp, "--clean-feet", "--fps", "20",
               "--out", tmp_path / "f.png")
    assert r.exit_code == 0, r.output
    assert cleaned.kw["fps"] == 20.0
    from contactprep.cleanup import clean_feet
    from contactprep.footfit import fit_clean
    from contactprep.plots import load_motion_npy

    joints, probs = load_motion_npy(jp, cp)
    np.testing.assert_array_equal(cleaned.kw["cleaned_mm"], fit_clean(joints, probs, fps=20.0))
    cleaned.calls.clear()
    r = invoke("plot-contacts", "--npy", jp, "--contacts", cp, "--clean-feet", "--pinned", "--out",
               tmp_path / "f.png")
    assert r.exit_code == 0, r.output
    np.testing.assert_array_equal(cleaned.kw["cleaned_mm"], clean_feet(joints, probs))
    r = invoke("plot-contacts", "--npy", jp, "--contacts", cp, "--pinned", "--out", tmp_path / "f.png")
    assert r.exit_code == 2 and "--pinned is a way to clean the feet" in r.output


def test_plot_contacts_unwritable_figure_is_a_message(plot_setup, tmp_path):
    drawn, _, _, _, _ = plot_setup
    drawn.raises = PermissionError(13, "Permission denied", str(tmp_path / "ro" / "f.png"))
    r = invoke("plot-contacts", "--shards", tmp_path, "--id", "00001", "--out", tmp_path / "ro" / "f.png")
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
    assert f"Error: cannot write {tmp_path / 'ro' / 'f.png'}: Permission denied" in r.output


# ------------------------------------------------------------------------------ export
def test_export_strict_fails_only_on_errors(monkeypatch, tmp_path):
    from contactprep import humanml3d

    class Summary:
        def __init__(self, errors):
            self.errors = errors

        def lines(self):
            return [f"errors {len(self.errors)}"]

    rec = Recorder(result=Summary({}))
    monkeypatch.setattr(humanml3d, "export", rec)
    args = ["export", "humanml3d", "--shards", tmp_path, "--out", tmp_path / "o", "--strict"]
    r = invoke(*args)
    assert r.exit_code == 0 and "errors 0" in r.output, r.output
    rec.result = Summary({"000002": "28 rows"})
    assert invoke(*args).exit_code == 1


# ------------------------------------------------------------------------ synth, demo
def test_synth_and_demo_quiet_reach_the_library(monkeypatch, tmp_path):
    from contactprep import demo, synth

    made = Recorder(result={"status_counts": {"matched": 2}, "ids": ["00001", "00002"], "n_faults": 0,
                            "out": str(tmp_path / "u"), "frames": 400, "seconds": 120.0, "elapsed_s": 0.5})
    monkeypatch.setattr(synth, "make_universe", made)
    r = invoke("synth", "--out", tmp_path / "u", "--quiet")
    assert r.exit_code == 0 and r.output == "", r.output
    assert made.kw["progress"] is False and made.kw["n_motions"] == 24 and made.kw["with_faults"] is False
    made.calls.clear()
    r = invoke("synth", "--out", tmp_path / "u", "--motions", "2", "--with-faults", "--seed", "3")
    assert r.exit_code == 0, r.output
    assert made.kw["progress"] is True and (made.kw["n_motions"], made.kw["seed"]) == (2, 3)
    assert made.kw["with_faults"] is True
    assert "wrote 2 motions (0 with faults)" in r.output and "expected match statuses: matched 2" in r.output
    made.calls.clear()
    assert invoke("synth", "--out", tmp_path / "u", "--motions", "0", "--with-faults").exit_code == 0
    assert (made.kw["n_motions"], made.kw["with_faults"]) == (0, True)

    ran = Recorder()
    monkeypatch.setattr(demo, "run_demo", ran)
    assert invoke("demo", "--out", tmp_path / "d", "--quiet").exit_code == 0
    assert ran.kw["progress"] is False and ran.kw["quick"] is False and ran.kw["motions"] is None
    ran.calls.clear()
    assert invoke("demo", "--out", tmp_path / "d", "--quick", "--seed", "2").exit_code == 0
    assert ran.kw["progress"] is True and ran.kw["quick"] is True and ran.kw["seed"] == 2


def test_synth_refuses_a_motion_count_before_touching_out(tmp_path):
    """--motions 0 without --with-faults (an empty universe) and more motions than the
    manifest holds are usage errors naming --motions, and the universe already in --out is
    kept (it was cleared before the manifest was asked, and the second was a traceback)."""
    u = tmp_path / "u"
    assert invoke("synth", "--out", u, "--motions", "2", "--quiet").exit_code == 0
    before = (u / "truth" / "expected.json").read_bytes()
    for n, says in (("0", "--with-faults"), ("5000", "usable ones")):
        r = invoke("synth", "--out", u, "--motions", n, "--quiet")
        assert r.exit_code == 2 and "--motions" in r.output and says in r.output, r.output
        assert (u / "truth" / "expected.json").read_bytes() == before
        assert len(list((u / "kitml").glob("*_fke.csv"))) == 2


# ----------------------------------------------------------------- the console script
def test_the_console_script_keeps_the_exit_status_of_a_fast_exit(monkeypatch):
    """label asks for the fast exit (os._exit after the atexit callbacks): --strict's status
    1, a ClickException's 1 and a usage error's 2 must still reach the shell."""
    import atexit
    import os
    import threading

    import contactprep.cli as cli

    class Exited(Exception):
        pass

    codes = []

    def fake_exit(code):
        codes.append(code)
        raise Exited

    monkeypatch.setattr(os, "_exit", fake_exit)
    monkeypatch.setattr(atexit, "_run_exitfuncs", lambda: None, raising=False)  # not pytest's
    monkeypatch.setattr(threading, "enumerate", lambda: [threading.main_thread()])
    for status, want in ((1, 1), (2, 2), (0, 0), (None, 0), ("Error: stopped", 1)):
        def fake_main(status=status):
            cli.exit_fast()
            raise SystemExit(status)

        monkeypatch.setattr(cli, "main", fake_main)
        monkeypatch.setattr(cli, "_EXIT_FAST", False)
        with pytest.raises(Exited):
            cli.run()
        assert codes[-1] == want, (status, codes)
    # Without the request: the ordinary SystemExit, no os._exit.
    monkeypatch.setattr(cli, "_EXIT_FAST", False)
    monkeypatch.setattr(cli, "main", lambda: (_ for _ in ()).throw(SystemExit(3)))
    with pytest.raises(SystemExit) as info:
        cli.run()
    assert info.value.code == 3 and len(codes) == 5


# ----------------------------------------------------------------- shared options
def test_cannot_write_names_the_file_the_system_names():
    from contactprep.cli._options import cannot_write

    err = cannot_write(PermissionError(13, "Permission denied", "/data/out/.m.jsonl.tmp"), "/data/out/m.jsonl")
    assert err.message == "cannot write /data/out/.m.jsonl.tmp: Permission denied"
    assert cannot_write(OSError("disk gone"), "OUT").message == "cannot write OUT: disk gone"


def test_an_input_folder_option_refuses_a_file(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("")
    r = invoke("match", "--kitml", afile, "--amass", tmp_path, "--out", tmp_path / "m.jsonl")
    assert r.exit_code == 2 and "Invalid value for '--kitml'" in r.output and "is a file" in r.output, r.output
    assert not (tmp_path / "m.jsonl").exists()


def test_label_progress_and_error_lines_go_to_stderr(label_setup, monkeypatch):
    from contactprep import label

    def fake_label_all(*args, log, **kw):
        log("error 00003: NaN poses")
        return _summary(labelled=["00001"], errors={"00003": "NaN poses"})

    monkeypatch.setattr(label, "label_all", fake_label_all)
    r = invoke(*label_setup[1])
    assert r.exit_code == 0, r.output
    assert "error 00003: NaN poses" in r.stderr and "error 00003" not in r.stdout
    assert r.stdout.startswith("labelled 1 motion(s) this run")
