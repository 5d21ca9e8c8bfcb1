"""Where a run's time went: every task's worker-side timing, summed per stage and detector.

The runner records one `TaskTiming` per finished task (dataset, prepare = fit and
calibration, episode): its wall-clock span and the CPU seconds the worker spent on it
(process time: on a machine shared with other work, wall time stretches with their load,
CPU time much less). A prepare task's fit is split into the stages the fit reported
through `FitContext.progress` (the backbone's and the detector's training loops: each
stage lasts until its last report), so backbone fitting and detector training are priced
apart without the runner knowing either. The simulator floor is the domain's raw simulator
rate (`Environment.raw_steps_per_s`, where a domain has one): the share of a stage's CPU
time that stepping the bare simulator would have taken.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any


@dataclass
class TaskTiming:
    """One finished task: its stage, what it belonged to, when and where it ran (wall clock
    in the worker), the simulator steps it played, and for a prepare task its fit record."""

    stage: str  # dataset, prepare, openloop, episode
    domain: str  # domain label
    detector: str | None  # detector label (None for a dataset)
    started: float
    ended: float
    worker: str
    cpu_s: float  # CPU seconds in the worker
    steps: int = 0
    cached: bool = False
    setup_s: float = 0.0  # a dataset task's share spent building the simulator
    fit: dict[str, Any] = field(default_factory=dict)

    @property
    def wall_s(self) -> float:
        return self.ended - self.started


def fit_stages(marks: list[tuple[str, int, float]], started: float) -> dict[str, Any]:
    """Per stage of a fit, from its progress reports (stage, epochs done, CPU time): seconds
    (from the end of the previous stage, or the fit's start, to its last report), epochs,
    and the steady seconds per epoch (between its first and last report; the first epoch
    also carries the stage's setup, e.g. encoding the episodes)."""
    out: dict[str, Any] = {}
    previous_end = started
    for stage in dict.fromkeys(name for name, _, _ in marks):
        times = [t for name, _, t in marks if name == stage]
        epochs = max(done for name, done, _ in marks if name == stage)
        entry = {"s": round(times[-1] - previous_end, 4), "epochs": epochs}
        if len(times) > 1:
            entry["epoch_s"] = round((times[-1] - times[0]) / (len(times) - 1), 4)
        out[stage] = entry
        previous_end = times[-1]
    return out


def _share(steps: int, floor: float | None, seconds: float) -> float | None:
    """The share of `seconds` the raw simulator needs for `steps` (None: no floor known)."""
    if not floor or not seconds or not steps:
        return None
    return round(100 * steps / floor / seconds, 1)


def stage_rows(timings: list[TaskTiming], floors: dict[str, float] | None = None
               ) -> list[dict[str, Any]]:
    """One row per stage and domain, and per detector where a stage has them: tasks (cache
    hits among them), CPU seconds and (for whole tasks) wall seconds, simulator steps, steps
    per CPU second and the simulator floor's share. `floors`: raw simulator steps/s by
    domain label."""
    floors = floors or {}
    groups: dict[tuple[str, str, str], dict[str, Any]] = defaultdict(
        lambda: {"tasks": 0, "cached": 0, "cpu_s": 0.0, "wall_s": 0.0, "steps": 0,
                 "epochs": 0})

    def add(stage: str, domain: str, detector: str, seconds: float, steps: int = 0,
            cached: bool = False, epochs: int = 0, wall: float | None = None) -> None:
        g = groups[(stage, domain, detector)]
        g["tasks"] += 1
        g["cached"] += int(cached)
        g["cpu_s"] += seconds
        g["wall_s"] = None if wall is None or g["wall_s"] is None else g["wall_s"] + wall
        g["steps"] += steps
        g["epochs"] += epochs

    for t in timings:
        if t.stage == "dataset":
            add("dataset", t.domain, "", t.cpu_s, t.steps, t.cached, wall=t.wall_s)
        elif t.stage == "episode":
            add("episodes", t.domain, t.detector or "", t.cpu_s, t.steps, wall=t.wall_s)
        elif t.stage == "openloop":
            add("open-loop scoring", t.domain, t.detector or "", t.cpu_s, wall=t.wall_s)
        else:
            stages = t.fit.get("stages") or {}
            rest = t.cpu_s
            for name, entry in stages.items():
                kind = "backbone" if name.startswith("backbone") else "fit"
                add(kind, t.domain, t.detector or "", entry["s"], epochs=entry["epochs"])
                rest -= entry["s"]
            calibration = t.fit.get("calibration_s", 0.0)
            if "calibration_s" in t.fit:
                add("calibration", t.domain, t.detector or "", calibration)
            if not t.fit:
                continue  # nothing to fit or calibrate (e.g. the Oracle)
            # what is left: setup, checkpoint loads (a cached fit) and saves
            add("fit overhead", t.domain, t.detector or "", max(rest - calibration, 0.0),
                cached=t.cached)
    rows = []
    order = ("dataset", "backbone", "fit", "fit overhead", "calibration", "open-loop scoring",
             "episodes")
    for (stage, domain, detector), g in sorted(
            groups.items(), key=lambda kv: (order.index(kv[0][0]), kv[0][1], kv[0][2])):
        floor = floors.get(domain)
        rows.append({
            "stage": stage, "domain": domain, "detector": detector, "tasks": g["tasks"],
            "cached": g["cached"], "cpu_s": round(g["cpu_s"], 2),
            "wall_s": None if g["wall_s"] is None else round(g["wall_s"], 2),
            "steps": g["steps"] or None, "epochs": g["epochs"] or None,
            "steps_per_s": round(g["steps"] / g["cpu_s"], 1) if g["steps"] and g["cpu_s"]
            else None,
            "floor_pct": _share(g["steps"], floor, g["cpu_s"]),
        })
    return rows


def utilisation(timings: list[TaskTiming], workers: int) -> dict[str, Any]:
    """Wall time from the first task's start to the last one's end, wall seconds spent in
    tasks, and how busy the workers were over that span (100% = never idle)."""
    if not timings:
        return {"wall_s": 0.0, "task_wall_s": 0.0, "busy_pct": None, "workers": workers}
    wall = max(t.ended for t in timings) - min(t.started for t in timings)
    busy = sum(t.wall_s for t in timings)
    return {"wall_s": round(wall, 2), "task_wall_s": round(busy, 2), "workers": workers,
            "busy_pct": round(100 * busy / (wall * workers), 1) if wall > 0 else None}


def floor_ratio(timings: list[TaskTiming], workers: int, floors: dict[str, float]
                ) -> dict[str, Any]:
    """The run's cost against its floors: workers x wall time over (the raw simulator's time
    for every simulated step + the backbones' and detectors' training loops). None when a
    simulated domain has no raw floor (by domain label)."""
    sim = train = 0.0
    for t in timings:
        if t.stage in ("dataset", "episode") and t.steps:
            floor = floors.get(t.domain)
            if not floor:
                return {"sim_floor_s": None, "train_floor_s": None, "ratio": None}
            sim += t.steps / floor
        for entry in (t.fit.get("stages") or {}).values():
            train += entry["s"]
    wall = utilisation(timings, workers)["wall_s"]
    total = sim + train
    return {"sim_floor_s": round(sim, 2), "train_floor_s": round(train, 2),
            "ratio": round(wall * workers / total, 2) if total else None}
