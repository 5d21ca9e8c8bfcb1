"""paper.yaml and claims.yaml against the paper's .tex: every transcribed table row, quoted
figure and claim quote is checked where the paper is present (../shared/paper)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from regime.plugins.paper.claims import load_claims
from regime.plugins.paper.paper import load_paper

TEX = Path(__file__).resolve().parents[2] / "shared" / "paper" / "ua-tom-belief-dynamics.tex"
PAPER = load_paper()
CLAIMS = load_claims()
WORDS = {"one": 1, "two": 2, "three": 3, "five": 5, "ten": 10}


@pytest.fixture(scope="module")
def tex() -> str:
    if not TEX.exists():
        pytest.skip(f"the paper's .tex is not here ({TEX})")
    return TEX.read_text()


def flat(text: str) -> str:
    return " ".join(text.split())


def clean(cell: str) -> str:
    """A table cell as printed: macros unwrapped, math marks and spacing commands dropped."""
    cell = cell.replace(r"\uatom{}", "UA-ToM").replace(r"$^\dagger$", "")
    cell = re.sub(r"\\(?:textbf|mathbf)\{((?:[^{}]|\{[^{}]*\})*)\}", r"\1", cell)
    cell = cell.replace("$-$", "-").replace(r"\ ", " ").replace(r"\%", "").replace("$", "")
    cell = cell.replace(r"\pm", "±").replace("---", "—").replace("--", "–")
    return " ".join(cell.split())


def tex_rows(tex: str, label: str) -> dict[str, list[str]]:
    """Body rows of the tabular after \\label{label}: first cell -> the other cells."""
    start = tex.index(f"\\label{{{label}}}")
    body = tex[start:tex.index(r"\end{tabular}", start)]
    body = body[body.index(r"\midrule") :]
    rows = {}
    for line in body.split(r"\\"):
        line = re.sub(r"\\(midrule|bottomrule|toprule)", "", line).strip()
        if line:
            cells = [clean(c) for c in line.split("&")]
            rows[cells[0]] = cells[1:]
    return rows


def tex_number(cell: str) -> float | None:
    cell = cell.replace("±", " ").split()[0] if cell not in ("—", "") else cell
    if cell in ("—", ""):
        return None
    scale = 1000 if cell.endswith("K") else 1
    return float(cell.rstrip("K")) * scale


def quoted_numbers(text: str) -> set[float]:
    """Every number a LaTeX snippet prints (9.4 \\times 10^{-5} is one number)."""
    text = re.sub(r"(\d+(?:\.\d+)?)\s*\\times\s*10\^\{(-?\d+)\}", r"\1e\2", text)
    found = {float(x) for x in re.findall(r"\d+(?:\.\d+)?(?:e-?\d+)?", text)}
    return found | {v for w, v in WORDS.items() if re.search(rf"\b{w}\b", text)}


@pytest.mark.parametrize("name", sorted(PAPER.tables))
def test_every_transcribed_table_row_matches_the_tex(tex, name):
    table = PAPER.tables[name]
    printed = tex_rows(tex, table.label)
    assert list(printed) == list(table.rows), f"{table.label}: rows or their order differ"
    for row, values in table.rows.items():
        cells = printed[row]
        assert len(cells) == len(table.columns), f"{table.label} {row}: column count"
        for column, value, cell in zip(table.columns, values, cells, strict=True):
            if isinstance(value, str) and "±" not in value:
                assert value == cell, f"{table.label} {row} {column}"
            elif isinstance(value, str):
                assert value.replace(" ", "") == cell.replace(" ", ""), \
                    f"{table.label} {row} {column}: {value!r} vs {cell!r}"
            else:
                expected = tex_number(cell)
                assert (value is None) == (expected is None), f"{table.label} {row} {column}"
                if value is not None:
                    assert value == pytest.approx(expected), f"{table.label} {row} {column}"


def test_every_table_label_is_one_of_the_papers(tex):
    for table in PAPER.all_tables().values():
        assert f"\\label{{{table.label}}}" in tex


@pytest.mark.parametrize("name", sorted(PAPER.figures))
def test_every_quoted_figure_is_in_the_tex_with_its_value(tex, name):
    figure = PAPER.figures[name]
    assert flat(figure.quote) in flat(tex), f"{name}: quote not found"
    assert figure.value in quoted_numbers(figure.quote), f"{name}: {figure.value} not quoted"


@pytest.mark.parametrize("claim", CLAIMS, ids=[c.id for c in CLAIMS])
def test_every_claim_quotes_the_tex(tex, claim):
    assert flat(claim.quote) in flat(tex), f"{claim.id}: quote not found"

