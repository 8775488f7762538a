"""Writing a ``.rrd`` file past the page cache (opt-in: ``teapluck-replay
--direct-io --save``; by default Rerun writes the file itself).

:class:`DirectRrdFile` gives Rerun a FIFO to save into and drains it on
its own thread into the real file, opened with ``O_DIRECT``, in aligned
blocks from a few reused buffers (no new memory per byte either): a
conversion is a stream that nobody reads back at once, so caching it buys
nothing. Reading the FIFO and writing the file are two threads with buffers
passed between them, because an ``O_DIRECT`` write returns only once the
disk has the bytes. Where that is not possible -- not Linux, no FIFOs, a
file system without ``O_DIRECT`` (tmpfs, some network mounts) --
:meth:`DirectRrdFile.open` returns ``None`` and the caller lets Rerun write
the file itself; the bytes are the same. A failed write (a full disk) is
reported by :meth:`DirectRrdFile.close`.

What this was measured to buy, and the side-by-side rerun against Rerun's
own writer: ``benchmarks/README.md``.
"""
from __future__ import annotations

import errno
import mmap
import os
import queue
import tempfile
import threading
from pathlib import Path

from teapluck.vocab.errors import LogError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no FIFOs either; Rerun writes the file itself
    fcntl = None  # type: ignore[assignment]

BLOCK = 4096  # O_DIRECT alignment of offsets, lengths and the buffer (512 or 4096 on common disks)
BUFFER = 4 << 20  # bytes per disk write (a whole number of blocks; the last write of a file excepted)
BUFFERS = 4  # buffers in all: one filling from the FIFO while the others wait for or are in a write
PIPE_SIZE = 1 << 20  # the FIFO's kernel buffer (the unprivileged maximum on Linux)


class RrdWriteError(LogError, OSError):
    """The recording could not be written to its file (disk full, I/O error)."""


