"""Frame-rate dependence, accuracy and speed of ``detect_contacts`` for both presets.

Two sources of motions with ground-truth contacts, each a continuous-time motion that can
be sampled at any rate:
- "synth": ``contactprep.synth.make_sequence`` (body-model motions, SMPL-H forward
  kinematics through ``contactprep.body``; the same seed gives the same motion at every rate);
- "gait": tests/test_contacts.py's ``synthetic_gait`` (ankle/toe trajectories only, with a
  chosen joint jitter).
Each motion is sampled at 30, 60, 100 and 120 fps. Labels of each pair of rates are
compared on the 30 fps frame times (nearest frame of the other rate): "per channel" = share
of (frame, channel) labels that agree, "all 4" = share of frames whose four labels all
agree; tables print the minimum over the 6 pairs and the seeds. Then per-joint F1 against
the ground truth (minimum over the 4 joints, mean over seeds), the heel-vertex height
threshold, and detect_contacts throughput on one core.

    .venv/bin/python benchmarks/contacts_framerate.py [--quick]
"""
import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from contactprep import body, synth  # noqa: E402
from contactprep.contacts import agreement_across_rates, detect_contacts  # noqa: E402
from tests.test_contacts import RATES, f1_per_joint, synthetic_gait  # noqa: E402

CONFIGS = {
    "humor": dict(preset="humor"),
    "metric": dict(preset="metric"),
    "metric, no rest rule": dict(preset="metric", rest_speed_thresh=0.0),
    "metric, no hysteresis": dict(preset="metric", release_speed_thresh=0.5),
    "metric, 0.3 m/s": dict(preset="metric", contact_speed_thresh=0.3,
                            release_speed_thresh=0.36, floor_speed_thresh=0.3),
    "metric, 0.8 m/s": dict(preset="metric", contact_speed_thresh=0.8,
                            release_speed_thresh=0.96, floor_speed_thresh=0.8),
    "metric, min 0.05 s": dict(preset="metric", min_contact_s=0.05),
}
SECONDS = 8.0
_CACHE = {}


def motion(source, kind, fps, seed, noise=3e-4):
    """(joints (T, 22, 3) float32, truth (T, 4) bool, heel vertices (T, 2, 3) or None)."""
    key = (source, kind, fps, seed, noise)
    if key not in _CACHE:
        if source == "gait":
            j, truth = synthetic_gait(kind, fps, seconds=SECONDS, seed=seed, noise=noise)
            _CACHE[key] = (j, truth, None)
        else:
            model = synth.synthetic_model()
            poses, trans, betas, truth = synth.make_sequence(
                kind, fps, SECONDS, np.random.default_rng(seed), model)
            j, heels = body.joints_and_heels(model, poses, trans, betas)
            _CACHE[key] = (j, truth.astype(bool), heels)
    return _CACHE[key]


def agreement(source, kind, seed, noise, kw):
    labels = {r: detect_contacts(motion(source, kind, r, seed, noise)[0], r, **kw).contacts
              for r in RATES}
    return agreement_across_rates(labels, SECONDS)


def agreement_table(source, kinds, seeds, noises):
    print(f"\n## Frame-rate agreement, {source} motions: 30/60/100/120 fps on the 30 fps "
          "grid, min over rate pairs and seeds (per channel / all 4)\n")
    print("| config | noise | " + " | ".join(kinds) + " |")
    print("|---|---|" + "---|" * len(kinds))
    for name, kw in CONFIGS.items():
        for noise in noises:
            cells = []
            for kind in kinds:
                res = np.array([agreement(source, kind, s, noise, kw) for s in seeds])
                cells.append(f"{res[:, 0].min():.3f} / {res[:, 1].min():.3f}")
            label = f"{noise * 1e3:.1f} mm" if source == "gait" else "-"
            print(f"| {name} | {label} | " + " | ".join(cells) + " |")


def f1_table(source, kinds, seeds, noises, configs, heel="ankle"):
    print(f"\n## Per-joint F1, {source} motions, heel={heel} "
          "(min over the 4 joints, mean over seeds)\n")
    print("| config | noise | kind | " + " | ".join(f"{r} fps" for r in RATES) + " |")
    print("|---|---|---|" + "---|" * len(RATES))
    for name, kw in configs.items():
        for noise in noises:
            for kind in kinds:
                row = []
                for r in RATES:
                    f = []
                    for s in seeds:
                        j, truth, heels = motion(source, kind, r, s, noise)
                        extra = dict(heel="vertex", heel_vertices=heels) if heel == "vertex" else {}
                        f.append(f1_per_joint(detect_contacts(j, r, **kw, **extra).contacts,
                                              truth).min())
                    row.append(f"{np.mean(f):.3f}")
                label = f"{noise * 1e3:.1f} mm" if source == "gait" else "-"
                print(f"| {name} | {label} | {kind} | " + " | ".join(row) + " |")


def throughput(repeats):
    print("\n## detect_contacts throughput (one process, one thread, float32 joints)\n")
    print("| preset | frames per sequence | frames/s |")
    print("|---|---|---|")
    for n_sec in (10, 40):
        joints, _ = synthetic_gait("walk", 100, seconds=n_sec)
        for preset in ("humor", "metric"):
            detect_contacts(joints, 100, preset=preset)
            best = np.inf
            for _ in range(repeats):
                t = time.perf_counter()
                for _ in range(20):
                    detect_contacts(joints, 100, preset=preset)
                best = min(best, (time.perf_counter() - t) / 20)
            print(f"| {preset} | {joints.shape[0]} | {joints.shape[0] / best / 1e6:.2f} M |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed, one noise level")
    args = ap.parse_args()
    seeds = (0,) if args.quick else (0, 1, 2)
    noises = (3e-4,) if args.quick else (3e-4, 1e-3, 2e-3)
    synth_kinds = ("walk", "walk_backwards", "run", "turn", "jump", "kick")
    agreement_table("synth", synth_kinds, seeds, (0.0,))
    agreement_table("gait", ("walk", "run", "stroll"), seeds, noises)
    main_configs = {k: CONFIGS[k] for k in ("humor", "metric")}
    f1_table("synth", ("walk", "walk_backwards", "run", "turn"), seeds, (0.0,), main_configs)
    f1_table("gait", ("walk", "run", "stroll"), seeds, noises, main_configs)
    heel_configs = {f"{p}, heel_height_thresh {h}": dict(preset=p, heel_height_thresh=h)
                    for p in ("humor", "metric") for h in (0.08, 0.04, 0.02)}
    f1_table("synth", ("walk", "run"), seeds, (0.0,), heel_configs, heel="vertex")
    throughput(3 if args.quick else 7)


if __name__ == "__main__":
    main()
