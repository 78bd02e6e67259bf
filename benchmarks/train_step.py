"""Training-step speed and memory: this trainer (a) vs the TEMOS-way reference mode (b).

Both compute the same model (full size: latent 256, ff 1024, 6 layers,
4 heads, contact head) and the same loss, at batch 32, on motions whose lengths are drawn
uniformly from 20..200 frames (12.5 fps) with a fixed seed, ``torch.set_num_threads(2)``:

  (a) ours: length-bucketed batches (shuffled buckets), text states cached once before
      training, fused scaled_dot_product_attention / memory-lean CPU attention and
      feed-forward, both decoder passes in one call, layers of stacks fed more than 6144
      tokens recomputed in backward (model/temos.py).
  (b) reference: random batches padded to their longest motion, tokenisation + frozen
      text-encoder forward every step, stock nn.Transformer*Layer, two decoder calls.

Each runs in its own subprocess so its peak memory (``ru_maxrss``: whole process, imports,
text model and data included) is its own.

The machine's cores are shared with other work, so (a) and (b) run in LOCK-STEP: one step
of (a), one step of (b), and so on, each process waiting for its turn; a load change hits
both alike. Per step we time the wait for the batch (DataLoader: sampler + collate + cached
text lookup) and the step itself (forward, every loss term, backward, AdamW). After the
warm-up steps both start a fresh epoch and step through all of it (32 batches of the 1024
motions: every bucket length once for (a)). Reported:
median step time over the measured steps, samples/s = 32 / median (and by
mean), their ratio by mean (total samples over total time, what a user sees) and by
median, peak memory and the share of the step spent waiting for data. Last line:
``train_step_s_bs32=<mean seconds per step of (a)>``.

    python benchmarks/train_step.py            # full: 2 warm-up steps + one epoch each (~7 min)
    python benchmarks/train_step.py --quick    # 1 + 3 steps, a smoke run
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

BATCH = 32
N_MOTIONS = 1024  # the data set the batches are drawn from (KIT-ML's train split: 1784)
LENGTHS = (20, 200)
SEED = 1234
WORDS = ("a person walks forward slowly then turns left and stops",
         "someone jumps twice", "the man runs in a circle", "a figure kicks with the right leg",
         "person waves both hands above the head while walking backwards",
         "a human crouches down picks something up and stands", "walking", "sitting down on a chair")


def make_items(n, seed):
    """n MotionItems with random (normalised-scale) features, contacts and 2 texts each."""
    import numpy as np
    import torch

    from contactprep.data import MotionItem

    rng = np.random.default_rng(seed)
    g = torch.Generator().manual_seed(seed)
    lengths = rng.integers(LENGTHS[0], LENGTHS[1] + 1, size=n)
    items = []
    for i, t in enumerate(lengths):
        feats = torch.randn(int(t), 64, generator=g)
        contacts = (torch.rand(int(t), 4, generator=g) > 0.5).float()
        texts = [f"{WORDS[(i + k) % len(WORDS)]} {i % 97}" for k in range(2)]
        items.append(MotionItem(f"{i:05d}", "train", feats, contacts, texts))
    return items


def child(mode):
    """One mode's process: set up, print 'ready', then one step per 'step' line on stdin
    (answering one JSON line each), and the process's peak memory on 'done'."""
    import torch

    torch.set_num_threads(2)
    from contactprep.data import BucketBatchSampler, Collate, MotionDataset
    from contactprep.model.contact_loss import CONTACT_LOSS_PRESETS
    from contactprep.model.temos import TemosConfig, build_model
    from contactprep.model.text import FrozenTextEncoder
    from contactprep.train import seed_everything, train_step

    reference = mode == "reference"
    seed_everything(SEED)
    items = make_items(N_MOTIONS, SEED)
    ds = MotionDataset(items, torch.zeros(64), torch.ones(64))
    text = FrozenTextEncoder()  # the offline default (all-MiniLM-L6-v2, hidden 384)
    t0 = time.perf_counter()
    if not reference:  # (a): every description encoded once, before training
        text.precompute(ds.all_texts())
        text.release()
    setup_text_s = time.perf_counter() - t0
    model = build_model(TemosConfig(text_hidden=text.hidden_size, reference=reference))
    model.attach_text_model(text).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    sampler = BucketBatchSampler(ds.lengths, BATCH, seed=SEED, bucketed=not reference)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler, num_workers=0,
                                         collate_fn=Collate(None if reference else text),
                                         generator=torch.Generator())
    dev = torch.device("cpu")
    epoch, it = 0, iter(loader)
    print(json.dumps({"ready": True, "text_setup_s": setup_text_s}), flush=True)
    for line in sys.stdin:
        if line.strip() == "done":
            break
        if line.strip() == "epoch":  # start a fresh epoch; answer its number of batches
            epoch += 1
            sampler.set_epoch(epoch)
            it = iter(loader)
            print(json.dumps({"batches": len(loader)}), flush=True)
            continue
        t_start = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:
            epoch += 1
            sampler.set_epoch(epoch)
            it = iter(loader)
            batch = next(it)
        t_data = time.perf_counter()
        losses = train_step(model, batch, opt, contact_loss=CONTACT_LOSS_PRESETS["report"], device=dev)
        float(losses["total"])
        t_end = time.perf_counter()
        lengths = batch["lengths"].tolist()
        print(json.dumps({"wait": t_data - t_start, "step": t_end - t_start, "frames": sum(lengths),
                          "padded": len(lengths) * max(lengths), "max_len": max(lengths)}), flush=True)
    print(json.dumps({"peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "threads": torch.get_num_threads()}), flush=True)


class Child:
    def __init__(self, mode, env):
        self.mode = mode
        self.proc = subprocess.Popen([sys.executable, __file__, "--child", mode], env=env, text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.info = self._read()

    def _read(self):
        line = self.proc.stdout.readline()
        if not line:
            sys.exit(f"the {self.mode} process failed (exit {self.proc.wait()})")
        return json.loads(line)

    def ask(self, what):
        self.proc.stdin.write(what + "\n")
        self.proc.stdin.flush()
        return self._read()

    def finish(self):
        out = self.ask("done")
        self.proc.wait()
        return out


def summarise(rows, warmup):
    rows = rows[warmup:]
    steps = [r["step"] for r in rows]
    return {"median_step_s": statistics.median(steps), "mean_step_s": statistics.fmean(steps),
            "wait_share": sum(r["wait"] for r in rows) / sum(steps),
            "padding_share": 1 - sum(r["frames"] for r in rows) / sum(r["padded"] for r in rows),
            "per_step": [(r["max_len"], round(r["step"], 2)) for r in rows]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 warm-up + 3 measured steps")
    ap.add_argument("--warmup", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None,
                    help="measured steps (default: one whole epoch, 32 batches)")
    ap.add_argument("--child", choices=["fast", "reference"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return
    warmup = args.warmup if args.warmup is not None else (1 if args.quick else 2)
    env = dict(os.environ, OMP_NUM_THREADS="2", MKL_NUM_THREADS="2")
    load_before = os.getloadavg()[0]
    a_proc = Child("fast", env)  # set up one after the other, then step in lock-step
    b_proc = Child("reference", env)
    rows = {"fast": [], "reference": []}
    for _ in range(warmup):
        for p in (a_proc, b_proc):
            rows[p.mode].append(p.ask("step"))
    # Measured: one whole fresh epoch by default (every bucket length once), so the mean is
    # the epoch's throughput, not a dozen draws of it.
    epoch_batches = a_proc.ask("epoch")["batches"]
    if b_proc.ask("epoch")["batches"] != epoch_batches:
        sys.exit("the two modes' epochs differ in their number of batches")
    steps = args.steps if args.steps is not None else (3 if args.quick else epoch_batches)
    for _ in range(steps):
        for p in (a_proc, b_proc):
            rows[p.mode].append(p.ask("step"))
    a = {**summarise(rows["fast"], warmup), **a_proc.info, **a_proc.finish()}
    b = {**summarise(rows["reference"], warmup), **b_proc.info, **b_proc.finish()}

    print(f"train step, batch {BATCH}, lengths U{LENGTHS} frames @ 12.5 fps, {N_MOTIONS} motions, "
          f"seed {SEED}, {a['threads']} threads, {steps} steps after {warmup} warm-up (a and b in "
          f"lock-step), full-size TEMOS + contact head, text encoder all-MiniLM-L6-v2; load "
          f"average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after")
    print(f"{'':28s}{'(a) ours':>14s}{'(b) reference':>16s}")
    table = [("median step (s)", "median_step_s", "{:.3f}"), ("mean step (s)", "mean_step_s", "{:.3f}"),
             ("padding share", "padding_share", "{:.1%}"), ("data-wait share", "wait_share", "{:.2%}"),
             ("peak memory (MB, RSS)", "peak_rss_mb", "{:.0f}"),
             ("text cache setup (s)", "text_setup_s", "{:.2f}")]
    for name, key, fmt in table:
        print(f"{name:28s}{fmt.format(a[key]):>14s}{fmt.format(b[key]):>16s}")
    sa, sb = BATCH / a["median_step_s"], BATCH / b["median_step_s"]
    print(f"{'samples/s (32 / median)':28s}{sa:>14.2f}{sb:>16.2f}")
    print(f"{'samples/s (32 / mean)':28s}{BATCH / a['mean_step_s']:>14.2f}{BATCH / b['mean_step_s']:>16.2f}")
    print(f"per step (longest motion, s): (a) {a['per_step']}")
    print(f"                              (b) {b['per_step']}")
    # What a user sees is total samples / total time, i.e. the mean step; the median beside it.
    print(f"speed-up (a)/(b): {b['mean_step_s'] / a['mean_step_s']:.2f}x by mean (total samples / "
          f"total time; target >= 2x), {sa / sb:.2f}x by median")
    print(f"peak memory (a)/(b): {a['peak_rss_mb'] / b['peak_rss_mb']:.2f} (target <= 0.5)")
    print(f"data-wait share of (a): {a['wait_share']:.2%} (target < 5%)")
    print(f"train_step_s_bs32={a['mean_step_s']:.4f}")  # the mean: total time / steps


if __name__ == "__main__":
    main()
