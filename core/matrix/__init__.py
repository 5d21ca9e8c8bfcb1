"""Experiment matrices: YAML in, validated specs and content-hashed cells out.

A matrix is validated whole (core fields, then every plugin's own options, then the rules
that span fields) before anything runs; each problem becomes one line naming the file, the
YAML line, the dotted field path and what was expected. Hostile files (any bytes, any size,
deep nesting, alias bombs) are refused in milliseconds, before any value is built.

schema.py holds the pydantic models, loading.py the YAML, `--set` overrides and load_matrix,
problems.py how problems are placed and told, checks.py the checks against the plugins and
expansion.py the cells and their identities. This module re-exports what the rest of regime
imports, so callers name `regime.core.matrix` only.
"""

from regime.core.matrix.expansion import (
    Cell,
    chosen,
    config_tag,
    content_hash,
    domain_code,
    expand,
    resolve_domain,
)
from regime.core.matrix.loading import dump_yaml, load_matrix, read_matrix, read_yaml
from regime.core.matrix.problems import MatrixError, format_loc
from regime.core.matrix.schema import EPISODE_BUDGET, DetectorEntry, DomainEntry, Matrix, Training

__all__ = [
    "EPISODE_BUDGET",
    "Cell",
    "DetectorEntry",
    "DomainEntry",
    "Matrix",
    "MatrixError",
    "Training",
    "chosen",
    "config_tag",
    "content_hash",
    "domain_code",
    "dump_yaml",
    "expand",
    "format_loc",
    "load_matrix",
    "read_matrix",
    "read_yaml",
    "resolve_domain",
]
