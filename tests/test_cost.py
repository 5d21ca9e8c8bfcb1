"""The reproduction-cost estimate: measured prices, and the arithmetic that uses them."""

import json

import pytest

from regime.core.benchmarks.cost import Prices, estimate, measured_prices
from regime.core.matrix import load_matrix
from regime.core.registry import load_registry
from regime.core.store import Store

MATRIX = """\
name: cost
seeds: [0, 1]
episodes_per_seed: 3
horizon: 100
switch_window: [40, 60]
training: {train_episodes: 4, val_episodes: 2, epochs: 5}
domains:
  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: no-detect
  - name: gru
"""


def test_prices_come_from_stored_episodes_and_fits_skipping_cache_hits():
    store = Store.memory()
    spec = {"training": {"train_episodes": 10, "epochs": 2}}
    cells = [("a", "gru", {"fit_s": 40.0, "cached": False}),
             ("b", "gru", {"fit_s": 3.0, "cached": True}),  # a slow checkpoint load
             ("c", "no-detect", {}),
             ("d", "btom", {"fit_s": 0.5, "cached": False}),  # a fast real fit
             ("e", "btom", {"fit_s": 0.02}),  # stored before the flag: a cache hit
             ("f", "btom", {"fit_s": 1.5})]  # stored before the flag: a fit
    for cell, detector, fit in cells:
        store.upsert_cell({"hash": cell, "domain": "overcooked", "detector": detector,
                           "spec": json.dumps(spec), "fit_info": json.dumps(fit)})
    for idx, (cell, wall) in enumerate([("a", 2.0), ("a", 4.0), ("c", 1.0)]):
        store.write_episode({"cell_hash": cell, "idx": idx, "horizon": 100, "wall_s": wall}, {})
    prices = measured_prices(store.db)
    assert prices.step_s == {("overcooked", "gru"): pytest.approx(0.03),
                             ("overcooked", "no-detect"): pytest.approx(0.01)}
    assert prices.fit_unit_s == {"gru": pytest.approx(2.0),  # 40 s / (10 episodes x 2 epochs)
                                 "btom": pytest.approx((0.5 + 1.5) / 2 / 20)}


def test_estimate_adds_up_test_data_fit_and_calibration(tmp_path):
    path = tmp_path / "cost.yaml"
    path.write_text(MATRIX)
    registry = load_registry()
    prices = Prices({("overcooked", "gru"): 0.03, ("overcooked", "no-detect"): 0.01},
                    {"gru": 2.0})
    cost = estimate(load_matrix(path, registry), registry, prices, workers=[1, 2, 1000])
    seeds, episodes, horizon = 2, 3, 100
    assert cost["test_s"] == pytest.approx(seeds * episodes * horizon * (0.03 + 0.01))
    # one train (4) and one validation (2) set per seed, played without a detector
    assert cost["data_s"] == pytest.approx(seeds * (4 + 2) * horizon * 0.01)
    one_fit = 2.0 * 4 * 5 + 2 * horizon * 0.03  # training, then streaming validation
    assert cost["fit_s"] == pytest.approx(seeds * one_fit)
    assert cost["longest_fit_s"] == pytest.approx(one_fit)
    assert cost["guessed"] == []
    total = cost["test_s"] + cost["data_s"] + cost["fit_s"]
    # one worker runs everything in turn; two never take longer than the work and never
    # less than half of it; unlimited workers take the longest chain: the training set
    # (4 s), the fit and calibration, then one episode
    assert cost["wall_s"][1] == pytest.approx(total)
    assert total / 2 <= cost["wall_s"][2] < total
    assert cost["wall_s"][1000] == pytest.approx(4 * horizon * 0.01 + one_fit + horizon * 0.03)
    unmeasured = estimate(load_matrix(path, registry), registry, Prices(
        {("overcooked", "no-detect"): 0.01}, {}))
    assert unmeasured["guessed"] == ["gru fit", "gru on overcooked"]


def test_the_schedule_keeps_both_workers_busy_beside_a_slow_fit(tmp_path):
    """The runner starts a cell's episodes as soon as it is fitted: while one slow fit
    runs, the other worker plays the episodes of cells that are ready, so two workers
    take about half the time of one (here: the slow fit is shorter than half the work)."""
    path = tmp_path / "cost.yaml"
    path.write_text(MATRIX.replace("episodes_per_seed: 3", "episodes_per_seed: 40"))
    registry = load_registry()
    prices = Prices({("overcooked", "gru"): 0.03, ("overcooked", "no-detect"): 0.01},
                    {"gru": 2.0})
    cost = estimate(load_matrix(path, registry), registry, prices, workers=[1, 2])
    assert cost["wall_s"][2] == pytest.approx(cost["wall_s"][1] / 2, rel=0.05)
