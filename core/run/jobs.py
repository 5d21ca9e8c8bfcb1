"""The work a cell needs, as plain descriptions: the scheduler runs them, the cost
projection (core/benchmarks/cost.py) prices them."""

from __future__ import annotations

from typing import Any

from regime.core.matrix import Cell, content_hash
from regime.core.seeding import derive_seed

DEFAULT_THRESHOLD = 0.5  # for detectors that are not calibrated (Oracle, No-Detect)
OPENLOOP_SPLIT = "open"  # the open-loop scoring episodes' split (seeds of their own)


def train_code(spec: dict[str, Any]) -> dict[str, Any]:
    """The identity of the code that plays the training domain (core/matrix.py: expand)."""
    code = spec["code"]
    return code.get("train_domain", code["domain"])


def cross_domain(spec: dict[str, Any]) -> bool:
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
    if "backbone" in cell.spec and cross_domain(cell.spec):
        jobs.append((cell.spec["domain"], "train", tr["train_episodes"],
                     cell.spec["code"]["domain"]))
    return jobs


def dataset_key(cell: Cell, job: tuple) -> str:
    """The key a dataset job runs under: one task per distinct set."""
    domain, split, n, code = job
    return content_hash((domain, cell.seed, split, n, code))


def openloop_job(cell: Cell) -> tuple:
    """The dataset job of the open-loop scoring episodes of a cell's (domain, seed): the
    same episodes for every detector, seeds disjoint from training, validation and test."""
    domain = cell.spec["domain"]
    return (domain, cell.seed, OPENLOOP_SPLIT, cell.openloop, cell.spec["code"]["domain"])


def episode_seed(cell: Cell, index: int) -> int:
    return derive_seed(cell.episode_key, "test", index)