class DirectRrdFile:
    """A FIFO that Rerun saves into and a thread that copies it to ``path``.

    Use :meth:`open`, pass :attr:`fifo` to ``RecordingStream.save``, and call
    :meth:`close` after the recording is disconnected: it waits until Rerun
    has closed the FIFO and everything is in the file. ``close`` is
    idempotent and raises :class:`RrdWriteError` if a write failed; after a
    failure the thread keeps draining the FIFO, so Rerun never blocks on it.
    """

    def __init__(self, path: Path, fd: int, tmpdir: str) -> None:
        self.path = path
        self._fd = fd
        self._dir = tmpdir
        self.fifo = os.path.join(tmpdir, "sink.rrd")
        os.mkfifo(self.fifo, 0o600)
        # the read end first, without waiting for a writer; then one write end of our own, so
        # the drain sees end-of-file only after close(), never before Rerun has opened the FIFO
        self._rd = os.open(self.fifo, os.O_RDONLY | os.O_NONBLOCK)
        os.set_blocking(self._rd, True)
        self._keep = os.open(self.fifo, os.O_WRONLY)
        try:
            fcntl.fcntl(self._rd, fcntl.F_SETPIPE_SZ, PIPE_SIZE)
        except OSError:  # pragma: no cover - a lower pipe-max-size: the default buffer works too
            pass
        self.written = 0
        self._direct = True
        self.error: OSError | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._drain, name="teapluck-rrd-writer", daemon=True)
        self._thread.start()

    @classmethod
    def open(cls, path: str | Path) -> DirectRrdFile | None:
        """The writer for ``path`` (created or truncated), or ``None`` where
        the platform or the file system cannot write it this way."""
        if fcntl is None or not (hasattr(os, "O_DIRECT") and hasattr(os, "mkfifo") and hasattr(fcntl, "F_SETPIPE_SZ")):
            return None
        path = Path(path)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_DIRECT, 0o644)
        except OSError:
            return None  # EINVAL on tmpfs and others; a real problem (no such folder) shows in Rerun's own save
        tmpdir = None
        try:
            tmpdir = tempfile.mkdtemp(prefix="teapluck-rrd-")
            return cls(path, fd, tmpdir)
        except OSError:
            os.close(fd)
            if tmpdir is not None:
                _remove(tmpdir)
            return None

    def _drain(self) -> None:
        """Read the FIFO into whole buffers and hand them to :meth:`_writes`;
        never stops reading, so Rerun never blocks on a slow or failed disk
        for longer than the buffers in flight take."""
        bufs = [mmap.mmap(-1, BUFFER) for _ in range(BUFFERS)]  # page-aligned, as O_DIRECT needs
        free: queue.SimpleQueue[mmap.mmap] = queue.SimpleQueue()
        full: queue.SimpleQueue[tuple[mmap.mmap, int] | None] = queue.SimpleQueue()
        for b in bufs:
            free.put(b)
        writer = threading.Thread(target=self._writes, args=(full, free), name="teapluck-rrd-disk", daemon=True)
        writer.start()
        try:
            buf, fill = free.get(), 0
            while True:
                with memoryview(buf) as view:
                    n = os.readv(self._rd, [view[fill:]])
                if n == 0:
                    break
                fill += n
                if fill == BUFFER:
                    full.put((buf, fill))
                    buf, fill = free.get(), 0
            full.put((buf, fill))
        except OSError as e:
            self.error = self.error or e
        finally:
            full.put(None)
            writer.join()
            if self.error is not None:
                self.error.__traceback__ = None  # its frames hold views of the buffers, which must close
            for b in bufs:
                b.close()

    def _writes(self, full: queue.SimpleQueue, free: queue.SimpleQueue) -> None:
        """The disk side: write each full buffer, give it back. Every buffer
        but the last is whole blocks; the last one ends the file."""
        while (item := full.get()) is not None:
            buf, fill = item
            if self.error is None:
                with memoryview(buf) as view:
                    try:
                        if fill == BUFFER:
                            self._write(view[:fill])
                        else:
                            self._write_tail(view, fill)
                    except OSError as e:
                        self.error = e
            free.put(buf)

    def _write_tail(self, view: memoryview, fill: int) -> None:
        """The whole blocks left, then the last, partial one without O_DIRECT
        (which takes whole blocks only)."""
        whole = fill - fill % BLOCK
        if whole:
            self._write(view[:whole])
        if fill > whole:
            self._buffered()
            self._write(view[whole:fill])

    def _buffered(self) -> None:
        """Go on without O_DIRECT: a second descriptor on the same file, at
        the same offset."""
        if not self._direct:
            return
        fd = os.open(self.path, os.O_WRONLY)
        os.lseek(fd, self.written, os.SEEK_SET)
        os.close(self._fd)
        self._fd, self._direct = fd, False

    def _write(self, data: memoryview) -> None:
        done = 0
        while done < len(data):
            try:
                n = os.write(self._fd, data[done:])
            except OSError as e:
                # a file system that opens with O_DIRECT but refuses these writes (alignment):
                # the rest goes through the page cache rather than being lost
                if e.errno != errno.EINVAL or not self._direct:
                    raise
                self._buffered()
                continue
            done += n
            self.written += n

    def close(self) -> None:
        """Wait for Rerun's end of the FIFO to close, finish the file, clean
        up. Call it after ``RecordingStream.disconnect()``."""
        if self._closed:
            return
        self._closed = True
        os.close(self._keep)
        self._thread.join()
        os.close(self._rd)
        os.close(self._fd)
        _remove(self._dir)
        if self.error is not None:
            raise RrdWriteError(self.error.errno, f"could not write {self.path}: "
                                f"{self.error.strerror or self.error}") from self.error


def _remove(tmpdir: str) -> None:
    try:
        for name in os.listdir(tmpdir):
            os.unlink(os.path.join(tmpdir, name))
        os.rmdir(tmpdir)
    except OSError:  # pragma: no cover - left in the temp folder, harmless
        pass
