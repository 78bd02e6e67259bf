"""The fitted foot clean-up (contactprep.footfit) on constructed motions with known answers."""
import numpy as np
import pytest
import torch

from contactprep import cleanup, footfit

from test_cleanup import LEFT_LEG, RIGHT_LEG, UPPER, bent_pose, bone_lengths, sliding_motion
from test_symmetry import walk

torch.set_num_threads(1)

HEEL_TOE_LEFT = [0, 2]  # FOOT_JOINTS channels of the left heel and toe


def weighted(j, p):
    """The objective's own slide: p below 0.2 weighs 0 (the fit leaves those frames alone)."""
    return cleanup.contact_weighted_speed(j, np.where(p >= 0.2, p, 0.0)).sum()


@pytest.fixture(scope="module")
def slid():
    j, p = sliding_motion()
    return j, p, footfit.fit_feet(j, p)


def test_a_sliding_planted_foot_is_held(slid):
    j, p, out = slid
    raw_speed = cleanup.foot_speeds(j)[9:21][:, HEEL_TOE_LEFT]
    speed = cleanup.foot_speeds(out)[9:21][:, HEEL_TOE_LEFT]  # interior of the stance
    assert raw_speed.min() > 120  # 6 mm a frame at 12.5 fps, and the height's wobble
    assert speed.max() < 0.1 * raw_speed.min()
    assert weighted(out, p) < 0.1 * weighted(j, p)
    # Held where it stood: within the raw stance's spread, not dragged off to one end.
    for joint in (14, 15):
        lo, hi = j[8:22, joint, 0].min(), j[8:22, joint, 0].max()
        assert lo < np.median(out[8:22, joint, 0]) < hi


def test_what_nothing_asks_to_move_is_untouched_bit_for_bit(slid):
    j, p, out = slid
    # The right foot's p (0.1) is below 0.2: a swing, never pulled; the stance is in reach,
    # so the pelvis stays up and the upper body (root and hips included) is the raw one.
    np.testing.assert_array_equal(out[:, RIGHT_LEG], j[:, RIGHT_LEG])
    np.testing.assert_array_equal(out[:, UPPER], j[:, UPPER])
    assert not np.array_equal(out[:, LEFT_LEG], j[:, LEFT_LEG])


def test_every_bone_keeps_its_length_on_every_frame():
    j, p = sliding_motion()
    rng = np.random.default_rng(3)
    j[:, LEFT_LEG] += rng.normal(0, 4.0, size=(len(j), 4, 3))  # per-frame lengths vary
    out = footfit.fit_feet(j, p)
    assert not np.allclose(out[:, LEFT_LEG], j[:, LEFT_LEG], atol=1.0)
    np.testing.assert_allclose(bone_lengths(out), bone_lengths(j), rtol=1e-9)


def far_stance(T=20, step=40.0):
    """The body moves ``step`` mm a frame along +z with both feet; the left foot is predicted
    planted throughout (p 0.9): 0.76 m of travel, beyond what the leg reaches from a fixed
    foot, so holding it asks the pelvis down."""
    j = np.repeat(bent_pose()[None], T, axis=0)
    j[:, :, 2] += step * np.arange(T, dtype=np.float64)[:, None]
    p = np.full((T, 4), 0.05)
    p[:, HEEL_TOE_LEFT] = 0.9
    return j, p


