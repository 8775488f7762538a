"""Camera frames into the recording: encoded frames batched into
``send_columns`` calls, with the waits for Rerun's sink that bound the
converter's memory (the sink's queue is unbounded), and the allowance for
the growth of Rerun's footer index."""
from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from teapluck.replays.view.columns import time_col
from teapluck.replays.view.style import media_type
from teapluck.replays.view.tuning import arrow_pool, release_freed_memory

IMAGE_BATCH = 32  # frames per send_columns call (~4 MB of 720p JPEG)
FLUSH_BYTES = 32 << 20  # frame bytes handed to Rerun per wait for its sink; two such windows in flight (Images.flush)
FOOTER_BYTES_PER_BATCH = 14 << 10  # window shrink per frame batch indexed in Rerun's footer (see FooterIndex)
MIN_FLUSH_BYTES = 4 << 20  # the smallest window between waits that the footer's growth may shrink it to (FooterIndex)
TRIM_BYTES = 256 << 20  # frame bytes between heap trims (release_freed_memory)


@dataclass
class FooterIndex:
    """What a recording saved with Rerun's footer has indexed so far, shared
    by the logs saved into it (``log_to_rerun``'s ``footer``).

    Rerun's file sink keeps the footer's chunk index in memory until the
    file is closed, and it grows with the number of chunks. So that the
    converter's peak memory does not grow with the log's length, the window
    of frame bytes handed to Rerun between waits for its sink shrinks by
    :data:`FOOTER_BYTES_PER_BATCH` per batch already indexed
    (:meth:`flush_window`), from :data:`FLUSH_BYTES` down to
    :data:`MIN_FLUSH_BYTES`. ``--no-footer`` has no index. The measurements
    behind the figures: ``benchmarks/README.md``."""

    batches: int = 0

    def flush_window(self) -> int:
        floor = min(MIN_FLUSH_BYTES, FLUSH_BYTES)
        return max(floor, FLUSH_BYTES - FOOTER_BYTES_PER_BATCH * self.batches)


class Images:
    """Encoded frames, batched into ``send_columns`` calls; the blobs go to
    Rerun as one Arrow list array (one copy of the bytes, no per-frame
    conversion)."""

    def __init__(self, rec: Any, max_fps: float | None = None, footer: FooterIndex | None = None) -> None:
        self.rec = rec
        self.footer = footer
        self.t: list[int] = []
        self.blobs: list[Any] = []
        self.types: list[str] = []
        self.min_gap = int(1e9 / max_fps) if max_fps else 0
        self.last_t: int | None = None
        self.sent = 0
        self.unflushed = 0
        self.untrimmed = 0
        self._flusher: threading.Thread | None = None  # the wait for Rerun's sink, running (flush)

    def add(self, t_ns: int, data: Any, fmt: str) -> None:
        if self.min_gap:
            if self.last_t is not None and 0 <= t_ns - self.last_t < self.min_gap:
                return
            self.last_t = t_ns
        self.t.append(t_ns)
        self.blobs.append(data)
        self.types.append(media_type(fmt))
        if len(self.t) >= IMAGE_BATCH:
            self.flush()

    def flush(self) -> None:
        import pyarrow as pa
        import rerun as rr

        if not self.t:
            return
        offsets = np.zeros(len(self.blobs) + 1, np.int64)
        np.cumsum([len(b) for b in self.blobs], out=offsets[1:])
        if offsets[-1] < 1 << 31:
            # one copy into one buffer by Arrow, which lets go of the GIL while it copies (a
            # bytes.join would hold it, and the reader's thread could not run meanwhile)
            values = pa.concat_arrays([pa.Array.from_buffers(pa.uint8(), len(b), [None, pa.py_buffer(b)])
                                       for b in self.blobs], memory_pool=arrow_pool())
            blobs = pa.Array.from_buffers(rr.components.BlobBatch._ARROW_DATATYPE, len(self.blobs),
                                          [None, pa.py_buffer(offsets.astype(np.int32))], children=[values])
        else:  # pragma: no cover - 2 GB of frames in one batch
            blobs = [bytes(b) for b in self.blobs]
        # media types as one Arrow array: Rerun's per-string conversion of a list costs more than the blobs
        types = pa.array(self.types, pa.utf8())
        rr.send_columns("camera/image", indexes=[time_col(self.t)],
                        columns=rr.EncodedImage.columns(blob=blobs, media_type=types), recording=self.rec)
        self.sent += len(self.t)
        self.unflushed += int(offsets[-1])
        self.untrimmed += int(offsets[-1])
        if self.footer is not None:
            self.footer.batches += 1
        if self.unflushed >= (FLUSH_BYTES if self.footer is None else self.footer.flush_window()):
            # Rerun's sink queue is unbounded: wait for it to write what it had at the last
            # wait, or a slow disk would let a fast converter pile the frames up in memory. The
            # wait for this window runs on its own thread meanwhile, so Rerun's writer is not
            # left idle while the next window is made
            self.wait()
            self._flusher = threading.Thread(target=self.rec.flush, name="teapluck-rerun-flush", daemon=True)
            self._flusher.start()
            self.unflushed = 0
            if self.untrimmed >= TRIM_BYTES:  # in bytes, not waits: the window shrinks (FooterIndex)
                release_freed_memory()
                self.untrimmed = 0
        self.t, self.blobs, self.types = [], [], []

    def wait(self) -> None:
        """Until Rerun's sink has written what it had at the last window's end."""
        if self._flusher is not None:
            self._flusher.join()
            self._flusher = None
