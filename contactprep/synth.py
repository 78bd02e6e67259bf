"""A synthetic KIT-ML + AMASS + SMPL-H universe with known foot contacts (``contactprep synth``).

The real datasets and body models are licensed, so tests, the demo and the benchmarks run on
files this module makes, in exactly the real on-disk layouts::

    OUT/body_models/smplh/{male,female,neutral}/model.npz   synthetic SMPL-H, AMASS key layout
    OUT/amass/{KIT,CMU,EKUT}/<subject>/<name>_poses.npz     SMPL+H G sequences (KIT, EKUT 100 fps;
                                                            CMU 120 fps), real relative paths
    OUT/kitml/XXXXX_{fke.csv,meta.json,annotations.json}    the same motions as MMM joints
    OUT/truth/XXXXX.npz                                     ground truth: contacts, kind
    OUT/truth/expected.json                                 what each later stage must report

How the motions are generated
-----------------------------
**Body model.** :func:`make_body_model` writes a model with the keys and shapes of AMASS's
extended SMPL+H ``model.npz``: 6890 vertices, 13776 faces, 52 joints with the real SMPL-H
parent table, 16 shape directions, 459 pose blend-shape directions. The rest skeleton is a
hand-made, human-proportioned one in SMPL's rest frame (y up, facing +z, the body's left at
+x, soles at y = -1.165, T-pose arms), about 1.73 m (male), 1.64 m (female) and 1.70 m
(neutral) tall, genders also differing in shoulder and hip width. The mesh is tubes around
the bones plus six marker vertices around every joint; ``J_regressor`` averages each joint's
markers, so the regressed joints are exactly the designed ones for any shape. Shape
directions are smooth displacement fields (size, leg and torso length, girth, depth, arm
length, shoulder and hip width, neck, foot length, then random mixtures of those) that keep
the soles at their height. Pose blend shapes bulge the vertices near the knees, elbows and
ankles a few millimetres. Vertices 3387/6787 (smplx's heel joints) sit 3 cm behind the ankles
at sole height, skinned to the ankle (0.8) and toe joint (0.2); smplx's other vertex joints
(toes, nose, eyes, ears, finger tips) are where their names say. With AMASS's root rotation
(+90 degrees about x, y up -> z up) and ``trans`` chosen as AMASS does, the soles are at
z = 0; the model loads with smplx as real AMASS models do (:func:`contactprep.body.smplx_layer`).

**Motions are planned in continuous time, then sampled.** A plan (one per kind, below) fixes,
as functions of time: for each foot a sequence of *stances* (the foot planted at a chosen
spot and heading) and *swings* between them (minimum-jerk interpolation plus a lift), and a
pelvis trajectory (ground position, heading, nominal height, lean/roll/twist), and the upper
body (spine twist countering the pelvis, arm swing opposite to the legs, elbows, head). The
plan depends only on the random generator's state, the kind and the duration, never on the
frame rate: the same seed at 30, 60, 100 or 120 fps is the same motion, so contact labels of
different rates can be compared on a common time grid.

**Stance feet are really planted.** Each stance has up to three phases, with the
ground-truth contact of that foot's heel channel (the ankle joint, HuMoR's heel) and toe
channel (the toe joint) known by construction:

- *strike*: the foot rotates to flat either about the ankle (heel strike, toes up first:
  heel in contact, toe not yet) or about the toe joint (toe strike, heel up first: toe only);
- *flat*: ankle and toe joint both fixed (both in contact);
- *push-off*: the foot rotates about the toe joint, heel rising (toe only).

The planted joint of every phase is at a fixed world position, so its speed is zero to
float32 precision (about 1e-6 m per frame) and its height is the flat-foot height of that
joint (ankle about 8.6 cm, toe joint about 3 cm above the floor for the neutral shape).
Contacts are stored per AMASS frame in FOOT_JOINTS order: left heel, right heel, left toe,
right toe (MMM LMrot, RMrot, LF, RF). The pelvis height is the plan's nominal height lowered
wherever a planted foot would otherwise be out of reach (so legs straighten at heel strike
and the pelvis dips in double support); swinging feet are pulled into reach.

**Poses by analytic inverse kinematics.** For each leg the knee angle (about the knee's x
axis) that gives the hip-ankle distance is solved in closed form, the hip rotation aims the
leg at the ankle target with the knee towards the foot's heading, and the ankle rotation
gives the foot its planned orientation; toe joints keep zero rotation. Local rotations are
converted to axis-angle in the AMASS SMPL+H layout ``(T, 156)`` (hands: a fixed relaxed curl),
``trans`` = planned pelvis position minus the shaped rest pelvis joint. Forward kinematics
of the written poses (:func:`contactprep.body.joints_from_poses`, equal to smplx) reproduces
the planned feet.

**Kinds** (``KINDS``), with their randomised parameters:

- ``walk``: cyclic gait, 0.95-1.45 m/s, cycle 1.0-1.2 s, 60-64% stance, heel strike
  (6-10 degrees), push-off to 22-32 degrees, straight or gently curving path;
- ``walk_backwards``: a slower walk (0.65x) played backwards in time (toe-first landings);
- ``run``: 2.6-3.6 m/s, 36-40% stance with flight phases, forefoot strike, high swing;
- ``jump``: crouch, two-footed push-off, ballistic flight, toe-first landing, in place or
  0.3-0.7 m forward;
- ``stand``: feet planted throughout; sway, breathing, and either still, looking around or
  shifting weight;
- ``turn``: 90-180 degrees on the spot in small flat-footed steps, leading with the foot on
  the turning side;
- ``kick``: a forward kick (leg raised 45-80 degrees) while the other foot stays planted;
- ``crouch``: squat, or "sit on an invisible chair", and stand up, once or twice, feet planted.

Every motion gets 1-3 English descriptions from several templates per kind, filled with the
plan's facts (pace, curve direction, step count, turn direction and angle, kicking leg).

**KIT-ML files** hold the MMM joints of the same frames: forward kinematics of the AMASS
poses (with the heel vertices) mapped by TEMOS's SMPL-H -> MMM correspondence
(``skeletons.MMM_FROM_SMPL``), metres -> MMM units and z up -> y up
(``skeletons.smpl_to_mmm_mm``), with the AMASS frame count, as KIT-ML's files have it.

**Ids** come from the bundled manifest (:func:`choose_motions`): about 60/20/20 over TEMOS's
train/val/test splits (each split non-empty from 3 motions on), about 30% CMU-sourced (stored
under ``CMU/``, 120 fps), the others under ``KIT/`` at 100 fps except about one in ten KIT ids
stored only under ``EKUT/`` (found through the fallback order), and at least one path with a
space (``KIT/572/dance_waltz 01_poses.npz``). Each motion is generated from its own seed
``(seed, id)``.

**Faults** (``--with-faults``, one extra id each, ``FAULTS``): the AMASS file missing (the
really missing ``125/TPose 1_poses.npz``), the MMM file 3 frames short (``length_mismatch`` at
the default tolerance, ``matched_resampled`` from tolerance 3), an npz truncated to half its
size, NaN poses in 5 frames (``match`` reports ``amass_invalid`` with its default value check;
with ``--header-only`` it is matched and labelling must fail), an empty annotation list, an id
(99999) absent from the manifest, and a meta whose ``nb_annotations`` disagrees with the list
(``kitml_invalid``).

``truth/expected.json`` holds ``status`` (id -> what ``match`` reports with default options),
``kinds``, ``splits``, ``subdatasets``, ``fps``, ``genders``, ``faults`` (id -> fault),
``length_offsets``, ``label_errors`` and ``label_errors_header_only``.

The clean motions of ``--with-faults`` are the same as without it (faults are drawn after
them), and each motion is generated from its own seed, so universes of different sizes share
what they have in common only through the id choice.

For benchmarks and tests, :func:`make_sequence` makes one motion of any kind, rate and length
without writing files (in blocks of 10k frames, so 200k-frame sequences take about 0.6 GB;
gait longer than a minute follows a circle of 10-20 m rather than walking kilometres away);
:func:`synthetic_model` gives the body model in memory.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from contactprep.body import normalise_gender
from contactprep.io import atomic_output
from contactprep.io.amass import write_npz
from contactprep.skeletons import N_SMPL_BODY, N_SMPLH_JOINTS, SMPLH_HEEL_VERTICES, SMPLH_PARENTS


# ---------------------------------------------------------------------------------------------
# Synthetic SMPL-H body model
# ---------------------------------------------------------------------------------------------

N_VERTS = 6890
N_FACES = 13776
SOLE_Y = -1.165  # rest-frame height of the soles (SMPL's rest frame: y up, +z forward, +x left)

# Rest joints of the 22 body joints (gender-neutral base, before the gender scale), metres.
# Left side is +x; the right side mirrors it.
_BODY_REST = np.array([
    [0.000, -0.220, 0.020],    # 0 pelvis
    [0.075, -0.310, 0.010],    # 1 left_hip
    [-0.075, -0.310, 0.010],   # 2 right_hip
    [0.000, -0.110, -0.005],   # 3 spine1
    [0.090, -0.700, 0.012],    # 4 left_knee
    [-0.090, -0.700, 0.012],   # 5 right_knee
    [0.000, 0.020, 0.000],     # 6 spine2
    [0.085, -1.080, -0.035],   # 7 left_ankle
    [-0.085, -1.080, -0.035],  # 8 right_ankle
    [0.000, 0.080, 0.010],     # 9 spine3
    [0.100, -1.135, 0.090],    # 10 left_foot (ball of the foot, toe joint)
    [-0.100, -1.135, 0.090],   # 11 right_foot
    [0.000, 0.300, -0.010],    # 12 neck
    [0.070, 0.210, -0.005],    # 13 left_collar
    [-0.070, 0.210, -0.005],   # 14 right_collar
    [0.000, 0.370, 0.030],     # 15 head
    [0.170, 0.235, -0.015],    # 16 left_shoulder
    [-0.170, 0.235, -0.015],   # 17 right_shoulder
    [0.430, 0.225, -0.030],    # 18 left_elbow
    [-0.430, 0.225, -0.030],   # 19 right_elbow
    [0.680, 0.225, -0.030],    # 20 left_wrist
    [-0.680, 0.225, -0.030],   # 21 right_wrist
])
# Left hand, relative to the parent joint, in SMPL-H's order: index, middle, pinky, ring, thumb
# (three joints each); the right hand mirrors it.
_FINGERS = {
    "index": [(0.090, 0.005, 0.025), (0.035, 0.0, 0.002), (0.025, 0.0, 0.0)],
    "middle": [(0.095, 0.005, 0.002), (0.040, 0.0, 0.0), (0.028, 0.0, 0.0)],
    "pinky": [(0.080, -0.003, -0.038), (0.025, 0.0, -0.002), (0.020, 0.0, 0.0)],
    "ring": [(0.090, 0.0, -0.018), (0.035, 0.0, -0.001), (0.025, 0.0, 0.0)],
    "thumb": [(0.030, -0.015, 0.035), (0.030, -0.010, 0.020), (0.025, -0.005, 0.015)],
}
# Proportions per gender: overall scale about the soles (height about 1.73 / 1.64 / 1.70 m),
# shoulder width and hip width factors.
_GENDER_SHAPE = {"male": (1.040, 1.06, 0.97), "female": (0.985, 0.93, 1.07),
                 "neutral": (1.020, 1.00, 1.00)}
HEEL_BACK = 0.03  # heel vertex this far behind the ankle, at sole height
# smplx's other vertex joints of SMPL-H (toes, face, finger tips): placed where they belong.
_SPECIAL_VERTICES = {
    "LBigToe": 3216, "LSmallToe": 3226, "RBigToe": 6617, "RSmallToe": 6624,
    "nose": 332, "reye": 6260, "leye": 2800, "rear": 4071, "lear": 583,
    "lthumb": 2746, "lindex": 2319, "lmiddle": 2445, "lring": 2556, "lpinky": 2673,
    "rthumb": 6191, "rindex": 5782, "rmiddle": 5905, "rring": 6016, "rpinky": 6133,
}


def rest_skeleton(gender: str = "neutral") -> np.ndarray:
    """Rest joints of the synthetic SMPL-H model for betas = 0, ``(52, 3)`` metres, y up."""
    scale, shoulders, hips = _GENDER_SHAPE[normalise_gender(gender)]
    body = _BODY_REST.copy()
    body[[13, 14, 16, 17, 18, 19, 20, 21], 0] *= shoulders
    body[[1, 2, 4, 5, 7, 8, 10, 11], 0] *= hips
    joints = np.zeros((N_SMPLH_JOINTS, 3))
    joints[:N_SMPL_BODY] = body
    j = N_SMPL_BODY
    for side, wrist in ((1.0, 20), (-1.0, 21)):
        for chain in _FINGERS.values():
            parent = wrist
            for off in chain:
                joints[j] = joints[parent] + np.array([side * off[0], off[1], off[2]])
                parent = j
                j += 1
    sole = np.array([0.0, SOLE_Y, 0.0])
    return sole + (joints - sole) * scale


def _frame(axis):
    """Two unit vectors orthogonal to ``axis`` (for tube rings)."""
    a = axis / np.linalg.norm(axis)
    helper = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def _bones(joints):
    """Tubes of the mesh: (start, end, radius start, radius end, weight joint, blend joint)."""
    par = SMPLH_PARENTS
    tubes = []
    for j in range(1, N_SMPLH_JOINTS):
        p = int(par[j])
        if p in (20, 21):  # palm to each finger base
            r0 = r1 = 0.012
        elif p >= N_SMPL_BODY:
            r0 = r1 = 0.008
        else:
            r0, r1 = {1: (0.08, 0.055), 2: (0.08, 0.055), 4: (0.05, 0.038), 5: (0.05, 0.038),
                      0: (0.09, 0.09), 3: (0.12, 0.12), 6: (0.13, 0.13), 9: (0.07, 0.05),
                      12: (0.05, 0.05), 13: (0.05, 0.05), 14: (0.05, 0.05), 16: (0.045, 0.04),
                      17: (0.045, 0.04), 18: (0.038, 0.032), 19: (0.038, 0.032),
                      7: (0.035, 0.03), 8: (0.035, 0.03)}.get(p, (0.04, 0.04))
        if p in (7, 8):  # the foot: from the heel to past the toe joint, resting on the sole
            continue
        gp = int(par[p]) if p > 0 else p
        tubes.append((joints[p], joints[j], r0, r1, p, gp))
    for ankle, toe in ((7, 10), (8, 11)):
        heel = np.array([joints[ankle, 0], SOLE_Y + 0.03, joints[ankle, 2] - 0.06])
        tubes.append((heel, joints[toe] + [0.0, -0.005, 0.0], 0.03, 0.028, ankle, ankle))
        tip = joints[toe] + [0.0, -0.01, 0.07]
        tubes.append((joints[toe], tip, 0.025, 0.02, toe, toe))
    head_top = joints[15] + [0.0, 0.13, 0.0]
    tubes.append((joints[15], head_top, 0.09, 0.09, 15, 12))
    return tubes


def _finger_tip(joints, j):
    """Position past the last joint of a finger chain."""
    d = joints[j] - joints[SMPLH_PARENTS[j]]
    return joints[j] + 0.8 * d


def body_model_arrays(gender: str = "neutral", seed: int = 0) -> dict:
    """All arrays of a synthetic SMPL-H model in the AMASS ``model.npz`` key layout.

    Returns v_template (6890, 3), f (13776, 3) int32, J_regressor (52, 6890), kintree_table
    (2, 52), weights (6890, 52), posedirs (6890, 3, 459), shapedirs (6890, 3, 16), J (52, 3).
    """
    rng = np.random.default_rng([seed, sum(map(ord, normalise_gender(gender)))])
    joints = rest_skeleton(gender)
    specials = sorted(_SPECIAL_VERTICES.values()) + list(SMPLH_HEEL_VERTICES)
    n_generic = N_VERTS - len(specials)
    verts, wts, faces = [], [], []   # wts: (vertex, joint, weight) triples
    # Joint markers: 6 vertices around every joint (an octahedron); the regressor averages
    # them, so the regressed joint is exactly the intended one, for any (affine) shape.
    jreg_rows = []
    for j in range(N_SMPLH_JOINTS):
        r = 0.004 if j >= N_SMPL_BODY else 0.01
        base = len(verts)
        for k in range(3):
            for sgn in (1.0, -1.0):
                e = np.zeros(3)
                e[k] = sgn * r
                verts.append(joints[j] + e)
                wts.append((len(verts) - 1, max(int(SMPLH_PARENTS[j]), 0), 1.0))
        jreg_rows.append(list(range(base, base + 6)))
        o = [base + i for i in range(6)]  # +x -x +y -y +z -z
        for a in (0, 1):
            for b in (2, 3):
                for c in (4, 5):
                    faces.append((o[a], o[b], o[c]))
    tubes = _bones(joints)
    n_around = [12 if t[2] > 0.02 else 6 for t in tubes]
    lengths = np.array([np.linalg.norm(t[1] - t[0]) for t in tubes])
    budget = n_generic - len(verts)
    # Rings proportional to length; then the leftover vertices go to the longest tubes.
    area = np.array([l * a for l, a in zip(lengths, n_around)])
    rings = np.maximum(2, np.floor(budget * area / area.sum() / np.array(n_around))).astype(int)
    while (rings * n_around).sum() > budget:
        rings[np.argmax(rings)] -= 1
    order = np.argsort(-lengths)
    k = 0
    while budget - (rings * n_around).sum() >= min(n_around):
        i = order[k % len(order)]
        if (rings * n_around).sum() + n_around[i] <= budget:
            rings[i] += 1
        k += 1
        if k > 100000:
            break
    for (p0, p1, r0, r1, wj, bj), nr, na in zip(tubes, rings, n_around):
        axis = p1 - p0
        u, v = _frame(axis)
        base = len(verts)
        for ir in range(nr):
            s = ir / (nr - 1)
            c = p0 + s * axis
            rad = r0 + s * (r1 - r0)
            for ia in range(na):
                ang = 2 * np.pi * ia / na
                verts.append(c + rad * (np.cos(ang) * u + np.sin(ang) * v))
                w = min(1.0, 0.5 + 2.0 * s) if bj != wj else 1.0
                wts.append((len(verts) - 1, wj, w))
                if w < 1.0:
                    wts.append((len(verts) - 1, bj, 1.0 - w))
        for ir in range(nr - 1):
            for ia in range(na):
                a0 = base + ir * na + ia
                a1 = base + ir * na + (ia + 1) % na
                b0, b1 = a0 + na, a1 + na
                faces.append((a0, a1, b1))
                faces.append((a0, b1, b0))
        for cap in (0, nr - 1):  # fan-triangulated end caps close each tube
            ring = [base + cap * na + ia for ia in range(na)]
            for ia in range(1, na - 1):
                tri = (ring[0], ring[ia], ring[ia + 1])
                faces.append(tri if cap else tri[::-1])
    while len(verts) < n_generic:  # a few spare vertices inside the chest
        verts.append(joints[9] + rng.normal(scale=0.02, size=3))
        wts.append((len(verts) - 1, 9, 1.0))
    # Special vertices at their SMPL-H indices: heels, toes, face, finger tips.
    special_pos, special_w = {}, {}
    for side, (ankle, toe) in (("L", (7, 10)), ("R", (8, 11))):
        sx = 1.0 if side == "L" else -1.0
        tip = joints[toe] + [0.0, 0.0, 0.075]
        special_pos[f"{side}BigToe"] = [tip[0] - sx * 0.02, SOLE_Y + 0.01, tip[2]]
        special_pos[f"{side}SmallToe"] = [tip[0] + sx * 0.035, SOLE_Y + 0.01, tip[2] - 0.03]
        special_w[f"{side}BigToe"] = special_w[f"{side}SmallToe"] = {toe: 1.0}
    head = joints[15]
    special_pos.update(nose=head + [0, 0.03, 0.11], leye=head + [0.035, 0.06, 0.085],
                       reye=head + [-0.035, 0.06, 0.085], lear=head + [0.085, 0.04, -0.01],
                       rear=head + [-0.085, 0.04, -0.01])
    for name in ("nose", "leye", "reye", "lear", "rear"):
        special_w[name] = {15: 1.0}
    last = {"index": 24, "middle": 27, "pinky": 30, "ring": 33, "thumb": 36}
    for name, j in last.items():
        special_pos[f"l{name}"] = _finger_tip(joints, j)
        special_pos[f"r{name}"] = _finger_tip(joints, j + 15)
        special_w[f"l{name}"] = {j: 1.0}
        special_w[f"r{name}"] = {j + 15: 1.0}

    generic_index = np.setdiff1d(np.arange(N_VERTS), specials)   # generic i -> vertex index
    v_template = np.zeros((N_VERTS, 3))
    weights = np.zeros((N_VERTS, N_SMPLH_JOINTS))
    v_template[generic_index] = np.array(verts)
    for vi, j, w in wts:
        weights[generic_index[vi], j] += w
    for name, idx in _SPECIAL_VERTICES.items():
        v_template[idx] = special_pos[name]
        for j, w in special_w[name].items():
            weights[idx, j] = w
    for idx, ankle, toe in ((SMPLH_HEEL_VERTICES[0], 7, 10), (SMPLH_HEEL_VERTICES[1], 8, 11)):
        v_template[idx] = [joints[ankle, 0], SOLE_Y, joints[ankle, 2] - HEEL_BACK]
        # Mostly the ankle, some of the toe joint (whose rotation synth keeps at zero).
        weights[idx, ankle] = 0.8
        weights[idx, toe] = 0.2
    faces = generic_index[np.array(faces)]
    if len(faces) >= N_FACES:
        faces = faces[:N_FACES]
    else:  # the second diagonal of some tube quads makes up the count
        extra = faces[len(jreg_rows) * 8::2][: N_FACES - len(faces)][:, [0, 2, 1]]
        faces = np.concatenate([faces, extra])
    faces = faces.astype(np.int32)

    jreg = np.zeros((N_SMPLH_JOINTS, N_VERTS))
    for j, rows in enumerate(jreg_rows):
        jreg[j, generic_index[rows]] = 1.0 / len(rows)

    shapedirs = _shape_directions(v_template, joints, rng)
    posedirs = _pose_directions(v_template, joints, rng)
    kintree = np.stack([SMPLH_PARENTS, np.arange(N_SMPLH_JOINTS)]).astype(np.int64)
    return {
        "v_template": v_template, "f": faces, "J_regressor": jreg, "kintree_table": kintree,
        "weights": weights, "posedirs": posedirs, "shapedirs": shapedirs,
        "J": jreg @ v_template,
    }


def _shape_directions(v, joints, rng, n_betas: int = 16) -> np.ndarray:
    """16 smooth shape directions ``(6890, 3, 16)`` that keep the soles at SOLE_Y.

    Each is a displacement per unit beta of a few centimetres: overall size, leg length,
    torso length, girth, depth, arm length, shoulder width, hip width, neck, foot length, then
    random mixtures of those.
    """
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    hip_y, pelvis_y, ankle_y = joints[1, 1], joints[0, 1], joints[7, 1]
    upper = 1.0 / (1.0 + np.exp(-(y - 0.05) / 0.03))      # smooth "above the chest" mask
    trunk = 1.0 / (1.0 + np.exp(-(y - hip_y) / 0.03))
    foot = 1.0 / (1.0 + np.exp((y - (ankle_y + 0.02)) / 0.01))
    d = np.zeros((len(v), 3, 10))
    d[:, :, 0] = 0.03 * (v - [0.0, SOLE_Y, 0.0])                       # size
    d[:, 1, 1] = 0.03 * (np.minimum(y, hip_y) - SOLE_Y)                 # leg length
    d[:, 1, 2] = 0.03 * np.maximum(y - pelvis_y, 0.0)                   # torso length
    d[:, 0, 3] = 0.05 * np.clip(x, -0.2, 0.2)                           # girth
    d[:, 2, 4] = 0.08 * (z - 0.0) * trunk                               # depth
    d[:, 0, 5] = 0.06 * np.sign(x) * np.maximum(np.abs(x) - 0.17, 0.0) * upper  # arm length
    d[:, 0, 6] = 0.02 * np.sign(x) * np.clip(np.abs(x) - 0.04, 0.0, 0.13) / 0.13 * upper
    d[:, 0, 7] = 0.015 * np.sign(x) * np.clip(np.abs(x) / 0.08, 0.0, 1.0) * (1 - trunk)
    d[:, 1, 8] = 0.015 / (1.0 + np.exp(-(y - 0.28) / 0.01))             # neck
    d[:, 2, 9] = 0.06 * (z - joints[7, 2]) * foot                       # foot length
    mix = rng.normal(scale=0.35, size=(10, n_betas - 10))
    return np.concatenate([d, d @ mix], axis=2)


def _pose_directions(v, joints, rng) -> np.ndarray:
    """Small pose blend shapes ``(6890, 3, 459)`` float32: vertices near the knees, elbows and
    ankles bulge (a few mm per unit of R - I) with the rotation of that joint; zero elsewhere."""
    pd = np.zeros((len(v), 3, 9 * (N_SMPLH_JOINTS - 1)))
    for j, radius, amp in ((4, 0.08, 0.006), (5, 0.08, 0.006), (18, 0.06, 0.004),
                           (19, 0.06, 0.004), (7, 0.10, 0.002), (8, 0.10, 0.002)):
        dist = np.linalg.norm(v - joints[j], axis=1)
        near = np.nonzero(dist < radius)[0]
        fall = (1.0 - dist[near] / radius)[:, None, None]
        coef = rng.normal(scale=amp, size=(1, 3, 9))
        pd[near, :, 9 * (j - 1):9 * j] = fall * coef
    return pd.astype(np.float32)  # stored in float32 (smplx uses float32): half the memory


def make_body_model(path, gender: str = "neutral", seed: int = 0) -> Path:
    """Write one synthetic SMPL-H model in the AMASS ``model.npz`` layout (atomically)."""
    arrays = body_model_arrays(gender, seed)
    return write_npz(Path(path), arrays, compressed=True)


# ---------------------------------------------------------------------------------------------
# Rotation helpers (float64, batched over time)
# ---------------------------------------------------------------------------------------------

def _rot(axis: int, angle) -> np.ndarray:
    """Rotations about a coordinate axis, ``(..., 3, 3)`` for angles ``(...)``."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


