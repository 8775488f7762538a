"""Where a converted log goes: a spawned viewer, a file, a web viewer, or a
viewer that is already running.

Every server this module starts listens on 127.0.0.1 only. The SDK's own
``spawn``/``serve_grpc``/``serve_web_viewer`` bind all interfaces (the
``rerun`` binary's ``--bind`` defaults to 0.0.0.0) and cannot be told
otherwise, so the viewer and the web server are started here as the
``rerun`` binary with ``--bind 127.0.0.1``, and the recording connects to
them over gRPC.
"""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable
from urllib.parse import quote

from teapluck.vocab.errors import TeapluckError

HOST = "127.0.0.1"
VIEWER_PORT = 9876


class ViewerError(TeapluckError):
    """The viewer could not be started or reached."""


def rerun_binary() -> str:
    """The ``rerun`` executable shipped with rerun-sdk (the native binary, not
    the Python wrapper, so the process we start is the one we stop)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).with_name("rerun")
        if exe.exists():
            return str(exe)
    except ImportError:  # pragma: no cover
        pass
    found = Path(sys.executable).with_name("rerun")
    if found.exists():
        return str(found)
    return shutil.which("rerun") or "rerun"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def port_open(port: int, host: str = HOST) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def grpc_url(port: int, host: str = HOST) -> str:
    return f"rerun+http://{host}:{port}/proxy"


def normalise_connect_url(url: str) -> str:
    """Accept ``rerun+http(s)://host:port/proxy``, ``host:port`` or a bare port."""
    u = url.strip()
    if u.startswith(("rerun+http://", "rerun+https://", "rerun://")):
        return u
    if u.isdigit():
        return grpc_url(int(u))
    if u.startswith(("http://", "https://")):
        u = u.split("://", 1)[1]
    host, _, port = u.rstrip("/").partition(":")
    if not port.split("/")[0].isdigit():
        raise ViewerError(f"--connect {url!r}: expected rerun+http://HOST:PORT/proxy, HOST:PORT or PORT")
    return grpc_url(int(port.split("/")[0]), host or HOST)


@dataclass
class Served:
    """A ``rerun`` process this module started (stop it with :meth:`stop`)."""

    proc: subprocess.Popen | None
    grpc: str
    web_url: str = ""

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:  # pragma: no cover
                self.proc.kill()
                self.proc.wait(5)


def _start(args: list[str], port: int, what: str, wait_s: float = 15.0,
           settle_s: float = 0.0) -> subprocess.Popen:
    cmd = [rerun_binary(), *args]
    log = tempfile.TemporaryFile()  # a pipe could fill up and block a long-lived server
    try:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log)
    except OSError as e:
        raise ViewerError(f"cannot start {what} ({cmd[0]}): {e.strerror}") from e
    deadline = time.monotonic() + wait_s
    listening_since = None
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.seek(0)
            err = log.read().decode(errors="replace").strip()
            tail = err.splitlines()[-1] if err else ""
            raise ViewerError(f"{what} exited with status {proc.returncode}"
                              + (f": {tail[-200:]}" if tail else ""))
        if port_open(port):
            # a viewer that cannot open a window listens briefly, then exits
            listening_since = listening_since or time.monotonic()
            if time.monotonic() - listening_since >= settle_s:
                return proc
        time.sleep(0.05)
    proc.terminate()
    proc.wait(5)
    raise ViewerError(f"{what} did not start listening on {HOST}:{port} within {wait_s:.0f} s")


def spawn_viewer(port: int = VIEWER_PORT) -> Served:
    """Reuse a viewer already listening on ``127.0.0.1:port``, else start
    the native viewer bound to 127.0.0.1 (it outlives this process)."""
    if port_open(port):
        return Served(None, grpc_url(port))
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerError("no display to open the Rerun viewer on (DISPLAY is not set): "
                          "use --save OUT.rrd, --web, or --connect URL")
    _start(["--bind", HOST, "--port", str(port), "--expect-data-soon"], port, "the Rerun viewer",
           settle_s=0.5)
    return Served(None, grpc_url(port))  # the viewer window outlives this process


def serve_web(grpc_port: int | None = None, web_port: int | None = None) -> Served:
    """The web viewer and its gRPC proxy, both on 127.0.0.1, on the given
    ports (default: free ones); a port already in use is refused."""
    for port, what in ((grpc_port, "--grpc-port"), (web_port, "--web-port")):
        if port and port_open(port):
            raise ViewerError(f"{what} {port}: something is already listening on {HOST}:{port}")
    g = grpc_port or free_port()
    w = web_port or free_port()
    proc = _start(["--serve-web", "--bind", HOST, "--port", str(g), "--web-viewer-port", str(w)],
                  g, "the Rerun web viewer server")
    deadline = time.monotonic() + 10
    while not port_open(w) and time.monotonic() < deadline:
        time.sleep(0.05)
    url = f"http://{HOST}:{w}/?url={quote(grpc_url(g), safe='')}"
    return Served(proc, grpc_url(g), url)


def sigterm_raises_interrupt() -> Callable[[], None]:
    """Until the returned function is called, SIGTERM raises
    ``KeyboardInterrupt`` in the main thread as Ctrl-C does, so the code
    that stops a ``rerun`` child on the way out runs for both (Python's
    default SIGTERM ends the process at once and orphans the child). Only
    from the main thread; elsewhere a no-op."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def raise_interrupt(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    before = signal.signal(signal.SIGTERM, raise_interrupt)
    return lambda: signal.signal(signal.SIGTERM, before)


def quiet_footer_warning() -> None:
    """Rerun warns on stderr, in its own log format, about every file saved
    without a footer -- for ``--no-footer``, what the user asked for. Only
    takes effect before ``rerun`` is imported, and never overrides a
    ``RUST_LOG`` the user set."""
    os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")


def connect(rec: Any, url: str, blueprint: Any) -> None:
    """Send ``rec`` to the viewer or proxy at ``url`` (a rerun+http URL)."""
    rec.connect_grpc(url, default_blueprint=blueprint)


def save(rec: Any, path: str | Path, blueprint: Any, write_footer: bool = True, direct_io: bool = False) -> Any:
    """Save ``rec`` to the ``.rrd`` file ``path``. Rerun writes it itself and
    this returns ``None`` (a failed write surfaces as ``rec.flush()``'s
    RuntimeError). With ``direct_io``, where it can, the file is written past
    the page cache by a :class:`~teapluck.replays.rrdfile.DirectRrdFile`
    (returned: close it after ``rec.disconnect()``). The contents are the same."""
    from teapluck.replays.rrdfile import DirectRrdFile

    path = Path(path)
    if not path.parent.is_dir():
        raise ViewerError(f"--save {path}: there is no folder {path.parent}")
    direct = DirectRrdFile.open(path) if direct_io else None
    try:
        rec.save(direct.fifo if direct is not None else str(path), default_blueprint=blueprint,
                 write_footer=write_footer)
    except BaseException as e:
        if direct is not None:
            rec.disconnect()
            direct.close()
        if isinstance(e, RuntimeError):  # Rerun's own "Failed to create file: ..."
            raise ViewerError(f"--save {path}: {e}") from e
        raise
    return direct
