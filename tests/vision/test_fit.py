import itertools

import numpy as np

from teapluck.vision.fit import _ranks, fit_grid


def brute(pt, pb, ii, e=20):
    ka, kb = _ranks(len(pt), len(pb), e)
    feas = []
    for c in itertools.product(ii, ii, ii):
        v = np.array(c)
        st, sb = pt @ v, pb @ v
        for k in range(0, 511):
            if (st >= 10 * k).sum() >= ka and (sb >= 10 * k).sum() <= kb:
                feas.append((c, k))
    return feas


def test_grid_matches_brute_force_on_small_sample():
    rng = np.random.default_rng(1)
    pt = rng.normal([170, 190, 60], [12, 12, 10], (60, 3)).clip(0, 255).round().astype(np.int64)
    pb = rng.normal([80, 95, 50], [15, 15, 12], (60, 3)).clip(0, 255).round().astype(np.int64)
    r = fit_grid(pt, pb)
    assert r.feasible
    # the returned combinations meet Eq. 2 exactly
    for p in (r.best, r.first):
        v = np.array([round(p[0] * 20), round(p[1] * 20), round(p[2] * 20)])
        k = round(p[3] * 2)
        assert ((pt @ v) >= 10 * k).sum() > 0.98 * len(pt)
        assert ((pb @ v) >= 10 * k).sum() < 0.02 * len(pb)
    # first found equals a brute-force scan in paper order (x, y, z, T ascending)
    # restricted to the leading x values
    x0 = round(r.first[0] * 20)
    ii = range(-60, 61)
    for x in range(-60, x0):
        v = np.stack(np.meshgrid([x], ii, ii, indexing="ij"), -1).reshape(-1, 3)
        A = np.sort(pt @ v.T, axis=0)[len(pt) - _ranks(len(pt), len(pb), 20)[0]]
        B = np.sort(pb @ v.T, axis=0)[len(pb) - _ranks(len(pt), len(pb), 20)[1] - 1]
        assert not np.any(np.minimum(510, A // 10) >= np.maximum(0, B // 10 + 1))


def test_infeasible_returns_trade_off():
    rng = np.random.default_rng(2)
    same = rng.integers(0, 256, (80, 3))
    r = fit_grid(same[:40], same[40:])
    assert not r.feasible and r.best is not None and r.eps > 0.02
    assert 0 <= r.n_frac <= 1 and 0 <= r.m_frac <= 1


def test_infeasible_level_is_the_smallest_at_one_percent():
    """The bisection's answer: Eq. 2 relaxed to e is met by the returned
    combination, and no combination meets it at e - 0.01 (a full search)."""
    from teapluck.vision.fit import _pixels, _solve
    rng = np.random.default_rng(4)
    t = rng.integers(0, 256, (60, 3))
    b = np.clip(t + rng.integers(-40, 41, (60, 3)), 0, 255)
    r = fit_grid(t, b)
    assert not r.feasible and r.best is not None
    e = round(r.eps * 1000)
    assert r.n_frac > 1 - r.eps and r.m_frac < r.eps
    assert _solve(_pixels(t, "t"), _pixels(b, "b"), e - 10) is None
