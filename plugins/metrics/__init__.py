"""Core metrics: per-episode safety and task values, the paper's tables and figures.

Detection scores (hard detection at +-k, latency, switch F1) are never stored per episode:
tables recompute them from stored alarm times through regime.core.detection.
"""

from regime import hookimpl

_M = "regime.plugins.metrics"


@hookimpl
def regime_register_metrics(register):
    register("collisions", f"{_M}.episode_metrics:Collisions")
    register("close-range", f"{_M}.episode_metrics:CloseRange")
    register("soups", f"{_M}.episode_metrics:Soups")
    register("type-accuracy", f"{_M}.episode_metrics:TypeAccuracy")
    register("task-count", f"{_M}.episode_metrics:TaskCount")
    register("strategy-correctness", f"{_M}.episode_metrics:StrategyCorrectness")


@hookimpl
def regime_register_tables(register):
    for name in (
        "perseed",
        "transitions",
        "benefit",
        "full",
        "adaptation",
        "overcooked",
        "cooking",
        "separability",
        "ablation",
        "operating",
        "paired",
        "inference",
    ):
        register(name, f"{_M}.tables:{name}")
    register("dynamics", f"{_M}.dynamics:dynamics")


@hookimpl
def regime_register_plots(register):
    for name in ("heatmap", "crt", "adaptation", "dynamics", "teaser", "operating"):
        register(name, f"{_M}.plots:{name}")
