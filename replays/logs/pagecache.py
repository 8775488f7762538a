"""The log's pages in the page cache: whether a log is mostly out of it
when a reader opens it, and letting go of the pages already read.

A log is read once, front to back; for a log that was not cached, dropping
what the walk has passed (``POSIX_FADV_DONTNEED``) lets the kernel reuse
those pages for the ones read next. A log that was cached is left there, so
looking at a log twice reads it from memory the second time. It is opt-in
(``LogReader(path, drop_cache=True)``): measured side by side with leaving
the cache alone it did not pay (``benchmarks/README.md``).
"""
from __future__ import annotations

import os
from collections import OrderedDict
from typing import BinaryIO

DROP_BYTES = 32 << 20  # the walk lets go of the log's cached pages this far behind it
PROBES = 32

_STATE: OrderedDict[tuple[int, int, int, int], bool] = OrderedDict()  # (dev, inode, size, mtime) -> uncached


def mostly_uncached(fh: BinaryIO, probes: int = PROBES) -> bool:
    """Whether most of the file is not in the page cache: one byte read
    without waiting for the disk (``RWF_NOWAIT``) at each of ``probes``
    places spread over it. ``False`` where that cannot be asked.

    The answer is kept for the file (while it is unchanged) for the rest of
    the process: asking starts the kernel's readahead at the probes, and a
    second reader of the same log (the CLI reads the metadata with one,
    converts with another) would otherwise find it cached by the first."""
    st = os.fstat(fh.fileno())
    if st.st_size < DROP_BYTES or not (hasattr(os, "preadv") and hasattr(os, "RWF_NOWAIT")):
        return False
    key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    if key in _STATE:
        _STATE.move_to_end(key)
        return _STATE[key]
    uncached = probe_uncached(fh, st.st_size, probes)
    _STATE[key] = uncached
    while len(_STATE) > 64:
        _STATE.popitem(last=False)
    return uncached


def probe_uncached(fh: BinaryIO, size: int, probes: int) -> bool:
    """The probe itself, unremembered: most of ``probes`` places not cached."""
    missing = 0
    one = bytearray(1)
    for k in range(probes):
        at = (size * k // probes) & ~4095
        try:
            os.preadv(fh.fileno(), [one], at, os.RWF_NOWAIT)
        except BlockingIOError:
            missing += 1
        except OSError:  # a file system or kernel without RWF_NOWAIT reads
            return False
    return missing * 2 > probes


def drop_cached(fh: BinaryIO, start: int, end: int) -> int:
    """Tell the kernel that the file's bytes ``start:end`` will not be read
    again; returns where the next drop starts. Where there is no
    ``posix_fadvise`` this does nothing."""
    try:
        os.posix_fadvise(fh.fileno(), start, end - start, os.POSIX_FADV_DONTNEED)
    except (AttributeError, OSError):  # not POSIX (Windows), or a file system that refuses advice
        pass
    return end
