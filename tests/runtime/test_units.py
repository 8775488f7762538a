"""Unit tests of the core's parts: clock, events, detectors, config, diagram."""
from __future__ import annotations

from pathlib import Path

import pytest

from teapluck.runtime.config import Config, load_config
from teapluck.runtime.detectors import DropFromPeak, RisingThreshold, SettledBelow
from teapluck.vocab.clock import VirtualClock, ms
from teapluck.vocab.errors import ConfigError
from teapluck.vocab.events import (
    Detections,
    ForceSample,
    MotorState,
    MotorStatus,
    StopRequest,
    Timeout,
    event_from_dict,
)
from teapluck.vocab.targets import Target

ROOT = Path(__file__).resolve().parents[2]


def f(n: float, t: int = 0) -> ForceSample:
    return ForceSample(t, t // 1000, 0, n)


def test_virtual_clock_never_goes_back():
    c = VirtualClock()
    c.advance_to(ms(5))
    c.advance_to(ms(1))
    assert c.now_ns() == 5_000_000 and c.is_virtual


@pytest.mark.parametrize("ev", [
    f(1.25, 1000),
    MotorStatus(5, 5, (MotorState(1, True), MotorState(2, False, True), MotorState(3, False, False, True))),
    Detections(7, 3, 7, (Target((1, 2, 3, 4), 12, (2.5, 4.0), (2.5, 6.0), 0.9),)),
    Timeout(9, "clamp"), StopRequest(11, "SIGINT"),
])
def test_event_round_trip(ev):
    assert event_from_dict(ev.to_dict()) == ev


def test_rising_threshold_fires_at_level():
    d = RisingThreshold("force_reached", 4.0)
    assert not d.update(f(3.99)) and d.update(f(4.0)) and d.value == 4.0


def test_settled_below_needs_consecutive_samples():
    d = SettledBelow("released", 0.1, 3)
    seq = [0.05, 0.05, 0.3, 0.05, 0.05]
    assert not any(d.update(f(v)) for v in seq)
    assert d.update(f(0.0))


def test_drop_from_peak_separation_vs_slip():
    sep = DropFromPeak("separated", 0.35, 0.15, window=1)
    vals = [4.0, 4.2, 4.5, 5.0, 4.1]
    assert [sep.update(f(v)) for v in vals] == [False, False, False, False, True]
    slip = DropFromPeak("separated", 0.35, 0.15, window=1)
    assert not any(slip.update(f(v)) for v in [4.0, 4.5, 5.0, 4.8, 4.8])  # kept most of the rise


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"control\.clamp_force_n.*3\.0\.\.4\.0"):
        Config.from_dict({"control": {"clamp_force_n": 5}})
    with pytest.raises(ConfigError, match=r"unknown key control\.clamp"):
        Config.from_dict({"control": {"clamp": 4}})
    with pytest.raises(ConfigError, match=r"unknown section \[nope\]"):
        Config.from_dict({"nope": {}})
    with pytest.raises(ConfigError, match=r"finger\.ack_timeout_ms: must be within 1\.0\.\.2000\.0 ms, got 0"):
        Config.from_dict({"finger": {"ack_timeout_ms": 0}})
    with pytest.raises(ConfigError, match=r"finger\.retries: must be within 0\.\.20, got 50$"):
        Config.from_dict({"finger": {"retries": 50}})
    with pytest.raises(ConfigError, match=r"timeouts\.clamp_s: must be a number"):
        Config.from_dict({"timeouts": {"clamp_s": "fast"}})
    bad = tmp_path / "bad.toml"
    bad.write_text("[control\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="no such configuration file"):
        load_config(tmp_path / "missing.toml")


def test_config_toml_round_trip(tmp_path):
    cfg = Config()
    cfg.set("control.clamp_force_n", 3.5)
    p = tmp_path / "t.toml"
    p.write_text(cfg.to_toml())
    assert load_config(p).to_dict() == cfg.to_dict()


def test_readme_diagram_is_generated_from_machine():
    from teapluck.runtime.diagram import readme_block

    text = (ROOT / "README.md").read_text()
    assert readme_block() in text, "run: python -m teapluck.runtime.diagram --write README.md"
