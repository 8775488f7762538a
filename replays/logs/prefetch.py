"""An iterator run on a worker thread a few items ahead of its consumer.

The log walk's reading, decompression and CRCs release the GIL, so with the
walk on a thread of its own they overlap the consumer's work (handing
batches to Rerun). The queue is bounded: memory stays a few chunks deep."""
from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from typing import Any, Iterator


@dataclass(frozen=True, slots=True)
class _Failed:
    error: BaseException


def read_ahead(units: Iterator[Any], depth: int, name: str = "teapluck-log-reader") -> Iterator[Any]:
    """Run the iterator ``units`` on a worker thread, ``depth`` items ahead;
    an exception in it is raised in the consumer. Closing the returned
    generator stops the worker."""
    q: queue.Queue[Any] = queue.Queue(depth)
    stop = threading.Event()
    end = object()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in units:
                if not put(item):
                    return
            put(end)
        except BaseException as e:  # handed to the consumer
            put(_Failed(e))
        finally:
            close = getattr(units, "close", None)
            if close is not None:
                close()

    t = threading.Thread(target=work, name=name, daemon=True)
    t.start()

    def gen() -> Iterator[Any]:
        try:
            while True:
                item = q.get()
                if item is end:
                    return
                if isinstance(item, _Failed):
                    raise item.error
                yield item
        finally:
            stop.set()
            t.join()
    return gen()