_UP_Z = _rot(0, np.pi / 2)  # SMPL's y-up rest frame -> AMASS's z-up world (+90 deg about x)


def _facing(psi) -> np.ndarray:
    """Rest frame -> world for a body facing heading ``psi`` (0 = +x, counter-clockwise)."""
    return _rot(2, np.asarray(psi) + np.pi / 2) @ _UP_Z


def _minjerk(u) -> np.ndarray:
    """Minimum-jerk 0 -> 1 profile on [0, 1] (clipped outside)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def _keys(t, times, values) -> np.ndarray:
    """Piecewise minimum-jerk interpolation through keyframes (held before/after)."""
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    s = _minjerk((t - times[i]) / np.maximum(times[i + 1] - times[i], 1e-9))
    if values.ndim > 1:
        s = s[..., None]
    return values[i] + (values[i + 1] - values[i]) * s


def _unit(v) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rotvec(mats) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> axis-angle ``(..., 3)`` (angles in [0, pi]).

    Through the quaternion, computed from whichever of w, x, y, z is largest (Shepperd's
    method) so it stays accurate near 180 degrees.
    """
    m = np.asarray(mats, dtype=np.float64)
    r00, r11, r22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    sq = np.stack([1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22,
                   1 - r00 - r11 + r22], axis=-1)
    best = np.argmax(sq, axis=-1)
    big = 0.5 * np.sqrt(np.maximum(np.take_along_axis(sq, best[..., None], -1)[..., 0], 1e-300))
    inv = 0.25 / big
    r21, r12, r02 = m[..., 2, 1], m[..., 1, 2], m[..., 0, 2]
    r20, r10, r01 = m[..., 2, 0], m[..., 1, 0], m[..., 0, 1]
    d21, d02, d10 = r21 - r12, r02 - r20, r10 - r01
    s21, s02, s10 = r21 + r12, r02 + r20, r10 + r01
    cases = [
        (big, d21 * inv, d02 * inv, d10 * inv),
        (d21 * inv, big, s10 * inv, s02 * inv),
        (d02 * inv, s10 * inv, big, s21 * inv),
        (d10 * inv, s02 * inv, s21 * inv, big),
    ]
    q = np.zeros(m.shape[:-2] + (4,))
    for c, comps in enumerate(cases):
        sel = best == c
        for i in range(4):
            q[..., i] = np.where(sel, comps[i], q[..., i])
    q *= np.where(q[..., :1] < 0, -1.0, 1.0)                  # w >= 0: angle in [0, pi]
    v = q[..., 1:]
    sin_half = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(sin_half, q[..., 0])
    scale = np.where(sin_half > 1e-12, angle / np.maximum(sin_half, 1e-300),
                     2.0 / np.maximum(q[..., 0], 1e-300))
    return v * scale[..., None]


