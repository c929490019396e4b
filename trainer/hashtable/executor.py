"""Executors: run tasks and yield their results as they complete, one interface for
a serial loop, a local process pool and a Dask distributed cluster (the hash stage has
one code path; only the executor differs)."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol, TypeVar

from trainer.errors import ConfigError

T = TypeVar("T")
R = TypeVar("R")


class Executor(Protocol):
    """Runs ``fn`` on every task; results in completion order."""

    @property
    def description(self) -> str: ...

    @property
    def n_workers(self) -> int: ...

    def map_unordered(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]: ...

    def close(self) -> None: ...


class SerialExecutor:
    """In this process, one task after the other (``--workers 1``; debugging)."""

    description = "serial (in process)"
    n_workers = 1

    def map_unordered(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        for t in tasks:
            yield fn(t)

    def close(self) -> None:
        pass

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_PRELOAD = "trainer.hashtable.preload"


def _worker_pid() -> int:
    time.sleep(0.05)  # long enough that the other workers are asked too
    return os.getpid()


class LocalPoolExecutor:
    """A pool of local worker processes.

    Workers are forked from a fresh *forkserver* process that has imported the engine and
    loaded its compiled kernels once (:mod:`trainer.hashtable.preload`), so they start at
    once and share nothing with the parent (no open database handles).
    """

    def __init__(
        self,
        n_workers: int,
        initializer: Callable[..., object] | None = None,
        initargs: tuple[Any, ...] = (),
    ) -> None:
        """``initializer(*initargs)`` runs once in each worker as it starts."""
        if n_workers < 1:
            raise ConfigError(f"workers must be >= 1, got {n_workers}")
        self._n = n_workers
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload([_PRELOAD])
        self._pool = cf.ProcessPoolExecutor(
            max_workers=n_workers, mp_context=ctx, initializer=initializer, initargs=initargs
        )

    def start_workers(self) -> None:
        """Start every worker now and wait until each has run its initializer (so that
        what is timed after this excludes start-up)."""
        seen: set[int] = set()
        while len(seen) < self._n:
            futures = [self._pool.submit(_worker_pid) for _ in range(self._n)]
            seen.update(f.result() for f in futures)

    @property
    def description(self) -> str:
        return f"local process pool ({self._n} workers)"

    @property
    def n_workers(self) -> int:
        return self._n

    def map_unordered(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        futures = [self._pool.submit(fn, t) for t in tasks]
        try:
            for fut in cf.as_completed(futures):
                yield fut.result()
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> LocalPoolExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class DaskExecutor:
    """Tasks submitted to an existing Dask distributed scheduler (``tcp://HOST:PORT``).

    The workers need this project installed and the view store readable at the same path.
    """

    def __init__(self, address: str, timeout_s: float = 30.0) -> None:
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - dask[distributed] is a dependency
            raise ConfigError("--scheduler needs dask[distributed] installed") from exc
        try:
            self._client: Any = Client(address, timeout=timeout_s)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from exc
        self._address = address

    @property
    def description(self) -> str:
        return f"Dask cluster at {self._address} ({self.n_workers} worker threads)"

    @property
    def n_workers(self) -> int:
        info = self._client.scheduler_info()
        return int(sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))

    def map_unordered(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[R]:
        from distributed import as_completed

        futures = [self._client.submit(fn, t, pure=False) for t in tasks]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            self._client.cancel(futures)

    def close(self) -> None:
        self._client.close()

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1)


def make_executor(workers: int | None, scheduler: str | None) -> Executor:
    """Dask when ``scheduler`` is given, else a local pool (serial for one worker)."""
    if scheduler:
        return DaskExecutor(scheduler)
    n = default_workers() if workers is None else workers
    if n < 1:
        raise ConfigError(f"workers must be >= 1, got {n}")
    return SerialExecutor() if n == 1 else LocalPoolExecutor(n)
