"""``teapluck-sim``: Monte Carlo plucking studies on the simulated finger.

::

    teapluck-sim study   [--trials N] [--seed S] [--stems FILE.toml] [--diameter LO,HI] ... [--out DIR] [--jobs J]
    teapluck-sim compare {clamp,noise,latency,speed,force-target,all} [--values V,...] [...]
    teapluck-sim trial   --seed S [--log out.mcap] [...]

Exit status: 0 on success, 2 for bad input (a bad flag, range or file).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from teapluck.vocab.cluster import EXECUTORS, ClusterError, executor_for
from teapluck.vocab.errors import ConfigError
from teapluck.vocab.exits import EXIT_OK, EXIT_USAGE
from teapluck.vocab.terminal import add_conventions, exit_epilog, pipe_safe, progress, progress_wanted, setup_logging

PROG = "teapluck-sim"
EPILOG = exit_epilog({EXIT_OK: "done", EXIT_USAGE: "bad input (a bad flag, range or file; no cluster to run on)"})

def _add_common(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("stems (uniform ranges LO,HI; override --stems FILE)")
    g.add_argument("--stems", metavar="FILE.toml", help="study file: [stems], [trial], config sections")
    g.add_argument("--diameter", metavar="LO,HI", help="stem diameter, mm (default 0.8,2.5)")
    g.add_argument("--stiffness", metavar="LO,HI", help="transverse stiffness, N/mm (default 18,32)")
    g.add_argument("--friction", metavar="LO,HI", help="jaw-stem friction coefficient (default 0.45,0.7)")
    g.add_argument("--strength", metavar="LO,HI", help="tensile strength per mm diameter, N/mm (default 1.2,1.8)")
    g.add_argument("--crush", metavar="LO,HI", help="crush force base, N (+1.5 N/mm; default 5,7)")
    g.add_argument("--placement", metavar="SIGMA", type=float, help="placement error 1 sigma, mm (default 0.7)")
    c = p.add_argument_group("controller and rig")
    c.add_argument("--clamp-mode", choices=("force", "stroke"), help="force feedback (default) or preset stroke")
    c.add_argument("--stroke-gap", type=float, metavar="MM", help="jaw gap of the preset stroke (default 1.2)")
    c.add_argument("--clamp-force", type=float, metavar="N", help="clamp force target, 3..4 N (default 4)")
    c.add_argument("--noise", type=float, metavar="N", help="force-sensor noise, 1 sigma (default 0.01 N)")
    c.add_argument("--latency-ms", type=float, metavar="MS", help="command latency (default 0)")
    c.add_argument("--slow-close", type=float, metavar="MM_S", help="slow closing speed (default 2 mm/s)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="any configuration key, e.g. control.pull_mm_s=12 (repeatable)")


def _add_run(p: argparse.ArgumentParser, trials: int) -> None:
    p.add_argument("--trials", type=int, default=trials, help=f"trials (per condition; default {trials})")
    p.add_argument("--seed", type=int, default=0, help="first trial seed (trials use seed, seed+1, ...)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all CPUs)")
    p.add_argument("--out", default="study-out", metavar="DIR", help="output folder (default study-out)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--rerun", action="store_true", help="also write the curves as a Rerun .rrd")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where the trials run: local (--jobs processes here; default) or dask (a "
                        "dask.distributed LocalCluster of --jobs workers on 127.0.0.1 without dashboard, or "
                        "--scheduler's cluster; needs pip install 'teapluck[cluster]'). The results are the "
                        "same, byte for byte")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="--executor dask: a running dask scheduler instead of a LocalCluster")
    add_conventions(p, quiet="print only the tables (no progress, no summary line)", version=False)


def build_parser() -> argparse.ArgumentParser:
    # imported when used: --help and bad options answer before the simulation loads
    from teapluck.study.compare import SWEEPS

    ap = argparse.ArgumentParser(prog="teapluck-sim", description=(
        "Monte Carlo runs of the real controller (core + plucking machine) against the simulated "
        "finger in virtual time: Table 5's outcomes with 95 % CIs, and design comparisons."), epilog=EPILOG)
    add_conventions(ap, verbosity=False)
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND",
                            help="study: Table 5; compare: a design sweep; trial: one trial again")
    s = sub.add_parser("study", help="Table 5 over sampled stems, with 95 %% CIs", epilog=EPILOG,
                       description="Table 5 over sampled stems, with 95 %% CIs: writes study.json, trials.csv, "
                                   "table5.md (and plots) to --out")
    _add_run(s, 1000)
    _add_common(s)
    c = sub.add_parser("compare", help="sweep one design parameter over the same stems", epilog=EPILOG,
                       description="Sweep one design parameter over the same stems (common random numbers)")
    c.add_argument("what", choices=sorted(SWEEPS) + ["all"], help="the parameter to sweep, or all of them")
    c.add_argument("--values", metavar="V,...", help="values to sweep (clamp: stroke gaps in mm)")
    c.add_argument("--bins", type=int, default=6, help="diameter bins for the clamp breakdown")
    _add_run(c, 400)
    _add_common(c)
    t = sub.add_parser("trial", help="re-run one trial, optionally writing its MCAP log", epilog=EPILOG,
                       description="Re-run one trial (its seed is in trials.csv), optionally writing its MCAP log")
    t.add_argument("--seed", type=int, required=True, help="the trial's seed")
    add_conventions(t, version=False)
    t.add_argument("--log", metavar="OUT.mcap", help="write the trial's log (teapluck-replay --check it)")
    t.add_argument("--json", action="store_true", help="print the result as JSON")
    _add_common(t)
    return ap


def params_from_args(args: argparse.Namespace) -> Any:
    """Defaults <- study file <- flags."""
    # imported when used: --help and bad options answer before the simulation loads
    from teapluck.study.distributions import check_stems, params_from_toml, parse_range
    from teapluck.runtime.config import parse_sets
    from teapluck.study.trial import TrialParams

    params = params_from_toml(args.stems) if args.stems else TrialParams()
    st: dict[str, Any] = {}
    for flag, key in (("diameter", "diameter_mm"), ("stiffness", "stiffness"), ("friction", "friction"),
                      ("strength", "strength_per_mm"), ("crush", "crush_base")):
        v = getattr(args, flag)
        if v is not None:
            st[key] = parse_range(f"--{flag}", v)
    if args.placement is not None:
        st["placement_sigma_mm"] = args.placement
    if st:
        params = params.with_(stems=st)
        check_stems(params.stems)
    for flag, key in (("clamp_mode", "clamp_mode"), ("stroke_gap", "stroke_gap_mm"),
                      ("clamp_force", "clamp_force_n"), ("noise", "noise_n"),
                      ("latency_ms", "latency_ms"), ("slow_close", "slow_close_mm_s")):
        v = getattr(args, flag)
        if v is not None:
            params = params.with_(**{key: v})
    sets = parse_sets(args.set)
    if sets:
        params = params.with_(overrides=params.overrides + tuple(sets))
    if params.noise_n < 0 or params.latency_ms < 0:
        raise ConfigError("--noise and --latency-ms must be >= 0")
    params.config()
    return params


@pipe_safe
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args, PROG)

    try:
        params = params_from_args(args)
        if args.cmd == "trial":
            return _trial(args, params)
        if getattr(args, "trials", 1) < 1:
            raise ConfigError("--trials: must be >= 1")
        with executor_for(args.executor, args.scheduler, args.jobs) as ex:
            if args.cmd == "study":
                return _study(args, params, ex)
            return _compare(args, params, ex)
    except (ConfigError, ClusterError) as e:
        print(f"teapluck-sim: {e}", file=sys.stderr)
        return EXIT_USAGE


class _Progress:
    """``progress(done, total)`` for the runner: the shared bar (trials,
    rate, ETA) while there is something to show."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.on = progress_wanted(args)
        self.bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            self.bar = progress(total, "trials", "trial", enabled=self.on)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _study(args: argparse.Namespace, params: Any, executor: Any = None) -> int:
    # imported when used: --help and bad options answer before the simulation loads
    from teapluck.study import report
    from teapluck.study.runner import run_study

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bar = _Progress(args)
    try:
        cond, stats = run_study(params, args.trials, args.seed, args.jobs, progress=bar, executor=executor)
    finally:
        bar.close()
    report.write_json(out / "study.json", report.study_dict(cond, args.seed))
    report.write_trials_csv(out / "trials.csv", [cond])
    md = report.table5_markdown(cond)
    (out / "table5.md").write_text(md + "\n")
    print(md)
    files = ["study.json", "trials.csv", "table5.md"]
    files += _plots(args, out, lambda: [report.plot_study(cond, out / "table5.png")])
    if args.rerun:
        report.write_rerun(out / "study.rrd", study=cond)
        files.append("study.rrd")
    if not args.quiet:
        print(f"\n{stats.trials} trials in {stats.wall_s:.1f} s ({stats.trials_per_s:.0f} trials/s, "
              f"{stats.jobs} jobs); wrote {', '.join(str(out / f) for f in files)}")
    return EXIT_OK


