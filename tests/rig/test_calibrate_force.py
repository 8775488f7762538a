"""Force calibration against the firmware emulator: the known masses are hung
on the emulated gauge (``Emulator.set_load``) through the same callback the
command line uses to prompt the operator."""
from __future__ import annotations

import io
import re

import pytest

from teapluck.drivers.emulator import Emulator
from teapluck.drivers.physics import FingerParams
from teapluck.rig import cli
from teapluck.rig.calibrate import (
    CalPoint,
    apply_calibration,
    fit_calibration,
    parse_weights,
    run_calibration,
    store_calibration,
)
from teapluck.rig.link import G, RigError
from teapluck.runtime.config import load_config


def _hang(emu: Emulator, log: list | None = None):
    def place(mass_kg: float, i: int, n: int) -> None:
        if log is not None:
            log.append(mass_kg)
        emu.set_load(mass_kg * G)
    return place


def test_recovers_true_gain_within_noise(tmp_path, emulated_link):
    true = FingerParams(counts_per_newton=150.0, adc_offset=700.0, noise_counts=3.0)
    seen: list[float] = []
    with emulated_link(true, seed=11) as (emu, link):
        res = run_calibration(link, parse_weights("0,100g,200g,400g"), _hang(emu, seen),
                              samples=300, settle_s=0.0)
        assert seen == [0.0, 0.1, 0.2, 0.4]
        assert res.ok, res.problems
        # the fit's own uncertainty comes from the emulator's noise: 3 counts / sqrt(300)
        assert 0 < res.gain_stderr < 0.2
        assert abs(res.counts_per_newton - 150.0) < 4 * res.gain_stderr
        assert abs(res.zero_counts - 700.0) < 1.0
        assert res.residual_n < 0.005 and res.max_dev_n < res.limit_n
        assert [round(p.force_n, 4) for p in res.points] == [0.0, 0.9807, 1.9613, 3.9227]
        assert all(2.0 < p.raw_std < 4.0 and p.n == 300 for p in res.points)
        reading = apply_calibration(link, res)
        assert abs(reading - 0.4 * G) < 0.01
        assert emu.wait_for(lambda fw: fw.physics.cal_gain == pytest.approx(res.counts_per_newton))
    cfg = store_calibration(load_config(None), res, tmp_path / "t.toml")
    back = load_config(tmp_path / "t.toml").calibration
    assert back.counts_per_newton == pytest.approx(res.counts_per_newton)
    assert back.zero_counts == pytest.approx(res.zero_counts)
    assert back.residual_n == pytest.approx(res.residual_n)
    assert back.raw_min < 700 < 700 + 150 * 3.92 < back.raw_max and back.date == cfg.calibration.date
    assert back.date.startswith("20")


def test_cli_calibrates_device_and_config(tmp_path):
    path = tmp_path / "teapluck.toml"
    path.write_text("[run]\nplucks = 7\n")
    out = io.StringIO()
    with Emulator(seed=12) as emu:
        code = cli.main(["calibrate-force", "--port", emu.port, "--weights", "0,100g,200g,400g", "--yes",
                         "--samples", "150", "--settle", "0", "--config", str(path)],
                        stdout=out, hooks={"place_weight": _hang(emu)})
        gain = emu.physics.cal_gain
    assert code == 0, out.getvalue()
    cfg = load_config(path)
    assert cfg.run.plucks == 7  # the rest of the file survives
    assert cfg.calibration.counts_per_newton == pytest.approx(gain)
    assert abs(gain - 200.0) < 0.5
    text = out.getvalue()
    # the printed gain is the measured one (about 200: 199.99 as often as 200.01)
    said = re.search(r"gain ([0-9.]+) counts/N", text)
    assert said and float(said.group(1)) == pytest.approx(gain, abs=1e-3), text
    assert "residual RMS" in text and "written to" in text


