"""The matrix schema: the pydantic models of a matrix file and the bounds on its values.

Only the core fields; each plugin's own options are checked by its `Config` (checks.py).
Kept apart from reading and expansion so the format's reference (core/matrixdoc.py) and
anything that builds a Matrix in code need nothing else.
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

EPISODE_BUDGET = 10**6  # default; a larger matrix needs --yes (or --max-episodes)
MAX_SEED = 2**31 - 1  # seeds feed numpy and torch generators
MAX_HORIZON = 100_000  # steps per episode (the paper uses 200 and 300)

Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]
Tolerance = Annotated[int, Field(ge=0)]


def _invalid(message: str) -> PydanticCustomError:
    return PydanticCustomError("matrix_rule", message)


def _distinct(values: list, what: str) -> list:
    seen = set()
    for value in values:
        key = json.dumps(value)
        if key in seen:
            raise _invalid(f"{what} {value!r} is listed twice; expected distinct values")
        seen.add(key)
    return values


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PluginRef(Strict):
    name: str = Field(description="A registered name (`regime plugins` lists them).")
    params: dict[str, Any] = Field(
        default_factory=dict, description="The plugin's options, checked by its `Config`.")


class DomainEntry(Strict):
    name: str = Field(description="A registered domain.")
    label: str | None = Field(
        default=None, description="What tables and `train_on` call this entry, unique among "
        "`domains`; null: `name`.")
    horizon: int | None = Field(
        default=None, ge=2, le=MAX_HORIZON,
        description="Steps per episode here; null: the matrix's `horizon`.")
    switch_window: tuple[int, int] | None = Field(
        default=None, description="[start, end] of the scored switch here; null: the "
        "matrix's `switch_window`. The domain checks that its schedule fits the horizon.")
    partners: list[str] | None = Field(
        default=None, description="Partner types to play, distinct, at least two to switch "
        "between; null: every partner type the domain registers.")
    transitions: Literal["all"] | list[tuple[str, str]] = Field(
        default="all", description="[before, after] pairs of two different `partners`, "
        "distinct; `all`: every ordered pair. Test episodes cycle through them.")
    protocol: str = Field(
        default="single-switch", description="How episodes switch: one of the domain's "
        "protocols (Overcooked: `v1`, `v2`; others: `single-switch`).")
    options: dict[str, Any] = Field(
        default_factory=dict, description="The domain's options, checked by its `Config` "
        "(e.g. Overcooked's `layout`).")
    evaluate: bool = Field(
        default=True, description="false: no cells here, only training episodes for a "
        "detector's `train_on`. At least one domain is evaluated.")
    adapter: PluginRef | None = Field(
        default=None, description="The adapter of this domain's cells (a detector entry's "
        "`adapter` wins); null: the matrix's `adapter`.")

    @field_validator("partners")
    @classmethod
    def _distinct_partners(cls, value: list[str] | None) -> list[str] | None:
        if value is not None and not value:
            raise _invalid("expected at least two partner types, or leave the field out for "
                           "every type the domain registers; got an empty list")
        return None if value is None else _distinct(value, "partner type")

    @field_validator("transitions")
    @classmethod
    def _some_transitions(cls, value):
        if value != "all":
            if not value:
                raise _invalid("expected at least one [before, after] transition, or 'all'")
            _distinct([list(p) for p in value], "transition")
        return value

    @property
    def key(self) -> str:
        return self.label or self.name


class DetectorEntry(Strict):
    name: str = Field(description="A registered detector.")
    label: str | None = Field(
        default=None, description="What tables call this entry (e.g. an ablation), unique "
        "among `detectors`; null: `name`.")
    params: dict[str, Any] = Field(
        default_factory=dict, description="The detector's options, checked by its `Config` "
        "(a learned detector's: docs/plugins.md).")
    train_on: str | None = Field(
        default=None, description="The label of the domain entry to fit and calibrate on "
        "(cross-domain evaluation); null: each evaluated domain itself.")
    adapter: PluginRef | None = Field(
        default=None, description="The adapter of this detector's cells; null: the domain "
        "entry's, else the matrix's.")

    @property
    def key(self) -> str:
        return self.label or self.name


class Training(Strict):
    """Shared by every learned detector (paper Sec. "Training objective")."""

    train_episodes: int = Field(
        default=240, ge=1, description="Open-loop training episodes per seed.")
    val_episodes: int = Field(
        default=48, ge=1, description="Validation episodes per seed, from disjoint seeds; "
        "calibration uses them too.")
    epochs: int = Field(default=50, ge=1, description="Passes over the training set (paper: 50).")
    batch_size: int = Field(default=64, ge=1, description="Sequences per update (paper: 64).")
    lr: float = Field(default=1e-3, gt=0, description="Adam learning rate (paper: 1e-3).")
    weight_decay: float = Field(
        default=1e-4, ge=0, description="Adam weight decay (paper: 1e-4).")
    lambda_type: float = Field(
        default=1.0, ge=0, description="Weight of the type cross-entropy in the loss (paper: "
        "lambda_theta = 1).")
    lambda_switch: float = Field(
        default=2.0, ge=0, description="Weight of the switch binary cross-entropy (paper: "
        "lambda_s = 2).")
    window: int = Field(
        default=50, ge=2, description="T: steps of a training window, and a window-mode "
        "detector's context (paper Table \"Inference\": T = 50).")


class Calibration(Strict):
    """How a detector's alarm threshold is chosen on validation episodes (docs/metrics.md)."""

    tolerance: int = Field(
        default=3, ge=0, description="K: the threshold maximises switch F1 at +-K steps.")
    criterion: Literal["f1"] = Field(
        default="f1", description="What the threshold maximises: switch F1.")


