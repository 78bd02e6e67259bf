"""The certified floor on foot sliding (contactprep.footpath, cleanup.slide_floor): the sets'
projections and support functions, and the bound against an independent linear programme."""
import numpy as np
from scipy.optimize import linprog

from contactprep import cleanup, footpath


def random_sets(n=400, seed=0):
    """Hips, radii, a depth and ceilings of n frames, the ceiling below the lowest hip on
    most of them (where it applies) and above it on some (where it is dropped)."""
    rng = np.random.default_rng(seed)
    hip = np.column_stack([rng.uniform(-500, 500, n), rng.uniform(700, 1000, n), rng.uniform(-500, 500, n)])
    radius = rng.uniform(600, 900, n)
    depth = 80.0
    # Applied ceilings cut the lowest ball (between its bottom and its centre's height).
    ceiling = hip[:, 1] - depth - radius * rng.uniform(0.05, 0.95, n)
    ceiling[rng.random(n) < 0.2] = 2000.0
    return hip, radius, depth, ceiling


def inside(q, hip, radius, depth, ceiling, tol=1e-6):
    k = q.copy()
    k[..., [0, 2]] = hip[..., [0, 2]]
    k[..., 1] = np.clip(q[..., 1], hip[..., 1] - depth, hip[..., 1])
    ok = np.linalg.norm(q - k, axis=-1) <= radius + tol
    applies = ceiling < hip[..., 1] - depth
    return ok & (~applies | (q[..., 1] <= ceiling + tol))


def test_projection_lands_in_the_set_nearest_and_leaves_points_inside_alone():
    hip, radius, depth, ceiling = random_sets()
    rng = np.random.default_rng(1)
    x = hip + rng.normal(0, 900, hip.shape)
    q = footpath.project_reach(x, hip, radius, depth, ceiling=ceiling)
    assert inside(q, hip, radius, depth, ceiling).all()
    np.testing.assert_allclose(footpath.project_reach(q, hip, radius, depth, ceiling=ceiling), q, atol=1e-9)
    # Nearest: no point of the set (random ones, and q moved a little towards x's side) is
    # nearer to x than q.
    for _ in range(20):
        other = footpath.project_reach(q + rng.normal(0, 30, q.shape), hip, radius, depth, ceiling=ceiling)
        assert (np.linalg.norm(x - other, axis=-1) >= np.linalg.norm(x - q, axis=-1) - 1e-6).all()


def test_support_function_is_the_farthest_point_of_the_set_in_each_direction():
    hip, radius, depth, ceiling = random_sets(seed=2)
    rng = np.random.default_rng(3)
    z = rng.normal(size=hip.shape)
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    for c in (None, ceiling):
        sigma = footpath.reach_support(z, hip, radius, depth, ceiling=c)
        # The farthest point in direction z is the projection of a point far along z.
        far = footpath.project_reach(hip + 1e8 * z, hip, radius, depth, ceiling=c)
        np.testing.assert_allclose(sigma, (z * far).sum(-1), rtol=0, atol=1e-2)
        # ... and no point of the set is farther.
        some = footpath.project_reach(hip + rng.normal(0, 900, hip.shape), hip, radius, depth, ceiling=c)
        assert ((z * some).sum(-1) <= sigma + 1e-9).all()


def test_floor_matches_a_linear_programme():
    """A joint held within R of a hip moving along x: the least sum_t p_t |grad x_t| is a
    linear programme (the optimum lies on the x axis), solved by scipy's HiGHS."""
    rng = np.random.default_rng(5)
    T, R = 30, 120.0
    h = np.cumsum(rng.uniform(5.0, 30.0, T))
    p = rng.uniform(0.0, 1.0, T)
    G = footpath.gradient_operator(T)
    np.testing.assert_array_equal(G @ h, np.gradient(h))
    # Variables x (T) and s (T) >= |G x|; minimise p . s.
    A = np.block([[G, -np.eye(T)], [-G, -np.eye(T)]])
    lp = linprog(np.concatenate([np.zeros(T), p]), A_ub=A, b_ub=np.zeros(2 * T),
                 bounds=[(a - R, a + R) for a in h] + [(0, None)] * T, method="highs")
    assert lp.status == 0 and lp.fun > 0
    hips = np.zeros((1, T, 3))
    hips[0, :, 0] = h
    lower, upper = footpath.sliding_floor(hips, hips.copy(), p[None], np.full((1, T), R), 0.0,
                                          scale=800.0, iterations=6000)
    assert lower[0] <= lp.fun * (1 + 1e-9)      # certified: never above the optimum
    assert upper[0] >= lp.fun * (1 - 1e-9)      # a feasible path: never below it
    assert lower[0] >= 0.99 * lp.fun and upper[0] <= 1.01 * lp.fun


