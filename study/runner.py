"""Running many trials: seeds, process pools, summaries.

Trials are independent pure functions of ``(seed, params)``, so spreading
them over processes changes nothing but the wall time: results are put back
in seed order, and a study with ``jobs=1`` and one with ``jobs=8`` give the
same numbers bit for bit. Work is handed out in chunks of seeds (one pickled
``TrialParams`` per chunk, not per trial) so the pool's overhead stays small
next to a ~15 ms trial.

Trial seeds are ``seed, seed + 1, ...``: each trial's seed is printed in the
CSV, and ``teapluck-sim trial --seed S`` re-runs exactly that one.
"""
from __future__ import annotations

import os
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from teapluck.runtime.machine import OUTCOMES
from teapluck.study.stats import proportions
from teapluck.study.trial import TRUTH_OUTCOMES, TrialParams, TrialResult, run_trial

TABLE5 = ("success", "clamp_broken", "slipping", "incomplete")
"""Table 5's columns, in the paper's order (success first here)."""


def trial_seeds(seed: int, n: int) -> list[int]:
    """The seeds of a study's ``n`` trials."""
    return [seed + i for i in range(n)]


def default_jobs() -> int:
    """All the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_trials(seeds: Sequence[int], params: TrialParams) -> list[TrialResult]:
    """A chunk of trials: the unit handed to a worker (one pickled params
    for many seeds). Pure, like :func:`run_trial`."""
    return [run_trial(s, params) for s in seeds]


@dataclass
class ConditionResult:
    """All trials of one design (one set of :class:`TrialParams`)."""

    label: str
    params: TrialParams
    trials: list[TrialResult]
    value: Any = None  # the swept parameter's value, in a comparison

    def truth_table(self) -> dict[str, dict[str, Any]]:
        """Table 5's categories from the physical ground truth, with CIs."""
        return proportions((t.truth for t in self.trials), TRUTH_OUTCOMES)

    def machine_table(self) -> dict[str, dict[str, Any]]:
        """The same from the machine's own attempt records (what a rig reports)."""
        return proportions((t.outcome for t in self.trials), OUTCOMES)

    def agreement(self) -> float:
        """Share of trials the machine classified as the physics says; a
        truth of ``not_plucked`` counts as agreeing with a ``fault`` or
        ``slipping`` (the stem was lost or never held)."""
        ok = sum(1 for t in self.trials if _agrees(t))
        return round(ok / len(self.trials), 6) if self.trials else 0.0

    def summary(self) -> dict[str, Any]:
        return {"label": self.label, "value": self.value, "n": len(self.trials),
                "params": self.params.to_dict(), "truth": self.truth_table(),
                "machine": self.machine_table(), "agreement": self.agreement(),
                "mean_virtual_s": round(sum(t.t_s for t in self.trials) / max(1, len(self.trials)), 6)}


def _agrees(t: TrialResult) -> bool:
    if t.truth == t.outcome:
        return True
    return t.truth == "not_plucked" and t.outcome in ("fault", "slipping")


@dataclass
class RunStats:
    """How a batch of trials ran (not part of the results: wall time varies)."""

    trials: int = 0
    jobs: int = 1
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def trials_per_s(self) -> float:
        return self.trials / self.wall_s if self.wall_s > 0 else float("inf")


def run_conditions(conditions: Sequence[tuple[str, TrialParams]], seeds: Sequence[int],
                   jobs: int | None = None, chunksize: int | None = None,
                   executor: Executor | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   ) -> tuple[list[ConditionResult], RunStats]:
    """Run every seed under every condition (common random numbers: each
    design meets the same stems). ``jobs=1`` runs in this process; otherwise
    a :class:`ProcessPoolExecutor` (or the ``executor`` given) runs chunks.
    ``progress(done, total)`` is called as chunks finish, in order."""
    jobs = jobs or default_jobs()
    seeds = list(seeds)
    total = len(seeds) * len(conditions)
    t0 = time.perf_counter()
    out: list[list[TrialResult]] = [[] for _ in conditions]
    if jobs == 1 and executor is None:
        done = 0
        for i, (_, p) in enumerate(conditions):
            for s in seeds:
                out[i].append(run_trial(s, p))
                done += 1
                if progress and done % 100 == 0:
                    progress(done, total)
    else:
        # Enough chunks to keep every worker busy to the end, big enough that
        # pickling and scheduling stay negligible.
        cs = chunksize or max(1, min(50, total // (8 * jobs) or 1))
        tasks = [(i, seeds[k:k + cs]) for i in range(len(conditions))
                 for k in range(0, len(seeds), cs)]
        own = executor is None
        ex = executor or ProcessPoolExecutor(max_workers=jobs)
        try:
            results = ex.map(run_trials, [c for _, c in tasks],
                             [conditions[i][1] for i, _ in tasks])
            done = 0
            for (i, chunk), res in zip(tasks, results):
                out[i].extend(res)
                done += len(chunk)
                if progress:
                    progress(done, total)
        finally:
            if own:
                ex.shutdown()
    wall = time.perf_counter() - t0
    conds = [ConditionResult(label, p, out[i]) for i, (label, p) in enumerate(conditions)]
    return conds, RunStats(total, jobs, wall)


def run_study(params: TrialParams, trials: int, seed: int = 0, jobs: int | None = None,
              **kw: Any) -> tuple[ConditionResult, RunStats]:
    """``trials`` trials of one design; see :func:`run_conditions`."""
    conds, stats = run_conditions([("study", params)], trial_seeds(seed, trials), jobs, **kw)
    return conds[0], stats
