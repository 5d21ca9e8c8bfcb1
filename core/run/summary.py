"""What a run reports: its summary, each failed cell's first failure, and a profile entry per
finished task."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from regime.core.matrix import Cell, Matrix
from regime.core.profile import TaskTiming
from regime.core.run.tasks import Done, TaskFailure

STAGES = ("dataset", "fit", "calibration", "openloop", "episode", "worker")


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


def task_timing(kind: str, job: Any, done: Done, datasets: dict[str, tuple]) -> TaskTiming:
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


def summarise(cell: Cell, found: list[TaskFailure]) -> CellFailure:
    """A cell's first failure in pipeline order (stage, then episode), whatever order the
    workers finished in."""
    first = min(found, key=lambda f: (STAGES.index(f.stage), -1 if f.episode is None
                                      else f.episode, f.step or 0))
    return CellFailure(cell, first.stage, first.episode, first.step, first.cause, len(found))