def gliding_body(T=40, body_step=40.0):
    """A bent-knee body gliding along +z at body_step mm a frame; the left foot moves with
    it and the head says "contact" on it throughout: a stance no leg holds from one place."""
    from test_cleanup import bent_pose

    j = np.repeat(bent_pose()[None], T, axis=0)
    j[:, :, 2] += body_step * np.arange(T)[:, None]
    p = np.full((T, 4), 0.02)
    p[:, [0, 2]] = 0.9
    return j, p


def test_slide_floor_bounds_the_clean_up_and_a_ceiling_only_raises_it():
    from test_cleanup import sliding_motion

    for j, p in (sliding_motion(), gliding_body()):
        free = cleanup.slide_floor(j, p)
        floor = cleanup.slide_floor(j, p, ceiling=True)
        cleaned = cleanup.contact_weighted_speed(cleanup.clean_feet(j, p), p)
        assert (free >= 0).all() and (floor >= free - 1e-6).all()
        assert (floor <= cleaned + 1e-6).all()
    # The gliding stance: 1.6 m in 40 frames against a leg that reaches ~0.4 m either way
    # from one place (820 mm of thigh + shin over a hip 800 mm up, 82 mm of drop) cannot
    # be held still; with the ceiling the foot cannot rise to stay in reach either.
    raw = cleanup.contact_weighted_speed(j, p)
    assert floor[0] > 0.4 * raw[0] and floor[0] > free[0] + 0.1 * raw[0]
    # A constant weight only scales the problem: the right foot (p 0.02, the mirror image)
    # has the same ratio to its raw slide.
    np.testing.assert_allclose(floor[1] / raw[1], floor[0] / raw[0], rtol=1e-3)


def test_the_floor_is_never_above_what_clean_feet_leaves():
    """clean_feet is a leg-only clean-up, so the floor (no ceiling) bounds it channel by
    channel: on the bridged stance, where the legs cannot reach its pin (there the foot slides
    on at its stance height, so the grounded floor bounds it too), and on jittered sliding
    motions."""
    from test_cleanup import LEFT_LEG, bridged_lift, sliding_motion

    j, p = bridged_lift(body_step=40.0)  # gliding: the pin is out of reach on some frames
    res = cleanup.clean_feet_details(j, p)
    cleaned = cleanup.contact_weighted_speed(res.joints, p)
    far = res.unreachable[:, 0]
    assert far.any() and not res.kept_raw
    np.testing.assert_allclose(res.joints[far, 14, 1], j[0, 14, 1], atol=1e-3)  # not lifted
    for ceiling in (False, True):
        assert (cleanup.slide_floor(j, p, ceiling=ceiling) <= cleaned + 1e-6).all()
    rng = np.random.default_rng(5)
    for _ in range(4):
        j, p = sliding_motion(slide=rng.uniform(2, 12))
        j[:, LEFT_LEG] += rng.normal(0, 4.0, size=(len(j), 4, 3))
        p = np.clip(p + rng.uniform(-0.3, 0.3, size=p.shape), 0, 1)
        cleaned = cleanup.contact_weighted_speed(cleanup.clean_feet(j, p), p)
        assert (cleanup.slide_floor(j, p) <= cleaned + 1e-6).all()


# ---------------------------------------------------------------- edges a wrong version passed (footpath)
HIP = np.array([[0.0, 1000.0, 0.0]])


