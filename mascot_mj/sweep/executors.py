"""Where a sweep's cases run: local worker processes, Dask distributed, or any
``concurrent.futures.Executor``-like object.

Each executor is one class registered in :data:`EXECUTORS` (the CLI's ``--executor`` choices
come from it). An executor takes a function and items and yields ``(item, result)`` pairs as
cases finish, in completion order (``map_unordered``); ``result`` is the exception instead
when the executor itself lost the case (a worker process died, a Dask worker was killed).
Errors raised by a case are caught inside the case (:func:`mascot_mj.sweep.case.run_case`), so
they arrive as ordinary results.

This module imports neither torch nor dask at import time: a worker process sets its thread
variables before torch is first imported, and dask stays an optional extra.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing
import multiprocessing.connection
import os
import re
import signal
import threading
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from multiprocessing import forkserver, resource_tracker
from typing import Any

from mascot_mj import signals
from mascot_mj.errors import MascotError, OptionError
from mascot_mj.registry import Registry

#: Thread pools of the numeric libraries, one thread each per worker: workers whose idle
#: OpenMP threads spin on the same cores slow every case down.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
#: Every executor the CLI offers, by its ``--executor`` name.
EXECUTORS: Registry = Registry("executor")
CASE_MODULE = "mascot_mj.sweep.case"
#: ``PROTOCOL://HOST:PORT``, the host a name, an IPv4 address or a bracketed IPv6 address.
SCHEDULER_ADDRESS = re.compile(r"(?:tcp|tls|ws|wss|ucx)://(?:[A-Za-z0-9._-]+|\[[0-9A-Fa-f:.]+\])"
                               r":(?P<port>[0-9]{1,5})")
#: Longest --scheduler-timeout, in seconds: a scheduler that has not answered in ten minutes is
#: not starting; a larger value would only make a mistyped address hang for longer.
MAX_SCHEDULER_TIMEOUT = 600.0
#: Dask settings of LocalCluster workers. The statistical profiler walks the running case's stack
#: every 10 ms under the GIL: off.
LOCAL_WORKER_CONFIG = {"distributed.worker.profile.enabled": False}
DASK_MISSING = ("the dask executor needs dask distributed, an optional extra: "
                "pip install 'mascot-mj[dask]'")


def _single_threaded() -> None:
    for variable in THREAD_VARIABLES:
        os.environ[variable] = "1"


def _stop_worker(signum: int, _frame=None) -> None:
    """Exit now, removing the running case's temporary run directory first."""
    from mascot_mj.sweep.case import discard_running  # loaded already: the fork server's preload

    discard_running()
    os._exit(128 + signum)


def _remove_abandoned() -> None:
    """Remove the temporary run directories that workers on this machine left when they were
    killed in the middle of a case (:func:`mascot_mj.sweep.case.remove_abandoned`). Called once
    the workers are gone, for the last case a killed worker left; workers (remote ones too) do
    the same before each case."""
    from mascot_mj.sweep.case import remove_abandoned

    with contextlib.suppress(OSError):  # an unlistable temporary folder: nothing to remove
        remove_abandoned()


def _exit_with_parent() -> None:
    """Stop this worker when the process that started it dies, even by SIGKILL, which runs none
    of its clean-up. A local worker is the fork server's child, so the kernel's parent-death
    signal would wait for the fork server, which itself waits for its children; the sentinel of
    :func:`multiprocessing.parent_process` (a pipe whose other end only that process holds) is
    readable once it has gone."""
    parent = multiprocessing.parent_process()
    if parent is None or parent.sentinel is None:
        return

    def watch() -> None:
        multiprocessing.connection.wait([parent.sentinel])
        _stop_worker(signal.SIGTERM)

    threading.Thread(target=watch, name="mascot-mj-parent-watch", daemon=True).start()


def _init_worker() -> None:
    """Set up a local worker process: one thread per numeric library; Ctrl-C, which a terminal
    sends to every process of its group, left to the sweep process (which then stops its
    workers); SIGTERM and the sweep process's death end it without a traceback."""
    _single_threaded()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop_worker)
    _exit_with_parent()


@contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread: the processes it starts inherit the mask, so a fork
    server started here, and every worker it forks, never see the terminal's Ctrl-C (not even
    while the server imports torch). A signal that comes meanwhile is delivered on exit."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _start_context() -> multiprocessing.context.BaseContext:
    """``forkserver`` where the platform has it, else ``spawn``; never plain ``fork``.

    Forking a process that has run torch can deadlock (its thread pools do not survive fork).
    The fork server is a fresh interpreter that only imports the case runner, once, so each
    worker starts in milliseconds instead of importing torch and MuJoCo again.
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([CASE_MODULE])
    # The server reads the thread variables when it imports numpy and torch; set them for it
    # (and so for every worker it forks) without changing this process's own environment.
    saved = {name: os.environ.get(name) for name in THREAD_VARIABLES}
    try:
        _single_threaded()
        # Started first: starting it unblocks SIGINT in this thread (it blocks and unblocks
        # SIGINT and SIGTERM around its own start).
        resource_tracker.ensure_running()
        with _sigint_blocked():
            forkserver.ensure_running()
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    return context


def _ready() -> None:
    """What the process that :func:`_await_server` starts runs: nothing."""


def _await_server(context: multiprocessing.context.BaseContext) -> None:
    """Wait until the fork server forks its first process, interruptibly.

    It imports the case runner first (seconds). A worker asked for meanwhile holds the pool's
    queues, and one born after an interrupted sweep has exited fails on them (a traceback on
    the terminal); this process has nothing to fail on.
    """
    if context.get_start_method() != "forkserver":
        return
    probe = context.Process(target=_ready, name="mascot-mj-ready", daemon=True)
    probe.start()
    probe.join()


class Executor:
    """A registered executor: ``name`` (its ``--executor`` choice) and ``help``, built from the
    CLI's options by :meth:`from_options`; a context manager with nothing to release unless a
    subclass says (a cluster, a pool)."""

    name: str
    help: str

    @classmethod
    def from_options(cls, *, workers: int):
        """The executor of the CLI's options (``workers`` defaults to the cores)."""
        return cls(workers=workers)

    def __enter__(self):
        return self

    def __exit__(self, *_exc: object) -> None:
        return None


