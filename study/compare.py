"""Design comparisons: one parameter swept, every value run on the same seeds.

Each comparison is a list of conditions (a label, the swept value, the
:class:`TrialParams`); :func:`run_comparison` runs them all in one process
pool and returns the per-condition results. Because every condition meets the
same stems (common random numbers), differences between conditions are the
design's, not the draw's; the Wilson intervals are still reported per
condition, which is conservative for the differences.

``clamp`` additionally breaks results down by stem diameter, the variable the
paper's argument is about (2.2.2: a preset stroke "fits a constant diameter").
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from teapluck.study.runner import ConditionResult, RunStats, run_conditions, trial_seeds
from teapluck.study.stats import proportions, wilson
from teapluck.study.trial import TRUTH_OUTCOMES, TrialParams


@dataclass(frozen=True)
class Sweep:
    """What a comparison varies: a :class:`TrialParams` field and its values."""

    name: str
    field: str  # TrialParams field ("clamp_mode" is special: see conditions())
    values: tuple[Any, ...]
    label: str  # axis label
    unit: str = ""
    index_scale: float = 1.0  # value x scale -> integer Rerun timeline
    index_name: str = ""


SWEEPS: dict[str, Sweep] = {
    "clamp": Sweep("clamp", "stroke_gap_mm", (1.2,), "clamp", "", 1000, "stroke_gap_um"),
    "noise": Sweep("noise", "noise_n", (0.0, 0.01, 0.02, 0.05, 0.1, 0.2), "force-sensor noise (1 sigma)",
                   "N", 1000, "noise_mN"),
    "latency": Sweep("latency", "latency_ms", (0.0, 5.0, 10.0, 20.0, 50.0, 100.0), "command latency",
                     "ms", 1000, "latency_us"),
    "speed": Sweep("speed", "slow_close_mm_s", (1.0, 2.0, 5.0, 10.0, 20.0), "closing speed (slow phase)",
                   "mm/s", 1000, "speed_um_s"),
    "force-target": Sweep("force-target", "clamp_force_n", (3.0, 3.25, 3.5, 3.75, 4.0),
                          "clamp force target", "N", 1000, "force_mN"),
}


def conditions(sweep: Sweep, base: TrialParams,
               values: Sequence[Any] | None = None) -> list[tuple[str, Any, TrialParams]]:
    """(label, value, params) per condition. For ``clamp`` the first condition
    is the force-feedback clamp and the values are stroke gaps (mm)."""
    vals = tuple(values) if values is not None else sweep.values
    if sweep.name == "clamp":
        out = [("force", None, base.with_(clamp_mode="force"))]
        out += [(f"stroke {g:g} mm", float(g), base.with_(clamp_mode="stroke", stroke_gap_mm=float(g)))
                for g in vals]
        return out
    return [(f"{v:g} {sweep.unit}".strip(), v, base.with_(**{sweep.field: v})) for v in vals]


@dataclass
class Comparison:
    sweep: Sweep
    seed: int
    results: list[ConditionResult]
    stats: RunStats
    diameter_bins: list[tuple[float, float]] = field(default_factory=list)

    def rows(self) -> list[dict[str, Any]]:
        """One row per condition: Table 5 from the ground truth, with CIs."""
        rows = []
        for c in self.results:
            t = c.truth_table()
            failed = sum(t[k]["count"] for k in ("clamp_broken", "slipping"))
            p, lo, hi = wilson(failed, len(c.trials))
            rows.append({"label": c.label, "value": c.value, "n": len(c.trials),
                         **{k: t[k] for k in TRUTH_OUTCOMES},
                         "broken_or_slipped": {"count": failed, "n": len(c.trials), "rate": round(p, 6),
                                               "ci_low": round(lo, 6), "ci_high": round(hi, 6)},
                         "agreement": c.agreement()})
        return rows

    def by_diameter(self) -> list[dict[str, Any]]:
        """Per condition and diameter bin: outcome shares with CIs."""
        out = []
        for c in self.results:
            for lo, hi in self.diameter_bins:
                sel = [t.truth for t in c.trials if lo <= t.diameter_mm < hi or
                       (hi == self.diameter_bins[-1][1] and t.diameter_mm == hi)]
                out.append({"label": c.label, "d_lo": lo, "d_hi": hi, "n": len(sel),
                            **proportions(sel, TRUTH_OUTCOMES)})
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"comparison": self.sweep.name, "seed": self.seed,
                "trials_per_condition": len(self.results[0].trials) if self.results else 0,
                "swept": self.sweep.field, "unit": self.sweep.unit,
                "rows": self.rows(), "by_diameter": self.by_diameter(),
                "conditions": [c.summary() for c in self.results]}


def diameter_bins(base: TrialParams, n: int = 6) -> list[tuple[float, float]]:
    lo, hi = base.stems.diameter_mm
    w = (hi - lo) / n
    return [(round(lo + i * w, 6), round(lo + (i + 1) * w, 6)) for i in range(n)]


def run_comparison(name: str, base: TrialParams, trials: int, seed: int = 0,
                   values: Sequence[Any] | None = None, jobs: int | None = None,
                   bins: int = 6, progress: Callable[[int, int], None] | None = None) -> Comparison:
    """Run comparison ``name`` (a key of :data:`SWEEPS`), ``trials`` per condition."""
    sweep = SWEEPS[name]
    conds = conditions(sweep, base, values)
    res, stats = run_conditions([(label, p) for label, _, p in conds], trial_seeds(seed, trials),
                                jobs, progress=progress)
    for r, (_, v, _) in zip(res, conds):
        r.value = v
    return Comparison(sweep, seed, res, stats, diameter_bins(base, bins))
