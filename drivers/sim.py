"""The simulated rig: finger, camera and positioner in one simulated world,
stepped in virtual time.

:class:`SimWorld` owns the scene, the stems of its shoots and the finger's
physics (:mod:`.physics`). :class:`SimFinger` and :class:`SimPositioner`
implement the same interfaces as the real drivers; :class:`SimSource` is the
core's event source for a simulated run: it advances the world to the next
event (a force sample every 1 ms of device time, motor status every 10 ms,
camera frames at the camera's rate, positioner arrivals) and hands it over.
Nothing here sleeps or reads the wall clock; a paced run wraps the source in
:class:`PacedSource`.
"""
from __future__ import annotations

import heapq
import math
import time
from collections import Counter, deque
from typing import Callable

import numpy as np

from teapluck.drivers.camera import Frame, SyntheticCamera
from teapluck.drivers.finger import Finger, FingerCommandError
from teapluck.drivers.guard import DEFAULT_LIMIT_N, DeviceGuard, GuardEnd, GuardError, Overforce
from teapluck.drivers.physics import FingerParams, FingerPhysics, Stem, StemDistribution
from teapluck.drivers.positioner import Positioner
from teapluck.drivers.scenes import Scene
from teapluck.vocab.commands import (
    ClearFault,
    Command,
    EmergencyStop,
    GuardedClose,
    Home,
    MoveTo,
    SetForceLimit,
    Stop,
    SyncPull,
    Tare,
    Velocity,
)
from teapluck.vocab.events import (
    MOTORS,
    Detections,
    DeviceFault,
    Event,
    ForceSample,
    GuardDone,
    MotorStatus,
    PositionerArrived,
)
from teapluck.vocab.source import EventSource

NS_PER_S = 1_000_000_000


class SimWorld:
    """The ground truth of a simulated run.

    ``px_to_mm`` is the true camera-to-positioner mapping (a uniform scale
    here); the runtime only knows its calibrated estimate.
    """

    def __init__(self, rng: np.random.Generator, scene: Scene, params: FingerParams,
                 stems: StemDistribution | None = None, mm_per_px: float = 0.25,
                 grip_tolerance_mm: float = 3.0, new_bush_below: int = 0) -> None:
        self.rng = rng
        self.scene = scene
        self.mm_per_px = mm_per_px
        self.grip_tolerance_mm = grip_tolerance_mm
        self.new_bush_below = new_bush_below
        self._dist = dist = stems or StemDistribution()
        self.stems: dict[int, Stem] = {s.id: dist.draw(rng) for s in scene.shoots}
        self.bushes = 1
        self.visited: set[int] = set()
        self._shoots_per_bush = max(len(scene.shoots), 1)
        self.true_counts: Counter[str] = Counter()
        self.physics = FingerPhysics(params, np.random.default_rng(rng.integers(2**63)))
        self.shoot_at_finger: int | None = None
        self.history: deque[dict] = deque(maxlen=1000)  # recent ground truth; counts for all
        self._scene_listeners: list[Callable[[Scene], None]] = []

    def on_scene_change(self, fn: Callable[[Scene], None]) -> None:
        self._scene_listeners.append(fn)

    def place_finger(self, x_mm: float, y_mm: float) -> None:
        """The finger arrives at (x, y): the nearest shoot's stem within the
        grip tolerance is between the jaws, placed with the error the
        positioning made along the stem plus the stem's own."""
        self.settle()
        px, py = x_mm / self.mm_per_px, y_mm / self.mm_per_px
        best, best_d, best_along = None, float("inf"), 0.0
        for s in self.scene.shoots:
            if s.remnant:
                continue
            # how far beyond its reach: a shoot reaches the rig's grip tolerance, or reach_px
            off, along_px = self.scene.grip(s, px, py)
            d = off * self.mm_per_px - max(self.grip_tolerance_mm, s.reach_px * self.mm_per_px)
            if d < best_d:
                best, best_d, best_along = s, d, along_px
        if best is None or best_d > 0:
            self.shoot_at_finger = None
            self.physics.load_stem(None)
            return
        stem = self.stems[best.id]
        along = best_along * self.mm_per_px  # where along the stem the jaws close
        stem = type(stem)(**{**stem.__dict__,
                             "placement_error_mm": stem.placement_error_mm + along})
        self.shoot_at_finger = best.id
        self.physics.load_stem(stem)

    def settle(self) -> None:
        """Apply what happened to the last shoot to the scene (plucked shoots
        leave the canopy; a torn one leaves a remnant)."""
        sid = self.shoot_at_finger
        if sid is None:
            return
        st = self.physics.state
        self.history.append({"shoot": sid, "outcome": st.outcome,
                             "diameter_mm": self.stems[sid].diameter_mm})
        self.true_counts[st.outcome] += 1
        if st.separated:
            self.scene = self.scene.without(sid, remnant=st.torn_tissue)
            for fn in self._scene_listeners:
                fn(self.scene)
        self.visited.add(sid)
        if sum(not s.remnant and s.id not in self.visited for s in self.scene.shoots) < self.new_bush_below:
            self._next_bush()  # (untouched shoots are what the machine will still go for)
            for fn in self._scene_listeners:
                fn(self.scene)
        self.shoot_at_finger = None

    def _next_bush(self) -> None:
        """The positioner has moved on to a fresh bush: a new scene and stems."""
        self.scene = self.scene.next_bush(self.rng, self._shoots_per_bush)
        self.stems = {s.id: self._dist.draw(self.rng) for s in self.scene.shoots}
        self.visited.clear()
        self.bushes += 1

    def finish(self) -> None:
        self.settle()


