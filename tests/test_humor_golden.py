"""preset="humor" against HuMoR's own outputs (golden vectors) and a plain sklearn re-statement.

The golden vectors (116 sequences, 78,818 frames) are the outputs of HuMoR's unchanged
``determine_floor_height_and_contacts`` (davrempe/humor fc6ef84, MIT). They live in the
repository under ``tests/data/humor_golden/`` (with their attribution); the test reads
nothing outside the repository.
"""
import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.cluster import DBSCAN

from contactprep.contacts import detect_contacts

REPO = Path(__file__).resolve().parents[1]


GOLDEN = REPO / "tests" / "data" / "humor_golden"


@pytest.fixture(scope="module")
def golden():
    d = GOLDEN
    meta = json.loads((d / "humor_golden.json").read_text())
    with np.load(d / "humor_golden.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return meta, arrays


def test_every_case_every_frame(golden):
    meta, arrays = golden
    assert len(meta) == 116
    frames = 0
    for e in meta:
        joints = arrays[e["name"] + "_joints"]
        expected = arrays[e["name"] + "_contacts"].astype(bool)
        assert str(joints.dtype) == e["dtype"] and joints.shape == (e["frames"], 22, 3)
        fps = np.array(e["fps"]) if e["label"] == "fps_as_0d_array" else e["fps"]
        r = detect_contacts(joints, fps)
        frames += joints.shape[0]

        wrong = np.flatnonzero((r.contacts != expected).any(axis=1))
        assert wrong.size == 0, f"{e['name']} {e['label']}: {wrong.size} frames differ, first {wrong[:5]}"
        assert r.discard == e["discard"], e["label"]
        # HuMoR's return value, bit for bit (float32 arithmetic for float32 input)
        assert r.humor_returned_floor == e["humor_returned_floor"], e["label"]
        # HuMoR never returns the median itself: the json's floor_height is its return value
        # + 0.01 in float64, so it carries the rounding of (median - 0.01) in the input dtype.
        # Ours is the median (checked above: median - 0.01 == HuMoR's return, bit for bit), so
        # it may differ from that reconstruction by the ulps of the two values.
        if e["humor_returned_floor"] == 0.0 and r.n_static == 0:
            assert r.floor_height == e["floor_height"] == 0.0
        else:
            assert e["floor_height"] == e["humor_returned_floor"] + 0.01
            t = np.dtype(e["dtype"]).type
            assert float(t(r.floor_height)) == r.floor_height
            tol = (abs(np.spacing(t(e["floor_height"])))
                   + abs(np.spacing(t(e["humor_returned_floor"]))))
            assert abs(r.floor_height - e["floor_height"]) <= tol, e["label"]
        assert r.contacts.shape == (e["frames"], 4) and r.contacts.dtype == bool
        assert r.foot_heights.dtype == np.float32
    assert frames == 78_818


def test_float32_promotion_would_fail(golden):
    # the 'dtype' family sits exactly at float32(0.005)/float32(0.04)/float32(0.08):
    # comparing in float64 flips flags there, so these cases prove the float32 arithmetic
    meta, arrays = golden
    fam = [e for e in meta if e["family"] == "dtype"]
    assert fam
    for e in fam:
        joints = arrays[e["name"] + "_joints"]
        expected = arrays[e["name"] + "_contacts"].astype(bool)
        promoted = detect_contacts(joints.astype(np.float64), e["fps"])
        assert (promoted.contacts != expected).any(), e["label"]


# ------------------------------------------------------------------------------------------
# HuMoR's rule (contactprep.contacts' module docstring) restated with sklearn's DBSCAN and
# np.median, loop for loop, as a second oracle


def reference_humor(joints, fps):
    def speed(p):
        v = np.linalg.norm(p[1:] - p[:-1], axis=1)
        return np.append(v, v[-1])

    lt, rt, root = joints[:, 10], joints[:, 11], joints[:, 0, 2]
    lv, rv = speed(lt), speed(rt)
    idx = np.arange(joints.shape[0])
    hs = np.append(lt[lv < 0.005, 2], rt[rv < 0.005, 2])
    inds = np.append(idx[lv < 0.005], idx[rv < 0.005])
    discard = False
    if hs.shape[0] > 0:
        labels = DBSCAN(eps=0.005, min_samples=3).fit(hs.reshape(-1, 1)).labels_
        meds, rmeds, sizes = [], [], []
        best = best_root = float("inf")
        for lab in np.unique(labels):
            m = np.median(hs[labels == lab])
            rm = np.median(root[np.unique(inds[labels == lab])])
            meds.append(m), rmeds.append(rm), sizes.append(int((labels == lab).sum()))
            if m < best:
                best, best_root = m, rm
        floor = best
        for rm, m, s in zip(rmeds, meds, sizes):
            if rm > best_root + 0.04 and m > best + 0.04 and s > int(0.25 * fps):
                discard = True
                break
    else:
        floor = 0.0
    out = []
    for j, thr in ((7, 0.08), (8, 0.08), (10, 0.04), (11, 0.04)):
        out.append((speed(joints[:, j]) < 0.005) & (joints[:, j, 2] - floor < thr))
    return floor, np.stack(out, axis=1), discard


def test_against_sklearn_restatement_on_perturbed_sequences(golden):
    meta, arrays = golden
    rng = np.random.default_rng(2021)
    pool = [e for e in meta if e["frames"] >= 100]
    for k in range(40):
        e = pool[rng.integers(len(pool))]
        j = arrays[e["name"] + "_joints"].astype(np.float64)
        start = int(rng.integers(0, j.shape[0] // 2))
        j = j[start:start + int(rng.integers(2, 800))]
        j = j + rng.normal(0, rng.choice([0.0, 2e-4, 1e-3]), j.shape)
        j[..., 2] += rng.uniform(-0.5, 0.5)
        if k % 3:
            j = j.astype(np.float32)
        fps = float(rng.choice([24.0, 30.0, 59.94, 100.0, 120.0]))
        floor, contacts, discard = reference_humor(j, fps)
        r = detect_contacts(j, fps)
        np.testing.assert_array_equal(r.contacts, contacts, err_msg=f"seq {k}")
        assert r.discard == discard
        assert r.floor_height == float(floor)
