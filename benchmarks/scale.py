"""How labelling and training cost grow with the work: measured points and fitted lines.

Labelling (``contactprep label`` end to end, ``label.label_all``): synthetic universes of
three sizes (``label_throughput.make_universe``: 300-2200-frame gaits, random betas, KIT-ML
CSVs of the same length), each labelled with 1 and 2 workers; per worker count a line
``seconds = a + b * AMASS frames`` fitted by least squares, so ``a`` is the start-up and
``1 / b`` the throughput of the bulk. On the largest universe also ``--part 1/2`` and
``--part 2/2`` one after the other (1 worker each): what each job of a 2-job array costs.

Training (``train.train_step``, the full-size model: latent 256, ff 1024, 6 layers, 4 heads,
contact head, the default contact loss, AdamW): random features, all motions of one batch
the same length, one warm-up step then ``--steps`` timed; batch 8, 16, 32 at 64 frames and
32, 64, 128 frames at batch 8, so frames x batch runs from 256 to 2048 (TEMOS's batch 32 of
KIT-ML motions is ~3,300 real frames). Fitted: ``seconds = a + b * batch * frames``.

Printed: the points, the fits, and last ``label_frames_per_s_2w=<1 / b for 2 workers>``.
The machine is shared, so the load average is printed beside each figure.

    python benchmarks/scale.py             # 3 universes (~150k-600k frames), 2 train steps each
    python benchmarks/scale.py --quick     # smaller universes and steps, a smoke run
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from label_throughput import make_universe  # noqa: E402  benchmarks/label_throughput.py


def fit_line(x, y) -> tuple[float, float]:
    """Least-squares (a, b) of y = a + b x."""
    b, a = np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)
    return float(a), float(b)


def label_points(root: Path, sizes, parts: bool) -> list[dict]:
    from contactprep import label

    rows = []
    for frames in sizes:
        uni = root / f"u{frames}"
        make_universe(uni, frames, seed=frames)
        last = frames == sizes[-1]
        runs = [(w, "1/1") for w in (1, 2)] + ([(1, "1/2"), (1, "2/2")] if parts and last else [])
        for workers, part in runs:
            out = root / f"shards{frames}-{workers}-{part.replace('/', 'of')}"
            shutil.rmtree(out, ignore_errors=True)
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            s = label.label_all(uni / "matches.jsonl", uni / "kitml", uni / "amass",
                                uni / "body_models", out, workers=workers, part=part,
                                progress=False, quiet=True)
            dt = time.perf_counter() - t0
            assert not s.errors, s.errors
            rows.append({"universe_frames": frames, "workers": workers, "part": part,
                         "motions": len(s.labelled), "frames": s.amass_frames, "seconds": dt,
                         "load": load})
            print(f"  label {part} workers {workers}: {len(s.labelled)} motions, "
                  f"{s.amass_frames} frames, {dt:.2f} s ({s.amass_frames / dt:,.0f} frames/s; "
                  f"load {load:.1f})", flush=True)
    return rows


def train_points(shapes, steps: int) -> list[dict]:
    import torch

    from contactprep.model.contact_loss import contact_loss_preset
    from contactprep.model.temos import TemosConfig, build_model
    from contactprep.train import train_step

    torch.manual_seed(0)
    model = build_model(TemosConfig(text_hidden=384)).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    loss = contact_loss_preset(reference_speed=1.0)
    rows = []
    for batch_size, frames in shapes:
        batch = {"feats": torch.randn(batch_size, frames, 64),
                 "mask": torch.ones(batch_size, frames, dtype=torch.bool),
                 "contacts": (torch.rand(batch_size, frames, 4) > 0.5).float(),
                 "lengths": torch.full((batch_size,), frames),
                 "text_hidden": torch.randn(batch_size, 8, 384),
                 "text_mask": torch.ones(batch_size, 8, dtype=torch.bool),
                 "texts": ["a person walks"] * batch_size, "ids": [str(i) for i in range(batch_size)]}
        times = []
        for i in range(steps + 1):  # the first is a warm-up
            t0 = time.perf_counter()
            train_step(model, batch, opt, contact_loss=loss, device=torch.device("cpu"))
            if i:
                times.append(time.perf_counter() - t0)
        rows.append({"batch": batch_size, "frames": frames, "seconds": float(np.mean(times)),
                     "spread": (min(times), max(times)), "load": os.getloadavg()[0]})
        print(f"  train step batch {batch_size} x {frames} frames: {np.mean(times):.2f} s "
              f"(min {min(times):.2f}, max {max(times):.2f}; load {os.getloadavg()[0]:.1f})",
              flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small universes, small model steps")
    ap.add_argument("--steps", type=int, default=2)
    a = ap.parse_args(argv)
    sizes = (20_000, 40_000, 80_000) if a.quick else (150_000, 300_000, 600_000)
    shapes = ([(2, 16), (4, 16), (2, 32)] if a.quick else
              [(8, 64), (16, 64), (32, 64), (8, 32), (8, 128)])
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    with tempfile.TemporaryDirectory(prefix="scale_") as tmp:
        print(f"labelling, universes of {sizes} AMASS frames:", flush=True)
        lab = label_points(Path(tmp), sizes, parts=True)
    print("training, full-size model:" if not a.quick else "training:", flush=True)
    tr = train_points(shapes, 1 if a.quick else a.steps)

    print("\n| workers | fitted start-up a (s) | bulk throughput 1/b (frames/s) | points |")
    print("|---|---:|---:|---|")
    fits = {}
    for w in (1, 2):
        pts = [r for r in lab if r["workers"] == w and r["part"] == "1/1"]
        fits[w] = fit_line([r["frames"] for r in pts], [r["seconds"] for r in pts])
        print(f"| {w} | {fits[w][0]:.2f} | {1 / fits[w][1]:,.0f} | "
              + ", ".join(f"{r['frames']} in {r['seconds']:.1f} s" for r in pts) + " |")
    halves = [r for r in lab if r["part"] != "1/1"]
    whole = next(r for r in lab if r["workers"] == 1 and r["part"] == "1/1"
                 and r["universe_frames"] == sizes[-1])
    print("--part 1/2 and 2/2 of the largest universe (1 worker each): "
          + ", ".join(f"{r['part']}: {r['motions']} motions, {r['frames']} frames, {r['seconds']:.1f} s"
                      for r in halves)
          + f"; the whole in one job: {whole['seconds']:.1f} s")
    print(f"parts cover: {' + '.join(str(r['motions']) for r in halves)} = {whole['motions']} motions, "
          f"{' + '.join(str(r['frames']) for r in halves)} = {whole['frames']} frames")
    a_t, b_t = fit_line([r["batch"] * r["frames"] for r in tr], [r["seconds"] for r in tr])
    print(f"train step: seconds = {a_t:.3f} + {b_t * 1000:.3f} ms x (batch x frames)")
    print(f"label_frames_per_s_2w={1 / fits[2][1]:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
