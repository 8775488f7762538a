"""Proportions with Wilson score intervals.

Why Wilson and not the textbook ``p +- 1.96 sqrt(p(1-p)/n)``: the categories
of interest are rare (the paper saw 1 slip in 80 plucks), and the normal
approximation gives intervals that dip below 0 or collapse to zero width at
k = 0. Wilson's interval stays inside [0, 1] and keeps close to its nominal
coverage for small k.
"""
from __future__ import annotations

import math
from collections import Counter
from typing import Any, Iterable, Sequence

Z95 = 1.959963984540054  # two-sided 95 %


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float, float]:
    """(estimate, low, high) of a binomial proportion k/n."""
    if n <= 0:
        return 0.0, 0.0, 1.0
    p = k / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact at the ends (no 1e-18 residue)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return p, lo, hi


def proportions(values: Iterable[str], categories: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Count each category and attach its Wilson 95 % interval.

    Categories not listed but present are added at the end, so no trial is
    silently dropped from a table.
    """
    vals = list(values)
    n = len(vals)
    c = Counter(vals)
    cats = list(categories) + sorted(k for k in c if k not in categories)
    out: dict[str, dict[str, Any]] = {}
    for cat in cats:
        p, lo, hi = wilson(c.get(cat, 0), n)
        out[cat] = {"count": c.get(cat, 0), "n": n, "rate": round(p, 6),
                    "ci_low": round(lo, 6), "ci_high": round(hi, 6)}
    return out


def fmt_rate(cell: dict[str, Any]) -> str:
    """``92.5 % [85.0, 96.5]`` for a table cell."""
    return f"{100 * cell['rate']:.1f} % [{100 * cell['ci_low']:.1f}, {100 * cell['ci_high']:.1f}]"