def test_a_stance_out_of_reach_lowers_the_pelvis_within_its_cap_and_keeps_the_path():
    j, p = far_stance()
    pinned = cleanup.clean_feet(j, p)
    out = footfit.fit_feet(j, p, start=pinned)
    drop = j[:, 0, 1] - out[:, 0, 1]
    hips, reach = cleanup._leg_reach(j, short=0.0)
    L = np.median(reach)
    assert drop.max() > 0.02 * L and drop.min() >= 0 and drop.max() <= cleanup.MAX_DROP * L + 1e-9
    # Everything above the legs comes straight down, rigidly: the root's ground path is kept.
    np.testing.assert_array_equal(out[:, UPPER][..., [0, 2]], j[:, UPPER][..., [0, 2]])
    np.testing.assert_allclose(out[:, UPPER, 1], j[:, UPPER, 1] - drop[:, None], rtol=0, atol=1e-9)
    # The ankle stays within thigh + shin of the lowered hip; the bones keep their lengths.
    for hip, ankle, side in ((11, 13, 0), (16, 18, 1)):
        assert (np.linalg.norm(out[:, ankle] - out[:, hip], axis=-1) <= reach[:, side] * (1 + 1e-9)).all()
    np.testing.assert_allclose(bone_lengths(out), bone_lengths(j), rtol=1e-9)
    # Held, with the pelvis down, not slid along with the body (1 mm/s of the raw 900; the
    # pinned clean-up, which picks one pin, leaves 229).
    assert weighted(out, p) < 0.01 * weighted(j, p)
    best = footfit.fit_clean(j, p)  # the better of the pinned clean-up and the fit from it
    assert weighted(best, p) <= min(weighted(pinned, p), weighted(out, p)) * (1 + 1e-12)


def test_a_start_with_the_pelvis_down_starts_the_drop_where_it_is():
    # The pinned clean-up of the far stance lowers the pelvis; the fit's start takes that drop
    # in legs (the variables' unit), capped, and zero steps keep it to the bit.
    j, p = far_stance()
    pinned = cleanup.clean_feet(j, p)
    L = float(np.median(cleanup._leg_reach(j, short=0.0)[1]))
    _, _, u = footfit._start(j, pinned, L, cleanup.MAX_DROP)
    drop = j[:, 0, 1] - pinned[:, 0, 1]
    assert drop.max() > 0.05 * L
    np.testing.assert_allclose(u * L, drop, rtol=0, atol=1e-9)
    _, _, capped = footfit._start(j, pinned, L, 0.05)
    np.testing.assert_allclose(capped, np.minimum(drop / L, 0.05), rtol=0, atol=1e-12)


@pytest.mark.parametrize("T, step", [(20, 40.0), (40, 20.0)])
def test_the_optimum_holds_a_far_stance_so_more_steps_do_not_slide_more(T, step):
    """The objective's optimum, not an optimiser stopped short, holds the stance: judged
    against the raw foot's own acceleration alone (none here: it glides), the corrections'
    bends once outweighed the sliding, and the foot slid more the longer the fit ran (184 ->
    219 mm/s of the raw 900 from 800 to 1600 steps)."""
    j, p = far_stance(T, step)
    pinned = cleanup.clean_feet(j, p)
    raw = weighted(j, p)
    left = [weighted(footfit.fit_feet(j, p, start=pinned, steps=s), p) for s in (800, 1600)]
    assert max(left) < 0.02 * raw
    assert left[1] <= left[0] + 0.002 * raw


def test_the_smoothness_scale_has_a_floor_in_legs_per_second_squared():
    j, p = far_stance()  # the raw feet move at one constant velocity: no bend of their own
    for fps in (12.5, 30.0):
        q = footfit._problem(j, p, None, cleanup.MAX_DROP, 0.2, fps)
        assert q["acc_ref"] == (footfit.ACC_FLOOR / fps ** 2) ** 2
    # A motion with bends of its own: below the floor at 12.5 fps, above it at 100 fps.
    q = footfit._problem(*sliding_motion(), None, cleanup.MAX_DROP, 0.2, 12.5)
    foot = q["foot"]
    own = ((foot[..., 2:, :] - 2 * foot[..., 1:-1, :] + foot[..., :-2, :]) ** 2).sum(-1).mean()
    assert own > 0
    assert q["acc_ref"] == (footfit.ACC_FLOOR / 12.5 ** 2) ** 2 > own
    q = footfit._problem(*sliding_motion(), None, cleanup.MAX_DROP, 0.2, 100.0)
    assert q["acc_ref"] == own > (footfit.ACC_FLOOR / 100.0 ** 2) ** 2
    for bad in (0.0, -12.5, np.inf, np.nan, None):
        with pytest.raises(ValueError, match="fps > 0"):
            footfit.fit_feet(j, p, fps=bad)


