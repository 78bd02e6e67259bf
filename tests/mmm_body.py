"""A standing MMM body for tests: millimetres, y up, facing +z (right side at +x)."""
import numpy as np

from contactprep.skeletons import MMM_JOINTS

BODY = {
    "root": (0, 950, 0), "BP": (0, 1050, 0), "BT": (0, 1250, 0), "BLN": (0, 1450, 0),
    "BUN": (0, 1600, 10), "LS": (-180, 1400, 0), "LE": (-200, 1150, 0), "LW": (-210, 900, 30),
    "RS": (180, 1400, 0), "RE": (200, 1150, 0), "RW": (210, 900, 30), "LH": (-100, 900, 0),
    "LK": (-100, 500, 20), "LA": (-100, 80, 0), "LMrot": (-100, 40, -40), "LF": (-100, 30, 120),
    "RH": (100, 900, 0), "RK": (100, 500, 20), "RA": (100, 80, 0), "RMrot": (100, 40, -40),
    "RF": (100, 30, 120),
}
STANDING = np.array([BODY[n] for n in MMM_JOINTS], dtype=np.float64)  # (21, 3)
