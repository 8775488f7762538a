"""Fitting the linear rule the paper's way (Sec. 2.1.2, Eq. 2), exactly.

Grid: x, y, z in [-3, 3] step 0.05 (121 values each) and T in [0, 255] step
0.5 (511 values): 9.05e8 combinations. Eq. 2: ``n > 0.98 N`` tender pixels
and ``m < 0.02 M`` background pixels meet ``x R + y G + z B >= T``.

Exact integer arithmetic: with x = i/20 etc. the score times 20 is the
integer ``S = iR + jG + lB`` and ``S >= 10 k`` means score >= T_k = k/2. For a
fixed (i, j, l) let ``A`` be the ceil-th largest tender S that must pass
(``n >= floor(0.98 N) + 1``) and ``B`` the first background S that must fail
(the ``(ceil(0.02 M))``-th largest); the feasible T are exactly the grid
values with ``B < 10 k <= A`` -- order statistics, no loop over T.

Not all 1.77e6 (x, y, z) are scored: a branch-and-bound over boxes of the
grid bounds A from above (pixel values are >= 0, so each pixel's score in a
box is at most its score at the box's upper corner) and B from below, and
drops a box when no T can be feasible in it, or when it can beat neither the
first-found nor the best-margin combination found so far (box centres are
scored exactly at each level to provide these). Every surviving single
(x, y, z) is scored exactly, so the answers equal a full scan.

Two answers: **first found** in the paper's iteration order (x, then y, then
z, then T, each ascending from its lower bound) and **max margin**: the
combination whose feasible band of separating planes is widest in RGB units,
``(A - B) / |(i, j, l)|``, with T in the middle of its feasible range. The
max-margin combination is the default (it does not depend on iteration order
and tolerates colour noise best). When Eq. 2 cannot be met, the relaxed rule
``n > (1 - e) N, m < e M`` is solved for the smallest e (bisection to 0.01
on yes/no searches that stop at the first feasible combination, then one
full search at that level) and its max-margin combination is returned with ``feasible = False`` and
the achieved n/N and m/M.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

IDX = 60  # coefficient index range -60..60 -> -3..3 step 0.05
KMAX = 510  # T index 0..510 -> 0..255 step 0.5


@dataclass(frozen=True)
class FitResult:
    feasible: bool  # Eq. 2 met (at the requested level)
    eps: float  # the level actually solved: 0.02 when feasible
    first: tuple[float, float, float, float] | None  # paper iteration order
    best: tuple[float, float, float, float] | None  # max margin (default)
    margin: float  # of best, RGB units
    n_frac: float  # achieved n/N of best
    m_frac: float  # achieved m/M of best
    evaluated: int  # (x, y, z) scored exactly
    n_tender: int
    n_background: int

    @property
    def params(self) -> tuple[float, float, float, float] | None:
        return self.best

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _ranks(n_t: int, n_b: int, e_milli: int) -> tuple[int, int]:
    """(kA, kb): need >= kA tender passing, <= kb background passing."""
    ka = (1000 - e_milli) * n_t // 1000 + 1  # n > (1-e) N
    kb = -(-e_milli * n_b // 1000) - 1  # m < e M
    return ka, kb


def _kth_largest(S: np.ndarray, k: int) -> np.ndarray:
    n = S.shape[1]
    return np.partition(S, n - k, axis=1)[:, n - k]


def _bounds(lo: np.ndarray, hi: np.ndarray, P_t: np.ndarray, P_b: np.ndarray, ka: int, kb: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """Upper bound of A and lower bound of B over each box (rows of lo/hi)."""
    A = np.empty(len(lo), np.int64)
    B = np.empty(len(lo), np.int64)
    step = max(1, 4_000_000 // max(len(P_t), len(P_b), 1))
    for s in range(0, len(lo), step):
        e = slice(s, s + step)
        A[e] = _kth_largest(hi[e] @ P_t, ka)
        B[e] = _kth_largest(lo[e] @ P_b, kb + 1) if kb + 1 <= P_b.shape[1] else -(10 ** 9)
    return A, B


def _krange(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    kmin = np.maximum(0, np.floor_divide(B, 10) + 1)
    kmax = np.minimum(KMAX, np.floor_divide(A, 10))
    return kmin, kmax


def _lexkey(c: np.ndarray) -> np.ndarray:
    return ((c[:, 0] + IDX) * 121 + (c[:, 1] + IDX)) * 121 + (c[:, 2] + IDX)


def _solve(P_t: np.ndarray, P_b: np.ndarray, e_milli: int, witness: bool = False) -> dict[str, Any] | None:
    """Branch-and-bound at level ``e_milli``/1000: None when nothing is
    feasible, else the first-found and max-margin answers. With
    ``witness=True`` it stops at the first feasible combination it scores
    (a yes/no answer for the bisection: the margin search is what costs)."""
    ka, kb = _ranks(P_t.shape[1], P_b.shape[1], e_milli)
    lo = np.array([[-IDX] * 3], np.int64)
    hi = np.array([[IDX] * 3], np.int64)
    best_m, best = -np.inf, None
    first_key, first = np.iinfo(np.int64).max, None
    evaluated = 0
    while len(lo):
        # exact score of the box centres: incumbents
        c = (lo + hi) // 2
        A, B = _bounds(c, c, P_t, P_b, ka, kb)
        evaluated += len(c)
        kmin, kmax = _krange(A, B)
        ok = kmin <= kmax
        if witness and ok.any():
            return {"witness": True}
        if ok.any():
            norm = np.sqrt((c[ok] ** 2).sum(1)).astype(float)
            marg = np.where(norm > 0, (A[ok] - B[ok]) / np.maximum(norm, 1e-12), -np.inf)
            j = int(np.argmax(marg))
            if marg[j] > best_m:
                cc = c[ok][j]
                best_m = float(marg[j])
                best = (cc, int((kmin[ok][j] + kmax[ok][j]) // 2))
            keys = _lexkey(c[ok])
            j = int(np.argmin(keys))
            if keys[j] < first_key:
                first_key, first = int(keys[j]), (c[ok][j], int(kmin[ok][j]))
        leaf = np.all(lo == hi, axis=1)
        lo, hi = lo[~leaf], hi[~leaf]
        if not len(lo):
            break
        # bound and prune
        A, B = _bounds(lo, hi, P_t, P_b, ka, kb)
        kmin, kmax = _krange(A, B)
        # nearest point of the box to the origin, for the margin bound
        near = np.clip(0, lo, hi)
        nn = np.sqrt((near ** 2).sum(1)).astype(float)
        mub = np.where(nn > 0, (A - B) / np.maximum(nn, 1e-12), np.inf)
        keep = (kmin <= kmax) & ((mub > best_m) | (_lexkey(lo) < first_key))
        lo, hi = lo[keep], hi[keep]
        if not len(lo):
            break
        # split along the widest axis
        ax = np.argmax(hi - lo, axis=1)
        r = np.arange(len(lo))
        mid = (lo[r, ax] + hi[r, ax]) // 2
        hi1 = hi.copy()
        hi1[r, ax] = mid
        lo2 = lo.copy()
        lo2[r, ax] = mid + 1
        lo, hi = np.vstack([lo, lo2]), np.vstack([hi1, hi])
    if best is None:
        return None
    return {"best": best, "margin": best_m, "first": first, "evaluated": evaluated}


def _pixels(rgb: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(rgb)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise ValueError(f"{name}: expected a non-empty N x 3 array of R, G, B values, got shape {a.shape}")
    if a.dtype != np.uint8 and (np.any(a < 0) or np.any(a > 255) or np.any(a != np.round(a))):
        raise ValueError(f"{name}: R, G, B values must be integers 0..255")
    return a.astype(np.int64).T.copy()  # 3 x N


def _params(c: np.ndarray, k: int) -> tuple[float, float, float, float]:
    return (round(float(c[0]) / 20, 2), round(float(c[1]) / 20, 2), round(float(c[2]) / 20, 2), k / 2)


def _achieved(p: tuple[float, float, float, float], P_t: np.ndarray, P_b: np.ndarray) -> tuple[float, float]:
    i, j, l = (int(round(v * 20)) for v in p[:3])
    k = int(round(p[3] * 2))
    v = np.array([i, j, l])
    return float(np.mean(v @ P_t >= 10 * k)), float(np.mean(v @ P_b >= 10 * k))


def fit_grid(tender_rgb: np.ndarray, background_rgb: np.ndarray, eps: float = 0.02) -> FitResult:
    """Search the paper's grid for Eq. 2 (``eps`` = 0.02) on R, G, B rows."""
    P_t, P_b = _pixels(tender_rgb, "tender pixels"), _pixels(background_rgb, "background pixels")
    e0 = int(round(eps * 1000))
    sol = _solve(P_t, P_b, e0)
    feasible = sol is not None
    e = e0
    if not feasible:
        # bisection on yes/no answers (cheap), then one full search at the level found
        lo_e, hi_e = e0, 500
        ok_hi = _solve(P_t, P_b, hi_e, witness=True) is not None
        while not ok_hi and hi_e < 1000:
            lo_e, hi_e = hi_e, min(1000, hi_e + 250)
            ok_hi = _solve(P_t, P_b, hi_e, witness=True) is not None
        while ok_hi and hi_e - lo_e > 10:  # resolution 0.01
            mid = (lo_e + hi_e) // 2
            if _solve(P_t, P_b, mid, witness=True) is None:
                lo_e = mid
            else:
                hi_e = mid
        sol, e = (_solve(P_t, P_b, hi_e) if ok_hi else None), hi_e
    if sol is None:
        return FitResult(False, 1.0, None, None, 0.0, 0.0, 0.0, 0, P_t.shape[1], P_b.shape[1])
    best = _params(*sol["best"])
    first = _params(*sol["first"]) if sol["first"] is not None else None
    nf, mf = _achieved(best, P_t, P_b)
    return FitResult(feasible, e / 1000, first, best, round(sol["margin"], 4), nf, mf,
                     int(sol["evaluated"]), P_t.shape[1], P_b.shape[1])


def average(results: list[FitResult], which: str = "best") -> tuple[float, float, float, float] | None:
    """Table 1's 'average' row over per-image fits."""
    ps = [getattr(r, which) for r in results if getattr(r, which) is not None]
    if not ps:
        return None
    return tuple(round(float(v), 3) for v in np.mean(np.array(ps), axis=0))  # type: ignore[return-value]
