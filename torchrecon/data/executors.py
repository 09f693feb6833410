"""Executors: where independent tasks (dataset shards, batch jobs) run.

- :class:`LocalExecutor`: worker processes on this machine (``workers=1``: in this process);
- :class:`RayExecutor`: tasks on a Ray cluster (the ``[ray]`` extra), connecting to an existing
  cluster by address (``"auto"``, ``"HOST:PORT"``, ``"ray://HOST:PORT"``) or starting a local one
  (``"local"``) with ``num_cpus`` CPUs.

Both run a module-level function on picklable arguments and yield ``(key, result)`` as tasks
finish; the results do not depend on the executor (each task sets one torch thread and depends
only on its arguments).
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from typing import Any, Protocol

from torchrecon.errors import TorchreconError


class ExecutorError(TorchreconError, RuntimeError):
    """An executor could not be started or reached (e.g. a Ray address that does not answer)."""


class Executor(Protocol):
    name: str
    workers: int

    def imap_unordered(
        self, fn: Callable[..., Any], tasks: Iterable[tuple[Any, tuple]]
    ) -> Iterator[tuple[Any, Any]]: ...

    def warm_up(self, modules: tuple[str, ...] = ()) -> None: ...

    def close(self) -> None: ...


def _one_thread(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` with one torch thread (restored after), so a task's result does not depend
    on the threads of the process it runs in."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return fn(*args)
    finally:
        torch.set_num_threads(n)


def _warm(modules: tuple[str, ...], hold_s: float) -> int:
    """Import ``modules`` (the task's code: torch, the tracer) and hold the worker for
    ``hold_s`` seconds, so that every worker of a pool gets one of the warm-up tasks."""
    import importlib
    import time

    for m in modules:
        importlib.import_module(m)
    time.sleep(hold_s)
    return os.getpid()


class LocalExecutor:
    """``workers`` processes of this machine (``spawn``: a clean interpreter each; 1 = inline)."""

    name = "local"

    def __init__(self, workers: int = 1) -> None:
        if workers < 1:
            raise ExecutorError(f"workers: expected a count >= 1, found {workers}")
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=get_context("spawn"))
        return self._pool

    def warm_up(self, modules: tuple[str, ...] = ()) -> None:
        """Start every worker process now and import ``modules`` in each (once per executor:
        the pool lives until :meth:`close`), so a timed run measures the work, not the
        interpreters' start. Inline (``workers=1``): imports them here."""
        if self.workers == 1:
            _warm(modules, 0.0)
            return
        pool = self._get_pool()
        list(pool.map(_warm, [modules] * self.workers, [0.5] * self.workers))

    def imap_unordered(
        self, fn: Callable[..., Any], tasks: Iterable[tuple[Any, tuple]]
    ) -> Iterator[tuple[Any, Any]]:
        """Run ``fn(*args)`` for every ``(key, args)``; yield ``(key, result)`` as they finish
        (at most ``2 * workers`` tasks in flight, so memory stays bounded). The worker
        processes start on the first call (or :meth:`warm_up`) and serve every later one."""
        tasks = iter(tasks)
        if self.workers == 1:
            for key, args in tasks:
                yield key, _one_thread(fn, *args)
            return
        self._get_pool()
        pending: dict[Any, Any] = {}

        def submit() -> bool:
            try:
                key, args = next(tasks)
            except StopIteration:
                return False
            pending[self._pool.submit(_one_thread, fn, *args)] = key
            return True

        while len(pending) < 2 * self.workers and submit():
            pass
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in done:
                key = pending.pop(fut)
                yield key, fut.result()
                submit()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


def _probe(address: str, timeout: float) -> None:
    """Refuse in one line a ``HOST:PORT`` that does not accept a TCP connection."""
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ExecutorError(
            f"--address: expected auto, local, HOST:PORT or ray://HOST:PORT, found {address!r}"
        )
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise ExecutorError(
            f"ray address {address}: expected a Ray cluster answering, found none "
            f"({type(exc).__name__}: {exc})"
        ) from None


class RayExecutor:
    """Tasks on Ray: ``address="local"`` starts a local cluster with ``num_cpus`` CPUs (and stops
    it on :meth:`close`); ``"auto"`` or ``HOST:PORT`` connects to a running one.

    Raises:
        ExecutorError: ray is not installed (the ``[ray]`` extra), or the address does not
            answer within ``timeout`` seconds.
    """

    name = "ray"

    def __init__(self, address: str = "local", num_cpus: int | None = None, timeout: float = 5.0):
        try:
            import ray
        except ImportError:
            raise ExecutorError(
                "--executor ray: expected the ray package, found none (pip install "
                "'torchrecon[ray]')"
            ) from None
        self._ray = ray
        self._owned = False
        if ray.is_initialized():
            pass
        elif address == "local":
            ray.init(
                num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                log_to_driver=False, configure_logging=False,
                runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}},
            )  # fmt: skip
            self._owned = True
        else:
            if address != "auto":
                _probe(address, timeout)
            try:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise ExecutorError(
                    f"ray address {address}: expected a Ray cluster answering, found none ({msg})"
                ) from None
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self._remote = ray.remote(num_cpus=1)(_one_thread)

    def warm_up(self, modules: tuple[str, ...] = ()) -> None:
        """Start a worker per CPU and import ``modules`` in each (Ray keeps its workers for
        the later tasks), so a timed run measures the work, not the workers' start."""
        ray = self._ray
        refs = [self._remote.remote(_warm, modules, 0.5) for _ in range(self.workers)]
        ray.get(refs)

    def imap_unordered(
        self, fn: Callable[..., Any], tasks: Iterable[tuple[Any, tuple]]
    ) -> Iterator[tuple[Any, Any]]:
        """As :meth:`LocalExecutor.imap_unordered` (at most ``2 * workers`` in flight)."""
        ray = self._ray
        tasks = iter(tasks)
        pending: dict[Any, Any] = {}

        def submit() -> bool:
            try:
                key, args = next(tasks)
            except StopIteration:
                return False
            pending[self._remote.remote(fn, *args)] = key
            return True

        while len(pending) < 2 * self.workers and submit():
            pass
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                key = pending.pop(ref)
                yield key, ray.get(ref)
                submit()

    def close(self) -> None:
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
        self._owned = False


def make_executor(
    kind: str = "local",
    workers: int = 1,
    address: str = "local",
    fallback: str = "fail",
    warn: Callable[[str], None] | None = None,
) -> LocalExecutor | RayExecutor:
    """The executor a command asked for: ``kind`` ``"local"`` (``workers`` processes) or
    ``"ray"`` (``address``; ``workers`` CPUs for a local cluster). With ``fallback="local"`` a
    Ray that cannot be reached falls back to local processes (``warn`` gets one line saying
    so); with ``"fail"`` the :class:`ExecutorError` is raised."""
    if kind == "local":
        return LocalExecutor(workers)
    if kind != "ray":
        raise ExecutorError(f"--executor: expected 'local' or 'ray', found {kind!r}")
    if fallback not in ("fail", "local"):
        raise ExecutorError(f"--ray-fallback: expected 'fail' or 'local', found {fallback!r}")
    try:
        return RayExecutor(address, num_cpus=workers)
    except ExecutorError as exc:
        if fallback == "fail":
            raise
        if warn is not None:
            warn(f"{exc}; falling back to {workers} local worker(s)")
        return LocalExecutor(workers)


__all__ = ["Executor", "ExecutorError", "LocalExecutor", "RayExecutor", "make_executor"]
