"""Interpreter and allocator settings for the length of a conversion,
restored after: a shorter GIL switch interval and a higher young-generation
GC threshold, pyarrow's memory from the system allocator, and glibc's freed
heap handed back now and then. What each one bought, measured:
``benchmarks/README.md`` ("The converter's interpreter and memory settings")."""
from __future__ import annotations

import gc
import sys
from contextlib import contextmanager
from functools import lru_cache
from typing import Any, Iterator

SWITCH_INTERVAL_S = 0.001  # GIL hand-over while converting (Python's default: 5 ms)
GC_THRESHOLD0 = 50_000  # young-generation collection threshold while converting (Python's default: 700)


def arrow_pool() -> Any:
    """Arrow memory for the conversion, from the system allocator (pyarrow's
    default pool, mimalloc, holds on to what it frees)."""
    import pyarrow as pa

    return pa.system_memory_pool()


@contextmanager
def interpreter_tuned() -> Iterator[None]:
    """The GIL switch interval and the cyclic GC's first threshold for the
    length of a conversion. The log reader's thread drops the GIL for every
    read, zstd block and CRC; with the default interval it waits too long to
    get it back. A conversion allocates millions of short-lived objects and
    builds no reference cycles that need collecting promptly."""
    switch, thresholds = sys.getswitchinterval(), gc.get_threshold()
    sys.setswitchinterval(min(switch, SWITCH_INTERVAL_S))
    gc.set_threshold(max(thresholds[0], GC_THRESHOLD0), *thresholds[1:])
    try:
        yield
    finally:
        sys.setswitchinterval(switch)
        gc.set_threshold(*thresholds)


@contextmanager
def arrow_pool_for_conversion() -> Iterator[None]:
    """pyarrow's default memory pool set to the system allocator for the
    length of a conversion, restored after: the arrays Rerun's SDK builds
    from ours come from the default pool, and the system allocator's freed
    memory goes back with :func:`release_freed_memory`."""
    import pyarrow as pa

    before = pa.default_memory_pool()
    pa.set_memory_pool(arrow_pool())
    try:
        yield
    finally:
        pa.set_memory_pool(before)


def release_freed_memory() -> None:
    """Give the C heap's freed pages back to the system (glibc's
    ``malloc_trim``; nothing elsewhere). A conversion frees megabytes a
    second on three threads, and glibc keeps memory freed in the middle of
    its heaps: without this the resident memory creeps over a long log while
    the memory in use stays flat. It drops the GIL while it runs."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


@lru_cache(maxsize=1)
def _malloc_trim() -> Any:
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        fn = getattr(ctypes.CDLL(None), "malloc_trim", None)  # glibc; musl has none
    except OSError:  # pragma: no cover
        return None
    if fn is not None:
        fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn
