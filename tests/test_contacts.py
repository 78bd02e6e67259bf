"""contactprep.contacts: API, input checks, channel order, heel source, both presets on
synthetic gaits with known contacts (F1), and frame-rate dependence of each preset.

Two motion sources with ground truth, both continuous in time so that the same motion can
be sampled at 30, 60, 100 and 120 fps: contactprep.synth's body-model motions, and
``synthetic_gait``, which builds a walk / run / stroll of the foot joints alone:
each ankle and toe joint rests on its footprint during its stance window (ground truth)
and swings to the next footprint along a cubic that leaves and lands with a realistic
speed. benchmarks/contacts_framerate.py reuses it for the BENCHMARKS.md numbers.
"""
import numpy as np
import pytest

from contactprep import body, synth
from contactprep.contacts import (CONTACT_JOINTS, HUMOR, METRIC, METRIC_VERTEX_HEEL_HEIGHT,
                                  PRESETS, ContactConfig, Contacts, _central_speed, _hysteresis, _run_filter,
                                  agreement_across_rates, detect_contacts)
from contactprep.skeletons import FOOT_JOINTS

# period s, stride m, swing lift (ankle, toe) m, stance windows (phase of the cycle) of the
# ankle and the toe, and (lift-off, touch-down) speeds in m/s of (ankle, toe)
GAITS = {
    "walk": dict(period=1.10, stride=1.40, lift=(0.10, 0.07), heel=(0.00, 0.42),
                 toe=(0.08, 0.62), vel=((0.3, 0.6), (0.3, 0.3))),
    "run": dict(period=0.72, stride=2.60, lift=(0.22, 0.15), heel=(0.00, 0.20),
                toe=(0.03, 0.36), vel=((0.8, 1.5), (0.8, 0.8))),
    "stroll": dict(period=1.70, stride=0.75, lift=(0.06, 0.05), heel=(0.00, 0.50),
                   toe=(0.10, 0.70), vel=((0.2, 0.4), (0.2, 0.2))),
}
ANKLE_H, TOE_H, FOOT_LEN, HIP_W = 0.08, 0.03, 0.14, 0.09  # SMPL-like rest heights (m)
RATES = (30, 60, 100, 120)


def _hermite(tau, d, v0, v1):
    """Cubic from 0 to d over tau in [0, 1] with end slopes v0, v1 (d per unit tau)."""
    return ((tau ** 3 - 2 * tau ** 2 + tau) * v0 + (-2 * tau ** 3 + 3 * tau ** 2) * d
            + (tau ** 3 - tau ** 2) * v1)


def _point(t, on, off, prints, y, rest_h, lift, vel):
    """(T, 3) positions and (T,) contact of a point resting on prints[k] in [on[k], off[k]]."""
    pos = np.empty((t.shape[0], 3))
    pos[:, 1], pos[:, 2] = y, rest_h
    contact = np.zeros(t.shape[0], bool)
    for k in range(len(on)):  # a few dozen steps, vectorised over frames
        st = (t >= on[k]) & (t <= off[k])
        pos[st, 0] = prints[k]
        contact |= st
        if k + 1 < len(on):
            sw = (t > off[k]) & (t < on[k + 1])
            dur = on[k + 1] - off[k]
            tau = (t[sw] - off[k]) / dur
            pos[sw, 0] = prints[k] + _hermite(tau, prints[k + 1] - prints[k],
                                              vel[0] * dur, vel[1] * dur)
            pos[sw, 2] = rest_h + lift * np.sin(np.pi * tau) ** 2
    return pos, contact


