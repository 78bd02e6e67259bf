"""Foot clean-up (contactprep.cleanup) on constructed motions with known answers."""
import numpy as np
import pytest

from contactprep import cleanup
from contactprep.ik import place_foot, two_bone_ik
from contactprep.skeletons import FOOT_MMM_INDICES, MMM_BONES

LEFT_LEG = (12, 13, 14, 15)   # knee, ankle, heel, toe (the hip moves only with the pelvis)
RIGHT_LEG = (17, 18, 19, 20)
UPPER = tuple(sorted(set(range(21)) - set(LEFT_LEG) - set(RIGHT_LEG)))


def bent_pose():
    """(21, 3) MMM joints, mm, y up, facing +z: knees bent forward, feet flat."""
    p = np.zeros((21, 3))
    p[0] = [0, 900, 0]
    for k, y in zip((1, 2, 3, 4), (1050, 1250, 1450, 1600)):
        p[k] = [0, y, 0]
    p[5:11] = [[-180, 1400, 0], [-200, 1130, 0], [-210, 870, 0],
               [180, 1400, 0], [200, 1130, 0], [210, 870, 0]]
    for hip, x in ((11, -100.0), (16, 100.0)):
        p[hip] = [x, 880, 0]
        p[hip + 1] = [x, 480, 90]          # knee ahead of the hip-ankle line
        p[hip + 2] = [x, 80, 0]            # ankle
        p[hip + 3] = [x, 30, -50]          # heel
        p[hip + 4] = [x, 20, 120]          # toe
    return p


def sliding_motion(T=30, body_step=8.0, slide=6.0, seg=(8, 22)):
    """The body walks along +z at ``body_step`` mm/frame; the left foot is "planted" over
    ``seg`` but slides ``slide`` mm/frame along +x there (and moves with the body outside);
    the right foot swings up and down. Returns (joints (T, 21, 3) float64, probs (T, 4))."""
    j = np.repeat(bent_pose()[None], T, axis=0)
    t = np.arange(T, dtype=np.float64)
    j[:, :, 2] += body_step * t[:, None]
    drift = np.clip(t - seg[0], 0, seg[1] - 1 - seg[0]) * slide
    j[:, [13, 14, 15], 0] += drift[:, None]
    j[:, [13, 14, 15], 1] += (0.4 * np.sin(t))[:, None]   # a little noise in height
    lift = 60.0 * np.sin(np.pi * t / T)                    # right foot swings
    j[:, [17, 18, 19, 20], 1] += lift[:, None]
    p = np.full((T, 4), 0.1)
    p[seg[0]:seg[1], [0, 2]] = 0.9                         # left heel and toe in contact
    return j, p


def bridged_lift(T=30, body_step=0.0, lift=250.0):
    """A bent-knee body moving along +z at ``body_step`` mm a frame; the head says "contact"
    on the left foot at both ends (p 0.9) and half-believes it (p 0.3, over the clean-up's
    soft threshold) in between, where the foot is lifted ``lift`` mm by two-bone IK (every
    bone rigid): the soft rules bridge it into one stance."""
    from contactprep.ik import two_bone_ik

    j = np.repeat(bent_pose()[None], T, axis=0)
    j[:, :, 2] += body_step * np.arange(T)[:, None]
    up, mid = np.array([0.0, lift, 0.0]), slice(4, T - 4)
    j[mid, 12], j[mid, 13], _ = two_bone_ik(j[mid, 11], j[mid, 12], j[mid, 13], j[mid, 13] + up,
                                           pole_hint=j[mid, 15] - j[mid, 14])
    j[mid, 14] += up
    j[mid, 15] += up
    p = np.full((T, 4), 0.02)
    p[:, [0, 2]] = 0.9
    p[mid, 0] = p[mid, 2] = 0.3
    return j, p


def bone_lengths(j):
    return np.stack([np.linalg.norm(j[:, a] - j[:, b], axis=-1) for a, b in MMM_BONES], axis=1)


# ----------------------------------------------------------------- segments and weights

def test_contact_segments_are_maximal_runs_at_or_above_threshold():
    p = np.array([0.5, 0.6, 0.49, 0.0, 0.7, 0.7, 0.2, 0.9])
    assert cleanup.contact_segments(p) == ((0, 2), (4, 6), (7, 8))
    assert cleanup.contact_segments(p, threshold=0.65) == ((4, 6), (7, 8))
    assert cleanup.contact_segments(np.zeros(5)) == ()
    # bridged: the dip at frames 2-3 never falls below 0.0, the one at frame 6 falls to 0.2
    assert cleanup.contact_segments(p, bridge=0.0) == ((0, 8),)
    assert cleanup.contact_segments(p, bridge=0.3) == ((0, 2), (4, 6), (7, 8))
    assert cleanup.contact_segments(p, bridge=0.2) == ((0, 2), (4, 8))


def test_hold_corrections_pin_to_median_and_ease_in_and_out():
    T = 30
    pos = np.stack([np.arange(T) * 3.0, np.arange(T) % 2 * 1.0, -np.arange(T) * 2.0], axis=1)
    off, w = cleanup.hold_corrections(pos, ((10, 20),), 3)
    held = pos + off
    pin = np.median(pos[10:20], axis=0)
    np.testing.assert_allclose(held[10:20], np.broadcast_to(pin, (10, 3)))
    fade = 0.5 * (1 + np.cos(np.pi * np.array([1, 2, 3]) / 4))  # 0.854, 0.5, 0.146
    expected_w = np.zeros(T)
    expected_w[10:20] = 1.0
    expected_w[7:10] = fade[::-1]
    expected_w[20:23] = fade
    np.testing.assert_allclose(w, expected_w)
    for sl in (slice(7, 10), slice(20, 23)):   # w * pin + (1 - w) * raw
        np.testing.assert_allclose(held[sl], w[sl, None] * pin + (1 - w[sl, None]) * pos[sl])
    assert not off[:7].any() and not off[23:].any()


def test_hold_corrections_overlapping_fades_share_the_frame():
    pos = np.stack([np.arange(20) * 5.0, np.zeros(20), np.zeros(20)], axis=1)
    off, w = cleanup.hold_corrections(pos, ((2, 8), (10, 16)), 3)
    pa, pb = np.median(pos[2:8], axis=0), np.median(pos[10:16], axis=0)
    f1, f2 = 0.5 * (1 + np.cos(np.pi / 4)), 0.5   # fades 1 and 2 frames away
    # frame 8: f1 from the first pin, f2 from the second, scaled to sum to 1
    np.testing.assert_allclose(pos[8] + off[8], (f1 * pa + f2 * pb) / (f1 + f2))
    np.testing.assert_allclose(pos[9] + off[9], (f2 * pa + f1 * pb) / (f1 + f2))
    np.testing.assert_array_equal(w[2:16], 1.0)
    # a long gap eases out and back in, untouched in the middle
    off, w = cleanup.hold_corrections(pos, ((0, 4), (15, 20)), 2)
    assert w[6:13].tolist() == [0.0] * 7 and not off[6:13].any()
    np.testing.assert_allclose(w[3:6], [1.0, 0.75, 0.25])
    np.testing.assert_allclose(w[13:16], [0.25, 0.75, 1.0])
    assert not cleanup.hold_corrections(pos, (), 3)[0].any()


def test_hold_corrections_margin_and_soft_shoulders():
    pos = np.stack([np.arange(20) * 5.0, np.zeros(20), np.zeros(20)], axis=1)
    p = np.zeros(20)
    p[8:12] = 0.9
    p[6:8] = [0.3, 0.44]         # shoulder before the segment
    p[12] = 0.1                  # below the soft threshold: no shoulder after
    soft, runs = cleanup._shoulders(p, ((8, 12),), 0.5, 0.2)
    np.testing.assert_allclose(soft[6:8], [(0.3 - 0.2) / 0.3, (0.44 - 0.2) / 0.3])
    assert not soft[:6].any() and not soft[8:].any() and runs == ()
    off, w = cleanup.hold_corrections(pos, ((8, 12),), 3, soft=soft, margin=1)
    fade = 0.5 * (1 + np.cos(np.pi * np.array([1, 2, 3]) / 4))
    np.testing.assert_allclose(w[7:13], 1.0)                        # margin frames 7 and 12
    np.testing.assert_allclose(w[4:7], [fade[2], fade[1], max(fade[0], soft[6])])
    np.testing.assert_allclose(w[13:16], fade)
    pin = np.median(pos[8:12], axis=0)
    np.testing.assert_allclose((pos + off)[7:13], np.broadcast_to(pin, (6, 3)))


def test_soft_run_without_contact_is_drawn_to_its_median_partly():
    pos = np.stack([np.arange(20) * 5.0, np.zeros(20), np.zeros(20)], axis=1)
    p = np.full(20, 0.05)
    p[5:10] = 0.35                # never "contact", never "air"
    soft, runs = cleanup._shoulders(p, (), 0.5, 0.2)
    assert runs == ((5, 10),)
    np.testing.assert_allclose(soft[5:10], 0.5)
    off, w = cleanup.hold_corrections(pos, (), 3, soft=soft, soft_runs=runs)
    pin = np.median(pos[5:10], axis=0)
    np.testing.assert_allclose((pos + off)[5:10], 0.5 * pin + 0.5 * pos[5:10])
    assert not off[:5].any() and not off[10:].any()


