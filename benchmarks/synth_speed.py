"""How fast ``contactprep.synth`` makes motions: ``make_sequence`` over its 8 kinds.

Each round runs in a child process on one thread: every kind once to warm up, then
``--motions`` motions of ``--seconds`` s at ``--fps`` per kind (seeds 0..motions-1).
Printed per tree: total frames / total time of a round, the median over ``--rounds``
rounds with min and max, then ``synth_frames_per_s=<median of this tree>``.

``--against DIR``: the same rounds with the package of another checkout (``PYTHONPATH=DIR``,
e.g. a ``git worktree`` of an older commit), alternating with this tree's round by round,
so both are measured in the same machine state; the ratio of the medians is printed too.
The children run from a folder without a ``contactprep/`` of its own.

    python benchmarks/synth_speed.py                        # 5 rounds, 3 x 10 s per kind
    python benchmarks/synth_speed.py --against /tmp/old     # side by side with a worktree
    python benchmarks/synth_speed.py --quick                # smoke run
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import numpy as np
from contactprep import synth
from contactprep.synth.gaits import KINDS
motions, seconds, fps = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
model = synth.synthetic_model()
for kind in KINDS:  # warm-up: imports, caches
    synth.make_sequence(kind, fps, 1.0, np.random.default_rng(0), model)
frames, t0 = 0, time.perf_counter()
for kind in KINDS:
    for seed in range(motions):
        frames += len(synth.make_sequence(kind, fps, seconds, np.random.default_rng(seed), model)[0])
print(json.dumps({"frames": frames, "seconds": time.perf_counter() - t0}))
"""


def one_round(code: Path, args, cwd) -> float:
    """Frames per second of one child round with ``code`` first on the path."""
    env = dict(os.environ, PYTHONPATH=str(code), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", CHILD, str(args.motions), str(args.seconds),
                          str(args.fps)], env=env, cwd=cwd, check=True, capture_output=True,
                         text=True).stdout
    r = json.loads(out)
    return r["frames"] / r["seconds"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--against", type=Path, help="another checkout, measured alternately")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--motions", type=int, default=3, help="motions per kind and round")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--fps", type=float, default=100.0)
    ap.add_argument("--quick", action="store_true", help="1 round, 1 motion of 2 s per kind")
    args = ap.parse_args(argv)
    if args.quick:
        args.rounds, args.motions, args.seconds = 1, 1, 2.0
    trees = {"this": HERE} | ({"against": args.against.resolve()} if args.against else {})
    rates = {name: [] for name in trees}
    with tempfile.TemporaryDirectory() as cwd:
        for _ in range(args.rounds):
            for name, code in trees.items():
                rates[name].append(one_round(code, args, cwd))
    print(f"make_sequence, 8 kinds x {args.motions} x {args.seconds:g} s at {args.fps:g} fps, "
          f"{args.rounds} round(s), one thread")
    for name, v in rates.items():
        print(f"{name} ({trees[name]}): median {statistics.median(v):,.0f} frames/s "
              f"(min {min(v):,.0f}, max {max(v):,.0f})")
    if args.against:
        print(f"ratio this / against: "
              f"{statistics.median(rates['this']) / statistics.median(rates['against']):.3f}")
    print(f"synth_frames_per_s={statistics.median(rates['this']):.0f}")


if __name__ == "__main__":
    main()
