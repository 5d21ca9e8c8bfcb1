"""Every shipped matrix validates against the installed plugins (no run)."""

from pathlib import Path

import pytest

from regime.core.matrix import expand, load_matrix
from regime.core.registry import load_registry

ROOT = Path(__file__).resolve().parent.parent / "experiments"
EXPERIMENTS = sorted(ROOT.rglob("*.yaml"))
PAPER = ["paper-main", "paper-extended", "paper-overcooked", "paper-ablation"]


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


def _evaluated(matrix, registry):
    """What fixes a matrix's test episodes and methods, apart from scale: per evaluated
    domain its protocol (label aside), and the detectors with their options and adapters."""
    cells = expand(matrix, registry)
    domains = {(c.domain_label, c.seed): {k: v for k, v in c.spec["domain"].items()
                                          if k != "label"} for c in cells}
    methods = {(c.detector_label, c.detector, str(c.spec["detector"]["params"]),
                str(c.spec["adapter"])) for c in cells}
    return sorted(map(str, domains.values())), methods, sorted({c.seed for c in cells})


@pytest.mark.parametrize("name", PAPER)
def test_reduced_matrices_keep_every_method_seed_and_transition(name, registry):
    """The reduced copies (experiments/reduced) cut only test episodes (never below 48, 4 per
    transition), epochs and training episodes, under names of their own."""
    full = load_matrix(ROOT / f"{name}.yaml", registry)
    reduced = load_matrix(ROOT / "reduced" / f"{name}-r.yaml", registry)
    assert reduced.name == f"{name}-r" and reduced.db == full.db
    assert _evaluated(reduced, registry) == _evaluated(full, registry)
    transitions = max(len(c.spec["domain"]["transitions"]) for c in expand(full, registry))
    assert reduced.episodes_per_seed >= max(48, 4 * transitions)
    assert reduced.episodes_per_seed <= full.episodes_per_seed
    assert reduced.training.epochs <= full.training.epochs
    assert reduced.training.train_episodes <= full.training.train_episodes
    assert reduced.training.val_episodes == full.training.val_episodes
    same = {"batch_size", "lr", "weight_decay", "lambda_type", "lambda_switch", "window"}
    assert {k: v for k, v in reduced.training if k in same} == {
        k: v for k, v in full.training if k in same}
    assert (reduced.tables, reduced.figures) == (full.tables, full.figures)


def test_reduced_extended_and_ablation_share_paper_main_r_fits(registry):
    """paper-extended-r trains on paper-main-r's 200-step domain, so its learned cells of
    seeds 0-4 (and the ablation's Full UA-ToM on ManiSkill) are paper-main-r's checkpoints."""
    from regime.core.benchmarks.cost import fit_key

    def cells(name):
        return expand(load_matrix(ROOT / "reduced" / f"{name}-r.yaml", registry), registry)

    main = {fit_key(c) for c in cells("paper-main")} - {None}
    extended = [c for c in cells("paper-extended") if fit_key(c)]
    assert {c.seed for c in extended if fit_key(c) in main} == {0, 1, 2, 3, 4}
    assert all(c.spec["domain"]["horizon"] == 300 for c in extended)
    assert all(c.spec["training"]["domain"]["horizon"] == 200 for c in extended)
    ablation = [c for c in cells("paper-ablation") if fit_key(c) in main]
    assert [(c.detector_label, c.domain) for c in ablation] == [("Full UA-ToM", "maniskill")]
