"""A second thread for compiled kernels that release the GIL (numba ``nogil=True``).

:func:`pair` runs two independent calls at once, one in a worker thread of this process (created on first
use, again in a forked child) and one in the caller's; both kernels must write disjoint arrays. The results
are those of running them one after the other: nothing is summed across the threads.

The environment variable :data:`ENV` = 1 keeps every pair in the calling thread: for processes that already
run one per core (a study's worker processes set it, :func:`eval.study._init_worker`).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

__all__ = ["ENV", "pair", "enabled"]

#: Environment variable: "1" runs every :func:`pair` in the calling thread
ENV = "IMUJOINT_KERNEL_THREADS"

A = TypeVar("A")
B = TypeVar("B")

_LOCK = threading.Lock()
_POOL: tuple[int, ThreadPoolExecutor] | None = None


def _worker() -> ThreadPoolExecutor:
    """The process's worker thread (a new one after a fork: a forked child has none of its parent's threads)."""
    global _POOL
    with _LOCK:
        if _POOL is None or _POOL[0] != os.getpid():
            _POOL = (os.getpid(), ThreadPoolExecutor(max_workers=1, thread_name_prefix="imujoint-kernel"))
        return _POOL[1]


def enabled() -> bool:
    """Whether :func:`pair` may use the worker thread (:data:`ENV` is not "1")."""
    return os.environ.get(ENV, "").strip() != "1"


def pair(f: Callable[[], A], g: Callable[[], B], parallel: bool) -> tuple[A, B]:
    """``(f(), g())``: ``f`` in the worker thread while ``g`` runs here if ``parallel`` (and :func:`enabled`), else
    one after the other.

    An exception of either is raised here (``f``'s first), after both have finished.
    """
    if not (parallel and enabled()):
        return f(), g()
    fut = _worker().submit(f)
    try:
        b = g()
    except BaseException:
        fut.result()  # wait for the worker before the arrays it writes go away
        raise
    return fut.result(), b


def _reset_after_fork() -> None:  # pragma: no cover - runs in forked children
    global _LOCK
    _LOCK = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_reset_after_fork)

