"""Every command of the README's walkthrough runs, in order, on a synthetic universe.

The lines come from README.md itself (``$ contactprep ...`` in the ``console`` block), so the
README cannot drift from the CLI. Training and evaluation are shrunk (a tiny model, two
steps, two samples) by appending options; every option the README shows is still parsed and
used.
"""
import json
import re
import shlex
from pathlib import Path

import pytest
from click.testing import CliRunner

from contactprep.cli import main

README = Path(__file__).resolve().parents[1] / "README.md"

# Appended to keep CI short; later options win in Click, so these override the README's.
SHRINK = {
    "train": ["--max-steps", "2", "--batch-size", "4", "--latent-dim", "16", "--ff-size", "32",
              "--num-layers", "1", "--num-heads", "2", "--quiet"],
    "evaluate": ["--samples", "2", "--quiet"],
    "generate": ["--samples", "1", "--seconds", "1.6"],
    "generate --split": ["--samples", "2", "--quiet"],  # the same samples evaluate draws
    "generate --split, one sample": ["--quiet"],  # row (i)'s one-sample run stays one sample
    "synth": ["--motions", "16", "--quiet"],
    "label": ["--quiet"],
    "match": ["--quiet"],
}


def walkthrough_commands():
    text = README.read_text("utf-8")
    blocks = re.findall(r"```console\n(.*?)```", text, flags=re.S)
    assert blocks, "README.md has no console block"
    return [shlex.split(line[2:]) for block in blocks for line in block.splitlines()
            if line.startswith("$ contactprep ")]


def test_readme_states_install_and_test_commands():
    """The README's install and test commands are the ones .ci/run runs, line for line, in a
    fresh clone of HEAD (so ignored or untracked files cannot help)."""
    text = README.read_text("utf-8")
    install = ["python3 -m venv .venv && . .venv/bin/activate",
               'pip install -e ".[test]" torch==2.13.0']
    assert "\n".join(f"    {ln}" for ln in install + ["contactprep demo"]) in text
    assert "\nRun the tests (same install):\n\n    pytest\n" in text
    assert "pytest --allow-skips" in text
    ci = (README.parent / ".ci" / "run").read_text("utf-8").splitlines()
    commands = [ln for ln in ci if ln.strip() and not ln.lstrip().startswith("#")]
    assert commands[-3:] == install + ["pytest"], commands
    clone = next(i for i, ln in enumerate(commands) if ln.startswith("git clone "))
    assert clone < commands.index(install[0])  # installed and tested in the clone
    assert any(ln.startswith('cd "$work/') for ln in commands[clone:])


def test_walkthrough_runs_in_order(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    commands = walkthrough_commands()
    stages = [argv[1] for argv in commands]
    for stage in ("synth", "match", "label", "plot-contacts", "train", "evaluate", "generate"):
        assert stage in stages, f"README walkthrough misses `contactprep {stage}`"
    runner = CliRunner()
    for argv in commands:
        args = argv[1:]
        if args[0] != "compare" and "--motions" not in args:
            key = "generate --split" if args[0] == "generate" and "--split" in args else args[0]
            if key == "generate --split" and args[args.index("--samples") + 1] == "1":
                key += ", one sample"
            args = args + SHRINK.get(key, [])
        result = runner.invoke(main, args, catch_exceptions=False)
        assert result.exit_code == 0, f"`{shlex.join(argv)}` failed:\n{result.output}"

    # What the walkthrough promises exists and holds what it should.
    records = [json.loads(line) for line in Path("matches.jsonl").read_text().splitlines()]
    expected = json.loads(Path("data/truth/expected.json").read_text())["status"]
    assert {r["id"]: r["status"] for r in records} == expected
    from contactprep import open_shards
    shards = open_shards("shards")
    assert sorted(shards) == sorted(k for k, v in expected.items() if v == "matched")
    assert Path("audit.png").stat().st_size > 0
    for run in ("contact", "plain"):
        assert Path(f"runs/{run}/best.pt").is_file() and Path(f"runs/{run}/last.pt").is_file()
        metrics = json.loads(Path(f"eval/{run}/metrics.json").read_text())
        assert "APE_root" in json.dumps(metrics)
    # TEMOS-format samples of the split, scored from the folder: evaluate's own numbers.
    direct = json.loads(Path("eval/contact/metrics.json").read_text())
    folder = json.loads(Path("eval/contact-samples/metrics.json").read_text())
    for row in ("i", "ii", "iii"):
        assert folder[row]["APE_root"] == direct[row]["APE_root"]
        assert folder[row]["CWV"] == direct[row]["CWV"]
    index = json.loads(Path("generated/index.json").read_text())
    assert index, "generate wrote no index entries"
    cleaned = json.loads(Path("cleaned/index.json").read_text())["motions"]
    assert len(cleaned) == 2 and all(Path("cleaned", m["raw_joints"]).is_file() for m in cleaned)
    for m in cleaned:  # the clean-up's figures the README quotes, the floor among them
        effect = m["clean_feet"]
        assert 0 <= effect["floor_ratio"] <= effect["slide_ratio"] + 1e-6 and effect["bone_change"] < 0.02

    # The README's Python API block runs as written, here, on what the walkthrough made.
    import numpy as np
    from contactprep.body import joints_from_poses
    from contactprep.synth import make_sequence, synthetic_model
    model = synthetic_model("neutral", 0)
    poses, trans, betas, _ = make_sequence("walk", 100.0, 2.0, np.random.default_rng(0), model)
    namespace = {"joints": joints_from_poses(model, poses, trans, betas)}
    block = re.search(r"```python\n(.*?)```", README.read_text("utf-8"), flags=re.S).group(1)
    exec(compile(block, "README.md", "exec"), namespace)
    assert namespace["c"].contacts.shape == (200, 4)
    assert namespace["feats"].shape == (1, 100, 64)
    assert namespace["rec"].mmm_joints.shape[1:] == (21, 3)


@pytest.mark.parametrize("stage", ["synth", "match", "label", "train", "evaluate", "generate",
                                   "plot-contacts", "demo"])
def test_every_stage_has_help(stage):
    result = CliRunner().invoke(main, [stage, "--help"])
    assert result.exit_code == 0 and "Usage: " in result.output and "--help" in result.output


def test_readme_reliability_block_is_the_printed_summary_format():
    """README.md quotes the reliability summary between conftest's markers, in the layout
    ReliabilityLog.lines() prints (conftest compares the two at the end of every run in which
    all reliability tests ran and passed, and fails on a difference)."""
    import conftest

    block = conftest.readme_block(README.read_text("utf-8"))
    assert [ln.split(":")[0] for ln in block] == ["inputs tried", "faults survived",
                                                  "other checks passed", "items lost"]
    assert block[-1].startswith("items lost: 0 of ")
    assert "no reliability tests ran" in conftest.ReliabilityLog().lines()[0]