# ---------------------------------------------------------------------------------------------
# Skeleton geometry used by the motion generator
# ---------------------------------------------------------------------------------------------

class _Skeleton:
    """Rest geometry of one shaped body, as the leg IK and the planners need it."""

    def __init__(self, model, betas):
        self.J = model.rest_joints(betas)                               # (52, 3) y-up rest
        heels = model.shaped_vertices(list(SMPLH_HEEL_VERTICES), betas)
        self.sole_y = float(heels[:, 1].mean())
        self.ankle_h = float(self.J[[7, 8], 1].mean() - self.sole_y)  # flat-foot ankle height
        self.stand_z = float(self.J[0, 1] - self.sole_y)                # pelvis height, rest legs
        J = self.J
        self.legs = []
        for hip, knee, ankle, toe in ((1, 4, 7, 10), (2, 5, 8, 11)):
            u1, u2 = J[knee] - J[hip], J[ankle] - J[knee]
            leg = {"hip": J[hip] - J[0], "u1": u1, "u2": u2, "toe": J[toe] - J[ankle],
                   "ankle_rest": J[ankle] - J[0], "base": u1 @ u1 + u2 @ u2}
            # u1 . Rx(phi) u2 = c0 + a cos(phi) + b sin(phi): the hip-ankle distance as a
            # function of the knee angle phi (rotation about the knee's x axis).
            leg["c0"] = u1[0] * u2[0]
            a = u1[1] * u2[1] + u1[2] * u2[2]
            b = u1[2] * u2[1] - u1[1] * u2[2]
            leg["r"], leg["phi0"] = float(np.hypot(a, b)), float(np.arctan2(b, a))
            leg["dmax"] = self.leg_distance(leg, np.radians(6.0))   # knees never quite locked
            leg["dmin"] = self.leg_distance(leg, np.radians(140.0))
            self.legs.append(leg)

    @staticmethod
    def leg_distance(leg, bend) -> float:
        phi = leg["phi0"] + bend
        return float(np.sqrt(leg["base"] + 2 * (leg["c0"] + leg["r"] * np.cos(phi - leg["phi0"]))))

    def knee_angle(self, leg, d) -> np.ndarray:
        """Knee rotation (about x) that puts the ankle at distance ``d`` from the hip."""
        cosv = (0.5 * (d * d - leg["base"]) - leg["c0"]) / leg["r"]
        return leg["phi0"] + np.arccos(np.clip(cosv, -1.0, 1.0))


