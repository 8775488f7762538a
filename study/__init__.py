"""Monte Carlo plucking study: the real controller against the
simulated finger, in virtual time, over many sampled stems.

:func:`run_trial` is the unit of work, a pure function of ``(seed,
TrialParams)``; :func:`run_study` spreads trials over processes and
summarises them with Wilson 95 % intervals; :func:`run_comparison` sweeps a
design parameter over the same stems; ``teapluck-sim`` (:mod:`.cli`) is the
command line. ``docs/study.md`` has the model, the results and how to hand a
larger study to Ray or Dask.
"""
from teapluck.study.compare import SWEEPS, Comparison, run_comparison
from teapluck.study.runner import (
    ConditionResult,
    run_conditions,
    run_study,
    run_trials,
    trial_seeds,
)
from teapluck.study.stats import wilson
from teapluck.study.trial import (
    TRUTH_OUTCOMES,
    TrialParams,
    TrialResult,
    run_trial,
    write_trial_log,
)

__all__ = ["SWEEPS", "TRUTH_OUTCOMES", "Comparison", "ConditionResult", "TrialParams", "TrialResult",
           "run_comparison", "run_conditions", "run_study", "run_trial", "run_trials", "trial_seeds",
           "wilson", "write_trial_log"]
