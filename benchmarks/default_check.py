"""The contact loss at the command line's defaults, as a new user meets it: one fresh synthetic
universe through the CLI alone, plain TEMOS against the default loss, scored against five marks.

Every step is a ``contactprep`` command, run as a user types it (no flag beyond the small
model's size and the seed):

    contactprep synth --out U --motions M --seed S       (then match, label --workers 2)
    contactprep train --shards SH --out R --latent-dim 64 --ff-size 128 --num-layers 2 --seed K
                      [--contact-weight 0]                plain and default, each seed
    contactprep evaluate --checkpoint R/last.pt --shards SH --out E
    contactprep generate "A person walks forward" "A person is running" --checkpoint R/last.pt
                         --samples 5 --clean-feet --floor --out G   (each default model)

Trainings run two at a time, one thread each (``OMP_NUM_THREADS=1``). Then, from the files the
commands wrote (``metrics.json``, ``index.json``, the ``.npy`` files beside the animations):

- ``cwv``: protocol (ii)'s CWV (mean of its four foot columns) of the default over plain's,
  per seed and as the ratio of the seeds' means; mark <= 0.70;
- ``ape_root`` and ``ave_root``: the same for row (ii)'s root APE and AVE; marks <= 1.10;
- ``speed``: on the default models' generated motions before clean-up (``raw_joints``), the
  mean foot speed on frames and foot channels at predicted contact (p >= 0.5) over the mean
  on the others, pooled over walks and runs of one model; mark <= 0.5;
- ``clean``: per generated motion, what ``generate`` prints (the contact-weighted foot speed
  cleaned / raw, every probability weighing), and ``binary`` (the same with the frames at
  p >= 0.5 weighing 1 and the others 0; nan where no frame is at 0.5); mark <= 0.2 on every
  motion, bones within 2 %. Beside each, the motion's grounded floor (``generate --floor``:
  the least any clean-up that keeps the hips' path and the feet at their stance heights could
  leave), and a count of the motions whose floor lets them reach the mark at all.

Printed: the commands' wall times, one table per model pair, per-motion clean-up lines,
and last ``marks_met=<k>/5``. About 10 minutes at the default 24 motions on 2 cores
(trainings ~3.5 min each), 30 at ``--motions 100``.

    python benchmarks/default_check.py --universe-seed 107
    python benchmarks/default_check.py --universe-seed 107 --motions 100 --keep runs/check107
    python benchmarks/default_check.py --universe-seed 107 --quick  # smoke run: 3 steps a model
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SMALL = ["--latent-dim", "64", "--ff-size", "128", "--num-layers", "2"]
TEXTS = ["A person walks forward", "A person is running"]
MARKS = {"cwv": 0.70, "ape_root": 1.10, "ave_root": 1.10, "speed": 0.5, "clean": 0.2, "bones": 0.02}


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "contactprep", *map(str, args)]


def run_parallel(jobs: list[tuple[list, Path]], workers: int, one_thread: bool = True) -> list[float]:
    """Commands ``workers`` at a time (one BLAS / torch thread each unless ``one_thread`` is
    False), each one's output into its log; a failure stops the check, naming the command and
    its log. -> wall seconds each."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1") if one_thread else None
    pending, running, times = list(enumerate(jobs)), {}, [0.0] * len(jobs)
    while pending or running:
        while pending and len(running) < workers:
            i, (args, log) = pending.pop(0)
            with open(log, "w") as out:  # the child keeps its own handle
                proc = subprocess.Popen(_cli(*args), stdout=out, stderr=subprocess.STDOUT, env=env)
            running[i] = (proc, time.perf_counter(), args, log)
        for i, (proc, t0, args, log) in list(running.items()):
            if proc.poll() is not None:
                if proc.returncode:
                    raise SystemExit(f"`contactprep {' '.join(map(str, args))}` failed "
                                     f"(exit {proc.returncode}); see {log}")
                times[i] = time.perf_counter() - t0
                del running[i]
        if running:
            time.sleep(0.5)
    return times