def _leg_ik(sk: _Skeleton, side: int, hip_w, ankle_w, g_foot, knee_dir, g_root):
    """Analytic two-link IK. World hip/ankle positions ``(T, 3)``, foot rotation ``(T, 3, 3)``.

    Returns local rotations ``(T, 3, 3)`` of hip, knee and ankle: the knee bends about its x
    axis to make the hip-ankle distance right, the hip rotation aims the leg at the ankle with
    the knee towards ``knee_dir``, and the ankle rotation gives the foot its orientation. The
    ankle lands exactly on target whenever the target is within reach (planners make sure).
    """
    leg = sk.legs[side]
    v = ankle_w - hip_w
    d = np.clip(np.linalg.norm(v, axis=-1), leg["dmin"], leg["dmax"] * 1.0000001)
    phi = sk.knee_angle(leg, d)
    r_knee = _rot(0, phi)
    leg_rest = leg["u1"] + np.einsum("tij,j->ti", r_knee, leg["u2"])    # hip -> ankle, rest
    # Orthonormal frames: (leg direction, knee-forward direction, their cross product).
    a1 = _unit(leg_rest)
    fwd = np.array([0.0, 0.0, 1.0])
    a2 = _unit(fwd - (a1 @ fwd)[:, None] * a1)
    b1 = _unit(v)
    b2 = _unit(knee_dir - np.sum(knee_dir * b1, axis=-1, keepdims=True) * b1)
    rest_frame = np.stack([a1, a2, np.cross(a1, a2)], axis=-1)
    world_frame = np.stack([b1, b2, np.cross(b1, b2)], axis=-1)
    g_hip = world_frame @ np.swapaxes(rest_frame, -1, -2)
    g_knee = g_hip @ r_knee
    l_hip = np.swapaxes(g_root, -1, -2) @ g_hip
    l_ankle = np.swapaxes(g_knee, -1, -2) @ g_foot
    return l_hip, r_knee, l_ankle


# ---------------------------------------------------------------------------------------------
# Foot plans: stance intervals with planted feet, swings between them
# ---------------------------------------------------------------------------------------------

_STANCE_FIELDS = ("t_on", "t_off", "x", "y", "psi", "sd", "sp", "spv", "pd", "pp", "lift", "kick")


def _stance(t_on, t_off, xy, psi, strike=(0.0, 0.0, 0), push=(0.0, 0.0), lift=0.06, kick=0):
    """One stance of a foot, flat-footed at ``xy`` with heading ``psi`` in the middle part.

    ``strike = (duration, pitch, pivot)``: the touch-down phase rotates the foot from ``pitch``
    to flat about the ankle (pivot 0, heel strike: pitch > 0 is toes up; only the heel is in
    contact) or about the toe joint (pivot 1, toe strike: pitch < 0 is heel up; only the toe).
    ``push = (duration, pitch)``: the push-off phase rotates the foot about the toe joint from
    flat to ``pitch`` (heel up); only the toe is in contact. ``lift``: swing height after it.
    """
    return dict(t_on=t_on, t_off=t_off, x=xy[0], y=xy[1], psi=psi, sd=strike[0], sp=strike[1],
                spv=strike[2], pd=push[0], pp=push[1], lift=lift, kick=kick)


def _foot_ankle(sk, side, flat, psi, pitch, toe_pivot):
    """Ankle position ``(T, 3)`` of a foot planted at ``flat`` (the flat-foot ankle position)
    when pitched by ``pitch`` about the ankle, or about the toe joint where ``toe_pivot``."""
    h = _facing(psi)
    d = sk.legs[side]["toe"]
    toe_flat = flat + h @ d
    pitched = toe_flat - np.einsum("tij,tjk,k->ti", h, _rot(0, -pitch), d)
    return np.where(np.asarray(toe_pivot)[..., None], pitched, flat)


def _eval_foot(sk, side, stances, t):
    """Foot state at times ``t`` (T,): ankle (T, 3), rotation (T, 3, 3), heel/toe contact,
    stance flag, heading, and the index of the swing (-1 in stance)."""
    s = {k: np.array([st[k] for st in stances], dtype=np.float64) for k in _STANCE_FIELDS}
    n = len(stances)
    k = np.clip(np.searchsorted(s["t_on"], t, side="right") - 1, 0, n - 1)
    in_stance = (t < s["t_off"][k]) | (t < s["t_on"][0])
    flat = np.stack([s["x"][k], s["y"][k], np.full(len(t), sk.ankle_h)], axis=-1)
    u = t - s["t_on"][k]
    strike = in_stance & (u < s["sd"][k])
    push = in_stance & ~strike & (t > s["t_off"][k] - s["pd"][k])
    toe_strike = strike & (s["spv"][k] == 1)
    pitch = np.zeros(len(t))
    pitch = np.where(strike, s["sp"][k] * (1.0 - _minjerk(u / np.maximum(s["sd"][k], 1e-9))), pitch)
    w = (t - (s["t_off"][k] - s["pd"][k])) / np.maximum(s["pd"][k], 1e-9)
    pitch = np.where(push, s["pp"][k] * _minjerk(w), pitch)
    psi = s["psi"][k].copy()
    ankle = _foot_ankle(sk, side, flat, psi, pitch, push | toe_strike)
    heel = in_stance & ~push & ~toe_strike
    toe = in_stance & ~(strike & ~toe_strike)

    sw = ~in_stance
    if sw.any():
        k1 = np.minimum(k + 1, n - 1)
        t0, t1 = s["t_off"][k], s["t_on"][k1]
        us = np.clip((t - t0) / np.maximum(t1 - t0, 1e-9), 0.0, 1.0)
        m = _minjerk(us)[:, None]
        flat1 = np.stack([s["x"][k1], s["y"][k1], np.full(len(t), sk.ankle_h)], axis=-1)
        start = _foot_ankle(sk, side, flat, s["psi"][k], s["pp"][k], np.ones(len(t), bool))
        end = _foot_ankle(sk, side, flat1, s["psi"][k1], s["sp"][k1], s["spv"][k1] == 1)
        a_sw = start + (end - start) * m
        a_sw[:, 2] += s["lift"][k] * np.sin(np.pi * us)
        ankle = np.where(sw[:, None], a_sw, ankle)
        psi = np.where(sw, s["psi"][k] + (s["psi"][k1] - s["psi"][k]) * m[:, 0], psi)
        pitch = np.where(sw, s["pp"][k] + (s["sp"][k1] - s["pp"][k]) * m[:, 0], pitch)
        swing_u = np.where(sw, us, -1.0)
        kick = sw & (s["kick"][k] > 0)
    else:
        swing_u = np.full(len(t), -1.0)
        kick = np.zeros(len(t), bool)
    g = _facing(psi) @ _rot(0, -pitch)
    return {"ankle": ankle, "g": g, "heel": heel, "toe": toe, "stance": in_stance,
            "psi": psi, "swing_u": swing_u, "kick": kick}


# ---------------------------------------------------------------------------------------------
# Planners: one per motion kind. A plan is continuous in time, so the same plan sampled at
# 30, 60, 100 or 120 fps gives the same motion (and the same contacts on a common time grid).
# ---------------------------------------------------------------------------------------------

KINDS = ("walk", "walk_backwards", "run", "jump", "stand", "turn", "kick", "crouch")


def _dirs(phi):
    """Forward and left unit vectors (.., 2) in the ground plane for heading ``phi``."""
    phi = np.asarray(phi, dtype=np.float64)
    return (np.stack([np.cos(phi), np.sin(phi)], -1), np.stack([-np.sin(phi), np.cos(phi)], -1))


def _upper(t, *, arm_l=0.0, arm_r=0.0, down=np.radians(76), elbow_l=0.2, elbow_r=0.2,
           lean=0.0, yaw=0.0, head_yaw=0.0, head_pitch=0.0):
    """Local rotations of the spine, head and arms ``{joint: (T, 3, 3)}``.

    ``arm_*``: forward swing of each arm (rad), ``down``: arms lowered from the T-pose,
    ``elbow_*``: elbow flexion, ``lean``: forward lean of the spine, ``yaw``: spine twist.
    """
    n = len(t)
    b = lambda v: np.broadcast_to(np.asarray(v, dtype=np.float64), (n,))  # noqa: E731
    spine = _rot(1, b(yaw) / 3) @ _rot(0, b(lean) / 3)
    out = {3: spine, 6: spine, 9: spine,
           12: _rot(0, -0.4 * b(lean)),
           15: _rot(1, b(head_yaw)) @ _rot(0, b(head_pitch) - 0.3 * b(lean)),
           16: _rot(0, -b(arm_l)) @ _rot(2, -b(down)), 17: _rot(0, -b(arm_r)) @ _rot(2, b(down)),
           18: _rot(1, -b(elbow_l)), 19: _rot(1, b(elbow_r))}
    return out