@EXECUTORS.register
class LocalExecutor(Executor):
    """Worker processes on this machine, forked by a fork server that has imported the case
    runner once (``spawn`` where the platform has no fork server; never plain ``fork``).

    At most ``workers`` cases are in flight, so a worker process that dies (a crash in native
    code, the out-of-memory killer) loses only the cases running at that moment; a fresh pool
    runs the rest.
    """

    name = "local"
    help = "local worker processes"

    def __init__(self, *, workers: int):
        if not isinstance(workers, int) or workers < 1:
            raise MascotError(f"--workers must be a positive integer, got {workers!r}")
        self.workers = workers
        self.description = f"{workers} local worker process{'es' if workers > 1 else ''}"

    def map_unordered(self, function: Callable[[Any], Any], items: Iterable[Any]
                      ) -> Iterator[tuple[Any, Any]]:
        """``(item, function(item))`` pairs as cases finish; a case lost with its worker
        process yields the exception."""
        queue = list(items)[::-1]
        context = _start_context()
        _await_server(context)
        while queue:
            pool = ProcessPoolExecutor(max_workers=min(self.workers, len(queue)),
                                       mp_context=context, initializer=_init_worker)
            finished = False
            try:
                running: dict = {}
                broken = False
                while queue or running:
                    while queue and not broken and len(running) < self.workers:
                        item = queue.pop()
                        # Submitting may start a worker: an interrupt waits until it has
                        # started (milliseconds), so that it is in the pool, to be stopped.
                        with signals.deferred():
                            running[pool.submit(function, item)] = item
                    if not running:
                        break
                    done, _ = wait(running, return_when=FIRST_COMPLETED)
                    for future in done:
                        item = running.pop(future)
                        try:
                            yield item, future.result()
                        except BrokenProcessPool as error:
                            broken = True
                            yield item, RuntimeError(f"a worker process died while this case "
                                                     f"ran ({error})")
                finished = True
            finally:
                if not finished:  # interrupted, or the caller stopped reading: stop the cases
                    _stop_workers(pool)
                pool.shutdown(wait=finished, cancel_futures=True)
                _remove_abandoned()  # a worker killed by SIGKILL removed nothing


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Send SIGTERM to the pool's worker processes (each removes its running case's temporary
    folder and exits): ``shutdown`` alone lets running cases finish, and the interpreter would
    wait for them at exit."""
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()


@EXECUTORS.register
class DaskExecutor(Executor):
    """Dask distributed: a ``LocalCluster`` on loopback, or an existing scheduler's cluster.

    The cluster's workers need mascot-mj installed (the same version); they share no files with
    this machine: each case's files come back as the task's result.
    """

    name = "dask"
    help = "a Dask LocalCluster (or, with --scheduler, a running cluster)"

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None,
                 timeout: float = 10.0):
        if workers is not None and workers < 1:
            raise MascotError(f"--workers must be a positive integer, got {workers}")
        if scheduler is not None:
            check_scheduler(scheduler)
            check_timeout(timeout)
        # Local workers fork from the local executor's fork server, which starts with torch and
        # the case runner already imported, as the local executor's workers do. Started first,
        # it imports them on the other core while this process imports distributed.
        method = _start_context().get_start_method() if scheduler is None else None
        try:
            import distributed
        except ImportError:
            raise MascotError(DASK_MISSING) from None
        self._distributed = distributed
        self.cluster = None
        if scheduler is None:
            import dask

            with dask.config.set({"distributed.worker.multiprocessing-method": method,
                                  **LOCAL_WORKER_CONFIG}):
                self.cluster = distributed.LocalCluster(
                    n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                    dashboard_address=None, silence_logs=logging.ERROR)
            self.description = f"Dask LocalCluster, {len(self.cluster.workers)} workers"
            self.client = distributed.Client(self.cluster)
            return
        try:
            self.client = distributed.Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError) as error:
            raise MascotError(f"--scheduler {scheduler}: unreachable within {timeout:g} s "
                              f"({type(error).__name__}); start one with `dask scheduler` or "
                              "check the address") from None
        count = len(self.client.scheduler_info().get("workers", {}))
        self.description = f"Dask scheduler {scheduler}, {count} workers now"

    def __exit__(self, *_exc: object) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
            _remove_abandoned()  # its workers ran here; a killed one removed nothing

    def map_unordered(self, function: Callable[[Any], Any], items: Iterable[Any]
                      ) -> Iterator[tuple[Any, Any]]:
        """Results as cases finish. As many cases are in flight as the cluster has worker
        threads, the next submitted when one finishes: the scheduler then never queues cases
        behind a long one on a busy worker while another worker idles
        (``benchmarks/bench_sweep.py`` compares it with the local executor)."""
        token = uuid.uuid4().hex[:8]
        pending = enumerate(items)
        futures: dict = {}
        finished = self._distributed.as_completed()

        def submit_next() -> None:
            index, item = next(pending, (None, None))
            if index is not None:
                # Unique per submission: Dask hands a repeated key the earlier task's result.
                key = f"mascot-case-{index}-{getattr(item, 'id', 'item')}-{token}"
                future = self.client.submit(function, item, key=key, pure=False)
                futures[future] = item
                finished.add(future)

        for _ in range(max(1, sum(self.client.nthreads().values()))):
            submit_next()
        try:
            for future in finished:
                item, result = futures.pop(future), _outcome(future)
                submit_next()
                yield item, result
        finally:
            self.client.cancel(list(futures))


def _outcome(future) -> Any:
    """A finished future's result, or the exception that lost its case (that case fails, the
    sweep goes on)."""
    try:
        return future.result()
    except Exception as error:  # noqa: BLE001 - a lost task fails its case only
        return error


def check_scheduler(address: str) -> None:
    """A one-line error unless ``address`` is ``PROTOCOL://HOST:PORT`` with a port 1-65535."""
    match = SCHEDULER_ADDRESS.fullmatch(address) if isinstance(address, str) else None
    if match is None or not 1 <= int(match["port"]) <= 65535:
        raise OptionError(f"--scheduler {address}: expected an address such as "
                          "tcp://HOST:8786 (protocol tcp, tls, ws, wss or ucx; port 1-65535)")