def test_reachable_pin_moves_only_along_the_ground_and_only_when_needed():
    centres = np.array([[0.0, 800.0, 0.0], [300.0, 800.0, 0.0]])
    radii = np.array([820.0, 820.0])
    inside = np.array([150.0, 80.0, 0.0])
    assert cleanup.reachable_pin(inside, centres, radii).tolist() == inside.tolist()
    far = np.array([-200.0, 80.0, 40.0])     # beyond the first disc (radius 342.5 at y = 80)
    moved = cleanup.reachable_pin(far, centres, radii)
    disc = np.sqrt(820.0 ** 2 - 720.0 ** 2)
    assert moved[1] == 80.0
    assert np.hypot(moved[0], moved[2]) <= disc * (1 + 1e-9)
    assert np.hypot(moved[0] - 300.0, moved[2]) <= disc * (1 + 1e-9)


# ----------------------------------------------------------------- clean_feet

def test_sliding_planted_foot_is_pinned_at_its_median():
    j, p = sliding_motion()
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    out = res.joints
    for joint in (14, 15):   # left heel and toe: x, y (height), z all constant
        seg = out[8:22, joint]
        np.testing.assert_allclose(seg, np.broadcast_to(np.median(j[8:22, joint], axis=0), seg.shape),
                                   rtol=0, atol=1e-9)
    speed = cleanup.foot_speeds(out)[9:21, [0, 2]]     # interior of the segment
    assert speed.max() < 1e-7
    assert cleanup.foot_speeds(j)[9:21, [0, 2]].min() > 50  # the raw foot did slide
    assert not res.unreachable.any()


def test_swinging_foot_upper_body_and_far_frames_are_untouched():
    j, p = sliding_motion()
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    out = res.joints
    assert not res.pelvis_drop.any()                                    # all in reach
    np.testing.assert_array_equal(out[:, RIGHT_LEG], j[:, RIGHT_LEG])   # no contact predicted
    np.testing.assert_array_equal(out[:, UPPER], j[:, UPPER])           # root and hips included
    # Frames 7 and 22 (next to the segment) are held too, then 3 frames fade on each side.
    np.testing.assert_array_equal(out[:4], j[:4])      # before the fade-in (frames 4-6)
    np.testing.assert_array_equal(out[26:], j[26:])    # after the fade-out (frames 23-25)
    assert not np.array_equal(out[4:26, LEFT_LEG], j[4:26, LEFT_LEG])
    np.testing.assert_array_equal(res.weights[7:23, 0], 1.0)


def test_bone_lengths_kept_on_every_frame():
    j, p = sliding_motion()
    rng = np.random.default_rng(3)
    j[:, LEFT_LEG] += rng.normal(0, 4.0, size=(len(j), 4, 3))  # per-frame lengths vary
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    foot = [MMM_BONES.index((14, 15))]   # heel-toe
    held = (res.weights[:, 0] >= 1) & (res.weights[:, 2] >= 1)
    got, want = bone_lengths(res.joints), bone_lengths(j)
    # Heel and toe both held: the foot takes the whole motion's median heel-toe length, so
    # heel-toe changes a little on those frames; ankle-heel and ankle-toe keep their lengths
    # (the ankle is re-placed).
    assert held.sum() > 5 and np.abs(got[held][:, foot] / want[held][:, foot] - 1).max() > 1e-3
    np.testing.assert_allclose(got[held][:, foot], np.median(want[:, foot]), rtol=1e-9)
    np.testing.assert_allclose(got[~held], want[~held], rtol=1e-9)
    others = [i for i in range(len(MMM_BONES)) if i not in foot]
    np.testing.assert_allclose(got[:, others], want[:, others], rtol=1e-9)
    np.testing.assert_allclose(np.median(got, axis=0), np.median(want, axis=0), rtol=0.02)


def test_a_flat_foot_stretches_only_as_far_as_its_ankle_bones_allow():
    """Heel and toe held 8 % farther apart than a flat foot (ankle 7 mm above its heel-toe
    line: its triangle closes at 2.6 % longer): the foot takes the longest spacing the
    triangle allows, and the ankle keeps both its bones; a foot with slack meets both pins."""
    from contactprep.ik import place_foot

    d = lambda a, b: float(np.linalg.norm(a - b))  # noqa: E731
    heel, toe = np.array([[0.0, 30.0, -50.0]]), np.array([[0.0, 20.0, 120.0]])
    for ankle, closes in ((np.array([[0.0, 45.0, 0.0]]), False), (np.array([[0.0, 90.0, 0.0]]), True)):
        target_toe = heel + (toe - heel) * 1.08
        a, h, t = place_foot(ankle, heel, toe, heel, target_toe, np.array([1e9]), np.array([1e9]),
                             both_held=np.array([1.0]))
        assert d(h, a) == pytest.approx(d(heel, ankle), rel=1e-9)
        assert d(a, t) == pytest.approx(d(ankle, toe), rel=1e-9)
        most = d(heel, ankle) + d(ankle, toe)
        assert d(h, t) == pytest.approx(d(heel, target_toe) if closes else most, rel=1e-8)
        assert (d(heel, target_toe) < most) is closes


def test_a_bridged_stance_is_held_where_the_foot_stood():
    """Contact at both ends (p 0.9), p 0.3 in between while the raw foot rises 250 mm: the
    soft rules bridge it into one stance, held at the ground position and height of its
    contact frames (not at the median of all its frames, in the air)."""
    T = 30
    j, p = bridged_lift(T)
    res = cleanup.clean_feet_details(j, p)
    assert res.segments[0] == ((0, T),) and res.segments[2] == ((0, T),)
    for joint in (14, 15):  # heel, toe: still where they stood on every frame
        np.testing.assert_allclose(res.joints[:, joint], np.repeat(j[:1, joint], T, axis=0), atol=1e-6)
    np.testing.assert_allclose(bone_lengths(res.joints), bone_lengths(j), rtol=1e-9)


def test_out_of_reach_foot_is_reached_by_lowering_the_pelvis():
    # The hip walks on 18 mm/frame over a foot held for 14 frames with a nearly straight
    # leg: no spot on the ground is in reach of every frame unless the hips come down.
    j, p = sliding_motion(body_step=18.0, slide=0.0)
    for t in range(len(j)):   # straighten the left leg: knee almost on the hip-ankle line
        j[t, 12] = 0.5 * (j[t, 11] + j[t, 13]) + [0, 0, 5.0]
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    out = res.joints
    assert res.pelvis_drop.max() > 0 and not res.unreachable.any()
    for joint in (14, 15):   # held still at one spot, at its raw height
        np.testing.assert_allclose(out[8:22, joint], np.broadcast_to(out[8, joint], (14, 3)), atol=1e-6)
        assert out[8, joint, 1] == pytest.approx(np.median(j[8:22, joint, 1]))
    # The drop is the least that reaches: on the worst frame the leg is straight.
    hip = out[:, 11]
    reach = np.linalg.norm(j[:, 12] - j[:, 11], axis=1) + np.linalg.norm(j[:, 13] - j[:, 12], axis=1)
    worst = np.argmax(res.pelvis_drop)
    assert np.linalg.norm(out[worst, 13] - hip[worst]) == pytest.approx(reach[worst], rel=1e-5)
    need = cleanup.drop_to_reach(j[8:22, 11], out[8:22, 13], reach[8:22] * (1 - 1e-6))
    assert (res.pelvis_drop[8:22] >= need - 1e-9).all()
    # Upper body and root move straight down by the drop, ground trajectory unchanged.
    np.testing.assert_allclose(out[:, UPPER], j[:, UPPER] - res.pelvis_drop[:, None, None] * [0, 1, 0],
                               atol=1e-9)
    assert np.abs(np.diff(res.pelvis_drop)).max() < 0.5 * res.pelvis_drop.max()   # no jump
    np.testing.assert_allclose(bone_lengths(out)[:, :10], bone_lengths(j)[:, :10], rtol=1e-9)


def test_smooth_above_never_below_and_zero_far_away():
    x = np.zeros(30)
    x[10], x[11] = 5.0, 3.0
    y = cleanup.smooth_above(x, 3)
    assert (y >= x).all() and y[:4].tolist() == [0.0] * 4 and y[18:].tolist() == [0.0] * 12
    assert np.abs(np.diff(y)).max() < 5.0


def test_knee_bends_the_way_the_raw_knee_does():
    j, p = sliding_motion()
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    hip = j[:, 11]
    # Both foot joints pinned rigidly by a translation: the ankle target is the raw ankle
    # moved by the heel's correction.
    target = j[:, 13] + (res.targets[:, 0] - j[:, 14])
    np.testing.assert_allclose(res.joints[:, 13], target, atol=1e-9)   # reachable: met exactly
    # The knee lies in the plane of the new hip-ankle axis and the raw knee's offset from the
    # raw hip-ankle line (90 mm here, well above a tenth of the thigh: no hint mixed in).
    axis = (j[:, 13] - hip) / np.linalg.norm(j[:, 13] - hip, axis=1, keepdims=True)
    bend = (j[:, 12] - hip) - np.sum((j[:, 12] - hip) * axis, axis=1, keepdims=True) * axis
    normal = np.cross(target - hip, bend)
    np.testing.assert_allclose(np.sum(normal * (res.joints[:, 12] - hip), axis=1), 0, atol=1e-6)
    # same side of the hip-ankle line as the raw knee (it still bends forward)
    assert (res.joints[:, 12, 2] - res.joints[:, 13, 2] > 0).all()


