"""Each claim rule on hand-made numbers (holds, does not hold, not comparable), and every
shipped claim applied to the paper's own numbers."""

from __future__ import annotations

import pytest
from pydantic import TypeAdapter

from regime.plugins.paper.claims import (
    FAILS,
    HOLDS,
    NOT_COMPARABLE,
    Check,
    Claim,
    judge,
    load_claims,
)
from regime.plugins.paper.paper import Missing, Value, load_paper
from regime.plugins.paper.report import PaperView

PAPER = load_paper()
CHECK = TypeAdapter(Check)


class Numbers:
    """A view from a dict {(row, column): number, text or None (undefined)}."""

    def __init__(self, cells: dict[tuple[str, str], float | str | None]) -> None:
        self.cells = cells

    def get(self, row, column):
        if (row, column) not in self.cells:
            return Missing("absent")
        v = self.cells[(row, column)]
        if v is None:
            return Missing("undefined")
        if isinstance(v, tuple):  # (mean, low, high): one of our values with its CI
            return Value(v[0], f"{v[0]:g} [{v[1]:g}, {v[2]:g}]", (v[1], v[2]))
        return Value(v, f"{v:g}") if isinstance(v, int | float) else Value(None, v)

    def rows(self):
        return list(dict.fromkeys(r for r, _ in self.cells))


def verdict(check: dict, ours: dict, paper: dict | None = None) -> str:
    c = Claim(id="t", claim="t", section="s", quote="q", table="perseed",
              checks=[CHECK.validate_python(check)])
    return judge(c, Numbers(ours), Numbers(paper or {}), PAPER, seeds=5).status


def test_reduction():
    check = {"rule": "reduction", "before": {"row": "off", "column": "c"},
             "after": {"row": "on", "column": "c"}, "expected": {"figure": "reduction"},
             "tolerance": 10}
    assert verdict(check, {("off", "c"): 2.0, ("on", "c"): 1.0}) == HOLDS  # 50% vs 52 +- 10
    assert verdict(check, {("off", "c"): 2.0, ("on", "c"): 1.9}) == FAILS  # 5%
    assert verdict(check, {("off", "c"): 2.0, ("on", "c"): 2.8}) == FAILS  # an increase
    assert verdict(check, {("off", "c"): 0.0, ("on", "c"): 0.0}) == NOT_COMPARABLE
    assert verdict(check, {("off", "c"): 2.0}) == NOT_COMPARABLE


def test_bounds_with_a_figure_and_tolerance():
    check = {"rule": "bounds", "rows": ["a", "b"], "columns": ["m"],
             "min": {"figure": "pm5_all"}, "tolerance": 2}
    assert verdict(check, {("a", "m"): 100.0, ("b", "m"): 98.0}) == HOLDS
    assert verdict(check, {("a", "m"): 100.0, ("b", "m"): 97.9}) == FAILS
    assert verdict(check, {("a", "m"): 100.0, ("b", "m"): None}) == NOT_COMPARABLE
    assert verdict(check, {("a", "m"): 100.0, ("b", "m"): "n/a"}) == NOT_COMPARABLE


def test_bounds_all_rows_come_from_the_papers_table():
    check = {"rule": "bounds", "rows": "all", "columns": ["m"], "max": 5}
    paper = {("a", "m"): 1.0, ("b", "m"): 1.0}
    assert verdict(check, {("a", "m"): 4.0, ("b", "m"): 5.0, ("c", "m"): 9.0}, paper) == HOLDS
    assert verdict(check, {("a", "m"): 4.0}, paper) == NOT_COMPARABLE  # b missing here


def test_tiers_need_bands_and_order():
    check = {"rule": "tiers", "column": "m", "tolerance": 5,
             "tiers": [{"rows": ["a", "b"], "min": {"figure": "fast_tier"}},
                       {"rows": ["c"], "min": 58, "max": 62},
                       {"rows": ["d"], "max": {"figure": "slow_tier"}}]}
    good = {("a", "m"): 86.0, ("b", "m"): 80.0, ("c", "m"): 60.0, ("d", "m"): 30.0}
    assert verdict(check, good) == HOLDS
    assert verdict(check, {**good, ("b", "m"): 70.0}) == FAILS  # below its band
    assert verdict(check, {**good, ("d", "m"): 39.5}) == FAILS  # above its band (34 + 5)
    order = {"rule": "tiers", "column": "m", "tolerance": 0,
             "tiers": [{"rows": ["a", "b"]}, {"rows": ["c"]}]}
    assert verdict(order, good) == HOLDS
    assert verdict(order, {**good, ("c", "m"): 80.0}) == FAILS  # b 80 is not above c 80
    assert verdict(check, {k: v for k, v in good.items() if k[0] != "d"}) == NOT_COMPARABLE


