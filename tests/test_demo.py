"""`contactprep demo --quick` end to end: synth -> ... -> generate, from nothing."""
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from contactprep.cli.demo import command as demo_cli
from contactprep.demo import MARKER, prepare_folder, settings_for
from contactprep.io import InputError

STAGES = ("synth", "match", "label", "train", "evaluate", "plot-contacts", "generate")


def test_demo_quick_end_to_end(tmp_path):
    out = tmp_path / "demo"
    res = CliRunner().invoke(demo_cli, ["--out", str(out), "--quick", "--quiet"])
    assert res.exit_code == 0, res.output + repr(res.exception)
    text = res.output
    # every stage announced in order, with its time and output
    done = re.findall(r"^\[(\d)/7\] ([a-z-]+): (\d+\.\d) s .*-> (.+)$", text, flags=re.M)
    assert [(int(n), name) for n, name, _, _ in done] == list(enumerate(STAGES, start=1))
    # the metrics table, printed and saved
    metrics = out / "eval" / "metrics.md"
    table = metrics.read_text()
    for block in ("Average Positional Error (m)", "Average Variance Error (m)",
                  "Contact Weighted Velocity (m/s)"):
        assert block in table and block in text
    assert re.search(r"^\| \(iii\) \| \d+\.\d{3} \|", table, flags=re.M)
    # the figure and the animation exist, are non-empty, and their paths are printed
    figure = out / "contacts.png"
    assert figure.read_bytes().startswith(b"\x89PNG") and figure.stat().st_size > 10_000
    m = re.search(r"^  animation: (.+)$", text, flags=re.M)
    animation = Path(m.group(1))  # absolute: --out was
    assert animation.suffix in (".gif", ".mp4") and animation.stat().st_size > 1000
    assert animation.parent == out / "generated"
    assert re.search(rf"^  figure: +{re.escape(str(figure))}$", text, flags=re.M)
    assert (out / "run" / "best.pt").stat().st_size > 0
    assert (out / "generated_contacts.png").stat().st_size > 0
    clean = out / "generated_clean_feet.png"
    assert clean.read_bytes().startswith(b"\x89PNG")
    assert re.search(rf"^  feet before/after clean-up: {re.escape(str(clean))}$", text, flags=re.M)


def test_prepare_folder_clears_only_a_demo_folder(tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    with pytest.raises(InputError, match="not made by `contactprep demo`"):
        prepare_folder(foreign)
    assert (foreign / "thesis.tex").read_text() == "precious"

    demo = prepare_folder(tmp_path / "demo")
    (demo / "shards").mkdir()
    (demo / "shards" / "old.h5").write_bytes(b"x")
    (demo / "contacts.png").write_bytes(b"x")
    (demo / "notes.txt").write_text("kept")  # not a demo output: left alone
    prepare_folder(demo)
    assert sorted(p.name for p in demo.iterdir()) == sorted([MARKER, "notes.txt"])


def test_an_unwritable_out_is_a_message(tmp_path):
    (tmp_path / "afile").write_text("")
    r = CliRunner().invoke(demo_cli, ["--quick", "--quiet", "--out", str(tmp_path / "afile" / "sub")])
    assert r.exit_code == 1 and r.output.startswith("Error: cannot write ") and "Not a directory" in r.output


def test_settings():
    assert (settings_for().motions, settings_for().epochs) == (128, 60)
    q = settings_for(quick=True)
    assert (q.motions, q.epochs, q.eval_samples) == (16, 4, 2)
    assert settings_for(quick=True, motions=8, epochs=2).motions == 8
    with pytest.raises(ValueError, match="at least 4 motions"):
        settings_for(motions=3)
