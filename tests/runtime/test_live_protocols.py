"""The live path against both protocol versions of the emulated board: a v2
board stops the clamp itself (the guarded close), a v1 board gets the
host-side stop as before; both logs record which and replay exactly."""
from __future__ import annotations

import pytest

from simhelpers import small_config
from teapluck.drivers.emulator import Emulator
from teapluck.replays.check import check_log
from teapluck.replays.logs import LogReader
from teapluck.runtime.live import LiveError, run_live


def _live(tmp_path, emu: Emulator, **cfg):
    c = small_config(run={"plucks": 1}, timeouts={"sensor_stale_ms": 500.0},
                     finger={"ack_timeout_ms": 250.0}, **cfg)  # real time on a loaded machine
    c.finger.port = emu.port
    log = tmp_path / "live.mcap"
    res, code = run_live(c, log, install_signals=False)
    return c, log, res, code


@pytest.mark.parametrize("protocol,stop", [(2, "device"), (1, "host")])
def test_live_pluck_with_either_protocol(tmp_path, protocol, stop):
    with Emulator(seed=3, protocol=protocol) as emu:
        cfg, log, res, code = _live(tmp_path, emu)
        limit = emu.firmware.guard.limit_n
    assert (code, res.exit_reason) == (0, "completed 1 attempts")
    assert cfg.control.clamp_stop == stop
    assert limit == (cfg.control.overforce_n if protocol == 2 else None)
    assert 4.0 <= res.attempts[0].clamped_at_n < 4.3
    msgs = list(LogReader(log).messages())
    cmds = [m.data["name"] for m in msgs if m.topic == "/finger/command"]
    guards = [m.data for m in msgs if m.topic == "/core/input" and m.data.get("kind") == "guard_done"]
    if protocol == 2:
        assert "guarded_close" in cmds and [g["reason"] for g in guards] == ["reached"]
        assert res.attempts[0].clamped_at_n == round(guards[0]["newtons"], 4)
    else:
        assert "guarded_close" not in cmds and not guards
    meta = LogReader(log).read_metadata()
    assert meta["firmware"]["protocol"] == protocol
    r = check_log(log)
    assert r.ok, r.divergence and r.divergence.describe()


def test_device_stop_refused_on_a_v1_board(tmp_path):
    with Emulator(seed=3, protocol=1) as emu:
        with pytest.raises(LiveError, match="clamp_stop: 'device' needs a finger speaking protocol 2"):
            _live(tmp_path, emu, control={"clamp_stop": "device"})
