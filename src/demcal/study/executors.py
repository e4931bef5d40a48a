"""Where runs execute: local processes (default) or an existing Dask distributed cluster.

An executor takes a batch of `RunTask`s (run by `runners.execute_run` on a worker) and calls
`on_done(task, outcome: RunOutcome)` in the study process as each finishes -- the study process is the
only writer of the store. A lost worker (a crashed process, a killed Dask worker) is retried up
to `max_retries` times; after that the outcome says failed, with the error.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Protocol

from demcal.errors import DemcalError
from demcal.study.runners import RunOutcome, RunTask, execute_run

OnDone = Callable[[RunTask, RunOutcome], None]
OnStart = Callable[[RunTask], None]


def default_workers() -> int:
    """One simulation per core: Warp's CPU backend runs each kernel on one core."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover
        return max(1, os.cpu_count() or 1)


class Executor(Protocol):
    description: str
    width: int  # runs it keeps in flight at once (a strategy's natural batch size)

    def run_batch(self, tasks: list[RunTask], on_start: OnStart, on_done: OnDone) -> None: ...

    def close(self) -> None: ...


def _retry_or_fail(outcome: RunOutcome, attempts: int, max_retries: int) -> bool:
    """True when a failed outcome should be tried again: only a lost worker (a crashed process, a
    killed Dask worker). A runner that raised is not: same parameters and seed, same failure."""
    return (not outcome.ok) and outcome.lost and attempts <= max_retries


class InlineExecutor:
    """Runs tasks one after another in this process (for debugging and tests)."""

    description = "inline (this process)"
    width = 1

    def __init__(self, max_retries: int = 2):
        self.max_retries = max_retries

    def run_batch(self, tasks: list[RunTask], on_start: OnStart, on_done: OnDone) -> None:
        for task in tasks:
            attempts = 0
            while True:
                attempts += 1
                on_start(task)
                outcome = execute_run(task)
                if not _retry_or_fail(outcome, attempts, self.max_retries):
                    break
            on_done(task, outcome)

    def close(self) -> None:
        pass


class LocalExecutor:
    """concurrent.futures.ProcessPoolExecutor with spawn, one simulation per worker process."""

    def __init__(self, workers: int | None = None, max_retries: int = 2):
        self.workers = workers or default_workers()
        self.width = self.workers
        self.max_retries = max_retries
        self.description = f"local processes ({self.workers} worker{'s' if self.workers != 1 else ''}, spawn)"
        self._pool: ProcessPoolExecutor | None = None

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))
        return self._pool

    def run_batch(self, tasks: list[RunTask], on_start: OnStart, on_done: OnDone) -> None:
        attempts = {task.run_id: 0 for task in tasks}
        pending = list(tasks)
        in_flight: dict[Any, RunTask] = {}
        while pending or in_flight:
            # keep at most `workers` runs in flight so a SIGKILL loses only those
            while pending and len(in_flight) < self.workers:
                task = pending.pop(0)
                attempts[task.run_id] += 1
                on_start(task)
                # a local worker's output (Warp's banner, engine prints) goes to the run's run.log
                local_task = task.with_output_captured()
                try:
                    future = self._get_pool().submit(execute_run, local_task)
                except BrokenProcessPool:
                    self._reset_pool()
                    future = self._get_pool().submit(execute_run, local_task)
                in_flight[future] = task
            done, _ = wait(list(in_flight), return_when=FIRST_COMPLETED)
            broken = False
            for future in done:
                task = in_flight.pop(future)
                try:
                    outcome = future.result()
                except BrokenProcessPool as exc:
                    broken = True
                    outcome = RunOutcome.worker_lost(f"process pool broken ({exc})", attempts[task.run_id])
                except Exception as exc:  # noqa: BLE001
                    outcome = RunOutcome.worker_lost(f"{type(exc).__name__}: {exc}", attempts[task.run_id])
                if _retry_or_fail(outcome, attempts[task.run_id], self.max_retries):
                    pending.insert(0, task)
                else:
                    on_done(task, outcome)
            if broken:
                self._reset_pool()

    def _reset_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskExecutor:
    """Sends runs to an existing Dask distributed cluster (`--dask tcp://HOST:8786`).

    The scheduler itself re-runs a task whose worker died (up to its `allowed-failures`);
    on top of that a task that ends in an error (KilledWorker included) is resubmitted up to
    `max_retries` times, then recorded as failed.
    """

    def __init__(self, address: str | Any, max_retries: int = 2, connect_timeout_s: float = 30.0):
        from distributed import Client

        self.max_retries = max_retries
        if isinstance(address, Client):
            self.client, self._own_client = address, False
        else:
            try:
                self.client = Client(address, timeout=connect_timeout_s)
            except (OSError, TimeoutError) as exc:
                raise DemcalError(f"cannot reach a Dask scheduler at {address} ({exc}); start one "
                                  "(`dask scheduler`) or fix the address", field="--dask") from None
            self._own_client = True
        self.description = f"Dask cluster at {self.client.scheduler.address}"

    @property
    def width(self) -> int:
        """Worker threads the cluster has now (at least 1)."""
        try:
            return max(1, sum(self.client.nthreads().values()))
        except Exception:  # noqa: BLE001 -- a scheduler that does not answer: one at a time
            return 1

    def run_batch(self, tasks: list[RunTask], on_start: OnStart, on_done: OnDone) -> None:
        from distributed import as_completed

        attempts = {task.run_id: 0 for task in tasks}
        by_key: dict[str, RunTask] = {}

        def submit(task: RunTask):
            attempts[task.run_id] += 1
            on_start(task)
            key = f"demcal-run-{task.run_id[:16]}-{attempts[task.run_id]}-{time.time_ns()}"
            future = self.client.submit(execute_run, task, key=key, pure=False)
            by_key[future.key] = task
            return future

        futures = as_completed([submit(task) for task in tasks])
        for future in futures:
            task = by_key.pop(future.key)
            try:
                outcome = future.result()
            except Exception as exc:  # noqa: BLE001 -- KilledWorker, CommClosedError, ...
                outcome = RunOutcome.worker_lost(f"{type(exc).__name__}: {exc}", attempts[task.run_id])
            future.release()
            if _retry_or_fail(outcome, attempts[task.run_id], self.max_retries):
                futures.add(submit(task))
            else:
                on_done(task, outcome)

    def close(self) -> None:
        if self._own_client:
            self.client.close()


def make_executor(*, workers: int | None = None, dask: str | Any | None = None, max_retries: int = 2,
                  inline: bool = False) -> Executor:
    if dask is not None:
        return DaskExecutor(dask, max_retries=max_retries)
    if inline:
        return InlineExecutor(max_retries=max_retries)
    return LocalExecutor(workers=workers, max_retries=max_retries)
