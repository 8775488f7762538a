"""Jog: soft limits refuse (and the device is not moved), moves by steps and
mm, the interactive mode fed from a list of lines, the direction check."""
from __future__ import annotations

import io

import pytest

from teapluck.drivers.emulator import Emulator
from teapluck.rig import cli
from teapluck.rig.jog import Jogger, parse_move, run_interactive
from teapluck.rig.link import RigError, SoftLimits
from teapluck.runtime.config import Config

SOFT = SoftLimits(steps_per_mm=200.0, gap_open_mm=6.0, min_gap_mm=0.0, max_lift_mm=25.0)


def test_soft_limits():
    SOFT.check("b_switch", 1200, (0, 0, 0))
    with pytest.raises(RigError, match=r"refused: b_switch to 1201 steps .* 0\.\.1200 steps"):
        SOFT.check("b_switch", 1201, (0, 0, 0))
    with pytest.raises(RigError, match="below home"):
        SOFT.check("a_pull", -1, (0, 0, 0))
    SOFT.check("a_pull", 5000, (0, 0, 0))
    with pytest.raises(RigError, match="lift of the mandrel"):
        SOFT.check("a_pull", 5001, (0, 0, 0))
    # A-switch closes relative to A-pull: its window moves with the lift
    SOFT.check("a_switch", 1700, (0, 500, 0))
    with pytest.raises(RigError, match=r"relative to a_pull \(at 500 steps\)"):
        SOFT.check("a_switch", 1701, (0, 500, 0))
    with pytest.raises(RigError, match="below home"):
        SOFT.check("a_switch", 499, (0, 500, 0))
    narrow = SoftLimits(200.0, 6.0, min_gap_mm=0.5)
    assert narrow.range("b_switch", (0, 0, 0)) == (0, 1100)


def test_parse_move():
    assert parse_move("a+ 100", 200) == ("a_switch", 100)
    assert parse_move("b- 0.5mm", 200) == ("b_switch", -100)
    assert parse_move("A_PULL+2mm", 200) == ("a_pull", 400)
    assert parse_move("l+ 1mm", 200) == ("lift", 200)
    for bad in ("z+ 1", "a 100", "a+ 1.5"):
        with pytest.raises(RigError):
            parse_move(bad, 200)


def test_cli_refuses_beyond_soft_limit_and_moves_within():
    with Emulator(seed=31) as emu:
        out = io.StringIO()
        code = cli.main(["jog", "--port", emu.port, "--motor", "b_switch", "--mm", "6.5"], stdout=out)
        assert code == 2 and "refused: b_switch to 1300 steps" in out.getvalue()
        assert max(m.pos for m in emu.physics.motors) == 0  # nothing moved
        out = io.StringIO()
        code = cli.main(["jog", "--port", emu.port, "--motor", "b_switch", "--steps", "300"], stdout=out)
        assert code == 0, out.getvalue()
        assert "b_switch   300 ( 1.50 mm)" in out.getvalue() and "gap upper 6.00 mm, lower 4.50 mm" in out.getvalue()


def test_interactive_and_direction_check(emulated_link):
    with emulated_link(seed=32) as (emu, link):
        jog = Jogger(link, SoftLimits.from_config(Config()), speed_mm_s=10.0)
        lines = ["a+ 100", "l+ 1mm", "b+ 0.25mm", "a+ 5000", "nonsense", "s", "h", "q", "a+ 100"]
        said: list[str] = []
        errors = run_interactive(jog, lines, said.append)
        assert len(errors) == 2 and errors[0].startswith("refused: a_switch") and "not a command" in errors[1]
        assert any("a_switch   300" in s and "a_pull   200" in s and "b_switch    50" in s for s in said)
        assert said[-1].startswith("homed:") and jog.positions() == (0, 0, 0)  # q stopped before the last line
        asked: list[str] = []
        checks = jog.check_directions(lambda q: asked.append(q) or True)
        assert [c.motor for c in checks] == ["a_switch", "a_pull", "b_switch"] and all(c.ok for c in checks)
        assert "upper pair (A) closes" in asked[0] and "rises" in asked[1]
        assert jog.check_directions(lambda q: False)[0].ok is False  # the operator saw it go wrong
        assert jog.positions() == (0, 0, 0)
