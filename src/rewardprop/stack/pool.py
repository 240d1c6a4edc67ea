"""The members' fits on a thread pool, with each fit's warnings collected per thread, and
the large fits side by side only while their memory fits."""

from __future__ import annotations

import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rewardprop.data.transitions import Transitions
from rewardprop.threads import usable_cores

#: ``(fitted estimator, seconds, its warnings)``
FitResult = tuple[Any, float, list[warnings.WarningMessage]]


#: the share of the memory available when a pool opens that its fits may hold at once
MEMORY_SHARE = 0.8


@dataclass(frozen=True)
class FitJob:
    """One member fit: ``estimator`` (unfitted) fitted on ``data``; ``memory``: its estimated
    peak bytes (0: small), which the pool's :class:`MemoryGate` admits."""

    estimator: Any
    data: Transitions
    memory: int = 0


def available_memory() -> int | None:
    """Bytes of memory available to new allocations (``MemAvailable`` of /proc/meminfo;
    None where there is none)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


class MemoryGate:
    """Fits start only while the estimated bytes of those running, with theirs, stay within
    ``budget`` (None: no limit); a fit alone always starts, whatever its estimate."""

    def __init__(self, budget: int | None) -> None:
        self.budget = budget
        self.used = 0
        self.peak = 0  # the most estimated bytes held at once
        self.waits = 0  # fits that waited for memory
        self._cond = threading.Condition()

    @contextmanager
    def hold(self, nbytes: int) -> Iterator[None]:
        with self._cond:
            waited = False
            while self.budget is not None and self.used and self.used + nbytes > self.budget:
                waited = True
                self._cond.wait()
            self.waits += waited
            self.used += nbytes
            self.peak = max(self.peak, self.used)
        try:
            yield
        finally:
            with self._cond:
                self.used -= nbytes
                self._cond.notify_all()


class FitPool:
    """Member fits on ``n_jobs`` threads, started in submission order.

    Every fit is a job of its own (a member's fold fits run side by side:
    ``docs/decisions.md#threads``), except that fits whose estimated memory
    (``FitJob.memory``) would together exceed ``memory_budget`` wait for each other (None:
    ``MEMORY_SHARE`` of the memory available when the pool opens). FAISS, the sparse solves
    and torch's kernels release the GIL, so the fits overlap; the estimators seed their own
    generators (torch's global one under :data:`rewardprop.seeding.TORCH_RNG_LOCK`), so the
    answer does not depend on the thread count, on the memory or on timing. While the pool is
    open its warning hook collects each fit's warnings per thread; the caller's own warnings
    in that time are dropped (its solves count theirs with ``warn=False``), so it re-raises
    what it needs after closing the pool.
    """

    def __init__(self, n_jobs: int, memory_budget: int | None = None) -> None:
        self.collector = ThreadWarnings()
        self.n_threads = n_threads(n_jobs)
        self._pool: ThreadPoolExecutor | None = None
        self._hooks = warnings.catch_warnings()
        if memory_budget is None:
            free = available_memory()
            memory_budget = None if free is None else int(MEMORY_SHARE * free)
        self.gate = MemoryGate(memory_budget)

    def __enter__(self) -> FitPool:
        self._hooks.__enter__()
        warnings.simplefilter("always")
        warnings.showwarning = self.collector.show
        if self.n_threads > 1:
            self._pool = ThreadPoolExecutor(self.n_threads, thread_name_prefix="rewardprop-fit")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._hooks.__exit__(None, None, None)

    def submit(self, jobs: Sequence[FitJob], keep_warnings: bool) -> Callable[[], list[FitResult]]:
        """Queue the jobs; the returned function waits for them and gives ``(estimator,
        seconds, warnings)`` in job order. With one thread they run here and now."""
        results: list[Any] = [None] * len(jobs)

        def run(i: int) -> None:
            job = jobs[i]
            self.collector.start()
            with self.gate.hold(job.memory):
                t0 = time.perf_counter()
                job.estimator.fit(job.data)
                fit_s = time.perf_counter() - t0
            got = self.collector.stop()
            results[i] = (job.estimator, fit_s, got if keep_warnings else [])

        if self._pool is None:
            for i in range(len(jobs)):
                run(i)
            return lambda: results
        futures = [self._pool.submit(run, i) for i in range(len(jobs))]

        def wait() -> list[FitResult]:
            for future in futures:
                future.result()
            return results

        return wait


def n_threads(n_jobs: int) -> int:
    """``n_jobs`` threads (-1: one per usable core)."""
    return usable_cores() if n_jobs == -1 else max(1, n_jobs)


class ThreadWarnings:
    """Collect warnings per thread (``warnings.catch_warnings(record=True)`` is one global
    list: two threads' fits would mix their warnings, and their order would depend on timing)."""

    def __init__(self) -> None:
        self._local = threading.local()

    def start(self) -> None:
        self._local.log = []

    def stop(self) -> list[warnings.WarningMessage]:
        log: list[warnings.WarningMessage] = getattr(self._local, "log", [])
        self._local.log = None
        return log

    def show(
        self,
        message: Warning | str,
        category: type[Warning],
        filename: str,
        lineno: int,
        file: Any = None,
        line: str | None = None,
    ) -> None:
        log = getattr(self._local, "log", None)
        if log is not None:
            log.append(warnings.WarningMessage(message, category, filename, lineno, file, line))
