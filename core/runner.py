"""Run a matrix: datasets, fitting and calibration, then test episodes, into the store.

Work is split into content-addressed units so a re-run skips what is stored and a killed
run loses at most its in-flight episodes. Workers are separate processes (spawned); only the
parent writes to SQLite. Every random choice derives from (cell content, episode index), so
results do not depend on the worker count or completion order.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata as md
import json
import logging
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context, parent_process
from multiprocessing.managers import SyncManager
from pathlib import Path
from typing import Any

from regime.core.calibration import calibrate, stream_scores
from regime.core.dataset import Splits, cache_dir, dataset_path, episode_schedule, generate
from regime.core.detection import effective_warmup
from regime.core.episode import EpisodeTrace, StepError, run_episode
from regime.core.factory import make_adapter, make_environment, make_plugin
from regime.core.fitting import FitContext
from regime.core.matrix import EPISODE_BUDGET, Cell, Matrix, content_hash, expand, load_matrix
from regime.core.profile import TaskTiming, fit_stages
from regime.core.registry import Registry, load_registry
from regime.core.seeding import derive_seed
from regime.core.store import Store, StoreError, openloop_row, to_json, trace_row

DEFAULT_THRESHOLD = 0.5  # for detectors that are not calibrated (Oracle, No-Detect)
OPENLOOP_SPLIT = "open"  # the open-loop scoring episodes' split (seeds of their own)


# ----------------------------------------------------------------------------- worker side

_registry: Registry | None = None
_envs: dict[str, Any] = {}
_cells: dict[str, dict[str, Any]] = {}
_report: Callable[[tuple], None] | None = None  # (cell label, stage, done, total) -> parent


def exit_with_parent(poll_s: float = 1.0) -> None:
    """End this worker process soon after the process that started it dies (a `kill -9` of
    `regime run` must not leave workers computing for nobody). Workers never write the db,
    so ending them at any point loses nothing that is stored."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _init_worker(report: Callable[[tuple], None] | None = None) -> None:
    global _registry, _report
    _report = report
    if parent_process() is not None:  # a pool worker (not Ray's, not this process)
        exit_with_parent()
    try:
        import torch

        torch.set_num_threads(1)  # one core per worker; also keeps results deterministic
    except ImportError:
        pass
    _registry = load_registry()


def _reg() -> Registry:
    if _registry is None:
        _init_worker()
    assert _registry is not None
    return _registry


def _env(domain: dict[str, Any]):
    key = content_hash(domain)
    if key not in _envs:
        _envs[key] = make_environment(domain, _reg())
    return _envs[key]


def train_code(spec: dict[str, Any]) -> dict[str, Any]:
    """The identity of the code that plays the training domain (core/matrix.py: expand)."""
    code = spec["code"]
    return code.get("train_domain", code["domain"])


def _splits(spec: dict[str, Any], seed: int) -> Splits:
    training = spec["training"]
    domain = training["domain"]
    env = _env(domain)
    code = train_code(spec)
    return Splits(
        generate(env, domain, seed, "train", training["train_episodes"], code=code),
        generate(env, domain, seed, "val", training["val_episodes"], code=code),
    )


def dataset_task(domain: dict[str, Any], seed: int, split: str, n: int,
                 code: dict[str, Any]) -> dict[str, Any]:
    """Generate (or find cached) one open-loop episode set; returns its cache key and the
    simulator steps played (0 when it was cached)."""
    started = time.process_time()
    env = _env(domain)  # built once per worker and domain: its setup is timed apart
    setup = time.process_time() - started
    cached = dataset_path(domain, seed, split, n, code).exists()
    data = generate(env, domain, seed, split, n, code=code)
    return {"key": data.key, "cached": cached, "steps": 0 if cached else n * domain["horizon"],
            "setup_s": round(setup, 4)}


def _cross_domain(spec: dict[str, Any]) -> bool:
    """Whether a learned cell is evaluated on another simulator than it trains on, and so
    needs an evaluation backbone (LearnedDetector uses one exactly then). Another entry of
    the same domain (e.g. a longer horizon) shares the training backbone's feature space."""
    return spec["training"]["domain"]["name"] != spec["domain"]["name"]


