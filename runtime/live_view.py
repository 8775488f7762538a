"""``--view``: stream a run to a live Rerun viewer while it runs.

A :class:`~teapluck.runtime.recorder.Recorder` that forwards what it is given
to a viewer thread, so the core never waits on Rerun: force samples and motor
positions go in batches through ``send_columns``, frames pass through encoded,
transitions go to the state lane. Entity paths are those of the replay view
(:mod:`teapluck.replays.view`), so a live view and a replayed log look
the same. If the viewer falls behind, samples are dropped from the *view*
(never from the log) and counted.
"""
from __future__ import annotations

import queue
import threading
from typing import Any

import numpy as np

from teapluck.runtime.recorder import Recorder
from teapluck.vocab.events import MOTORS, Event, ForceSample, MotorStatus


class TeeRecorder(Recorder):
    """Gives every record to several recorders (the log first)."""

    def __init__(self, *recorders: Recorder) -> None:
        self.recorders = recorders

    def input(self, seq: int, ev: Event) -> None:
        for r in self.recorders:
            r.input(seq, ev)

    def output(self, kind: str, data: dict[str, Any]) -> None:
        for r in self.recorders:
            r.output(kind, data)

    def frame(self, index: int, t_ns: int, data: bytes, fmt: str) -> None:
        for r in self.recorders:
            r.frame(index, t_ns, data, fmt)

    def summary(self, data: dict[str, Any]) -> None:
        for r in self.recorders:
            r.summary(data)

    def close(self) -> None:
        for r in self.recorders:
            r.close()


class LiveViewer(Recorder):
    """Forwards records to a Rerun recording stream on its own thread."""

    def __init__(self, rec: Any, batch_period_s: float = 0.1, maxsize: int = 50_000) -> None:
        self.rec = rec
        self.period = batch_period_s
        self.q: queue.Queue[tuple] = queue.Queue(maxsize)
        self.dropped = 0
        self._closed = False
        self._t = threading.Thread(target=self._run, name="rerun-live", daemon=True)
        self._t.start()

    def _put(self, item: tuple) -> None:
        try:
            self.q.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def input(self, seq: int, ev: Event) -> None:
        if isinstance(ev, (ForceSample, MotorStatus)):
            self._put(("in", ev))

    def output(self, kind: str, data: dict[str, Any]) -> None:
        if kind in ("transition", "attempt"):
            self._put((kind, data))

    def frame(self, index: int, t_ns: int, data: bytes, fmt: str) -> None:
        self._put(("frame", t_ns, data, fmt))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._put(("stop",))
            self._t.join(timeout=5.0)

    def _run(self) -> None:
        import rerun as rr

        force_t: list[int] = []
        force_v: list[float] = []
        mot_t: list[int] = []
        mot_v: list[list[float]] = []

        def flush() -> None:
            if force_t:
                rr.send_columns("force/newtons",
                                indexes=[rr.TimeColumn("run_time", duration=np.asarray(force_t, "timedelta64[ns]"))],
                                columns=rr.Scalars.columns(scalars=np.asarray(force_v)), recording=self.rec)
                force_t.clear(), force_v.clear()
            if mot_t:
                arr = np.asarray(mot_v)
                for i, m in enumerate(MOTORS):
                    rr.send_columns(f"motors/{m}",
                                    indexes=[rr.TimeColumn("run_time", duration=np.asarray(mot_t, "timedelta64[ns]"))],
                                    columns=rr.Scalars.columns(scalars=arr[:, i]), recording=self.rec)
                mot_t.clear(), mot_v.clear()

        while True:
            try:
                item = self.q.get(timeout=self.period)
            except queue.Empty:
                flush()
                continue
            tag = item[0]
            if tag == "stop":
                flush()
                self.rec.flush()
                return
            if tag == "in":
                ev = item[1]
                if isinstance(ev, ForceSample):
                    force_t.append(ev.t_ns)
                    force_v.append(ev.newtons)
                else:
                    mot_t.append(ev.t_ns)
                    mot_v.append([float(m.position) for m in ev.motors])
                if len(force_t) >= 200:
                    flush()
                continue
            if tag == "frame":
                _, t_ns, data, fmt = item
                rr.set_time("run_time", duration=np.timedelta64(t_ns, "ns"), recording=self.rec)
                media = "image/png" if fmt == "png" else "image/jpeg"
                rr.log("camera/image", rr.EncodedImage(contents=data, media_type=media), recording=self.rec)
                continue
            d = item[1]
            rr.set_time("run_time", duration=np.timedelta64(d["t_ns"], "ns"), recording=self.rec)
            if tag == "transition" and not d.get("internal"):
                rr.log("machine/state", rr.StateChange(state=d["dest"]), recording=self.rec)
                rr.log("events", rr.TextLog(f"{d['source']} -> {d['dest']}: {d['why']}"), recording=self.rec)
            elif tag == "attempt":
                rr.log("attempts", rr.TextLog(f"attempt {d['attempt']}: {d['outcome']}"), recording=self.rec)


def spawn_viewer(app: str = "teapluck") -> Any:
    """A recording stream connected to a freshly spawned local viewer."""
    import rerun as rr

    rec = rr.RecordingStream(app)
    rec.spawn()
    return rec
