"""contacts.dbscan_1d against scikit-learn's DBSCAN on random and adversarial 1-D inputs.

HuMoR clusters the static toe heights with sklearn.cluster.DBSCAN(eps=0.005, min_samples=3);
our sort-based version must give the same labels: the same partition and noise set, and
the same numbering (HuMoR's tie-break between equal medians follows label order).
"""
import numpy as np
import pytest
from sklearn.cluster import DBSCAN
from threadpoolctl import threadpool_limits

from contactprep.contacts import dbscan_1d

EPS = 0.005


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # sklearn's radius queries run OpenMP/BLAS threads; thousands of tiny fits are faster
    # (and kinder to a shared CI box) on one
    with threadpool_limits(1):
        yield


def sk_labels(x, eps=EPS, min_samples=3):
    return DBSCAN(eps=eps, min_samples=min_samples).fit(np.asarray(x).reshape(-1, 1)).labels_


def partition(labels):
    """Set of frozensets of indices (noise as its own marked entry)."""
    groups = {}
    for i, lab in enumerate(labels):
        groups.setdefault(int(lab), set()).add(i)
    noise = frozenset(groups.pop(-1, ()))
    return noise, frozenset(frozenset(g) for g in groups.values())


def check(x, eps=EPS, min_samples=3):
    ours = dbscan_1d(x, eps, min_samples)
    ref = sk_labels(x, eps, min_samples)
    assert ours.shape == ref.shape
    assert partition(ours) == partition(ref), (x, ours, ref)
    np.testing.assert_array_equal(ours, ref, err_msg=repr(x))


def _random_inputs(rng):
    """Yields 1-D arrays: a mix of every adversarial pattern HuMoR's heights can take."""
    for _ in range(700):
        n = int(rng.choice([1, 2, 3, 4, 5, 8, 11, 12, 13, 20, 40, 100, 300]))
        kind = rng.integers(8)
        if kind == 0:      # plain uniform heights over a few eps
            x = rng.uniform(0, rng.choice([0.01, 0.03, 0.1, 1.0]), n)
        elif kind == 1:    # few distinct levels, lots of exact ties
            x = rng.choice(rng.uniform(0, 0.05, rng.integers(1, 6)), n)
        elif kind == 2:    # lattice exactly eps apart (float64 multiples), ties included
            x = rng.integers(0, 8, n) * EPS + rng.choice([0.0, 0.02, 1.3])
        elif kind == 3:    # two clusters and a bridge point within eps of both edges
            a = rng.uniform(0, 0.002, max(n // 2, 3))
            b = a.max() + 2 * EPS - rng.uniform(0, 1e-4) + rng.uniform(0, 0.002, max(n // 2, 3))
            bridge = a.max() + (b.min() - a.max()) / 2
            x = rng.permutation(np.concatenate([a, b, [bridge]]))
        elif kind == 4:    # all noise: gaps > eps
            x = rng.permutation(np.cumsum(rng.uniform(1.01 * EPS, 3 * EPS, n)))
        elif kind == 5:    # dense clusters plus sparse outliers (HuMoR's isolated low frames)
            x = np.concatenate([rng.normal(0.03, 0.0005, n), rng.uniform(-0.2, 0.3, n // 10)])
            x = rng.permutation(x)
        elif kind == 6:    # gaps within one or two ulps of eps, around large offsets
            base = rng.choice([0.0, 0.05, 2.0, 100.0])
            steps = EPS + rng.integers(-2, 3, n) * np.spacing(EPS)
            x = rng.permutation(base + np.cumsum(steps) * (rng.random(n) < 0.7))
        else:              # near-threshold chains with sub-eps jitter
            x = np.repeat(np.arange(n // 3 + 1) * EPS * rng.choice([0.99, 1.0, 1.01]), 3)[:n]
            x = rng.permutation(x + rng.choice([0, 1e-9], n))
        yield np.asarray(x, dtype=np.float64)


def test_random_and_adversarial_float64_and_float32():
    rng = np.random.default_rng(12345)
    n_checked = 0
    for x in _random_inputs(rng):
        check(x)
        check(x.astype(np.float32))
        n_checked += 2
    assert n_checked == 1400


def test_exact_eps_spacing_float32_and_float64():
    # values exactly eps apart in each dtype: float32(0.005) steps, float64 0.005 steps, and
    # float64 steps one ulp either side of eps (the radius test is <= in float64)
    e32 = np.float32(EPS)
    for base in (0.0, 0.03, -1.0, 5.0):
        for k in (3, 6, 12, 25):
            check(np.float32(base) + e32 * np.arange(k, dtype=np.float32))
            x64 = base + EPS * np.arange(k)
            check(x64)
            for ulps in (-1, 1):
                step = EPS + ulps * np.spacing(EPS)
                check(base + step * np.arange(k))
                check(np.repeat(base + step * np.arange(k), 2))


def test_border_point_joins_first_numbered_cluster():
    # a non-core point within eps of two clusters: sklearn gives it the cluster whose first
    # core point comes first in input order -- try both orders of the clusters
    a = [0.0, 0.0001, 0.0002, 0.0003]
    b = [0.0103, 0.0104, 0.0105, 0.0106]
    bridge = [0.0053]
    for x in (a + bridge + b, b + bridge + a, bridge + a + b, bridge + b + a, b + a + bridge):
        check(np.array(x * 3)[: len(x) * 3 // 3 * 3])
        check(np.array(x))


def test_small_and_empty_inputs():
    assert dbscan_1d(np.array([])).shape == (0,)
    assert dbscan_1d(np.array([])).dtype == np.intp
    for x in ([0.0], [0.0, 0.0], [0.0, 0.001], [0.0, 0.0, 0.0], [0.0, 0.004, 0.008],
              [0.0, 0.006, 0.012]):
        check(np.array(x))
    # brute-force (<= 11 points) vs KD-tree (>= 12) switch in sklearn
    rng = np.random.default_rng(7)
    for n in (10, 11, 12, 13):
        for _ in range(30):
            check(rng.uniform(0, 0.02, n))


@pytest.mark.parametrize("min_samples", [1, 2, 4, 7])
def test_other_min_samples(min_samples):
    rng = np.random.default_rng(min_samples)
    for x in list(_random_inputs(rng))[:120]:
        check(x, min_samples=min_samples)


def test_large_input_like_a_long_sequence():
    # both toes of a ~4000-frame sequence: a few floor levels, noise, many exact ties
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0.03, 0.001, 5000), rng.normal(0.2, 0.0015, 2000),
                        rng.uniform(-0.1, 0.4, 300)]).astype(np.float32)
    check(rng.permutation(x))


def test_small_inputs_follow_sklearns_brute_force_rounding():
    # Up to 11 points sklearn measures |x|^2 - 2xy + |y|^2, which rounds differently from
    # |x - y| at exactly eps: here the exact rule finds no core point, sklearn one cluster.
    x = 0.03 + EPS * np.arange(3)
    exact_core = (np.abs(x[:, None] - x[None, :]) <= EPS).sum(axis=1) >= 3
    assert not exact_core.any()
    np.testing.assert_array_equal(sk_labels(x), [0, 0, 0])
    check(x)
    # from 12 points on (KD-tree) the float64 test |x - y| <= eps decides
    x12 = 0.03 + EPS * np.arange(12)
    check(x12)