def dataset_jobs(cell: Cell) -> list[tuple[dict[str, Any], str, int, dict[str, Any]]]:
    """The open-loop episode sets a cell's fit reads, as (domain, split, episodes, code):
    its training domain's train and validation sets, and for a cross-domain learned cell the
    evaluation domain's training episodes (its backbone)."""
    if "training" not in cell.spec:
        return []
    tr, code = cell.spec["training"], train_code(cell.spec)
    jobs = [(tr["domain"], "train", tr["train_episodes"], code),
            (tr["domain"], "val", tr["val_episodes"], code)]
    if "backbone" in cell.spec and _cross_domain(cell.spec):
        jobs.append((cell.spec["domain"], "train", tr["train_episodes"],
                     cell.spec["code"]["domain"]))
    return jobs


def dataset_key(cell: Cell, job: tuple) -> str:
    """The key a dataset job runs under: one task per distinct set."""
    domain, split, n, code = job
    return content_hash((domain, cell.seed, split, n, code))


def _fit_progress(cell: Cell, marks: list[tuple[str, int, float]]) -> Callable[[str, int, int],
                                                                               None]:
    """Forwards a fit's progress to the parent and keeps when each report came (the
    profile's fit stages)."""
    label = f"{cell.detector_label} s{cell.seed}"

    def progress(stage: str, done: int, total: int) -> None:
        marks.append((stage, done, time.process_time()))
        if _report is not None:
            _report((label, stage, done, total))

    return progress


def _fitted_detector(
    cell: Cell, report: bool = False, curves: bool = False
) -> tuple[Any, dict[str, Any], Splits | None]:
    """The cell's detector, fitted (checkpoints come from the cache after the first fit),
    with its fit record and the episodes it was fitted on (None when it needs none);
    `curves`: with per-epoch validation loss terms (FitContext.curves)."""
    reg = _reg()
    spec = cell.spec
    env = _env(spec["domain"])
    detector = make_plugin("detector", spec["detector"], reg, env.info)
    info: dict[str, Any] = {}
    splits = None
    if "training" in spec:
        splits = _splits(spec, cell.seed)
        backbone = None
        if "backbone" in spec:
            backbone = make_plugin("backbone", spec["backbone"], reg, splits.train.domain)
        context = FitContext(
            seed=cell.seed,
            training=spec["training"],
            backbone=backbone,
            cache_dir=cache_dir() / "checkpoints",
            train_domain=splits.train.domain,
            code={k: spec["code"].get(k) for k in ("pipeline", "detector", "backbone")},
            curves=curves,
        )
        marks: list[tuple[str, int, float]] = []
        if report:
            context.progress = _fit_progress(cell, marks)
        if backbone is not None and _cross_domain(spec):
            eval_data = generate(env, spec["domain"], cell.seed, "train",
                                 spec["training"]["train_episodes"], code=spec["code"]["domain"])
            context.eval_backbone = make_plugin("backbone", spec["backbone"], reg, env.info)
            context.eval_backbone.fit(eval_data, context)
        context.cache_dir.mkdir(parents=True, exist_ok=True)
        started, cpu = time.perf_counter(), time.process_time()
        detector.fit(splits, context)
        info["fit_s"] = round(time.perf_counter() - started, 3)
        info["cached"] = bool(detector.fit_cached)
        if report:
            info["stages"] = fit_stages(marks, cpu)  # empty: every part came from cache
        info["train_key"], info["val_key"] = splits.train.key, splits.val.key
    return detector, info, splits


@dataclass
class TaskFailure:
    """Why a task failed, worked out where it ran: its stage (dataset, fit, calibration,
    episode), the episode and step where known, a one-line cause and the traceback."""

    stage: str
    episode: int | None
    step: int | None
    cause: str
    traceback: str


@dataclass
class Done:
    """What a task returned, when (wall clock) and in which worker it ran, and the CPU
    seconds it took there (unlike wall time, not inflated by other processes' load)."""

    value: Any
    started: float
    ended: float
    worker: str
    cpu_s: float


class _InStage(Exception):
    """Carries the stage an exception was raised in out of a task (see `_stage`)."""

    def __init__(self, stage: str) -> None:
        super().__init__(stage)
        self.stage = stage


@contextlib.contextmanager
def _stage(name: str) -> Iterator[None]:
    try:
        yield
    except Exception as exc:
        raise _InStage(name) from exc


def _one_line(text: str, limit: int = 300) -> str:
    line = " ".join(text.split())
    return line if len(line) <= limit else line[: limit - 3] + "..."


