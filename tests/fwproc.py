"""The host-built firmware as a process on a pseudo-terminal (docs/firmware.md)."""
from __future__ import annotations

import signal
import subprocess
from pathlib import Path


class FirmwareProcess:
    """``with FirmwareProcess(exe, "--seed", "1") as fw: fw.port`` -- started, its pty
    path read from its first stdout line; stopped with SIGINT on exit, and its
    ``stopped: ...`` line kept in :attr:`summary`."""

    def __init__(self, exe: Path, *args: str) -> None:
        self.argv = [str(exe), *args]
        self.proc: subprocess.Popen[str] | None = None
        self.port = ""
        self.summary = ""

    def __enter__(self) -> "FirmwareProcess":
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout is not None
        self.port = self.proc.stdout.readline().strip()
        assert self.port.startswith("/dev/"), f"no pty path from {self.argv}: {self.port!r}"
        return self

    def __exit__(self, *exc: object) -> None:
        p = self.proc
        assert p is not None
        p.send_signal(signal.SIGINT)
        try:
            out, _ = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            out, _ = p.communicate()
        self.summary = out.strip().splitlines()[-1] if out.strip() else ""
        self.returncode = p.returncode