def synthetic_gait(kind, fps, seconds=8.0, noise=3e-4, floor=0.0, seed=0):
    """The same continuous motion sampled at ``fps``.

    Returns joints (T, 22, 3) float32 (z up, metres; only pelvis, ankles and toes move
    meaningfully) and ground-truth contacts (T, 4) bool in FOOT_JOINTS order.
    """
    g = GAITS[kind]
    rng = np.random.default_rng(seed)
    n = int(round(seconds * fps))
    t = np.arange(n) / fps
    period = g["period"]
    joints = np.zeros((n, 22, 3))
    truth = np.zeros((n, 4), bool)
    steps = np.arange(-2, int(seconds / period) + 3)
    for side, (phase, y) in enumerate(((0.0, HIP_W), (0.5, -HIP_W))):
        starts = (steps + phase) * period
        prints = (steps + phase) * g["stride"]
        for col, (joint, win, rest, lift, dx, vel) in enumerate((
                (7 + side, g["heel"], ANKLE_H, g["lift"][0], 0.0, g["vel"][0]),
                (10 + side, g["toe"], TOE_H, g["lift"][1], FOOT_LEN, g["vel"][1]))):
            pos, c = _point(t, starts + win[0] * period, starts + win[1] * period,
                            prints + dx, y, rest, lift, vel)
            joints[:, joint] = pos
            truth[:, side + 2 * col] = c
    pelvis = np.stack([g["stride"] / period * t, np.zeros(n),
                       0.93 + 0.02 * np.cos(4 * np.pi * t / period)], 1)
    others = [j for j in range(22) if j not in (7, 8, 10, 11)]
    joints[:, others] = pelvis[:, None] + np.linspace(0, 0.6, len(others))[None, :, None]
    joints[..., 2] += floor
    joints += rng.normal(0, noise, joints.shape)
    return joints.astype(np.float32), truth


def f1_per_joint(pred, truth):
    """(4,) F1 of (T, 4) bool predictions against (T, 4) bool truth."""
    tp = (pred & truth).sum(0)
    wrong = (pred != truth).sum(0)
    return 2 * tp / np.maximum(2 * tp + wrong, 1)


_SYNTH = {}


def synth_motion(kind, fps, seed, seconds=8.0):
    """contactprep.synth's body-model motion: joints (T, 22, 3) float32, truth (T, 4) bool,
    heel vertices (T, 2, 3). The same seed is the same continuous motion at every rate."""
    key = (kind, fps, seed, seconds)
    if key not in _SYNTH:
        model = synth.synthetic_model()
        poses, trans, betas, truth = synth.make_sequence(kind, fps, seconds,
                                                         np.random.default_rng(seed), model)
        joints, heels = body.joints_and_heels(model, poses, trans, betas)
        _SYNTH[key] = (joints, truth.astype(bool), heels)
    return _SYNTH[key]


def framerate_agreement(kind, rates=RATES, seconds=8.0, seed=0, noise=3e-4, source="gait",
                        **kw):
    """Agreement of the labels of one motion sampled at each rate, on a common time grid.

    The grid is the coarsest rate's frame times; every rate contributes its nearest frame.
    Returns (per-channel agreement, all-4-channels agreement), each the minimum over all
    pairs of rates. ``source``: "gait" (synthetic_gait) or "synth" (contactprep.synth).
    """
    labels = {}
    for r in rates:
        if source == "synth":
            joints = synth_motion(kind, r, seed, seconds)[0]
        else:
            joints, _ = synthetic_gait(kind, r, seconds=seconds, seed=seed, noise=noise)
        labels[r] = detect_contacts(joints, r, **kw).contacts
    return agreement_across_rates(labels, seconds)


# ----------------------------------------------------------------------------------- API


def test_contacts_fields_and_config():
    joints, _ = synthetic_gait("walk", 100, seconds=3)
    for preset in PRESETS:
        c = detect_contacts(joints, 100.0, preset=preset)
        assert isinstance(c, Contacts)
        assert c.contacts.shape == (300, 4) and c.contacts.dtype == bool
        assert c.foot_heights.shape == (300, 4) and c.foot_heights.dtype == np.float32
        assert isinstance(c.floor_height, float) and isinstance(c.discard, bool)
        assert c.columns == FOOT_JOINTS == ("LMrot", "RMrot", "LF", "RF")
        assert c.config == ContactConfig.named(preset, "ankle") == PRESETS[preset]
        assert c.config.preset == preset and c.config.heel == "ankle"
        for key in ("floor_speed_thresh", "contact_speed_thresh", "heel_height_thresh",
                    "toe_height_thresh", "terrain_height_thresh", "root_height_thresh",
                    "cluster_size_thresh", "dbscan_eps", "dbscan_min_samples", "speed_unit"):
            assert key in c.config.as_dict()
        # heights are the joints' z minus the floor, in the input's dtype
        expect = joints[:, [7, 8, 10, 11], 2] - np.float32(c.floor_height)
        np.testing.assert_array_equal(c.foot_heights, expect)
        assert c.humor_returned_floor == float(np.float32(c.floor_height) - np.float32(0.01))
    assert ContactConfig.named("humor").speed_unit == "m/frame"
    assert ContactConfig.named("metric").speed_unit == "m/s"


