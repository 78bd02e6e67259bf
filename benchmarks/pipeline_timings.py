"""Wall and CPU time of the stages without a reference to race: synth, match, demo --quick.

Targets from the issues: ``contactprep synth`` of 1000 motions in about a minute (#2),
``match`` in seconds (#2), ``contactprep demo --quick`` short enough for CI (#6). Each is run
``--repeats`` times in a fresh folder; printed: the median wall time (and its CPU time) and
the spread. Match runs on the universe that synth wrote (files in the page cache), once
with the default streamed NaN/Inf scan of the AMASS poses and once with headers only.

    python benchmarks/pipeline_timings.py             # 1000 motions, 3 repeats, ~2 minutes
    python benchmarks/pipeline_timings.py --full-demo 3   # also the default demo, 3 times
    python benchmarks/pipeline_timings.py --quick     # 100 motions, 1 repeat
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path


def timed(fn, *args, **kwargs):
    """(wall seconds, process CPU seconds, result) of fn(*args, **kwargs)."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args, **kwargs)
    return time.perf_counter() - w0, time.process_time() - c0, out


def report(name, runs, target):
    walls = [w for w, _ in runs]
    cpu = statistics.median(c for _, c in runs)
    print(f"{name:<44} median {statistics.median(walls):6.1f} s wall ({cpu:.1f} s CPU), "
          f"min {min(walls):.1f}, max {max(walls):.1f}, n={len(walls)}   target: {target}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--motions", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--full-demo", type=int, default=0, metavar="N",
                    help="also time the default `contactprep demo` (5-minute target) N times")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.motions, a.repeats = 100, 1

    from contactprep import demo, match, synth

    synth_runs, match_runs, header_runs, demo_runs = [], [], [], []
    with tempfile.TemporaryDirectory(prefix="pipeline_timings_") as tmp:
        root = Path(tmp)
        for r in range(a.repeats):
            u = root / f"u{r}"
            w, c, s = timed(synth.make_universe, u, n_motions=a.motions, seed=r,
                            with_faults=True, progress=False)
            synth_runs.append((w, c))
            n_ids, frames = len(s["ids"]), s["frames"]
            w, c, recs = timed(match.match_all, u / "kitml", u / "amass", progress=False)
            match_runs.append((w, c))
            w, c, _ = timed(match.match_all, u / "kitml", u / "amass", progress=False,
                            check_values=False)
            header_runs.append((w, c))
            shutil.rmtree(u)
            w, c, _ = timed(demo.run_demo, root / f"demo{r}", quick=True, seed=r,
                            echo=lambda *_: None, progress=False)
            demo_runs.append((w, c))
            shutil.rmtree(root / f"demo{r}")
        full_runs = []
        for r in range(a.full_demo):
            w, c, _ = timed(demo.run_demo, root / "full", seed=r, echo=lambda *_: None,
                            progress=False)
            full_runs.append((w, c))
            shutil.rmtree(root / "full")
    print(f"synthetic universe: {a.motions} clean motions + faults = {n_ids} ids, "
          f"{frames:,} AMASS frames (last repeat); {len(recs)} match records")
    report(f"synth --motions {a.motions} --with-faults", synth_runs, "about 1 minute (#2)")
    report(f"match, {n_ids} ids, NaN/Inf scan (default)", match_runs, "seconds (#2)")
    report(f"match, {n_ids} ids, --header-only", header_runs, "seconds (#2)")
    report("demo --quick (16 motions, 4 epochs)", demo_runs, "CI's shortest setting (#6)")
    if full_runs:
        report("demo (128 motions, 60 epochs)", full_runs, "5 minutes (#6)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
