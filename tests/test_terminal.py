"""The conventions every console script shares: --version, help text on
every option, a description for every subcommand, the exit codes in
--help, a status line that fits the terminal."""
from __future__ import annotations

import argparse
import io

import pytest

from teapluck.drivers.emulator.cli import _parser as device_sim_parser
from teapluck.replays.cli import build_parser as replay_parser
from teapluck.runtime.cli import build_parser as run_parser
from teapluck.rig.cli import build_parser as rig_parser
from teapluck.study.cli import build_parser as sim_parser
from teapluck.vision.cli import build_parser as vision_parser
from teapluck.vocab.exits import EXIT_OK, EXIT_USAGE
from teapluck.vocab.terminal import StatusLine, version_string, walk_parsers

PARSERS = {"teapluck-run": run_parser, "teapluck-replay": replay_parser, "teapluck-sim": sim_parser,
           "teapluck-vision": vision_parser, "teapluck-device-sim": device_sim_parser,
           "teapluck-rig": rig_parser}


@pytest.mark.parametrize("prog", sorted(PARSERS))
def test_every_option_has_help_and_the_exit_codes_are_listed(prog):
    top = PARSERS[prog]()
    for name, p in walk_parsers(top):
        for a in p._actions:
            if a.help == argparse.SUPPRESS or isinstance(a, argparse._HelpAction):
                continue
            assert a.help, f"{name}: {'/'.join(a.option_strings) or a.dest} has no help"
        assert p.epilog and f"exit status: {EXIT_OK} " in p.epilog and f"; {EXIT_USAGE} " in p.epilog, \
            f"{name}: --help does not list the exit codes"
        if p is not top:
            assert p.description, f"{name}: no description"


@pytest.mark.parametrize("prog", sorted(PARSERS))
def test_version(prog, capsys):
    with pytest.raises(SystemExit) as e:
        PARSERS[prog]().parse_args(["--version"])
    assert e.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out == version_string() and out.split()[0] == "teapluck" and out.split()[1][0].isdigit()


def test_rig_config_help_says_what_each_subcommand_does_with_the_file():
    helps = {name.split()[-1]: next(a.help for a in p._actions if "--config" in a.option_strings)
             for name, p in walk_parsers(rig_parser()) if " " in name}
    assert "[calibration]" in helps["calibrate-force"] and "comments and order stay" in helps["calibrate-force"]
    assert "positioner.homography" in helps["calibrate-camera"]
    assert "never written" in helps["jog"] and "never written" in helps["selftest"]


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_status_line_fits_the_terminal_and_ends_on_the_final_state(monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    out = _Tty()
    line = StatusLine(True, out)
    line.show("cycle_clamp " + "x" * 300)
    line.close("stopped  attempt 3/3")
    drawn = out.getvalue().split("\r")
    assert all(len(d.replace("\x1b[K", "").rstrip("\n")) < 80 for d in drawn)
    assert drawn[-1] == "stopped  attempt 3/3\x1b[K\n"