def test_the_frame_rate_reaches_the_fit_through_every_entry_point():
    j, p = far_stance()
    pin30 = cleanup.clean_feet(j, p, fps=30.0)
    at30 = footfit.fit_feet(j, p, start=pin30, fps=30.0, steps=200)
    assert not np.array_equal(at30, footfit.fit_feet(j, p, start=pin30, steps=200))
    np.testing.assert_array_equal(footfit.fit_many([j], [p], starts=[pin30], fps=30.0, steps=200)[0], at30)
    kept = footfit.fit_clean_many([j], [p], fps=30.0, steps=200)[0]
    np.testing.assert_array_equal(kept, at30)  # here the fit slides less than the pin
    np.testing.assert_array_equal(footfit.fit_clean(j, p, fps=30.0, steps=200), kept)


def test_the_height_band_pulls_a_lifted_foot_back_down():
    j, p = far_stance()
    pinned = cleanup.clean_feet(j, p)
    lift = lambda m: max((m[:, k, 1] - j[:, k, 1].max()).max() for k in (14, 15))  # noqa: E731
    assert lift(pinned) < 1e-3  # the pinned clean-up slides an unreachable foot at its height
    # A start with the left foot 150 mm up (its ankle nearer the hip, so still in reach).
    lifted = pinned.copy()
    lifted[:, [13, 14, 15], 1] += 150.0
    assert lift(lifted) > 149
    assert lift(footfit.fit_feet(j, p, start=lifted)) < 0.7 * lift(lifted)
    out = footfit.fit_feet(j, p)
    for joint in (14, 15, 19, 20):
        assert out[:, joint, 1].min() >= j[:, joint, 1].min() - 2.0
        assert out[:, joint, 1].max() <= j[:, joint, 1].max() + 2.0


def test_a_straight_leg_nobody_asks_to_move_keeps_its_bits():
    """A leg straight to rounding starts on its reach's sphere, not outside it."""
    j, p = sliding_motion()
    j[:, 17] = (j[:, 16] + j[:, 18]) / 2  # right knee on the hip-ankle line
    out = footfit.fit_feet(j, p)
    np.testing.assert_array_equal(out[:, RIGHT_LEG], j[:, RIGHT_LEG])
    np.testing.assert_array_equal(out[:, UPPER], j[:, UPPER])


def test_the_rotation_and_the_start_from_a_clean_up():
    r = torch.tensor([[0.0, np.pi / 2, 0.0]], dtype=torch.float64)
    v = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    np.testing.assert_allclose(footfit._rotate(r, v).numpy(), [[0.0, 0.0, -1.0]], atol=1e-12)
    np.testing.assert_array_equal(footfit._rotate(torch.zeros_like(r), v).numpy(), v.numpy())
    # A stance whose raw foot turns about the vertical (0.03 rad a frame) while it slides: the
    # pinned foot keeps one direction, so the start has to turn the raw foot into it.
    j, p = sliding_motion()
    yaw = 0.03 * np.clip(np.arange(len(j)) - 8, 0, None)
    c, s_ = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    for k in (14, 15):
        off = j[:, k] - j[:, 13]
        j[:, k, 0], j[:, k, 2] = (j[:, 13, 0] + c[:, 0] * off[:, 0] + s_[:, 0] * off[:, 2],
                                  j[:, 13, 2] - s_[:, 0] * off[:, 0] + c[:, 0] * off[:, 2])
    pinned = cleanup.clean_feet(j, p)
    L = float(np.median(cleanup._leg_reach(j, short=0.0)[1]))
    d, rot, u = footfit._start(j, pinned, L, cleanup.MAX_DROP)
    np.testing.assert_allclose(u * L, j[:, 0, 1] - pinned[:, 0, 1], atol=1e-9)  # the pelvis drop
    np.testing.assert_allclose(j[:, 13] + d[0] * L, pinned[:, 13], atol=1e-9)   # the left ankle
    # The raw heel->toe direction turned by the start's rotation is the pinned one.
    raw_dir = torch.tensor(j[:, 15] - j[:, 14])
    turned = footfit._rotate(torch.tensor(rot[0]), raw_dir).numpy()
    want = pinned[:, 15] - pinned[:, 14]
    np.testing.assert_allclose(turned / np.linalg.norm(turned, axis=-1, keepdims=True),
                               want / np.linalg.norm(want, axis=-1, keepdims=True), atol=1e-9)
    assert np.abs(rot[0]).max() > 0.1  # it did have to turn
    untouched = np.all(pinned[:, RIGHT_LEG] == j[:, RIGHT_LEG], axis=(1, 2))
    assert untouched.any() and not d[1][untouched].any() and not rot[1][untouched].any()


