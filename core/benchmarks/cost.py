"""What running a set of matrices costs: prices per unit of work, and the projection.

An estimate, not a measurement. Prices come either from a results db (`measured_prices`:
each (domain, detector) priced per control step from its stored test episodes, each fit
per training episode and epoch from its stored `fit_s`, skipping fits that loaded a cached
checkpoint (`fit_info.cached`; in rows stored before that flag, fits under a second)) or
from a short sample run's task timings (`sampled_prices`, what `regime bench matrix` runs:
every stage priced apart). The
projection expands the matrices into the runner's tasks, shares what the runner's caches
share (open-loop datasets by content, backbones and checkpoints by what determines them,
cells by hash; across matrices too, in the order given, as `regime reproduce` runs them),
prices each task, and plays the runner's schedule (core/run/scheduler.py: datasets first, each
cell's fit as soon as its datasets exist, its episodes as soon as it is fitted, first in
first out) on the given number of workers.
"""

from __future__ import annotations

import heapq
import json
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from statistics import mean, median
from typing import Any

import sqlite_utils

from regime.core.matrix import Cell, Matrix, content_hash, expand
from regime.core.profile import TaskTiming
from regime.core.registry import Registry
from regime.core.runner import dataset_jobs, dataset_key, train_code


@dataclass
class Prices:
    """Seconds per unit of work. Keys are (domain, detector) and detector names or labels:
    a lookup tries the cell's labels first, then its plugin names."""

    step_s: dict[tuple[str, str], float]  # test episodes: per control step
    fit_unit_s: dict[str, float]  # training: per training episode and epoch
    data_step_s: dict[str, float] = field(default_factory=dict)  # open-loop: per step
    calibration_step_s: dict[tuple[str, str], float] = field(default_factory=dict)
    fit_setup_s: dict[str, float] = field(default_factory=dict)  # per training episode, once
    backbone_s: dict[str, float] = field(default_factory=dict)  # domain: per training episode

    def step(self, cell: Cell) -> tuple[float, bool]:
        """Seconds per test step, and whether it was measured (else the domain's mean)."""
        for key in ((cell.domain_label, cell.detector_label), (cell.domain, cell.detector)):
            if key in self.step_s:
                return self.step_s[key], True
        same = [v for (d, _), v in self.step_s.items() if d in (cell.domain_label, cell.domain)]
        values = same or list(self.step_s.values())
        return (mean(values) if values else 0.0), False

    def fit(self, cell: Cell) -> tuple[float, float, bool]:
        """Per training episode: seconds per epoch and once per fit, and whether measured
        (else the slowest measured detector)."""
        for key in (cell.detector_label, cell.detector):
            if key in self.fit_unit_s:
                return self.fit_unit_s[key], self.fit_setup_s.get(key, 0.0), True
        return max(self.fit_unit_s.values(), default=0.0), max(
            self.fit_setup_s.values(), default=0.0), False

    def data_step(self, domain: dict[str, Any], baseline: str = "") -> float:
        """Seconds per open-loop step: measured, else what a test step of `baseline` (the
        detector whose role is no-detection) costs, else the domain's mean."""
        for key in (domain["label"], domain["name"]):
            if key in self.data_step_s:
                return self.data_step_s[key]
        for key in ((domain["label"], baseline), (domain["name"], baseline)):
            if key in self.step_s:
                return self.step_s[key]
        same = [v for (d, _), v in self.step_s.items() if d in (domain["label"], domain["name"])]
        return mean(same) if same else 0.0

    def calibration_step(self, cell: Cell) -> float:
        """Seconds per streamed validation step; unmeasured: the test step's price."""
        for key in ((cell.domain_label, cell.detector_label), (cell.domain, cell.detector)):
            if key in self.calibration_step_s:
                return self.calibration_step_s[key]
        return self.step(cell)[0]

    def backbone(self, domain: dict[str, Any]) -> float:
        return next((self.backbone_s[k] for k in (domain["label"], domain["name"])
                     if k in self.backbone_s), 0.0)