def _gait_plan(rng, sk, seconds, *, run: bool, slow: bool = False):
    """Walking or running along a straight or gently curving path (cyclic gait)."""
    if run:
        v, tc, duty = rng.uniform(2.6, 3.6), rng.uniform(0.66, 0.78), rng.uniform(0.36, 0.40)
        strike = (rng.uniform(0.025, 0.035), -np.radians(rng.uniform(8, 14)), 1)  # forefoot
        push = (rng.uniform(0.07, 0.09), -np.radians(rng.uniform(28, 38)))
        lift, width = rng.uniform(0.15, 0.22), rng.uniform(0.6, 0.8)
    else:
        v, tc, duty = rng.uniform(0.95, 1.45), rng.uniform(1.0, 1.2), rng.uniform(0.60, 0.64)
        strike = (rng.uniform(0.06, 0.09), np.radians(rng.uniform(6, 10)), 0)     # heel strike
        push = (rng.uniform(0.13, 0.18), -np.radians(rng.uniform(22, 32)))
        lift, width = rng.uniform(0.05, 0.09), rng.uniform(0.9, 1.15)
        if slow:  # backwards walking: shorter, slower strides
            v, tc = 0.65 * v, 1.1 * tc
    omega = rng.uniform(-0.15, 0.15) if rng.random() < 0.4 else 0.0
    if seconds > 60.0 and abs(omega) < 0.08:
        # Long (benchmark) sequences walk in circles of 10-20 m instead of kilometres away,
        # where float32 coordinates would lose millimetres.
        omega = 0.08 if omega >= 0 else -0.08
    phi0, start = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    phase0 = rng.uniform(0.0, tc)
    toe_out = np.radians(rng.uniform(2, 8))
    sway, bob = rng.uniform(0.01, 0.025) * (0.5 if run else 1.0), rng.uniform(0.005, 0.015)
    lean = np.radians(rng.uniform(8, 13) if run else rng.uniform(1, 5))
    arm_amp = np.radians(rng.uniform(30, 40) if run else rng.uniform(12, 25))
    elbow = np.radians(rng.uniform(75, 95) if run else rng.uniform(10, 25))
    yaw_amp = np.radians(rng.uniform(3, 7))
    delta = rng.uniform(0.0, 0.04)

    def path(t):
        t = np.asarray(t, dtype=np.float64)
        phi = phi0 + omega * t
        if abs(omega) < 1e-9:
            xy = start + v * t[..., None] * np.array([np.cos(phi0), np.sin(phi0)])
        else:
            xy = start + (v / omega) * np.stack([np.sin(phi) - np.sin(phi0),
                                                 np.cos(phi0) - np.cos(phi)], -1)
        return xy, phi

    feet = []
    for side in (0, 1):
        off = phase0 + side * tc / 2
        leg = sk.legs[side]
        stances = []
        first, last = int(np.floor((-2.0 - off) / tc)), int(np.ceil((seconds + 2.0 - off) / tc))
        for k in range(first, last + 1):
            t_on = off + k * tc
            t_off = t_on + duty * tc
            xy, phi = path(0.5 * (t_on + t_off))
            fwd, left = _dirs(phi)
            pos = xy + left * leg["ankle_rest"][0] * width + fwd * (leg["ankle_rest"][2] + delta)
            psi = phi + (toe_out if side == 0 else -toe_out)
            stances.append(_stance(t_on, t_off, pos, psi, strike, push, lift))
        feet.append(stances)
    t_strike = (phase0, phase0 + tc / 2)
    t_mid = phase0 + duty * tc / 2

    def pelvis(t, limit_at):
        xy, phi = path(t)
        _, left = _dirs(phi)
        xy = xy + left * (sway * np.cos(2 * np.pi * (t - t_mid) / tc))[:, None]
        if run:  # highest in flight, between the stances
            z = sk.stand_z - 0.04 - 0.04 * np.cos(4 * np.pi * (t - t_mid) / tc)
        else:
            z = sk.stand_z - 0.012 + bob * np.cos(4 * np.pi * (t - t_mid) / tc)
        yaw = -yaw_amp * np.cos(2 * np.pi * (t - t_strike[0]) / tc)
        return {"xy": xy, "phi": phi, "z": z, "yaw": yaw, "lean": np.full(len(t), lean),
                "roll": np.zeros(len(t))}

    def upper(t, pel):
        return _upper(t, arm_l=arm_amp * np.cos(2 * np.pi * (t - t_strike[1]) / tc),
                      arm_r=arm_amp * np.cos(2 * np.pi * (t - t_strike[0]) / tc),
                      elbow_l=elbow, elbow_r=elbow, lean=0.5 * lean, yaw=-pel["yaw"])

    n_steps = sum(1 for f in feet for st in f if 0.0 <= st["t_on"] <= seconds)
    info = {"speed": v, "omega": omega, "steps": n_steps}
    return {"feet": feet, "pelvis": pelvis, "upper": upper, "info": info}


def _standing_feet(sk, xy, phi, toe_out, width=1.0):
    """Flat-foot positions (left, right) under a body standing at ``xy`` facing ``phi``."""
    fwd, left = _dirs(phi)
    out = []
    for side in (0, 1):
        r = sk.legs[side]["ankle_rest"]
        pos = xy + left * r[0] * width + fwd * r[2]
        out.append((pos, phi + (toe_out if side == 0 else -toe_out)))
    return out


def _stand_plan(rng, sk, seconds):
    """Standing still: feet planted throughout; sway, breathing, maybe looking around."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    variant = ["still", "look", "shift"][int(rng.integers(3))]
    toe_out = np.radians(rng.uniform(3, 10))
    width = rng.uniform(0.9, 1.3)
    feet = [[_stance(-1.0, seconds + 1.0, p, psi)]
            for p, psi in _standing_feet(sk, xy0, phi0, toe_out, width)]
    f_sway, a_sway = rng.uniform(0.15, 0.4), rng.uniform(0.005, 0.015)
    ph = rng.uniform(0, 2 * np.pi)
    t_shift = rng.uniform(0.3, 0.6) * seconds
    look = rng.uniform(0.5, 0.9) * rng.choice([-1, 1])
    arm_l, arm_r = rng.uniform(-0.1, 0.15, size=2)

    def pelvis(t, limit_at):
        _, left = _dirs(phi0)
        lat = a_sway * np.sin(2 * np.pi * f_sway * t + ph)
        if variant == "shift":
            lat = lat + _keys(t, [t_shift - 0.5, t_shift + 0.3], [0.0, 0.05])
        xy = xy0 + left * lat[:, None]
        z = sk.stand_z - 0.01 + 0.003 * np.sin(2 * np.pi * 0.25 * t)
        n = len(t)
        return {"xy": xy, "phi": np.full(n, phi0), "z": z, "yaw": np.zeros(n),
                "lean": np.full(n, 0.02), "roll": np.zeros(n)}

    def upper(t, pel):
        head = 0.0
        if variant == "look":
            q = seconds / 4
            head = _keys(t, [q * 0.5, q * 1.5, q * 2.5, q * 3.5], [0.0, look, -look, 0.0])
        return _upper(t, arm_l=arm_l, arm_r=arm_r, head_yaw=head)

    return {"feet": feet, "pelvis": pelvis, "upper": upper,
            "info": {"variant": variant, "look_first": "left" if look > 0 else "right"}}


def _turn_plan(rng, sk, seconds):
    """Turning on the spot by 90-180 degrees with small flat-footed steps."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    angle = np.radians(rng.uniform(90, 180)) * rng.choice([-1, 1])
    n_steps = int(np.ceil(abs(angle) / np.radians(50))) + 1
    t0 = rng.uniform(0.3, 0.7)
    step = min(rng.uniform(0.38, 0.5), max(0.25, (seconds - t0 - 0.4) / n_steps))
    swing = 0.8 * step
    toe_out, lift = np.radians(rng.uniform(3, 8)), rng.uniform(0.03, 0.06)
    t_end = t0 + (n_steps - 1) * step + swing  # the last foot lands facing the new way
    heading = lambda t: _keys(t, [t0, t_end], [phi0, phi0 + angle])  # noqa: E731
    first = 0 if angle > 0 else 1  # lead with the foot on the turning side
    init = _standing_feet(sk, xy0, phi0, toe_out)
    # Each foot alternates stance (planted) and swing (lifted), leading foot first.
    feet = [[], []]
    state = [(-1.0,) + init[0], (-1.0,) + init[1]]
    for i in range(n_steps):
        side = first if i % 2 == 0 else 1 - first
        t_lift, t_land = t0 + i * step, t0 + i * step + swing
        on, pos, psi = state[side]
        feet[side].append(_stance(on, t_lift, pos, psi, lift=lift))
        facing = float(heading(np.array([t_land]))[0])
        pos_new, psi_new = _standing_feet(sk, xy0, facing, toe_out)[side]
        state[side] = (t_land, pos_new, psi_new)
    for side in (0, 1):
        on, pos, psi = state[side]
        feet[side].append(_stance(on, seconds + 1.0, pos, psi, lift=lift))

    def pelvis(t, limit_at):
        n = len(t)
        return {"xy": np.broadcast_to(xy0, (n, 2)).copy(), "phi": heading(t),
                "z": np.full(n, sk.stand_z - 0.02), "yaw": np.zeros(n), "lean": np.full(n, 0.03),
                "roll": np.zeros(n)}

    def upper(t, pel):
        return _upper(t, arm_l=0.05, arm_r=0.05, head_yaw=0.25 * np.sign(angle) *
                      np.sin(np.pi * np.clip((t - t0) / (t_end - t0), 0, 1)))

    return {"feet": feet, "pelvis": pelvis, "upper": upper,
            "info": {"angle": float(np.degrees(angle)), "steps": n_steps}}


def _jump_plan(rng, sk, seconds):
    """A two-footed jump, in place or forward: crouch, push off, flight, land, recover."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    dist = rng.uniform(0.3, 0.7) if rng.random() < 0.6 else rng.uniform(0.0, 0.1)
    toe_out = np.radians(rng.uniform(3, 8))
    t_c0 = rng.uniform(0.3, 0.6) * min(1.0, seconds / 3.0)
    t_c1 = t_c0 + rng.uniform(0.3, 0.45)            # crouched: push-off starts
    push = rng.uniform(0.12, 0.16)
    t_to = t_c1 + push                                # take-off
    flight = rng.uniform(0.3, 0.42)
    t_land = t_to + flight
    crouch, absorb = rng.uniform(0.1, 0.2), rng.uniform(0.06, 0.14)
    strike = (0.05, -np.radians(rng.uniform(12, 20)), 1)  # land on the toes first
    fwd, _ = _dirs(phi0)
    before = _standing_feet(sk, xy0, phi0, toe_out)
    after = _standing_feet(sk, xy0 + fwd * dist, phi0, toe_out)
    feet = []
    for side in (0, 1):
        feet.append([
            _stance(-1.0, t_to, before[side][0], before[side][1],
                    push=(push, -np.radians(rng.uniform(28, 36))), lift=rng.uniform(0.06, 0.12)),
            _stance(t_land, seconds + 1.0, after[side][0], after[side][1], strike=strike),
        ])
    z0 = sk.stand_z - 0.015

    def pelvis(t, limit_at):
        n = len(t)
        xy = xy0 + fwd * _keys(t, [t_c1 - 0.1, t_land + 0.15], [0.0, dist])[:, None]
        z_to, z_land = limit_at(np.array([t_to - 1e-4, t_land + 1e-4]))
        z = _keys(t, [t_c0, t_c1, t_to, t_land, t_land + 0.3, t_land + 0.8],
                  [z0, z0 - crouch, z0 + 0.15, z_land, z0 - absorb, z0])
        # Ballistic flight through the take-off and landing heights.
        v0 = (z_land - z_to) / flight + 0.5 * 9.81 * flight
        tau = t - t_to
        z = np.where((tau > 0) & (t < t_land), z_to + v0 * tau - 0.5 * 9.81 * tau * tau, z)
        lean = _keys(t, [t_c0, t_c1, t_to, t_land, t_land + 0.3, t_land + 0.8],
                     [0.03, 0.35, 0.1, 0.1, 0.3, 0.03])
        return {"xy": xy, "phi": np.full(n, phi0), "z": z, "yaw": np.zeros(n), "lean": lean,
                "roll": np.zeros(n)}

    def upper(t, pel):
        swing = _keys(t, [t_c0, t_c1, t_to, t_land, t_land + 0.5], [0.0, -0.7, 1.2, 0.4, 0.0])
        return _upper(t, arm_l=swing, arm_r=swing, elbow_l=0.3, elbow_r=0.3, lean=0.5 * pel["lean"])

    return {"feet": feet, "pelvis": pelvis, "upper": upper, "info": {"distance": dist}}


def _kick_plan(rng, sk, seconds):
    """A forward kick with one leg while the other foot stays planted."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    side = int(rng.integers(2))
    toe_out = np.radians(rng.uniform(3, 8))
    dur = rng.uniform(0.7, 0.95)
    t_k0 = rng.uniform(0.35, 0.6) * max(0.5, seconds - dur)
    t_k1 = t_k0 + dur
    height = np.radians(rng.uniform(45, 80))   # leg elevation at the top of the kick
    stand = _standing_feet(sk, xy0, phi0, toe_out)
    feet = [None, None]
    pos, psi = stand[side]
    feet[side] = [_stance(-1.0, t_k0, pos, psi, push=(0.1, -np.radians(20)), lift=0.1, kick=1),
                  _stance(t_k1, seconds + 1.0, pos, psi)]
    feet[1 - side] = [_stance(-1.0, seconds + 1.0, *stand[1 - side])]
    _, left = _dirs(phi0)
    shift = (1.0 if side == 1 else -1.0) * rng.uniform(0.03, 0.05)  # weight onto the support foot

    def pelvis(t, limit_at):
        n = len(t)
        w = _keys(t, [t_k0 - 0.3, t_k0, t_k1, t_k1 + 0.3], [0.0, 1.0, 1.0, 0.0])
        xy = xy0 + left * (shift * w)[:, None]
        up = _keys(t, [t_k0, t_k0 + 0.55 * dur, t_k1], [0.0, 1.0, 0.0])
        return {"xy": xy, "phi": np.full(n, phi0), "z": sk.stand_z - 0.015 - 0.03 * w,
                "yaw": np.zeros(n), "lean": 0.03 - 0.15 * up, "roll": np.zeros(n)}

    def upper(t, pel):
        up = _keys(t, [t_k0, t_k0 + 0.55 * dur, t_k1], [0.0, 1.0, 0.0])
        # The arm opposite the kicking leg swings forward, the other one back.
        arm_l, arm_r = (0.6 * up, -0.3 * up) if side == 1 else (-0.3 * up, 0.6 * up)
        return _upper(t, down=np.radians(60), lean=-0.5 * 0.15 * up, arm_l=arm_l, arm_r=arm_r)

    kick = {"side": side, "height": height}
    return {"feet": feet, "pelvis": pelvis, "upper": upper, "kick": kick,
            "info": {"side": "left" if side == 0 else "right"}}


