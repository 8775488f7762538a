"""The command lines as a user meets them."""
from __future__ import annotations

import subprocess
import sys

from teapluck.runtime.cli import main as run_main


def test_run_sim_prints_table(tmp_path, capsys):
    log = tmp_path / "a.mcap"
    rc = run_main(["--sim", "--plucks", "2", "--seed", "1", "--log", str(log),
                   "--set", "camera.width=320", "--set", "camera.height=240"])
    out = capsys.readouterr().out
    assert rc == 0 and log.exists()
    assert "Table 5" in out and "success rate" in out and "completed 2 attempts" in out


def test_port_fails_clearly_without_traceback():
    p = subprocess.run([sys.executable, "-m", "teapluck.runtime.cli", "--port", "/dev/ttyACM0", "--no-log"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0
    assert "Traceback" not in p.stderr and "/dev/ttyACM0" in p.stderr


def test_bad_set_names_the_key(capsys):
    assert run_main(["--sim", "--set", "control.clamp_force_n=9"]) == 2
    assert "control.clamp_force_n" in capsys.readouterr().err
    assert run_main(["--sim", "--set", "oops"]) == 2


def test_needs_a_target(capsys):
    assert run_main([]) == 2
    assert "--sim" in capsys.readouterr().err


def test_print_config(capsys):
    assert run_main(["--print-config", "--set", "control.clamp_force_n=3.5"]) == 0
    assert "clamp_force_n = 3.5" in capsys.readouterr().out


def test_help_explains_options(capsys):
    for main_ in (run_main,):
        try:
            main_(["--help"])
        except SystemExit as e:
            assert e.code == 0
    out = capsys.readouterr().out
    for flag in ("--sim", "--port", "--plucks", "--seed", "--log", "--realtime", "--list-ports"):
        assert flag in out


def test_dependent_settings_may_come_in_either_order(capsys):
    model = "tests/vision/data/tiny_valid.onnx"
    for sets in (["vision.model=file", f"vision.model_file={model}"],
                 [f"vision.model_file={model}", "vision.model=file"]):
        args = ["--print-config"] + [a for s in sets for a in ("--set", s)]
        assert run_main(args) == 0, capsys.readouterr().err
        out = capsys.readouterr().out
        assert 'model = "file"' in out and model in out
    assert run_main(["--print-config", "--set", "vision.model=file"]) == 2
    assert "vision.model_file: required" in capsys.readouterr().err
