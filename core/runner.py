"""Run a matrix: datasets, fitting and calibration, then test episodes, into the store.

Work is split into content-addressed units so a re-run skips what is stored and a killed
run loses at most its in-flight episodes. Workers are separate processes (spawned); only the
parent writes to SQLite. Every random choice derives from (cell content, episode index), so
results do not depend on the worker count or completion order.
"""

from __future__ import annotations

import importlib.metadata as md
import platform
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from regime.core.calibration import calibrate
from regime.core.dataset import Splits, cache_dir, episode_schedule, generate
from regime.core.episode import EpisodeTrace, run_episode
from regime.core.factory import make_adapter, make_environment, make_plugin
from regime.core.fitting import FitContext
from regime.core.matrix import EPISODE_BUDGET, Cell, Matrix, content_hash, expand, load_matrix
from regime.core.registry import Registry, load_registry
from regime.core.seeding import derive_seed
from regime.core.store import Store, to_json, to_json_rounded

DEFAULT_THRESHOLD = 0.5  # for detectors that are not calibrated (Oracle, No-Detect)
TRACE_DIGITS = 6  # significant digits kept in per-step traces (episode rows keep all)
EMBEDDING_DIGITS = 4  # embeddings only feed separability statistics


# ----------------------------------------------------------------------------- worker side

_registry: Registry | None = None
_envs: dict[str, Any] = {}
_cells: dict[str, dict[str, Any]] = {}
_report: Callable[[tuple], None] | None = None  # (cell label, stage, done, total) -> parent


def _init_worker(report: Callable[[tuple], None] | None = None) -> None:
    global _registry, _report
    _report = report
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


def _splits(spec: dict[str, Any], seed: int) -> Splits:
    training = spec["training"]
    domain = training["domain"]
    env = _env(domain)
    return Splits(
        generate(env, domain, seed, "train", training["train_episodes"]),
        generate(env, domain, seed, "val", training["val_episodes"]),
    )


def dataset_task(domain: dict[str, Any], seed: int, split: str, n: int) -> str:
    """Generate (or find cached) one open-loop episode set; returns its cache key."""
    return generate(_env(domain), domain, seed, split, n).key


def _cross_domain(spec: dict[str, Any]) -> bool:
    return spec["training"]["domain"]["label"] != spec["domain"]["label"]


def _fit_progress(cell: Cell) -> Callable[[str, int, int], None]:
    label = f"{cell.detector_label} s{cell.seed}"

    def progress(stage: str, done: int, total: int) -> None:
        if _report is not None:
            _report((label, stage, done, total))

    return progress


def _fitted_detector(
    cell: Cell, report: bool = False
) -> tuple[Any, dict[str, Any], Splits | None]:
    """The cell's detector, fitted (checkpoints come from the cache after the first fit),
    with its fit record and the episodes it was fitted on (None when it needs none)."""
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
        )
        if report:
            context.progress = _fit_progress(cell)
        if backbone is not None and _cross_domain(spec):
            eval_data = generate(env, spec["domain"], cell.seed, "train",
                                 spec["training"]["train_episodes"])
            context.eval_backbone = make_plugin("backbone", spec["backbone"], reg, env.info)
            context.eval_backbone.fit(eval_data, context)
        context.cache_dir.mkdir(parents=True, exist_ok=True)
        started = time.perf_counter()
        detector.fit(splits, context)
        info["fit_s"] = round(time.perf_counter() - started, 3)
        info["train_key"], info["val_key"] = splits.train.key, splits.val.key
    return detector, info, splits


def prepare_task(cell: Cell) -> dict[str, Any]:
    """Fit and calibrate a cell's detector; returns the cell fields to store."""
    detector, info, splits = _fitted_detector(cell, report=True)
    threshold = DEFAULT_THRESHOLD
    if type(detector).calibrated and splits is not None:
        result = calibrate(detector, splits.val, cell.spec["calibration"]["tolerance"])
        threshold = result["threshold"]
        info["calibration"] = result
    return {
        "threshold": threshold,
        "warmup": int(detector.warmup),
        "params": int(detector.parameter_count()),
        "privileged": int(type(detector).privileged),
        "fit_info": to_json(info),
        "status": "prepared",
    }