# Also 5 m along -x and 3 m back: the knee's hint is the foot's direction, not where the foot
# is (a wrong version took toe + heel for it).
@pytest.mark.parametrize("where", [(0.0, 0.0, 0.0), (-5000.0, 0.0, -3000.0)])
def test_straight_raw_leg_bends_forward_when_the_hip_comes_down(where):
    j, p = sliding_motion(body_step=18.0, slide=0.0)
    for t in range(len(j)):   # knee 5 mm behind the hip-ankle line: a straight, noisy leg
        j[t, 12] = 0.5 * (j[t, 11] + j[t, 13]) + [0, 0, -5.0]
    j = j + where
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    out = res.joints
    bent = res.pelvis_drop > 1.0
    assert bent.sum() >= 5
    # the knee's offset from the new hip-ankle line points forward (+z, the toes' way)
    h, k, a = out[bent, 11], out[bent, 12], out[bent, 13]
    e = (a - h) / np.linalg.norm(a - h, axis=1, keepdims=True)
    off = (k - h) - np.sum((k - h) * e, axis=1, keepdims=True) * e
    assert (off[:, 2] > 0).all()


def test_heel_only_contact_pins_the_heel_and_swings_the_toe_about_it():
    j, p = sliding_motion()
    p[:, 2] = 0.0                                      # only the heel is held
    res = cleanup.clean_feet_details(j, p, blend_frames=2)
    heel = res.joints[8:22, 14]
    np.testing.assert_allclose(heel, np.broadcast_to(np.median(j[8:22, 14], axis=0), heel.shape),
                               atol=1e-9)
    np.testing.assert_allclose(bone_lengths(res.joints), bone_lengths(j), rtol=1e-9)
    # toe on the ray from the pinned heel towards its raw position
    u = res.joints[8:22, 15] - heel
    v = j[8:22, 15] - heel
    np.testing.assert_allclose(np.cross(u, v), 0, atol=1e-6)
    assert (np.sum(u * v, axis=1) > 0).all()


def test_feet_never_turn_backwards_between_close_stances():
    # The foot steps every 13 frames while the body moves 30 mm/frame; heel and toe hold in
    # turn, and the fades of one stance overlap the next one's: a fading target pulled
    # towards the next stance must not swing the foot round.
    j, _ = sliding_motion(T=30, body_step=30.0, slide=0.0)
    p = np.full((30, 4), 0.05)
    p[3:10, 0] = p[16:23, 0] = 0.9      # heel
    p[6:13, 2] = p[19:26, 2] = 0.9      # toe (the heel lifts first)
    out = cleanup.clean_feet(j, p, blend_frames=3)
    new, raw = out[:, 15] - out[:, 14], j[:, 15] - j[:, 14]
    cos = np.sum(new * raw, axis=1) / (np.linalg.norm(new, axis=1) * np.linalg.norm(raw, axis=1))
    assert cos.min() > 0.5
    np.testing.assert_allclose(np.linalg.norm(new, axis=1), np.linalg.norm(raw, axis=1), rtol=0.02)


def test_no_predicted_contact_returns_the_motion_unchanged():
    j, _ = sliding_motion()
    j32 = j.astype(np.float32)
    out = cleanup.clean_feet(j32, np.full((len(j), 4), 0.19))      # all below soft_threshold
    assert out.dtype == np.float32 and np.array_equal(out, j32)
    assert out is not j32
    # 0.49 everywhere is a soft run (drawn part-way) unless soft holding is off; so is 0.21,
    # just above the default soft threshold (0.2), pulled with weight (0.21 - 0.2) / 0.3
    assert not np.array_equal(cleanup.clean_feet(j32, np.full((len(j), 4), 0.49)), j32)
    res = cleanup.clean_feet_details(j32, np.full((len(j), 4), 0.21))
    np.testing.assert_allclose(res.weights, (0.21 - 0.2) / 0.3)
    assert np.array_equal(cleanup.clean_feet(j32, np.full((len(j), 4), 0.49), soft_threshold=None), j32)
    # nothing pinned: the try equals the raw motion, a tie, which keeps the try (kept_raw
    # means every try slid more)
    assert cleanup.clean_feet_details(j32, np.full((len(j), 4), 0.19)).kept_raw is False


