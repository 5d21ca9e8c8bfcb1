"""Where tasks run: a spawn-based local process pool (or this process, for one worker), or
a Ray cluster. Both take submit(fn, stage, *args) and hand results back from wait(), and
forward workers' fit progress to this process, the only one that writes the db."""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
import tempfile
import threading
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from multiprocessing.managers import SyncManager
from pathlib import Path
from typing import Any

from regime.core.run.tasks import (
    TaskFailure,
    exit_with_parent,
    init_worker,
    one_line,
    ray_task,
    run_task,
)


class RunError(Exception):
    """A problem with how a run was asked for (e.g. no Ray cluster at --address)."""


class _QueueReport:
    """Picklable sender of worker progress to the parent."""

    def __init__(self, queue: Any) -> None:
        self.queue = queue

    def __call__(self, item: tuple) -> None:
        self.queue.put(item)


def _drain(get: Callable[[], Any], on_report: Callable[[tuple], None]) -> None:
    """Forward worker progress to the progress bars until the sender stops (None)."""
    while True:
        try:
            item = get()
        except (EOFError, OSError):
            return
        if item is None:
            return
        on_report(item)


class LocalExecutor:
    """Runs tasks: a spawn-based process pool, or the calling process for one worker.

    submit(fn, stage, *args) returns a handle; wait() blocks until at least one task ends
    and returns (handle, result) pairs, a result being what fn returned or a TaskFailure.

    A worker that dies (killed, out of memory, crashed) breaks the whole pool, so every task
    on it is lost, innocent or not. The pool holds only as many tasks as it has workers (the
    rest wait here), so the lost ones are those that were running: each is retried on a fresh
    pool; one lost twice runs once more alone, in a pool of its own, and only a task that
    kills even that worker is reported failed (stage "worker"). One bad task never fails
    the tasks that happened to share the pool with it.
    """

    def __init__(self, workers: int, on_report: Callable[[tuple], None] | None = None):
        self.workers = workers
        self.pool: ProcessPoolExecutor | None = None
        self.manager = None
        self.report = None
        self.queue: list[tuple[int, Callable, str, tuple]] = []  # in-process: not yet run
        self.counter = 0
        self.tasks: dict[int, tuple[Callable, str, tuple]] = {}  # pool mode: not yet ended
        self.backlog: deque[int] = deque()  # submitted, waiting for a free worker
        self.futures: dict[Future, int] = {}
        self.lost: dict[int, int] = {}  # times a task was lost with a dying worker
        self.alone: dict[Future, tuple[int, ProcessPoolExecutor]] = {}
        if workers > 1:
            context = get_context("spawn")
            if on_report is not None:
                self.manager = SyncManager(ctx=context)
                self.manager.start(initializer=exit_with_parent)
                queue = self.manager.Queue()
                self.report = _QueueReport(queue)
                threading.Thread(target=_drain, args=(queue.get, on_report), daemon=True).start()
            self.pool = self._new_pool(workers)
        else:
            init_worker(on_report)

    def _new_pool(self, workers: int) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(workers, mp_context=get_context("spawn"),
                                   initializer=init_worker, initargs=(self.report,))

    def submit(self, fn: Callable, stage: str, *args: Any) -> int:
        self.counter += 1
        if self.pool is None:
            self.queue.append((self.counter, fn, stage, args))
        else:
            self.tasks[self.counter] = (fn, stage, args)
            self.backlog.append(self.counter)
        return self.counter

    def _fill(self) -> None:
        """Hand waiting tasks to the pool while a worker is free, on a fresh pool if the last
        one broke."""
        while self.backlog and len(self.futures) < self.workers:
            handle = self.backlog.popleft()
            fn, stage, args = self.tasks[handle]
            assert self.pool is not None
            try:
                future = self.pool.submit(run_task, fn, stage, *args)
            except BrokenProcessPool:
                self.pool.shutdown(wait=False, cancel_futures=True)
                self.pool = self._new_pool(self.workers)
                future = self.pool.submit(run_task, fn, stage, *args)
            self.futures[future] = handle

    def wait(self) -> list[tuple[int, Any]]:
        if self.pool is None:
            handle, fn, stage, args = self.queue.pop(0)
            return [(handle, run_task(fn, stage, *args))]
        while True:
            self._fill()
            done, _ = wait([*self.futures, *self.alone], return_when=FIRST_COMPLETED)
            out = []
            for future in done:
                if future in self.alone:
                    handle, pool = self.alone.pop(future)
                    pool.shutdown(wait=False)
                elif future in self.futures:
                    handle = self.futures.pop(future)
                else:
                    continue
                result = self._result(handle, future)
                if result is not None:
                    del self.tasks[handle]
                    out.append((handle, result))
            if out:
                return out

    def _result(self, handle: int, future: Future) -> Any:
        """The task's result or TaskFailure; None when it was lost and is running again."""
        try:
            return future.result()
        except BrokenProcessPool as exc:
            if self._retry(handle):
                return None
            cause = (f"BrokenProcessPool: the task's worker process died each of the "
                     f"{self.lost[handle]} times it ran, the last time alone in a pool of its "
                     f"own (killed, out of memory or crashed)")
            return TaskFailure("worker", None, None, cause,
                               "".join(traceback.format_exception(exc)))
        except Exception as exc:
            return TaskFailure("worker", None, None, f"{type(exc).__name__}: {exc}",
                               "".join(traceback.format_exception(exc)))

    def _retry(self, handle: int) -> bool:
        """Run a task lost with a dying worker again: on the shared pool the first time, then
        alone; False when it was already lost alone (it is the one killing its worker)."""
        self.lost[handle] = self.lost.get(handle, 0) + 1
        if self.lost[handle] == 1:
            self.backlog.appendleft(handle)
        elif self.lost[handle] == 2:
            fn, stage, args = self.tasks[handle]
            pool = self._new_pool(1)
            self.alone[pool.submit(run_task, fn, stage, *args)] = (handle, pool)
        else:
            return False
        return True

    def close(self, cancel: bool = False) -> None:
        for _, pool in self.alone.values():
            pool.shutdown(wait=not cancel, cancel_futures=cancel)
        self.alone.clear()
        if self.pool is not None:
            self.pool.shutdown(wait=not cancel, cancel_futures=cancel)
            self.pool = None
        if self.manager is not None:
            self.manager.shutdown()
            self.manager = None


