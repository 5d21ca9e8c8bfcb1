"""The committed results: REPRODUCTION.md is exactly what `regime report` writes from the
committed results.db (never edited by hand, never stale against the code that reads it), and
reading the db for it changes nothing in it."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest
from typer.testing import CliRunner

from regime.cli import app
from regime.core.matrix import expand, load_matrix
from regime.core.registry import load_registry

ROOT = Path(__file__).resolve().parent.parent
COMMITTED = pytest.mark.skipif(not (ROOT / "REPRODUCTION.md").exists(),
                               reason="no committed report yet")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def registry():
    return load_registry()


@COMMITTED
@pytest.mark.parametrize("matrix", sorted((ROOT / "experiments" / "reduced").glob("*.yaml")),
                         ids=lambda p: p.stem)
def test_the_committed_db_holds_every_reduced_cell_as_the_code_defines_it(matrix, registry):
    """Every cell of each reduced matrix the db has run, with the identity today's code gives
    it (code versions included), is stored done: the committed results are not stale against
    the code, and a change that alters an identity without a rerun fails here. The four paper
    matrices' reduced copies, which REPRODUCTION.md reads, must all have been run."""
    db = sqlite3.connect(f"file:{ROOT / 'results.db'}?mode=ro", uri=True)
    spec = load_matrix(matrix, registry, None)
    if not db.execute("select 1 from runs where matrix = ?", (spec.name,)).fetchone():
        assert not spec.name.startswith("paper-") or not spec.name.endswith("-r"), (
            f"{spec.name} has never run into the committed db")
        pytest.skip(f"{spec.name} is not in the committed db")
    status = dict(db.execute("select hash, status from cells"))
    missing = [f"{c.detector_label} s{c.seed} on {c.domain_label}"
               for c in expand(spec, registry) if status.get(c.hash) != "done"]
    assert not missing, f"{matrix.name}: not stored as done: {missing[:5]}"


@pytest.mark.slow
@COMMITTED
def test_reproduction_md_is_the_report_of_the_committed_db(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # the report names the db as given: results.db
    before = _digest(ROOT / "results.db")
    md, html = tmp_path / "REPRODUCTION.md", tmp_path / "REPRODUCTION.html"
    result = CliRunner().invoke(app, ["report", "--scale", "reduced", "--out", str(md),
                                      "--html", str(html)])
    assert result.exit_code == 0, result.output
    assert md.read_text() == (ROOT / "REPRODUCTION.md").read_text(), (
        "REPRODUCTION.md differs from `regime report --scale reduced` on results.db: "
        "regenerate it with that command")
    assert html.read_text() == (ROOT / "REPRODUCTION.html").read_text()
    drawn = tmp_path / "reproduction"  # the figures REPRODUCTION.md links
    for path in (p for p in drawn.rglob("*") if p.is_file()):
        committed = ROOT / "reproduction" / path.relative_to(drawn)
        assert committed.exists() and committed.read_bytes() == path.read_bytes(), (
            f"{committed}: not the figure `regime report --scale reduced` draws: regenerate it")
    assert _digest(ROOT / "results.db") == before