def measured_prices(db: sqlite_utils.Database) -> Prices:
    steps: dict[tuple[str, str], list[float]] = defaultdict(list)
    for row in db.query("select c.domain, c.detector, e.wall_s, e.horizon from episodes e "
                        "join cells c on c.hash = e.cell_hash where e.wall_s > 0"):
        steps[(row["domain"], row["detector"])].append(row["wall_s"] / row["horizon"])
    fits: dict[str, list[float]] = defaultdict(list)
    for row in db.query("select detector, spec, fit_info from cells where fit_info is not null"):
        info = json.loads(row["fit_info"])
        fit_s = info.get("fit_s") or 0.0
        cached = info["cached"] if "cached" in info else fit_s < 1.0  # before the flag
        training = json.loads(row["spec"]).get("training") or {}
        units = training.get("train_episodes", 0) * training.get("epochs", 0)
        if not cached and units:
            fits[row["detector"]].append(fit_s / units)
    return Prices({k: mean(v) for k, v in steps.items()}, {k: mean(v) for k, v in fits.items()})


def sampled_prices(timings: Iterable[TaskTiming], cells: list[Cell]) -> Prices:
    """Prices from a sample run's task timings (core/profile.py), in CPU seconds (a loaded
    machine's wall time is not what the same work costs on a quiet one), keyed by labels.
    Test steps: the median episode task over its steps (a worker's first episode of a cell also
    loads its detector and simulator); open-loop steps: dataset tasks less their simulator
    setup; training: the steady seconds per epoch of each fit's training stage, per
    training episode, and the rest of that stage (encoding the episodes: once per fit);
    the backbone stage per training episode; calibration per streamed validation step."""
    by_label = {(c.domain_label, c.detector_label): c for c in cells}
    test: dict[tuple[str, str], list[float]] = defaultdict(list)
    data: dict[str, list[tuple[float, int]]] = defaultdict(list)
    unit: dict[str, list[float]] = defaultdict(list)
    setup: dict[str, list[float]] = defaultdict(list)
    backbone: dict[str, list[float]] = defaultdict(list)
    calibration: dict[tuple[str, str], list[float]] = defaultdict(list)
    for t in timings:
        if t.stage == "dataset":
            if t.steps:
                data[t.domain].append((t.cpu_s - t.setup_s, t.steps))
            continue
        if t.stage == "openloop":
            continue  # not projected (docs/cost.md)
        key = (t.domain, t.detector or "")
        if t.stage == "episode":
            test[key].append(t.cpu_s / t.steps)
            continue
        cell = by_label.get(key)
        if cell is None or "training" not in cell.spec:
            continue
        training = cell.spec["training"]
        n_train = training["train_episodes"]
        for name, entry in (t.fit.get("stages") or {}).items():
            if name.startswith("backbone"):
                backbone[training["domain"]["label"]].append(entry["s"] / n_train)
            elif entry.get("epoch_s") is not None:
                unit[t.detector or ""].append(entry["epoch_s"] / n_train)
                setup[t.detector or ""].append(
                    max(entry["s"] - entry["epoch_s"] * entry["epochs"], 0.0) / n_train)
        if "calibration_s" in t.fit:
            steps = training["val_episodes"] * training["domain"]["horizon"]
            calibration[key].append(t.fit["calibration_s"] / steps)
    return Prices(
        {k: median(v) for k, v in test.items()},
        {k: mean(v) for k, v in unit.items()},
        {k: sum(s for s, _ in v) / sum(n for _, n in v) for k, v in data.items()},
        {k: mean(v) for k, v in calibration.items()},
        {k: mean(v) for k, v in setup.items()},
        {k: mean(v) for k, v in backbone.items()},
    )


# ----------------------------------------------------------------------------- the plan


def fit_key(cell: Cell) -> str | None:
    """What a learned cell's checkpoint depends on (LearnedDetector.checkpoint_key): its
    detector and options, training settings and data, seed, backbone and code identities.
    Cells with equal keys load one checkpoint."""
    if "backbone" not in cell.spec:
        return None
    spec, code = cell.spec, cell.spec["code"]
    return content_hash({
        "detector": spec["detector"]["name"], "params": spec["detector"]["params"],
        "training": spec["training"], "seed": cell.seed, "backbone": spec["backbone"],
        "code": [code.get("pipeline"), code.get("detector"), code.get("backbone"),
                 train_code(spec)],
    })