def _crouch_plan(rng, sk, seconds):
    """Squatting / sitting down on the heels and standing up again, feet planted."""
    phi0, xy0 = rng.uniform(-np.pi, np.pi), rng.uniform(-1.5, 1.5, size=2)
    variant = "sit" if rng.random() < 0.4 else "squat"
    depth = rng.uniform(0.35, 0.45) if variant == "sit" else rng.uniform(0.22, 0.38)
    back = rng.uniform(0.08, 0.15) if variant == "sit" else rng.uniform(0.03, 0.08)
    toe_out = np.radians(rng.uniform(5, 15))
    width = rng.uniform(1.1, 1.6)
    feet = [[_stance(-1.0, seconds + 1.0, p, psi)]
            for p, psi in _standing_feet(sk, xy0, phi0, toe_out, width)]
    reps = 2 if seconds > 5.5 and rng.random() < 0.5 else 1
    slot = seconds / reps
    keys_t, keys_v = [], []
    for r in range(reps):
        a = r * slot + rng.uniform(0.1, 0.2) * slot
        down = a + rng.uniform(0.2, 0.3) * slot
        up = down + rng.uniform(0.15, 0.3) * slot
        top = min(up + rng.uniform(0.2, 0.3) * slot, (r + 1) * slot)
        keys_t += [a, down, up, top]
        keys_v += [0.0, 1.0, 1.0, 0.0]
    fwd, _ = _dirs(phi0)
    z0 = sk.stand_z - 0.012

    def pelvis(t, limit_at):
        n = len(t)
        d = _keys(t, keys_t, keys_v)
        return {"xy": xy0 - fwd * (back * d)[:, None], "phi": np.full(n, phi0),
                "z": z0 - depth * d, "yaw": np.zeros(n), "lean": 0.03 + 0.45 * d,
                "roll": np.zeros(n)}

    def upper(t, pel):
        d = _keys(t, keys_t, keys_v)
        return _upper(t, arm_l=1.2 * d, arm_r=1.2 * d, elbow_l=0.2 + 0.3 * d,
                      elbow_r=0.2 + 0.3 * d, lean=0.2 * d, head_pitch=-0.3 * d)

    return {"feet": feet, "pelvis": pelvis, "upper": upper,
            "info": {"variant": variant, "reps": reps}}


def _plan(kind, rng, sk, seconds):
    if kind == "walk" or kind == "walk_backwards":
        plan = _gait_plan(rng, sk, seconds, run=False, slow=kind == "walk_backwards")
        if kind == "walk_backwards":
            # Walking backwards is forward walking played in reverse: heel strikes become
            # toe-first landings and push-offs become heel-first lifts.
            plan["time_map"] = lambda t: seconds - t
        return plan
    if kind == "run":
        return _gait_plan(rng, sk, seconds, run=True)
    builders = {"jump": _jump_plan, "stand": _stand_plan, "turn": _turn_plan, "kick": _kick_plan,
                "crouch": _crouch_plan}
    if kind not in builders:
        raise ValueError(f"unknown motion kind {kind!r}; expected one of {KINDS}")
    return builders[kind](rng, sk, seconds)


def _kick_path(sk, side, hip, phi, u, height):
    """Ankle target of a kicking leg relative to its hip: back-swing, kick up, retract."""
    leg = sk.legs[side]
    beta = _keys(u, [0.0, 0.3, 0.6, 1.0], [0.0, -np.radians(25), height, 0.0])
    dist = leg["dmax"] * _keys(u, [0.0, 0.3, 0.6, 1.0], [0.9, 0.8, 0.99, 0.9])
    fwd, _ = _dirs(phi)
    direction = np.concatenate([fwd * np.sin(beta)[:, None], -np.cos(beta)[:, None]], axis=-1)
    return hip + direction * dist[:, None]


def _synthesize(sk, plan, t, hand_pose):
    """Poses ``(T, 156)``, trans ``(T, 3)`` and contacts ``(T, 4)`` of a plan at times ``t``."""
    tm = plan.get("time_map")
    tau = tm(t) if tm is not None else t
    legs = sk.legs

    def root_rotation(pel):
        tilt = _rot(1, pel["yaw"]) @ _rot(0, pel["lean"]) @ _rot(2, pel["roll"])  # rest frame
        return _facing(pel["phi"]) @ tilt

    def limits(times, feet=None, pel=None):
        """Highest pelvis z keeping every planted foot within reach, ``(T,)``."""
        feet = feet or [_eval_foot(sk, s, plan["feet"][s], times) for s in (0, 1)]
        # Only the pelvis' ground position and orientation matter here, not its height.
        pel = pel or plan["pelvis"](times, lambda x: np.zeros(len(x)))
        g0 = root_rotation(pel)
        lim = np.full(len(times), np.inf)
        for s in (0, 1):
            c = g0 @ legs[s]["hip"]
            h2 = np.sum((feet[s]["ankle"][:, :2] - (pel["xy"] + c[:, :2])) ** 2, axis=-1)
            reach = np.sqrt(np.maximum(legs[s]["dmax"] ** 2 - h2, 0.0))
            z = feet[s]["ankle"][:, 2] + reach - c[:, 2]
            lim = np.where(feet[s]["stance"], np.minimum(lim, z), lim)
        return lim

    feet = [_eval_foot(sk, s, plan["feet"][s], tau) for s in (0, 1)]
    pel = plan["pelvis"](tau, lambda times: limits(times))
    g0 = root_rotation(pel)
    z = np.minimum(pel["z"], limits(tau, feet, pel))
    pelvis_pos = np.concatenate([pel["xy"], z[:, None]], axis=-1)
    n = len(t)
    local = np.broadcast_to(np.eye(3), (n, N_SMPL_BODY, 3, 3)).copy()
    local[:, 0] = g0
    for s, (hip_j, knee_j, ankle_j) in enumerate(((1, 4, 7), (2, 5, 8))):
        f = feet[s]
        hip = pelvis_pos + g0 @ legs[s]["hip"]
        target = f["ankle"].copy()
        kick = plan.get("kick")
        if kick is not None and kick["side"] == s and f["kick"].any():
            m = f["kick"]
            u = f["swing_u"][m]
            w = (_minjerk(u / 0.2) * _minjerk((1.0 - u) / 0.2))[:, None]
            path = _kick_path(sk, s, hip[m], pel["phi"][m], u, kick["height"])
            target[m] = (1.0 - w) * target[m] + w * path
        # Swinging feet stay within reach (planted ones are, by the pelvis height above).
        v = target - hip
        d = np.linalg.norm(v, axis=-1, keepdims=True)
        swing = ~f["stance"][:, None]
        target = np.where(swing, hip + v * np.clip(d, legs[s]["dmin"], legs[s]["dmax"]) / d, target)
        fwd, _ = _dirs(f["psi"])
        knee_dir = np.concatenate([fwd, np.full((n, 1), 0.5)], axis=-1)
        local[:, hip_j], local[:, knee_j], local[:, ankle_j] = _leg_ik(
            sk, s, hip, target, f["g"], knee_dir, g0)
    for j, r in plan["upper"](tau, pel).items():
        local[:, j] = r
    poses = np.zeros((n, 3 * N_SMPLH_JOINTS))
    poses[:, :3 * N_SMPL_BODY] = _rotvec(local[:, :N_SMPL_BODY]).reshape(n, -1)
    poses[:, 3 * N_SMPL_BODY:] = hand_pose
    trans = pelvis_pos - sk.J[0]
    contacts = np.stack([feet[0]["heel"], feet[1]["heel"], feet[0]["toe"], feet[1]["toe"]], axis=-1)
    return poses, trans, contacts.astype(np.uint8)


def _hand_pose(rng) -> np.ndarray:
    """A relaxed, slightly curled hand pose for both hands, ``(90,)`` axis-angle."""
    curl = np.zeros((2, 15, 3))
    for h, sign in ((0, -1.0), (1, 1.0)):
        for f in range(4):                       # index, middle, pinky, ring: curl about z
            base = rng.uniform(0.1, 0.35)
            curl[h, 3 * f:3 * f + 3, 2] = sign * base * np.array([1.0, 1.2, 0.8])
        curl[h, 12:15, 1] = sign * rng.uniform(0.0, 0.2)  # thumb
    return curl.reshape(-1)


