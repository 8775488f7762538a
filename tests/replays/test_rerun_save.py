"""The Rerun view read back from .rrd files: entity paths, row counts, the
state lane's values; and the viewer modes (--web, --connect, spawn)."""
from __future__ import annotations

import subprocess
from collections import Counter
from pathlib import Path

import pytest

from teapluck.replays import viewer
from teapluck.replays.cli import main as replay_main
from teapluck.replays.logs import LogReader



def _read(rrd: Path) -> tuple[Counter, list[str], list[str], list[int], dict[str, list]]:
    """rows per (entity, static), state lane values in time order, state
    configuration values and colours, and a few scalar columns."""
    import rerun.chunk as rc

    rows: Counter = Counter()
    lane: list[tuple[int, str]] = []
    conf_values: list[str] = []
    conf_colours: list[int] = []
    scalars: dict[str, list] = {}
    for ch in rc.RrdReader(str(rrd)).stream():
        rb = ch.to_record_batch()
        names = rb.schema.names
        if ch.is_static or "run_time" in names:  # rows on the attempt timeline only: _attempt_rows
            rows[(ch.entity_path, ch.is_static)] += ch.num_rows
        if ch.entity_path == "/machine/state" and not ch.is_static:
            col = next(n for n in names if n.endswith("StateChange:state"))
            import pyarrow as pa

            t = rb.column("run_time").cast(pa.int64()).to_pylist()
            lane += [(ti, v[0]) for ti, v in zip(t, rb.column(col).to_pylist())]
        if ch.entity_path == "/machine/state" and ch.is_static:
            conf_values = rb.column("StateConfiguration:values").to_pylist()[-1]
            conf_colours = rb.column("StateConfiguration:colors").to_pylist()[-1]
        if ch.entity_path.startswith("/force/") and not ch.is_static:
            col = next((n for n in names if n.endswith("Scalars:scalars")), None)
            if col:
                scalars.setdefault(ch.entity_path, []).extend(v[0] for v in rb.column(col).to_pylist())
    return rows, [s for _, s in sorted(lane, key=lambda x: x[0])], conf_values, conf_colours, scalars