class OpenLoop(Strict):
    """Open-loop scoring episodes per (evaluated domain, seed), shared by every detector of
    it (seeds disjoint from training, validation and test): each fitted, calibrated detector
    streams them and its switch score s_t is stored, for the threshold-free detection
    table and figure (docs/metrics.md). 0: none."""

    episodes: int = Field(
        default=0, ge=0, description="Open-loop scoring episodes per evaluated domain and seed.")


class Traces(Strict):
    episodes: int = Field(
        default=4, ge=0, description="N: the first N test episodes of every cell keep step "
        "traces.")
    embeddings: int | None = Field(
        default=None, ge=0, description="M: of those, the first M also keep the detector's "
        "embedding (the bulk of a trace); null: all of them.")


class Output(Strict):
    """A table or figure this matrix feeds: `regime reproduce` builds it from this matrix's
    cells alone, at each tolerance, passing `params` to the builder (e.g. the ablation's
    `reference`). Written as a bare name or as a mapping."""

    name: str = Field(description="A registered table or plot.")
    tolerances: list[Tolerance] | None = Field(
        default=None, description="Tolerances to build it at; null: the matrix's first.")
    params: dict[str, Any] = Field(
        default_factory=dict, description="Options passed to the builder, each one it takes.")

    @model_validator(mode="before")
    @classmethod
    def _from_name(cls, value: Any) -> Any:
        return {"name": value} if isinstance(value, str) else value


class Matrix(Strict):
    name: str = Field(description="What runs, cells and `--matrix` options call the matrix.")
    description: str = Field(default="", description="Free text for the file's readers.")
    db: str = Field(
        default="results.db", description="The SQLite results file, relative to the working "
        "directory; `regime run --db` overrides it.")
    seeds: list[Seed] = Field(
        min_length=1, description="Distinct seeds: one cell per domain, detector and seed, each "
        "with its own training, validation and test episodes.")
    episodes_per_seed: int = Field(
        ge=1, description="Test episodes per cell. `regime run` refuses a matrix of more than "
        f"{EPISODE_BUDGET} episodes in all (test and open-loop) unless given `--yes` or a "
        "larger `--max-episodes`.")
    horizon: int = Field(
        default=200, ge=2, le=MAX_HORIZON, description="Steps per episode (paper Sec. "
        "\"Experimental Setup\": 200); a domain entry may override it.")
    switch_window: tuple[int, int] = Field(
        default=(30, 100), description="[start, end]: the scored switch t_s ~ U[start, end] "
        "(paper: [30, 100]); a domain entry may override it.")
    domains: list[DomainEntry] = Field(min_length=1, description="The domains to play.")
    detectors: list[DetectorEntry] = Field(
        min_length=1, description="The detectors, each run on every evaluated domain.")
    adapter: PluginRef | None = Field(
        default=None, description="What turns a detector's belief and alarms into the ego's "
        "strategy; null: the registered default adapter.")
    backbone: PluginRef | None = Field(
        default=None, description="The frozen feature extractor under every learned "
        "detector; null: the registered default backbone.")
    training: Training = Field(
        default=Training(), description="Shared by every learned detector.")
    calibration: Calibration = Field(
        default=Calibration(), description="How alarm thresholds are chosen.")
    traces: Traces = Field(default=Traces(), description="Which test episodes keep step traces.")
    openloop: OpenLoop = Field(
        default=OpenLoop(), description="Open-loop scoring episodes (threshold-free tables).")
    tolerances: list[Tolerance] = Field(
        default_factory=lambda: [3, 5], min_length=1, description="K: an alarm within +-K "
        "steps of the switch detects it. The first is what `regime run --table` and an output "
        "without `tolerances` use.")
    tables: list[Output] = Field(
        default_factory=list, description="Tables `regime reproduce` builds from this "
        "matrix's cells.")
    figures: list[Output] = Field(
        default_factory=list, description="Figures `regime reproduce` draws from them.")

    @field_validator("seeds")
    @classmethod
    def _distinct_seeds(cls, value: list[int]) -> list[int]:
        return _distinct(value, "seed")