def run_task(fn: Callable, stage: str, *args: Any) -> Done | TaskFailure:
    """fn(*args) in a worker, timed, or a TaskFailure: one failing cell never stops a
    worker."""
    started, cpu = time.time(), time.process_time()
    try:
        value = fn(*args)
        return Done(value, started, time.time(), f"{socket.gethostname()}:{os.getpid()}",
                    time.process_time() - cpu)
    except Exception as exc:
        if isinstance(exc, _InStage) and exc.__cause__ is not None:
            stage, exc = exc.stage, exc.__cause__
        episode = step = None
        if isinstance(exc, StepError):
            episode, step = exc.episode, exc.t
            cause = f"step {exc.t}: {exc.cause}"
        else:
            cause = f"{type(exc).__name__}: {exc}"
        return TaskFailure(stage, episode, step, _one_line(cause),
                           "".join(traceback.format_exception(exc)))


def prepare_task(cell: Cell) -> dict[str, Any]:
    """Fit and calibrate a cell's detector; returns the cell fields to store."""
    with _stage("fit"):
        detector, info, splits = _fitted_detector(cell, report=True)
    threshold = DEFAULT_THRESHOLD
    if type(detector).calibrated and splits is not None:
        cpu = time.process_time()
        with _stage("calibration"):
            result = calibrate(detector, splits.val, cell.spec["calibration"]["tolerance"])
        threshold = result["threshold"]
        info["calibration"] = result
        info["calibration_s"] = round(time.process_time() - cpu, 3)  # CPU seconds
    return {
        "threshold": threshold,
        "warmup": effective_warmup(detector.warmup),  # as every episode stores it
        "params": int(detector.parameter_count()),
        "privileged": int(type(detector).privileged),
        "fit_info": to_json(info),
        "status": "prepared",
    }


def _live_cell(cell: Cell, threshold: float | None = None) -> dict[str, Any]:
    if cell.hash not in _cells:
        reg = _reg()
        env = _env(cell.spec["domain"])
        detector, _, _ = _fitted_detector(cell)
        adapter = make_adapter(cell.spec["adapter"], reg, env.info)
        metrics = [reg.get("metric", name)() for name in cell.spec["code"]["metrics"]]
        _cells[cell.hash] = {"env": env, "detector": detector, "adapter": adapter,
                             "metrics": metrics}
    live = _cells[cell.hash]
    if threshold is not None:
        live["threshold"] = threshold
    return live


def openloop_job(cell: Cell) -> tuple:
    """The dataset job of the open-loop scoring episodes of a cell's (domain, seed): the
    same episodes for every detector, seeds disjoint from training, validation and test."""
    domain = cell.spec["domain"]
    return (domain, cell.seed, OPENLOOP_SPLIT, cell.openloop, cell.spec["code"]["domain"])


def openloop_task(cell: Cell, stored: list[int]) -> list[dict[str, Any]]:
    """Stream the cell's fitted detector over its open-loop scoring episodes, fed as in a
    live episode (`stream_scores`); returns the `openloop` rows not yet `stored`."""
    domain, seed, split, n, code = openloop_job(cell)
    data = generate(_env(domain), domain, seed, split, n, code=code)
    with _stage("openloop"):
        scores = stream_scores(_live_cell(cell)["detector"], data)
    return [openloop_row(cell.hash, i, data.seeds[i], data.transitions[i],
                         data.switch_times[i], [int(c) for c in data.change_times[i] if c >= 0],
                         scores[i])
            for i in range(n) if i not in set(stored)]


def episode_seed(cell: Cell, index: int) -> int:
    return derive_seed(cell.episode_key, "test", index)


