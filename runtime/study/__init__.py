"""Monte Carlo plucking study (issue 7): the real controller against the
simulated finger, in virtual time, over many sampled stems.

:func:`run_trial` is the unit of work, a pure function of ``(seed,
TrialParams)``; :func:`run_study` spreads trials over processes and
summarises them with Wilson 95 % intervals; :mod:`.compare` sweeps design
parameters; ``teapluck-sim`` (:mod:`.cli`) is the command line.
"""
from teapluck.runtime.study.trial import TRUTH_OUTCOMES, TrialParams, TrialResult, run_trial

__all__ = ["TRUTH_OUTCOMES", "TrialParams", "TrialResult", "run_trial"]