def backbone_key(cell: Cell, domain: dict[str, Any], split_code: dict[str, Any]) -> str:
    spec = cell.spec
    return content_hash({"backbone": spec["backbone"], "domain": domain, "seed": cell.seed,
                         "n": spec["training"]["train_episodes"], "code": split_code,
                         "identity": spec["code"].get("backbone")})


@dataclass
class _Task:
    kind: str  # dataset, prepare, episode
    seconds: float
    cell: Cell | None = None
    key: str = ""


@dataclass
class Shared:
    """What earlier work (matrices run before, in the same caches) already holds."""

    datasets: set[str] = field(default_factory=set)
    fits: set[str] = field(default_factory=set)
    backbones: set[str] = field(default_factory=set)
    episodes: dict[str, int] = field(default_factory=dict)  # cell hash -> episodes stored


def estimate(matrix: Matrix | list[Matrix], registry: Registry,
             prices: Prices | list[Prices], workers: Iterable[int] = (),
             shared: Shared | None = None, floors: dict[str, float] | None = None
             ) -> dict[str, Any]:
    """CPU seconds of test episodes, open-loop datasets and fits (backbone, training,
    calibration; `fit_s` is their sum), simulated steps, the longest prepare task, the
    projected wall seconds on each number of `workers` (the runner's schedule, matrices one
    after another, each priced by its own `prices` when a list), and which prices were
    guessed. Work `shared` already holds is free, and `shared` is updated with what these
    matrices add. With `floors` (raw simulator steps/s by domain label): `sim_floor_s`, the
    bare simulator's time for every simulated step (None when a domain has no floor), and
    `train_floor_s`, the training loops' own time (backbone and detector training)."""
    matrices = matrix if isinstance(matrix, list) else [matrix]
    price_list = prices if isinstance(prices, list) else [prices] * len(matrices)
    shared = shared if shared is not None else Shared()
    out: dict[str, Any] = {"test_s": 0.0, "data_s": 0.0, "backbone_s": 0.0, "train_s": 0.0,
                           "calibration_s": 0.0, "test_steps": 0, "data_steps": 0,
                           "longest_fit_s": 0.0, "guessed": set(), "fits": 0,
                           "shared_fits": 0, "shared_datasets": 0,
                           "steps_by_domain": defaultdict(int),
                           "by_detector": defaultdict(lambda: defaultdict(float))}
    graphs = [_graph(m, registry, p, shared, out)
              for m, p in zip(matrices, price_list, strict=True)]
    out["fit_s"] = out["backbone_s"] + out["train_s"] + out["calibration_s"]
    out["wall_s"] = {w: sum(simulate(g, w) for g in graphs) for w in workers}
    out["guessed"] = sorted(out["guessed"])
    out["train_floor_s"] = out["backbone_s"] + out["train_s"]
    out["sim_floor_s"] = None
    if floors is not None and all(d in floors for d in out["steps_by_domain"]):
        out["sim_floor_s"] = sum(n / floors[d] for d, n in out["steps_by_domain"].items())
    out["steps_by_domain"] = dict(out["steps_by_domain"])
    out["by_detector"] = {k: dict(v) for k, v in out["by_detector"].items()}
    return out


