"""core/bench.py returns the figures the CLI prints (no timing is asserted)."""

from __future__ import annotations

from regime import DomainInfo
from regime.core import bench
from regime.core.registry import load_registry

REGISTRY = load_registry()
INFO = DomainInfo("shape", 48, "continuous", 4, ("a", "b", "c", "d"), ("s",), {}, 0.05)


def test_latency_rows_per_detector_and_mode():
    rows = bench.latency(REGISTRY, ["ua-tom", "no-detect"], INFO, steps=10, warmup=2)
    modes = {(r["detector"], r["mode"]) for r in rows}
    assert {("ua-tom", "stream"), ("ua-tom", "window"), ("no-detect", "stream"),
            ("reference-eager", "stream")} == modes
    for row in rows:
        assert {"detector", "params", "mean_ms", "p99_ms", "mode", "budget_pct"} <= set(row)
        assert row["mean_ms"] >= 0 and row["p99_ms"] >= 0
    stream = next(r for r in rows if r["detector"] == "ua-tom" and r["mode"] == "stream")
    assert stream["params"] > 900_000 and "window_speedup" in stream


def test_train_throughput_compares_scan_and_loop():
    rows = bench.train_throughput(REGISTRY, shapes=((4, 12),), iters=1)
    assert len(rows) == 1
    row = rows[0]
    assert row["scan_windows_per_s"] > 0 and row["loop_windows_per_s"] > 0
    assert row["speedup"] == round(row["scan_windows_per_s"] / row["loop_windows_per_s"], 2)
