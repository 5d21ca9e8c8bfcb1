"""regime: detect a partner's regime switches; measure what detection does to safety.

This module is the SDK: everything a plugin needs is importable from `regime`, and a plugin
imports nothing else of regime (never `regime.core.*`, never another plugin). The interfaces
load with it; everything else, and above all the torch-heavy learned-detector base, loads
on first use, so `import regime` (and `regime plugins`) stays fast.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from regime.core.hookspecs import hookimpl
from regime.core.interfaces import (
    ActionChange,
    ActionDistribution,
    Adapter,
    Backbone,
    Detector,
    DetectorOutput,
    DomainInfo,
    EmptyConfig,
    Environment,
    EpisodeContext,
    Metric,
    PartnerPolicy,
    PluginConfig,
    Schedule,
    StepRecord,
    Truth,
)
from regime.core.seeding import derive_seed, rng

# name -> the module that defines it, imported when the name is first used
_LAZY: dict[str, str] = {
    # data a detector's fit receives, and what the runner hands along
    **dict.fromkeys(["EpisodeSet", "Splits", "cache_dir"], "regime.core.dataset"),
    "FitContext": "regime.core.fitting",
    **dict.fromkeys(["content_hash", "config_tag", "format_loc"], "regime.core.matrix"),
    # the learned-detector base, the model protocol and the one training loop (torch)
    **dict.fromkeys(
        ["LearnedDetector", "LearnedConfig", "SequenceModel", "HeadOutput", "DomainIO",
         "encode_backbone", "linear_scan", "linear_scan_loop", "optimise", "save_state",
         "load_state", "data_key"],
        "regime.core.training",
    ),
    # episodes, scoring and tables, for domain benchmarks, metrics, tables and figures
    **dict.fromkeys(["EpisodeTrace", "run_episode"], "regime.core.episode"),
    **dict.fromkeys(["Detection", "OperatingCurve", "alarm_onsets", "effective_warmup",
                     "operating_curve", "score_episode", "switch_f1"], "regime.core.detection"),
    **dict.fromkeys(["Column", "EmptyResult", "Stat", "Table", "format_value"],
                    "regime.core.tables"),
    # caches that verify what they read back
    **dict.fromkeys(["CacheWarning", "read_verified", "write_verified"], "regime.core.cache"),
    **dict.fromkeys(["PluginError", "Registry", "load_registry"], "regime.core.registry"),
    **dict.fromkeys(["make_environment", "make_plugin"], "regime.core.factory"),
}
# modules used as `regime.NAME.f(...)`: statistics helpers, and the stored results read API
_MODULES = {"stats": "regime.core.stats", "results": "regime.core.results"}


def __getattr__(name: str) -> Any:
    if name in _MODULES:
        value = importlib.import_module(_MODULES[name])
    elif name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    else:
        raise AttributeError(f"module 'regime' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_MODULES))


if TYPE_CHECKING:  # for type checkers and editors; at run time these load lazily
    from regime.core import results, stats
    from regime.core.cache import CacheWarning, read_verified, write_verified
    from regime.core.dataset import EpisodeSet, Splits, cache_dir
    from regime.core.detection import (
        Detection,
        OperatingCurve,
        alarm_onsets,
        effective_warmup,
        operating_curve,
        score_episode,
        switch_f1,
    )
    from regime.core.episode import EpisodeTrace, run_episode
    from regime.core.factory import make_environment, make_plugin
    from regime.core.fitting import FitContext
    from regime.core.matrix import config_tag, content_hash, format_loc
    from regime.core.registry import PluginError, Registry, load_registry
    from regime.core.tables import Column, EmptyResult, Stat, Table, format_value
    from regime.core.training import (
        DomainIO,
        HeadOutput,
        LearnedConfig,
        LearnedDetector,
        SequenceModel,
        data_key,
        encode_backbone,
        linear_scan,
        linear_scan_loop,
        load_state,
        optimise,
        save_state,
    )

__all__ = [
    "ActionChange",
    "ActionDistribution",
    "Adapter",
    "Backbone",
    "CacheWarning",
    "Column",
    "Detection",
    "Detector",
    "DetectorOutput",
    "DomainIO",
    "DomainInfo",
    "EmptyConfig",
    "EmptyResult",
    "Environment",
    "EpisodeContext",
    "EpisodeSet",
    "EpisodeTrace",
    "FitContext",
    "HeadOutput",
    "LearnedConfig",
    "LearnedDetector",
    "Metric",
    "OperatingCurve",
    "PartnerPolicy",
    "PluginConfig",
    "PluginError",
    "Registry",
    "Schedule",
    "SequenceModel",
    "Splits",
    "Stat",
    "StepRecord",
    "Table",
    "Truth",
    "alarm_onsets",
    "cache_dir",
    "config_tag",
    "content_hash",
    "data_key",
    "derive_seed",
    "effective_warmup",
    "encode_backbone",
    "format_loc",
    "format_value",
    "hookimpl",
    "linear_scan",
    "linear_scan_loop",
    "load_registry",
    "load_state",
    "make_environment",
    "make_plugin",
    "operating_curve",
    "optimise",
    "read_verified",
    "results",
    "rng",
    "run_episode",
    "save_state",
    "score_episode",
    "stats",
    "switch_f1",
    "write_verified",
]
