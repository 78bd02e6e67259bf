"""The faults real downloads have, one extra motion each (``--with-faults``).

- ``amass_missing``: the AMASS file missing (the really missing ``125/TPose 1_poses.npz``);
- ``length_mismatch``: the MMM file ``LENGTH_OFFSET`` = 3 frames short (``length_mismatch``
  at match's default tolerance, ``matched_resampled`` from tolerance 3);
- ``truncated_npz``: an npz truncated to half its size (a download cut short);
- ``nan_poses``: NaN poses in 5 frames (``match`` reports ``amass_invalid`` with its default
  value check; with ``--header-only`` it is matched and labelling must fail);
- ``no_annotations``: an empty annotation list;
- ``not_in_manifest``: an id (``NOT_IN_MANIFEST_ID``) absent from the manifest;
- ``kitml_invalid``: a meta whose ``nb_annotations`` disagrees with the annotation list.

Each fault is a small edit of the motion's files (:class:`MotionFiles`) before they are
written (``FAULT_EDITS``); ``FAULT_STATUS`` is what ``contactprep match`` (default options)
reports for it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NOT_IN_MANIFEST_ID = "99999"
LENGTH_OFFSET = 3  # frames the MMM file of the length_mismatch fault is short by
_MISSING_ID = "01583"  # the manifest's "125/TPose 1_poses.npz", really missing from AMASS


@dataclass
class MotionFiles:
    """What one motion writes: its AMASS sequence and its KIT-ML files."""

    poses: np.ndarray          # (T, 156) AMASS SMPL+H axis-angle
    trans: np.ndarray          # (T, 3)
    betas: np.ndarray          # (16,)
    mmm: np.ndarray            # (T, 21, 3) MMM joints, MMM units
    texts: list                # the annotations
    meta: dict                 # the KIT-ML meta
    write_amass: bool = True   # False: no AMASS file at all
    truncate_amass: bool = False  # cut the written AMASS file to half its size


def _no_amass_file(files: MotionFiles) -> None:
    files.write_amass = False


def _length_mismatch(files: MotionFiles) -> None:
    files.mmm = files.mmm[:-LENGTH_OFFSET]


def _truncated_npz(files: MotionFiles) -> None:
    files.truncate_amass = True   # the zip directory at the end of the file is gone


def _nan_poses(files: MotionFiles) -> None:
    files.poses = files.poses.copy()
    a = len(files.poses) // 2
    files.poses[a:a + 5, 3:9] = np.nan


def _no_annotations(files: MotionFiles) -> None:
    files.texts, files.meta["nb_annotations"] = [], 0


def _kitml_invalid(files: MotionFiles) -> None:
    files.meta["nb_annotations"] = len(files.texts) + 1   # disagrees with the annotation list


# The order matters: the universe draws one id per fault in this order.
FAULT_EDITS = {
    "amass_missing": _no_amass_file,
    "length_mismatch": _length_mismatch,
    "truncated_npz": _truncated_npz,
    "nan_poses": _nan_poses,
    "no_annotations": _no_annotations,
    "not_in_manifest": _no_amass_file,
    "kitml_invalid": _kitml_invalid,
}
FAULTS = tuple(FAULT_EDITS)
# What `contactprep match` (default options) reports for each fault.
FAULT_STATUS = {"amass_missing": "amass_missing", "length_mismatch": "length_mismatch",
                "truncated_npz": "amass_invalid", "nan_poses": "amass_invalid",
                "no_annotations": "no_annotations", "not_in_manifest": "not_in_manifest",
                "kitml_invalid": "kitml_invalid"}


def fault_source(fault: str, entry, manifest):
    """``(id, manifest entry or None, split, AMASS path)`` of the motion carrying ``fault``,
    given the unused KIT manifest ``entry`` drawn for it."""
    if fault == "amass_missing":  # a really missing one, e.g. "125/TPose 1_poses.npz"
        missing = sorted(e.kitml_id for e in manifest.values() if e.known_missing)
        entry = manifest[_MISSING_ID] if _MISSING_ID in manifest else manifest[missing[0]]
    if fault == "not_in_manifest":
        return NOT_IN_MANIFEST_ID, None, "-", f"KIT/{entry.amass_path}"
    return entry.kitml_id, entry, entry.split, entry.candidates()[0]
