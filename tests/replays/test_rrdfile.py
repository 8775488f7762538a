"""The .rrd writer that bypasses the page cache: the bytes that go into its
FIFO come out in the file, whatever their length; a failed write is reported
and never blocks the writer; where O_DIRECT is not possible it says so (None)
and the CLI lets Rerun write the file, with the same contents."""
from __future__ import annotations

import errno
import os
import random
import threading
from pathlib import Path

import pytest

from teapluck.replays import rrdfile
from teapluck.replays.cli import main as replay_main
from teapluck.replays.rrdfile import BLOCK, BUFFER, BUFFERS, DirectRrdFile, RrdWriteError


def _direct(path: Path) -> DirectRrdFile:
    d = DirectRrdFile.open(path)
    if d is None:
        pytest.skip(f"{path.parent} does not take O_DIRECT writes (or this is not Linux): "
                    "Rerun writes such files itself")
    return d


def _feed(fifo: str, data: bytes, piece: int) -> None:
    """What Rerun's sink does: open the FIFO, write in pieces, close."""
    with open(fifo, "wb", buffering=0) as fh:
        for i in range(0, len(data), piece):
            fh.write(data[i:i + piece])


@pytest.mark.parametrize("n", [0, 1, BLOCK - 1, BLOCK, BLOCK + 1, BUFFER // 2, 3 * BUFFER // 2 + 13])
def test_the_file_holds_exactly_the_bytes_written(tmp_path, n):
    data = random.Random(n).randbytes(n)
    out = tmp_path / "o.rrd"
    d = _direct(out)
    _feed(d.fifo, data, piece=65_537)  # pieces that do not line up with blocks
    d.close()
    assert out.read_bytes() == data
    assert d.written == n
    assert not Path(d.fifo).exists() and not Path(d.fifo).parent.exists()
    d.close()  # idempotent


def test_end_of_file_only_after_close(tmp_path):
    """Two writers one after the other (Rerun reopening, or a slow start):
    the drain waits for close(), so nothing after the first writer is lost."""
    out = tmp_path / "o.rrd"
    d = _direct(out)
    _feed(d.fifo, b"a" * 5000, 1000)
    _feed(d.fifo, b"b" * 7000, 3000)
    d.close()
    assert out.read_bytes() == b"a" * 5000 + b"b" * 7000


def test_o_direct_refused_mid_file_goes_on_through_the_page_cache(tmp_path, monkeypatch):
    """A file system that opens with O_DIRECT but refuses a write (EINVAL):
    the rest of the file is written without it, nothing is lost."""
    data = random.Random(7).randbytes(2 * BUFFER + 999)
    out = tmp_path / "o.rrd"
    d = _direct(out)
    real_write, refused = os.write, []

    def write(fd, buf):
        if fd == d._fd and d._direct and d.written >= BUFFER // 2:
            refused.append(d.written)
            raise OSError(errno.EINVAL, os.strerror(errno.EINVAL))
        return real_write(fd, buf)

    monkeypatch.setattr(rrdfile.os, "write", write)
    _feed(d.fifo, data, piece=100_000)
    d.close()
    assert refused and not d._direct
    assert out.read_bytes() == data


def test_a_failed_write_is_reported_and_the_fifo_keeps_flowing(tmp_path, monkeypatch):
    out = tmp_path / "o.rrd"
    d = _direct(out)

    def full(data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(d, "_write", full)
    feeder = threading.Thread(target=_feed, args=(d.fifo, bytes(3 * BUFFER), 1 << 20))
    feeder.start()
    feeder.join(timeout=60)
    assert not feeder.is_alive(), "the writer blocked on a FIFO nobody drained"
    with pytest.raises(RrdWriteError, match=r"could not write .*o\.rrd: No space left on device") as e:
        d.close()
    assert e.value.errno == errno.ENOSPC
    d.close()  # reported once; closing again does nothing


def test_the_fifo_is_read_while_the_disk_writes(tmp_path, monkeypatch):
    """An O_DIRECT write returns only when the disk has the bytes: while one
    is under way, the FIFO goes on being read into the other buffers, so
    Rerun's writer is not held up by the disk (it was, with one buffer)."""
    data = random.Random(3).randbytes((BUFFERS - 1) * BUFFER)
    out = tmp_path / "o.rrd"
    d = _direct(out)
    real_write, in_write, release = d._write, threading.Event(), threading.Event()

    def slow_disk(view):
        in_write.set()
        assert release.wait(60), "the test never released the disk"
        real_write(view)

    monkeypatch.setattr(d, "_write", slow_disk)
    feeder = threading.Thread(target=_feed, args=(d.fifo, data, 1 << 20))
    feeder.start()
    assert in_write.wait(60), "no disk write began"
    feeder.join(timeout=60)  # all of it went into the FIFO while the first write was held
    try:
        assert not feeder.is_alive(), "the FIFO was not read while the disk wrote"
    finally:
        release.set()
        feeder.join(timeout=60)
        d.close()
    assert out.read_bytes() == data


def test_no_direct_writer_where_it_cannot_be_opened(tmp_path, monkeypatch):
    assert DirectRrdFile.open(tmp_path / "missing" / "o.rrd") is None
    monkeypatch.delattr(os, "O_DIRECT", raising=False)
    assert DirectRrdFile.open(tmp_path / "o.rrd") is None


def test_cli_reports_a_file_it_could_not_write(tmp_path, logs, monkeypatch, capsys):
    out = tmp_path / "o.rrd"
    real_open = DirectRrdFile.open.__func__

    def failing(cls, path):
        d = real_open(cls, path)
        if d is None:
            pytest.skip(f"{tmp_path} does not take O_DIRECT writes")

        def full(data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        d._write = full
        return d

    monkeypatch.setattr(rrdfile.DirectRrdFile, "open", classmethod(failing))
    assert replay_main(["--direct-io", "--save", str(out), str(logs / "sim_basic.mcap")]) == 1
    cap = capsys.readouterr()
    assert f"--save {out}: could not write {out}: No space left on device" in cap.err
    assert "saved" not in cap.out


def test_cli_names_a_save_path_it_cannot_create(tmp_path, logs, capsys):
    out = tmp_path / "missing" / "o.rrd"
    assert replay_main(["--save", str(out), "--quiet", str(logs / "sim_basic.mcap")]) == 2
    assert f"--save {out}: there is no folder {out.parent}" in capsys.readouterr().err
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            return  # root: the folder is writable whatever its mode
        assert replay_main(["--save", str(locked / "o.rrd"), "--quiet", str(logs / "sim_basic.mcap")]) == 2
        assert f"--save {locked / 'o.rrd'}: " in capsys.readouterr().err
    finally:
        locked.chmod(0o700)
