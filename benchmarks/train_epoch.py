"""One training epoch at the report's data size: this trainer (a) vs the TEMOS-way mode (b).

Issue 4 part 6, GPU half. The report trained on 1589 motions at batch 16 and gives 37 s per
epoch on a T4. Here: 1589 synthetic motions (random normalised features and contacts, two
descriptions each; lengths uniform in 20..200 frames at 12.5 fps, seed 1234 — the same maker
as ``train_step.py``), the full-size model with the contact head, batch 16, AdamW. Each mode
runs a few warm-up steps (CUDA kernels, allocator), then one whole epoch is timed (the
device synchronised at both ends). (a) and (b) run one after the other in this process,
so their ratio is side by side; the report's 37 s is from other hardware and is printed only
for orientation. Peak GPU memory per mode from ``torch.cuda.max_memory_allocated``.

    python benchmarks/train_epoch.py                         # cuda when available, else cpu
    python benchmarks/train_epoch.py --device cpu --motions 16 --warmup 1 --tiny   # smoke run
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

REPORT_EPOCH_S = 37.0  # the report's seconds per epoch (T4, 1589 motions, batch 16)
BATCH = 16
SEED = 1234


TINY = {"latent_dim": 32, "ff_size": 64, "num_layers": 1, "num_heads": 2}  # --tiny: smoke runs


def run_epoch(mode, items, device, warmup, model_config=None):
    """Seconds of one epoch and the peak memory (MB; CUDA only) of one mode."""
    import torch

    from contactprep.data import BucketBatchSampler, Collate, MotionDataset, to_device
    from contactprep.model.contact_loss import CONTACT_LOSS_PRESETS
    from contactprep.model.temos import TemosConfig, build_model
    from contactprep.model.text import FrozenTextEncoder
    from contactprep.train import seed_everything, train_step

    reference = mode == "reference"
    seed_everything(SEED)
    ds = MotionDataset(items, torch.zeros(64), torch.ones(64))
    text = FrozenTextEncoder(device=device)
    if not reference:
        text.precompute(ds.all_texts())
        text.release()
    model = build_model(TemosConfig(**(model_config or {}), text_hidden=text.hidden_size,
                                    reference=reference))
    model.attach_text_model(text)
    model.to(device).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    sampler = BucketBatchSampler(ds.lengths, BATCH, seed=SEED, bucketed=not reference)
    loader = torch.utils.data.DataLoader(ds, batch_sampler=sampler, num_workers=0,
                                         collate_fn=Collate(None if reference else text),
                                         generator=torch.Generator(),
                                         pin_memory=device.type == "cuda")

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    def step(batch):
        return train_step(model, to_device(batch, device), opt, contact_loss=CONTACT_LOSS_PRESETS["report"], device=device)

    # Warm-up on epoch 0's first batches (at most one epoch of them); the timed pass is all
    # of epoch 1.
    it = iter(loader)
    for _ in range(min(warmup, sampler.batches_per_epoch())):
        step(next(it))
    sync()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    sampler.set_epoch(1)
    t0 = time.perf_counter()
    n, losses = 0, None
    for batch in loader:
        losses = step(batch)
        n += 1
    if losses is None:
        raise SystemExit(f"{mode}: no batches (fewer than {BATCH} motions?)")
    float(losses["total"])
    sync()
    seconds = time.perf_counter() - t0
    cuda = device.type == "cuda"
    peak = torch.cuda.max_memory_allocated(device) / 2**20 if cuda else float("nan")
    return seconds, n, peak


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    ap.add_argument("--motions", type=int, default=1589)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--modes", default="fast,reference")
    ap.add_argument("--tiny", action="store_true",
                    help="a 1-layer width-32 model instead of the full size (smoke runs only)")
    a = ap.parse_args(argv)

    import torch
    from train_step import make_items

    from contactprep.train import resolve_device

    device = resolve_device(a.device)
    if device.type == "cpu":
        torch.set_num_threads(min(2, os.cpu_count() or 1))
    items = make_items(a.motions, SEED)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    print(f"one epoch: {a.motions} motions, batch {BATCH}, lengths U(20, 200) @ 12.5 fps, "
          f"{'TINY' if a.tiny else 'full-size'} TEMOS + contact head, {a.warmup} warm-up steps; "
          f"device {name}, torch {torch.__version__}")
    results = {}
    for mode in a.modes.split(","):
        seconds, steps, peak = run_epoch(mode, items, device, a.warmup, TINY if a.tiny else None)
        results[mode] = seconds
        mem = f", peak GPU memory {peak:.0f} MB" if device.type == "cuda" else ""
        tag = "a" if mode == "fast" else "b"
        print(f"({tag}) {mode:<9} epoch {seconds:8.2f} s, {steps} steps, "
              f"{a.motions / seconds:8.1f} samples/s{mem}")
    if "fast" in results and "reference" in results:
        print(f"speed-up (a)/(b): {results['reference'] / results['fast']:.2f}x")
    if "fast" in results:
        scale = 1589 / a.motions
        print(f"(a) scaled to 1589 motions: {results['fast'] * scale:.2f} s; the report: "
              f"{REPORT_EPOCH_S:.0f} s on a T4 (other hardware: orientation only)")
        print(f"train_epoch_s={results['fast'] * scale:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
