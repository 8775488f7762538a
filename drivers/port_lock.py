"""One host per finger: an exclusive, advisory lock on a serial port.

Two hosts on one finger fight over its session (the second HELLO restarts it
under the first, which then sees its link lost mid-clamp). So a host takes a
lock for the port's whole session: a lock file, ``flock``-ed exclusively,
that holds the owner's PID, so the second host can say who has the port.
The file lives in ``/run/lock`` when this user may write there (where the
system's serial tools look), else in the temporary directory; it is named
after the port (the real path of a device, so a symlink to it is the same
port; the URL itself for ``socket://`` and friends). The kernel drops a
``flock`` when its process dies, so a crashed run never leaves the port
locked; the stale file is simply reused.

Device paths are also opened with pyserial's ``exclusive=True`` (a ``flock``
on the device itself), which keeps out other programs that honour it.
"""
from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

from teapluck.vocab.errors import LinkError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: the OS opens COM ports exclusively anyway
    fcntl = None  # type: ignore[assignment]

LOCK_DIRS = ("/run/lock", tempfile.gettempdir())


class PortInUse(LinkError):
    """Another process holds the port's lock; ``pid`` is its PID (0 if unknown)."""

    def __init__(self, port: str, pid: int) -> None:
        who = f"PID {pid}" if pid else "another process"
        super().__init__(f"port {port} in use by {who} (one host per finger: stop that run first)")
        self.port, self.pid = port, pid


def port_key(url: str) -> str:
    """The name a port is locked under: a device's real path, else the URL."""
    if "://" in url:
        return url.strip().lower()
    return os.path.realpath(url)


def lock_path(url: str) -> Path:
    name = "teapluck-port-" + re.sub(r"[^A-Za-z0-9.-]+", "_", port_key(url)).strip("_") + ".lock"
    for d in LOCK_DIRS:
        if os.path.isdir(d) and os.access(d, os.W_OK):
            return Path(d) / name
    return Path(tempfile.gettempdir()) / name


class PortLock:
    """``acquire`` takes the port's lock or raises :class:`PortInUse`;
    ``release`` gives it back. Idempotent both ways."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.path = lock_path(url)
        self._fd: int | None = None

    def acquire(self) -> None:
        if self._fd is not None or fcntl is None:
            return
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o664)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            pid = _read_pid(fd)
            os.close(fd)
            raise PortInUse(self.url, pid) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass
        os.close(fd)  # closing the descriptor drops the flock

    def __enter__(self) -> "PortLock":
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _read_pid(fd: int) -> int:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text.isdigit() else 0
    except (OSError, ValueError):
        return 0