def test_an_unreachable_ankle_is_aimed_at_its_height_and_never_jumps():
    # Hip 900 mm up, leg 800 mm, a target 600 mm ahead: at a height gap under the reach the
    # aim is on the ground circle the straight leg reaches; past it, straight below the hip
    # (the foot rises by the gap only). Either side of a gap equal to the reach, the same.
    hip = np.array([[0.0, 900.0, 0.0]] * 4)
    reach = np.full(4, 800.0)
    target = np.array([[600.0, 900.0 - g, 0.0] for g in (700.0, 800.0 - 1e-3, 800.0 + 1e-3, 850.0)])
    aim = cleanup._at_height_in_reach(hip, target, reach)
    np.testing.assert_array_equal(aim[:, 1], target[:, 1])          # its own height
    np.testing.assert_allclose(aim[0], [np.sqrt(800.0 ** 2 - 700.0 ** 2), 200.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(aim[1:, [0, 2]], 0.0, atol=2.0)     # under the hip, no jump
    knee = hip + [[0.0, -400.0, 0.0]]
    _, ankle, _ = two_bone_ik(hip, knee, hip + [[0.0, -800.0, 0.0]], aim)
    np.testing.assert_allclose(ankle[3], [0.0, 100.0, 0.0], atol=1e-3)  # 50 mm above its 50
    # within reach (two_bone_ik's tolerance included): left exactly as it is
    near = np.array([[600.0, 900.0 - np.sqrt(800.0 ** 2 - 600.0 ** 2) * (1 + 1e-10), 0.0]])
    np.testing.assert_array_equal(cleanup._at_height_in_reach(hip[:1], near, reach[:1]), near)
    # just past the tolerance (1e-5 of the reach): pulled in to 1e-7 of it, at its own height
    gap = 400.0
    past = np.array([[np.sqrt((800.0 * (1 + 1e-5)) ** 2 - gap ** 2), 900.0 - gap, 0.0]])
    pulled = cleanup._at_height_in_reach(hip[:1], past, reach[:1])
    assert pulled[0, 1] == past[0, 1] and pulled[0, 0] < past[0, 0]
    np.testing.assert_allclose(np.linalg.norm(pulled - hip[:1]), 800.0 * (1 + 1e-7), rtol=1e-12)


def test_unreachable_pin_extends_the_leg_towards_it_at_the_pins_height_without_nan():
    # The body runs off at 40 mm/frame while the left foot is predicted planted for 20
    # frames: the hip travels 760 mm, no pin is in reach of every frame. Where it is not, the
    # leg is straight and its ankle at the height the pin asks for, in the pin's ground
    # direction from the hip: the foot slides on the floor, it is not lifted off it.
    j, p = sliding_motion(T=30, body_step=40.0, slide=0.0, seg=(5, 25))  # foot slides with it
    res = cleanup.clean_feet_details(j, p, blend_frames=2)
    out = res.joints
    assert np.isfinite(out).all()
    far = res.unreachable[:, 0]
    assert far[5:25].sum() >= 5 and not far[5:25].all() and not res.unreachable[:, 1].any()
    # The pelvis came down as far as allowed (MAX_DROP of the leg) and still fell short.
    cap = cleanup.MAX_DROP * np.median(np.linalg.norm(j[:, 12] - j[:, 11], axis=1)
                                       + np.linalg.norm(j[:, 13] - j[:, 12], axis=1))
    np.testing.assert_allclose(res.pelvis_drop[far], cap, rtol=1e-3)   # both legs set the cap
    np.testing.assert_allclose(j[:, 11] - out[:, 11], res.pelvis_drop[:, None] * [0, 1, 0], atol=1e-9)
    hip, knee, ankle = out[far, 11], out[far, 12], out[far, 13]
    reach = np.linalg.norm(j[far, 12] - j[far, 11], axis=1) + np.linalg.norm(j[far, 13] - j[far, 12], axis=1)
    np.testing.assert_allclose(np.linalg.norm(ankle - hip, axis=1), reach, rtol=1e-9)  # straight
    np.testing.assert_allclose(np.cross(knee - hip, ankle - hip), 0, atol=1e-6)
    target = j[far, 13] + (res.targets[far, 0] - j[far, 14])
    np.testing.assert_allclose(ankle[:, 1], target[:, 1], atol=1e-4)   # at the pin's height
    np.testing.assert_allclose(out[far, 14, 1], res.targets[far, 0, 1], atol=1e-4)  # heel too
    ga, gt = (ankle - hip)[:, [0, 2]], (target - hip)[:, [0, 2]]
    cos = np.sum(ga * gt, axis=1) / (np.linalg.norm(ga, axis=1) * np.linalg.norm(gt, axis=1))
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)                # towards it on the ground
    assert (np.linalg.norm(ga, axis=1) < np.linalg.norm(gt, axis=1)).all()  # short of it
    np.testing.assert_allclose(bone_lengths(out), bone_lengths(j), rtol=1e-9)  # foot shifted along
    # reachable frames of the same segment are still pinned exactly
    # reachable frames of the same segment are still held exactly, all at one pin
    ok = np.arange(5, 25)[~far[5:25]]
    np.testing.assert_allclose(out[ok, 14], np.broadcast_to(out[ok[0], 14], (len(ok), 3)), atol=1e-9)
    assert out[ok[0], 14, 1] == pytest.approx(np.median(j[5:25, 14, 1]))  # height kept


def test_two_bone_ik_reaches_folds_and_extends():
    hip = np.array([[0.0, 0.0, 0.0]] * 3)
    knee = np.array([[0.0, -300.0, 100.0]] * 3)
    ankle = np.array([[0.0, -600.0, 0.0]] * 3)
    l1, l2 = np.linalg.norm(knee[0]), np.linalg.norm(ankle[0] - knee[0])
    target = np.array([[100.0, -500.0, 50.0], [0.0, -2000.0, 0.0], [0.0, -1.0, 0.0]])
    k, a, bad = cleanup.two_bone_ik(hip, knee, ankle, target)
    assert bad.tolist() == [False, True, False if abs(l1 - l2) <= 1.0 else True]
    np.testing.assert_allclose(a[0], target[0], atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(k - hip, axis=1), l1, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(a - k, axis=1), l2, rtol=1e-12)
    np.testing.assert_allclose(a[1], [0.0, -(l1 + l2), 0.0], atol=1e-9)   # extended
    assert k[1, 2] == pytest.approx(0.0, abs=1e-9)
    assert k[0, 2] > 0                                                     # bends forward


def test_bad_shapes_raise_naming_the_shape():
    j, p = sliding_motion(T=10, seg=(2, 6))
    with pytest.raises(ValueError, match=r"joints must be \(T, 21, 3\).*\(10, 20, 3\)"):
        cleanup.clean_feet(j[:, :20], p)
    with pytest.raises(ValueError, match=r"contact_prob must be \(T, 4\) = \(10, 4\).*\(10, 2\)"):
        cleanup.clean_feet(j, p[:, :2])
    with pytest.raises(ValueError, match=r"\(9, 4\)"):
        cleanup.clean_feet(j, p[:9])
    with pytest.raises(ValueError, match="finite"):
        cleanup.clean_feet(np.where(np.arange(10)[:, None, None] == 3, np.nan, j), p)
    with pytest.raises(ValueError, match="blend_frames"):
        cleanup.clean_feet(j, p, blend_frames=-1)
    with pytest.raises(ValueError, match="margin"):
        cleanup.clean_feet(j, p, margin=0.5)
    with pytest.raises(ValueError, match="max_drop"):
        cleanup.clean_feet(j, p, max_drop=-0.1)
    with pytest.raises(ValueError, match=r"got shape \(10, 3\)"):
        cleanup.contact_weighted_speed(j, p[:, :3])


def test_default_blend_follows_fps_and_contact_weighted_speed():
    j, p = sliding_motion()
    assert cleanup.clean_feet_details(j, p).blend_frames == 3            # 0.24 s at 12.5 fps
    assert cleanup.clean_feet_details(j, p, fps=100.0).blend_frames == 24
    speed = cleanup.foot_speeds(j, fps=12.5)
    np.testing.assert_allclose(cleanup.contact_weighted_speed(j, p), (p * speed).mean(axis=0))
    feet = j[:, list(FOOT_MMM_INDICES)]
    np.testing.assert_allclose(speed[5], np.linalg.norm(feet[6] - feet[4], axis=1) / 2 * 12.5)
    p[p < 0.5] = 0.0   # weight only the segment: its interior is still, its two end frames
    before = cleanup.contact_weighted_speed(j, p)   # see the fade (central differences)
    after = cleanup.contact_weighted_speed(cleanup.clean_feet(j, p), p)
    assert after[[0, 2]].max() < 0.2 * before[[0, 2]].min()
    assert after[[1, 3]].tolist() == before[[1, 3]].tolist() == [0.0, 0.0]


def test_a_toe_held_across_two_heel_stances_keeps_every_bone():
    # The generated foot glides 60 mm/frame for 40 frames while the head keeps the toe in
    # contact throughout and the heel twice (frames 2-8 and 30-36): the two heel pins lie
    # ~1.7 m apart, so no rigid foot meets the one toe pin and both. The toe pairs with the
    # first heel stance only; where the second's pins are farther apart than a foot
    # (MAX_FOOT_STRETCH), the foot keeps its raw length and is only fitted between them.
    j, p = sliding_motion(T=40, body_step=60.0, slide=0.0, seg=(0, 40))
    p[:, 0] = 0.1
    p[2:9, 0] = p[30:37, 0] = 0.9
    res = cleanup.clean_feet_details(j, p, blend_frames=2)
    assert res.segments[0] == ((2, 9), (30, 37)) and res.segments[2] == ((0, 40),)
    got, want = bone_lengths(res.joints), bone_lengths(j)
    heel_toe = MMM_BONES.index((14, 15))
    others = [i for i in range(len(MMM_BONES)) if i != heel_toe]
    np.testing.assert_allclose(got[:, others], want[:, others], rtol=1e-9)
    ratio = got[:, heel_toe] / want[:, heel_toe]
    assert np.abs(ratio - 1).max() <= 0.1 + 1e-9
    # the second stance's frames keep the raw length exactly (its pins are a stride apart)
    np.testing.assert_allclose(ratio[31:36], 1.0, rtol=1e-9)


# ----------------------------------------------------------------- the least sliding of the tries

def fast_body_two_stances(step=120.0, T=40):
    """The body (and both feet with it) moves ``step`` mm per frame along +z; the left heel
    and toe are predicted in contact on frames 10-11 and 28-29, with p = 0.3 between (a
    blurred prediction): the soft rules bridge the two into one stance of 20 frames that the
    leg cannot hold while the hip travels 2.4 m."""
    j = np.repeat(bent_pose()[None], T, axis=0)
    j[:, :, 2] += step * np.arange(T, dtype=np.float64)[:, None]
    p = np.full((T, 4), 0.1)
    p[10:12, [0, 2]] = p[28:30, [0, 2]] = 0.9
    p[12:28, [0, 2]] = 0.3
    return j, p


def test_soft_rules_that_slide_more_are_dropped_for_the_motion():
    j, p = fast_body_two_stances()
    args = (j, p, j.dtype, 0.5, 3, cleanup.MAX_DROP, 1)
    soft, hard = cleanup._clean(*args, 0.2), cleanup._clean(*args, None)
    slide = lambda x: cleanup.contact_weighted_speed(x, p).sum()  # noqa: E731
    assert soft.segments[0] == ((10, 30),) and hard.segments[0] == ((10, 12), (28, 30))
    assert slide(hard.joints) < slide(soft.joints)
    res = cleanup.clean_feet_details(j, p)
    assert not res.soft and not res.kept_raw and res.segments == hard.segments
    assert np.array_equal(res.joints, hard.joints)
    assert np.array_equal(cleanup.clean_feet(j, p), cleanup.clean_feet(j, p, soft_threshold=None))
    # At a walking pace the bridged stance is held and slides less: the soft rules stay.
    j, p = fast_body_two_stances(step=8.0)
    res = cleanup.clean_feet_details(j, p)
    assert res.soft and res.segments[0] == ((10, 30),)
    assert slide(res.joints) < slide(cleanup.clean_feet(j, p, soft_threshold=None))


def test_a_motion_every_try_would_slide_more_comes_back_unchanged(monkeypatch):
    j, p = sliding_motion()
    j32 = j.astype(np.float32)
    real = cleanup._clean

    def shaky(raw, p, *args):  # a clean-up that adds 5 mm of jitter to every joint
        res = real(raw, p, *args)
        jitter = 5.0 * np.where(np.arange(len(raw)) % 2, 1.0, -1.0)[:, None, None]
        return cleanup.FootCleanup(**{**res.__dict__, "joints": (raw + jitter).astype(res.joints.dtype)})

    monkeypatch.setattr(cleanup, "_clean", shaky)
    for soft in (0.2, None):
        res = cleanup.clean_feet_details(j32, p, soft_threshold=soft)
        assert res.kept_raw and res.segments == ((),) * 4 and not res.weights.any()
        assert res.joints.dtype == np.float32 and np.array_equal(res.joints, j32)
        assert res.joints is not j32
        # nothing held, in the shapes of a try's answer
        assert res.soft is (soft is not None)
        assert res.weights.shape == (len(j), 4) and res.unreachable.shape == (len(j), 2)
        assert res.pelvis_drop.shape == (len(j),)
        np.testing.assert_array_equal(res.targets, j32[:, list(FOOT_MMM_INDICES)])


def test_cleanup_effect_scales_with_the_slide_and_sees_bone_changes():
    """cleanup_effect: the body sliding 0.25x as fast -> slide_ratio 0.25, bones unchanged;
    every joint 1.1x farther from the origin -> speeds and bones 1.1x; no contact -> nan."""
    j, p = sliding_motion()
    body = np.repeat(bent_pose()[None], len(j), axis=0)
    t = np.arange(len(j), dtype=np.float64)[:, None]
    raw, slow = body.copy(), body.copy()
    raw[..., 0] += 12.0 * t
    slow[..., 0] += 3.0 * t
    eff = cleanup.cleanup_effect(raw, slow, p)
    assert eff["slide_ratio"] == pytest.approx(0.25, abs=1e-12) and eff["bone_change"] == pytest.approx(0, abs=1e-12)
    eff = cleanup.cleanup_effect(j, 1.1 * j, p)
    assert eff["slide_ratio"] == pytest.approx(1.1, abs=1e-12) and eff["bone_change"] == pytest.approx(0.1, abs=1e-12)
    np.testing.assert_allclose(cleanup.median_bone_lengths(j), np.median(bone_lengths(j), axis=0), rtol=0, atol=0)
    assert np.isnan(cleanup.cleanup_effect(j, j, np.zeros_like(p))["slide_ratio"])
    # floor=True adds the raw motion's floor over its own slide (nan likewise), nothing else
    eff = cleanup.cleanup_effect(raw, slow, p, floor=True)
    assert set(eff) == {"slide_ratio", "bone_change", "floor_ratio", "grounded_floor_ratio"}
    assert eff["slide_ratio"] == pytest.approx(0.25)
    raw_slide = cleanup.contact_weighted_speed(raw, p).sum()
    assert eff["floor_ratio"] == cleanup.slide_floor(raw, p).sum() / raw_slide
    assert eff["grounded_floor_ratio"] == cleanup.slide_floor(raw, p, ceiling=True).sum() / raw_slide
    assert 0 <= eff["floor_ratio"] <= eff["grounded_floor_ratio"] < 1
    none = cleanup.cleanup_effect(j, j, np.zeros_like(p), floor=True)
    assert np.isnan(none["floor_ratio"]) and np.isnan(none["grounded_floor_ratio"])


# ---------------------------------------------------------------- edges a wrong version passed
FADE3 = 0.5 * (1 + np.cos(np.pi * np.array([1, 2, 3]) / 4))  # 0.8536, 0.5, 0.1464


def test_shoulder_reaches_frame_0():
    p = np.array([0.35, 0.9, 0.9, 0.05, 0.05])
    soft, runs = cleanup._shoulders(p, ((1, 3),), 0.5, 0.2)
    assert soft[0] == pytest.approx((0.35 - 0.2) / 0.3)  # 0.5
    assert runs == ()


def test_shoulder_continues_through_p_equal_soft_threshold():
    p = np.zeros(12)
    p[8:12] = 0.9
    p[7], p[6] = 0.2, 0.44       # 0.2 is "in [0.2, 0.5)": the shoulder goes on to frame 6
    soft, _ = cleanup._shoulders(p, ((8, 12),), 0.5, 0.2)
    assert soft[7] == 0.0
    assert soft[6] == pytest.approx(0.8)  # (0.44 - 0.2) / 0.3


def test_soft_shoulder_after_a_segment_is_used():
    pos = np.stack([np.arange(12) * 5.0, np.zeros(12), np.zeros(12)], axis=1)
    soft = np.zeros(12)
    soft[5], soft[6] = 0.5, 0.8
    off, w = cleanup.hold_corrections(pos, ((2, 5),), 0, soft=soft, margin=0)
    np.testing.assert_allclose(w, [0, 0, 1, 1, 1, 0.5, 0.8, 0, 0, 0, 0, 0])
    pin = np.array([15.0, 0.0, 0.0])  # median of x = 10, 15, 20
    np.testing.assert_allclose((pos + off)[5], 0.5 * pin + 0.5 * pos[5])   # x = 20
    np.testing.assert_allclose((pos + off)[6], 0.8 * pin + 0.2 * pos[6])   # x = 18


def test_a_neighbours_fade_never_moves_a_held_frame():
    pos = np.stack([np.arange(20) * 5.0, np.zeros(20), np.zeros(20)], axis=1)
    off, w = cleanup.hold_corrections(pos, ((2, 8), (10, 16)), 3)
    held = pos + off
    np.testing.assert_allclose(held[2:8], np.broadcast_to([22.5, 0, 0], (6, 3)))    # median 10..35
    np.testing.assert_allclose(held[10:16], np.broadcast_to([62.5, 0, 0], (6, 3)))  # median 50..75


def test_smooth_above_of_a_spike_is_a_raised_cosine_plateau():
    x = np.zeros(30)
    x[10] = 5.0
    y = cleanup.smooth_above(x, 3)
    # running max: 5 on frames 7..13; kernel 0.5(1 + cos(pi j / 4)), j = -3..3, sum 4
    k = np.array([0.1464466094, 0.5, 0.8535533906, 1.0, 0.8535533906, 0.5, 0.1464466094]) / 4
    want = np.zeros(30)
    want[4:17] = 5 * np.cumsum(k)[[0, 1, 2, 3, 4, 5, 6, 6, 6, 6, 6, 6, 6]]
    want[11:17] = want[9:3:-1]
    want[10] = 5.0
    np.testing.assert_allclose(y, want, atol=1e-9)
    assert y[9] == pytest.approx(5 * (1 - 0.1464466094 / 4))   # 4.81694


def test_held_heel_stays_on_its_pin_while_the_toe_fades_in():
    j, p = sliding_motion()
    p[:, 2] = 0.1
    p[12:22, 2] = 0.9            # the toe lands 4 frames after the heel
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    heel = res.joints[:, 14]
    held = np.flatnonzero(res.weights[:, 0] >= 1)
    assert held.tolist() == list(range(7, 23))
    np.testing.assert_allclose(heel[held], np.broadcast_to(heel[15], (len(held), 3)), atol=1e-9)


def test_pelvis_cap_is_a_tenth_of_the_median_leg():
    j, p = sliding_motion(T=30, body_step=40.0, slide=0.0, seg=(5, 25))
    # frames 26..29 (outside the held segment and its fades): both legs 1.5x as long
    for hip in (11, 16):
        j[26:, hip + 1:hip + 5] = j[26:, hip, None] + 1.5 * (j[26:, hip + 1:hip + 5] - j[26:, hip, None])
    res = cleanup.clean_feet_details(j, p, blend_frames=2)
    far = res.unreachable[:, 0]
    assert far.any()
    leg = np.hypot(400.0, 90.0) * 2                       # thigh + shin of bent_pose: 820.5 mm
    np.testing.assert_allclose(res.pelvis_drop[far], 0.1 * leg * (1 - 1e-6), rtol=1e-3)


def test_each_joint_is_pinned_where_it_stood_by_its_own_contacts():
    """Heel: contact on frames 0-3 and 16-19, p 0.3 between (bridged into one stance) while the
    raw foot is lifted 250 mm on frames 4-15; toe: contact only on frames 24-29, foot at rest.
    The heel's pin comes from the heel's own contact frames: y = 30 mm (bent_pose), not the
    median of the bridged frames (280 mm, in the air)."""
    T = 30
    j = np.repeat(bent_pose()[None], T, axis=0)
    up, mid = np.array([0.0, 250.0, 0.0]), slice(4, 16)
    j[mid, 12], j[mid, 13], _ = two_bone_ik(j[mid, 11], j[mid, 12], j[mid, 13], j[mid, 13] + up,
                                           pole_hint=j[mid, 15] - j[mid, 14])
    j[mid, 14] += up
    j[mid, 15] += up
    p = np.full((T, 4), 0.02)
    p[0:4, 0] = p[16:20, 0] = 0.9
    p[4:16, 0] = 0.3
    p[24:30, 2] = 0.9
    res = cleanup.clean_feet_details(j, p)
    assert res.soft and res.segments[0] == ((0, 20),) and res.segments[2] == ((24, 30),)
    np.testing.assert_allclose(res.joints[0:20, 14], np.broadcast_to(j[0, 14], (20, 3)), atol=1e-6)


def test_bone_change_sees_shrunk_bones():
    j, p = sliding_motion()
    assert cleanup.cleanup_effect(j, 0.9 * j, p)["bone_change"] == pytest.approx(0.1, abs=1e-12)


def _two_frame_glide(D):
    j = np.repeat(bent_pose()[None], 2, axis=0)
    j[1, :, 2] += D
    return j


def test_slide_floor_of_two_frames_far_apart():
    """Hips 3000 mm apart: each heel ball has radius 820.5 + 70.71 (thigh + shin + ankle-heel),
    so the heel moves at least 3000 - 2 * 891.2 mm; both frames' gradient is that step:
    floor = 2 * step * 12.5 / 2 (fps / T)."""
    D = 3000.0
    j = _two_frame_glide(D)
    p = np.zeros((2, 4))
    p[:, 0] = 1.0
    R = 2 * np.hypot(400.0, 90.0) + np.hypot(50.0, 50.0)
    expect = 2 * (D - 2 * R) * 12.5 / 2
    got = cleanup.slide_floor(j, p)
    assert got[0] == pytest.approx(expect, rel=1e-3)
    assert got[1:].tolist() == [0.0, 0.0, 0.0]


def _raised_then_lowered():
    """Straight vertical left leg, heel right under the ankle (at full reach of the hip):
    frame 0 the whole body 100 mm up (heel at y 130), frame 1 at rest (heel at y 30)."""
    j = np.repeat(bent_pose()[None], 2, axis=0)
    for t in range(2):
        j[t, 12] = [-100, 480, 0]
        j[t, 13] = [-100, 80, 0]
        j[t, 14] = [-100, 30, 0]
        j[t, 15] = [-100, 20, 120]
    j[0, :, 1] += 100.0
    return j


@pytest.mark.parametrize("p0", [0.5, 0.9])
def test_C23_grounded_floor_lets_the_foot_stay_at_its_stance_height(p0):
    j = _raised_then_lowered()
    p = np.zeros((2, 4))
    p[0, 0], p[1, 0] = p0, 0.1   # frame 0 (heel at 130 mm) is the stance; a held heel never moves
    got = cleanup.slide_floor(j, p, max_drop=0.0, ceiling=True)
    assert got[0] == pytest.approx(0.0, abs=1e-6)


def test_default_blend_rounds():
    j, p = sliding_motion()
    assert cleanup.clean_feet_details(j, p, fps=20.0).blend_frames == 5   # round(4.8)


def test_pelvis_drop_rises_over_the_whole_blend_window():
    j, p = sliding_motion(body_step=18.0, slide=0.0)
    for t in range(len(j)):
        j[t, 12] = 0.5 * (j[t, 11] + j[t, 13]) + [0, 0, 5.0]
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    d = res.pelvis_drop
    # smoothing with half-width 3: raised-cosine weights / 4, the largest 1/4 of any rise
    assert np.abs(np.diff(d)).max() <= 0.25 * d.max() + 1e-9


def test_too_near_target_is_unreachable():
    hip = np.zeros((1, 3))
    knee = np.array([[0.0, -300.0, 50.0]])
    ankle = knee + [[0.0, -100.0, 0.0]]           # thigh 304.1, shin 100: fold limit 204.1
    target = np.array([[0.0, -50.0, 0.0]])
    k, a, bad = two_bone_ik(hip, knee, ankle, target)
    assert bad.tolist() == [True]
    np.testing.assert_allclose(a[0], [0.0, -(np.hypot(300, 50) - 100), 0.0], atol=1e-9)


def test_knee_behind_the_hip_when_the_shin_is_longer():
    hip = np.zeros((1, 3))
    knee = np.array([[0.0, -60.0, 80.0]])          # thigh 100
    ankle = knee + [[0.0, -300.0, 0.0]]            # shin 300
    target = np.array([[0.0, -250.0, 0.0]])        # x = (100^2 - 300^2 + 250^2) / 500 = -35
    k, a, bad = two_bone_ik(hip, knee, ankle, target)
    assert not bad[0]
    np.testing.assert_allclose(a[0], target[0], atol=1e-9)
    np.testing.assert_allclose(k[0], [0.0, 35.0, np.sqrt(100**2 - 35**2)], atol=1e-9)


def test_pins_15_percent_apart_keep_the_raw_foot_length():
    heel, toe = np.array([[0.0, 30.0, -50.0]]), np.array([[0.0, 20.0, 120.0]])
    ankle = np.array([[0.0, 90.0, 0.0]])
    a, h, t = place_foot(ankle, heel, toe, heel, heel + 1.15 * (toe - heel), np.array([1e9]),
                         np.array([1e9]), both_held=np.array([1.0]))
    assert np.linalg.norm(t - h) == pytest.approx(np.hypot(10.0, 170.0), rel=1e-9)


def test_straight_leg_along_x_bends_perpendicular():
    hip = np.zeros((1, 3))
    knee, ankle = np.array([[300.0, 0, 0]]), np.array([[600.0, 0, 0]])
    target = np.array([[500.0, 0, 0]])
    k, a, bad = two_bone_ik(hip, knee, ankle, target)
    np.testing.assert_allclose(a[0], target[0], atol=1e-9)
    assert np.linalg.norm(k[0]) == pytest.approx(300.0, rel=1e-12)
    assert np.linalg.norm(a[0] - k[0]) == pytest.approx(300.0, rel=1e-12)
    assert k[0, 0] == pytest.approx(250.0) and np.hypot(k[0, 1], k[0, 2]) == pytest.approx(np.sqrt(300**2 - 250**2))


# ---------------------------------------------------------------- edges a wrong version passed (cleanup, round 2)
LEG = 2 * np.hypot(400.0, 90.0)          # thigh + shin of bent_pose: 820.5 mm


def line(T):
    return np.stack([np.arange(T) * 5.0, np.zeros(T), np.zeros(T)], axis=1)


# ----------------------------------------------------------------- soft shoulders

def test_N02_shoulder_after_a_segment_starts_on_its_first_free_frame():
    p = np.array([0.05, 0.9, 0.9, 0.35, 0.44, 0.05])
    soft, runs = cleanup._shoulders(p, ((1, 3),), 0.5, 0.2)
    np.testing.assert_allclose(soft, [0, 0, 0, 0.5, 0.8, 0])   # (0.35 - 0.2) / 0.3, (0.44 - 0.2) / 0.3
    assert runs == ()


def test_N05_soft_shoulder_before_a_segment_outweighs_a_weaker_fade():
    pos = line(12)
    soft = np.zeros(12)
    soft[3], soft[4] = 0.8, 0.5          # the two frames before segment 5..8
    off, w = cleanup.hold_corrections(pos, ((5, 8),), 0, soft=soft, margin=0)
    np.testing.assert_allclose(w, [0, 0, 0, 0.8, 0.5, 1, 1, 1, 0, 0, 0, 0])
    pin = np.array([30.0, 0, 0])         # median of x = 25, 30, 35
    np.testing.assert_allclose((pos + off)[3], 0.8 * pin + 0.2 * pos[3])
    np.testing.assert_allclose((pos + off)[4], 0.5 * pin + 0.5 * pos[4])


def test_N06_a_segments_shoulder_stops_at_the_next_segment():
    pos = line(16)
    soft = np.zeros(16)
    soft[12] = 0.6                       # after the second segment only
    off, w = cleanup.hold_corrections(pos, ((2, 5), (8, 11)), 0, soft=soft, margin=0)
    assert w[12] == pytest.approx(0.6)
    pin2 = np.array([45.0, 0, 0])        # median of x = 40, 45, 50
    np.testing.assert_allclose((pos + off)[12], 0.6 * pin2 + 0.4 * pos[12])


def test_N08_hold_corrections_reach_counts_only_the_segments_frames():
    pos = line(10)
    centres = np.zeros((10, 3))
    centres[:, 1] = 800.0
    radii = np.full(10, 820.0)           # disc of radius 182.2 around x = 0 at y = 0
    centres[0, 0] = 2000.0               # frame 0 (outside the segment) is far away
    off, w = cleanup.hold_corrections(pos, ((3, 6),), 0, reach=(centres, radii))
    np.testing.assert_allclose((pos + off)[3:6], np.broadcast_to([20.0, 0, 0], (3, 3)))  # median, in reach


# ----------------------------------------------------------------- input checks

def test_N09_non_finite_probabilities_are_refused():
    j, p = sliding_motion(T=10, seg=(2, 6))
    for bad in (np.nan, np.inf):
        q = p.copy()
        q[4, 1] = bad
        with pytest.raises(ValueError, match="finite"):
            cleanup.clean_feet(j, q)


def test_N10_fps_must_be_positive():
    j, p = sliding_motion(T=10, seg=(2, 6))
    for fps in (0.0, np.nan):
        with pytest.raises(ValueError, match="fps"):
            cleanup.clean_feet(j, p, fps=fps)


def test_N12_nan_max_drop_is_refused():
    j, p = sliding_motion(T=10, seg=(2, 6))
    with pytest.raises(ValueError, match="max_drop"):
        cleanup.clean_feet(j, p, max_drop=np.nan)


def test_N13_margin_0_holds_only_the_segment():
    j, p = sliding_motion()
    res = cleanup.clean_feet_details(j, p, blend_frames=3, margin=0)
    np.testing.assert_array_equal(res.weights[8:22, 0], 1.0)
    np.testing.assert_allclose(res.weights[4:8, 0], [0, *FADE3[::-1]])
    np.testing.assert_allclose(res.weights[22:26, 0], [*FADE3, 0])


def test_N28_foot_speed_of_one_frame_is_zero():
    j, _ = sliding_motion(T=1, seg=(0, 1))
    assert cleanup.foot_speeds(j).tolist() == [[0.0] * 4]


# ----------------------------------------------------------------- pins

def test_N14_segments_that_only_touch_are_not_paired():
    T = 12
    heel = line(T)
    toe = heel + [0.0, 0.0, 100.0]
    hp, tp = cleanup.foot_pins(heel, toe, ((0, 6),), ((6, 12),))
    np.testing.assert_allclose(hp[0], [12.5, 0, 0])     # median of x = 0..25
    np.testing.assert_allclose(tp[0], [42.5, 0, 100])   # median of x = 30..55


def test_N15_a_shared_stance_pair_is_the_nearest_rigid_pair():
    # Heel over frames 0-9 (median x 4.5), toe over 5-14 (median x 9.5), foot 100 mm along z:
    # the least-squares rigid pair straddles the midpoint x = 7.
    T = 15
    heel = np.stack([np.arange(T, dtype=float), np.zeros(T), np.zeros(T)], axis=1)
    toe = heel + [0.0, 0.0, 100.0]
    hp, tp = cleanup.foot_pins(heel, toe, ((0, 10),), ((5, 15),))
    np.testing.assert_allclose(hp[0], [7.0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(tp[0], [7.0, 0, 100.0], atol=1e-12)


def test_N34_a_toe_held_across_two_heel_stances_keeps_the_foot_rigid_in_both():
    # The foot rolls about a still toe (heel 100 mm behind it, turning by 0.1 rad a frame);
    # the heel is held on frames 0-3 and 8-11, the toe on 2-9: two links through one toe
    # segment. Each linked pair must sit at the foot's offset over its own shared frames (the
    # per-coordinate median there, at the motion's median length: 100 mm), and the chain as a
    # whole at the least-squares translation: the pins' residuals from their medians sum to 0.
    T = 12
    theta = 0.1 * np.arange(T)
    toe = np.tile([0.0, 30.0, 0.0], (T, 1))
    heel = toe - 100.0 * np.stack([np.cos(theta), np.zeros(T), np.sin(theta)], axis=1)
    hs, ts = ((0, 4), (8, 12)), ((2, 10),)
    hp, tp = cleanup.foot_pins(heel, toe, hs, ts)

    def offset(lo, hi):
        v = np.median(toe[lo:hi] - heel[lo:hi], axis=0)
        return 100.0 * v / np.linalg.norm(v)

    np.testing.assert_allclose(tp[0] - hp[0], offset(2, 4), atol=1e-9)
    np.testing.assert_allclose(tp[0] - hp[1], offset(8, 10), atol=1e-9)
    medians = [np.median(heel[a:b], axis=0) for a, b in hs] + [np.median(toe[2:10], axis=0)]
    residual = sum(q - m for q, m in zip([*hp, *tp], medians))
    np.testing.assert_allclose(residual, 0.0, atol=1e-9)


def test_N35_both_held_frames_keep_the_foot_length_when_the_heel_lands_twice():
    # The left foot slides as in sliding_motion; its toe is held over frames 6-24, its heel
    # only over 6-11 and 18-24 (lifted in between: p 0.1, below the soft threshold). On every
    # frame where both are held the cleaned heel-toe distance is the raw motion's median,
    # in both heel stances, while the toe stays at one place over its whole segment (a
    # rigid foot meeting only the first heel stance's pins had to drag it in the second);
    # the median bone length is kept.
    j, p = sliding_motion(seg=(6, 25))
    p[12:18, 0] = 0.1
    res = cleanup.clean_feet_details(j, p, blend_frames=2)
    assert not res.kept_raw and len(res.segments[0]) == 2 and len(res.segments[2]) == 1
    both = (res.weights[:, 0] >= 1.0) & (res.weights[:, 2] >= 1.0)
    assert both[7:11].all() and both[19:24].all()
    length = np.median(np.linalg.norm(j[:, 15] - j[:, 14], axis=-1))
    got = np.linalg.norm(res.joints[both, 15] - res.joints[both, 14], axis=-1)
    np.testing.assert_allclose(got, length, rtol=1e-9)
    held_toe = res.joints[res.weights[:, 2] >= 1.0, 15]
    assert len(held_toe) >= 19
    np.testing.assert_allclose(held_toe, np.broadcast_to(held_toe[0], held_toe.shape), atol=1e-9)
    for a, b in res.segments[0]:
        heel = res.joints[a:b, 14]
        np.testing.assert_allclose(heel, np.broadcast_to(heel[0], heel.shape), atol=1e-9)
    assert cleanup.cleanup_effect(j, res.joints, p)["bone_change"] < 1e-9


def test_N16_a_stance_is_moved_into_reach_as_one_rigid_foot():
    # Heel held on frames 0-5, toe on 3-8 (shared 3-5), foot standing still 100 mm long
    # along z. The hip centre for the toe runs off along +x on frames 6-8: only the toe's
    # own frames need the pins moved, but heel and toe move together.
    T = 9
    heel = np.zeros((T, 3))
    toe = heel + [0.0, 0.0, 100.0]
    hc = np.zeros((T, 3))
    hc[:, 1] = 800.0
    tc = hc + [0.0, 0.0, 100.0]
    tc[6:, 0] = 300.0                      # toe must come within 182.2 mm of x = 300
    radii = np.full(T, 820.0)
    hp, tp = cleanup.foot_pins(heel, toe, ((0, 6),), ((3, 9),), (hc, tc, radii))
    np.testing.assert_allclose(tp[0] - hp[0], [0.0, 0.0, 100.0], atol=1e-9)   # rigid
    disc = np.sqrt(820.0 ** 2 - 800.0 ** 2)
    assert hp[0][0] == pytest.approx(300.0 - disc, rel=1e-9)  # the least move: to the disc's edge
    assert hp[0][1] == 0.0 and hp[0][2] == pytest.approx(0.0, abs=1e-9)


def test_N18_frames_at_exactly_the_threshold_count_for_the_pin():
    # The left heel alone is held over frames 8-21; p is 0.5 (contact) on 8-14, 0.9 on 15-21:
    # every frame of the segment is a contact frame, the pin is their median.
    j, p = sliding_motion()
    p[:, 2] = 0.0
    p[8:15, 0] = 0.5
    res = cleanup.clean_feet_details(j, p, blend_frames=2)
    heel = res.joints[8:22, 14]
    np.testing.assert_allclose(heel, np.broadcast_to(np.median(j[8:22, 14], axis=0), heel.shape), atol=1e-9)


def test_N23_a_foot_held_at_heel_and_toe_turns_to_its_pins():
    # The raw left foot yaws +-15 degrees about its ankle while heel and toe are both held:
    # both stay on their pins, so the foot turns to them on every held frame.
    j, p = sliding_motion(slide=0.0)
    T = len(j)
    for t in range(T):
        a = np.radians(15.0) * np.sin(0.7 * t)
        c, s = np.cos(a), np.sin(a)
        rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        for k in (14, 15):
            j[t, k] = j[t, 13] + rot @ (j[t, k] - j[t, 13])
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    for k in (14, 15):
        np.testing.assert_allclose(res.joints[7:23, k], np.broadcast_to(res.joints[15, k], (16, 3)), atol=1e-6)


# ----------------------------------------------------------------- pelvis

def test_N19_drop_to_reach_is_zero_for_a_target_already_in_reach():
    hip = np.array([[0.0, 880.0, 0.0], [0.0, 880.0, 0.0]])
    target = np.array([[0.0, 80.0, 0.0], [600.0, 80.0, 0.0]])
    got = cleanup.drop_to_reach(hip, target, np.array([820.0, 820.0]))
    assert got[0] == 0.0                                          # 800 mm below, reach 820
    assert got[1] == pytest.approx(800.0 - np.sqrt(820.0 ** 2 - 600.0 ** 2))


def test_N20_smooth_above_extends_a_drop_at_the_first_frame_flat():
    x = np.zeros(12)
    x[0] = 5.0
    y = cleanup.smooth_above(x, 3)
    # running max 5 on frames 0..3 (and before the motion, by its first value): frame t sees
    # the kernel's weights for offsets j with t + j <= 3
    k = 0.5 * (1 + np.cos(np.pi * np.arange(-3, 4) / 4))
    k /= k.sum()
    want = np.array([5 * k[:7 - t].sum() if t < 7 else 0.0 for t in range(12)])
    np.testing.assert_allclose(y, want, atol=1e-12)
    assert y[1] == pytest.approx(5 * (1 - k[6]))


def test_N21_the_pelvis_comes_down_for_the_leg_that_needs_it_most():
    # As test_out_of_reach_foot_is_reached_by_lowering_the_pelvis, and the right heel is
    # also held on frames 14-16 (in easy reach): the left leg's need still sets the drop.
    j, p = sliding_motion(body_step=18.0, slide=0.0)
    for t in range(len(j)):
        j[t, 12] = 0.5 * (j[t, 11] + j[t, 13]) + [0, 0, 5.0]
    p[14:17, 1] = 0.9
    res = cleanup.clean_feet_details(j, p, blend_frames=3)
    assert res.pelvis_drop.max() > 0 and not res.unreachable.any()
    out = res.joints
    reach = np.linalg.norm(j[:, 12] - j[:, 11], axis=1) + np.linalg.norm(j[:, 13] - j[:, 12], axis=1)
    need = cleanup.drop_to_reach(j[8:22, 11], out[8:22, 13], reach[8:22] * (1 - 1e-6))
    assert (res.pelvis_drop[8:22] >= need - 1e-9).all()


def test_N22_max_drop_none_lowers_the_pelvis_past_the_cap():
    # The hip runs 760 mm past a foot held 20 frames: the 10 % cap leaves it out of reach
    # (test_unreachable_pin_extends_the_leg_towards_it_without_nan); without a cap it reaches.
    j, p = sliding_motion(T=30, body_step=40.0, slide=0.0, seg=(5, 25))
    res = cleanup.clean_feet_details(j, p, blend_frames=2, max_drop=None)
    assert not res.unreachable.any()
    assert res.pelvis_drop.max() > 0.1 * LEG


# ----------------------------------------------------------------- effect and floor

def test_N29_slide_ratio_does_not_depend_on_the_frame_rate():
    body = np.repeat(bent_pose()[None], 30, axis=0)
    t = np.arange(30, dtype=np.float64)[:, None]
    raw, slow = body.copy(), body.copy()
    raw[..., 0] += 12.0 * t
    slow[..., 0] += 3.0 * t
    p = np.full((30, 4), 0.9)
    assert cleanup.cleanup_effect(raw, slow, p, fps=25.0)["slide_ratio"] == pytest.approx(0.25, abs=1e-12)


R_HEEL = LEG + np.hypot(50.0, 50.0)      # thigh + shin + ankle-heel


def test_N30_floor_ratio_does_not_depend_on_the_frame_rate():
    # Hips 3000 mm apart, the heel weighted: it moves at least 3000 - 2 R of its 3000 mm.
    D = 3000.0
    j = _two_frame_glide(D)
    p = np.zeros((2, 4))
    p[:, 0] = 1.0
    eff = cleanup.cleanup_effect(j, j, p, fps=25.0, floor=True)
    assert eff["floor_ratio"] == pytest.approx((D - 2 * R_HEEL) / D, rel=1e-3)


def test_N31_max_shift_is_a_fraction_of_the_leg():
    # Each hip may also move 0.1 leg (82 mm) along the ground: the heel's balls come 2 x 82
    # mm closer, floor = 2 (D - 2 (R + 0.1 leg)) 12.5 / 2.
    D = 3000.0
    j = _two_frame_glide(D)
    p = np.zeros((2, 4))
    p[:, 0] = 1.0
    got = cleanup.slide_floor(j, p, max_shift=0.1)
    assert got[0] == pytest.approx((D - 2 * (R_HEEL + 0.1 * LEG)) * 12.5, rel=1e-3)


def test_N33_reachable_pin_meets_two_discs_that_one_projection_misses():
    centres = np.array([[0.0, 800.0, 0.0], [300.0, 800.0, 0.0]])
    radii = np.full(2, np.hypot(800.0, 200.0))      # discs of radius 200 at y = 0
    moved = cleanup.reachable_pin(np.array([150.0, 0.0, 300.0]), centres, radii)
    assert moved[1] == 0.0
    for c in centres:
        assert np.hypot(moved[0] - c[0], moved[2] - c[2]) <= 200.0 * (1 + 1e-6)


# ----------------------------------------------------------------- ik

@pytest.mark.parametrize("along", [2, 0])
def test_K11_a_foot_turned_right_round_keeps_its_ankle_above(along):
    # Targets swap heel and toe: a half turn about the vertical, the ankle stays 50 mm up
    # and 30 mm towards the (new) toe.
    fwd = np.zeros(3)
    fwd[along] = 1.0
    heel = np.zeros((1, 3))
    toe = 100.0 * fwd[None]
    ankle = (30.0 * fwd + [0.0, 50.0, 0.0])[None]
    a, h, t = place_foot(ankle, heel, toe, toe, heel, np.ones(1), np.ones(1))
    np.testing.assert_allclose(h, toe, atol=1e-9)
    np.testing.assert_allclose(t, heel, atol=1e-9)
    np.testing.assert_allclose(a[0], 70.0 * fwd + [0.0, 50.0, 0.0], atol=1e-9)


def test_K12_only_the_hints_direction_across_the_leg_matters():
    hip = np.zeros((1, 3))
    knee = np.array([[10.0, -300.0, 0.0]])       # 10 mm bend along x: under a tenth of the thigh
    ankle = np.array([[0.0, -600.0, 0.0]])
    target = np.array([[0.0, -500.0, 0.0]])
    k1 = two_bone_ik(hip, knee, ankle, target, pole_hint=np.array([[0.0, 0.0, 1.0]]))[0]
    k2 = two_bone_ik(hip, knee, ankle, target, pole_hint=np.array([[0.0, -5.0, 1.0]]))[0]
    np.testing.assert_allclose(k2, k1, atol=1e-9)
    l1 = np.hypot(10.0, 300.0)
    # bend = raw offset (10, 0, 0) + (0.1 l1 - 10) * z; knee at 250 down the axis, r across it
    bend = np.array([10.0, 0.0, 0.1 * l1 - 10.0])
    r = np.sqrt(l1 ** 2 - 250.0 ** 2)
    np.testing.assert_allclose(k1[0], [0.0, -250.0, 0.0] + r * bend / np.linalg.norm(bend), atol=1e-9)


def test_K15_pins_closer_than_the_ankle_triangle_folds_keep_the_ankle_bones():
    # Ankle 5 mm above the line beyond the heel: sides 60.2 and 160.1 mm, so the heel-toe side
    # cannot be shorter than 99.88 mm; the pins are 95 mm apart (within MAX_FOOT_STRETCH).
    d = lambda x, y: float(np.linalg.norm(x - y))  # noqa: E731
    heel, toe = np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 100.0]])
    ankle = np.array([[0.0, 5.0, -60.0]])
    a, h, t = place_foot(ankle, heel, toe, heel, heel + [0.0, 0.0, 95.0], np.array([1e9]), np.array([1e9]),
                         both_held=np.array([1.0]))
    assert d(h, a) == pytest.approx(np.hypot(5.0, 60.0), rel=1e-9)
    assert d(a, t) == pytest.approx(np.hypot(5.0, 160.0), rel=1e-9)
    assert d(h, t) == pytest.approx(np.hypot(5.0, 160.0) - np.hypot(5.0, 60.0), rel=1e-8)


