"""The clamp stopped on the device (protocol 2's guarded close) against the
host-side stop (protocol 1), on the simulated rig: the same machine, chosen by
``control.clamp_stop``, recorded and replayed."""
from __future__ import annotations

import pytest
from simhelpers import small_config

from teapluck.replays.check import check_log
from teapluck.runtime.config import settle_clamp_stop
from teapluck.runtime.recorder import MemoryRecorder
from teapluck.runtime.run import build_sim, run_sim
from teapluck.study.trial import TrialParams, run_trial
from teapluck.vocab.commands import ClearFault, GuardedClose, Home
from teapluck.vocab.errors import ConfigError


def run(recorder=None, **sections):
    cfg = small_config(**sections)
    settle_clamp_stop(cfg.control, cfg.sim.protocol)
    rec = recorder or MemoryRecorder(keep_inputs=True)
    core, machine, source, world = build_sim(cfg, rec)
    from teapluck.vocab.events import Start

    source.inject(Start(0))
    core.run()
    core.finger.close()
    return cfg, rec, machine, core


def names(rec, kind="command"):
    return [d.get("name") or d.get("detector") for k, d in rec.outputs if k == kind]


def test_the_simulated_finger_is_a_v2_device_and_stops_the_clamp() -> None:
    cfg, rec, machine, core = run()
    assert cfg.control.clamp_stop == "device" and core.finger.info["protocol"] == 2
    cmds = names(rec)
    assert "guarded_close" in cmds and "velocity" not in cmds
    assert "clamp" not in names(rec, "detector")  # no host-side threshold on the clamp
    guards = [ev for _, ev in rec.inputs if ev.kind == "guard_done"]
    reached = [g for g in guards if g.reason == "reached"]
    assert reached and all(4.0 <= g.newtons < 4.1 for g in reached)
    clamps = [t for k, t in rec.outputs if k == "transition" and t["trigger"] == "force_reached"]
    assert len(clamps) == len(reached) and all("device stopped the close" in t["why"] for t in clamps)
    recorded = [a.clamped_at_n for a in machine.attempts if a.clamped_at_n]
    assert recorded == [round(g.newtons, 4) for g in reached]  # the force at the device's stop


def test_a_v1_finger_keeps_the_host_side_stop() -> None:
    cfg, rec, machine, core = run(sim={"protocol": 1})
    assert cfg.control.clamp_stop == "host" and core.finger.info["protocol"] == 1
    cmds = names(rec)
    assert "guarded_close" not in cmds and "velocity" in cmds and "stop" in cmds
    assert "clamp" in names(rec, "detector")
    assert not [ev for _, ev in rec.inputs if ev.kind == "guard_done"]
    assert sum(a.outcome == "success" for a in machine.attempts) >= 2


def test_host_stop_can_be_chosen_on_a_v2_finger() -> None:
    cfg, rec, _, _ = run(control={"clamp_stop": "host"})
    assert "guarded_close" not in names(rec) and "clamp" in names(rec, "detector")


def test_device_stop_needs_protocol_2() -> None:
    cfg = small_config(control={"clamp_stop": "device"}, sim={"protocol": 1})
    with pytest.raises(ConfigError, match="clamp_stop: 'device' needs a finger speaking protocol 2"):
        run_sim(cfg, None)
    with pytest.raises(ConfigError, match="control.clamp_stop: must be one of"):
        small_config(control={"clamp_stop": "finger"})
    with pytest.raises(ConfigError, match="sim.protocol: must be 1 or 2"):
        small_config(sim={"protocol": 3})


@pytest.mark.parametrize("protocol", [1, 2])
def test_logs_record_the_resolved_stop_and_replay(tmp_path, protocol) -> None:
    path = tmp_path / "run.mcap"
    cfg = small_config(sim={"protocol": protocol})
    res = run_sim(cfg, path)
    assert res.summary["counts"]["success"] >= 2
    assert cfg.control.clamp_stop == ("device" if protocol == 2 else "host")  # before the log began
    # the replay builds its machine from the logged configuration: "auto" would
    # give the host-side stop and diverge from a v2 run
    r = check_log(path)
    assert r.ok, r.divergence and r.divergence.describe()


def test_device_overforce_is_the_machines_overforce_and_is_cleared_before_homing() -> None:
    """A force limit just above the clamp force: the pull's tension on the
    gauge trips it. The device stops, opens and latches; the machine goes
    to fault_overforce (next target) and clears the latch before it homes."""
    cfg, rec, machine, core = run(control={"overforce_n": 4.3}, run={"plucks": 2})
    faults = [ev for _, ev in rec.inputs if ev.kind == "device_fault"]
    assert faults and all(f.code == "overforce" for f in faults)
    assert core.finger.guard.trips == len(faults)
    trans = [(t["trigger"], t["dest"]) for k, t in rec.outputs if k == "transition"]
    assert ("overforce", "fault_overforce") in trans and ("device_fault", "fault_device") not in trans
    cmds = [d["name"] for k, d in rec.outputs if k == "command"]
    for i, c in enumerate(cmds):
        if c == "clear_fault":
            assert cmds[i + 1] == "home"
    assert cmds.count("clear_fault") == len(faults)
    assert not core.finger.guard.latched and machine.n_attempts == 2
    assert "fault" not in core.exit_reason


def test_device_stop_is_immune_to_host_latency() -> None:
    """The same stem, closed at 5 mm/s with every command 50 ms late: the
    host-side stop runs on past 4 N and crushes it; the device's does not."""
    base = TrialParams(latency_ms=50.0, slow_close_mm_s=5.0)
    host, dev = run_trial(21, base), run_trial(21, base.with_(protocol=2))
    assert host.truth == "clamp_broken"
    assert dev.truth == "success" and 4.0 <= dev.clamped_at_n < 4.15


def test_finger_commands_round_trip() -> None:
    from teapluck.vocab.commands import command_from_dict

    for c in (GuardedClose(("a_switch", "b_switch"), 400.0, 4.0), ClearFault(), Home(10.0)):
        assert command_from_dict(c.to_dict()) == c
