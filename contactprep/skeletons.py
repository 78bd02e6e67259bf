"""Joint tables of the two skeletons the toolkit moves between.

SMPL(-H) joints live in AMASS world coordinates (metres, z up); MMM joints in KIT-ML's
preprocessed files (millimetres, y up). Imports nothing of ours.
"""
import numpy as np

SMPL_JOINTS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)
N_SMPL_BODY = 22  # body joints of SMPL-H used here; SMPL-H has 52 with the hands

# The real SMPL-H kinematic tree: parent of each of the 52 joints (-1 for the root).
SMPLH_PARENTS = np.array(
    [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
     20, 22, 23, 20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35,
     21, 37, 38, 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50],
    dtype=np.int64,
)
N_SMPLH_JOINTS = 52
N_SMPLH_VERTICES = 6890
SMPLH_HEEL_VERTICES = (3387, 6787)  # left, right: smplx's vertex-based heel joints

MMM_JOINTS = (
    "root", "BP", "BT", "BLN", "BUN", "LS", "LE", "LW", "RS", "RE", "RW",
    "LH", "LK", "LA", "LMrot", "LF", "RH", "RK", "RA", "RMrot", "RF",
)
N_MMM = 21

# Bones drawn in figures and animations (joint index pairs): spine and head, arms, and
# legs with the foot triangle (ankle-heel-toe).
MMM_BONES = (
    (0, 1), (1, 2), (2, 3), (3, 4),
    (3, 5), (5, 6), (6, 7), (3, 8), (8, 9), (9, 10),
    (0, 11), (11, 12), (12, 13), (13, 14), (14, 15), (13, 15),
    (0, 16), (16, 17), (17, 18), (18, 19), (19, 20), (18, 20),
)

# The four contact channels, in TEMOS's order, everywhere in the toolkit.
FOOT_JOINTS = ("LMrot", "RMrot", "LF", "RF")
FOOT_MMM_INDICES = (14, 19, 15, 20)
# SMPL joints HuMoR labels for those channels: ankle -> heel, toe base -> toe.
FOOT_SMPL_INDICES = (7, 8, 10, 11)
FOOT_LABELS = ("left heel", "right heel", "left toe", "right toe")
# HumanML3D records keep those SMPL joints themselves (no MMM body): ankles, not heels.
SMPL_FOOT_LABELS = ("left ankle", "right ankle", "left toe", "right toe")

# TEMOS's SMPL-H -> MMM correspondence; "left_heel"/"right_heel" are the heel vertices.
MMM_FROM_SMPL = {
    "root": "pelvis", "BP": "spine1", "BT": "spine3", "BLN": "neck", "BUN": "head",
    "LS": "left_shoulder", "LE": "left_elbow", "LW": "left_wrist",
    "RS": "right_shoulder", "RE": "right_elbow", "RW": "right_wrist",
    "LH": "left_hip", "LK": "left_knee", "LA": "left_ankle", "LMrot": "left_heel",
    "LF": "left_foot", "RH": "right_hip", "RK": "right_knee", "RA": "right_ankle",
    "RMrot": "right_heel", "RF": "right_foot",
}

# SMPL metres -> MMM units (TEMOS's factor); MMM units are treated as millimetres.
MMM_UNITS_PER_METRE = 480.0 / 0.75
# Metres = MMM units / MM_PER_METRE: TEMOS's evaluation reads MMM units as millimetres.
MM_PER_METRE = 1000.0
# The rate TEMOS models motions at: KIT-ML's 100 Hz, every 8th frame.
MODEL_FPS = 12.5


def smpl_to_mmm_mm(joints_zup_m):
    """Axis and unit change only: (..., 3) metres z up -> (..., 3) MMM units y up.

    A right-handed rotation of -90 degrees about x, (x, y, z) -> (x, z, -y), then the scale.
    """
    j = np.asarray(joints_zup_m)
    out = np.stack([j[..., 0], j[..., 2], -j[..., 1]], axis=-1)
    return out * MMM_UNITS_PER_METRE


def mmm_mm_to_smpl(joints_yup_mm):
    """Inverse of smpl_to_mmm_mm: (..., 3) MMM units y up -> metres z up."""
    j = np.asarray(joints_yup_mm) / MMM_UNITS_PER_METRE
    return np.stack([j[..., 0], -j[..., 2], j[..., 1]], axis=-1)