# ----------------------------------------------------------------- edge cases from mutation testing (2026-12-25)
# Each fails on a wrong version of cleanup.py that every test above passed.

@pytest.mark.parametrize("max_drop", [0.0, 0.1, None])
def test_M01_the_grounded_floor_lets_the_pelvis_down_by_max_drop_legs(max_drop):
    # Hips 3000 mm apart, the heel weighted and kept at its height (30 mm, 850 mm under the
    # hip): lowered by m legs, the hip reaches it within sqrt(R^2 - (850 - m L)^2) along the
    # ground (no cap: down to the heel's height, a reach of R).
    j = _two_frame_glide(3000.0)
    p = np.zeros((2, 4))
    p[:, 0] = 1.0
    gap = max(850.0 - (10.0 if max_drop is None else max_drop) * LEG, 0.0)
    disc = np.sqrt(R_HEEL ** 2 - gap ** 2)
    got = cleanup.slide_floor(j, p, max_drop=max_drop, ceiling=True)
    assert got[0] == pytest.approx(2 * (3000.0 - 2 * disc) * 12.5 / 2, rel=1e-6)


def test_M02_an_unlinked_stance_is_moved_into_reach_too():
    # A heel held on frames 0-5 with no toe contact at all: it is linked to no other segment,
    # and must still be moved to where every frame's hip reaches it.
    T = 6
    heel, toe = np.zeros((T, 3)), np.zeros((T, 3)) + [0.0, 0.0, 100.0]
    hc = np.zeros((T, 3))
    hc[:, 1] = 800.0
    hc[3:, 0] = 300.0
    hp, tp = cleanup.foot_pins(heel, toe, ((0, T),), (), (hc, hc + [0.0, 0.0, 100.0], np.full(T, 820.0)))
    assert tp == []
    disc = np.sqrt(820.0 ** 2 - 800.0 ** 2)
    assert hp[0][0] == pytest.approx(300.0 - disc, rel=1e-9) and hp[0][1] == 0.0