def episode_task(
    cell: Cell, index: int, threshold: float, keep_trace: bool, keep_embedding: bool = True
) -> dict[str, Any]:
    """Play one closed-loop test episode; returns rows for the parent to store."""
    live = _live_cell(cell, threshold)
    env = live["env"]
    domain = cell.spec["domain"]
    schedule = episode_schedule(env, domain, cell.episode_key + "/test", index)
    started = time.perf_counter()
    trace = run_episode(
        env,
        schedule,
        episode_seed(cell, index),
        domain["horizon"],
        index,
        detector=live["detector"],
        adapter=live["adapter"],
        threshold=threshold,
    )
    wall = time.perf_counter() - started
    metrics: dict[str, float] = {}
    for metric in live["metrics"]:
        metrics.update(metric.episode(trace))
    before, after = schedule.transition.split("->")
    episode = {
        "cell_hash": cell.hash,
        "idx": index,
        "seed": trace.seed,
        "transition": schedule.transition,
        "before_type": before,
        "after_type": after,
        "switch_time": schedule.switch_time,
        "change_times": to_json(list(schedule.change_times)),
        "schedule": to_json(schedule.to_json()),
        "horizon": trace.horizon,
        "warmup": trace.warmup,
        "threshold": threshold,
        "alarms": to_json(trace.alarms),
        "wall_s": round(wall, 4),
    }
    rows = trace_rows(cell.hash, trace, keep_embedding) if keep_trace else []
    return {"episode": episode, "metrics": metrics, "traces": rows}


def trace_rows(
    cell_hash: str, trace: EpisodeTrace, keep_embedding: bool = True
) -> list[dict[str, Any]]:
    """The episode's per-step records as one binary `traces` row (core/traces.py)."""
    alarms = set(trace.alarms)
    steps = []
    for t in range(trace.horizon):
        record, output = trace.records[t], trace.outputs[t]
        steps.append(
            {
                "partner_type": record.partner_type,
                "switch_prob": float(output.switch_prob),
                "alarm": int(t in alarms),
                "type_probs": output.type_probs,
                "action_pred": output.action_pred,
                "partner_action": record.partner_action,
                "strategy": trace.strategies[t],
                "signals": record.signals,
                "internals": output.internals,
                "embedding": output.embedding,
            }
        )
    return [trace_row(cell_hash, trace.index, steps, keep_embedding)]


# ----------------------------------------------------------------------------- parent side


@dataclass
class CellFailure:
    """A failed cell as `regime run` reports it: its first failure and how many tasks failed."""

    cell: Cell
    stage: str
    episode: int | None
    step: int | None
    cause: str
    count: int = 1

    def describe(self) -> str:
        where = self.stage
        if self.episode is not None:
            kind = "validation episode" if self.stage == "calibration" else "episode"
            where += f", {kind} {self.episode}"
        many = f" ({self.count} tasks failed)" if self.count > 1 else ""
        return (f"{self.cell.detector_label} on {self.cell.domain_label}, seed "
                f"{self.cell.seed}: {where}: {self.cause}{many}")


@dataclass
class RunSummary:
    run_id: int
    db: Path
    cells: int
    episodes_run: int
    episodes_skipped: int
    matrix: Matrix
    failed: list[CellFailure] = field(default_factory=list)
    timings: list[TaskTiming] = field(default_factory=list)  # every finished task (profile)


def _git(root: Path, *args: str) -> bytes | None:
    """Output of a git command in `root`, or None without git or a repository."""
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def git_state(root: Path | None = None) -> dict[str, Any]:
    """The source tree results come from (regime's own by default): commit, whether tracked
    files differ from it, and a hash of that difference (`git diff HEAD --binary`; empty when
    clean), so runs from one dirty tree can be told from runs of other edits. Results
    databases (*.db) are outputs, not code: a run writing into a tracked results.db does
    not make the next run dirty."""
    root = root or Path(__file__).resolve().parent.parent
    commit = _git(root, "rev-parse", "HEAD")
    if commit is None:
        return {"git_commit": "", "git_dirty": None, "git_diff_hash": ""}
    diff = _git(root, "diff", "HEAD", "--binary", "--", ".", ":(exclude)*.db") or b""
    return {
        "git_commit": commit.decode().strip(),
        "git_dirty": int(bool(diff)),
        "git_diff_hash": hashlib.sha256(diff).hexdigest()[:16] if diff else "",
    }