def _compare(args: argparse.Namespace, params: Any, executor: Any = None) -> int:
    # imported when used: --help and bad options answer before the simulation loads
    from teapluck.study import report
    from teapluck.study.compare import SWEEPS, run_comparison

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = sorted(SWEEPS) if args.what == "all" else [args.what]
    if args.values and len(names) > 1:
        raise ConfigError("--values: give one comparison, not 'all'")
    comps = []
    for name in names:
        values = None
        if args.values:
            values = [v.strip() if SWEEPS[name].field == "clamp_mode" else float(v)
                      for v in args.values.split(",")]
        bar = _Progress(args)
        try:
            comp = run_comparison(name, params, args.trials, args.seed, values, args.jobs, args.bins,
                                  progress=bar, executor=executor)
        finally:
            bar.close()
        comps.append(comp)
        stem = f"compare_{name.replace('-', '_')}"
        report.write_json(out / f"{stem}.json", comp.to_dict())
        report.write_comparison_csv(out / f"{stem}.csv", comp)
        report.write_trials_csv(out / f"{stem}_trials.csv", comp.results)
        md = report.comparison_markdown(comp)
        (out / f"{stem}.md").write_text(md + "\n")
        print(f"## {name}\n\n{md}\n")
        files = [f"{stem}.json", f"{stem}.csv", f"{stem}_trials.csv", f"{stem}.md"]
        files += _plots(args, out, lambda: [report.plot_comparison(comp, out / f"{stem}.png")])
        if not args.quiet:
            st = comp.stats
            print(f"{st.trials} trials in {st.wall_s:.1f} s ({st.trials_per_s:.0f} trials/s, "
                  f"{st.jobs} jobs); wrote {', '.join(str(out / f) for f in files)}\n")
    if args.rerun:
        path = report.write_rerun(out / "compare.rrd", comps)
        if not args.quiet:
            print(f"wrote {path} (open with: rerun {path})")
    return EXIT_OK