def test_save_rrd_contents(tmp_path, logs):
    log = logs / "sim_slip.mcap"
    out = tmp_path / "a.rrd"
    assert replay_main(["--save", str(out), "--quiet", str(log)]) == 0
    verify = subprocess.run([str(Path(viewer.rerun_binary())), "rrd", "verify", str(out)],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    rows, lane, values, colours, scalars = _read(out)
    msgs = list(LogReader(log).messages())
    n = Counter(m.topic for m in msgs)
    trans = [m.data["dest"] for m in msgs if m.topic == "/machine/transition" and not m.data["internal"]]
    attempts = [m.data for m in msgs if m.topic == "/machine/attempt"]
    assert rows[("/force/newtons", False)] == n["/finger/force"]
    for m in ("a_switch", "a_pull", "b_switch"):
        assert rows[(f"/motors/{m}", False)] == n["/finger/motors"]
    assert rows[("/camera/image", False)] == n["/camera/image"]
    assert rows[("/camera/image/targets", False)] >= n["/vision/detections"]  # + dimmed at each attempt
    assert rows[("/camera/image/picks", False)] == n["/vision/detections"]
    assert rows[("/attempts", False)] == len(attempts) == rows[("/force/attempts", False)]
    assert rows[("/events", False)] >= len(trans)
    # the state lane, value for value, in time order; every state has a label and a colour
    assert lane == trans and "fault_slip" in lane
    assert set(trans) <= set(values) and len(colours) == len(values)
    assert colours[values.index("fault_slip")] != colours[values.index("cycle_pull")]
    # the bulk series carry the logged values, sample for sample (the batch decoder is not json)
    assert scalars["/force/newtons"] == [m.data["newtons"] for m in msgs if m.topic == "/finger/force"]
    # thresholds as flat lines at the configured values
    assert set(scalars["/force/clamp_force_n"]) == {4.0} and set(scalars["/force/release_force_n"]) == {0.1}
    # masks: one per frame a target was chosen from, each cleared a frame later
    assert rows[("/camera/image/mask", False)] >= 2 and rows[("/camera/image/mask", False)] % 2 == 0


def test_mask_modes(tmp_path, logs):
    log = logs / "sim_png.mcap"
    frames = sum(m.topic == "/camera/image" for m in LogReader(log).messages())
    for mode, expect in (("none", 0), ("all", frames)):
        out = tmp_path / f"{mode}.rrd"
        assert replay_main(["--save", str(out), "--quiet", "--masks", mode, str(log)]) == 0
        assert _read(out)[0][("/camera/image/mask", False)] == expect


def test_library_does_not_print_and_reports_progress(tmp_path, capsys, logs):
    import rerun as rr

    from teapluck.replays.view import log_to_rerun

    rec = rr.RecordingStream("teapluck-test")
    rec.save(str(tmp_path / "p.rrd"))
    calls: list[tuple[int, int]] = []
    st = log_to_rerun(logs / "sim_basic.mcap", rec, progress=lambda d, t: calls.append((d, t)))
    rec.flush()
    assert st.attempts == 2 and calls and calls[-1][0] == calls[-1][1]
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


def test_footer_by_default_and_no_footer(tmp_path, logs):
    """Rerun's footer (its chunk manifest) ends a saved file unless
    --no-footer; both files hold the same rows, and only the footed one
    passes ``rerun rrd verify``, which needs the manifest."""
    log = logs / "sim_basic.mcap"
    files = {}
    for flag in ("--footer", "--no-footer"):
        out = tmp_path / f"{flag.strip('-')}.rrd"
        assert replay_main(["--save", str(out), "--quiet", flag, str(log)]) == 0
        files[flag] = out
    assert files["--footer"].read_bytes()[-12:-4] == b"RRF2FOOT"
    assert files["--no-footer"].read_bytes()[-12:-4] != b"RRF2FOOT"
    verify = subprocess.run([str(Path(viewer.rerun_binary())), "rrd", "verify", str(files["--footer"])],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    with pytest.warns(Warning, match="no footer"):
        bare = _read(files["--no-footer"])[0]
    assert bare == _read(files["--footer"])[0]


def test_rerun_writer_and_direct_io_give_the_same_rows(tmp_path, logs, monkeypatch):
    """Rerun's own writer (the default), --direct-io, and --direct-io where
    direct writing is not possible (Rerun writes after all) agree."""
    from teapluck.replays.rrdfile import DirectRrdFile

    log = logs / "sim_basic.mcap"
    assert replay_main(["--save", str(tmp_path / "r.rrd"), "--quiet", str(log)]) == 0
    assert replay_main(["--direct-io", "--save", str(tmp_path / "d.rrd"), "--quiet", str(log)]) == 0
    monkeypatch.setattr(DirectRrdFile, "open", classmethod(lambda cls, path: None))
    assert replay_main(["--direct-io", "--save", str(tmp_path / "f.rrd"), "--quiet", str(log)]) == 0
    assert _read(tmp_path / "d.rrd")[:4] == _read(tmp_path / "r.rrd")[:4] == _read(tmp_path / "f.rrd")[:4]


def test_ctrl_c_finishes_the_file_with_what_was_converted(tmp_path, logs, monkeypatch, capsys):
    from teapluck.replays import view as rerun_view

    real = rerun_view.log_to_rerun
    calls = []

    def interrupted_on_second_log(*a, **kw):
        calls.append(a[0])
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **kw)

    monkeypatch.setattr(rerun_view, "log_to_rerun", interrupted_on_second_log)
    out = tmp_path / "i.rrd"
    log = logs / "sim_basic.mcap"
    assert replay_main(["--save", str(out), "--quiet", str(log), str(log)]) == 130
    assert f"interrupted; {out} holds what was converted until then" in capsys.readouterr().err
    verify = subprocess.run([str(Path(viewer.rerun_binary())), "rrd", "verify", str(out)],
                            capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr
    rows = _read(out)[0]
    assert rows[("/force/newtons", False)] == sum(1 for m in LogReader(log).messages() if m.topic == "/finger/force")


def test_no_footer_needs_save(capsys, logs):
    assert replay_main(["--no-footer", "--summary", str(logs / "sim_basic.mcap")]) == 2
    assert "--no-footer goes with --save" in capsys.readouterr().err


def test_conversion_memory_settings_are_scoped(tmp_path, logs, monkeypatch):
    """While converting, pyarrow's default pool is the system allocator and
    the freed C heap is handed back at the first wait for the sink after
    every TRIM_BYTES of frames; after it, the caller's pool is back."""
    import pyarrow as pa
    import rerun as rr

    from teapluck.replays.view import images as rv
    from teapluck.replays.view import log_to_rerun

    seen: list[str] = []
    batches: list[int] = []
    real_flush = rv.Images.flush

    def flush(self):  # the bytes of each batch, as the converter counts them
        batches.append(sum(len(b) for b in self.blobs))
        real_flush(self)

    monkeypatch.setattr(rv.Images, "flush", flush)
    monkeypatch.setattr(rv, "FLUSH_BYTES", 1)  # a wait after every batch of frames
    monkeypatch.setattr(rv, "IMAGE_BATCH", 1)
    monkeypatch.setattr(rv, "release_freed_memory", lambda: seen.append(pa.default_memory_pool().backend_name))
    before = pa.default_memory_pool().backend_name
    rec = rr.RecordingStream("teapluck-test")
    rec.save(str(tmp_path / "m.rrd"))
    st = log_to_rerun(logs / "sim_basic.mcap", rec, footer=rv.FooterIndex())
    rec.flush()
    frames = [b for b in batches if b]
    assert len(frames) == st.frames > 4
    every = sum(frames) // 3
    monkeypatch.setattr(rv, "TRIM_BYTES", every)
    want, acc = 0, 0
    for b in frames:  # a trim at the first wait at or past each `every` bytes
        acc += b
        if acc >= every:
            want, acc = want + 1, 0
    seen.clear()
    batches.clear()
    rec2 = rr.RecordingStream("teapluck-test")
    rec2.save(str(tmp_path / "m2.rrd"))
    log_to_rerun(logs / "sim_basic.mcap", rec2, footer=rv.FooterIndex())
    rec2.flush()
    assert len(seen) == want > 0
    assert set(seen) == {"system"}
    assert pa.default_memory_pool().backend_name == before


def test_footer_index_shrinks_the_sink_window_to_a_floor():
    """With Rerun's footer, the frame bytes allowed between waits for the
    sink never grow as batches are indexed, start at the footless window,
    never drop below the floor, are still above it 20 minutes into a
    30-fps log and at it by 60 minutes (where the index's memory would
    otherwise show as a creep)."""
    from teapluck.replays.view import images as rv

    batches_per_minute = 60 * 30 / rv.IMAGE_BATCH
    f = rv.FooterIndex()
    windows = []
    for b in range(0, int(90 * batches_per_minute), 7):
        f.batches = b
        windows.append(f.flush_window())
    assert windows[0] == rv.FLUSH_BYTES
    assert all(a >= b for a, b in zip(windows, windows[1:]))
    assert min(windows) == rv.MIN_FLUSH_BYTES > 0
    f.batches = int(20 * batches_per_minute)
    assert f.flush_window() > rv.MIN_FLUSH_BYTES
    f.batches = int(60 * batches_per_minute)
    assert f.flush_window() == rv.MIN_FLUSH_BYTES


@pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="needs Linux's /proc to read resident memory")
def test_release_freed_memory_gives_the_freed_heap_back():
    """Memory freed in the middle of glibc's heap stays resident until
    :func:`release_freed_memory`; after it, most of it is gone. (Other C
    libraries: nothing to trim, the call does nothing.)"""
    import ctypes.util
    import os

    from teapluck.replays.view.tuning import _malloc_trim, release_freed_memory

    if _malloc_trim() is None:
        release_freed_memory()  # no malloc_trim here (not glibc): a no-op that must not fail
        pytest.skip("no glibc malloc_trim on this platform")
    page = os.sysconf("SC_PAGE_SIZE")

    def rss() -> int:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * page

    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    blocks = [libc.malloc(16 << 10) for _ in range(6400)]  # 100 MB below glibc's mmap threshold
    for p in blocks:
        ctypes.memset(p, 1, 16 << 10)  # touched: resident
    keep = set(blocks[63::64])  # one block in 64 stays, so the freed memory is not at the heap's top
    for p in blocks:
        if p not in keep:
            libc.free(p)
    before = rss()
    release_freed_memory()
    after = rss()
    for p in keep:
        libc.free(p)
    assert before - after > 50 << 20, (before, after)


def _listening(port: int) -> list[str]:
    addrs = []
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(f).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            if state == "0A" and int(local.split(":")[1], 16) == port:
                addrs.append(local.split(":")[0])
    return addrs


def test_web_viewer_binds_loopback_only(capsys, logs):
    served = viewer.serve_web()
    try:
        g = int(served.grpc.rsplit(":", 1)[1].split("/")[0])
        w = int(served.web_url.split(":")[2].split("/")[0])
        for port in (g, w):
            addrs = _listening(port)
            assert addrs and all(a == "0100007F" for a in addrs), (port, addrs)
        assert served.web_url.startswith("http://127.0.0.1:")
        # --connect sends a log to a running viewer/proxy
        assert replay_main(["--connect", served.grpc, "--quiet", str(logs / "sim_stop.mcap")]) == 0
    finally:
        served.stop()
    assert replay_main(["--web", "--web-seconds", "0", str(logs / "sim_stop.mcap")]) == 0
    out = capsys.readouterr().out
    assert "web viewer: http://127.0.0.1:" in out and "0.0.0.0" not in out


def test_connect_url_forms():
    assert viewer.normalise_connect_url("9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert viewer.normalise_connect_url("localhost:9000") == "rerun+http://localhost:9000/proxy"
    assert viewer.normalise_connect_url("rerun+http://h:1/proxy") == "rerun+http://h:1/proxy"
    with pytest.raises(viewer.ViewerError):
        viewer.normalise_connect_url("nonsense")


def test_spawn_without_display_is_a_clear_error(monkeypatch, capsys, logs):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(viewer, "port_open", lambda port, host=viewer.HOST: False)
    assert replay_main([str(logs / "sim_stop.mcap")]) == 2
    assert "no display" in capsys.readouterr().err


def test_web_fixed_ports_and_sigterm_stops_the_server(logs, tmp_path):
    """--web-port/--grpc-port are the ports served; SIGTERM stops the
    ``rerun --serve-web`` child with the command (it used to be orphaned,
    still listening)."""
    import signal
    import sys
    import time

    g, w = viewer.free_port(), viewer.free_port()
    proc = subprocess.Popen([sys.executable, "-m", "teapluck.replays.cli", "--web", "--web-port", str(w),
                             "--grpc-port", str(g), str(logs / "sim_stop.mcap")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        for line in proc.stdout:  # until it serves
            lines.append(line)
            if line.startswith("serving on"):
                break
        assert any(f"http://127.0.0.1:{w}/" in x and str(g) in x for x in lines), lines
        assert viewer.port_open(g) and viewer.port_open(w)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0  # stopping the server is how --web ends
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 10
    while (viewer.port_open(g) or viewer.port_open(w)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not viewer.port_open(g) and not viewer.port_open(w), "the rerun server outlived the command"
    assert replay_main(["--web-port", "1", str(logs / "sim_stop.mcap")]) == 2  # only with --web