def run(*args, log: Path) -> float:
    """One command to completion with the machine's threads. -> wall seconds."""
    return run_parallel([(list(args), log)], 1, one_thread=False)[0]


def row_ii(eval_dir: Path) -> dict:
    from contactprep.evaluate import read_results

    res = read_results(eval_dir)["ii"]
    return {"cwv": float(np.mean(res["CWV"])), "ape_root": res["APE_root"], "ave_root": res["AVE_root"]}


def generated_figures(gen_dir: Path) -> dict:
    """From a ``generate --clean-feet`` folder: the pooled speed ratio (raw motions), and per
    motion the p-weighted and binary clean-up ratios and the bone change."""
    from _shards import contact_speed_ratio
    from clean_feet import _binary_ratio  # benchmarks/clean_feet.py, beside this script
    from contactprep.cleanup import foot_speeds

    index = json.loads((gen_dir / "index.json").read_text())
    speeds, probs, motions = [], [], []
    for m in index["motions"]:
        raw, clean = (np.load(gen_dir / m[k]).astype(np.float64) for k in ("raw_joints", "joints"))
        p = np.load(gen_dir / m["contacts"]).astype(np.float64)
        speeds.append(foot_speeds(raw))
        probs.append(p)
        motions.append({"text": m["text"], "sample": m["sample"], "clean": m["clean_feet"]["slide_ratio"],
                        "grounded": m["clean_feet"].get("grounded_floor_ratio"),
                        "binary": _binary_ratio(raw, clean, p), "bones": m["clean_feet"]["bone_change"],
                        "contact_frames": float((p >= 0.5).any(axis=1).mean()),
                        "travel_m": float(np.linalg.norm((raw[-1, 0] - raw[0, 0])[[0, 2]]) / 1000.0)})
    return {"speed": contact_speed_ratio(speeds, probs), "motions": motions}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--universe-seed", type=int, required=True, help="synth --seed (pick one not tuned on)")
    ap.add_argument("--motions", type=int, default=24, help="synth --motions (synth's default: 24)")
    ap.add_argument("--seeds", default="0,1", help="training seeds")
    ap.add_argument("--workers", type=int, default=2, help="trainings side by side")
    ap.add_argument("--keep", type=Path, help="work here and keep it (default: a temporary folder)")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: train --max-steps 3, one sample a text (the marks mean nothing)")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    root = args.keep or Path(tempfile.mkdtemp(prefix="default_check_"))
    if root.exists() and any(root.iterdir()):
        raise SystemExit(f"{root} is not empty")
    root.mkdir(parents=True, exist_ok=True)
    logs = root / "logs"
    logs.mkdir()
    try:
        return _check(root, logs, args, seeds)
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


