"""The KIT-ML CSV read with the compiled parser against the pyarrow path it falls back to.

    python benchmarks/kitml_parse.py              # 300 motions of a synth universe, 7 rounds
    python benchmarks/kitml_parse.py --quick      # 24 motions, 3 rounds

``kitml.read_fke`` reads a plain ``_fke.csv`` with ``_fke.parse_into`` (C, built at install
where a compiler is found) and otherwise with pyarrow's CSV reader; both give the same
float32 array, to the bit. This script makes a ``synth`` universe, reads every ``_fke.csv``
once to warm the page cache, then alternates the two paths (the compiled module switched
off by setting ``kitml._fke`` to None for the pyarrow rounds) over the same files, one
thread. It prints each round's files/s, the medians, the spread, and the ratio of the
median times, and checks the arrays are equal. Without a built parser it says so and stops.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from contactprep import synth
from contactprep.io import kitml


def _read_all(files):
    t0 = time.perf_counter()
    arrays = [kitml.read_fke(f) for f in files]
    return time.perf_counter() - t0, arrays


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--motions", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="24 motions, 3 rounds")
    a = ap.parse_args(argv)
    if a.quick:
        a.motions, a.rounds = 24, 3
    compiled = kitml._fke
    if compiled is None:
        print("the compiled parser (contactprep/io/_fke.c) is not built here: nothing to compare")
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "u"
        synth.make_universe(root, n_motions=a.motions, seed=a.seed, progress=False)
        files = sorted(root.rglob("*_fke.csv"))
        nbytes = sum(f.stat().st_size for f in files)
        frames = 0
        for f in files:  # warm the page cache and pyarrow's import
            frames += len(kitml.read_fke(f))
        kitml._fke = None
        kitml.read_fke(files[0])
        kitml._fke = compiled
        print(f"{len(files)} files, {nbytes / 1e6:.1f} MB, {frames} frames "
              f"(mean {nbytes / len(files) / 1e3:.0f} kB a file)")
        t_c, t_a = [], []
        try:
            for r in range(a.rounds):
                kitml._fke = compiled
                dt, ours = _read_all(files)
                t_c.append(dt)
                kitml._fke = None
                dt, theirs = _read_all(files)
                t_a.append(dt)
                same = all(np.array_equal(x, y) for x, y in zip(ours, theirs))
                print(f"round {r + 1}: compiled {len(files) / t_c[-1]:,.0f} files/s, "
                      f"pyarrow {len(files) / t_a[-1]:,.0f} files/s, arrays equal: {same}")
                if not same:
                    print("the two paths disagree")
                    return 1
        finally:
            kitml._fke = compiled
    med_c, med_a = statistics.median(t_c), statistics.median(t_a)
    print(f"compiled: {len(files) / med_c:,.0f} files/s median "
          f"({len(files) / max(t_c):,.0f}-{len(files) / min(t_c):,.0f}), "
          f"{1e3 * med_c / len(files):.2f} ms a file")
    print(f"pyarrow:  {len(files) / med_a:,.0f} files/s median "
          f"({len(files) / max(t_a):,.0f}-{len(files) / min(t_a):,.0f}), "
          f"{1e3 * med_a / len(files):.2f} ms a file")
    ratios = sorted(ta / tc for tc, ta in zip(t_c, t_a))
    print(f"pyarrow path / compiled: {med_a / med_c:.2f}x (per round {ratios[0]:.2f}-{ratios[-1]:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
