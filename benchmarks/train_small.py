"""A small training run end to end, as a check or a first try of the README makes it.

``contactprep synth`` of its default universe (24 motions: 14 for training, so one step an
epoch at batch 32), ``match`` and ``label`` once; then ``contactprep train`` of the small
model (``--latent-dim 64 --ff-size 128 --num-layers 2 --num-heads 4``, the default loss,
every other flag the trainer's) for ``--epochs`` epochs on one thread, ``--repeats``
times. On such data an epoch is a step or two, so what happens once an epoch (validation,
checkpoints) weighs as much as the steps themselves.

``--against DIR``: the same runs with the package of another checkout (``PYTHONPATH=DIR``,
e.g. a ``git worktree`` of an older commit), interleaved with this one's run by run, so
the two are measured side by side on the same machine state; printed then also the ratio
of the medians and whether the two trees wrote the same checkpoints (``last.pt`` and
``best.pt`` compared tensor by tensor: a speed-up must not change what is trained).

Printed: per tree the median wall time of a run with its min and max, the CPU time, and
last ``train_small_s=<median of this tree>``.

    python benchmarks/train_small.py                          # 200 epochs, 3 repeats
    python benchmarks/train_small.py --against /tmp/old       # side by side with a worktree
    python benchmarks/train_small.py --quick                  # smoke run: 3 epochs, 1 repeat
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
SMALL = ["--latent-dim", "64", "--ff-size", "128", "--num-layers", "2", "--num-heads", "4"]


def _env(code):
    return dict(os.environ, PYTHONPATH=str(code), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")


def package_of(code, cwd) -> Path:
    """The contactprep package a child started as :func:`cli` starts it imports."""
    out = subprocess.run([sys.executable, "-c", "import contactprep; print(contactprep.__file__)"],
                         env=_env(code), cwd=cwd, check=True, capture_output=True, text=True)
    return Path(out.stdout.strip()).resolve().parent


def cli(args, code=HERE, cwd=None):
    """Run ``python -m contactprep ARGS`` with ``code`` first on the path, on one thread ->
    (wall seconds, CPU seconds of the child). ``cwd`` must not hold a contactprep/ of its
    own: ``-m`` puts the working folder before PYTHONPATH."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "contactprep", *map(str, args)], env=_env(code), cwd=cwd,
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def same_checkpoint(a: Path, b: Path) -> bool:
    """Whether two checkpoint files hold the same data, tensor by tensor."""
    import torch

    def eq(x, y):
        if isinstance(x, torch.Tensor):
            return isinstance(y, torch.Tensor) and torch.equal(x, y)
        if isinstance(x, dict):
            return isinstance(y, dict) and x.keys() == y.keys() and all(eq(x[k], y[k]) for k in x)
        if isinstance(x, (list, tuple)):
            return len(x) == len(y) and all(eq(u, v) for u, v in zip(x, y))
        return x == y

    return eq(torch.load(a, weights_only=True), torch.load(b, weights_only=True))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--epochs", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=61, help="synth universe seed")
    ap.add_argument("--against", type=Path, default=None, metavar="DIR",
                    help="another checkout's folder (holding contactprep/) to race")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.epochs, a.repeats = 3, 1
    trees = {"this": HERE} | ({"against": a.against.resolve()} if a.against else {})
    with tempfile.TemporaryDirectory(prefix="train_small_") as tmp:
        root = Path(tmp)
        for name, code in trees.items():  # each child runs the tree it is meant to
            got = package_of(code, root)
            if got != (code / "contactprep").resolve():
                raise SystemExit(f"{name}: a child started from {code} imports {got}")
        data = root / "data"
        cli(["synth", "--out", data, "--seed", a.seed, "--quiet"], cwd=root)
        cli(["match", "--kitml", data / "kitml", "--amass", data / "amass", "--out", root / "m.jsonl"],
            cwd=root)
        cli(["label", "--matches", root / "m.jsonl", "--kitml", data / "kitml", "--amass",
             data / "amass", "--body-models", data / "body_models", "--out", root / "shards",
             "--quiet"], cwd=root)
        times = {name: [] for name in trees}
        for r in range(a.repeats):
            for name, code in trees.items():
                out = root / f"{name}{r}"
                times[name].append(cli(["train", "--shards", root / "shards", "--out", out,
                                        "--epochs", a.epochs, *SMALL, "--quiet"], code, cwd=root))
        print(f"contactprep train, small model, {a.epochs} epochs on synth --seed {a.seed} "
              f"(24 motions), one thread, {a.repeats} runs per tree, interleaved")
        for name, runs in times.items():
            walls = [w for w, _ in runs]
            print(f"  {name:<8} {trees[name]}: median {statistics.median(walls):6.1f} s wall "
                  f"({statistics.median(c for _, c in runs):.1f} s CPU), min {min(walls):.1f}, "
                  f"max {max(walls):.1f}")
        if a.against:
            med = {n: statistics.median(w for w, _ in runs) for n, runs in times.items()}
            same = all(same_checkpoint(root / "this0" / f, root / "against0" / f)
                       for f in ("last.pt", "best.pt"))
            print(f"  against / this: {med['against'] / med['this']:.3f}x; "
                  f"same checkpoints: {'yes' if same else 'NO'}")
    print(f"train_small_s={statistics.median(w for w, _ in times['this']):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