class RayExecutor:
    """Tasks on a Ray cluster (Ray schedules them); results and progress come back to this
    process, the only one that writes the db. The same interface as LocalExecutor."""

    def __init__(self, address: str | None, on_report: Callable[[tuple], None] | None = None):
        try:
            import ray
        except ImportError:
            raise RunError("--executor ray needs Ray: pip install 'regime[ray]'") from None
        self.ray = ray
        unreachable = _unreachable(address)
        if unreachable:
            raise RunError(f"--address {address}: cannot start or reach a Ray cluster: "
                           f"{unreachable}")
        env = {k: os.environ[k] for k in ("REGIME_CACHE",) if k in os.environ}
        _connect(lambda: ray.init(address=address, include_dashboard=False,
                                  logging_level=logging.WARNING,
                                  runtime_env={"env_vars": env} if env else None),
                 address)
        self.remote = ray.remote(num_cpus=1)(ray_task)
        self.refs: dict[Any, int] = {}
        self.counter = 0
        self.queue = None
        self.stop = threading.Event()
        if on_report is not None:
            from ray.util.queue import Empty, Queue

            self.queue = Queue(actor_options={"num_cpus": 0})

            def get() -> Any:
                while not self.stop.is_set():
                    try:
                        return self.queue.get(timeout=0.5)
                    except Empty:
                        continue
                    except Exception:  # the queue's actor is gone: the run is closing
                        return None
                return None

            self.drain = threading.Thread(target=_drain, args=(get, on_report), daemon=True)
            self.drain.start()
        self.report = _QueueReport(self.queue) if self.queue is not None else None

    def submit(self, fn: Callable, stage: str, *args: Any) -> int:
        self.counter += 1
        self.refs[self.remote.remote(self.report, fn, stage, *args)] = self.counter
        return self.counter

    def wait(self) -> list[tuple[int, Any]]:
        ready, _ = self.ray.wait(list(self.refs), num_returns=1)
        out = []
        for ref in ready:
            handle = self.refs.pop(ref)
            try:
                out.append((handle, self.ray.get(ref)))
            except Exception as exc:  # Ray lost the task (a node or worker died)
                out.append((handle, TaskFailure("worker", None, None, one_line(
                    f"{type(exc).__name__}: {exc}"), "".join(traceback.format_exception(exc)))))
        return out

    def close(self, cancel: bool = False) -> None:
        if self.stop.is_set():
            return
        if cancel:
            for ref in self.refs:
                with contextlib.suppress(Exception):
                    self.ray.cancel(ref, force=True)
        self.stop.set()
        if self.queue is not None:
            with contextlib.suppress(Exception):
                self.queue.shutdown()
        self.ray.shutdown()


