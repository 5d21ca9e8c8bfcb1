"""The paper's numbers (paper.yaml) and its claims (claims.yaml), loaded and validated.

Both files ship beside this module; a broken edit is reported one line per problem, naming
the file and the field (DataError), never as a traceback.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from regime import format_loc

HERE = Path(__file__).resolve().parent
PAPER_FILE = HERE / "paper.yaml"
CLAIMS_FILE = HERE / "claims.yaml"

_MEAN_SD = re.compile(r"^\s*([-+]?\d*\.?\d+)\s*±\s*(\d*\.?\d+)\s*$")
_LEADING_NUMBER = re.compile(r"^\s*([-+]?\d*\.?\d+(?:[eE][-+]?\d+)?)")


class DataError(Exception):
    """paper.yaml or claims.yaml does not parse or validate; `problems` is one line each."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# ----------------------------------------------------------------------------- values


@dataclass(frozen=True)
class Value:
    """One number as a rule uses it (None: not a number) and as the report prints it."""

    number: float | None
    text: str
    ci: tuple[float, float] | None = None  # ours: the 95% bootstrap CI, where the table has one


@dataclass(frozen=True)
class Missing:
    """No value to compare, and why."""

    reason: str


def parse_number(text: str) -> float | None:
    """The leading number of a printed value ('52%' -> 52, '+1.6' -> 1.6); None for '—'."""
    match = _LEADING_NUMBER.match(text.replace("−", "-"))
    return float(match.group(1)) if match else None


def paper_value(raw: Any) -> Value | Missing:
    """A transcribed value: a number, 'm ± s' (the mean is compared) or a printed string."""
    if raw is None:
        return Missing("the paper prints —")
    if isinstance(raw, int | float) and not isinstance(raw, bool):
        return Value(float(raw), f"{raw:g}")
    text = str(raw)
    match = _MEAN_SD.match(text)
    return Value(float(match.group(1)) if match else None, text)


_LATEX = [(r"\uatom{}", "UA-ToM"), (r"\pm", "±"), (r"\times", "×"), (r"\%", "%"),
          (r"\,", " "), ("~", " "), ("$", ""), ("{", ""), ("}", ""), ("--", "–")]


def plain(quote: str) -> str:
    """A LaTeX quote as plain text for the report (macros the paper's quotes use)."""
    text = re.sub(r"\\ref\{([^}]*)\}", r"\1", quote)
    for macro, shown in _LATEX:
        text = text.replace(macro, shown)
    return " ".join(text.split())


def finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


# ----------------------------------------------------------------------------- paper.yaml


class OursSpec(Strict):
    """Which of our tables a paper table is set beside, and how rows and columns map."""

    table: str
    matrix: str | None
    key: str = "Method"
    rows: dict[str, str | None] = Field(default_factory=dict)
    columns: dict[str, str] = Field(default_factory=dict)
    variants: list[dict[str, str]] = Field(default_factory=lambda: [{}], min_length=1)


class PaperTable(Strict):
    label: str
    section: str
    title: str
    tolerance: int | None = None  # the detection tolerance the paper's numbers are at
    columns: list[str] = Field(min_length=1)
    rows: dict[str, list[float | str | None]] = Field(default_factory=dict)
    ours: OursSpec

    @model_validator(mode="after")
    def _row_widths(self) -> PaperTable:
        for name, values in self.rows.items():
            if len(values) != len(self.columns):
                raise ValueError(f"row {name!r} has {len(values)} values for "
                                 f"{len(self.columns)} columns")
        return self


class FigureCell(Strict):
    table: str
    row: str
    column: str


class Figure(Strict):
    value: float
    section: str
    quote: str
    cell: FigureCell | None = None


class Protocol(Strict):
    methods: int | None = None
    seeds: int | None = None
    episodes_per_seed: int | None = None
    horizon: int | None = None
    train_episodes: int | None = None
    epochs: int | None = None


OUR_SECTIONS = ("transitions", "operating")  # report sections of ours a figure can sit beside


class PaperFigure(Strict):
    label: str
    title: str


class Plot(Strict):
    """Where the report draws one of our figures, and the paper's own figure of the same
    content per paper matrix."""

    beside: str
    paper: dict[str, PaperFigure] = Field(default_factory=dict)


class Paper(Strict):
    source: str
    methods: dict[str, str]
    protocols: dict[str, Protocol]
    tables: dict[str, PaperTable]
    figures: dict[str, Figure]
    figure_tables: dict[str, PaperTable] = Field(default_factory=dict)
    plots: dict[str, Plot] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _references(self) -> Paper:
        both = set(self.tables) & set(self.figure_tables)
        if both:
            raise ValueError(f"ids used by both tables and figure_tables: {sorted(both)}")
        for name, fig in self.figures.items():
            if fig.cell is not None and fig.cell.table not in self.all_tables():
                raise ValueError(f"figure {name!r}: unknown table {fig.cell.table!r}")
        for name, plot in self.plots.items():
            if plot.beside not in (*self.all_tables(), *OUR_SECTIONS):
                raise ValueError(f"plot {name!r}: unknown section {plot.beside!r}")
            unknown = sorted(set(plot.paper) - set(self.protocols))
            if unknown:
                raise ValueError(f"plot {name!r}: unknown matrices {unknown}")
        return self

    def all_tables(self) -> dict[str, PaperTable]:
        return {**self.tables, **self.figure_tables}

    def figure_value(self, name: str) -> float:
        return self.figures[name].value

    def placed(self, table: str) -> dict[tuple[str, str], float]:
        """Figures quoted in the text that sit in a cell of `table`."""
        return {(f.cell.row, f.cell.column): f.value for f in self.figures.values()
                if f.cell is not None and f.cell.table == table}


def read(path: Path, model: type[BaseModel]) -> Any:
    """Parse and validate one data file; every problem becomes one DataError line."""
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise DataError([f"{path}: cannot read: {exc.strerror}"]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        raise DataError([f"{where}: not valid YAML: {getattr(exc, 'problem', exc)}"]) from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise DataError([f"{path}: {format_loc(tuple(e['loc']))}: {e['msg']}"
                         for e in exc.errors()]) from None


def load_paper(path: Path = PAPER_FILE) -> Paper:
    return read(path, Paper)
