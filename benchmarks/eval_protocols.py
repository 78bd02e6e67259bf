"""How far apart the two evaluation protocols are: TEMOS's ("temos", the default) and ours
("contactprep"), on one trained model's samples of a synthetic universe.

Makes a synthetic universe (``synth`` -> ``match`` -> ``label``), trains a small model for a
few epochs, draws the samples of one split once (``evaluate.sample_split``: the same
motions for both protocols) and scores them under each protocol. Prints per row (i)/(ii)/
(iii) and metric the two values and their relative gap, the wall time of scoring, and a last
line ``max_gap=<largest relative gap>``.

    python benchmarks/eval_protocols.py            # 160 motions, 40 epochs: a few minutes
    python benchmarks/eval_protocols.py --quick    # smoke run
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from _shards import make_shards  # benchmarks/_shards.py, beside this script

MODEL = dict(latent_dim=64, ff_size=128, num_layers=2, num_heads=4)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--motions", type=int, default=160)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--split", default="test")
    ap.add_argument("--quick", action="store_true", help="48 motions, 3 epochs, 3 samples")
    a = ap.parse_args(argv)
    if a.quick:
        a.motions, a.epochs, a.samples = 48, 3, 3
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    import torch

    from contactprep import evaluate as E
    from contactprep import train
    from contactprep.io.shards import open_shards

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    with tempfile.TemporaryDirectory(prefix="eval_protocols_") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        make_shards(root, a.motions)
        res = train.train(root / "shards", root / "run", epochs=a.epochs, batch_size=16, lr=1e-3,
                          contact_weight=0.0, seed=0, device="cpu", quiet=True, log_every=1000,
                          model_config=MODEL)
        print(f"synth + match + label + train ({a.motions} motions, {a.epochs} epochs): "
              f"{time.perf_counter() - t0:.1f} s")
        model, _, eval_set, _ = E.load_split_model(res["last"], open_shards(root / "shards"),
                                                   split=a.split)
        drawn = E.sample_split(model, eval_set, split=a.split, samples=a.samples, seed=0,
                               progress=False, description="first")
        refs = dict(zip(eval_set["ids"], eval_set["joints"]))
        cons = dict(zip(eval_set["ids"], eval_set["contacts"]))
        scored, seconds = {}, {}
        for name in ("temos", "contactprep"):
            t0 = time.perf_counter()
            scored[name] = E.score_samples(drawn["samples"], refs, cons, protocol=name)
            seconds[name] = time.perf_counter() - t0
    n = len(eval_set["ids"])
    print(f"{n} {a.split} motions x {a.samples} samples; scoring: temos {seconds['temos']:.2f} s, "
          f"contactprep {seconds['contactprep']:.2f} s")
    print("| row | metric | temos | contactprep | contactprep / temos - 1 |\n|---|---|---:|---:|---:|")
    gaps = []
    for row in ("i", "ii", "iii"):
        for k in E.METRIC_KEYS:
            t, c = scored["temos"][row][k], scored["contactprep"][row][k]
            gap = c / t - 1 if t else float("nan")
            gaps.append(abs(gap))
            print(f"| ({row}) | {k} | {t:.4f} | {c:.4f} | {gap:+.2%} |")
        cwv_t, cwv_c = scored["temos"][row]["CWV"], scored["contactprep"][row]["CWV"]
        if cwv_t is not None:
            same = all(abs(x - y) <= 1e-6 * max(abs(x), 1e-12) for x, y in zip(cwv_t, cwv_c))
            print(f"| ({row}) | CWV (4 columns) | {cwv_t[0]:.4f} ... | {cwv_c[0]:.4f} ... | "
                  f"{'equal (both at 12.5 fps)' if same else 'differ'} |")
    print(f"max_gap={max(gaps):.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