def provenance(matrix_path: Path, matrix: Matrix, command: str,
               overrides: Sequence[str] = ()) -> dict[str, Any]:
    """What a run's results come from: the matrix as validated (`overrides` applied) and the
    overrides themselves, the command, the source tree, host and package versions."""
    versions = {}
    for dist in ("regime", "torch", "numpy", "mani-skill", "sapien", "overcooked-ai", "pluggy",
                 "pydantic", "sqlite-utils", "mambapy"):
        try:
            versions[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    for ep in md.entry_points(group="regime"):
        if ep.dist is not None and ep.dist.name not in versions:
            versions[ep.dist.name] = ep.dist.version
    return {
        "matrix": matrix.name,
        "matrix_path": str(matrix_path),
        "matrix_json": to_json(matrix.model_dump(mode="json")),
        "overrides_json": to_json(list(overrides)),
        "command": command,
        **git_state(),
        "host": socket.gethostname(),
        "python": platform.python_version(),
        "versions_json": to_json(versions),
    }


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


class _Executor:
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
            _init_worker(on_report)

    def _new_pool(self, workers: int) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(workers, mp_context=get_context("spawn"),
                                   initializer=_init_worker, initargs=(self.report,))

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


def _ray_task(report: Any, fn: Callable, stage: str, *args: Any) -> Any:
    """A Ray task: a worker process Ray reuses, set up on its first task."""
    global _report
    if _registry is None:
        _init_worker()
    _report = report
    return run_task(fn, stage, *args)


class _RayExecutor:
    """Tasks on a Ray cluster (Ray schedules them); results and progress come back to this
    process, the only one that writes the db. The same interface as _Executor."""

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
        self.remote = ray.remote(num_cpus=1)(_ray_task)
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
                out.append((handle, TaskFailure("worker", None, None, _one_line(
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
        raise RunError(f"{where}: {_one_line(str(exc), 200)} (Ray's log: {log})") from None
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


class RunError(Exception):
    """A problem with how a run was asked for (e.g. no Ray cluster at --address)."""


STAGES = ("dataset", "fit", "calibration", "openloop", "episode", "worker")


def run_matrix(
    matrix_path: str | Path,
    db: str | Path | None = None,
    workers: int = 1,
    registry: Registry | None = None,
    progress: Any = None,
    command: str | None = None,
    max_episodes: int | None = EPISODE_BUDGET,
    executor: str = "local",
    address: str | None = None,
    overrides: Sequence[str] = (),
) -> RunSummary:
    """Validate, expand and run a matrix. `progress` is a rich Progress (or None);
    `max_episodes` refuses larger matrices (None: no limit); `executor` "local" runs
    `workers` processes here, "ray" runs tasks on the Ray cluster at `address`;
    `overrides` are `--set PATH=VALUE` texts applied to the file before validation.

    Tasks flow as their inputs are ready: datasets, then each cell's fit and calibration,
    then its test episodes. A task that fails marks its cell `failed` (with the stage,
    episode, cause and traceback in the failures table) and every other task goes on; each
    result is stored as it arrives, so no completed work is lost.
    """
    matrix_path = Path(matrix_path)
    registry = registry or load_registry()
    # raises MatrixError before anything is written
    matrix = load_matrix(matrix_path, registry, max_episodes, overrides)
    cells = expand(matrix, registry)
    db_path = Path(db or matrix.db)
    if not db_path.is_absolute() and db is None:
        db_path = Path.cwd() / db_path

    fit_tasks: dict[tuple[str, str], Any] = {}

    def on_report(item: tuple) -> None:
        label, stage, done, total = item
        if progress is None:
            return
        key = (label, stage)
        if key not in fit_tasks:
            fit_tasks[key] = progress.add_task(f"  {label}: {stage}", total=total)
        progress.update(fit_tasks[key], completed=done, total=total)

    # the executor first: no cluster at --address is an error before the db is touched
    if executor == "ray":
        pool: _Executor | _RayExecutor = _RayExecutor(address, on_report)
    else:
        pool = _Executor(workers, on_report)
    try:
        store = Store.open(db_path)
        run_id = store.start_run(**provenance(matrix_path, matrix,
                                              command or " ".join(sys.argv), overrides))
    except BaseException:
        pool.close(cancel=True)
        raise

    def task(name: str, total: int):
        return progress.add_task(name, total=total) if progress is not None else None

    def advance(task_id, n: int = 1):
        if progress is not None and task_id is not None:
            progress.advance(task_id, n)

    status = "failed"
    ran = skipped = 0
    failures: dict[str, list[TaskFailure]] = {}
    timings: list[TaskTiming] = []
    try:
        rows = []
        for cell in cells:
            existing = store.cell(cell.hash)
            row = {
                "hash": cell.hash,
                "matrix": cell.matrix,
                "domain": cell.domain,
                "domain_label": cell.domain_label,
                "detector": cell.detector,
                "detector_label": cell.detector_label,
                "seed": cell.seed,
                "episodes": max(cell.episodes, (existing or {}).get("episodes") or 0),
                "spec": to_json(cell.spec),
                "config": cell.config,
                "role": registry.get("detector", cell.detector).role,
                "adapts": int(registry.get("adapter", cell.spec["adapter"]["name"]).adapts),
                "run_id": run_id,
            }
            if existing is None:
                row["status"] = "pending"
            rows.append(row)
        store.define_cells(run_id, rows, [c.episodes for c in cells])
        by_hash = {c.hash: c for c in cells}
        to_prepare = [c for c in cells if store.cell(c.hash)["threshold"] is None]
        # open-loop datasets for fitting and calibration, one per (domain, seed, split)
        datasets: dict[str, tuple] = {}
        needs: dict[str, set[str]] = {}  # cell hash -> dataset keys it waits for
        for cell in to_prepare:
            needs[cell.hash] = set()
            for domain, split, n, domain_code in dataset_jobs(cell):
                key = dataset_key(cell, (domain, split, n, domain_code))
                datasets[key] = (domain, cell.seed, split, n, domain_code)
                needs[cell.hash].add(key)
        # open-loop scores: each cell waits for its scoring set and its own preparation
        open_waits: dict[str, set[str]] = {}
        open_stored: dict[str, list[int]] = {}
        unprepared = {c.hash for c in to_prepare}
        for cell in cells:
            stored = store.done_openloop(cell.hash) if cell.openloop else set()
            if len(stored & set(range(cell.openloop))) == cell.openloop:
                continue
            job = openloop_job(cell)
            key = content_hash(job)
            datasets[key] = job
            open_waits[cell.hash] = {key} | ({"prepared"} if cell.hash in unprepared else set())
            open_stored[cell.hash] = sorted(stored)
        episodes_of: dict[str, list[tuple]] = {}
        for cell in cells:
            done = store.done_episodes(cell.hash)
            embeddings = matrix.traces.embeddings
            episodes_of[cell.hash] = []
            for idx in range(cell.episodes):
                if idx in done:
                    skipped += 1
                    continue
                episodes_of[cell.hash].append(
                    (cell, idx, idx < matrix.traces.episodes,
                     embeddings is None or idx < embeddings))
        t_data = task("datasets", len(datasets))
        t_fit = task("fit + calibrate", len(to_prepare))
        episode_total = sum(len(jobs) for jobs in episodes_of.values())
        t_ep = task("episodes", episode_total)
        t_open = task("open-loop scores", len(open_waits)) if open_waits else None
        pending: dict[int, tuple[str, Any]] = {}

        def submit_episodes(cell: Cell, threshold: float) -> None:
            for cell_, idx, keep_trace, keep_embedding in episodes_of[cell.hash]:
                job = (cell_, idx, threshold, keep_trace, keep_embedding)
                pending[pool.submit(episode_task, "episode", *job)] = ("episode", job)

        def fail(cell: Cell, failure: TaskFailure, episode: int | None = None,
                 blocks: bool = True) -> None:
            """`blocks`: the failure stops the cell's test episodes (not open-loop scoring)."""
            nonlocal episode_total
            if failure.stage in ("episode", "worker") and failure.episode is None:
                failure.episode = episode
            if blocks and (failure.stage in ("dataset", "fit", "calibration") or episode is None):
                episode_total -= len(episodes_of[cell.hash])  # its episodes will not run
                if progress is not None and t_ep is not None:
                    progress.update(t_ep, total=episode_total)
            failures.setdefault(cell.hash, []).append(failure)
            store.record_failure({
                "run_id": run_id, "cell_hash": cell.hash, "stage": failure.stage,
                "episode": failure.episode, "step": failure.step, "cause": failure.cause,
                "traceback": failure.traceback,
            })

        def open_ready(cell_hash: str, done: str) -> None:
            waits = open_waits.get(cell_hash)
            if waits is None:
                return
            waits.discard(done)
            if not waits:
                del open_waits[cell_hash]
                cell = by_hash[cell_hash]
                pending[pool.submit(openloop_task, "openloop", cell, open_stored[cell_hash])] = (
                    "openloop", cell)

        for key, job in datasets.items():
            pending[pool.submit(dataset_task, "dataset", *job)] = ("dataset", key)
        for cell in to_prepare:
            if not needs[cell.hash]:
                pending[pool.submit(prepare_task, "fit", cell)] = ("prepare", cell)
        for cell in cells:
            row = store.cell(cell.hash)
            if row["threshold"] is not None:
                submit_episodes(cell, row["threshold"])
        while pending:
            for handle, result in pool.wait():
                kind, job = pending.pop(handle)
                if isinstance(result, Done):
                    timings.append(_timing(kind, job, result, datasets))
                    result = result.value
                if kind == "dataset":
                    advance(t_data)
                    for cell_hash, keys in list(needs.items()):
                        if job not in keys:
                            continue
                        if isinstance(result, TaskFailure):
                            needs.pop(cell_hash)
                            fail(by_hash[cell_hash], result)
                            advance(t_fit)
                            continue
                        keys.discard(job)
                        if not keys:
                            needs.pop(cell_hash)
                            cell = by_hash[cell_hash]
                            pending[pool.submit(prepare_task, "fit", cell)] = ("prepare", cell)
                    for cell_hash, waits in list(open_waits.items()):
                        if job not in waits:
                            continue
                        if isinstance(result, TaskFailure):
                            del open_waits[cell_hash]
                            fail(by_hash[cell_hash], result, blocks=False)
                            advance(t_open)
                        else:
                            open_ready(cell_hash, job)
                elif kind == "prepare":
                    advance(t_fit)
                    if isinstance(result, TaskFailure):
                        fail(job, result)
                        if open_waits.pop(job.hash, None) is not None:
                            advance(t_open)
                    else:
                        store.upsert_cell({"hash": job.hash, **result})
                        submit_episodes(job, result["threshold"])
                        open_ready(job.hash, "prepared")
                elif kind == "openloop":
                    advance(t_open)
                    if isinstance(result, TaskFailure):
                        fail(job, result, blocks=False)
                    else:
                        store.write_openloop(result)
                else:
                    advance(t_ep)
                    cell, idx = job[0], job[1]
                    if isinstance(result, TaskFailure):
                        fail(cell, result, idx)
                        continue
                    result["episode"]["run_id"] = run_id
                    store.write_episode(result["episode"], result["metrics"], result["traces"])
                    ran += 1
        for cell in cells:
            if cell.hash not in failures and (
                len(store.done_episodes(cell.hash)) >= cell.episodes
            ):
                store.upsert_cell({"hash": cell.hash, "status": "done"})
        status = "failed" if failures else "done"
    except BaseException as exc:  # Ctrl-C, or e.g. a full disk: stop, keep what is stored
        if isinstance(exc, KeyboardInterrupt):
            status = "interrupted"
        pool.close(cancel=True)
        raise
    finally:
        pool.close()
        with contextlib.suppress(StoreError):  # a full or lost disk: the next open marks it
            store.end_run(run_id, status)
        store.close()
    summary = [_summarise(by_hash[h], found) for h, found in failures.items()]
    summary.sort(key=lambda f: cells.index(f.cell))
    return RunSummary(run_id, db_path, len(cells), ran, skipped, matrix, summary, timings)


def _timing(kind: str, job: Any, done: Done, datasets: dict[str, tuple]) -> TaskTiming:
    """A finished task's profile entry (core/profile.py)."""
    timing = TaskTiming(kind, "", None, done.started, done.ended, done.worker, done.cpu_s)
    if kind == "dataset":
        timing.domain = datasets[job][0]["label"]
        timing.steps, timing.cached = done.value["steps"], done.value["cached"]
        timing.setup_s = done.value["setup_s"]
        return timing
    cell = job if kind in ("prepare", "openloop") else job[0]
    timing.domain, timing.detector = cell.domain_label, cell.detector_label
    if kind == "prepare":
        timing.fit = json.loads(done.value["fit_info"])
        timing.cached = "stages" in timing.fit and not timing.fit["stages"]  # from checkpoints
    elif kind == "openloop":  # detector steps streamed over stored episodes, no simulator
        timing.steps = sum(row["horizon"] for row in done.value)
    else:
        timing.steps = done.value["episode"]["horizon"]
    return timing


def _summarise(cell: Cell, found: list[TaskFailure]) -> CellFailure:
    """A cell's first failure in pipeline order (stage, then episode), whatever order the
    workers finished in."""
    first = min(found, key=lambda f: (STAGES.index(f.stage), -1 if f.episode is None
                                      else f.episode, f.step or 0))
    return CellFailure(cell, first.stage, first.episode, first.step, first.cause, len(found))