def test_nonlinear_sensor_is_rejected(tmp_path):
    path = tmp_path / "teapluck.toml"
    out = io.StringIO()
    with Emulator(FingerParams(nonlinearity_counts_per_n2=4.0), seed=13) as emu:
        code = cli.main(["calibrate-force", "--port", emu.port, "--weights", "0,100g,200g,400g", "--yes",
                         "--samples", "100", "--settle", "0", "--config", str(path)],
                        stdout=out, hooks={"place_weight": _hang(emu)})
        assert emu.physics.cal_gain == 200.0  # the device's calibration was left alone
    assert code == 1
    assert "REJECTED: not linear enough" in out.getvalue()
    assert not path.exists()


def _pt(mass_g: float, raw: float, std: float = 2.0, lo: int = 100, hi: int = 3000) -> CalPoint:
    return CalPoint(mass_g / 1000, mass_g / 1000 * G, raw, std, 200, lo, hi)


def test_fit_checks():
    ok = fit_calibration([_pt(0, 512), _pt(100, 512 + 200 * 0.1 * G), _pt(400, 512 + 200 * 0.4 * G)])
    assert ok.ok and ok.counts_per_newton == pytest.approx(200.0) and ok.bow_n is not None
    two = fit_calibration([_pt(0, 512), _pt(400, 512 + 200 * 0.4 * G)])
    assert two.ok and any("linearity cannot be checked" in w for w in two.warnings)
    flat = fit_calibration([_pt(0, 512), _pt(400, 512.5)])
    assert not flat.ok and "was the weight hanging" in flat.problems[0]
    reverse = fit_calibration([_pt(0, 512), _pt(400, 100)])
    assert any("did not rise" in p for p in reverse.problems)
    sat = fit_calibration([_pt(0, 512), _pt(400, 4095, hi=4095)])
    assert any("saturated" in p for p in sat.problems)
    outlier = fit_calibration([_pt(0, 512), _pt(100, 512 + 200 * 0.1 * G + 30), _pt(200, 512 + 200 * 0.2 * G),
                               _pt(400, 512 + 200 * 0.4 * G)])
    assert not outlier.ok and "100 g is" in outlier.problems[0]


@pytest.mark.parametrize("text, why", [("0,abc", "not a mass"), ("0", "non-zero"), ("", "empty"),
                                       ("100g,0.1kg", "twice")])
def test_bad_weights(text, why):
    with pytest.raises(RigError, match=why):
        parse_weights(text)


def test_weights_parse():
    assert parse_weights("100g, 0.4kg") == [0.0, 0.1, 0.4]
    assert parse_weights("0,250") == [0.0, 0.25]


def test_cli_bad_input_exit_2(capsys):
    assert cli.main(["calibrate-force", "--port", "/dev/nonexistent-teapluck", "--weights", "0,x"]) == 2
    assert "--weights" in capsys.readouterr().err
    assert cli.main(["calibrate-force", "--port", "/dev/nonexistent-teapluck", "--yes"]) == 2
    assert "no such port" in capsys.readouterr().err


def test_cli_prompts_the_operator(tmp_path):
    """Without --yes each point waits for Enter; the 'operator' here hangs
    the weight the prompt asked for, then presses Enter."""
    with Emulator(seed=14) as emu:
        class Operator(io.StringIO):
            masses = iter([0.0, 0.1, 0.4])

            def readline(self, *a):  # type: ignore[override]
                emu.set_load(next(self.masses) * G)
                return "\n"
        out = io.StringIO()
        code = cli.main(["calibrate-force", "--port", emu.port, "--weights", "100g,400g", "--samples", "100",
                         "--settle", "0", "--config", str(tmp_path / "c.toml")], stdout=out, stdin=Operator())
    text = out.getvalue()
    assert code == 0, text
    assert "[1/3] remove every weight" in text and "[3/3] hang 400 g (3.9227 N) on the gauge" in text
    assert "press Enter" in text
    # input ending early is an error that names the fix
    with Emulator(seed=15) as emu:
        code = cli.main(["calibrate-force", "--port", emu.port, "--config", str(tmp_path / "d.toml")],
                        stdout=io.StringIO(), stdin=io.StringIO(""))
    assert code == 2 and not (tmp_path / "d.toml").exists()
