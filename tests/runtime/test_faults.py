"""Every fault path, by fault injection into the in-process simulated rig, in
virtual time: the machine goes to the right fault state, makes the finger
safe (emergency stop: motors stop, grippers open) in the same step, says why,
follows its recovery policy, and the log replays exactly."""
from __future__ import annotations

import pytest
from simhelpers import small_config

from teapluck.replays.check import check_log
from teapluck.replays.logs import LogReader
from teapluck.runtime.run import run_sim
from teapluck.vocab.targets import Target

# fault injected -> (fault state, why contains, run halts?, outcome of the attempt)
CASES = {
    "overforce": ("fault_overforce", "overforce", False, "fault"),
    "slip": ("fault_slip", "without separating", False, "slipping"),
    "stem_lost": ("fault_stem_lost", "jaws closed on nothing", False, "fault"),
    "link_lost": ("fault_link_lost", "link lost", True, "fault"),
    "sensor_stale": ("fault_sensor_stale", "force sensor stale", True, "fault"),
    "motor_stall": ("fault_motor_stall", "stall", True, "fault"),
    "stuck_sensor": ("fault_sensor_stuck", "force sensor stuck", True, "fault"),
}


def _run(tmp_path, fault: str, at: float = 1.2):
    log = tmp_path / f"{fault}.mcap"
    res = run_sim(small_config(sim={"fault": fault, "fault_at_s": at}), log)
    msgs = list(LogReader(log).messages())
    return log, res, msgs


@pytest.mark.parametrize("fault", sorted(CASES))
def test_fault_path(tmp_path, fault):
    state, why, halts, outcome = CASES[fault]
    log, res, msgs = _run(tmp_path, fault, 0.5 if fault == "motor_stall" else 1.2)
    trans = [m.data for m in msgs if m.topic == "/machine/transition"]
    into = [t for t in trans if t["dest"] == state]
    assert into, f"never reached {state}: {[t['dest'] for t in trans]}"
    first = into[0]
    assert why in first["why"]
    cmds = [m.data for m in msgs if m.topic == "/finger/command"]
    assert any(c["name"] == "estop" and c["seq"] == first["seq"] for c in cmds), "no safe action"
    # ... and it is the first command of that step: no STOP of the phase left goes before it
    step = [c["name"] for c in cmds if c["seq"] == first["seq"]]
    assert step[0] == "estop" and "stop" not in step, step
    assert res.attempts[0].outcome == outcome
    if halts:
        assert res.faulted and why in res.exit_reason
        assert trans[-1]["dest"] == state  # halted there, for the operator
    else:
        assert not res.faulted and res.exit_reason == "completed 3 attempts"
        assert any(t["trigger"] == "recover" for t in trans)
    assert check_log(log).ok


def test_slip_retries_same_target_then_moves_on(tmp_path):
    _, res, _ = _run(tmp_path, "slip")
    a = res.attempts
    assert [x.retry for x in a] == [0, 1, 2]
    assert a[0].target == a[1].target == a[2].target


def test_overforce_moves_to_next_target(tmp_path):
    _, res, _ = _run(tmp_path, "overforce")
    assert res.attempts[0].outcome == "fault"
    assert res.attempts[1].target != res.attempts[0].target


def test_timeout_reports_force(tmp_path):
    _, res, msgs = _run(tmp_path, "offset_drift")
    trans = [m.data for m in msgs if m.topic == "/machine/transition"]
    t = next(t for t in trans if t["dest"] == "fault_timeout")
    assert "open timed out (force reads" in t["why"]
    assert res.faulted  # the gauge never reads 0 N again: halt rather than guess


def test_crushed_stems_are_clamp_broken(tmp_path):
    _, res, _ = _run(tmp_path, "crush")
    assert [a.outcome for a in res.attempts] == res.summary["true_outcomes"]
    assert res.summary["counts"]["clamp_broken"] >= 2


@pytest.mark.parametrize("state", ["idle", "cycle_detect", "cycle_approach", "cycle_clamp",
                                   "cycle_pull", "cycle_open", "cycle_reset", "fault_slip"])
