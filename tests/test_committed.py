"""The committed results: REPRODUCTION.md is exactly what `regime report` writes from the
committed results.db (never edited by hand, never stale against the code that reads it), and
reading the db for it changes nothing in it."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from regime.cli import app

ROOT = Path(__file__).resolve().parent.parent


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.slow
@pytest.mark.skipif(not (ROOT / "REPRODUCTION.md").exists(), reason="no committed report yet")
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
    assert _digest(ROOT / "results.db") == before
