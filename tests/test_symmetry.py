"""The clean-ups and the floor do not depend on where a motion is on the floor, which way it
faces, which foot leads or which way its time runs.

Each transform below maps a motion to another that any clean-up of the issue's kind must
treat alike: the answer for the transformed motion is the transformed answer. A mirror in x,
a quarter turn about the vertical and reversed frames leave every coordinate's rounding as it
was, and are checked to rounding; a shift along the floor rounds every coordinate afresh, and
is checked where the method is continuous in its input (the pinned clean-up, the floors). The
fit amplifies rounding (its docstring: a shift moves its answer by up to centimetres, and the
order of its sums' rounding shows after a few hundred steps), so it is checked on the first
three transforms at 60 steps, before that has grown. A wrong implementation that mixes up the
legs, the channels or the axes, or treats a motion's first and last frames differently, fails
here even where each constructed case elsewhere gives the right numbers.
"""
import numpy as np
import pytest

from contactprep import cleanup, footfit

from test_cleanup import bent_pose

# MMM joints of the left side and their right twins (arms and legs); the channels
# (LMrot, RMrot, LF, RF) swap likewise.
_TWINS = ((5, 8), (6, 9), (7, 10), (11, 16), (12, 17), (13, 18), (14, 19), (15, 20))
MIRROR_JOINTS = np.arange(21)
for _a, _b in _TWINS:
    MIRROR_JOINTS[_a], MIRROR_JOINTS[_b] = _b, _a
MIRROR_CHANNELS = [1, 0, 3, 2]
QUARTER_TURN = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # about y, exact


def walk(T=40, step=80.0):
    """A body moving ``step`` mm a frame along +z (with 2 mm of noise on every joint); each foot
    is predicted in contact for 16 frames in turn (the toe two frames after the heel, a soft
    shoulder of p 0.3-0.35 at each end) while it slides sideways and drags behind the body.
    At 80 mm a frame the stances are past the legs' reach: the floors are above 0, the pelvis
    comes down and some ankles are out of reach, so every step of the clean-up has work."""
    rng = np.random.default_rng(0)
    j = np.repeat(bent_pose()[None], T, axis=0)
    t = np.arange(T, dtype=np.float64)
    j[:, :, 2] += step * t[:, None]
    j += rng.normal(0.0, 2.0, j.shape)
    p = np.full((T, 4), 0.05)
    for (a, b), (heel, toe), joints in (((4, 20), (0, 2), [13, 14, 15]), ((22, 38), (1, 3), [18, 19, 20])):
        k = np.clip(t - a, 0, b - 1 - a)
        j[:, joints, 0] += 9.0 * k[:, None]
        j[:, joints, 2] -= 0.6 * step * k[:, None]
        p[a:b, heel], p[a + 2:b, toe] = 0.85, 0.8
        p[a - 2:a, heel], p[b:b + 2, toe] = 0.35, 0.3
    return j, p


TRANSFORMS = {
    # name: (joints -> joints, probabilities -> probabilities, channel order of the answer)
    "mirrored": (lambda j: (j * [-1.0, 1.0, 1.0])[:, MIRROR_JOINTS], lambda p: p[:, MIRROR_CHANNELS],
                 MIRROR_CHANNELS),
    "quarter-turned": (lambda j: j @ QUARTER_TURN.T, lambda p: p, [0, 1, 2, 3]),
    "reversed": (lambda j: j[::-1].copy(), lambda p: p[::-1].copy(), [0, 1, 2, 3]),
    "shifted": (lambda j: j + [1234.5, 0.0, -2345.25], lambda p: p, [0, 1, 2, 3]),
}
EXACT = ("mirrored", "quarter-turned", "reversed")


def test_the_walk_gives_every_step_of_the_clean_up_work():
    j, p = walk()
    d = cleanup.clean_feet_details(j, p)
    assert not d.kept_raw and d.pelvis_drop.max() > 50 and d.unreachable.any()
    assert all(len(s) for s in d.segments)
    assert (cleanup.slide_floor(j, p) > 0).all() and (cleanup.slide_floor(j, p, max_shift=0.05) > 0).all()


@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_the_pinned_clean_up_of_a_transformed_walk_is_the_transformed_clean_up(name):
    fj, fp, _ = TRANSFORMS[name]
    j, p = walk()
    want = cleanup.clean_feet_details(j, p)
    got = cleanup.clean_feet_details(fj(j), fp(p))
    if name in EXACT:
        np.testing.assert_allclose(got.joints, fj(want.joints), rtol=0, atol=1e-9)
    else:
        np.testing.assert_allclose(got.joints, fj(want.joints), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(got.weights, fp(want.weights))
    np.testing.assert_allclose(got.pelvis_drop, want.pelvis_drop[::-1] if name == "reversed" else want.pelvis_drop,
                               rtol=0, atol=1e-9)
    legs = [1, 0] if name == "mirrored" else [0, 1]
    unreachable = want.unreachable[:, legs]
    np.testing.assert_array_equal(got.unreachable, unreachable[::-1] if name == "reversed" else unreachable)


@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_the_floors_of_a_transformed_walk_are_the_walks(name):
    fj, fp, channels = TRANSFORMS[name]
    j, p = walk()
    for kw in ({}, {"ceiling": True}, {"max_shift": 0.05}, {"max_drop": None}):
        want = cleanup.slide_floor(j, p, **kw)[channels]
        got = cleanup.slide_floor(fj(j), fp(p), **kw)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=str(kw))


@pytest.mark.parametrize("name", EXACT)
def test_the_fit_of_a_mirrored_turned_or_reversed_walk_is_the_transformed_fit(name):
    fj, fp, _ = TRANSFORMS[name]
    j, p = walk(T=24)
    start = cleanup.clean_feet(j, p)
    want = footfit.fit_feet(j, p, start=start, steps=60)
    assert np.abs(want - start).max() > 1.0  # the fit moved the pinned placement
    got = footfit.fit_feet(fj(j), fp(p), start=cleanup.clean_feet(fj(j), fp(p)), steps=60)
    np.testing.assert_allclose(got, fj(want), rtol=0, atol=1e-7)
    raw_start = footfit.fit_feet(fj(j), fp(p), steps=60)
    np.testing.assert_allclose(raw_start, fj(footfit.fit_feet(j, p, steps=60)), rtol=0, atol=1e-7)
