"""The synthetic SMPL-H body model, in AMASS's extended SMPL+H ``model.npz`` key layout.

6890 vertices, 13776 faces, 52 joints with the real SMPL-H parent table, 16 shape directions,
459 pose blend-shape directions. The rest skeleton is a hand-made, human-proportioned one in
SMPL's rest frame (y up, facing +z, the body's left at +x, soles at y = -1.165, T-pose arms),
about 1.73 m (male), 1.64 m (female) and 1.70 m (neutral) tall, genders also differing in
shoulder and hip width.

The mesh is tubes around the bones plus six marker vertices around every joint;
``J_regressor`` averages each joint's markers, so the regressed joints are exactly the
designed ones for any shape. Shape directions are smooth displacement fields (size, leg and
torso length, girth, depth, arm length, shoulder and hip width, neck, foot length, then random
mixtures of those) that keep the soles at their height. Pose blend shapes bulge the vertices
near the knees, elbows and ankles a few millimetres. Vertices 3387/6787 (smplx's heel joints)
sit 3 cm behind the ankles at sole height, skinned to the ankle (0.8) and toe joint (0.2);
smplx's other vertex joints (toes, nose, eyes, ears, finger tips) are where their names say.
With AMASS's root rotation (+90 degrees about x, y up -> z up) and ``trans`` chosen as AMASS
does, the soles are at z = 0; the model loads with smplx as real AMASS models do
(:func:`contactprep.body.smplx_layer`).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from contactprep.body import BodyModel, normalise_gender
from contactprep.io.amass import write_npz
from contactprep.skeletons import N_SMPL_BODY, N_SMPLH_JOINTS, SMPLH_HEEL_VERTICES, SMPLH_PARENTS

N_VERTS = 6890
N_FACES = 13776
SOLE_Y = -1.165  # rest-frame height of the soles (SMPL's rest frame: y up, +z forward, +x left)
HEEL_BACK = 0.03  # heel vertex this far behind the ankle, at sole height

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
_FINGER_TIP_JOINT = {"index": 24, "middle": 27, "pinky": 30, "ring": 33, "thumb": 36}  # left
# Proportions per gender: overall scale about the soles (height about 1.73 / 1.64 / 1.70 m),
# shoulder width and hip width factors.
_GENDER_SHAPE = {"male": (1.040, 1.06, 0.97), "female": (0.985, 0.93, 1.07),
                 "neutral": (1.020, 1.00, 1.00)}
# smplx's other vertex joints of SMPL-H (toes, face, finger tips): placed where they belong.
_SPECIAL_VERTICES = {
    "LBigToe": 3216, "LSmallToe": 3226, "RBigToe": 6617, "RSmallToe": 6624,
    "nose": 332, "reye": 6260, "leye": 2800, "rear": 4071, "lear": 583,
    "lthumb": 2746, "lindex": 2319, "lmiddle": 2445, "lring": 2556, "lpinky": 2673,
    "rthumb": 6191, "rindex": 5782, "rmiddle": 5905, "rring": 6016, "rpinky": 6133,
}
# Tube radii (at the joint, at the child) of the bones leaving each body joint, metres.
_BONE_RADII = {1: (0.08, 0.055), 2: (0.08, 0.055), 4: (0.05, 0.038), 5: (0.05, 0.038),
               0: (0.09, 0.09), 3: (0.12, 0.12), 6: (0.13, 0.13), 9: (0.07, 0.05),
               12: (0.05, 0.05), 13: (0.05, 0.05), 14: (0.05, 0.05), 16: (0.045, 0.04),
               17: (0.045, 0.04), 18: (0.038, 0.032), 19: (0.038, 0.032),
               7: (0.035, 0.03), 8: (0.035, 0.03)}
_MARKER_FACES = 8  # faces of each joint's marker octahedron
_MODEL_CACHE_SIZE = 6  # in-memory models kept by synthetic_model, ~45 MB each
_MODEL_CACHE: dict = {}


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


# ---------------------------------------------------------------------------------------------
# The mesh, built as lists: generic vertices (markers, tubes, spares), (vertex, joint, weight)
# skinning triples and faces; special vertices get their SMPL-H indices at the end.
# ---------------------------------------------------------------------------------------------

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
        if p in (7, 8):  # the foot: from the heel to past the toe joint, resting on the sole
            continue
        if p in (20, 21):  # palm to each finger base
            r0 = r1 = 0.012
        elif p >= N_SMPL_BODY:
            r0 = r1 = 0.008
        else:
            r0, r1 = _BONE_RADII.get(p, (0.04, 0.04))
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


def _joint_markers(joints, verts, wts, faces) -> list:
    """Six vertices around every joint (an octahedron); returns each joint's marker indices.

    The regressor averages them, so the regressed joint is exactly the intended one, for any
    (affine) shape.
    """
    markers = []
    for j in range(N_SMPLH_JOINTS):
        r = 0.004 if j >= N_SMPL_BODY else 0.01
        base = len(verts)
        for k in range(3):
            for sgn in (1.0, -1.0):
                e = np.zeros(3)
                e[k] = sgn * r
                verts.append(joints[j] + e)
                wts.append((len(verts) - 1, max(int(SMPLH_PARENTS[j]), 0), 1.0))
        markers.append(list(range(base, base + 6)))
        o = [base + i for i in range(6)]  # +x -x +y -y +z -z
        for a in (0, 1):
            for b in (2, 3):
                for c in (4, 5):
                    faces.append((o[a], o[b], o[c]))
    return markers


def _ring_counts(tubes, budget):
    """Rings per tube and vertices per ring, using up to ``budget`` vertices.

    Rings are proportional to length; then the leftover vertices go to the longest tubes.
    """
    n_around = [12 if t[2] > 0.02 else 6 for t in tubes]
    lengths = np.array([np.linalg.norm(t[1] - t[0]) for t in tubes])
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
    return rings, n_around


def _tube(p0, p1, r0, r1, wj, bj, nr, na, verts, wts, faces) -> None:
    """One tube of ``nr`` rings of ``na`` vertices, skinned to ``wj`` blending into ``bj``."""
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


def _finger_tip(joints, j):
    """Position past the last joint of a finger chain."""
    d = joints[j] - joints[SMPLH_PARENTS[j]]
    return joints[j] + 0.8 * d


def _special_vertices(joints):
    """Positions and skinning ``{joint: weight}`` of the named vertices (toes, face, finger
    tips), by name."""
    pos, wts = {}, {}
    for side, toe in (("L", 10), ("R", 11)):
        sx = 1.0 if side == "L" else -1.0
        tip = joints[toe] + [0.0, 0.0, 0.075]
        pos[f"{side}BigToe"] = [tip[0] - sx * 0.02, SOLE_Y + 0.01, tip[2]]
        pos[f"{side}SmallToe"] = [tip[0] + sx * 0.035, SOLE_Y + 0.01, tip[2] - 0.03]
        wts[f"{side}BigToe"] = wts[f"{side}SmallToe"] = {toe: 1.0}
    head = joints[15]
    pos.update(nose=head + [0, 0.03, 0.11], leye=head + [0.035, 0.06, 0.085],
               reye=head + [-0.035, 0.06, 0.085], lear=head + [0.085, 0.04, -0.01],
               rear=head + [-0.085, 0.04, -0.01])
    for name in ("nose", "leye", "reye", "lear", "rear"):
        wts[name] = {15: 1.0}
    for name, j in _FINGER_TIP_JOINT.items():
        pos[f"l{name}"] = _finger_tip(joints, j)
        pos[f"r{name}"] = _finger_tip(joints, j + 15)
        wts[f"l{name}"] = {j: 1.0}
        wts[f"r{name}"] = {j + 15: 1.0}
    return pos, wts


def _place_vertices(joints, generic_index, verts, wts):
    """``v_template (6890, 3)`` and skinning ``weights (6890, 52)``: generic vertices at
    ``generic_index``, the special ones (heels, toes, face, finger tips) at their indices."""
    v_template = np.zeros((N_VERTS, 3))
    weights = np.zeros((N_VERTS, N_SMPLH_JOINTS))
    v_template[generic_index] = np.array(verts)
    for vi, j, w in wts:
        weights[generic_index[vi], j] += w
    special_pos, special_w = _special_vertices(joints)
    for name, idx in _SPECIAL_VERTICES.items():
        v_template[idx] = special_pos[name]
        for j, w in special_w[name].items():
            weights[idx, j] = w
    for idx, ankle, toe in ((SMPLH_HEEL_VERTICES[0], 7, 10), (SMPLH_HEEL_VERTICES[1], 8, 11)):
        v_template[idx] = [joints[ankle, 0], SOLE_Y, joints[ankle, 2] - HEEL_BACK]
        # Mostly the ankle, some of the toe joint (whose rotation synth keeps at zero).
        weights[idx, ankle] = 0.8
        weights[idx, toe] = 0.2
    return v_template, weights


def _face_array(faces, generic_index, n_markers) -> np.ndarray:
    """Faces ``(13776, 3)`` int32 in vertex indices: cut to the count, or made up to it with
    the second diagonal of some tube quads."""
    faces = generic_index[np.array(faces)]
    if len(faces) >= N_FACES:
        faces = faces[:N_FACES]
    else:
        extra = faces[n_markers * _MARKER_FACES::2][: N_FACES - len(faces)][:, [0, 2, 1]]
        faces = np.concatenate([faces, extra])
    return faces.astype(np.int32)


def body_model_arrays(gender: str = "neutral", seed: int = 0) -> dict:
    """All arrays of a synthetic SMPL-H model in the AMASS ``model.npz`` key layout.

    Returns v_template (6890, 3), f (13776, 3) int32, J_regressor (52, 6890), kintree_table
    (2, 52), weights (6890, 52), posedirs (6890, 3, 459), shapedirs (6890, 3, 16), J (52, 3).
    """
    rng = np.random.default_rng([seed, sum(map(ord, normalise_gender(gender)))])
    joints = rest_skeleton(gender)
    specials = sorted(_SPECIAL_VERTICES.values()) + list(SMPLH_HEEL_VERTICES)
    n_generic = N_VERTS - len(specials)
    verts, wts, faces = [], [], []
    markers = _joint_markers(joints, verts, wts, faces)
    tubes = _bones(joints)
    rings, n_around = _ring_counts(tubes, n_generic - len(verts))
    for tube, nr, na in zip(tubes, rings, n_around):
        _tube(*tube, nr, na, verts, wts, faces)
    while len(verts) < n_generic:  # a few spare vertices inside the chest
        verts.append(joints[9] + rng.normal(scale=0.02, size=3))
        wts.append((len(verts) - 1, 9, 1.0))

    generic_index = np.setdiff1d(np.arange(N_VERTS), specials)   # generic i -> vertex index
    v_template, weights = _place_vertices(joints, generic_index, verts, wts)
    jreg = np.zeros((N_SMPLH_JOINTS, N_VERTS))
    for j, rows in enumerate(markers):
        jreg[j, generic_index[rows]] = 1.0 / len(rows)
    shapedirs = _shape_directions(v_template, joints, rng)
    posedirs = _pose_directions(v_template, joints, rng)
    kintree = np.stack([SMPLH_PARENTS, np.arange(N_SMPLH_JOINTS)]).astype(np.int64)
    return {
        "v_template": v_template, "f": _face_array(faces, generic_index, len(markers)),
        "J_regressor": jreg, "kintree_table": kintree,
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


def synthetic_model(gender: str = "neutral", seed: int = 0, arrays=None) -> BodyModel:
    """The synthetic SMPL-H model as an in-memory :class:`~contactprep.body.BodyModel`.

    The same arrays ``make_body_model(path, gender, seed)`` writes (``arrays``: those of
    ``body_model_arrays(gender, seed)`` if already at hand). The last few are cached.
    """
    key = (normalise_gender(gender), int(seed))
    if key not in _MODEL_CACHE:
        if len(_MODEL_CACHE) >= _MODEL_CACHE_SIZE:
            _MODEL_CACHE.pop(next(iter(_MODEL_CACHE)))
        a = body_model_arrays(*key) if arrays is None else arrays
        parents = a["kintree_table"][0].astype(np.int64)
        parents[0] = -1
        _MODEL_CACHE[key] = BodyModel(a["v_template"], a["shapedirs"], a["posedirs"],
                                      a["J_regressor"], a["weights"], parents,
                                      a["f"].astype(np.int64), path="<synthetic>")
    return _MODEL_CACHE[key]
