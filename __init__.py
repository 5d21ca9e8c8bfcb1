"""regime: detect a partner's regime switches; measure what detection does to safety.

The public API lives here; plugins import only from this module (and its documented
submodules), never from another plugin.
"""

from regime.core.hookspecs import hookimpl
from regime.core.interfaces import (
    Adapter,
    Backbone,
    Detector,
    DetectorOutput,
    DomainInfo,
    Environment,
    EpisodeContext,
    Metric,
    PartnerPolicy,
    Schedule,
    StepRecord,
    Truth,
)

__all__ = [
    "Adapter",
    "Backbone",
    "Detector",
    "DetectorOutput",
    "DomainInfo",
    "EpisodeContext",
    "Environment",
    "Metric",
    "PartnerPolicy",
    "Schedule",
    "StepRecord",
    "Truth",
    "hookimpl",
]
