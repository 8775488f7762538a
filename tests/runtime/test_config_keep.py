"""The configuration a person keeps: validated on every construction and
change in the Python API, printed with units and allowed values as comments
(valid TOML that loads back), and calibrations that change only their own
keys of a commented file."""
from __future__ import annotations

import copy
import dataclasses
import io
import pickle

import numpy as np
import pytest

from teapluck.runtime.cli import main as run_main
from teapluck.runtime.config import Config, ConfigError, ControlConfig, load_config, tomllib
from teapluck.runtime.config_toml import update_config_file
from teapluck.rig import cli as rig_cli


def test_assignment_is_validated_and_leaves_the_value():
    cfg = Config()
    with pytest.raises(ConfigError) as e:
        cfg.control.clamp_force_n = 12
    assert str(e.value) == "control.clamp_force_n: must be within 3.0..4.0 N (the paper's window), got 12.0"
    assert cfg.control.clamp_force_n == 4.0
    with pytest.raises(ConfigError, match=r"timeouts\.clamp_s: must be a number, got 'fast'"):
        cfg.timeouts.clamp_s = "fast"
    with pytest.raises(ConfigError, match=r"unknown key control\.clamp_forse_n"):
        cfg.control.clamp_forse_n = 3.5  # a typo is not a new attribute
    with pytest.raises(ConfigError, match=r"recovery\.link_lost: only 'halt' is safe"):
        cfg.recovery.link_lost = "retry"
    with pytest.raises(ConfigError, match=r"must be a ControlConfig"):
        cfg.control = {"clamp_force_n": 3.5}
    cfg.control.clamp_force_n = 3.5
    assert cfg.control.clamp_force_n == 3.5 and isinstance(cfg.control.clamp_force_n, float)


def test_construction_and_replace_are_validated():
    with pytest.raises(ConfigError, match=r"control\.overforce_n: must be above control\.clamp_force_n"):
        ControlConfig(overforce_n=3.5)
    with pytest.raises(ConfigError, match=r"control\.clamp_force_n"):
        dataclasses.replace(Config().control, clamp_force_n=2.0)
    assert dataclasses.replace(Config().control, clamp_force_n=3.2).clamp_force_n == 3.2


def test_update_changes_keys_together_or_not_at_all():
    cfg = Config()
    # each alone breaks a rule that ties them; together they fit
    cfg.update({"control": {"slow_close_mm_s": 30.0, "fast_close_mm_s": 40.0}})
    assert (cfg.control.slow_close_mm_s, cfg.control.fast_close_mm_s) == (30.0, 40.0)
    with pytest.raises(ConfigError, match=r"control\.clamp_force_n"):
        cfg.update({"control": {"pull_mm": 5.0, "clamp_force_n": 9.0}})
    assert cfg.control.pull_mm == 8.0  # nothing of the failed update applied


def test_homography_is_not_an_alias_and_copies_stay_validated():
    h = [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]]
    cfg = Config()
    cfg.positioner.homography = h
    h[0][0] = 99.0
    assert cfg.positioner.homography[0][0] == 0.5
    for other in (copy.deepcopy(cfg), pickle.loads(pickle.dumps(cfg))):
        assert other == cfg
        with pytest.raises(ConfigError):
            other.control.clamp_force_n = 12


def test_every_key_is_documented():
    for sec in dataclasses.fields(Config):
        for f in dataclasses.fields(getattr(Config(), sec.name)):
            assert f.metadata.get("doc"), f"{sec.name}.{f.name} has no doc"


def test_print_config_is_commented_toml_that_loads_back(capsys):
    assert run_main(["--print-config", "--set", "control.clamp_force_n=3.5", "--seed", "9"]) == 0
    text = capsys.readouterr().out
    assert "clamp_force_n = 3.5  # N; 3.0..4.0 (the paper's window); stop closing here" in text
    assert "fps = 10.0  # frames/s; 0.1..240;" in text
    assert "kind = \"synthetic\"  # one of synthetic, opencv, folder;" in text
    keys = [ln for ln in text.splitlines() if ln and not ln.startswith(("#", "["))]
    assert keys and all("  # " in ln for ln in keys)
    want = Config()
    want.update({"control": {"clamp_force_n": 3.5}, "sim": {"seed": 9}})
    assert Config.from_dict(tomllib.loads(text)).to_dict() == want.to_dict()


COMMENTED = """# our rig in the east field
[control]
clamp_force_n = 3.5  # the young shoots bruise at 4 N
"""


def test_calibrate_camera_keeps_the_users_file(tmp_path):
    path = tmp_path / "teapluck.toml"
    path.write_text(COMMENTED)
    pairs = tmp_path / "pairs.csv"
    grid = [(x, y) for x in (60, 320, 580) for y in (50, 240, 430)]
    pairs.write_text("px_x,px_y,mm_x,mm_y\n" + "".join(f"{x},{y},{0.2 * x - 30:.3f},{0.3 * y + 4:.3f}\n"
                                                       for x, y in grid))
    assert rig_cli.main(["calibrate-camera", "--pairs", str(pairs), "--config", str(path)],
                        stdout=io.StringIO()) == 0
    text = path.read_text()
    assert text.startswith(COMMENTED)  # the user's three lines, comments and all, unchanged
    added = text[len(COMMENTED):].strip().splitlines()
    assert added[0] == "[positioner]" and len(added) == 2 and added[1].startswith("homography = [[")
    cfg = load_config(path)
    assert cfg.control.clamp_force_n == 3.5
    assert not np.allclose(cfg.positioner.homography, Config().positioner.homography)


def test_update_config_file_replaces_a_key_in_place(tmp_path):
    path = tmp_path / "teapluck.toml"
    path.write_text(COMMENTED + "\n[calibration]\n# from the bench\nzero_counts = 1.0\n")
    update_config_file(path, {"calibration": {"zero_counts": 712.5, "counts_per_newton": 150.0}})
    lines = path.read_text().splitlines()
    assert lines[:3] == COMMENTED.splitlines()
    assert lines[lines.index("[calibration]") + 1:] == ["# from the bench", "zero_counts = 712.5",
                                                          "counts_per_newton = 150.0"]
    before = path.read_text()
    with pytest.raises(ConfigError, match=r"calibration\.raw_max: must be >= calibration\.raw_min"):
        update_config_file(path, {"calibration": {"raw_min": 10, "raw_max": 5}})
    assert path.read_text() == before  # a change that does not validate leaves the file alone
    (tmp_path / "bad.toml").write_text("[control\n")
    with pytest.raises(ConfigError, match="bad.toml: not valid TOML"):
        update_config_file(tmp_path / "bad.toml", {"run": {"plucks": 3}})

