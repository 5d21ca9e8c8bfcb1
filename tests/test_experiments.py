"""Every shipped matrix validates against the installed plugins (no run)."""

from pathlib import Path

import pytest

from regime.core.matrix import expand, load_matrix
from regime.core.registry import load_registry

EXPERIMENTS = sorted((Path(__file__).resolve().parent.parent / "experiments").glob("*.yaml"))


@pytest.fixture(scope="module")
def registry():
    return load_registry()


@pytest.mark.parametrize("path", EXPERIMENTS, ids=[p.stem for p in EXPERIMENTS])
def test_shipped_matrix_validates_and_expands(path, registry):
    cells = expand(load_matrix(path, registry), registry)
    assert cells and len({c.hash for c in cells}) == len(cells)


def test_the_paper_matrices_are_shipped():
    names = {p.stem for p in EXPERIMENTS}
    assert {"quickstart", "showcase", "paper-main", "paper-extended", "paper-overcooked",
            "paper-ablation", "smoke-maniskill", "smoke-overcooked"} <= names


def test_the_readme_main_job_leaves_the_committed_results_db_alone(registry):
    path = next(p for p in EXPERIMENTS if p.stem == "quickstart")
    assert Path(load_matrix(path, registry).db).name != "results.db"


def test_the_ablation_scores_maniskill_open_loop(registry):
    path = next(p for p in EXPERIMENTS if p.stem == "paper-ablation")
    adapters = {c.domain: c.spec["adapter"]["name"]
                for c in expand(load_matrix(path, registry), registry)}
    assert adapters == {"maniskill": "fixed", "overcooked": "belief"}
