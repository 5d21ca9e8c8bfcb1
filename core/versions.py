"""Versions of regime's own pipeline stages, in one place.

Each is part of the identity of every cell (and of every cache file) its stage produces:
bump one when that stage's behaviour changes and exactly the cells it touches rerun. Plugins
version themselves with their class's `code_version` and their distribution's version.
"""

# open-loop episode sets: generation and stored layout (core/dataset.py); 2: the ego keeps the
# domain's type-independent initial strategy (it used to start with the initial type's)
DATASET_VERSION = 2
TRAINING_VERSION = 2  # the one training loop (core/training/)
EPISODE_VERSION = 2  # the episode loop, alarm rule, calibration and per-episode rows


def pipeline(dataset: bool, training: bool) -> dict[str, int]:
    """The pipeline versions a cell depends on: every cell plays episodes; cells that fit
    or calibrate read open-loop datasets; learned cells also train."""
    out = {"episode": EPISODE_VERSION}
    if dataset:
        out["dataset"] = DATASET_VERSION
    if training:
        out["training"] = TRAINING_VERSION
    return out
