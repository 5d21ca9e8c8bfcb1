"""The order a run's tasks go in, and what is stored as each ends: datasets, then each cell's
fit and calibration as soon as its datasets exist, then its open-loop scores and test
episodes as soon as it is fitted."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from regime.core.matrix import EPISODE_BUDGET, Cell, Matrix, content_hash, expand, load_matrix
from regime.core.profile import TaskTiming
from regime.core.registry import Registry, load_registry
from regime.core.run.executors import LocalExecutor, RayExecutor
from regime.core.run.jobs import dataset_jobs, dataset_key, openloop_job
from regime.core.run.provenance import provenance
from regime.core.run.summary import RunSummary, summarise, task_timing
from regime.core.run.tasks import (
    Done,
    TaskFailure,
    dataset_task,
    episode_task,
    openloop_task,
    prepare_task,
)
from regime.core.store import Store, StoreError, to_json


class Bars:
    """A run's bars on a rich Progress (none without one): one per kind of task, by key,
    and one per fit stage a worker reports."""

    def __init__(self, progress: Any) -> None:
        self.progress = progress
        self.ids: dict[str, Any] = {}
        self.fits: dict[tuple[str, str], Any] = {}

    def on_report(self, item: tuple) -> None:
        label, stage, done, total = item
        if self.progress is None:
            return
        key = (label, stage)
        if key not in self.fits:
            self.fits[key] = self.progress.add_task(f"  {label}: {stage}", total=total)
        self.progress.update(self.fits[key], completed=done, total=total)

    def add(self, key: str, name: str, total: int) -> None:
        if self.progress is not None:
            self.ids[key] = self.progress.add_task(name, total=total)

    def advance(self, key: str) -> None:
        if key in self.ids:
            self.progress.advance(self.ids[key], 1)

    def resize(self, key: str, total: int) -> None:
        if key in self.ids:
            self.progress.update(self.ids[key], total=total)


class Scheduler:
    """One run of `cells` on `pool` into `store` under `run_id`. `run` plans what is not
    stored yet, submits each task once its inputs exist and stores each result as it
    arrives; a task that fails marks its cell failed and every other task goes on."""

    def __init__(self, matrix: Matrix, cells: list[Cell], registry: Registry, store: Store,
                 run_id: int, pool: LocalExecutor | RayExecutor, bars: Bars) -> None:
        self.matrix, self.cells, self.registry = matrix, cells, registry
        self.store, self.run_id, self.pool, self.bars = store, run_id, pool, bars
        self.by_hash = {c.hash: c for c in cells}
        self.pending: dict[int, tuple[str, Any]] = {}  # handle -> (kind, job)
        self.datasets: dict[str, tuple] = {}  # key -> dataset_task's arguments
        self.needs: dict[str, set[str]] = {}  # cell hash -> dataset keys it waits for
        self.open_waits: dict[str, set[str]] = {}  # cell hash -> what its scoring waits for
        self.open_stored: dict[str, list[int]] = {}  # cell hash -> open-loop rows stored
        self.episodes_of: dict[str, list[tuple]] = {}  # cell hash -> its episode jobs to run
        self.failures: dict[str, list[TaskFailure]] = {}
        self.timings: list[TaskTiming] = []
        self.ran = self.skipped = self.episode_total = 0

    def run(self) -> None:
        """Run every task not stored yet; the run's status is stored however it ends."""
        status = "failed"
        try:
            self._define_cells()
            self._start(self._plan())
            while self.pending:
                for handle, result in self.pool.wait():
                    self._collect(handle, result)
            self._finish()
            status = "failed" if self.failures else "done"
        except BaseException as exc:  # Ctrl-C, or e.g. a full disk: stop, keep what is stored
            if isinstance(exc, KeyboardInterrupt):
                status = "interrupted"
            self.pool.close(cancel=True)
            raise
        finally:
            self.pool.close()
            with contextlib.suppress(StoreError):  # a full or lost disk: the next open marks it
                self.store.end_run(self.run_id, status)
            self.store.close()

    def summary(self, db_path: Path) -> RunSummary:
        failed = [summarise(self.by_hash[h], found) for h, found in self.failures.items()]
        failed.sort(key=lambda f: self.cells.index(f.cell))
        return RunSummary(self.run_id, db_path, len(self.cells), self.ran, self.skipped,
                          self.matrix, failed, self.timings)

    def _define_cells(self) -> None:
        rows = []
        for cell in self.cells:
            existing = self.store.cell(cell.hash)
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
                "role": self.registry.get("detector", cell.detector).role,
                "adapts": int(self.registry.get("adapter", cell.spec["adapter"]["name"]).adapts),
                "run_id": self.run_id,
            }
            if existing is None:
                row["status"] = "pending"
            rows.append(row)
        self.store.define_cells(self.run_id, rows, [c.episodes for c in self.cells])

    def _plan(self) -> list[Cell]:
        """What the stored rows lack; returns the cells to fit and calibrate."""
        to_prepare = [c for c in self.cells if self.store.cell(c.hash)["threshold"] is None]
        # open-loop datasets for fitting and calibration, one per (domain, seed, split)
        for cell in to_prepare:
            self.needs[cell.hash] = set()
            for domain, split, n, domain_code in dataset_jobs(cell):
                key = dataset_key(cell, (domain, split, n, domain_code))
                self.datasets[key] = (domain, cell.seed, split, n, domain_code)
                self.needs[cell.hash].add(key)
        self._plan_openloop({c.hash for c in to_prepare})
        self._plan_episodes()
        return to_prepare

    def _plan_openloop(self, unprepared: set[str]) -> None:
        """Each cell's open-loop scoring waits for its scoring set and its own preparation."""
        for cell in self.cells:
            stored = self.store.done_openloop(cell.hash) if cell.openloop else set()
            if len(stored & set(range(cell.openloop))) == cell.openloop:
                continue
            job = openloop_job(cell)
            key = content_hash(job)
            self.datasets[key] = job
            self.open_waits[cell.hash] = {key} | (
                {"prepared"} if cell.hash in unprepared else set())
            self.open_stored[cell.hash] = sorted(stored)

    def _plan_episodes(self) -> None:
        traces = self.matrix.traces
        for cell in self.cells:
            done = self.store.done_episodes(cell.hash)
            self.episodes_of[cell.hash] = []
            for idx in range(cell.episodes):
                if idx in done:
                    self.skipped += 1
                    continue
                self.episodes_of[cell.hash].append(
                    (cell, idx, idx < traces.episodes,
                     traces.embeddings is None or idx < traces.embeddings))

    def _start(self, to_prepare: list[Cell]) -> None:
        """The bars, and every task whose inputs exist already."""
        self.bars.add("datasets", "datasets", len(self.datasets))
        self.bars.add("fit", "fit + calibrate", len(to_prepare))
        self.episode_total = sum(len(jobs) for jobs in self.episodes_of.values())
        self.bars.add("episodes", "episodes", self.episode_total)
        if self.open_waits:
            self.bars.add("openloop", "open-loop scores", len(self.open_waits))
        for key, job in self.datasets.items():
            self._submit("dataset", key, dataset_task, "dataset", *job)
        for cell in to_prepare:
            if not self.needs[cell.hash]:
                self._submit("prepare", cell, prepare_task, "fit", cell)
        for cell in self.cells:
            row = self.store.cell(cell.hash)
            if row["threshold"] is not None:
                self._submit_episodes(cell, row["threshold"])

    def _submit(self, kind: str, job: Any, fn: Callable, stage: str, *args: Any) -> None:
        self.pending[self.pool.submit(fn, stage, *args)] = (kind, job)

    def _submit_episodes(self, cell: Cell, threshold: float) -> None:
        for cell_, idx, keep_trace, keep_embedding in self.episodes_of[cell.hash]:
            job = (cell_, idx, threshold, keep_trace, keep_embedding)
            self._submit("episode", job, episode_task, "episode", *job)

    def _open_ready(self, cell_hash: str, done: str) -> None:
        """`done` (a dataset key or "prepared") is ready: score the cell once all it waits
        for is."""
        waits = self.open_waits.get(cell_hash)
        if waits is None:
            return
        waits.discard(done)
        if not waits:
            del self.open_waits[cell_hash]
            cell = self.by_hash[cell_hash]
            self._submit("openloop", cell, openloop_task, "openloop", cell,
                         self.open_stored[cell_hash])

    def _fail(self, cell: Cell, failure: TaskFailure, episode: int | None = None,
              blocks: bool = True) -> None:
        """`blocks`: the failure stops the cell's test episodes (not open-loop scoring)."""
        if failure.stage in ("episode", "worker") and failure.episode is None:
            failure.episode = episode
        if blocks and (failure.stage in ("dataset", "fit", "calibration") or episode is None):
            self.episode_total -= len(self.episodes_of[cell.hash])  # its episodes will not run
            self.bars.resize("episodes", self.episode_total)
        self.failures.setdefault(cell.hash, []).append(failure)
        self.store.record_failure({
            "run_id": self.run_id, "cell_hash": cell.hash, "stage": failure.stage,
            "episode": failure.episode, "step": failure.step, "cause": failure.cause,
            "traceback": failure.traceback,
        })

    def _collect(self, handle: int, result: Any) -> None:
        """A task ended: profile it and hand its result to its kind's step."""
        kind, job = self.pending.pop(handle)
        if isinstance(result, Done):
            self.timings.append(task_timing(kind, job, result, self.datasets))
            result = result.value
        steps = {"dataset": self._on_dataset, "prepare": self._on_prepared,
                 "openloop": self._on_scored, "episode": self._on_episode}
        steps[kind](job, result)

    def _on_dataset(self, key: str, result: Any) -> None:
        self.bars.advance("datasets")
        for cell_hash, keys in list(self.needs.items()):
            if key not in keys:
                continue
            if isinstance(result, TaskFailure):
                self.needs.pop(cell_hash)
                self._fail(self.by_hash[cell_hash], result)
                self.bars.advance("fit")
                continue
            keys.discard(key)
            if not keys:
                self.needs.pop(cell_hash)
                cell = self.by_hash[cell_hash]
                self._submit("prepare", cell, prepare_task, "fit", cell)
        for cell_hash, waits in list(self.open_waits.items()):
            if key not in waits:
                continue
            if isinstance(result, TaskFailure):
                del self.open_waits[cell_hash]
                self._fail(self.by_hash[cell_hash], result, blocks=False)
                self.bars.advance("openloop")
            else:
                self._open_ready(cell_hash, key)

    def _on_prepared(self, cell: Cell, result: Any) -> None:
        self.bars.advance("fit")
        if isinstance(result, TaskFailure):
            self._fail(cell, result)
            if self.open_waits.pop(cell.hash, None) is not None:
                self.bars.advance("openloop")
        else:
            self.store.upsert_cell({"hash": cell.hash, **result})
            self._submit_episodes(cell, result["threshold"])
            self._open_ready(cell.hash, "prepared")

    def _on_scored(self, cell: Cell, result: Any) -> None:
        self.bars.advance("openloop")
        if isinstance(result, TaskFailure):
            self._fail(cell, result, blocks=False)
        else:
            self.store.write_openloop(result)

    def _on_episode(self, job: tuple, result: Any) -> None:
        self.bars.advance("episodes")
        cell, idx = job[0], job[1]
        if isinstance(result, TaskFailure):
            self._fail(cell, result, idx)
            return
        result["episode"]["run_id"] = self.run_id
        self.store.write_episode(result["episode"], result["metrics"], result["traces"])
        self.ran += 1

    def _finish(self) -> None:
        for cell in self.cells:
            if cell.hash not in self.failures and (
                len(self.store.done_episodes(cell.hash)) >= cell.episodes
            ):
                self.store.upsert_cell({"hash": cell.hash, "status": "done"})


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
    bars = Bars(progress)
    # the executor first: no cluster at --address is an error before the db is touched
    if executor == "ray":
        pool: LocalExecutor | RayExecutor = RayExecutor(address, bars.on_report)
    else:
        pool = LocalExecutor(workers, bars.on_report)
    try:
        store = Store.open(db_path)
        run_id = store.start_run(**provenance(matrix_path, matrix,
                                              command or " ".join(sys.argv), overrides))
    except BaseException:
        pool.close(cancel=True)
        raise
    scheduler = Scheduler(matrix, cells, registry, store, run_id, pool, bars)
    scheduler.run()
    return scheduler.summary(db_path)