def synthetic_model(gender: str = "neutral", seed: int = 0, arrays=None):
    """The synthetic SMPL-H model as an in-memory :class:`~contactprep.body.BodyModel`.

    The same arrays ``make_body_model(path, gender, seed)`` writes (``arrays``: those of
    ``body_model_arrays(gender, seed)`` if already at hand). The last few are cached.
    """
    from contactprep.body import BodyModel

    key = (normalise_gender(gender), int(seed))
    if key not in _MODEL_CACHE:
        if len(_MODEL_CACHE) >= 6:  # ~45 MB each
            _MODEL_CACHE.pop(next(iter(_MODEL_CACHE)))
        a = body_model_arrays(*key) if arrays is None else arrays
        parents = a["kintree_table"][0].astype(np.int64)
        parents[0] = -1
        _MODEL_CACHE[key] = BodyModel(a["v_template"], a["shapedirs"], a["posedirs"],
                                      a["J_regressor"], a["weights"], parents,
                                      a["f"].astype(np.int64), path="<synthetic>")
    return _MODEL_CACHE[key]


_MODEL_CACHE: dict = {}


def random_betas(rng, n: int = 16) -> np.ndarray:
    """Body shape coefficients ``(n,)`` as AMASS subjects have them (clipped normal)."""
    return np.clip(rng.normal(scale=0.8, size=n), -2.0, 2.0)


def make_sequence(kind: str, fps: float, seconds: float, rng, model=None, *, betas=None):
    """One synthetic motion of ``kind`` (see ``KINDS``) at ``fps`` for ``seconds``.

    ``rng``: a ``numpy.random.Generator`` (the motion depends only on its state, the kind and
    ``seconds``, not on ``fps``: the same seed at another rate samples the same continuous
    motion). ``model``: the body model the poses are planned for (default: the synthetic
    neutral one). Returns ``poses (T, 156)`` float64 (AMASS SMPL+H layout), ``trans (T, 3)``
    float64 metres z up, ``betas (16,)`` float64 and the ground-truth ``contacts (T, 4)`` uint8
    in FOOT_JOINTS order (left heel = left ankle, right heel, left toe, right toe), with
    ``T = round(seconds * fps)`` frames at times ``i / fps``. 20-40k frames per second.
    """
    if fps <= 0 or not np.isfinite(fps):
        raise ValueError(f"fps must be positive, got {fps}")
    if seconds <= 0:
        raise ValueError(f"seconds must be positive, got {seconds}")
    poses, trans, betas, contacts, _ = _generate(kind, fps, seconds, rng, model, betas)
    return poses, trans, betas, contacts


def _generate(kind, fps, seconds, rng, model, betas):
    """make_sequence plus the plan's facts (speed, turn angle, ...) for the descriptions."""
    model = synthetic_model() if model is None else model
    betas = random_betas(rng) if betas is None else np.asarray(betas, dtype=np.float64)
    sk = _Skeleton(model, betas)
    plan = _plan(kind, rng, sk, float(seconds))
    hand = _hand_pose(rng)
    n = max(2, int(round(seconds * fps)))
    t = np.arange(n) / float(fps)
    # Every frame depends on its time only, so long sequences are made a block at a time.
    parts = [_synthesize(sk, plan, t[a:a + _BLOCK], hand) for a in range(0, n, _BLOCK)]
    poses, trans, contacts = (np.concatenate(p) for p in zip(*parts))
    return poses, trans, betas, contacts, plan["info"]


_BLOCK = 10000  # frames synthesised at once (bounded memory for long sequences)


# ---------------------------------------------------------------------------------------------
# Descriptions
# ---------------------------------------------------------------------------------------------

_TEMPLATES = {
    "walk": ["{S} walks forward.", "{s} walks {pace} {curve}.", "{S} takes {steps} steps forward.",
             "{S} is walking forward {pace}.", "walking forward.", "{s} walks ahead {curve}.",
             "{S} strolls forward."],
    "walk_backwards": ["{S} walks backwards.", "{s} takes {steps} steps backwards.",
                       "{S} is walking backward slowly.", "{s} walks in reverse.",
                       "Walking backwards carefully.", "{S} steps backwards {curve}."],
    "run": ["{S} runs forward.", "{s} is jogging {curve}.", "{S} jogs forward {pace}.",
            "{s} runs {curve}.", "Running forward.", "{S} runs ahead {pace}."],
    "run_fast": ["{S} sprints forward."],
    "jump_forward": ["{S} jumps forward.", "{s} does a standing long jump.",
                     "{S} jumps forward with both feet.",
                     "{s} bends {poss} knees and jumps forward.",
                     "A jump forward with both legs."],
    "jump_up": ["{S} jumps in place.", "{s} jumps up.", "{S} jumps straight up with both feet.",
                "{s} crouches and jumps up on the spot.", "jumping in place once."],
    "stand_still": ["{S} stands still.", "{s} is standing in place.", "{S} stands without moving.",
                    "standing still.", "{S} waits, standing."],
    "stand_look": ["{S} stands and looks around.",
                   "{s} looks to the {first} and then to the {other}.",
                   "{S} stands still, turning {poss} head.", "Standing, {s} looks around."],
    "stand_shift": ["{S} stands and shifts {poss} weight.",
                    "{s} stands still and shifts weight to one side.",
                    "{S} is standing and leans a little to the side.",
                    "standing while shifting weight."],
    "turn": ["{S} turns {side}.", "{s} turns to the {side} on the spot.",
             "{S} rotates in place to the {side}.", "{s} turns {amount} to the {side}.",
             "{S} steps around, turning {side}."],
    "turn_around": ["{S} turns around."],
    "kick": ["{S} kicks with the {side} foot.", "{s} kicks forward with {poss} {side} leg.",
             "{S} does a {side}-footed kick.", "{s} kicks something in front of {obj}.",
             "A forward kick with the {side} leg."],
    "crouch_squat": ["{S} squats down and stands back up.", "{s} crouches down and gets up again.",
                     "{S} bends {poss} knees into a squat.", "{s} does {squats}."],
    "crouch_sit": ["{S} sits down as if on a chair and stands up{twice}.",
                   "{s} lowers into a sitting position and rises again.",
                   "{S} crouches down low and stands back up.",
                   "sitting down on an invisible chair and getting up."],
}
_SUBJECTS = {"male": ("a man", "a person", "someone", "the man", "a human"),
             "female": ("a woman", "a person", "someone", "the woman", "a human"),
             "neutral": ("a person", "someone", "a human", "the person", "a figure")}
_PRONOUNS = {"male": ("his", "him"), "female": ("her", "her"), "neutral": ("their", "them")}


def _describe(kind, info, gender, rng, n):
    """``n`` distinct English descriptions of a motion, templates filled from its plan."""
    subject = _SUBJECTS[gender][int(rng.integers(len(_SUBJECTS[gender])))]
    f = {"s": subject, "S": subject[0].upper() + subject[1:], "poss": _PRONOUNS[gender][0],
         "obj": _PRONOUNS[gender][1]}
    groups = [kind]
    if kind in ("walk", "walk_backwards", "run"):
        v, om = info["speed"], info["omega"]
        if kind == "run":
            f["pace"] = "fast" if v > 3.3 else "at a steady pace"
            groups += ["run_fast"] if v > 3.3 else []
        else:
            f["pace"] = "slowly" if v < 1.1 else "briskly" if v > 1.35 else "at a normal pace"
        f["curve"] = ("curving to the " + ("left" if om > 0 else "right")) if abs(om) > 0.05 \
            else "in a straight line"
        f["steps"] = info["steps"]
    elif kind == "jump":
        groups = ["jump_forward" if info["distance"] > 0.2 else "jump_up"]
    elif kind == "stand":
        groups = ["stand_" + info["variant"]]
        f["first"] = info.get("look_first", "left")
        f["other"] = "right" if f["first"] == "left" else "left"
    elif kind == "turn":
        a = abs(info["angle"])
        f["side"] = "left" if info["angle"] > 0 else "right"
        f["amount"] = "around" if a > 150 else f"about {int(round(a / 45.0)) * 45} degrees"
        groups += ["turn_around"] if a > 150 else []
    elif kind == "kick":
        f["side"] = info["side"]
    elif kind == "crouch":
        groups = ["crouch_" + info["variant"]]
        f["twice"] = " twice" if info["reps"] > 1 else ""
        f["squats"] = "two squats" if info["reps"] > 1 else "a squat"
    if groups[0] not in _TEMPLATES:
        raise ValueError(f"unknown motion kind {kind!r}")
    pool = [t for g in groups for t in _TEMPLATES[g]]
    pick = rng.choice(len(pool), size=min(n, len(pool)), replace=False)
    return [pool[i].format(**f) for i in pick]


# ---------------------------------------------------------------------------------------------
# The universe: body models, AMASS, KIT-ML, ground truth
# ---------------------------------------------------------------------------------------------

SECONDS = {"walk": (3.0, 8.0), "walk_backwards": (3.0, 6.0), "run": (2.5, 5.0), "jump": (2.5, 4.0),
           "stand": (2.0, 5.0), "turn": (3.0, 5.0), "kick": (2.5, 4.5), "crouch": (3.5, 7.0)}
FPS = {"KIT": 100.0, "CMU": 120.0, "EKUT": 100.0}
GENDER_P = (("male", 0.45), ("female", 0.45), ("neutral", 0.10))
FAULTS = ("amass_missing", "length_mismatch", "truncated_npz", "nan_poses", "no_annotations",
          "not_in_manifest", "kitml_invalid")
# What `contactprep match` (default options) reports for each fault.
FAULT_STATUS = {"amass_missing": "amass_missing", "length_mismatch": "length_mismatch",
                "truncated_npz": "amass_invalid", "nan_poses": "amass_invalid",
                "no_annotations": "no_annotations", "not_in_manifest": "not_in_manifest",
                "kitml_invalid": "kitml_invalid"}
NOT_IN_MANIFEST_ID = "99999"
LENGTH_OFFSET = 3  # frames the MMM file of the length_mismatch fault is short by


def _split_counts(n):
    """Motions per split, about 60/20/20 and each split non-empty from 3 motions on."""
    if n <= 0:
        return {"train": 0, "val": 0, "test": 0}
    val = max(1, round(0.2 * n)) if n >= 3 else 0
    test = max(1, round(0.2 * n)) if n >= 2 else 0
    return {"train": n - val - test, "val": val, "test": test}


