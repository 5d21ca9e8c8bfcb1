"""What the runner hands a detector's fit, besides the episodes themselves."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from regime.core.interfaces import Backbone, DomainInfo


@dataclass
class FitContext:
    """seed: the cell's seed (torch init, shuffling); training: the matrix's `training`
    section (paper Sec. "Training objective" defaults); backbone: the frozen feature
    extractor to sit on (None for detectors that are not learned); cache_dir: where
    checkpoints live (keyed by content); train_domain: the domain the episodes come from
    (differs from the evaluation domain in cross-domain cells); eval_backbone: in those
    cells, the evaluation domain's own frozen backbone, fitted on its unlabelled open-loop
    training episodes (the ego's feature extractor exists in the domain it acts in; no
    type or switch label of that domain is used); progress(stage, done, total) reports long
    work to the runner's progress bars; code: the identity of the code the fit depends on
    (the cell's detector and backbone `code_version` and distribution versions, regime's
    pipeline versions), part of every checkpoint key; curves: record every loss term on the
    validation episodes after each epoch too (`regime bench diagnose`; the weights do not
    change, so it is no part of the key)."""

    seed: int
    training: dict[str, Any]
    backbone: Backbone | None
    cache_dir: Path
    train_domain: DomainInfo
    eval_backbone: Backbone | None = None
    progress: Callable[[str, int, int], None] = field(default=lambda stage, done, total: None)
    code: dict[str, Any] = field(default_factory=dict)
    curves: bool = False
