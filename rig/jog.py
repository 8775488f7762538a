"""Motor jog, homing and the direction check (``teapluck-rig jog``).

A new rig's first question is whether each stepper turns the way the host
thinks: closing a pair is a *positive* switch move, and the upper pair's gap
is A-switch *relative to* A-pull (vocab/commands.py). A motor wired the other
way round would drive a jaw open when the machine closes it -- or, worse,
close when it opens. :meth:`Jogger.check_directions` moves each motor a
little, checks the device's STATUS moved the same sign by about the same
amount, and (with a ``confirm`` callback) asks the operator whether the
gripper did what it should.

Every move is checked against :class:`~teapluck.rig.link.SoftLimits`
first and refused with the limit named: a jog must never press the jaws
together or run the mandrel off its travel.

The interactive mode (:func:`run_interactive`) reads command lines from any
iterable (stdin in the CLI, a list in tests)::

    a+ 100      A-switch +100 steps (closes the upper pair)
    b- 0.5mm    B-switch -0.5 mm (opens the lower pair)
    p+ 2mm      A-pull +2 mm alone (the mandrel; the upper gap opens by as much)
    l+ 2mm      lift: A-pull and A-switch together (the upper pair rises, grip kept)
    h           home        s   show position and force      w 2  watch for 2 s
    t           tare        d   check directions             x    e-stop
    ?           help        q   quit
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass
from typing import Callable, Iterable

from teapluck.drivers.finger import FingerError
from teapluck.rig.link import Link, RigError, SoftLimits
from teapluck.rig.selftest import wait_fresh_status, wait_position
from teapluck.vocab.commands import EmergencyStop, Home, MoveTo, SyncPull, Tare
from teapluck.vocab.events import MOTORS

ALIASES = {"a": "a_switch", "p": "a_pull", "b": "b_switch", "l": "lift", "a_switch": "a_switch",
           "a_pull": "a_pull", "b_switch": "b_switch", "lift": "lift"}
HELP = __doc__.split("::", 1)[1].strip("\n") if __doc__ else ""
EXPECTED = {
    "a_switch": "the upper pair (A) closes",
    "b_switch": "the lower pair (B) closes",
    "a_pull": "the upper pair rises (A-pull lifts, A-switch geared to it: the grip is unchanged)",
}

Confirm = Callable[[str], bool]


@dataclass(frozen=True)
class DirectionCheck:
    motor: str
    ok: bool
    detail: str


class Jogger:
    """Moves the finger's motors one at a time, within soft limits, and
    waits for each move to finish (STATUS at the target, not moving)."""

    def __init__(self, link: Link, soft: SoftLimits, speed_mm_s: float = 5.0, arrive_slack_s: float = 3.0) -> None:
        self.link, self.soft = link, soft
        self.speed = speed_mm_s * soft.steps_per_mm
        self.slack = arrive_slack_s

    # -- reading --------------------------------------------------------------
    def positions(self) -> tuple[int, int, int]:
        wait_fresh_status(self.link.sink)
        pos = self.link.sink.positions()
        assert pos is not None
        return pos

    def readout(self) -> str:
        """One line: positions (steps and mm), jaw gaps, force."""
        pos = self.link.sink.positions() or (0, 0, 0)
        spm, s = self.soft.steps_per_mm, self.soft
        upper = s.gap_open_mm - (pos[0] - pos[1]) / spm
        lower = s.gap_open_mm - pos[2] / spm
        f = self.link.sink.last_force()
        force = f"{f.newtons:+.3f} N (raw {f.raw})" if f is not None else "no force samples"
        return (" ".join(f"{m} {p:>5} ({p / spm:5.2f} mm)" for m, p in zip(MOTORS, pos))
                + f" | gap upper {upper:.2f} mm, lower {lower:.2f} mm | force {force}")

    # -- moving ---------------------------------------------------------------
    def move_to(self, motor: str, target: int) -> tuple[int, int, int]:
        """Absolute move of one motor after the soft-limit check; returns the
        positions once it arrived. Raises :class:`RigError`."""
        pos = self.positions()
        self.soft.check(motor, target, pos)
        i = MOTORS.index(motor)
        self._send(MoveTo(motor, int(target), self.speed))
        self._wait(motor, target, abs(target - pos[i]))
        return self.positions()

    def move_by(self, motor: str, steps: int) -> tuple[int, int, int]:
        if motor == "lift":
            return self.lift_by(steps)
        if motor not in MOTORS:
            raise RigError(f"unknown motor {motor!r}; the motors are {', '.join(MOTORS)}")
        pos = self.positions()
        return self.move_to(motor, pos[MOTORS.index(motor)] + int(steps))

    def move_mm(self, motor: str, mm: float) -> tuple[int, int, int]:
        return self.move_by(motor, int(round(mm * self.soft.steps_per_mm)))

    def lift_by(self, steps: int) -> tuple[int, int, int]:
        """A-pull and A-switch together (SYNC_PULL): the upper pair rises or
        falls keeping its grip."""
        pos = self.positions()
        target = pos[1] + int(steps)
        self.soft.check("a_pull", target, pos)
        self._send(SyncPull(int(steps), self.speed))
        self._wait("a_pull", target, abs(steps))
        return self.positions()

    def home(self) -> tuple[int, int, int]:
        pos = self.positions()
        self._send(Home(self.speed))
        for m in MOTORS:
            self._wait(m, 0, max(abs(p) for p in pos))
        return self.positions()

    def estop(self) -> None:
        self._send(EmergencyStop())

    def tare(self) -> None:
        self._send(Tare())

    def _send(self, cmd) -> None:
        try:
            self.link.send(cmd)
        except FingerError as e:
            raise RigError(str(e)) from e

    def _wait(self, motor: str, target: int, distance: int) -> None:
        timeout = distance / self.speed * 1.5 + self.slack
        if not wait_position(self.link.sink, motor, target, 2, timeout):
            st = self.link.sink.status
            m = st.motors[MOTORS.index(motor)] if st is not None else None
            why = ("" if m is None else f" (at {m.position} steps" + (", stalled" if m.stalled else "")
                   + (", at a hard limit" if m.limit else "") + ")")
            raise RigError(f"{motor} did not reach {target} steps within {timeout:.1f} s{why}: "
                           f"check the driver, the motor cable, and that nothing blocks the jaws")

    # -- direction check -------------------------------------------------------
    def check_directions(self, confirm: Confirm | None = None, mm: float = 1.0) -> list[DirectionCheck]:
        """Each motor +``mm`` and back. Passes when STATUS moved the same
        sign by about as much (within 5 %) and, with ``confirm``, the
        operator saw the expected gripper motion."""
        out = []
        spm = self.soft.steps_per_mm
        for motor in MOTORS:
            d = int(round(mm * spm))
            try:
                before = self.positions()
                i = MOTORS.index(motor)
                if motor == "a_pull":
                    after = self.lift_by(d)
                else:
                    after = self.move_to(motor, before[i] + d)
                moved = after[i] - before[i]
                ok = moved > 0 and abs(moved - d) <= max(2, 0.05 * d)
                seen = None
                if ok and confirm is not None:
                    seen = confirm(f"{motor} moved +{mm:g} mm: did {EXPECTED[motor]}?")
                    ok = bool(seen)
                if motor == "a_pull":
                    self.lift_by(-d)
                else:
                    self.move_to(motor, before[i])
            except RigError as e:
                out.append(DirectionCheck(motor, False, str(e)))
                continue
            if moved <= 0:
                detail = (f"commanded +{d} steps, STATUS moved {moved:+d}: the motor or its encoder/step "
                          f"count runs reversed; swap one coil pair or invert DIR in the firmware")
            elif abs(moved - d) > max(2, 0.05 * d):
                detail = f"commanded +{d} steps, STATUS moved {moved:+d}: steps lost or wrong microstepping"
            elif seen is False:
                detail = (f"STATUS moved +{moved} steps but the operator did not see that {EXPECTED[motor]}: "
                          f"the motor is wired reversed (swap one coil pair) or on the wrong driver")
            else:
                detail = f"+{moved} steps: {EXPECTED[motor]}" + ("" if seen else " (status only, not confirmed by eye)")
            out.append(DirectionCheck(motor, ok, detail))
        return out


_MOVE = re.compile(r"^([a-z_]+)\s*([+-])\s*([0-9]*\.?[0-9]+)\s*(mm|steps?)?$")


def parse_move(line: str, steps_per_mm: float) -> tuple[str, int]:
    """``a+ 100`` / ``b- 0.5mm`` -> (motor or "lift", signed steps)."""
    m = _MOVE.match(line.strip().lower())
    if not m or m.group(1) not in ALIASES:
        raise RigError(f"{line.strip()!r}: not a command; moves look like 'a+ 100' or 'b- 0.5mm' "
                       f"(a = a_switch, p = a_pull, b = b_switch, l = lift); '?' for help")
    amount = float(m.group(3))
    steps = amount * steps_per_mm if m.group(4) == "mm" else amount
    if m.group(4) != "mm" and not float(amount).is_integer():
        raise RigError(f"{line.strip()!r}: steps must be whole; write mm for millimetres (e.g. 0.5mm)")
    return ALIASES[m.group(1)], int(round(steps)) * (1 if m.group(2) == "+" else -1)


def run_interactive(jog: Jogger, lines: Iterable[str], emit: Callable[[str], None],
                    confirm: Confirm | None = None, prompt: Callable[[], None] | None = None) -> list[str]:
    """Execute command lines until ``q`` or the end of input; every result or
    refusal goes to ``emit``. Returns the refusals/errors (empty: all fine)."""
    errors: list[str] = []
    emit(jog.readout())
    if prompt:
        prompt()
    for raw in lines:
        line = raw.strip()
        if not line or line.startswith("#"):
            if prompt:
                prompt()
            continue
        cmd, _, arg = line.partition(" ")
        try:
            if cmd in ("q", "quit", "exit"):
                break
            elif cmd in ("?", "help"):
                emit(HELP)
            elif cmd == "s":
                wait_fresh_status(jog.link.sink)
                emit(jog.readout())
            elif cmd == "w":
                secs = float(arg or 2.0)
                end = time.monotonic() + secs
                while time.monotonic() < end:
                    wait_fresh_status(jog.link.sink)
                    emit(jog.readout())
                    time.sleep(0.2)  # pacing of a human-readable display, not synchronisation
            elif cmd == "h":
                jog.home()
                emit("homed: " + jog.readout())
            elif cmd == "t":
                jog.tare()
                emit("tared")
            elif cmd == "x":
                jog.estop()
                emit("e-stop sent: motors stopped, grippers opening")
            elif cmd == "d":
                for c in jog.check_directions(confirm):
                    emit(f"{'PASS' if c.ok else 'FAIL'} {c.motor}: {c.detail}")
                    if not c.ok:
                        errors.append(f"{c.motor}: {c.detail}")
            else:
                motor, steps = parse_move(line, jog.soft.steps_per_mm)
                jog.move_by(motor, steps)
                emit(jog.readout())
        except (RigError, ValueError) as e:
            errors.append(str(e))
            emit(f"error: {e}")
        if prompt:
            prompt()
    return errors