def test_a_call_under_no_grad_gives_the_same_motion(slid):
    j, p, out = slid
    with torch.no_grad():
        np.testing.assert_array_equal(footfit.fit_feet(j, p), out)


def test_no_contact_short_motions_and_no_steps_come_back_unchanged():
    j, p = sliding_motion()
    low = np.minimum(p, 0.19)  # every frame a swing
    for out in (footfit.fit_feet(j, low), footfit.fit_feet(j, p, steps=0)):
        np.testing.assert_array_equal(out, j)
    np.testing.assert_array_equal(footfit.fit_feet(j[:2], p[:2]), j[:2])
    np.testing.assert_array_equal(footfit.fit_feet(j[8:10], p[8:10]), j[8:10])  # in contact, 2 frames
    # Three frames are enough to fit, and a probability of exactly floor_p (0.2) weighs.
    assert np.abs(footfit.fit_feet(j[8:11], p[8:11], steps=20) - j[8:11]).max() > 0.1
    at_floor = np.where(p >= 0.5, cleanup.SOFT_THRESHOLD, p)  # the stance at exactly 0.2
    assert np.abs(footfit.fit_feet(j, at_floor, steps=20) - j).max() > 0.1


def test_the_same_problem_in_metres_gives_the_same_motion_and_reruns_are_identical(slid):
    j, p, out = slid
    np.testing.assert_array_equal(footfit.fit_feet(j, p), out)  # deterministic
    metres = footfit.fit_feet(j / 1000.0, p) * 1000.0
    np.testing.assert_allclose(metres, out, rtol=0, atol=0.05)  # 50 um on a 0.8 m leg


def test_fit_clean_keeps_the_least_sliding_of_fit_and_pin(monkeypatch):
    j, p = sliding_motion()
    j32 = j.astype(np.float32)
    slide = lambda x: cleanup.contact_weighted_speed(x, p).sum()  # noqa: E731
    got = footfit.fit_clean(j32, p)
    assert got.dtype == np.float32
    pinned = cleanup.clean_feet(j32, p)
    # The fit starts from the pinned placement worked out in float64 (fit_clean_many).
    fitted = footfit.fit_feet(j32, p, start=cleanup.clean_feet(j32.astype(np.float64), p)).astype(np.float32)
    assert slide(fitted) < slide(pinned)  # here the fit wins
    np.testing.assert_array_equal(got, fitted)
    # A fit that slides more than the pinned clean-up is not kept.
    shaky = lambda raw: np.asarray(raw, np.float64) + 3.0 * np.where(  # noqa: E731
        np.arange(len(raw)) % 2, 1.0, -1.0)[:, None, None]
    monkeypatch.setattr(footfit, "fit_many", lambda js, ps, **kw: [shaky(j) for j in js])
    np.testing.assert_array_equal(footfit.fit_clean(j32, p), pinned)


def test_a_float32_motion_is_fitted_as_the_same_motion_in_float64():
    """generate writes float32 and a notebook may pass float64: the fit is one answer, to the
    float32 rounding of its output. It starts from the pinned placement in float64: started
    from the pinned clean-up rounded to float32, whose ankles sit a millionth of a leg inside
    the reach (float32 puts them either side of its edge, a kink of the objective), this walk,
    moved off the origin, came back 11 mm apart after 300 steps."""
    j, p = walk(T=40)
    j32 = (j + [1234.5, 0.0, -2345.25]).astype(np.float32)
    got = footfit.fit_clean(j32, p, steps=300)
    assert got.dtype == np.float32
    assert np.abs(got - cleanup.clean_feet(j32, p)).max() > 100  # the fit won, and moved feet
    np.testing.assert_array_equal(got, footfit.fit_clean(j32.astype(np.float64), p, steps=300).astype(np.float32))