def _plots(args: argparse.Namespace, out: Path, make) -> list[str]:
    # imported when used: --help and bad options answer before the simulation loads
    from teapluck.study import report

    if args.no_plots:
        return []
    if not report.plots_available():
        print("teapluck-sim: matplotlib is not installed: no plots "
              "(pip install 'teapluck[study]'); tables, CSV and JSON are written", file=sys.stderr)
        return []
    return [p.name for p in make()]


def _trial(args: argparse.Namespace, params: Any) -> int:
    # imported when used: --help and bad options answer before the simulation loads
    from teapluck.study.trial import run_trial, write_trial_log

    res = write_trial_log(args.seed, params, args.log) if args.log else run_trial(args.seed, params)
    if args.json:
        print(json.dumps(res.to_dict(), indent=2, sort_keys=True))
    else:
        print(f"trial seed {res.seed}: {res.truth} (machine: {res.outcome}); stem {res.diameter_mm:.3f} mm, "
              f"crush {res.crush_force_n:.2f} N, strength {res.strength_n:.2f} N, friction {res.friction:.3f}; "
              f"clamped at {res.clamped_at_n:.3f} N, peak {res.peak_force_n:.3f} N, pull {res.pull_mm:.2f} mm, "
              f"{res.t_s:.3f} s virtual, {res.events} events")
        if res.detail:
            print(f"  {res.detail}")
        if args.log:
            print(f"wrote {args.log} (check it: teapluck-replay --check {args.log})")
    return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
