"""What running a set of matrices costs, priced with times measured in a results db.

An estimate, not a measurement: each (domain, detector) pair is priced per control step
from its stored test episodes (`wall_s / horizon`), each fit per training episode and epoch
from its stored `fit_s` (fits that loaded a cached checkpoint, `fit_info.cached`, are skipped;
in rows stored before that flag, fits under a second), calibration as streaming the
validation episodes at the test-episode rate, and open-loop dataset episodes at the rate of
the detector whose role is "no-detection" (No-Detect). Wall time on N machines is the ideal
packing of that work onto every core, but never less than the longest single fit (one task,
one core).
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from statistics import mean
from typing import Any

import sqlite_utils

from regime.core.matrix import Matrix, content_hash, expand
from regime.core.registry import Registry


@dataclass
class Prices:
    step_s: dict[tuple[str, str], float]  # (domain, detector) -> seconds per control step
    fit_unit_s: dict[str, float]  # detector -> seconds per training episode and epoch

    def step(self, domain: str, detector: str) -> tuple[float, bool]:
        """Seconds per step, and whether it was measured (else the domain's mean)."""
        if (domain, detector) in self.step_s:
            return self.step_s[(domain, detector)], True
        same = [v for (d, _), v in self.step_s.items() if d == domain] or list(
            self.step_s.values())
        return (mean(same) if same else 0.0), False

    def fit(self, detector: str) -> tuple[float, bool]:
        if detector in self.fit_unit_s:
            return self.fit_unit_s[detector], True
        return max(self.fit_unit_s.values(), default=0.0), False  # the slowest measured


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


def estimate(matrix: Matrix, registry: Registry, prices: Prices) -> dict[str, Any]:
    """CPU seconds of test episodes, open-loop datasets, fits and calibration; the longest
    fit; and which prices were guessed rather than measured."""
    test_s = fit_s = data_s = longest = 0.0
    guessed: set[str] = set()
    datasets: dict[str, tuple[str, int]] = {}
    for cell in expand(matrix, registry):
        domain, horizon = cell.domain, cell.spec["domain"]["horizon"]
        step, known = prices.step(domain, cell.detector)
        if not known:
            guessed.add(f"{cell.detector} on {domain}")
        test_s += cell.episodes * horizon * step
        training = cell.spec.get("training")
        if training is None:
            continue
        calibration = training["val_episodes"] * horizon * step
        one_fit = calibration
        if getattr(registry.get("detector", cell.detector), "learned", False):
            unit, known = prices.fit(cell.detector)
            if not known:
                guessed.add(f"{cell.detector} fit")
            one_fit += unit * training["train_episodes"] * training["epochs"]
        fit_s += one_fit
        longest = max(longest, one_fit)
        source = training["domain"]
        for split, n in (("train", training["train_episodes"]), ("val", training["val_episodes"])):
            datasets[content_hash([source, cell.seed, split, n])] = (source["name"],
                                                                     n * source["horizon"])
    # open-loop episodes cost what one without a detector costs (none registered: the mean)
    baseline = next(iter(registry.with_role("no-detection")), "")
    for domain, steps in datasets.values():
        data_s += steps * prices.step(domain, baseline)[0]
    return {"test_s": test_s, "data_s": data_s, "fit_s": fit_s, "longest_fit_s": longest,
            "guessed": sorted(guessed)}


def wall_hours(cost: dict[str, Any], machines: int, cores: int) -> float:
    total = cost["test_s"] + cost["data_s"] + cost["fit_s"]
    return max(total / (machines * cores), cost["longest_fit_s"]) / 3600
