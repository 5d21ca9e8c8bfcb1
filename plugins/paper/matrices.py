"""The paper's matrices, registered as matrix sets (`regime_register_matrices`): its four
protocols at full size (experiments/paper-*.yaml, the default set) and their reduced copies
(experiments/reduced/paper-*-r.yaml). Imports nothing but pathlib: `regime plugins` reads it.
"""

from pathlib import Path

# The repository's experiments/ folder: the repository root is the `regime` package, so an
# editable install finds it two levels above this plugin (as cli.py finds it beside itself).
EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"
PROTOCOLS = ["paper-main", "paper-extended", "paper-overcooked", "paper-ablation"]
REDUCED = "-r"  # experiments/reduced/paper-X-r.yaml: paper-X at reduced scale, named apart
FULL_SET, REDUCED_SET = "paper", "paper-reduced"


def full() -> list[Path]:
    return [EXPERIMENTS / f"{name}.yaml" for name in PROTOCOLS]


def reduced() -> list[Path]:
    return [EXPERIMENTS / "reduced" / f"{name}{REDUCED}.yaml" for name in PROTOCOLS]
