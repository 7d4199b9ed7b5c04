"""Independent work on every core: an order-keeping map over worker processes.

Workers are spawned, not forked: the caller may hold a ROS context (par4 experiment writes its
report after the runs), whose middleware threads a fork would copy mid-flight. Results come back
in the items' order, whatever order they finish in, so output is the same as a serial map's.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")


def default_jobs() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def imap(fn: Callable[[T], R], items: Sequence[T], jobs: int | None = None) -> Iterator[R]:
    """fn over items in order, on up to `jobs` processes (default: the CPUs this process may
    use; 1 or a single item: in this process). A worker's exception is raised here."""
    jobs = default_jobs() if jobs is None else max(1, jobs)
    if jobs == 1 or len(items) <= 1:
        yield from map(fn, items)
        return
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(jobs, len(items)), mp_context=ctx) as pool:
        futures = [pool.submit(fn, item) for item in items]
        for f in futures:
            yield f.result()
