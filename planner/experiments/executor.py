"""Where independent runs execute: behind a small interface so a cluster backend (Ray, issue 7)
can be added beside the local process pool without touching the studies or the runner.

An executor takes a picklable function and a list of picklable items and yields
``(item, result)`` pairs as runs finish, in any order. Results must not depend on where or in
which order a run executes: every run carries its own seed.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Protocol, TypeVar

from planner.errors import user_error

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    name: str

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[T, R]]:
        """Run ``fn`` on every item; yield pairs as they finish. An exception in a run is
        raised here after cancelling the runs not yet started."""
        ...

    def close(self) -> None: ...


class SerialExecutor:
    """In this process, one run after another (``--jobs 1``; also the easiest to debug)."""

    name = "serial"

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[T, R]]:
        for item in items:
            yield item, fn(item)

    def close(self) -> None:
        pass


class LocalPoolExecutor:
    """A pool of local worker processes (``--jobs N``)."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        # fork: workers inherit the imported, numba-loaded modules instead of loading them again.
        method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        self._pool = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context(method))

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[tuple[T, R]]:
        pending: dict[Future[R], T] = {self._pool.submit(fn, it): it for it in items}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    item = pending.pop(fut)
                    yield item, fut.result()
        finally:
            for fut in pending:
                fut.cancel()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


EXECUTORS = ("local", "ray")


def make_executor(
    name: str = "local", jobs: int | None = 1, address: str | None = None
) -> Executor:
    """The executor called ``name`` with ``jobs`` workers (1 runs in this process; None: the
    executor's default, 1 locally, all CPUs on Ray). ``address``: a Ray cluster (ray only)."""
    if jobs is not None and jobs < 1:
        raise user_error("--jobs", str(jobs), "must be >= 1")
    if name == "ray":
        from planner.experiments.ray_executor import RayExecutor  # lazy: Ray is an optional extra

        return RayExecutor(jobs, address)
    if name != "local":
        raise user_error("--executor", name, f"unknown executor; available: {', '.join(EXECUTORS)}")
    if address is not None:
        raise user_error("--address", address, "only with --executor ray")
    return SerialExecutor() if jobs in (None, 1) else LocalPoolExecutor(jobs)