def _check(root: Path, logs: Path, args, seeds) -> int:
    u, sh = root / "u", root / "shards"
    wall = {"synth": run("synth", "--out", u, "--motions", args.motions, "--seed", args.universe_seed,
                         "--quiet", log=logs / "synth.log")}
    wall["match"] = run("match", "--kitml", u / "kitml", "--amass", u / "amass", "--out", root / "matches.jsonl",
                        log=logs / "match.log")
    wall["label"] = run("label", "--matches", root / "matches.jsonl", "--kitml", u / "kitml", "--amass",
                        u / "amass", "--body-models", u / "body_models", "--out", sh, "--workers", 2,
                        log=logs / "label.log")
    runs = {(name, k): root / "runs" / f"{name}{k}" for k in seeds for name in ("plain", "default")}
    quick = ["--max-steps", 3] if args.quick else []
    jobs = [(["train", "--shards", sh, "--out", path, *SMALL, "--seed", k, "--quiet", *quick]
             + (["--contact-weight", 0] if name == "plain" else []), logs / f"train_{name}{k}.log")
            for (name, k), path in runs.items()]
    wall["train (each)"] = run_parallel(jobs, args.workers)
    jobs = [(["evaluate", "--checkpoint", path / "last.pt", "--shards", sh, "--out", root / "eval" / path.name,
              "--quiet"], logs / f"eval_{path.name}.log") for path in runs.values()]
    jobs += [(["generate", *TEXTS, "--checkpoint", runs["default", k] / "last.pt", "--samples", 1 if args.quick else 5,
               "--clean-feet", "--floor", "--out", root / "gen" / f"default{k}", "--quiet"], logs / f"gen_default{k}.log")
             for k in seeds]
    wall["evaluate / generate (each)"] = run_parallel(jobs, args.workers)
    for step, t in wall.items():
        print(f"{step:>28}: " + (", ".join(f"{x:.0f} s" for x in t) if isinstance(t, list) else f"{t:.0f} s"))

    rows = {key: row_ii(root / "eval" / path.name) for key, path in runs.items()}
    gens = {k: generated_figures(root / "gen" / f"default{k}") for k in seeds}
    print(f"\nuniverse {args.universe_seed} ({args.motions} motions), small model, trainer defaults, last.pt, "
          f"row (ii)")
    print("| | " + " | ".join(f"seed {k}: default / plain" for k in seeds) + " | ratio of the means | mark |")
    print("|---|" + "---:|" * (len(seeds) + 2))
    met = {}
    for key in ("cwv", "ape_root", "ave_root"):
        d = [rows["default", k][key] for k in seeds]
        p = [rows["plain", k][key] for k in seeds]
        ratio = float(np.mean(d) / np.mean(p))
        met[key] = ratio <= MARKS[key]
        cells = " | ".join(f"{a:.3f} / {b:.3f} ({a / b:.2f}x)" for a, b in zip(d, p))
        print(f"| {key} | {cells} | {ratio:.2f}x | <= {MARKS[key]:.2f}x {'met' if met[key] else 'MISSED'} |")
    speeds = [gens[k]["speed"] for k in seeds]
    met["speed"] = all(s <= MARKS["speed"] for s in speeds)
    print("| speed on contact / free | " + " | ".join(f"{s:.2f}" for s in speeds)
          + f" | | <= {MARKS['speed']} {'met' if met['speed'] else 'MISSED'} |")
    print("\nclean-up per generated motion (default models): p-weighted / binary, grounded floor, bones, "
          "frames with a contact, travel")
    worst, bones, reachable, reached = 0.0, 0.0, 0, 0
    for k in seeds:
        for m in gens[k]["motions"]:
            c = m["clean"] if m["clean"] is not None else float("nan")  # None: no contact at all
            worst, bones = max(worst, np.inf if np.isnan(c) else c), max(bones, m["bones"])
            g = m["grounded"] if m["grounded"] is not None else float("nan")
            reachable += bool(g <= MARKS["clean"])
            reached += bool(g <= MARKS["clean"] and c <= MARKS["clean"])
            print(f"  seed {k} [{m['sample']}] {m['text']!r}: {c:.2f} / {m['binary']:.2f}, floor {g:.2f}, "
                  f"bones {m['bones']:.1%}, {m['contact_frames']:.0%} of frames, {m['travel_m']:.1f} m")
    n = sum(len(gens[k]["motions"]) for k in seeds)
    print(f"grounded floor at or below {MARKS['clean']}: {reachable} of {n} motions; cleaned to "
          f"{MARKS['clean']} or below: {reached} of those")
    met["clean"] = worst <= MARKS["clean"] and bones <= MARKS["bones"]
    print(f"clean-up: worst {worst:.2f} (mark <= {MARKS['clean']}), bones within {bones:.1%} "
          f"(<= {MARKS['bones']:.0%}): {'met' if met['clean'] else 'MISSED'}")
    print(f"marks_met={sum(met.values())}/{len(met)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
