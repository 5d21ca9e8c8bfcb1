"""Every figure writes a PNG and a PDF from a small hand-made store."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from regime.core.registry import load_registry
from regime.core.store import Store
from regime.core.tables import EmptyResult
from regime.plugins.metrics.plots import belief_change


def _fixture_module():
    path = Path(__file__).with_name("test_tables.py")
    spec = importlib.util.spec_from_file_location("regime_test_tables_fixture", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def db():
    return _fixture_module().make_store().db


@pytest.mark.parametrize("name", ["heatmap", "crt", "adaptation", "dynamics", "teaser",
                                  "operating"])
def test_plot_writes_png_and_pdf(db, tmp_path, name):
    paths = load_registry().get("plot", name)(db, tmp_path, tolerance=3)
    assert {p.suffix for p in paths} == {".png", ".pdf"}
    for p in paths:
        assert p.exists() and p.stat().st_size > 1000
    assert paths[0].read_bytes()[:4] == b"\x89PNG"
    assert paths[1].read_bytes()[:4] == b"%PDF"


@pytest.mark.parametrize("name", ["heatmap", "crt", "adaptation", "dynamics", "teaser",
                                  "operating"])
def test_plot_on_empty_store_raises_empty_result(tmp_path, name):
    with pytest.raises(EmptyResult):
        load_registry().get("plot", name)(Store.memory().db, tmp_path)


def test_belief_change_of_a_step_is_one_after_the_switch():
    before, after = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    vectors = [before] * 10 + [after] * 50
    change = belief_change(vectors, t_s=10)
    assert np.all(change[:10] == 0) and np.allclose(change[10:], 1.0)
    # an overshoot: a transient beyond the settled value reads above 1
    over = [before] * 10 + [2 * after] * 3 + [after] * 47
    assert belief_change(over, t_s=10)[10] > 1.5
