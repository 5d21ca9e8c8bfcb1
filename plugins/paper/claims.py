"""Claim verdicts: each of the paper's claims (claims.yaml) judged by its rules on a view.

A view is one side of a comparison: our numbers for a paper table, or the paper's own (the
report applies every rule to both, so a claim the paper's own table contradicts shows). A
check reads cells {row, column} by the paper's row names and returns holds / does not hold;
a cell that cannot be read (a matrix not run, a method missing, an undefined value) makes the
claim "not comparable", naming why. What each rule means is documented in docs/report.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal, Protocol

from pydantic import Field, model_validator

from .paper import CLAIMS_FILE, Missing, Paper, Strict, Value, read

HOLDS = "holds"
FAILS = "does not hold"
NOT_COMPARABLE = "not comparable"


class View(Protocol):
    def get(self, row: str, column: str) -> Value | Missing: ...

    def rows(self) -> list[str]: ...


class Incomparable(Exception):
    """A cell a check needs cannot be compared; the message says why."""


@dataclass(frozen=True)
class Outcome:
    status: str
    text: str


@dataclass
class Context:
    """What a check reads: the judged view, the paper's view (for expected values) and the
    paper's quoted figures (for bounds)."""

    view: View
    paper: View
    figures: Paper

    def value(self, row: str, column: str, view: View | None = None) -> Value:
        got = (view or self.view).get(row, column)
        if isinstance(got, Missing):
            raise Incomparable(f"{row} {column}: {got.reason}")
        if got.number is None:
            raise Incomparable(f"{row} {column}: {got.text!r} is not a number")
        return got

    def expected(self, row: str, column: str) -> Value:
        try:
            return self.value(row, column, self.paper)
        except Incomparable as exc:
            raise Incomparable(f"the paper: {exc}") from None

    def bound(self, bound: Bound | None) -> float | None:
        if bound is None or isinstance(bound, int | float):
            return bound
        return self.figures.figure_value(bound.figure)

    def rows(self, rows: list[str] | Literal["all"]) -> list[str]:
        return self.paper.rows() if rows == "all" else rows


class CellRef(Strict):
    row: str
    column: str


class FigureRef(Strict):
    figure: str


Bound = float | FigureRef