def test_extreme_highest_and_lowest():
    high = {"rule": "extreme", "direction": "highest", "row": "u", "among": ["x", "y"],
            "columns": ["m", "r"]}
    cells = {("u", "m"): 85.7, ("x", "m"): 85.0, ("y", "m"): 30.0,
             ("u", "r"): 0.93, ("x", "r"): 0.90, ("y", "r"): 0.5}
    assert verdict(high, cells) == HOLDS
    assert verdict(high, {**cells, ("x", "r"): 0.95}) == FAILS  # highest in m, not in r
    assert verdict({**high, "tolerance": 0.05}, {**cells, ("x", "r"): 0.95}) == HOLDS
    assert verdict(high, {**cells, ("y", "r"): None}) == NOT_COMPARABLE
    low = {**high, "direction": "lowest", "columns": ["m"]}
    assert verdict(low, cells) == FAILS
    assert verdict(low, {**cells, ("u", "m"): 20.0}) == HOLDS


def test_difference_inclusive_and_strict():
    above = {"rule": "difference", "a": {"row": "c", "column": "m"},
             "b": {"row": "u", "column": "m"}, "min": 0, "max": 5}
    assert verdict(above, {("c", "m"): 86.1, ("u", "m"): 85.7}) == HOLDS
    assert verdict(above, {("c", "m"): 85.0, ("u", "m"): 85.7}) == FAILS  # below
    assert verdict(above, {("c", "m"): 95.0, ("u", "m"): 85.7}) == FAILS  # not "slightly"
    assert verdict(above, {("c", "m"): 85.7, ("u", "m"): 85.7}) == HOLDS
    below = {"rule": "difference", "a": {"row": "u", "column": "crt"},
             "b": {"row": "o", "column": "crt"}, "max": 0, "strict": True}
    assert verdict(below, {("u", "crt"): 4.8, ("o", "crt"): 5.3}) == HOLDS
    assert verdict(below, {("u", "crt"): 5.3, ("o", "crt"): 5.3}) == FAILS  # equal: not lower
    assert verdict(below, {("u", "crt"): 4.8}) == NOT_COMPARABLE


def test_orderings_say_whether_the_cis_overlap():
    """A rule that orders two of our values says whether their 95% CIs overlap (the verdict
    is the rule's either way); values without a CI (the paper's) say nothing."""
    def text(check, cells):
        c = Claim(id="t", claim="t", section="s", quote="q", table="perseed",
                  checks=[CHECK.validate_python(check)])
        return judge(c, Numbers(cells), Numbers({}), PAPER, seeds=5).text

    above = {"rule": "difference", "a": {"row": "c", "column": "m"},
             "b": {"row": "u", "column": "m"}, "min": 0}
    close = {("c", "m"): (50.4, 44.6, 56.7), ("u", "m"): (48.8, 42.5, 55.0)}
    assert text(above, close).endswith("= +1.6 (95% CIs overlap)")
    far = {("c", "m"): (80.0, 75.0, 85.0), ("u", "m"): (48.8, 42.5, 55.0)}
    assert text(above, far).endswith("(95% CIs apart)")
    assert "CIs" not in text(above, {("c", "m"): 50.4, ("u", "m"): 48.8})
    high = {"rule": "extreme", "direction": "highest", "row": "u", "among": ["x"],
            "columns": ["m"]}
    assert text(high, {("u", "m"): (48.8, 42.5, 55.0), ("x", "m"): (53.8, 47.5, 60.0)}) \
        .endswith("m: u 48.8 [42.5, 55] vs x 53.8 [47.5, 60] (95% CIs overlap)")