def test_many_motions_solved_together_are_the_motions_solved_alone():
    """fit_many solves a batch in one optimisation, the shorter motions padded to the longest:
    each motion ends as it does alone (to rounding), whatever else is in its batch and
    whatever its length; motions with nothing to fit come back as fit_feet gives them."""
    j, p = sliding_motion()
    k, q = far_stance(T=30)
    short, sp = sliding_motion(T=20, seg=(5, 15))
    held, hq = far_stance(T=22)  # planted to its last frame: padded, the end must not see the pad
    joints, probs = [j, k, short, j, held], [p, q, sp, np.minimum(p, 0.1), hq]
    # Sorted by length: [short, held, j] in one batch (padded to 30), then [k].
    together = footfit.fit_many(joints, probs, batch=3)
    for m, pr, got in zip(joints, probs, together):
        np.testing.assert_allclose(got, footfit.fit_feet(m, pr), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(together[3], j)
    cleaned = footfit.fit_clean_many(joints, probs)
    for m, pr, got in zip(joints, probs, cleaned):
        np.testing.assert_allclose(got, footfit.fit_clean(m, pr), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="2 motions but 1 contact arrays"):
        footfit.fit_many([j, j], [p])



def test_batches_are_filled_by_padded_frames_in_order_of_length(monkeypatch):
    """Catches a batch cut by count instead of padded frames, or motions not sorted by length
    (a long motion padding short ones): with room for 50 padded frames, lengths 30, 20, 22, 30
    go as [20, 22] (2 x 22 = 44), [30], [30]; each motion still ends as alone."""
    j, p = sliding_motion()
    short, sp = sliding_motion(T=20, seg=(5, 15))
    mid, mp = sliding_motion(T=22, seg=(5, 15))
    sizes, solve = [], footfit._solve
    monkeypatch.setattr(footfit, "_solve", lambda qs, *a: sizes.append([len(q["u"]) for q in qs]) or solve(qs, *a))
    monkeypatch.setattr(footfit, "BATCH_FRAMES", 50)
    joints, probs = [j, short, mid, j], [p, sp, mp, p]
    together = footfit.fit_many(joints, probs, steps=40)
    assert sizes == [[20, 22], [30], [30]]
    for m, pr, got in zip(joints, probs, together):
        np.testing.assert_allclose(got, footfit.fit_feet(m, pr, steps=40), rtol=0, atol=1e-6)

def test_bad_input_is_refused_naming_the_problem():
    j, p = sliding_motion()
    with pytest.raises(ValueError, match=r"joints must be \(T, 21, 3\)"):
        footfit.fit_feet(j[:, :20], p)
    with pytest.raises(ValueError, match=r"contact_prob must be \(30, 4\)"):
        footfit.fit_feet(j, p[:, :3])
    bad = j.copy()
    bad[3, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        footfit.fit_feet(bad, p)
    with pytest.raises(ValueError, match="steps a whole number"):
        footfit.fit_feet(j, p, steps=-1)
    with pytest.raises(ValueError, match=r"start must be finite and shaped as the joints, \(30, 21, 3\)"):
        footfit.fit_feet(j, p, start=j[:5])
    with pytest.raises(ValueError, match="start must be finite"):
        footfit.fit_feet(j, p, start=bad)


def test_the_objective_is_contact_weighted_speed_so_a_wider_stance_is_held_as_well():
    """Both feet planted the whole motion while the body sways in place: held, bones kept."""
    T = 24
    j = np.repeat(bent_pose()[None], T, axis=0)
    t = np.arange(T, dtype=np.float64)
    j[:, :, 0] += 15.0 * np.sin(2 * np.pi * t / 12)[:, None]  # everything sways 15 mm
    p = np.full((T, 4), 0.95)
    out = footfit.fit_feet(j, p)
    assert weighted(out, p) < 0.05 * weighted(j, p)
    np.testing.assert_allclose(bone_lengths(out), bone_lengths(j), rtol=1e-9)


# ----------------------------------------------------------------- edge cases from mutation testing (2026-12-25)

def test_M21_the_height_band_holds_a_stance_that_covers_part_of_the_motion():
    # As test_the_height_band_pulls_a_lifted_foot_back_down, with contact on frames 8-21 only:
    # the ceiling is the highest raw height over the contact frames, not unbounded.
    j, p = sliding_motion()
    lifted = cleanup.clean_feet(j, p)
    lifted[8:22, 13:16, 1] += 150.0
    lift = lambda m: max((m[8:22, k, 1] - j[8:22, k, 1].max()).max() for k in (14, 15))  # noqa: E731
    assert lift(lifted) > 149 and lift(footfit.fit_feet(j, p, start=lifted)) < 5.0


def test_M22_the_objective_is_scaled_by_the_raw_motions_own_weighted_speed():
    # s_raw: sum over the foot joints of mean_t w sqrt(|v|^2 + EPS^2), in legs a frame, with w
    # the probabilities at or above floor_p (0 below); s_max: the fastest raw foot joint.
    j, p = sliding_motion()
    q = footfit._problem(j, p, None, cleanup.MAX_DROP, cleanup.SOFT_THRESHOLD, 12.5)
    L = float(np.median(cleanup._leg_reach(j, short=0.0)[1]))
    feet = j[:, [14, 19, 15, 20]] / L  # FOOT_JOINTS order
    speed = np.sqrt((np.gradient(feet, axis=0) ** 2).sum(-1) + footfit.EPS ** 2)
    w = np.where(p >= cleanup.SOFT_THRESHOLD, p, 0.0)
    assert q["L"] == L
    assert q["s_raw"] == pytest.approx(float((w * speed).mean(0).sum()), rel=1e-12)
    assert q["s_max"] == pytest.approx(float(speed.max()), rel=1e-12)
    # A: the raw foot joints' mean squared second difference, or the floor where they glide.
    second = ((feet[2:] - 2 * feet[1:-1] + feet[:-2]) ** 2).sum(-1).mean()
    for fps in (12.5, 100.0):
        want = max(second, (footfit.ACC_FLOOR / fps ** 2) ** 2, footfit.EPS ** 2)
        got = footfit._problem(j, p, None, cleanup.MAX_DROP, cleanup.SOFT_THRESHOLD, fps)["acc_ref"]
        assert got == pytest.approx(want, rel=1e-12)
    assert (footfit.ACC_FLOOR / 12.5 ** 2) ** 2 > second > (footfit.ACC_FLOOR / 100.0 ** 2) ** 2  # both kinds


def test_M23_settings_at_their_edges_are_accepted():
    j, p = far_stance()
    L = float(np.median(cleanup._leg_reach(j, short=0.0)[1]))
    # No cap on the pelvis drop: started from the uncapped pinned clean-up, the drop stays past 0.1 L.
    free = footfit.fit_feet(j, p, max_drop=None, steps=20, start=cleanup.clean_feet(j, p, max_drop=None))
    assert (j[:, 0, 1] - free[:, 0, 1]).max() > cleanup.MAX_DROP * L
    up = footfit.fit_feet(j, p, max_drop=0.0, steps=20)       # never down
    np.testing.assert_array_equal(up[:, UPPER], j[:, UPPER])
    for kw in ({"smooth": 0.0}, {"fps": 1.0}):
        assert np.isfinite(footfit.fit_feet(j, p, steps=5, **kw)).all()


def test_M24_the_objective_is_the_docstrings_sum_of_terms():
    """The torch objective against the module docstring's formula, written out here in numpy
    (scipy's rotation vectors), at random variables that bring every term into play: feet
    lifted and sunk past the height band, moved faster than the raw top speed, ankles pushed
    past the legs' reach, the pelvis down."""
    from scipy.spatial.transform import Rotation

    j, p = sliding_motion()
    p[:, 3] = 0.3  # a soft right toe: both legs weighed
    q = footfit._problem(j, p, None, cleanup.MAX_DROP, cleanup.SOFT_THRESHOLD, 12.5)
    T = len(j)
    rng = np.random.default_rng(3)
    d, r, u = rng.normal(0, 0.05, (2, T, 3)), rng.normal(0, 0.3, (2, T, 3)), rng.uniform(0, 0.1, T)
    # numpy, from the docstring: hip' = hip - u up; the ankle on the reach's sphere where past
    # it; heel and toe turned by r about it; then the five terms.
    hip = q["hip"] - u[None, :, None] * [0.0, 1.0, 0.0]
    v = q["ankle"] + d - hip
    dist = np.linalg.norm(v, axis=-1, keepdims=True)
    far = dist > q["reach"] * (1 + 1e-9)
    ankle = np.where(far, hip + v * q["reach"] / dist, q["ankle"] + d)
    assert far.any() and not far.all()
    turned = Rotation.from_rotvec(np.repeat(r[:, None], 2, axis=1).reshape(-1, 3)).apply(
        q["offsets"].reshape(-1, 3)).reshape(q["offsets"].shape)
    feet = ankle[:, None] + turned
    s = np.sqrt((np.gradient(feet, axis=-2) ** 2).sum(-1) + footfit.EPS ** 2)
    y = feet[..., 1]
    second = lambda x: x[..., 2:, :] - 2 * x[..., 1:-1, :] + x[..., :-2, :]  # noqa: E731
    terms = {
        "slide": (q["prob"] * s).mean(-1).sum() / q["s_raw"],
        "smooth": footfit.SMOOTH * ((second(feet - q["foot"]) ** 2).sum(-1).mean(-1).sum()
                                    + footfit.DROP_SMOOTH * (second(u[:, None])[:, 0] ** 2).mean()) / q["acc_ref"],
        "speed cap": 10 * (np.maximum(s - q["s_max"], 0) ** 2).mean() / q["s_max"] ** 2,
        "band": footfit.BAND * (np.maximum(y - q["y_hi"], 0) ** 2 + np.maximum(q["y_lo"] - y, 0) ** 2).mean() / 0.1 ** 2,
        "tie": 0.1 * (d ** 2).sum(-1).mean(),
    }
    assert all(value > 0 for value in terms.values()), terms
    t, m, _ = footfit._batch([q])
    got = footfit._objective(t, m, *(torch.tensor(x[None]) for x in (d, r, u)), footfit.SMOOTH)
    assert got.shape == (1,)
    assert got[0].item() == pytest.approx(sum(terms.values()), rel=1e-10)


def test_M25_a_padded_motions_objective_is_its_objective_alone():
    # Two motions of 30 and 21 frames in one batch: the shorter is padded to 30 frames, and its
    # objective (and gradient) is what it is alone, at any variables.
    j, p = sliding_motion()
    qs = [footfit._problem(x, y, None, cleanup.MAX_DROP, cleanup.SOFT_THRESHOLD, 12.5)
          for x, y in ((j, p), (j[4:25], p[4:25]))]
    rng = np.random.default_rng(5)
    for q in qs:
        T = len(q["u"])
        q["d"], q["r"], q["u"] = rng.normal(0, 0.05, (2, T, 3)), rng.normal(0, 0.3, (2, T, 3)), rng.uniform(0, 0.1, T)
    t, m, (d, r, u) = footfit._batch(qs)
    together = footfit._objective(t, m, d, r, u, footfit.SMOOTH)
    together[1].backward()
    for b, q in enumerate(qs):
        t1, m1, (d1, r1, u1) = footfit._batch([q])
        alone = footfit._objective(t1, m1, d1, r1, u1, footfit.SMOOTH)
        assert together[b].item() == pytest.approx(alone[0].item(), rel=1e-12)
    alone[0].backward()
    T = len(qs[1]["u"])
    np.testing.assert_allclose(d.grad[1, :, :T].numpy(), d1.grad[0].numpy(), rtol=1e-10, atol=1e-15)
    assert not d.grad[1, :, T:].any() and not d.grad[0].any()