class SimFinger(Finger):
    """The finger of a :class:`SimWorld`: commands act on its physics at once
    (or, with ``command_latency_ns``, that much virtual time after they are
    sent: the link and firmware delay of a real rig, applied by
    :class:`SimSource` at 1 ms physics-step resolution); samples come out
    through :class:`SimSource`.

    Validates commands like the device would (refuses moves beyond soft limits
    and speeds beyond the motors' maximum), so the host path is the real one.

    ``protocol`` 2 (the default, as the firmware teapluck ships) models the
    device side of protocol version 2 with the emulator's own code
    (:class:`~teapluck.drivers.guard.DeviceGuard`): the guarded close stops
    in the ADC tick of the sample that reaches the force, the force limit
    stops, opens and latches; their ``guard_done`` and ``device_fault``
    events come out through :class:`SimSource` right after that sample.
    ``protocol`` 1 is a version 1 device: the host stops the clamp.
    """

    def __init__(self, world: SimWorld, force_rate_hz: int = 1000, status_rate_hz: int = 100,
                 command_latency_ns: int = 0, protocol: int = 2,
                 force_limit_n: float | None = None) -> None:
        super().__init__()
        self.world = world
        self.phys = world.physics
        self.sample_period_ns = NS_PER_S // force_rate_hz
        self.status_period_ns = NS_PER_S // status_rate_hz
        if protocol not in (1, 2):
            raise ValueError(f"protocol {protocol}: the simulated finger speaks 1 or 2")
        self.protocol = protocol
        self.info = {"firmware": "sim", "protocol": protocol, "force_rate_hz": force_rate_hz}
        self.guard = DeviceGuard(world.physics, DEFAULT_LIMIT_N if protocol >= 2 else None)
        if protocol >= 2 and force_limit_n is not None:  # the session set-up's SET_FORCE_LIMIT
            self.guard.set_limit(force_limit_n)
        self.emit: Callable[[Event], None] | None = None  # SimSource's inject: device events
        self.refused = 0  # delayed commands the device refused (it would have sent a NAK)
        self.connected = False
        self.closed = False
        self.sent_count = 0  # commands taken (a counter: nothing grows with the run)
        self.command_latency_ns = int(command_latency_ns)
        self.now_ns = 0  # virtual time, kept by SimSource (for the latency)
        self.pending: list[tuple[int, int, Command]] = []  # (due, n, cmd), due order

    def connect(self, sink: Callable[[Event], None] | None = None) -> None:
        self.connected = True

    def send(self, cmd: Command) -> None:
        if self.closed:
            raise FingerCommandError("simulated finger is closed")
        p = self.phys
        vmax = p.p.max_speed
        speed = getattr(cmd, "speed", 0.0)
        if abs(speed) > vmax + 1e-9:
            raise FingerCommandError(f"{cmd.name}: speed {speed} steps/s exceeds {vmax}")
        if self.protocol < 2 and isinstance(cmd, (GuardedClose, SetForceLimit, ClearFault)):
            raise FingerCommandError(f"{cmd.name}: needs protocol version 2; the simulated finger speaks 1")
        self.sent_count += 1
        if self.command_latency_ns > 0:
            heapq.heappush(self.pending, (self.now_ns + self.command_latency_ns, self.sent_count, cmd))
        else:
            self.apply(cmd)

    def apply_due(self, t_ns: int) -> None:
        """Carry out the delayed commands due at or before ``t_ns`` (one the
        device refuses is counted in :attr:`refused`: its NAK comes too late
        for the sender)."""
        while self.pending and self.pending[0][0] <= t_ns:
            try:
                self.apply(heapq.heappop(self.pending)[2])
            except FingerCommandError:
                self.refused += 1

    def on_sample(self, t_ns: int, raw: int, newtons: float) -> None:
        """The device's ADC tick (protocol 2): the force limit and the guarded close."""
        if self.protocol < 2:
            return
        for r in self.guard.tick(raw, newtons):
            self._report(r, t_ns)

    def _report(self, r: GuardEnd | Overforce | None, t_ns: int) -> None:
        if r is None or self.emit is None:
            return
        if isinstance(r, Overforce):
            self.emit(DeviceFault(t_ns, "overforce", r.message))
        else:
            self.emit(GuardDone(t_ns, t_ns // 1000, r.reason, r.raw, round(r.newtons, 6)))

    def _cancel_guard(self, motors: tuple[str, ...] | None = None) -> None:
        if self.guard.active:
            idx = None if motors is None else tuple(MOTORS.index(m) for m in motors)
            self._report(self.guard.cancel(idx), self.now_ns)

    def apply(self, cmd: Command) -> None:
        """Act on the physics (the device executing a received command)."""
        p = self.phys
        if self.guard.latched and isinstance(cmd, (Velocity, MoveTo, SyncPull, Home, GuardedClose)):
            raise FingerCommandError(f"{cmd.name} refused by the device: fault_latched")
        if isinstance(cmd, GuardedClose):
            try:
                self._report(self.guard.start(tuple(MOTORS.index(m) for m in cmd.motors),
                                              cmd.speed, cmd.force_n), self.now_ns)
            except GuardError as e:
                raise FingerCommandError(f"{cmd.name} refused by the device: {e.code}") from e
            return
        if isinstance(cmd, SetForceLimit):
            try:
                self.guard.set_limit(cmd.limit_n)
            except GuardError as e:
                raise FingerCommandError(f"{cmd.name} refused by the device: {e.code}") from e
            return
        if isinstance(cmd, ClearFault):
            if not self.guard.clear():
                raise FingerCommandError(f"{cmd.name} refused by the device: fault_latched")
            return
        if isinstance(cmd, (MoveTo, Velocity, SyncPull, Stop)):
            moved = ((cmd.motor,) if isinstance(cmd, MoveTo) else ("a_switch", "a_pull")
                     if isinstance(cmd, SyncPull) else cmd.motors)
            self._cancel_guard(moved)
        elif isinstance(cmd, (EmergencyStop, Home)):
            self._cancel_guard()
        if isinstance(cmd, Velocity):
            for m in cmd.motors:
                p.set_velocity(MOTORS.index(m), cmd.speed)
        elif isinstance(cmd, MoveTo):
            p.move_to(MOTORS.index(cmd.motor), cmd.position, cmd.speed)
        elif isinstance(cmd, SyncPull):
            p.sync_pull(cmd.steps, cmd.speed)
        elif isinstance(cmd, Stop):
            p.stop(tuple(MOTORS.index(m) for m in cmd.motors))
        elif isinstance(cmd, EmergencyStop):
            p.estop()
        elif isinstance(cmd, Home):
            self.world.settle()  # the shoot left with the upper pair (or stays)
            p.home(cmd.speed)
        elif isinstance(cmd, Tare):
            p.tare()
        else:  # pragma: no cover - every command type is handled above
            raise FingerCommandError(f"unsupported command {cmd.name}")

    def close(self) -> None:
        if not self.closed:
            self.pending.clear()
            self.phys.estop()
            self.closed = True


class SimPositioner(Positioner):
    """Travels in straight lines at ``speed_mm_s`` and reports arrival."""

    def __init__(self, world: SimWorld, speed_mm_s: float = 100.0) -> None:
        self.world = world
        self.speed = speed_mm_s
        self.pos = (0.0, 0.0)
        self.pending: tuple[int, float, float] | None = None

    def move_to(self, x_mm: float, y_mm: float, t_ns: int) -> None:
        d = math.hypot(x_mm - self.pos[0], y_mm - self.pos[1])
        travel = int(round(d / self.speed * NS_PER_S)) + 50_000_000  # + settle
        self.pending = (t_ns + travel, x_mm, y_mm)

    def close(self) -> None:
        self.pending = None


class SimSource(EventSource):
    """Event source of a simulated run, in virtual time.

    ``on_frame(frame) -> Detections | None`` takes each frame at the camera's
    rate (it records it) and may return its detections at once. ``vision``,
    if given, models vision taking time: ``vision.due()`` is when the frame it
    analyses has its result (None: idle), ``vision.complete(t)`` returns that
    Detections event at that time.
    """

    def __init__(self, world: SimWorld, finger: SimFinger, positioner: SimPositioner,
                 camera: SyntheticCamera, fps: float,
                 on_frame: Callable[[Frame], Detections | None], clock=None, vision=None) -> None:
        self.world, self.finger, self.positioner, self.camera = world, finger, positioner, camera
        self.on_frame = on_frame
        self.vision = vision
        self.clock = clock
        self.frame_period_ns = int(round(NS_PER_S / fps))
        self.t_ns = 0  # physics time
        self.next_sample = finger.sample_period_ns
        self.next_status = 0
        self.next_frame = 0
        self._injected: list[tuple[int, int, Event]] = []
        self._n = 0
        self.interrupt: Event | None = None
        world.on_scene_change(camera.set_scene)
        finger.emit = self.inject  # the device's own reports (protocol 2)

    def inject(self, ev: Event) -> None:
        self._n += 1
        heapq.heappush(self._injected, (ev.t_ns, self._n, ev))

    def _advance_physics(self, t_ns: int) -> None:
        dt = self.finger.sample_period_ns
        f = self.finger
        while self.t_ns + dt <= t_ns:
            if f.pending:
                f.now_ns = t_ns  # what a delayed command reports is stamped with the next event's time
                f.apply_due(self.t_ns)
            self.world.physics.step(dt / NS_PER_S)
            self.t_ns += dt
        f.now_ns = self.t_ns

    def next_event(self, until_ns: int | None) -> Event | None:
        if self.interrupt is not None:
            ev, self.interrupt = self.interrupt, None
            return ev
        # The earliest of the streams; on a tie the lower number goes first
        # (injected -1, positioner 0, force 1, status 2, frame 3, vision 4).
        # Written out rather than min() over a list: this runs for every event.
        t, which = self.next_sample, 1
        if self.next_status < t:
            t, which = self.next_status, 2
        if self.next_frame < t:
            t, which = self.next_frame, 3
        due = self.vision.due() if self.vision is not None else None
        if due is not None and due < t:
            t, which = due, 4
        pending = self.positioner.pending
        if pending is not None and pending[0] <= t:
            t, which = pending[0], 0
        if self._injected and self._injected[0][0] <= t:
            t, which = self._injected[0][0], -1
        if until_ns is not None and until_ns < t:
            self._advance_physics(until_ns)
            self._set_clock(until_ns)
            return None
        self._advance_physics(t)
        self._set_clock(t)
        ph = self.world.physics
        if which == -1:
            return heapq.heappop(self._injected)[2]
        if which == 0:
            _, x, y = self.positioner.pending  # type: ignore[misc]
            self.positioner.pending = None
            self.positioner.pos = (x, y)
            self.world.place_finger(x, y)
            return PositionerArrived(t, x, y)
        if which == 1:
            self.next_sample += self.finger.sample_period_ns
            raw = ph.read_raw()
            newtons = ph.newtons(raw)
            self.finger.on_sample(t, raw, newtons)
            return ForceSample(t, t // 1000, raw, round(newtons, 6))
        if which == 2:
            self.next_status += self.finger.status_period_ns
            return MotorStatus(t, t // 1000, ph.motor_states())
        if which == 4:
            return self.vision.complete(t)
        self.next_frame += self.frame_period_ns
        ev = self.on_frame(self.camera.read(t))
        # no detections for this frame now (vision not wanted, or busy, or its
        # result comes later): go on
        return ev if ev is not None else self.next_event(until_ns)

    def _set_clock(self, t: int) -> None:
        if self.clock is not None:
            self.clock.advance_to(t)


class PacedSource(EventSource):
    """Paces another source to the wall clock (``--realtime``): an event with
    time t is handed over no earlier than t after the start. Pacing is the
    only place a simulated run waits on real time."""

    def __init__(self, inner: EventSource, sleep: Callable[[float], None] = time.sleep,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.inner, self._sleep, self._mono = inner, sleep, monotonic
        self._t0 = monotonic()

    def inject(self, ev: Event) -> None:
        self.inner.inject(ev)

    def next_event(self, until_ns: int | None) -> Event | None:
        ev = self.inner.next_event(until_ns)
        t = ev.t_ns if ev is not None else until_ns
        if t is not None:
            wait = t / NS_PER_S - (self._mono() - self._t0)
            if wait > 0:
                self._sleep(wait)
        return ev
