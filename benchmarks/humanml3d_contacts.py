"""Our contact labels on HumanML3D's timeline against HumanML3D's own velocity-only ones.

HumanML3D's ``motion_representation`` (``foot_detect``) calls a foot joint in contact when its
squared displacement to the next 20 fps frame is below 0.002 m^2 (about 0.89 m/s), for
joints (7, 10) left and (8, 11) right, with no height test. Ours: HuMoR's heuristic (or the
``metric`` preset) at the native rate, each 20 fps frame taking the label of the native frame
it was subsampled from (``contactprep label`` on a HumanML3D match table).

Synthetic motions (``contactprep.synth.make_sequence``, ground-truth contacts) at 60, 100 and
120 fps, subsampled as HumanML3D does (every ``int(fps / 20)``-th frame). Compared on the
new_joint_vecs timeline (T - 1 rows, the last frame has no row), channel by channel:
agreement of ours with HumanML3D's, and F1 of each against the truth (over all frames and
channels pooled, then per channel). HumanML3D rescales each body to one reference skeleton
before its test; these synthetic bodies are adult-sized, so the unscaled joints are used.

    .venv/bin/python benchmarks/humanml3d_contacts.py [--quick]
"""
import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from contactprep import body, humanml3d, synth  # noqa: E402
from contactprep.contacts import detect_contacts  # noqa: E402
from contactprep.skeletons import FOOT_JOINTS  # noqa: E402

KINDS = ("walk", "walk_backwards", "run", "jump", "stand", "turn", "kick", "crouch")
RATES = (60.0, 100.0, 120.0)
# new_joint_vecs columns (L ankle, L foot, R ankle, R foot) -> FOOT_JOINTS order
VEC_TO_FOOT = [0, 2, 1, 3]


def f1(pred, truth):
    tp = (pred & truth).sum()
    return 2 * tp / max(2 * tp + (pred != truth).sum(), 1)


def run(seeds, seconds):
    model = synth.synthetic_model()
    rows = {k: [] for k in ("truth", "humor", "metric", "humanml3d")}
    for kind in KINDS:
        for fps in RATES:
            for seed in range(seeds):
                poses, trans, betas, truth = synth.make_sequence(
                    kind, fps, seconds, np.random.default_rng(seed), model)
                joints = body.joints_from_poses(model, poses, trans, betas)
                step = humanml3d.subsample_step(fps)
                idx = np.arange(len(poses))[::step][:-1]   # the frames that get a vector row
                rows["truth"].append(truth[idx].astype(bool))
                for preset in ("humor", "metric"):
                    c = detect_contacts(joints, fps, preset=preset).contacts
                    rows[preset].append(c[idx].astype(bool))
                j20 = humanml3d.to_humanml3d(joints[::step])
                rows["humanml3d"].append(
                    humanml3d.velocity_contacts(j20)[:, VEC_TO_FOOT].astype(bool))
    return {k: np.concatenate(v) for k, v in rows.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 seed, 4 s motions")
    args = ap.parse_args()
    seeds, seconds = (1, 4.0) if args.quick else (3, 8.0)
    r = run(seeds, seconds)
    n = len(r["truth"])
    print(f"{len(KINDS)} kinds x {len(RATES)} rates x {seeds} seeds, {seconds:g} s each: "
          f"{n} frames on the new_joint_vecs timeline (20 fps)")
    print("| labels | agreement with HumanML3D's | F1 vs truth | F1 per channel "
          f"({', '.join(FOOT_JOINTS)}) |")
    print("|---|---:|---:|---|")
    for name in ("humor", "metric", "humanml3d"):
        p = r[name]
        agree = (p == r["humanml3d"]).mean()
        per = ", ".join(f"{f1(p[:, k], r['truth'][:, k]):.3f}" for k in range(4))
        print(f"| {name} | {agree:.3f} | {f1(p, r['truth']):.3f} | {per} |")
    print(f"truth contact share={r['truth'].mean():.3f} "
          f"humanml3d_share={r['humanml3d'].mean():.3f} humor_share={r['humor'].mean():.3f}")


if __name__ == "__main__":
    main()