def ray_timeout() -> float:
    """Seconds to wait for a Ray cluster to accept this driver: $REGIME_RAY_TIMEOUT, else 30."""
    value = os.environ.get("REGIME_RAY_TIMEOUT", "")
    try:
        return max(float(value), 1.0) if value else 30.0
    except ValueError:
        return 30.0


def _connect(init: Callable[[], Any], address: str | None) -> None:
    """Run `ray.init` with a bounded wait and its own log: where something listens that is
    not Ray, or a cluster never answers, Ray retries for many minutes and prints its
    reconnect lines to the terminal. Ray writes those from native code to stderr, so
    stderr (fd 2) points at a log file while it connects; the log is named on failure."""
    where = f"--address {address or '(default)'}: cannot start or reach a Ray cluster"
    log = Path(tempfile.gettempdir()) / f"regime-ray-connect-{os.getpid()}.log"
    outcome: dict[str, BaseException | None] = {}
    timeout = ray_timeout()

    def attempt() -> None:
        try:
            init()
            outcome["error"] = None
        except BaseException as exc:  # reported below, in this thread
            outcome["error"] = exc

    sys.stderr.flush()
    saved = os.dup(2)
    with open(log, "ab") as sink:
        os.dup2(sink.fileno(), 2)
    thread = threading.Thread(target=attempt, daemon=True, name="ray-connect")
    try:
        thread.start()
        thread.join(timeout)
    finally:
        if "error" in outcome or not thread.is_alive():
            os.dup2(saved, 2)
            os.close(saved)
        else:  # Ray goes on retrying until exit: its lines stay in the log, ours do not
            sys.stderr = open(saved, "w", buffering=1)  # lives until this process exits
    if "error" not in outcome:
        raise RunError(f"{where}: no answer within {timeout:g} s (is it a Ray head's "
                       f"GCS port? set REGIME_RAY_TIMEOUT to wait longer; Ray's log: {log})")
    exc = outcome["error"]
    if exc is not None:
        raise RunError(f"{where}: {one_line(str(exc), 200)} (Ray's log: {log})") from None
    log.unlink(missing_ok=True)


def _unreachable(address: str | None) -> str | None:
    """Why nothing listens at a HOST:PORT address (Ray itself would retry for minutes)."""
    host, _, port = (address or "").rpartition(":")
    if not host or not port.isdigit() or "://" in address:
        return None  # auto, the default, or a Ray client address: Ray decides
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
    except OSError as exc:
        return exc.strerror or str(exc)
    return None
