"""core/benchmarks/speed.py returns the figures the CLI prints (no timing is asserted)."""

from __future__ import annotations

import pytest

from regime import DomainInfo
from regime.core.benchmarks import speed as bench
from regime.core.matrix import Matrix
from regime.core.registry import load_registry

REGISTRY = load_registry()
INFO = DomainInfo("shape", 48, "continuous", 4, ("a", "b", "c", "d"), ("s",), {}, 0.05)


def test_latency_rows_per_detector_and_mode():
    rows = bench.latency(REGISTRY, ["ua-tom", "no-detect"], INFO, steps=10, warmup=2)
    modes = {(r["detector"], r["mode"]) for r in rows}
    assert {("ua-tom", "stream"), ("ua-tom", "window"), ("no-detect", "stream"),
            ("framework-floor", "stream"), ("reference-eager", "stream")} == modes
    for row in rows:
        assert {"detector", "params", "mean_ms", "p99_ms", "median_ms", "network_ms",
                "overhead_ms", "ratio_to_reference", "mode", "budget_pct", "timed"} <= set(row)
        assert row["mean_ms"] >= 0 and row["p99_ms"] >= 0 and row["steps"] == 10
        assert row["overhead_ms"] == pytest.approx(row["median_ms"] - row["network_ms"],
                                                   abs=1e-3)
    by = {(r["detector"], r["mode"]): r for r in rows}
    stream = by[("ua-tom", "stream")]
    assert stream["params"] > 900_000 and "window_speedup" in stream
    assert stream["network_ms"] > 0 and by[("no-detect", "stream")]["network_ms"] == 0
    assert by[("reference-eager", "stream")]["ratio_to_reference"] == 1
    assert (stream["timed"], by[("ua-tom", "window")]["timed"]) == (
        "one step", "each step re-runs the last 50 steps")


def test_train_throughput_compares_scan_and_loop():
    rows = bench.train_throughput(REGISTRY, "ua-tom", shapes=((4, 12),), iters=1)
    assert len(rows) == 1
    row = rows[0]
    assert row["scan_windows_per_s"] > 0 and row["loop_windows_per_s"] > 0
    assert row["speedup"] == round(row["scan_windows_per_s"] / row["loop_windows_per_s"], 2)


def test_matrix_latency_times_each_entry_as_the_matrix_configures_it():
    """reproduce's latency benchmark: the entry's params, the matrix's backbone and window,
    each recorded so that no row stands for a default it was not timed with."""
    matrix = Matrix.model_validate({
        "name": "m", "seeds": [0], "episodes_per_seed": 1, "domains": [{"name": "overcooked"}],
        "backbone": {"name": "state-mlp", "params": {"out_dim": 16}},
        "training": {"window": 20},
        "detectors": [{"name": "gru", "label": "gru-small", "params": {"hidden": 8}},
                      {"name": "gru"}, {"name": "no-detect"}]})
    rows = bench.matrix_latency(REGISTRY, matrix, steps=10, warmup=2)
    timed = {(r["detector"], r["mode"]): r for r in rows}
    assert set(timed) == {("gru-small", "stream"), ("gru-small", "window"), ("gru", "stream"),
                          ("gru", "window"), ("no-detect", "stream"),
                          ("framework-floor", "stream"), ("reference-eager", "stream")}
    setup = {"backbone": "state-mlp(out_dim=16)", "window": 20}
    assert timed[("gru", "stream")]["options"] == setup
    assert timed[("gru-small", "window")]["options"] == {"hidden": 8, **setup}
    assert timed[("gru-small", "stream")]["params"] < timed[("gru", "stream")]["params"]
    defaults = bench.latency(REGISTRY, ["gru"], "overcooked", steps=10, warmup=2)
    assert timed[("gru", "stream")]["params"] != defaults[0]["params"]  # the 16-wide backbone


def test_build_untrained_uses_the_given_backbone_and_window(tmp_path):
    info = bench.resolve_info(REGISTRY, "overcooked")
    default = bench.build_untrained(REGISTRY, "gru", info, {}, tmp_path)
    given = bench.build_untrained(REGISTRY, "gru", info, {}, tmp_path,
                                  backbone={"name": "state-mlp", "params": {"out_dim": 16}},
                                  training={"window": 20})
    assert (default.T, given.T) == (50, 20)
    assert default.backbone.out_dim == 64 and given.backbone.out_dim == 16
