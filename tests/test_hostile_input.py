"""Hostile configuration and input: one-line errors naming the key or the
file, never a traceback; safety timeouts and thresholds have a safe
maximum; configuration reads are bounded; damaged JPEGs are counted
warnings naming the file."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from teapluck.runtime.cli import main as run_main
from teapluck.vision.cli import main as vision_main
from teapluck.vision.dataset import read_image


def _one_line_error(capsys, *names: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    for n in names:
        assert n in err, err
    return err


@pytest.mark.parametrize("setting,key", [
    ("sim.seed=-1", "sim.seed"),
    ("timeouts.clamp_s=inf", "timeouts.clamp_s"),
    ("timeouts.clamp_s=1e400", "timeouts.clamp_s"),
    ("timeouts.sensor_stale_ms=1e12", "timeouts.sensor_stale_ms"),
    ("timeouts.detect_s=1e9", "timeouts.detect_s"),
    ("control.overforce_n=1e9", "control.overforce_n"),
    ("control.release_force_n=5", "control.release_force_n"),
    ("positioner.homography=[[1,2,3],[2,4,6],[0,0,1]]", "positioner.homography"),
])
def test_bad_settings_are_one_line_errors_naming_the_key(setting, key, capsys):
    assert run_main(["--sim", "--no-log", "--quiet", "--set", setting]) == 2
    _one_line_error(capsys, key)


def test_bad_config_files_are_one_line_errors_naming_the_file(tmp_path, capsys):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    big = tmp_path / "big.toml"
    big.write_text("# padding\n" * 120_000)
    for path, what in ((binary, "not UTF-8"), (deep, "nested too deeply"), (big, "over 1 MB")):
        assert run_main(["--sim", "--no-log", "--quiet", "--config", str(path)]) == 2
        _one_line_error(capsys, str(path), what)


def test_config_from_dev_zero_is_refused_without_reading_it_all(capsys):
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero here")
    import resource

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert run_main(["--sim", "--no-log", "--quiet", "--config", "/dev/zero"]) == 2
    _one_line_error(capsys, "/dev/zero", "over 1 MB")
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 64 << 10  # kB: no growth


@pytest.fixture
def jpegs(tmp_path):
    img = (np.random.default_rng(1).random((120, 160, 3)) * 255).astype(np.uint8)
    good = cv2.imencode(".jpg", img)[1].tobytes()
    cut = tmp_path / "cut.jpg"
    cut.write_bytes(good[: len(good) // 2])
    flipped = bytearray(good)
    for i in range(len(good) // 2, len(good) // 2 + 40, 5):
        flipped[i] ^= 0xA5
    bad = tmp_path / "flipped.jpg"
    bad.write_bytes(bytes(flipped))
    ok = tmp_path / "good.jpg"
    ok.write_bytes(good)
    return ok, cut, bad


def test_damaged_jpegs_are_warnings_naming_the_file(jpegs):
    ok, cut, bad = jpegs
    warnings: list[str] = []
    read_image(ok, warnings)
    assert warnings == []
    read_image(cut, warnings)
    read_image(bad, warnings)
    assert len(warnings) == 2
    assert warnings[0].startswith(f"{cut}: Premature end of JPEG file")
    assert warnings[1].startswith(f"{bad}: Corrupt JPEG data")


def test_segment_out_must_be_an_image_file(jpegs, tmp_path, capsys):
    ok = jpegs[0]
    for out, what in ((tmp_path, "is a directory"), (tmp_path / "mask.txt", "end the name in")):
        assert vision_main(["segment", str(ok), "--out", str(out)]) == 2
        _one_line_error(capsys, str(out), what)
    assert vision_main(["segment", str(ok), "--out", str(tmp_path / "mask.png")]) == 0