def test_ground_shift_moves_the_cylinder_axis_by_at_most_shift():
    # Cylinder of ground radius 50 around the hip, no drop; joint within 100 of it. A point
    # 300 mm out along x: nearest cylinder point x = 50, then 100 further -> x = 150.
    q = footpath.project_reach(np.array([[300.0, 1000.0, 0.0]]), HIP, np.array([100.0]), 0.0, shift=50.0)
    np.testing.assert_allclose(q, [[150.0, 1000.0, 0.0]], atol=1e-9)
    # Along z at 45 degrees in the ground plane: the same 150 from the axis.
    d = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    q = footpath.project_reach(HIP + 300.0 * d, HIP, np.array([100.0]), 0.0, shift=50.0)
    np.testing.assert_allclose(q, HIP + 150.0 * d, atol=1e-9)


def test_support_adds_the_shift_only_along_the_ground():
    z = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.6, 0.0, 0.8]])
    h = np.repeat(HIP, 4, axis=0)
    s = footpath.reach_support(z, h, np.full(4, 100.0), 30.0, shift=50.0)
    # x: 0 + shift 50 + radius 100; up: 1000 + 100 (the shift is horizontal); down: -(1000 -
    # 30) + 100; a unit ground direction: 50 + 100.
    np.testing.assert_allclose(s, [150.0, 1100.0, -870.0, 150.0], atol=1e-9)


def test_a_ground_shift_drops_the_ceiling():
    # Documented: the ceiling is applied only without a ground shift. The origin is 1000 mm
    # below the hip, within the 1200 mm reach, so with a shift it is inside the set and comes
    # back as it is although it is above the ceiling (-100); without one it is cut down.
    x = np.array([[0.0, 0.0, 0.0]])
    r, c = np.array([1200.0]), np.array([-100.0])
    np.testing.assert_array_equal(footpath.project_reach(x, HIP, r, 0.0, shift=50.0, ceiling=c), x)
    assert footpath.project_reach(x, HIP, r, 0.0, ceiling=c)[0, 1] == -100.0
    z = np.array([[0.0, 1.0, 0.0]])
    assert footpath.reach_support(z, HIP, r, 0.0, shift=50.0, ceiling=c)[0] == 2200.0


def test_gradient_operator_of_one_frame_is_zero():
    np.testing.assert_array_equal(footpath.gradient_operator(1), np.zeros((1, 1)))
    lower, upper = footpath.sliding_floor(HIP[None], HIP[None], np.ones((1, 1)), np.full((1, 1), 100.0),
                                          0.0, scale=800.0, iterations=10)
    assert lower.tolist() == [0.0] and upper.tolist() == [0.0]


def _diagonal_lp(T=30, R=120.0, seed=5):
    """test_footpath's linear programme with the hip moving along the ground diagonal
    (x + z)/sqrt(2) instead of x: the sets are balls, so rotating about the vertical changes
    nothing, and the 1-D LP's optimum is still the least value."""
    rng = np.random.default_rng(seed)
    h = np.cumsum(rng.uniform(5.0, 30.0, T))
    p = rng.uniform(0.0, 1.0, T)
    G = footpath.gradient_operator(T)
    A = np.block([[G, -np.eye(T)], [-G, -np.eye(T)]])
    lp = linprog(np.concatenate([np.zeros(T), p]), A_ub=A, b_ub=np.zeros(2 * T),
                 bounds=[(a - R, a + R) for a in h] + [(0, None)] * T, method="highs")
    assert lp.status == 0 and lp.fun > 0
    hips = np.zeros((1, T, 3))
    hips[0, :, 0] = hips[0, :, 2] = h / np.sqrt(2)
    return hips, p, R, lp.fun


def test_certified_bound_holds_for_motion_off_the_axes():
    hips, p, R, opt = _diagonal_lp()
    lower, upper = footpath.sliding_floor(hips, hips.copy(), p[None], np.full((1, len(p)), R), 0.0,
                                          scale=800.0, iterations=2000)
    assert lower[0] <= opt * (1 + 1e-9)   # weak duality: never above the optimum
    assert upper[0] >= opt * (1 - 1e-9)


def test_the_best_dual_objective_is_kept():
    # The iterations are deterministic, so a longer run passes through every dual point of a
    # shorter one: the kept best can only grow with the number of iterations.
    hips, p, R, _ = _diagonal_lp()
    lows = [footpath.sliding_floor(hips, hips.copy(), p[None], np.full((1, len(p)), R), 0.0,
                                   scale=800.0, iterations=n)[0][0] for n in range(25, 1001, 25)]
    assert all(b >= a for a, b in zip(lows, lows[1:])), lows
