"""The plucking study: trials, statistics, reproducibility, the
preset-stroke claim, trial logs and the CLI."""
from __future__ import annotations

import json
import pickle

import pytest

from teapluck.replays.check import check_log
from teapluck.runtime.config import Config
from teapluck.study import TrialParams, report, run_trial
from teapluck.study.cli import main as sim_main
from teapluck.study.compare import run_comparison
from teapluck.study.distributions import params_from_toml
from teapluck.study.runner import run_conditions, run_study, trial_seeds
from teapluck.study.stats import wilson
from teapluck.study.trial import write_trial_log
from teapluck.vocab.errors import ConfigError


def test_wilson_matches_known_values():
    p, lo, hi = wilson(74, 80)  # the paper's total
    assert p == 0.925 and round(lo, 3) == 0.846 and round(hi, 3) == 0.965
    p, lo, hi = wilson(0, 50)
    assert p == 0 and lo == 0 and 0.07 < hi < 0.072
    assert wilson(0, 0) == (0.0, 0.0, 1.0)


def test_trial_is_pure_and_picklable():
    params = TrialParams()
    a, b = run_trial(7, params), run_trial(7, params)
    assert a == b
    assert pickle.loads(pickle.dumps(params)) == params
    assert pickle.loads(pickle.dumps(a)) == a
    assert a.truth == a.outcome == "success"
    assert 4.0 <= a.clamped_at_n <= 4.2  # the real machine stopped at 4 N


def test_stems_depend_on_the_seed_only():
    """Common random numbers: every design meets the same stem for a seed."""
    a = run_trial(3, TrialParams())
    b = run_trial(3, TrialParams(clamp_mode="stroke", noise_n=0.1, latency_ms=20.0))
    assert (a.diameter_mm, a.strength_n, a.friction) == (b.diameter_mm, b.strength_n, b.friction)


def test_small_study_reproducible_bit_for_bit():
    params = TrialParams()
    c1, _ = run_study(params, 40, seed=11, jobs=2)
    c2, _ = run_study(params, 40, seed=11, jobs=2)
    c3, _ = run_study(params, 40, seed=11, jobs=1)
    j = [json.dumps(report.study_dict(c, 11), sort_keys=True) for c in (c1, c2, c3)]
    assert j[0] == j[1] == j[2]
    assert [t.seed for t in c1.trials] == trial_seeds(11, 40)
    c4, _ = run_study(params, 40, seed=12, jobs=1)
    assert json.dumps(report.study_dict(c4, 11), sort_keys=True) != j[0]