def test_stop_request_from_every_state(state):
    """A stop in any state ends the run: estop in that very step when the
    finger may be moving, and the machine says why."""
    from teapluck.runtime.recorder import MemoryRecorder
    from teapluck.runtime.run import build_sim
    from teapluck.vocab.events import Start, StopRequest, Timeout

    cfg = small_config(sim={"fault": "slip"} if state.startswith("fault") else {})
    rec = MemoryRecorder()
    core, machine, source, _ = build_sim(cfg, rec)
    if state != "idle":
        source.inject(Start(0))
    visits = 0
    while machine.state != state or (state == "cycle_detect" and visits < 2):
        prev = machine.state
        name, due = core._next_deadline()
        ev = core.source.next_event(due)
        core.dispatch(ev if ev is not None else Timeout(due, name))
        if machine.state == state and prev != state:
            visits += 1
        assert not core.finished
        if state == "idle":
            break
    core.dispatch(StopRequest(core.now_ns, "test"))
    assert core.finished and machine.state == "stopped"
    assert "stop requested: test" in core.exit_reason
    cmds = [d["name"] for k, d in rec.outputs if k == "command" and d["seq"] == core.seq]
    if state not in ("idle",) and not state.startswith("fault"):
        assert "estop" in cmds, state


def _target(box: tuple[int, int, int, int], pick: tuple[float, float], conf: float) -> Target:
    return Target(box=box, area=box[2] * box[3], centroid=(box[0] + box[2] / 2, box[1] + box[3] / 2),
                  picking_point=pick, confidence=conf)


def test_a_target_flickering_between_two_outlines_is_retried_then_given_up() -> None:
    """A small detection whose outline flips between two shapes from frame to
    frame (its picking point 21 px apart, more than the 12 px verify radius)
    is the same target for a retry, and once it is not seen where it was it
    is given up like one that used its retries, not retried afresh (else the
    finger closes on nothing at the pair's two spots in turn, for ever)."""
    from teapluck.runtime.recorder import MemoryRecorder
    from teapluck.runtime.run import build_sim

    _, machine, _, _ = build_sim(small_config(), MemoryRecorder())
    a = _target((1232, 593, 30, 39), (1242.0, 632.0), 0.81)
    b = _target((1232, 593, 39, 45), (1261.0, 642.0), 0.80)  # the same shoot in the next frame
    other = _target((100, 100, 40, 40), (120.0, 140.0), 0.9)
    machine._retry = (a, 1)  # a closed on nothing once and is being retried
    assert machine._choose((b, other)) is b
    weak = _target((300, 300, 40, 40), (320.0, 340.0), 0.5)
    machine._retry = (a, 1)
    assert machine._choose((weak,)) is weak  # a is not in this frame: given up
    assert machine._choose((a, weak)) is weak and machine._choose((b, weak)) is weak
    machine.n_attempts += machine.cfg.recovery.forget_after + 1  # long after: tried again
    assert machine._choose((a, weak)) is a


def test_a_target_given_up_again_at_the_same_place_stays_given_up_longer() -> None:
    """A false target (a leaf the camera keeps taking for a shoot) given up,
    forgotten and given up again stays given up forget_after times
    forget_backoff the second time, and times its square the third; another
    place's first give-up lasts forget_after. forget_backoff = 1 is the
    plain forget_after every time."""
    from teapluck.runtime.recorder import MemoryRecorder
    from teapluck.runtime.run import build_sim

    leaf = _target((300, 300, 20, 20), (310.0, 320.0), 0.9)
    moved = _target((302, 301, 20, 20), (312.0, 321.0), 0.9)  # the same leaf in a later frame
    other = _target((600, 300, 20, 20), (610.0, 320.0), 0.5)
    for backoff, spans in ((2.0, (10, 20, 40)), (1.0, (10, 10, 10))):
        cfg = small_config()
        cfg.recovery.forget_after, cfg.recovery.forget_backoff = 10, backoff
        _, machine, _, _ = build_sim(cfg, MemoryRecorder())
        for span, seen in zip(spans, (leaf, moved, leaf)):
            machine._exclude(seen)
            start = machine.n_attempts
            machine.n_attempts = start + span
            assert machine._choose((leaf, other)) is other, (backoff, span)  # still given up
            machine.n_attempts = start + span + 1
            assert machine._choose((leaf, other)) is leaf, (backoff, span)  # forgotten
        machine._exclude(other)  # a first give-up elsewhere: forget_after
        machine.n_attempts += 11
        assert machine._choose((other,)) is other