def test_overrides_change_the_result_and_are_recorded():
    joints, _ = synthetic_gait("walk", 100, seconds=3)
    base = detect_contacts(joints, 100)
    tight = detect_contacts(joints, 100, toe_height_thresh=-1.0)
    assert tight.config.toe_height_thresh == -1.0
    assert not tight.contacts[:, 2:].any() and base.contacts[:, 2:].any()
    np.testing.assert_array_equal(tight.contacts[:, :2], base.contacts[:, :2])
    with pytest.raises(ValueError, match="unknown threshold"):
        detect_contacts(joints, 100, toe_thresh=0.1)
    with pytest.raises(ValueError, match="unknown threshold"):
        detect_contacts(joints, 100, min_contact_s=0.1)  # metric-only option
    with pytest.raises(ValueError, match="release_speed_thresh"):
        detect_contacts(joints, 100, preset="metric", release_speed_thresh=0.1)
    with pytest.raises(ValueError, match="preset"):
        detect_contacts(joints, 100, preset="fast")


# The stored layout of each preset's settings (shards keep it in their config, key order too).
HUMOR_KEYS = ["preset", "heel", "speed", "speed_unit", "floor_speed_thresh", "floor_height_offset",
              "contact_speed_thresh", "heel_height_thresh", "toe_height_thresh",
              "terrain_height_thresh", "root_height_thresh", "cluster_size_thresh", "dbscan_eps",
              "dbscan_min_samples", "floor_use_noise"]
METRIC_KEYS = HUMOR_KEYS[:7] + ["release_speed_thresh", "rest_speed_thresh"] + HUMOR_KEYS[7:] \
    + ["min_contact_s"]


