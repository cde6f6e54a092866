"""The process pool that flies many flights at once (`quadfdi evaluate`, `quadfdi train`)."""

from __future__ import annotations

import multiprocessing
import multiprocessing.pool
import signal
from collections.abc import Callable
from typing import Any


def flight_pool(workers: int = 0, initializer: Callable[..., Any] | None = None,
                initargs: tuple[Any, ...] = ()) -> multiprocessing.pool.Pool:
    """A fork pool of `workers` processes (0: up to 2, the machine's cores) whose workers ignore Ctrl-C:
    a terminal sends SIGINT to the whole process group, and only the parent is to act on it (leaving the
    pool's `with` stops the workers), not every worker with a traceback of its own."""
    workers = workers or min(2, multiprocessing.cpu_count())
    return multiprocessing.get_context("fork").Pool(workers, _start_worker, (initializer, initargs))


def _start_worker(initializer: Callable[..., Any] | None, initargs: tuple[Any, ...]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if initializer is not None:
        initializer(*initargs)