def _graph(matrix: Matrix, registry: Registry, prices: Prices, shared: Shared,
           out: dict[str, Any]) -> tuple[dict[str, _Task], list[tuple[_Task, set[str],
                                                                      list[_Task]]]]:
    """A matrix as the runner's tasks: datasets by key, and per cell its prepare task, the
    dataset keys it waits for and its episode tasks; totals go into `out`."""
    datasets: dict[str, _Task] = {}
    cells = []
    baseline = next(iter(registry.with_role("no-detection")), "")
    for cell in expand(matrix, registry):
        step, known = prices.step(cell)
        if not known:
            out["guessed"].add(f"{cell.detector_label} on {cell.domain_label}")
        horizon = cell.spec["domain"]["horizon"]
        stored = shared.episodes.get(cell.hash, 0)
        count = max(cell.episodes - stored, 0)
        shared.episodes[cell.hash] = max(stored, cell.episodes)
        episodes = [_Task("episode", horizon * step, cell) for _ in range(count)]
        out["test_s"] += count * horizon * step
        out["test_steps"] += count * horizon
        out["steps_by_domain"][cell.domain_label] += count * horizon
        out["by_detector"][cell.detector_label]["test_s"] += count * horizon * step
        if stored and "training" not in cell.spec:
            cells.append((_Task("prepare", 0.0, cell), set(), episodes))
            continue
        needs = set()
        for job in dataset_jobs(cell) if not stored else []:
            key = dataset_key(cell, job)
            needs.add(key)
            if key in datasets:
                continue
            domain, _, n = job[:3]
            seconds = 0.0
            if key in shared.datasets:
                out["shared_datasets"] += 1
            else:
                shared.datasets.add(key)
                seconds = n * domain["horizon"] * prices.data_step(domain, baseline)
                out["data_s"] += seconds
                out["data_steps"] += n * domain["horizon"]
                out["steps_by_domain"][domain["label"]] += n * domain["horizon"]
            datasets[key] = _Task("dataset", seconds, key=key)
        cells.append((_Task("prepare", 0.0 if stored else _prepare(cell, prices, shared, out),
                            cell), needs, episodes))
    return datasets, cells


def _prepare(cell: Cell, prices: Prices, shared: Shared, out: dict[str, Any]) -> float:
    """Seconds of a cell's prepare task: its backbone (first use), its training (unless a
    cell before it trained the same checkpoint) and its calibration."""
    if "training" not in cell.spec:
        return 0.0
    tr = cell.spec["training"]
    seconds = 0.0
    key = fit_key(cell)
    if key is not None:
        for domain, _, n, code in [j for j in dataset_jobs(cell) if j[1] == "train"]:
            bkey = backbone_key(cell, domain, code)
            if bkey not in shared.backbones:
                shared.backbones.add(bkey)
                backbone = n * prices.backbone(domain)
                seconds += backbone
                out["backbone_s"] += backbone
        out["fits"] += 1
        if key in shared.fits:
            out["shared_fits"] += 1
        else:
            shared.fits.add(key)
            unit, setup, known = prices.fit(cell)
            if not known:
                out["guessed"].add(f"{cell.detector_label} fit")
            epochs = cell.spec["detector"]["params"].get("epochs") or tr["epochs"]
            train = tr["train_episodes"] * (unit * epochs + setup)
            seconds += train
            out["train_s"] += train
    calibration = tr["val_episodes"] * tr["domain"]["horizon"] * prices.calibration_step(cell)
    out["calibration_s"] += calibration
    seconds += calibration
    out["longest_fit_s"] = max(out["longest_fit_s"], seconds)
    out["by_detector"][cell.detector_label]["fit_s"] += seconds
    return seconds


def simulate(graph: tuple[dict[str, _Task], list], workers: int) -> float:
    """Wall seconds of the runner's schedule of one matrix on `workers`: every dataset
    submitted first, then each cell's prepare task once its datasets are done (cells that
    need none at once), its episodes once it is prepared; each worker takes the oldest
    submitted task (a process pool's queue)."""
    datasets, cells = graph
    queue: list[tuple[int, _Task]] = []
    counter = 0

    def submit(task: _Task) -> None:
        nonlocal counter
        counter += 1
        heapq.heappush(queue, (counter, task))

    waiting = {id(prep): (prep, set(needs), episodes) for prep, needs, episodes in cells}
    for task in datasets.values():
        submit(task)
    for prep, needs, _ in cells:
        if not needs:
            submit(prep)
    running: list[tuple[float, int, _Task]] = []
    now, free = 0.0, workers
    while queue or running:
        while free and queue:
            _, task = heapq.heappop(queue)
            heapq.heappush(running, (now + task.seconds, id(task), task))
            free -= 1
        now, _, task = heapq.heappop(running)
        free += 1
        if task.kind == "dataset":
            for prep, needs, _ in list(waiting.values()):
                if task.key in needs:
                    needs.discard(task.key)
                    if not needs:
                        submit(prep)
        elif task.kind == "prepare":
            for episode in waiting.pop(id(task))[2]:
                submit(episode)
    return now