def _fmt(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 10 else f"{x:.1f}"


def _apart(a: Value, b: Value) -> str:
    """Whether two of our values' 95% CIs overlap, for a rule that orders them: a verdict
    decided inside the CIs holds by the rule but not beyond sampling noise."""
    if a.ci is None or b.ci is None:
        return ""
    overlap = a.ci[0] <= b.ci[1] and b.ci[0] <= a.ci[1]
    return " (95% CIs overlap)" if overlap else " (95% CIs apart)"


def _verdict(ok: bool, text: str) -> Outcome:
    return Outcome(HOLDS if ok else FAILS, text)


# ----------------------------------------------------------------------------- rules


class Reduction(Strict):
    """100 (1 - after / before) within `tolerance` of `expected` (percent)."""

    rule: Literal["reduction"]
    before: CellRef
    after: CellRef
    expected: Bound
    tolerance: float = Field(ge=0)

    def describe(self, ctx: Context) -> str:
        return (f"reduction 100·(1 − {self.after.row} / {self.before.row}) of "
                f"{self.before.column} within {ctx.bound(self.expected):g} ± "
                f"{self.tolerance:g} %")

    def evaluate(self, ctx: Context) -> Outcome:
        before = ctx.value(self.before.row, self.before.column)
        after = ctx.value(self.after.row, self.after.column)
        if before.number <= 0:
            raise Incomparable(f"{self.before.row}: {before.text}, nothing to reduce")
        reduction = 100 * (1 - after.number / before.number)
        target = ctx.bound(self.expected)
        return _verdict(
            abs(reduction - target) <= self.tolerance,
            f"reduction {reduction:.0f}% ({before.text} → {after.text}); "
            f"expected {target:g}% ± {self.tolerance:g}",
        )


class Bounds(Strict):
    """Every listed cell within [min - tolerance, max + tolerance]."""

    rule: Literal["bounds"]
    rows: Literal["all"] | list[str]
    columns: list[str] = Field(min_length=1)
    min: Bound | None = None
    max: Bound | None = None
    tolerance: float = Field(default=0, ge=0)

    @model_validator(mode="after")
    def _one_bound(self) -> Bounds:
        if self.min is None and self.max is None:
            raise ValueError("give min, max or both")
        return self

    def describe(self, ctx: Context) -> str:
        lo, hi = ctx.bound(self.min), ctx.bound(self.max)
        rows = "every row" if self.rows == "all" else ", ".join(self.rows)
        band = " and ".join(p for p in (f"≥ {lo:g}" if lo is not None else "",
                                        f"≤ {hi:g}" if hi is not None else "") if p)
        slack = f" (± {self.tolerance:g})" if self.tolerance else ""
        return f"{', '.join(self.columns)} of {rows} {band}{slack}"

    def evaluate(self, ctx: Context) -> Outcome:
        lo, hi = ctx.bound(self.min), ctx.bound(self.max)
        cells = [(r, c, ctx.value(r, c)) for r in ctx.rows(self.rows) for c in self.columns]
        outside = [(r, c, v) for r, c, v in cells
                   if (lo is not None and v.number < lo - self.tolerance)
                   or (hi is not None and v.number > hi + self.tolerance)]
        if outside:
            shown = ", ".join(f"{r} {c} {v.text}" for r, c, v in outside)
            return Outcome(FAILS, f"outside: {shown}")
        values = [v.number for _, _, v in cells]
        return Outcome(HOLDS, f"all {len(cells)} within ({_fmt(min(values))} to "
                              f"{_fmt(max(values))})")


class Tier(Strict):
    rows: list[str] = Field(min_length=1)
    min: Bound | None = None
    max: Bound | None = None


class Tiers(Strict):
    """Each tier's rows within its band (± tolerance), and every row of a tier above every
    row of the next."""

    rule: Literal["tiers"]
    column: str
    tiers: list[Tier] = Field(min_length=2)
    tolerance: float = Field(ge=0)

    def describe(self, ctx: Context) -> str:
        parts = []
        for tier in self.tiers:
            lo, hi = ctx.bound(tier.min), ctx.bound(tier.max)
            band = f"{lo:g}–{hi:g}" if lo is not None and hi is not None else (
                f"> {lo:g}" if lo is not None else f"< {hi:g}")
            parts.append(f"{'/'.join(tier.rows)} {band}")
        return (f"{self.column}: {'; '.join(parts)} (bands ± {self.tolerance:g}), "
                "each tier entirely above the next")

    def evaluate(self, ctx: Context) -> Outcome:
        values = [{r: ctx.value(r, self.column) for r in tier.rows} for tier in self.tiers]
        problems = []
        for tier, got in zip(self.tiers, values, strict=True):
            lo, hi = ctx.bound(tier.min), ctx.bound(tier.max)
            for row, v in got.items():
                if (lo is not None and v.number < lo - self.tolerance) or (
                        hi is not None and v.number > hi + self.tolerance):
                    problems.append(f"{row} {v.text} outside its band")
        for upper, lower in zip(values, values[1:], strict=False):
            low_row = min(upper, key=lambda r: upper[r].number)
            high_row = max(lower, key=lambda r: lower[r].number)
            if upper[low_row].number <= lower[high_row].number:
                problems.append(f"{low_row} {upper[low_row].text} not above "
                                f"{high_row} {lower[high_row].text}")
        shown = " | ".join(", ".join(f"{r} {v.text}" for r, v in got.items()) for got in values)
        return _verdict(not problems, "; ".join(problems) + (": " if problems else "") + shown)


class Extreme(Strict):
    """`row` is the highest (lowest) of itself and `among` in each column, ties within
    `tolerance` counting as holding."""

    rule: Literal["extreme"]
    direction: Literal["highest", "lowest"]
    row: str
    among: list[str] = Field(min_length=1)
    columns: list[str] = Field(min_length=1)
    tolerance: float = Field(default=0, ge=0)

    def describe(self, ctx: Context) -> str:
        slack = f" (ties within {self.tolerance:g})" if self.tolerance else ""
        return (f"{self.row} {self.direction} {', '.join(self.columns)} among itself and "
                f"{', '.join(self.among)}{slack}")

    def evaluate(self, ctx: Context) -> Outcome:
        sign = 1 if self.direction == "highest" else -1
        problems, shown = [], []
        for column in self.columns:
            mine = ctx.value(self.row, column)
            others = {r: ctx.value(r, column) for r in self.among}
            best = max(others, key=lambda r: sign * others[r].number)
            shown.append(f"{column}: {self.row} {mine.text} vs {best} {others[best].text}"
                         + _apart(mine, others[best]))
            if sign * (others[best].number - mine.number) > self.tolerance:
                problems.append(column)
        lead = f"not the {self.direction} in {', '.join(problems)}; " if problems else ""
        return _verdict(not problems, lead + "; ".join(shown))


class Difference(Strict):
    """a - b within [min, max] (exclusive with `strict`)."""

    rule: Literal["difference"]
    a: CellRef
    b: CellRef
    min: Bound | None = None
    max: Bound | None = None
    strict: bool = False

    def describe(self, ctx: Context) -> str:
        lo, hi = ctx.bound(self.min), ctx.bound(self.max)
        lt, gt = ("<", ">") if self.strict else ("≤", "≥")
        parts = [f"{gt} {lo:g}" if lo is not None else "", f"{lt} {hi:g}" if hi is not None
                 else ""]
        return (f"{self.a.row} − {self.b.row} ({self.a.column}) "
                f"{' and '.join(p for p in parts if p)}")

    def evaluate(self, ctx: Context) -> Outcome:
        a = ctx.value(self.a.row, self.a.column)
        b = ctx.value(self.b.row, self.b.column)
        d = a.number - b.number
        lo, hi = ctx.bound(self.min), ctx.bound(self.max)
        if self.strict:
            ok = (lo is None or d > lo) and (hi is None or d < hi)
        else:
            ok = (lo is None or d >= lo) and (hi is None or d <= hi)
        return _verdict(ok, f"{self.a.row} {a.text} − {self.b.row} {b.text} = {d:+.3g}"
                        + _apart(a, b))


class LargestChange(Strict):
    """Of `rows`, `expected` changes `column` the most against `reference` in `direction`
    (relative change)."""

    rule: Literal["largest_change"]
    reference: str
    rows: list[str] = Field(min_length=2)
    column: str
    direction: Literal["decrease", "increase"]
    expected: str

    def describe(self, ctx: Context) -> str:
        return (f"of {', '.join(self.rows)}: {self.expected} has the largest "
                f"{self.direction} of {self.column} against {self.reference}")

    def evaluate(self, ctx: Context) -> Outcome:
        ref = ctx.value(self.reference, self.column)
        if ref.number == 0:
            raise Incomparable(f"{self.reference} {self.column} is 0: no relative change")
        sign = -1 if self.direction == "decrease" else 1
        change = {r: (ctx.value(r, self.column).number - ref.number) / abs(ref.number)
                  for r in self.rows}
        largest = max(change, key=lambda r: sign * change[r])
        shown = ", ".join(f"{r} {100 * c:+.0f}%" for r, c in change.items())
        if sign * change[largest] <= 0:  # the least rise is no decrease (nor the reverse)
            moves = "lowers" if sign < 0 else "raises"
            return _verdict(False, f"no {self.direction}: none of them {moves} {self.column} "
                            f"({self.reference} {ref.text}; {shown})")
        return _verdict(largest == self.expected,
                        f"largest: {largest} ({self.reference} {ref.text}; {shown})")


class Near(Strict):
    """Each cell within `tolerance` of the paper's value of the same cell."""

    rule: Literal["near"]
    cells: list[CellRef] = Field(min_length=1)
    tolerance: float = Field(ge=0)

    def describe(self, ctx: Context) -> str:
        return (f"{', '.join(f'{c.row} {c.column}' for c in self.cells)} within "
                f"± {self.tolerance:g} of the paper's")

    def evaluate(self, ctx: Context) -> Outcome:
        far, shown = [], []
        for cell in self.cells:
            v, e = ctx.value(cell.row, cell.column), ctx.expected(cell.row, cell.column)
            shown.append(f"{cell.row} {cell.column} {v.text} (paper {e.text})")
            if abs(v.number - e.number) > self.tolerance:
                far.append(cell.column)
        return _verdict(not far, "; ".join(shown))


class WithinFactor(Strict):
    """The cell within a factor `factor` of the paper's value of the same cell."""

    rule: Literal["within_factor"]
    cell: CellRef
    factor: float = Field(gt=1)

    def describe(self, ctx: Context) -> str:
        return (f"{self.cell.row} {self.cell.column} within a factor {self.factor:g} of "
                "the paper's")

    def evaluate(self, ctx: Context) -> Outcome:
        v = ctx.value(self.cell.row, self.cell.column)
        e = ctx.expected(self.cell.row, self.cell.column)
        if v.number <= 0 or e.number <= 0:
            return Outcome(FAILS, f"{v.text} vs the paper's {e.text}: not both positive")
        ratio = v.number / e.number
        return _verdict(1 / self.factor <= ratio <= self.factor,
                        f"{self.cell.row} {self.cell.column} {v.text} vs the paper's {e.text} "
                        f"(×{ratio:.2g})")


Check = Annotated[Reduction | Bounds | Tiers | Extreme | Difference | LargestChange | Near
                  | WithinFactor, Field(discriminator="rule")]


class Claim(Strict):
    id: str
    claim: str
    section: str
    quote: str
    table: str
    tolerance: int | None = Field(default=None, ge=0)
    variant: dict[str, str] = Field(default_factory=dict)
    min_seeds: int = Field(default=1, ge=1)
    incomparable: str | None = None
    checks: list[Check] = Field(min_length=1)


class ClaimsFile(Strict):
    claims: list[Claim] = Field(min_length=1)


@dataclass
class Verdict:
    status: str
    reasons: list[str]

    @property
    def text(self) -> str:
        return "; ".join(self.reasons)


def judge(claim: Claim, view: View, paper: View, figures: Paper, seeds: int | None = None,
          paper_own: bool = False) -> Verdict:
    """All checks of a claim on one view: any incomparable cell makes it not comparable, any
    failed check makes it not hold. `seeds`: how many seeds our numbers rest on; `paper_own`:
    the view is the paper's own numbers (no seed minimum, no setting to differ from)."""
    if not paper_own and seeds is not None and seeds < claim.min_seeds:
        return Verdict(NOT_COMPARABLE, [f"needs at least {claim.min_seeds} seeds; "
                                        f"{seeds} stored"])
    ctx = Context(view, paper, figures)
    outcomes = []
    for check in claim.checks:
        try:
            outcomes.append(check.evaluate(ctx))
        except Incomparable as exc:
            outcomes.append(Outcome(NOT_COMPARABLE, str(exc)))
    statuses = {o.status for o in outcomes}
    status = (NOT_COMPARABLE if NOT_COMPARABLE in statuses else
              FAILS if FAILS in statuses else HOLDS)
    reasons = [o.text for o in outcomes]
    if claim.incomparable and not paper_own:
        status = NOT_COMPARABLE
        reasons.insert(0, claim.incomparable)
    return Verdict(status, reasons)


def describe(claim: Claim, figures: Paper) -> list[str]:
    """What each check of a claim compares, in words."""
    ctx = Context(_NoView(), _NoView(), figures)
    return [check.describe(ctx) for check in claim.checks]


class _NoView:
    def get(self, row: str, column: str) -> Missing:
        return Missing("no view")

    def rows(self) -> list[str]:
        return []


def load_claims(path: Path = CLAIMS_FILE) -> list[Claim]:
    return read(path, ClaimsFile).claims
