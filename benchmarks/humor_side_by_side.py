"""``contactprep label`` against HuMoR's own preprocessing script, side by side, from the CLI.

    python benchmarks/humor_side_by_side.py --humor ~/src/humor          # 1500 motions
    python benchmarks/humor_side_by_side.py --humor ~/src/humor --quick  # 300 motions

HuMoR's ``humor/scripts/process_amass_data.py`` (github:davrempe/humor, your checkout; it
needs torch, smplx, scikit-learn and opencv, and this script stubs only its ``viz.utils``
import, which the script never calls with its defaults) is run unchanged in a fresh
interpreter on AMASS sequences of a synthetic universe (``contactprep synth --seed``), and
``contactprep label --workers W`` in a fresh interpreter on the whole universe, alternating
ours / HuMoR's / ours / ... Both rates are input AMASS frames over the command's wall time,
interpreter start-up and every write included. HuMoR's script runs one sequence after
another at a rate that does not depend on how many there are, so it is given a random
``--humor-motions`` of the universe's sequences (each run the same ones) to keep the
benchmark short; the frames it saw are printed.

Last line: ``humor_ratio=<median ours / median HuMoR>``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import random
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

# HuMoR's script imports viz.utils (pyrender, trimesh) at the top; nothing there is called
# unless its VIZ_* switches are on, so a stub stands in for it.
_RUNNER = textwrap.dedent("""
    import os, runpy, sys, types
    humor, amass, smplh, out = sys.argv[1:5]
    viz = types.ModuleType("viz.utils")
    viz.viz_smpl_seq = lambda *a, **k: None
    sys.modules["viz"], sys.modules["viz.utils"] = types.ModuleType("viz"), viz
    script = os.path.join(humor, "humor", "scripts", "process_amass_data.py")
    os.chdir(os.path.dirname(os.path.dirname(script)))
    sys.argv = [script, "--amass-root", amass, "--out", out, "--smplh-root", smplh,
                "--datasets", *sys.argv[5:]]
    runpy.run_path(script, run_name="__main__")
""")


def _wall(cmd, **kw) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, **kw)
    return time.perf_counter() - t


def _subset(universe: Path, matches: list, n: int, seed: int, root: Path) -> int:
    """Fill ``root`` with symlinks to ``n`` random sequences of the universe; their frames."""
    pick = random.Random(seed).sample(matches, min(n, len(matches)))
    for m in pick:
        dst = root / m["amass_path"]
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(universe / "amass" / m["amass_path"], dst)
    return sum(m["amass_frames"] for m in pick)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--humor", type=Path, required=True, help="a checkout of davrempe/humor")
    ap.add_argument("--motions", type=int, default=1500)
    ap.add_argument("--seed", type=int, default=5, help="universe seed")
    ap.add_argument("--humor-motions", type=int, default=150)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2, help="HuMoR runs (ours: one more)")
    ap.add_argument("--work", type=Path, help="keep the universe here (default: a temp dir)")
    ap.add_argument("--quick", action="store_true", help="300 motions, 60 for HuMoR, 1 round")
    a = ap.parse_args()
    if a.quick:
        a.motions, a.humor_motions, a.rounds = 300, 60, 1
    script = a.humor / "humor" / "scripts" / "process_amass_data.py"
    if not script.is_file():
        sys.exit(f"{a.humor}: no humor/scripts/process_amass_data.py (not a HuMoR checkout)")
    for mod, pkg in (("sklearn", "scikit-learn"), ("cv2", "opencv-python-headless"), ("smplx", "smplx")):
        try:
            __import__(mod)
        except ImportError:
            sys.exit(f"HuMoR's script needs {pkg}: pip install {pkg}")

    work = a.work or Path(tempfile.mkdtemp(prefix="humor_sbs_"))
    try:
        side_by_side(a, work)
    finally:
        if not a.work:
            shutil.rmtree(work, ignore_errors=True)


def side_by_side(a, work: Path) -> None:
    """Make (or reuse) the universe in ``work``, alternate the two commands, print."""
    u = work / "u"
    cli = [sys.executable, "-m", "contactprep"]
    if not (u / "matches.jsonl").is_file():
        subprocess.run(cli + ["synth", "--out", str(u), "--motions", str(a.motions), "--seed",
                              str(a.seed), "--quiet"], check=True)
        subprocess.run(cli + ["match", "--kitml", str(u / "kitml"), "--amass", str(u / "amass"),
                              "--out", str(u / "matches.jsonl")], check=True, stdout=subprocess.DEVNULL)
    matches = [json.loads(line) for line in open(u / "matches.jsonl")]
    ours_frames = sum(m["amass_frames"] for m in matches)
    sub = work / "humor_amass"
    shutil.rmtree(sub, ignore_errors=True)
    humor_frames = _subset(u, matches, a.humor_motions, a.seed, sub)
    datasets = sorted(p.name for p in sub.iterdir())
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load "
          f"{os.getloadavg()[0]:.2f}; ours: {len(matches)} motions, {ours_frames} AMASS frames; "
          f"HuMoR: {a.humor_motions} of them, {humor_frames} frames")

    def ours() -> float:
        out = work / "shards"
        shutil.rmtree(out, ignore_errors=True)
        t = _wall(cli + ["label", "--matches", str(u / "matches.jsonl"), "--kitml", str(u / "kitml"),
                         "--amass", str(u / "amass"), "--body-models", str(u / "body_models"),
                         "--out", str(out), "--workers", str(a.workers), "--quiet"],
                  stdout=subprocess.DEVNULL)
        return ours_frames / t

    def humor() -> float:
        out = work / "humor_out"
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir()
        try:
            t = _wall([sys.executable, "-c", _RUNNER, str(a.humor.resolve()), str(sub.resolve()),
                       str((u / "body_models" / "smplh").resolve()), str(out.resolve()), *datasets],
                      stdout=subprocess.DEVNULL)
        except subprocess.CalledProcessError as err:
            sys.exit(f"HuMoR's script failed (exit status {err.returncode}; its error is above)")
        written = len(list(out.rglob("*.npz")))
        if written != a.humor_motions:  # it drops sequences under 1 s or on terrain (it read them)
            print(f"(HuMoR's script kept {written} of the {a.humor_motions} sequences it read)")
        return humor_frames / t

    ours_rates, humor_rates = [ours()], []
    for _ in range(a.rounds):
        humor_rates.append(humor())
        ours_rates.append(ours())
        print(f"ours {ours_rates[-2]:,.0f} / HuMoR {humor_rates[-1]:,.0f} / ours {ours_rates[-1]:,.0f} frames/s")
    mo, mh = statistics.median(ours_rates), statistics.median(humor_rates)
    print(f"ours (--workers {a.workers}): {', '.join(f'{r:,.0f}' for r in ours_rates)} frames/s, "
          f"median {mo:,.0f}; HuMoR's script: {', '.join(f'{r:,.0f}' for r in humor_rates)}, "
          f"median {mh:,.0f}")
    print(f"humor_ratio={mo / mh:.4g}")


if __name__ == "__main__":
    main()