def _live_cell(cell: Cell, threshold: float) -> dict[str, Any]:
    if cell.hash not in _cells:
        reg = _reg()
        env = _env(cell.spec["domain"])
        detector, _, _ = _fitted_detector(cell)
        adapter = make_adapter(cell.spec["adapter"], reg, env.info)
        metrics = []
        for name in sorted(reg.names("metric")):
            metric = reg.get("metric", name)()
            if metric.domains is None or env.info.name in metric.domains:
                metrics.append(metric)
        _cells[cell.hash] = {"env": env, "detector": detector, "adapter": adapter,
                             "metrics": metrics}
    live = _cells[cell.hash]
    live["threshold"] = threshold
    return live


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
    alarms = set(trace.alarms)
    rows = []
    for t in range(trace.horizon):
        record, output = trace.records[t], trace.outputs[t]
        rows.append(
            {
                "cell_hash": cell_hash,
                "idx": trace.index,
                "t": t,
                "partner_type": record.partner_type,
                "switch_prob": float(output.switch_prob),
                "alarm": int(t in alarms),
                "type_probs": to_json_rounded(output.type_probs, TRACE_DIGITS),
                "action_pred": to_json_rounded(output.action_pred, TRACE_DIGITS),
                "partner_action": to_json_rounded(record.partner_action, TRACE_DIGITS),
                "strategy": to_json_rounded(trace.strategies[t], TRACE_DIGITS),
                "signals": to_json_rounded(record.signals, TRACE_DIGITS),
                "internals": to_json_rounded(output.internals, TRACE_DIGITS),
                "embedding": to_json_rounded(output.embedding if keep_embedding else None,
                                             EMBEDDING_DIGITS),
            }
        )
    return rows


# ----------------------------------------------------------------------------- parent side


@dataclass
class RunSummary:
    run_id: int
    db: Path
    cells: int
    episodes_run: int
    episodes_skipped: int
    matrix: Matrix


def provenance(matrix_path: Path, matrix: Matrix, command: str) -> dict[str, Any]:
    root = Path(__file__).resolve().parent.parent

    def git(*args: str) -> str:
        try:
            out = subprocess.run(
                ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
            )
            return out.stdout.strip() if out.returncode == 0 else ""
        except (OSError, subprocess.SubprocessError):
            return ""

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
        "command": command,
        "git_commit": git("rev-parse", "HEAD"),
        "git_dirty": int(bool(git("status", "--porcelain", "--untracked-files=no"))),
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


class _Executor:
    """A spawn-based process pool, or the calling process itself for one worker."""

    def __init__(self, workers: int, on_report: Callable[[tuple], None] | None = None):
        self.pool = None
        self.manager = None
        self.drain: threading.Thread | None = None
        if workers > 1:
            context = get_context("spawn")
            report = None
            if on_report is not None:
                self.manager = context.Manager()
                queue = self.manager.Queue()
                report = _QueueReport(queue)
                self.drain = threading.Thread(
                    target=self._drain, args=(queue, on_report), daemon=True
                )
                self.drain.start()
            self.pool = ProcessPoolExecutor(
                workers, mp_context=context, initializer=_init_worker, initargs=(report,)
            )
        else:
            _init_worker(on_report)

    @staticmethod
    def _drain(queue: Any, on_report: Callable[[tuple], None]) -> None:
        while True:
            try:
                item = queue.get()
            except (EOFError, OSError):
                return
            if item is None:
                return
            on_report(item)

    def map(self, fn: Callable, jobs: Iterable[tuple], on_done: Callable[[tuple, Any], None]):
        """Run fn(*job) for each job, calling on_done(job, result) in the parent as each ends."""
        if self.pool is None:
            for job in jobs:
                on_done(job, fn(*job))
            return
        pending: dict[Future, tuple] = {self.pool.submit(fn, *job): job for job in jobs}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                job = pending.pop(future)
                on_done(job, future.result())

    def close(self, cancel: bool = False) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=not cancel, cancel_futures=cancel)
            self.pool = None
        if self.manager is not None:
            self.manager.shutdown()
            self.manager = None