def choose_motions(manifest, n_motions, seed, with_faults=False):
    """Deterministic choice of ids, sub-datasets, kinds, genders and durations.

    Returns a list of dicts (id, entry, split, amass_rel, subdataset, fps, kind, gender,
    seconds, fault) sorted by id: ``n_motions`` clean ones spread over the TEMOS splits
    (CMU-sourced ones at 120 fps, some KIT ones stored under the EKUT fallback, at least one
    path with a space) and, with faults, one extra id per entry of FAULTS.
    """
    rng = np.random.default_rng([int(seed), 7])
    usable = [e for e in manifest.values()
              if not e.known_missing and e.split in ("train", "val", "test")]
    spaced = sorted(e.kitml_id for e in usable if " " in e.amass_path)
    chosen = []
    counts = _split_counts(n_motions)
    n_cmus = {s: int(round(0.3 * c)) if c >= 2 else 0 for s, c in counts.items()}
    if n_motions >= 2 and not any(n_cmus.values()):
        n_cmus["test"] = 1   # always some CMU-sourced (120 fps) motion
    for split, count in counts.items():
        pool = [e for e in usable if e.split == split]
        cmu = sorted((e for e in pool if e.identifier == "cmu"), key=lambda e: e.kitml_id)
        kit = sorted((e for e in pool if e.identifier == "kit" and " " not in e.amass_path),
                     key=lambda e: e.kitml_id)
        n_cmu = min(len(cmu), n_cmus[split])
        if count - n_cmu > len(kit):
            raise ValueError(f"n_motions={n_motions} needs {count} {split} motions; the manifest "
                             f"has {len(kit) + len(cmu)} usable ones")
        picks = [cmu[i] for i in rng.choice(len(cmu), n_cmu, replace=False)]
        picks += [kit[i] for i in rng.choice(len(kit), count - n_cmu, replace=False)]
        chosen += picks
    if chosen and spaced:
        # A path with a space ("572/dance_waltz 01_poses.npz") replaces the first KIT pick.
        space = manifest[spaced[int(rng.integers(len(spaced)))]]
        i = next((k for k, e in enumerate(chosen)
                  if e.identifier == "kit" and e.split == space.split), 0)
        chosen[i] = space
    kit_ids = [k for k, e in enumerate(chosen) if e.identifier == "kit" and " " not in e.amass_path]
    n_ekut = max(1, len(kit_ids) // 10) if len(chosen) >= 5 and kit_ids else 0
    ekut = set(rng.choice(kit_ids, n_ekut, replace=False).tolist()) if n_ekut else set()
    motions = []
    for k, e in enumerate(chosen):
        rel = e.candidates()[0]
        if k in ekut:  # found only through the fallback order (kit: KIT, CMU, EKUT)
            rel = f"EKUT/{e.amass_path}"
        motions.append({"id": e.kitml_id, "entry": e, "split": e.split, "amass_rel": rel,
                        "fault": None})
    if with_faults:
        taken = {m["id"] for m in motions}
        rest = sorted((e for e in usable if e.kitml_id not in taken and e.identifier == "kit"),
                      key=lambda e: e.kitml_id)
        picks = rng.choice(len(rest), len(FAULTS), replace=False)
        missing = sorted(e.kitml_id for e in manifest.values() if e.known_missing)
        for fault, i in zip(FAULTS, picks):
            e = rest[i]
            if fault == "amass_missing":  # a really missing one, e.g. "125/TPose 1_poses.npz"
                e = manifest["01583"] if "01583" in manifest else manifest[missing[0]]
            if fault == "not_in_manifest":
                motions.append({"id": NOT_IN_MANIFEST_ID, "entry": None, "split": "-",
                                "amass_rel": f"KIT/{e.amass_path}", "fault": fault})
                continue
            motions.append({"id": e.kitml_id, "entry": e, "split": e.split,
                            "amass_rel": e.candidates()[0], "fault": fault})
    kinds = [KINDS[i] for i in rng.permutation(len(KINDS))]
    for k, m in enumerate(motions):
        m["subdataset"] = m["amass_rel"].split("/", 1)[0]
        m["fps"] = FPS[m["subdataset"]]
        m["kind"] = kinds[k % len(kinds)]
        lo, hi = SECONDS[m["kind"]]
        m["seconds"] = float(np.round(rng.uniform(lo, hi), 2))
        m["gender"] = GENDER_P[int(rng.choice(3, p=[p for _, p in GENDER_P]))][0]
    return sorted(motions, key=lambda m: m["id"])


def mmm_from_fk(joints, heels) -> np.ndarray:
    """MMM joints ``(T, 21, 3)`` float32 (MMM units, y up) from SMPL-H joints ``(T, 22, 3)``
    and heel vertices ``(T, 2, 3)`` (metres, z up), by TEMOS's correspondence."""
    from contactprep.skeletons import MMM_FROM_SMPL, MMM_JOINTS, SMPL_JOINTS, smpl_to_mmm_mm

    src = np.concatenate([np.asarray(joints, dtype=np.float64),
                          np.asarray(heels, dtype=np.float64)], axis=1)
    names = list(SMPL_JOINTS) + ["left_heel", "right_heel"]
    idx = [names.index(MMM_FROM_SMPL[j]) for j in MMM_JOINTS]
    return smpl_to_mmm_mm(src[:, idx]).astype(np.float32)


def _meta(m, n_texts):
    e = m["entry"]
    ident = e.identifier if e is not None else "kit"
    stem = Path(m["amass_rel"]).name.replace("_poses.npz", "")
    subject = Path(m["amass_rel"]).parent.name
    digits = "".join(ch for ch in stem if ch.isdigit()) or "1"
    motion_id = int(subject) if subject.isdigit() else 1000 + int(m["id"]) % 1000
    return {"nb_annotations": n_texts,
            "source": {"database": {"identifier": ident, "motion_id": motion_id,
                                    "motion_file_id": int(digits[-6:])}},
            "synthetic": True}


def _write_motion(out: Path, m: dict, seed: int, models: dict) -> dict:
    """Generate and write one motion; returns its truth record."""
    from contactprep.body import joints_from_poses
    from contactprep.io import amass, kitml

    rng = np.random.default_rng([int(seed), int(m["id"]), 11])
    model = models[m["gender"]]
    poses, trans, betas, contacts, info = _generate(m["kind"], m["fps"], m["seconds"], rng,
                                                    model, None)
    joints, heels = joints_from_poses(model, poses, trans, betas, heels=True)
    mmm = mmm_from_fk(joints, heels)
    n_texts = int(rng.choice([1, 2, 3], p=[0.45, 0.35, 0.20]))
    texts = _describe(m["kind"], info, m["gender"], rng, n_texts)
    fault = m["fault"]
    meta = _meta(m, len(texts))
    if fault == "no_annotations":
        texts, meta["nb_annotations"] = [], 0
    if fault == "kitml_invalid":
        meta["nb_annotations"] = len(texts) + 1   # disagrees with the annotation list
    if fault == "length_mismatch":
        mmm = mmm[:-LENGTH_OFFSET]
    amass_path = out / "amass" / m["amass_rel"]
    if fault == "nan_poses":
        poses = poses.copy()
        a = len(poses) // 2
        poses[a:a + 5, 3:9] = np.nan
    if fault not in ("amass_missing", "not_in_manifest"):
        amass.write_sequence(amass_path, poses, trans, betas, m["gender"], m["fps"])
        if fault == "truncated_npz":  # a download cut short: the zip directory is gone
            size = amass_path.stat().st_size
            with open(amass_path, "r+b") as fh:
                fh.truncate(size // 2)
    kitml.write_motion(out / "kitml", m["id"], mmm, texts, meta)
    write_npz(out / "truth" / f"{m['id']}.npz",
                {"contacts": contacts, "kind": np.array(m["kind"]), "fps": np.array(m["fps"]),
                 "amass_path": np.array(m["amass_rel"])})
    return {"frames": len(poses), "seconds": len(poses) / m["fps"]}



def _write_json(path: Path, data) -> None:
    with atomic_output(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=1, sort_keys=True)
        fh.write("\n")


def make_universe(out_dir, n_motions: int = 24, seed: int = 0, with_faults: bool = False,
                  progress: bool = True) -> dict:
    """Write a synthetic KIT-ML + AMASS + SMPL-H universe under ``out_dir`` (see module doc).

    ``n_motions`` clean motions (matched by ``contactprep match``), plus one motion per fault
    in FAULTS when ``with_faults``. Same arguments -> the same data: every file synth writes
    itself is byte-identical, the AMASS npz (``io.amass.write_sequence``) equal array by array.
    Returns a summary dict: ``out``, ``n_motions``, ``n_faults``, ``ids``, ``frames`` (AMASS
    frames written), ``seconds``, ``status_counts`` (what match will report), ``elapsed_s``.
    """
    from tqdm import tqdm

    from contactprep.body import GENDERS
    from contactprep.manifest import load_manifest

    if n_motions < 0:
        raise ValueError(f"n_motions must be >= 0, got {n_motions}")
    start = time.perf_counter()
    out = Path(out_dir)
    manifest = load_manifest()
    motions = choose_motions(manifest, n_motions, seed, with_faults)
    models = {}
    for g in GENDERS:
        arrays = body_model_arrays(g, seed)
        write_npz(out / "body_models" / "smplh" / g / "model.npz", arrays, compressed=True)
        models[g] = synthetic_model(g, seed, arrays)
    (out / "amass").mkdir(parents=True, exist_ok=True)
    for sub in FPS:
        (out / "amass" / sub).mkdir(exist_ok=True)
    frames, seconds = 0, 0.0
    show = progress and sys.stderr.isatty()
    for m in tqdm(motions, desc="synth", unit="motion", disable=not show):
        rec = _write_motion(out, m, seed, models)
        if m["fault"] not in ("amass_missing", "not_in_manifest"):
            frames += rec["frames"]
            seconds += rec["seconds"]
    status = {m["id"]: FAULT_STATUS[m["fault"]] if m["fault"] else "matched" for m in motions}
    expected = {
        "status": status,
        "kinds": {m["id"]: m["kind"] for m in motions},
        "splits": {m["id"]: m["split"] for m in motions},
        "subdatasets": {m["id"]: (None if m["fault"] in ("amass_missing", "not_in_manifest")
                                  else m["subdataset"]) for m in motions},
        "fps": {m["id"]: m["fps"] for m in motions},
        "genders": {m["id"]: m["gender"] for m in motions},
        "faults": {m["id"]: m["fault"] for m in motions if m["fault"]},
        "length_offsets": {m["id"]: LENGTH_OFFSET for m in motions
                           if m["fault"] == "length_mismatch"},
        # Ids `match` reports as matched but labelling must fail: none with match's default
        # value check (NaN poses are caught there as amass_invalid); with `match
        # --header-only` the NaN-pose id is matched and the labeller must report the error.
        "label_errors": [],
        "label_errors_header_only": sorted(m["id"] for m in motions if m["fault"] == "nan_poses"),
        "seed": int(seed), "n_motions": int(n_motions), "with_faults": bool(with_faults),
    }
    _write_json(out / "truth" / "expected.json", expected)
    counts: dict = {}
    for s in status.values():
        counts[s] = counts.get(s, 0) + 1
    return {"out": str(out), "n_motions": int(n_motions),
            "n_faults": sum(1 for m in motions if m["fault"]),
            "ids": [m["id"] for m in motions], "frames": frames, "seconds": seconds,
            "status_counts": counts, "elapsed_s": time.perf_counter() - start}
