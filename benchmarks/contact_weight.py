"""What ``--contact-weight`` does: a sweep on synthetic shards (the report's §4.2).

One synthetic universe (``contactprep synth``, 128 motions) goes through match and label
once; then, for each contact weight and seed, a small model (1 layer, width 48, the default
MiniLM text encoder, lr 1e-3, batch 16) trains for 60 epochs on one thread and is
evaluated on the validation split (protocol ii: 3 samples per text, metrics averaged).
Two runs go side by side (one per core). Printed per weight, medians over the seeds:

- val recon (text / motion branch, SmoothL1 on normalised features) at the last epoch,
- val contact BCE (text / motion) and the BCE of predicting each channel's mean,
- ``vel``: the velocity term of the motion branch (m/s, contact-weighted decoded foot speed),
- ``contact_share``: weight x (the 4 contact terms) / (the 2 recon terms) at the last epoch,
  i.e. how large the contact loss is next to TEMOS's own,
- CWV (mean over the 4 foot joints, m/s; lower = less foot sliding) and APE / AVE of
  the root joint (m), all of generated motions against the validation set.

The report chose its weight (1e-6) "so that original loss and contact loss have the same
order of magnitude" in its own units; ``contact_share`` shows where that holds in ours
(velocity in m/s), and the other columns what each weight does to the motion.

    python benchmarks/contact_weight.py              # 6 weights x 3 seeds, ~5 minutes
    python benchmarks/contact_weight.py --quick      # 2 weights x 1 seed, 10 epochs, 48 motions
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from _shards import add_sweep_options, make_shards  # benchmarks/_shards.py, beside this script

MODEL = {"latent_dim": 48, "ff_size": 96, "num_layers": 1, "num_heads": 2, "dropout": 0.0}


def one_run(shards: str, out: str, weight: float, seed: int, epochs: int) -> dict:
    """Train and evaluate one (weight, seed); returns the numbers of one table row."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import json

    import torch

    torch.set_num_threads(1)
    from contactprep import evaluate, train
    from contactprep.model.contact_loss import ContactLoss

    t0 = time.perf_counter()
    # The loss this sweep was written for: weight x (BCE + sum_j p_j |v_j|), v in m/s (the
    # trainer's default before the contact-loss presets).
    loss = ContactLoss("m/s", bce_weight=weight, velocity_weight=weight, power=1, unit="m/s")
    res = train.train(shards, out, epochs=epochs, batch_size=16, lr=1e-3, contact_loss=loss,
                      seed=seed, device="cpu", quiet=True, log_every=1000, model_config=MODEL)
    seconds = time.perf_counter() - t0
    val = [r for r in map(json.loads, (Path(out) / "metrics.jsonl").read_text().splitlines())
           if r["split"] == "val"]
    ev = evaluate.evaluate_checkpoint(res["last"], shards, split="val", samples=3, seed=seed,
                                      progress=False)["ii"]
    row = {k: val[-1].get(k, float("nan")) for k in
           ("recon_text", "recon_motion", "bce_text", "bce_motion")}
    contact = sum(val[-1].get(k, 0.0) for k in ("bce_text", "vel_text", "bce_motion", "vel_motion"))
    row.update(recon_text_0=val[0]["recon_text"], recon_motion_0=val[0]["recon_motion"],
               vel=val[-1].get("vel_motion", float("nan")),
               contact_share=weight * contact / (row["recon_text"] + row["recon_motion"]),
               cwv=statistics.fmean(ev["CWV"]), ape_root=ev["APE_root"], ave_root=ev["AVE_root"],
               train_s=seconds)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", default="0,1e-6,1e-3,1e-2,1e-1,1")
    add_sweep_options(ap, motions=128, quick="a smoke run: weights 0,1e-1, seed 0, 10 epochs, 48 motions")
    a = ap.parse_args(argv)
    if a.quick:
        a.weights, a.seeds, a.epochs, a.motions = "0,1e-1", "0", 10, 48
    weights = [float(w) for w in a.weights.split(",")]
    seeds = [int(s) for s in a.seeds.split(",")]

    with tempfile.TemporaryDirectory(prefix="contact_weight_") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        shards = make_shards(root, a.motions)
        print(f"synth + match + label of {a.motions} motions: {time.perf_counter() - t0:.1f} s")
        jobs = {(w, s): (str(shards), str(root / f"run_{w:g}_{s}"), w, s, a.epochs)
                for w in weights for s in seeds}
        with ProcessPoolExecutor(a.workers, mp_context=get_context("spawn")) as pool:
            futures = {k: pool.submit(one_run, *args) for k, args in jobs.items()}
            rows = {k: f.result() for k, f in futures.items()}
        from contactprep.data import channel_mean_bce, load_motions

        baseline = channel_mean_bce(load_motions(shards).splits["val"])

    def med(w, key):
        return statistics.median(rows[(w, s)][key] for s in seeds)

    print(f"{a.epochs} epochs, seeds {a.seeds}, medians; val contact BCE of the channel means: "
          f"{baseline:.3f}; val recon at epoch 0: text {med(weights[0], 'recon_text_0'):.3f}, "
          f"motion {med(weights[0], 'recon_motion_0'):.3f}")
    cols = ("recon_text", "recon_motion", "bce_text", "bce_motion", "vel", "contact_share", "cwv",
            "ape_root", "ave_root", "train_s")
    print("| weight | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for w in weights:
        fmt = {"train_s": "{:.0f}", "contact_share": "{:.2g}"}
        cells = (fmt.get(c, "{:.3f}").format(med(w, c)) for c in cols)
        print(f"| {w:g} | " + " | ".join(cells) + " |")
    print("per seed (" + ", ".join(map(str, seeds)) + "):")
    for w in weights:
        per = {c: "/".join(f"{rows[(w, s)][c]:.3f}" for s in seeds)
               for c in ("bce_motion", "cwv", "ape_root")}
        print(f"  weight {w:g}: " + "  ".join(f"{c} {v}" for c, v in per.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
