"""The runner's names, where they were before it was split into the `regime.core.run`
package (see its modules)."""

from regime.core.run.executors import RunError
from regime.core.run.jobs import (
    DEFAULT_THRESHOLD,
    dataset_jobs,
    dataset_key,
    episode_seed,
    openloop_job,
    train_code,
)
from regime.core.run.provenance import git_state
from regime.core.run.scheduler import run_matrix
from regime.core.run.summary import CellFailure, RunSummary
from regime.core.run.tasks import episode_task, exit_with_parent, openloop_task

__all__ = [
    "DEFAULT_THRESHOLD",
    "CellFailure",
    "RunError",
    "RunSummary",
    "dataset_jobs",
    "dataset_key",
    "episode_seed",
    "episode_task",
    "exit_with_parent",
    "git_state",
    "openloop_job",
    "openloop_task",
    "run_matrix",
    "train_code",
]