def test_largest_change_in_each_direction():
    drop = {"rule": "largest_change", "reference": "full", "rows": ["-e", "-a"],
            "column": "f1", "direction": "decrease", "expected": "-e"}
    assert verdict(drop, {("full", "f1"): 0.558, ("-e", "f1"): 0.121,
                          ("-a", "f1"): 0.412}) == HOLDS
    assert verdict(drop, {("full", "f1"): 0.558, ("-e", "f1"): 0.5,
                          ("-a", "f1"): 0.412}) == FAILS
    assert verdict(drop, {("full", "f1"): 0.0, ("-e", "f1"): 0.0,
                          ("-a", "f1"): 0.0}) == NOT_COMPARABLE
    # every removal raises F1: the smallest rise is no "largest decrease"
    assert verdict(drop, {("full", "f1"): 0.506, ("-e", "f1"): 0.516,
                          ("-a", "f1"): 0.55}) == FAILS
    rise = {**drop, "column": "lat", "direction": "increase", "expected": "-a"}
    assert verdict(rise, {("full", "lat"): 13.3, ("-e", "lat"): 14.9,
                          ("-a", "lat"): 26.4}) == HOLDS
    assert verdict(rise, {("full", "lat"): 13.3, ("-e", "lat"): 30.0,
                          ("-a", "lat"): 26.4}) == FAILS
    assert verdict(rise, {("full", "lat"): 13.3, ("-e", "lat"): 12.0,
                          ("-a", "lat"): 13.0}) == FAILS  # nothing rises


def test_near_compares_with_the_papers_cell():
    near = {"rule": "near", "cells": [{"row": "u", "column": "med"}], "tolerance": 1}
    paper = {("u", "med"): 2.0}
    assert verdict(near, {("u", "med"): 3.0}, paper) == HOLDS
    assert verdict(near, {("u", "med"): 3.5}, paper) == FAILS
    assert verdict(near, {("u", "med"): 3.0}, {}) == NOT_COMPARABLE  # the paper has none


def test_within_factor():
    check = {"rule": "within_factor", "cell": {"row": "u", "column": "x"}, "factor": 2}
    paper = {("u", "x"): 17.0}
    assert verdict(check, {("u", "x"): 9.0}, paper) == HOLDS
    assert verdict(check, {("u", "x"): 34.0}, paper) == HOLDS
    assert verdict(check, {("u", "x"): 8.0}, paper) == FAILS
    assert verdict(check, {("u", "x"): 57.4}, paper) == FAILS
    assert verdict(check, {("u", "x"): -1.0}, paper) == FAILS
    assert verdict(check, {}, paper) == NOT_COMPARABLE


def test_min_seeds_and_a_declared_incomparable_setting():
    check = {"rule": "bounds", "rows": ["a"], "columns": ["m"], "min": 0}
    c = Claim(id="t", claim="t", section="s", quote="q", table="perseed", min_seeds=2,
              checks=[CHECK.validate_python(check)])
    ours = Numbers({("a", "m"): 1.0})
    assert judge(c, ours, ours, PAPER, seeds=1).status == NOT_COMPARABLE
    assert judge(c, ours, ours, PAPER, seeds=2).status == HOLDS
    assert judge(c, ours, ours, PAPER, seeds=1, paper_own=True).status == HOLDS
    other = c.model_copy(update={"incomparable": "another machine"})
    got = judge(other, ours, ours, PAPER, seeds=2)
    assert got.status == NOT_COMPARABLE and got.reasons[0] == "another machine"
    assert "a m" not in got.reasons[0] and len(got.reasons) == 2  # the numbers still shown


def test_a_check_with_a_typo_is_rejected():
    with pytest.raises(ValueError):
        CHECK.validate_python({"rule": "bounds", "rows": ["a"], "columns": ["m"]})  # no bound
    with pytest.raises(ValueError):
        CHECK.validate_python({"rule": "near", "cells": [], "tolerance": 1, "tolerence": 2})
    with pytest.raises(ValueError):
        CHECK.validate_python({"rule": "highest"})


# The paper against itself: where its own table contradicts its text, the rule says so.
CONTRADICTED = {
    "fast-tier-every-seed": "Transformer S4 79.2",  # "maintain >82% across all seeds"
    "ua-tom-highest-reliability": "Transformer 0.95",  # R = 0.93 is not the highest
    "overcooked-ua-tom-lowest-cv": "Transformer 0.006",  # Asym.-1 CV .007 vs .006
}
NO_NUMBERS = {"all-methods-100-at-5", "delta-near-constant", "update-spike-at-switch"}


@pytest.mark.parametrize("claim", load_claims(), ids=lambda c: c.id)
def test_every_claim_on_the_papers_own_numbers(claim):
    view = PaperView(PAPER, claim.table, claim.tolerance)
    got = judge(claim, view, view, PAPER, paper_own=True)
    if claim.id in CONTRADICTED:
        assert got.status == FAILS and CONTRADICTED[claim.id] in got.text, got.text
    elif claim.id in NO_NUMBERS:
        assert got.status == NOT_COMPARABLE, got.text
    else:
        assert got.status == HOLDS, got.text