def test_M05_toe_only_contact_pins_the_toe():
    j, p = sliding_motion()
    p[:, 0] = 0.0                                      # only the toe is held
    res = cleanup.clean_feet_details(j, p, blend_frames=2)
    toe = res.joints[8:22, 15]
    np.testing.assert_allclose(toe, np.broadcast_to(np.median(j[8:22, 15], axis=0), toe.shape), atol=1e-9)
    np.testing.assert_allclose(bone_lengths(res.joints), bone_lengths(j), rtol=1e-9)


def test_M06_drop_to_reach_of_a_target_beyond_the_reach_along_the_ground_is_the_hips_height():
    hip, target = np.array([[0.0, 900.0, 0.0]]), np.array([[1000.0, 50.0, 0.0]])
    assert cleanup.drop_to_reach(hip, target, np.array([800.0]))[0] == pytest.approx(850.0, abs=1e-12)


def test_M07_a_pin_above_every_ball_goes_straight_over_the_centre():
    # At the pin's height the ball is out of reach (no disc): the nearest point is above its centre.
    moved = cleanup.reachable_pin(np.array([300.0, 0.0, 0.0]), np.array([[0.0, 900.0, 50.0]]),
                                  np.array([800.0]))
    np.testing.assert_allclose(moved, [0.0, 0.0, 50.0], atol=1e-9)


