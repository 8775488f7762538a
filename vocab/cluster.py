"""Spread independent work over a dask.distributed cluster: a fleet's logs
(``teapluck-replay --check/--summary DIR``) and a large study's trials
(``teapluck-sim study/compare``).

``--executor dask`` starts a :class:`~dask.distributed.LocalCluster` bound
to 127.0.0.1 with its dashboard off; ``--scheduler tcp://HOST:PORT`` uses a
running cluster instead. Either way the caller gets a
:class:`concurrent.futures.Executor` whose ``map`` returns results in the
order of its inputs, so a run on a cluster writes the same bytes as a local
one. Needs the optional extra ``[cluster]`` (``dask[distributed]``). It
imports nothing of teapluck's upper floors, so the replay tools and the
study share it.
"""
from __future__ import annotations

import contextlib
import logging
import os
import re
from concurrent.futures import Executor
from typing import Any, Iterator

from teapluck.vocab.errors import TeapluckError

EXECUTORS = ("local", "dask")
LOCAL_HOST = "127.0.0.1"
_SCHEDULER = re.compile(r"^tcp://[^\s/:]+:\d{1,5}$")
CONNECT_TIMEOUT_S = 30.0


class ClusterError(TeapluckError):
    """No cluster to run on (the extra is missing, a bad or unreachable
    scheduler address); the message says what to do."""


def check_options(executor: str, scheduler: str | None) -> None:
    """``--executor``/``--scheduler`` fit together and the address is a
    ``tcp://HOST:PORT``; else :class:`ClusterError`."""
    if executor not in EXECUTORS:
        raise ClusterError(f"--executor {executor!r}: must be one of {', '.join(EXECUTORS)}")
    if scheduler is not None:
        if executor != "dask":
            raise ClusterError("--scheduler goes with --executor dask")
        if not _SCHEDULER.match(scheduler) or not 0 < int(scheduler.rsplit(":", 1)[1]) < 65536:
            raise ClusterError(f"--scheduler {scheduler!r}: expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786")


def dask_available() -> bool:
    """Whether the ``[cluster]`` extra is installed."""
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        return False
    return True


def cpu_count() -> int:
    """The CPUs this process may use (the default number of workers)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def local_cluster_options() -> dict[str, Any]:
    """Keyword arguments of a LocalCluster on 127.0.0.1 without a dashboard.
    Its scheduler still serves a small HTTP health page; it gets a free port
    on 127.0.0.1, not the dashboard's 8787 (taken by a user's own dask)."""
    return dict(threads_per_worker=1, processes=True, host=LOCAL_HOST, dashboard_address=None,
                worker_dashboard_address=None, silence_logs=logging.ERROR,
                scheduler_kwargs={"dashboard": False, "dashboard_address": f"{LOCAL_HOST}:0"})


@contextlib.contextmanager
def dask_executor(scheduler: str | None = None, workers: int | None = None) -> Iterator[Executor]:
    """An executor on the cluster at ``scheduler``, or on a LocalCluster of
    ``workers`` single-threaded worker processes on 127.0.0.1 (no
    dashboard); a cluster this started is closed on the way out."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ClusterError("--executor dask needs dask.distributed: pip install 'teapluck[cluster]'") from None
    check_options("dask", scheduler)
    with contextlib.ExitStack() as stack:
        if scheduler is None:
            cluster = stack.enter_context(LocalCluster(n_workers=workers or cpu_count(), **local_cluster_options()))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout=CONNECT_TIMEOUT_S))
            except (OSError, TimeoutError) as e:
                raise ClusterError(f"--scheduler {scheduler}: cannot reach the scheduler ({e}); "
                                   f"is `dask scheduler` running there?") from None
        yield client.get_executor()


@contextlib.contextmanager
def executor_for(executor: str, scheduler: str | None = None, workers: int | None = None
                 ) -> Iterator[Executor | None]:
    """``None`` for ``local`` (the caller runs as it always has), a dask
    executor for ``dask``."""
    check_options(executor, scheduler)
    if executor == "local":
        yield None
        return
    with dask_executor(scheduler, workers) as ex:
        yield ex