def test_files_reproducible(tmp_path):
    for d in ("a", "b"):
        assert sim_main(["study", "--trials", "30", "--seed", "5", "--out", str(tmp_path / d),
                         "--no-plots", "--quiet", "--jobs", "2"]) == 0
    for f in ("study.json", "trials.csv", "table5.md"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    data = json.loads((tmp_path / "a" / "study.json").read_text())
    assert data["n"] == 30 and sum(v["count"] for v in data["truth"].values()) == 30


def test_preset_stroke_breaks_or_slips_more_stems_when_diameters_vary():
    """The paper's argument (2.2.2), checked in the model: a preset stroke
    crushes thick stems and fails to hold thin ones; force feedback adapts."""
    base = TrialParams()  # diameters 0.8..2.5 mm
    comp = run_comparison("clamp", base, 150, seed=100, values=[1.2], jobs=2)
    rows = {r["label"]: r for r in comp.rows()}
    force, stroke = rows["force"], rows["stroke 1.2 mm"]
    bad = lambda r: r["clamp_broken"]["count"] + r["slipping"]["count"] + r["not_plucked"]["count"]
    assert bad(stroke) >= bad(force) + 45  # >= 30 percentage points on 150 stems
    assert stroke["broken_or_slipped"]["ci_low"] > force["broken_or_slipped"]["ci_high"]
    assert stroke["clamp_broken"]["count"] > 20 and force["clamp_broken"]["count"] == 0
    assert force["success"]["rate"] > 0.85


def test_preset_stroke_is_fine_for_the_diameter_it_was_set_for():
    """...and the model is not rigged against it: stems of one diameter,
    a stroke set for ~4 N on them, pluck as well as with force feedback."""
    base = TrialParams(stems=TrialParams().stems.__class__(diameter_mm=(1.5, 1.5)))
    res, _ = run_conditions([("force", base), ("stroke", base.with_(clamp_mode="stroke", stroke_gap_mm=1.32))],
                            trial_seeds(0, 40), jobs=2)
    f, s = (c.truth_table()["success"]["rate"] for c in res)
    assert s >= 0.9 and f >= 0.9


def test_latency_default_is_unchanged_and_latency_overshoots():
    base = TrialParams()
    a = run_trial(21, base)
    assert run_trial(21, base.with_(latency_ms=0.0)) == a
    assert a.truth == "success"
    # the same stem, closed at 5 mm/s with the stop arriving 50 ms late: the
    # jaws run on past 4 N and crush it (Table 5's "clips broken", and the
    # paper's "motors did not stop in time")
    late = run_trial(21, base.with_(latency_ms=50.0, slow_close_mm_s=5.0))
    assert late.truth == "clamp_broken" and late.outcome != "success"


def test_trial_log_passes_replay_check(tmp_path):
    params = TrialParams(latency_ms=10.0)
    path = tmp_path / "trial.mcap"
    res = write_trial_log(158, params, path)
    assert res == run_trial(158, params)  # the logged trial is the same trial
    r = check_log(path)
    assert r.ok, r.divergence and r.divergence.describe()
    assert r.inputs == res.events


def test_study_file_and_flags(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[stems]\ndiameter_mm = [1.0, 2.0]\nplacement_sigma_mm = 0.2\n'
                 '[trial]\nnoise_n = 0.05\n[control]\npull_mm_s = 12.0\n[physics]\ncross_sensitivity = 0.3\n')
    p = params_from_toml(f)
    assert p.stems.diameter_mm == (1.0, 2.0) and p.noise_n == 0.05
    assert p.config().control.pull_mm_s == 12.0 and dict(p.finger) == {"cross_sensitivity": 0.3}
    bad = tmp_path / "bad.toml"
    bad.write_text("[stems]\ndiameter = [1, 2]\n")
    with pytest.raises(ConfigError, match="stems.diameter"):
        params_from_toml(bad)
    assert sim_main(["trial", "--seed", "1", "--diameter", "2,1"]) == 2
    assert sim_main(["trial", "--seed", "1", "--clamp-force", "5"]) == 2
    assert sim_main(["trial", "--seed", "1", "--set", "control.nope=1"]) == 2


def test_cli_compare_and_trial(tmp_path, capsys):
    out = tmp_path / "o"
    assert sim_main(["compare", "noise", "--values", "0,0.2", "--trials", "12", "--out", str(out),
                     "--no-plots", "--quiet", "--rerun"]) == 0
    data = json.loads((out / "compare_noise.json").read_text())
    assert [r["value"] for r in data["rows"]] == [0.0, 0.2]
    assert (out / "compare_noise.csv").exists() and (out / "compare.rrd").stat().st_size > 0
    log = tmp_path / "t.mcap"
    assert sim_main(["trial", "--seed", "4", "--log", str(log)]) == 0
    assert "trial seed 4" in capsys.readouterr().out
    assert check_log(log).ok


def test_stroke_mode_is_a_config_option():
    cfg = Config()
    cfg.update({"control": {"clamp_mode": "stroke", "stroke_gap_mm": 1.3}})
    cfg.check()
    with pytest.raises(ConfigError, match="clamp_mode"):
        cfg.control.clamp_mode = "preset"


def test_trial_params_take_their_defaults_from_the_config() -> None:
    from teapluck.runtime.config import ControlConfig, SimConfig

    t, c = TrialParams(), ControlConfig()
    assert (t.clamp_mode, t.stroke_gap_mm, t.clamp_force_n, t.slow_close_mm_s) == \
        (c.clamp_mode, c.stroke_gap_mm, c.clamp_force_n, c.slow_close_mm_s)
    assert t.noise_n == SimConfig().force_noise_n