def test_M08_a_soft_threshold_at_the_threshold_is_no_soft_rule():
    j, p = sliding_motion()
    p[5:8, [0, 2]] = 0.4
    weights, runs = cleanup._shoulders(p[:, 0], ((8, 22),), 0.5, 0.5)
    assert not weights.any() and runs == ()
    np.testing.assert_array_equal(cleanup.clean_feet(j, p, soft_threshold=0.5),
                                  cleanup.clean_feet(j, p, soft_threshold=None))


def test_M09_a_one_frame_motion_is_accepted_and_comes_back_as_it_was():
    j, p = sliding_motion()
    out = cleanup.clean_feet(j[:1], p[8:9])          # held at the median of its one frame
    np.testing.assert_allclose(out, j[:1], rtol=0, atol=1e-9)


def test_M10_smooth_above_with_a_half_width_of_one_spreads_over_three_frames():
    x = np.zeros(7)
    x[3] = 1.0
    out = cleanup.smooth_above(x, 1)
    kernel = 0.5 * (1 + np.cos(np.pi * np.arange(-1, 2) / 2))   # 0.5, 1, 0.5
    want = np.convolve(np.array([0, 0, 1, 1, 1, 0, 0.0]), kernel / kernel.sum(), mode="same")
    np.testing.assert_allclose(out, np.maximum(want, x), atol=1e-12)
    assert out[1] > 0 and out[0] == 0


def test_M11_max_drop_zero_is_allowed_and_keeps_the_pelvis_up():
    j, p = sliding_motion(T=30, body_step=40.0, slide=0.0, seg=(5, 25))
    res = cleanup.clean_feet_details(j, p, max_drop=0.0)
    assert not res.pelvis_drop.any() and res.unreachable.any()
    np.testing.assert_array_equal(res.joints[:, list(UPPER)], j[:, list(UPPER)])


def test_M12_a_first_segments_soft_shoulder_reaches_frame_0():
    pos = np.zeros((12, 3))
    pos[:, 0] = np.arange(12.0)
    soft = np.zeros(12)
    soft[:3] = 0.5
    off, w = cleanup.hold_corrections(pos, ((3, 6),), 0, soft=soft)
    np.testing.assert_allclose(w[:3], 0.5)
