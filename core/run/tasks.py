"""What a worker does: its state (registry, environments, live cells), set up once per
process, and one function per task kind (a dataset, a cell's fit and calibration, its
open-loop scores, a test episode), run by `run_task`, which turns a raised exception into a
TaskFailure. Workers are spawned and import these by module path: keep them module-level."""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from multiprocessing import parent_process
from typing import Any

from regime.core.calibration import calibrate, stream_scores
from regime.core.dataset import Splits, cache_dir, dataset_path, episode_schedule, generate
from regime.core.detection import effective_warmup
from regime.core.episode import EpisodeTrace, StepError, run_episode
from regime.core.factory import make_adapter, make_environment, make_plugin
from regime.core.fitting import FitContext
from regime.core.matrix import Cell, content_hash
from regime.core.profile import fit_stages
from regime.core.registry import Registry, load_registry
from regime.core.run.jobs import (
    DEFAULT_THRESHOLD,
    cross_domain,
    episode_seed,
    openloop_job,
    train_code,
)
from regime.core.store import openloop_row, to_json, trace_row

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


def init_worker(report: Callable[[tuple], None] | None = None) -> None:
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
        init_worker()
    assert _registry is not None
    return _registry


def _env(domain: dict[str, Any]):
    key = content_hash(domain)
    if key not in _envs:
        _envs[key] = make_environment(domain, _reg())
    return _envs[key]


def ray_task(report: Any, fn: Callable, stage: str, *args: Any) -> Any:
    """A Ray task: a worker process Ray reuses, set up on its first task."""
    global _report
    if _registry is None:
        init_worker()
    _report = report
    return run_task(fn, stage, *args)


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


def one_line(text: str, limit: int = 300) -> str:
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
        return TaskFailure(stage, episode, step, one_line(cause),
                           "".join(traceback.format_exception(exc)))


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


def fitted_detector(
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
        if backbone is not None and cross_domain(spec):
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


def prepare_task(cell: Cell) -> dict[str, Any]:
    """Fit and calibrate a cell's detector; returns the cell fields to store."""
    with _stage("fit"):
        detector, info, splits = fitted_detector(cell, report=True)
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
        detector, _, _ = fitted_detector(cell)
        adapter = make_adapter(cell.spec["adapter"], reg, env.info)
        metrics = [reg.get("metric", name)() for name in cell.spec["code"]["metrics"]]
        _cells[cell.hash] = {"env": env, "detector": detector, "adapter": adapter,
                             "metrics": metrics}
    live = _cells[cell.hash]
    if threshold is not None:
        live["threshold"] = threshold
    return live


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