def run_matrix(
    matrix_path: str | Path,
    db: str | Path | None = None,
    workers: int = 1,
    registry: Registry | None = None,
    progress: Any = None,
    command: str | None = None,
    max_episodes: int | None = EPISODE_BUDGET,
) -> RunSummary:
    """Validate, expand and run a matrix. `progress` is a rich Progress (or None);
    `max_episodes` refuses larger matrices (None: no limit)."""
    matrix_path = Path(matrix_path)
    registry = registry or load_registry()
    # raises MatrixError before anything is written
    matrix = load_matrix(matrix_path, registry, max_episodes)
    cells = expand(matrix, registry)
    db_path = Path(db or matrix.db)
    if not db_path.is_absolute() and db is None:
        db_path = Path.cwd() / db_path
    store = Store.open(db_path)
    run_id = store.start_run(**provenance(matrix_path, matrix, command or " ".join(sys.argv)))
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
            "run_id": run_id,
        }
        if existing is None:
            row["status"] = "pending"
        store.upsert_cell(row)

    def task(name: str, total: int):
        return progress.add_task(name, total=total) if progress is not None else None

    def advance(task_id, n: int = 1):
        if progress is not None and task_id is not None:
            progress.advance(task_id, n)

    fit_tasks: dict[tuple[str, str], Any] = {}

    def on_report(item: tuple) -> None:
        label, stage, done, total = item
        if progress is None:
            return
        key = (label, stage)
        if key not in fit_tasks:
            fit_tasks[key] = progress.add_task(f"  {label}: {stage}", total=total)
        progress.update(fit_tasks[key], completed=done, total=total)

    executor = _Executor(workers, on_report)
    status = "failed"
    ran = skipped = 0
    try:
        to_prepare = [c for c in cells if store.cell(c.hash)["threshold"] is None]
        # 1. open-loop datasets for fitting and calibration, one per (domain, seed, split)
        datasets = {}
        for cell in to_prepare:
            if "training" in cell.spec:
                tr = cell.spec["training"]
                for split, n in (("train", tr["train_episodes"]), ("val", tr["val_episodes"])):
                    key = content_hash([tr["domain"], cell.seed, split, n])
                    datasets[key] = (tr["domain"], cell.seed, split, n)
                if "backbone" in cell.spec and _cross_domain(cell.spec):
                    n = tr["train_episodes"]  # the evaluation domain's backbone data
                    key = content_hash([cell.spec["domain"], cell.seed, "train", n])
                    datasets[key] = (cell.spec["domain"], cell.seed, "train", n)
        t_data = task("datasets", len(datasets))
        executor.map(dataset_task, datasets.values(), lambda job, key: advance(t_data))

        # 2. fit and calibrate each cell that has no threshold yet
        t_fit = task("fit + calibrate", len(to_prepare))

        def prepared(job, fields):
            store.upsert_cell({"hash": job[0].hash, **fields})
            advance(t_fit)

        executor.map(prepare_task, [(c,) for c in to_prepare], prepared)

        # 3. closed-loop test episodes
        jobs = []
        for cell in cells:
            row = store.cell(cell.hash)
            done = store.done_episodes(cell.hash)
            for idx in range(cell.episodes):
                if idx in done:
                    skipped += 1
                    continue
                embeddings = matrix.traces.embeddings
                jobs.append((cell, idx, row["threshold"], idx < matrix.traces.episodes,
                             embeddings is None or idx < embeddings))
        t_ep = task("episodes", len(jobs))

        def stored(job, result):
            nonlocal ran
            result["episode"]["run_id"] = run_id
            store.write_episode(result["episode"], result["metrics"], result["traces"])
            ran += 1
            advance(t_ep)

        executor.map(episode_task, jobs, stored)
        for cell in cells:
            if len(store.done_episodes(cell.hash)) >= cell.episodes:
                store.upsert_cell({"hash": cell.hash, "status": "done"})
        status = "done"
    except KeyboardInterrupt:
        status = "interrupted"
        executor.close(cancel=True)
        raise
    finally:
        executor.close()
        store.end_run(run_id, status)
    return RunSummary(run_id, db_path, len(cells), ran, skipped, matrix)