def check_timeout(timeout: float) -> None:
    """A one-line error unless ``timeout`` is a number of seconds in (0, MAX_SCHEDULER_TIMEOUT]."""
    number = isinstance(timeout, (int, float)) and not isinstance(timeout, bool)
    if not number or not math.isfinite(timeout) or not 0 < timeout <= MAX_SCHEDULER_TIMEOUT:
        raise OptionError(f"--scheduler-timeout must be seconds in (0, "
                          f"{MAX_SCHEDULER_TIMEOUT:g}], got {timeout!r}")


def available_cores() -> int:
    """Cores this process may run on (its affinity mask where the platform has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def make_executor(kind: str = "local", *, workers: int | None = None,
                  scheduler: str | None = None, timeout: float = 10.0):
    """The executor for the CLI's ``--executor``/``--workers``/``--scheduler`` options.

    ``workers`` defaults to the number of cores; ``scheduler`` implies Dask; ``timeout``
    bounds the wait for it, in seconds, at most :data:`MAX_SCHEDULER_TIMEOUT`. Connecting to a
    scheduler happens here, so an unreachable one fails before anything is written.
    """
    check_timeout(timeout)
    if scheduler is not None:
        if workers is not None:
            raise MascotError("--workers does not apply with --scheduler: the cluster's own "
                              "workers run the cases")
        return DaskExecutor(scheduler=scheduler, timeout=timeout)
    if kind not in EXECUTORS:
        raise MascotError(f"--executor must be one of {', '.join(EXECUTORS)}, got {kind!r}")
    workers = workers if workers is not None else available_cores()
    return EXECUTORS[kind].from_options(workers=workers)


class FuturesExecutor(Executor):
    """Any ``concurrent.futures.Executor``-like object (``submit(function, item)`` returning a
    future): a ``ThreadPoolExecutor``, a ``ProcessPoolExecutor``, Dask's
    ``Client.get_executor()``, an MPI or cloud pool.

    At most ``in_flight`` cases are submitted at a time (default: all), the next when one
    finishes; a future that raises is that case's result, as with the other executors. The
    wrapped executor is not shut down here: its owner does that.
    """

    def __init__(self, executor: Any, *, in_flight: int | None = None,
                 description: str | None = None):
        if not callable(getattr(executor, "submit", None)):
            raise TypeError(f"executor must have a submit(function, item) method, got "
                            f"{type(executor).__name__}")
        if in_flight is not None and (not isinstance(in_flight, int) or in_flight < 1):
            raise ValueError(f"in_flight must be a positive integer, got {in_flight!r}")
        self.executor = executor
        self.in_flight = in_flight
        self.description = description or type(executor).__name__

    def map_unordered(self, function: Callable[[Any], Any], items: Iterable[Any]
                      ) -> Iterator[tuple[Any, Any]]:
        """``(item, result)`` pairs as the futures finish, at most ``in_flight`` submitted."""
        queue = list(items)[::-1]
        limit = self.in_flight or max(1, len(queue))
        running: dict = {}
        try:
            while queue or running:
                while queue and len(running) < limit:
                    item = queue.pop()
                    running[self.executor.submit(function, item)] = item
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    yield running.pop(future), _outcome(future)
        finally:
            for future in running:
                future.cancel()


def as_sweep_executor(executor: Any):
    """``executor`` if it is a sweep executor (has ``map_unordered``), else wrapped in a
    :class:`FuturesExecutor` (any object with ``submit``)."""
    if callable(getattr(executor, "map_unordered", None)):
        return executor
    return FuturesExecutor(executor)
