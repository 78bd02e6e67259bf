"""The sliding floor checked by a second solver, and how much a coupled body would tighten it.

    pip install cvxpy                                     # not a dependency of contactprep
    python benchmarks/floor_crosscheck.py G               # G: written by generate --clean-feet

``cleanup.slide_floor`` bounds, per foot joint on its own, the least contact-weighted foot
speed of any clean-up that keeps the hips' ground path, the legs' reach and the pelvis-drop
cap (``footpath``: a primal-dual method whose dual objective certifies the bound). This
script states the same problems as second-order cone programs and solves them with
cvxpy's Clarabel interior-point solver, for every ``NAME.raw_joints.npy`` /
``NAME.contacts.npy`` pair in the folder:

- ``indep``: the floor's own problem (each joint its own pelvis drop in [0, cap], within
  thigh + shin + its raw ankle distance of its hip): it should equal ``slide_floor``;
- ``coupled``: one pelvis drop per frame for both legs, and per foot one ankle point that
  the hip reaches (thigh + shin) and that both the heel and the toe stay within their raw
  ankle distances of. Still convex (a rigid foot, with those distances equal rather than at
  most, is not), so it is still a lower bound, and at least ``indep``.

Each with and without the grounded ceiling (no foot joint above the higher of its raw
height and its highest raw height on a frame at p >= 0.5). Printed per motion: the pinned
clean-up's ratio (``clean_feet``), then the four bounds, all as cleaned / raw of the summed
contact-weighted speed. Where ``coupled`` is close to ``indep``, coupling the joints would not
make the floor a better guide; the gap between the clean-up and the floor is then the
rigid foot's (or the clean-up's).
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from contactprep.cleanup import LEGS, MAX_DROP, _leg_reach, clean_feet, contact_weighted_speed, slide_floor
from contactprep.footpath import gradient_operator

FPS = 12.5
UP = np.array([0.0, 1.0, 0.0])


def socp_floor(raw, p, *, coupled, grounded, threshold=0.5) -> float:
    """The least summed contact-weighted speed (joint units a second) over the module
    docstring's sets, by Clarabel. raw (T, 21, 3) MMM joints, p (T, 4) contact probabilities."""
    import cvxpy as cp

    T = len(raw)
    hips, reach = _leg_reach(raw, short=0.0)
    depth = MAX_DROP * float(np.median(reach))
    G = gradient_operator(T)
    cons, objective = [], 0

    def drop():
        """A pelvis drop per frame, in [0, the cap]."""
        d = cp.Variable(T)
        cons.extend([d >= 0, d <= depth])
        return d

    def lowered(hip, d):
        return hip - cp.reshape(d, (T, 1), order="C") @ UP[None]

    pelvis = drop() if coupled else None
    for side, leg in enumerate(LEGS):
        hip = raw[:, leg["hip"]]
        if coupled:
            ankle = cp.Variable((T, 3))
            cons.append(cp.norm(ankle - lowered(hip, pelvis), 2, axis=1) <= reach[:, side])
        for c, k in ((leg["heel_channel"], "heel"), (leg["toe_channel"], "toe")):
            x = cp.Variable((T, 3))
            arm = np.linalg.norm(raw[:, leg[k]] - raw[:, leg["ankle"]], axis=-1)
            if coupled:
                cons.append(cp.norm(x - ankle, 2, axis=1) <= arm)
            else:
                cons.append(cp.norm(x - lowered(hip, drop()), 2, axis=1) <= reach[:, side] + arm)
            if grounded:
                height = raw[:, leg[k], 1]
                stance = height[p[:, c] >= threshold]
                cons.append(x[:, 1] <= (np.maximum(height, stance.max()) if len(stance) else height))
            objective = objective + cp.sum(cp.multiply(p[:, c], cp.norm(G @ x, 2, axis=1)))
    problem = cp.Problem(cp.Minimize(objective), cons)
    problem.solve(solver="CLARABEL")
    if problem.status != "optimal":
        raise RuntimeError(f"Clarabel ended {problem.status}")
    return float(problem.value) * FPS / T


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print(__doc__.split("\n\n")[1])
        return 2
    if importlib.util.find_spec("cvxpy") is None:
        print("this cross-check needs cvxpy (with its Clarabel solver): pip install cvxpy")
        return 1
    files = sorted(Path(argv[0]).glob("*.raw_joints.npy"))
    if not files:
        print(f"{argv[0]}: no *.raw_joints.npy (a folder written by generate --clean-feet)")
        return 1
    print(f"{'motion':<40} {'clean':>6} | grounded: {'floor':>6} {'indep':>6} {'coupled':>7} "
          f"| free: {'floor':>6} {'indep':>6} {'coupled':>7}")
    worst = 0.0
    for f in files:
        raw = np.load(f).astype(np.float64)
        p = np.load(str(f).replace(".raw_joints.npy", ".contacts.npy")).astype(np.float64)
        base = float(contact_weighted_speed(raw, p, FPS).sum())
        if not base > 0:
            print(f"{f.name[:-len('.raw_joints.npy')]:<40} no predicted contact to weigh")
            continue
        clean = float(contact_weighted_speed(clean_feet(raw, p, fps=FPS), p, FPS).sum()) / base
        cells = []
        for grounded in (True, False):
            floor = float(slide_floor(raw, p, fps=FPS, ceiling=grounded).sum()) / base
            indep = socp_floor(raw, p, coupled=False, grounded=grounded) / base
            coupled = socp_floor(raw, p, coupled=True, grounded=grounded) / base
            worst = max(worst, abs(floor - indep))
            cells.append(f"{floor:6.3f} {indep:6.3f} {coupled:7.3f}")
        print(f"{f.name[:-len('.raw_joints.npy')]:<40} {clean:6.3f} | grounded: {cells[0]} | free: {cells[1]}")
    print(f"largest |floor - indep|: {worst:.4f} of the raw motion's contact-weighted speed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