def test_contact_config_presets_replace_and_stored_form():
    import dataclasses
    import pickle

    assert ContactConfig() == HUMOR and PRESETS == {"humor": HUMOR, "metric": METRIC}
    assert list(HUMOR.as_dict()) == HUMOR_KEYS and list(METRIC.as_dict()) == METRIC_KEYS
    assert HUMOR.as_dict()["floor_speed_thresh"] == 0.005 and METRIC.rest_speed_thresh == 0.1
    assert ContactConfig.named("metric", "vertex") == dataclasses.replace(
        METRIC, heel="vertex", heel_height_thresh=METRIC_VERTEX_HEEL_HEIGHT)
    # replace validates and normalises like ContactConfig.named
    tight = dataclasses.replace(HUMOR, toe_height_thresh=-1, dbscan_min_samples=4.0)
    assert tight == ContactConfig.named(toe_height_thresh=-1.0, dbscan_min_samples=4)
    assert type(tight.toe_height_thresh) is float and type(tight.dbscan_min_samples) is int
    for bad in (dict(min_contact_s=0.1), dict(speed="central"), dict(heel="knee"),
                dict(contact_speed_thresh=-0.1), dict(dbscan_min_samples=2.5),
                dict(floor_speed_thresh=float("nan"))):
        with pytest.raises(ValueError):
            dataclasses.replace(HUMOR, **bad)
    with pytest.raises(ValueError, match="release_speed_thresh"):
        dataclasses.replace(METRIC, release_speed_thresh=0.1)
    with pytest.raises(ValueError, match="needs min_contact_s"):
        dataclasses.replace(METRIC, min_contact_s=None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        HUMOR.heel = "vertex"
    assert pickle.loads(pickle.dumps(METRIC)) == METRIC      # sent to label's workers
    # config= and the by-name shorthand give the same result; not both at once
    joints, _ = synthetic_gait("walk", 100, seconds=3)
    by_config = detect_contacts(joints, 100, METRIC)
    np.testing.assert_array_equal(by_config.contacts,
                                  detect_contacts(joints, 100, preset="metric").contacts)
    with pytest.raises(TypeError, match="not both"):
        detect_contacts(joints, 100, METRIC, preset="metric")


def test_channel_order_follows_foot_joints():
    # one joint at a time stands still on the floor while everything else moves fast
    t = 60
    rng = np.random.default_rng(0)
    for col, joint in enumerate((7, 8, 10, 11)):
        joints = np.cumsum(rng.normal(0, 0.05, (t, 22, 3)), axis=0).astype(np.float32)
        joints[..., 2] = 1.0 + np.abs(joints[..., 2])
        joints[:, joint] = (0.1 * col, 0.0, 0.0)
        c = detect_contacts(joints, 30)
        # a still toe at z = 0 is the floor; with no still toe HuMoR's floor is 0 as well
        assert c.floor_height == 0.0 and c.n_static == (t if joint in (10, 11) else 0)
        expected = np.zeros((t, 4), bool)
        expected[:, col] = True
        np.testing.assert_array_equal(c.contacts, expected)


def test_no_static_toe_gives_floor_zero():
    joints, _ = synthetic_gait("walk", 100, seconds=2)
    joints[:, [10, 11], 0] += np.arange(200, dtype=np.float32)[:, None] * 0.02
    c = detect_contacts(joints, 100)
    assert c.n_static == 0 and c.floor_height == 0.0 and c.humor_returned_floor == 0.0
    assert not c.discard and not c.contacts[:, 2:].any()


def test_heel_vertex_source():
    joints, truth = synthetic_gait("walk", 100, seconds=4)
    # ankles fly around; the heel vertices carry the real heel motion 7 cm lower
    heel_vertices = joints[:, [7, 8]].copy()
    heel_vertices[..., 2] -= 0.07
    moved = joints.copy()
    moved[:, [7, 8]] += np.float32(5.0) * np.sin(np.arange(400, dtype=np.float32))[:, None, None]
    by_vertex = detect_contacts(moved, 100, heel="vertex", heel_vertices=heel_vertices)
    by_ankle = detect_contacts(joints, 100)
    assert by_vertex.config.heel == "vertex"
    np.testing.assert_array_equal(by_vertex.contacts, by_ankle.contacts)
    np.testing.assert_allclose(by_vertex.foot_heights[:, :2], by_ankle.foot_heights[:, :2] - 0.07,
                               atol=1e-6)
    assert not detect_contacts(moved, 100).contacts[:, :2].any()
    with pytest.raises(ValueError, match="heel_vertices"):
        detect_contacts(joints, 100, heel="vertex")
    with pytest.raises(ValueError, match=r"\(400, 2, 3\)"):
        detect_contacts(joints, 100, heel="vertex", heel_vertices=heel_vertices[:10])
    with pytest.raises(ValueError, match="heel='ankle'"):
        detect_contacts(joints, 100, heel_vertices=heel_vertices)
    with pytest.raises(ValueError, match="heel must be"):
        detect_contacts(joints, 100, heel="knee")
    bad = heel_vertices.copy()
    bad[3, 0, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        detect_contacts(joints, 100, heel="vertex", heel_vertices=bad)


def test_input_checks():
    joints, _ = synthetic_gait("walk", 30, seconds=1)
    with pytest.raises(ValueError, match="at least 2 frames"):
        detect_contacts(joints[:1], 30)
    with pytest.raises(ValueError, match="at least 2 frames"):
        detect_contacts(joints[:0], 30)
    for shape in ((30, 21, 3), (30, 22), (30, 22, 2), (22, 3)):
        with pytest.raises(ValueError, match=r"\(T, 22, 3\)"):
            detect_contacts(np.zeros(shape, np.float32), 30)
    for value in (np.nan, np.inf, -np.inf):
        for j in (0, 7, 11):  # the pelvis, an ankle, a foot: read
            bad = joints.copy()
            bad[7, j, 2] = value
            with pytest.raises(ValueError, match="NaN or Inf.*frame 7"):
                detect_contacts(bad, 30)
    # the joints the detector does not read may be anything (body.joints_from_poses(...,
    # only=CONTACT_JOINTS) leaves them NaN)
    unread = joints.copy()
    unread[:, [j for j in range(22) if j not in CONTACT_JOINTS]] = np.nan
    a, b = detect_contacts(joints, 30), detect_contacts(unread, 30)
    assert np.array_equal(a.contacts, b.contacts) and np.array_equal(a.foot_heights, b.foot_heights)
    assert a.floor_height == b.floor_height
    for fps in (0, -30, np.nan, np.inf, "30", None, True, [30.0]):
        with pytest.raises(ValueError, match="fps"):
            detect_contacts(joints, fps)
    with pytest.raises(ValueError, match="real numbers"):
        detect_contacts(joints.astype(np.complex64), 30)
    # huge but finite coordinates overflow a float32 sum: that alone is not an error
    far = joints.copy()
    far[..., 0] = np.float32(3e38)
    detect_contacts(far, 30)
    # 2 frames is enough; integer joints are measured in float64; 0-d array fps works
    assert detect_contacts(joints[:2], np.array(30.0)).contacts.shape == (2, 4)
    assert detect_contacts(np.zeros((5, 22, 3), int), 30).dtype == "float64"


def test_hysteresis_and_min_duration_helpers():
    enter = np.array([0, 1, 0, 0, 0, 1, 0, 0], bool)[:, None]
    leave = np.array([1, 0, 0, 1, 0, 0, 0, 1], bool)[:, None]
    np.testing.assert_array_equal(_hysteresis(enter, leave)[:, 0],
                                  [0, 1, 1, 0, 0, 1, 1, 0])
    mask = np.array([1, 1, 0, 1, 0, 1, 1, 1, 0, 1], bool)[:, None].repeat(2, 1)
    mask[:, 1] = ~mask[:, 1]
    out = _run_filter(mask, 3)
    np.testing.assert_array_equal(out[:, 0], [0, 0, 0, 0, 0, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(out[:, 1], [0, 0, 0, 0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(_run_filter(mask, 1), mask)


def test_metric_options_hysteresis_and_min_contact():
    joints, truth = synthetic_gait("walk", 120, seconds=4, noise=2e-3, seed=3)
    plain = detect_contacts(joints, 120, preset="metric", release_speed_thresh=0.5)
    hyst = detect_contacts(joints, 120, preset="metric")          # default release 0.6 m/s
    assert hyst.config.release_speed_thresh == 0.6
    # hysteresis only ever extends contacts, and with 2 mm jitter it closes flicker gaps
    assert (hyst.contacts >= plain.contacts).all()
    runs = lambda m: int((np.diff(m.astype(int), axis=0) == 1).sum())  # noqa: E731
    assert runs(hyst.contacts) < runs(plain.contacts)
    longer = detect_contacts(joints, 120, preset="metric", min_contact_s=0.1)
    assert (longer.contacts <= hyst.contacts).all()
    edges = np.diff(np.vstack([np.zeros((1, 4), int), longer.contacts.astype(int),
                               np.zeros((1, 4), int)]), axis=0)
    for j in range(4):
        lengths = np.flatnonzero(edges[:, j] == -1) - np.flatnonzero(edges[:, j] == 1)
        assert (lengths >= 12).all()  # 0.1 s at 120 fps


def metric_trajectory():
    """12 frames at 1 fps (metres per frame are metres per second, so the boundary speeds
    0.5 and 0.6 are exact doubles): SMPL joints with the four foot joints built by hand.

    - LMrot (joint 7): still (every step under 0.1 m, so the rest rule gives speed 0) at
      heights around the 0.08 m heel threshold: 0.079 in, 0.08 and 0.081 out, ...
    - RMrot (joint 8) at 0.05 m: 1.3 m steps but one of 0.05 m between frames 2 and 3, so
      only the rest rule puts frames 2 and 3 (central speed 0.675) in contact.
    - LF (joint 10): central speeds 0.75, 0.55, 0.5, 0.45, 0.5625, 0.59, 0.6, 0.348, then
      0.45 at heights 0.041, 0.039, 0.04 around the 0.04 m toe threshold, then 1.1: enter
      below 0.5 (0.5 itself does not), stay in up to 0.6 (0.6 itself leaves), hold the state
      between the two.
    - RF (joint 11): planted at z = 0, which makes the floor 0 (LF's slow samples near 0.04
      m form a higher group and the two at 0.01 are DBSCAN noise, kept out of the floor).
    """
    t = 12
    j = np.zeros((t, 22, 3))
    j[:, :, 2] = 1.0
    j[:, 0, 2] = 0.9
    j[:, 7, 0] = 5.0
    j[:, 7, 2] = [0.079, 0.08, 0.081, 0.079, 0.0801, 0.0799, 0.08, 0.07, 0.079, 0.081, 0.06,
                  0.0805]
    j[:, 8, 0] = np.concatenate([[0.0], np.cumsum([1.3, 1.3, 0.05] + [1.3] * 8)])
    j[:, 8, 2] = 0.05
    j[:, 10, 0] = [-2.875, -2.125, -1.775, -1.125, -0.875, 0.0, 0.305, 1.2, 1.0, 2.1, 1.9, 3.0]
    j[:, 10, 2] = [0.01] * 8 + [0.041, 0.039, 0.04, 0.01]
    j[:, 11] = (0.0, -0.2, 0.0)
    return j


def test_metric_preset_on_a_hand_built_trajectory():
    j = metric_trajectory()
    speed = _central_speed(j[:, [7, 8, 10, 11]], 1.0, PRESETS["metric"].rest_speed_thresh)
    np.testing.assert_array_equal(speed[:, [0, 3]], 0.0)
    np.testing.assert_allclose(speed[:, 1], [1.3, 1.3, 0, 0] + [1.3] * 8, rtol=1e-12)
    assert speed[2, 2] == 0.5 and speed[6, 2] == 0.6          # exactly the thresholds
    np.testing.assert_allclose(speed[:7, 2], [0.75, 0.55, 0.5, 0.45, 0.5625, 0.59, 0.6],
                               rtol=1e-12)
    c = detect_contacts(j, 1.0, preset="metric")
    assert c.floor_height == 0.0 and not c.discard and c.n_static == 17
    expected = np.array([
        [1, 0, 0, 1, 0, 1, 0, 1, 1, 0, 1, 0],   # LMrot: z < 0.08
        [0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0],   # RMrot: the rest rule's two frames
        [0, 0, 0, 1, 1, 1, 0, 1, 0, 1, 0, 0],   # LF: enter < 0.5, leave >= 0.6, z < 0.04
        [1] * 12,                               # RF: planted
    ], bool).T
    np.testing.assert_array_equal(c.contacts, expected)
    np.testing.assert_array_equal(c.foot_heights, j[:, [7, 8, 10, 11], 2].astype(np.float32))


def test_metric_floor_leaves_dbscan_noise_out_unless_no_cluster_exists():
    """At 1 fps: RF rests at z = 0.03 all along (a DBSCAN cluster), LF rests for just two
    frames at z = -0.05 (noise: fewer than 3 samples) and moves 1 m per frame otherwise.
    The metric floor is the cluster's 0.03; HuMoR's loop (floor_use_noise) takes the noise's
    -0.05; with no cluster at all (RF moving too) the noise is all there is."""
    t = 12
    j = np.zeros((t, 22, 3))
    j[:, :, 2] = 1.0
    x = np.arange(t, dtype=float)
    x[6:] -= 1.0                                   # LF still between frames 5 and 6
    j[:, 10, 0], j[:, 10, 2] = x, -0.05
    j[:, 11] = (0.0, -0.2, 0.03)
    c = detect_contacts(j, 1.0, preset="metric")
    assert (c.floor_height, c.n_static) == (0.03, t + 2)
    assert detect_contacts(j, 1.0, preset="metric", floor_use_noise=True).floor_height == -0.05
    j[:, 11, 0] = 2.0 * np.arange(t)              # RF moves: no cluster left
    assert detect_contacts(j, 1.0, preset="metric").floor_height == -0.05


# ------------------------------------------------------------------ accuracy and rate


# Every motion here is generated from fixed seeds, so every score below is an exact number
# for this code (measured, 4 decimals). MARGIN, 5e-4, is below what one more or one fewer
# contact frame moves a score (F1 over ~300-800 contact frames per channel moves by >= 6e-4
# per frame; an agreement over 4 x 240 frames by 1e-3), so the pins are exact up to the 4th
# decimal's rounding while a one-frame shift, a threshold step or a swapped channel fails.
MARGIN = 5e-4
# (kind, preset) -> per-channel F1 (LMrot, RMrot, LF, RF) averaged over seeds 0-2, with the
# ankle joint and with the heel vertex as the heel source
SYNTH_F1 = {
    ("walk", "humor"): ([0.9672, 0.9649, 0.9443, 0.9426], [0.9391, 0.9353, 0.9443, 0.9426]),
    ("walk", "metric"): ([0.9600, 0.9587, 0.9378, 0.9373], [0.9640, 0.9632, 0.9378, 0.9373]),
    ("run", "humor"): ([0.9564, 0.9553, 0.9823, 0.9844], [0.9416, 0.9349, 0.9823, 0.9844]),
    ("run", "metric"): ([0.9514, 0.9518, 0.9984, 0.9994], [0.9572, 0.9536, 0.9984, 0.9994]),
}
# synthetic_gait (seeds 0, 1 on floors -0.1 and 0.2), per channel, averaged
GAIT_F1 = {
    ("walk", "humor"): [0.9930, 0.9924, 0.9910, 0.9920],
    ("walk", "metric"): [0.9814, 0.9819, 0.9871, 0.9880],
    ("run", "humor"): [0.9733, 0.9720, 0.9773, 0.9787],
    ("run", "metric"): [0.9913, 0.9970, 0.9801, 0.9797],
}


@pytest.mark.parametrize("preset", ["humor", "metric"])
@pytest.mark.parametrize("kind", ["walk", "run"])
def test_f1_on_synth_motions_at_100fps(kind, preset):
    """Body-model motions from contactprep.synth against their ground-truth contacts, per
    channel, pinned (SYNTH_F1, MARGIN); the heel vertex as the heel source too."""
    ankle, vertex = [], []
    for seed in range(3):
        joints, truth, heels = synth_motion(kind, 100, seed)
        ankle.append(f1_per_joint(detect_contacts(joints, 100, preset=preset).contacts, truth))
        c = detect_contacts(joints, 100, preset=preset, heel="vertex", heel_vertices=heels)
        vertex.append(f1_per_joint(c.contacts, truth))
    want_ankle, want_vertex = SYNTH_F1[(kind, preset)]
    np.testing.assert_allclose(np.mean(ankle, 0), want_ankle, atol=MARGIN, rtol=0)
    np.testing.assert_allclose(np.mean(vertex, 0), want_vertex, atol=MARGIN, rtol=0)


# min over rate pairs of the per-channel agreement, seeds 0-2: (metric, humor)
SYNTH_AGREEMENT = {
    "walk": ([0.9875, 0.9760, 0.9854], [0.9427, 0.9542, 0.9438]),
    "walk_backwards": ([0.9833, 0.9656, 0.9833], [0.9552, 0.9406, 0.9396]),
    "run": ([0.9896, 0.9927, 0.9906], [0.9646, 0.9646, 0.9667]),
    "turn": ([0.9990, 0.9948, 1.0000], [0.9573, 0.9635, 0.9427]),
}


def test_synth_motions_at_four_rates_metric_agrees_humor_does_not():
    """The same synth motion at 30/60/100/120 fps, compared on the 30 fps frame times:
    pinned (SYNTH_AGREEMENT, MARGIN); metric agrees on more than HuMoR's per-frame rule for
    every motion, on >= 96.5% (>= 97.5% but one), HuMoR's on at most 96.7%."""
    for kind, (want_metric, want_humor) in SYNTH_AGREEMENT.items():
        got = [[framerate_agreement(kind, seed=seed, source="synth", preset=p)[0]
                for seed in range(3)] for p in ("metric", "humor")]
        np.testing.assert_allclose(got, [want_metric, want_humor], atol=MARGIN, rtol=0,
                                   err_msg=kind)
    for m, h in SYNTH_AGREEMENT.values():
        assert all(a > b for a, b in zip(m, h))
    metric = sorted(a for m, _ in SYNTH_AGREEMENT.values() for a in m)
    assert metric[0] > 0.965 and metric[1] > 0.975
    assert max(max(h) for _, h in SYNTH_AGREEMENT.values()) < 0.967


def test_metric_vertex_heel_threshold():
    assert ContactConfig.named("metric", "vertex").heel_height_thresh == METRIC_VERTEX_HEEL_HEIGHT
    assert ContactConfig.named("metric", "ankle").heel_height_thresh == 0.08
    assert ContactConfig.named("humor", "vertex").heel_height_thresh == 0.08
    assert ContactConfig.named("metric", "vertex", heel_height_thresh=0.1).heel_height_thresh == 0.1


@pytest.mark.parametrize("preset", ["humor", "metric"])
@pytest.mark.parametrize("kind", ["walk", "run"])
def test_f1_on_synthetic_gait_at_100fps(kind, preset):
    """The ankle/toe-only gaits of this file, pinned (GAIT_F1, MARGIN)."""
    f1 = np.zeros(4)
    for seed in range(2):
        joints, truth = synthetic_gait(kind, 100, seed=seed, floor=0.3 * seed - 0.1)
        f1 += f1_per_joint(detect_contacts(joints, 100, preset=preset).contacts, truth) / 2
    np.testing.assert_allclose(f1, GAIT_F1[(kind, preset)], atol=MARGIN, rtol=0)


def test_gait_at_four_rates_metric_agrees_humor_does_not():
    """Same motion at 30/60/100/120 fps, labels compared on the 30 fps frame times; the
    (per-channel, all-4-channels) agreements are exact frame counts over 240 frames."""
    for kind, want in (("walk", (0.99375, 0.975)), ("run", (0.9896, 0.9583)),
                       ("stroll", (0.9906, 0.9625))):
        np.testing.assert_allclose(framerate_agreement(kind, preset="metric"), want,
                                   atol=MARGIN, rtol=0, err_msg=kind)
    # HuMoR's per-frame thresholds mean 0.15 m/s at 30 fps and 0.6 m/s at 120 fps
    np.testing.assert_allclose(framerate_agreement("stroll", preset="humor"), (0.9260, 0.7042),
                               atol=MARGIN, rtol=0)


def test_metric_floor_is_stable_across_rates():
    floors = [detect_contacts(synthetic_gait("walk", r, floor=0.25)[0], r,
                              preset="metric").floor_height for r in RATES]
    assert max(floors) - min(floors) < 0.002
    assert abs(np.mean(floors) - (0.25 + TOE_H)) < 0.002


# ---------------------------------------------------------------- edges a wrong version passed
# C08: a tie between group medians goes to the first group in label order (noise first)
def test_floor_tie_goes_to_the_noise_group_and_sets_the_terrain_reference():
    # fps 1, HuMoR preset: blocks of 2 frames at one left-toe position (the first frame of a
    # block is static: it does not move to the next one), 1 m apart in x
    heights = [0.0, 0.1, 0.1, 0.1, 0.2, 0.3, 0.3, 0.3]      # noise, A x3, noise, C x3
    pelvis = [0.9, 1.5, 1.5, 1.5, 0.9, 1.0, 1.0, 1.0]
    T = 2 * len(heights) + 1
    j = np.zeros((T, 22, 3))
    j[:, :, 2] = 0.5
    for b, (h, p) in enumerate(zip(heights, pelvis)):
        j[2 * b: 2 * b + 2, 10] = (float(b), 0.0, h)
        j[2 * b: 2 * b + 2, 0, 2] = p
    j[-1, 10] = (20.0, 0.0, 1.0)
    j[-1, 0, 2] = 0.9
    j[:, [7, 8, 11], 0] = np.arange(T)[:, None] * 1.0     # heels, right toe: always moving
    c = detect_contacts(j, 1.0)
    # groups: noise {0.0, 0.2} median 0.1, A median 0.1, C median 0.3 (size 3 > int(0.25))
    assert c.n_static == 8 and c.floor_height == 0.1
    # floor group = noise (first), its pelvis median 0.9; C's pelvis 1.0 > 0.9 + 0.04
    assert c.discard is True


def test_min_contact_duration_rounds_up_to_frames():
    c = detect_contacts(metric_trajectory(), 1.0, preset="metric", min_contact_s=1.5)  # -> 2 frames
    expected = np.array([
        [0, 0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0],   # LMrot: only the 2-frame run 7-8 survives
        [0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0],   # RMrot: its 2-frame run
        [0, 0, 0, 1, 1, 1, 0, 0, 0, 0, 0, 0],   # LF: the 3-frame run; 1-frame runs dropped
        [1] * 12,
    ], bool).T
    np.testing.assert_array_equal(c.contacts, expected)


# C27: with the noise left out (metric), the group medians index past the noise entries
def test_metric_floor_median_of_a_spread_cluster_with_noise_present():
    t = 12
    j = np.zeros((t, 22, 3))
    j[:, :, 2] = 1.0
    x = np.arange(t, dtype=float)
    x[6:] -= 1.0                                   # LF still between frames 5 and 6: 2 noise samples
    j[:, 10, 0], j[:, 10, 2] = x, -0.05
    j[:, 11, 1] = -0.2
    j[:, 11, 2] = 0.030 + 0.0002 * np.arange(t)    # RF static, heights spread over 2.2 mm: one cluster
    c = detect_contacts(j, 1.0, preset="metric")
    assert c.n_static == t + 2
    # median of the 12 cluster heights: mean of the 6th and 7th = 0.030 + 0.0002 * 5.5
    assert c.floor_height == pytest.approx(0.0311, abs=1e-12)
