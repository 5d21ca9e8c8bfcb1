"""Adapters: the type-independent start, the never-adapting adapter, belief-following switches."""

from __future__ import annotations

import numpy as np
import pytest

from regime import DetectorOutput, DomainInfo
from regime.core.registry import load_registry

TYPES = ("helper", "blocker", "passive")
INFO = DomainInfo("toy", 2, "continuous", 2, TYPES, ("nominal", "fast", "careful"),
                  {"helper": "fast", "blocker": "careful", "passive": "fast"}, 0.05,
                  initial_strategy="nominal")
NOMINAL = {"nominal": 1.0, "fast": 0.0, "careful": 0.0}
FAST = {"nominal": 0.0, "fast": 1.0, "careful": 0.0}
CAREFUL = {"nominal": 0.0, "fast": 0.0, "careful": 1.0}


@pytest.fixture(scope="module")
def registry():
    return load_registry()


def adapter(registry, name, **params):
    cls = registry.get("adapter", name)
    return cls(cls.Config(**params), INFO)


def belief(p_helper, p_blocker, p_passive=0.0):
    return DetectorOutput(0.0, np.array([p_helper, p_blocker, p_passive]))


def test_initial_weights_are_type_independent():
    assert INFO.initial_weights() == NOMINAL
    default = DomainInfo("toy", 2, "continuous", 2, TYPES, ("a", "b"), {}, 0.05)
    assert default.initial_weights() == {"a": 1.0, "b": 0.0}
    with pytest.raises(ValueError, match="initial_strategy 'c'"):
        DomainInfo("toy", 2, "continuous", 2, TYPES, ("a", "b"), {}, 0.05, initial_strategy="c")


@pytest.mark.parametrize("name", ["belief", "fixed"])
def test_every_adapter_starts_from_the_initial_strategy_and_ignores_beliefs_before_an_alarm(
    registry, name
):
    a = adapter(registry, name)
    assert a.reset() == NOMINAL
    for _ in range(5):
        assert a.step(belief(0.0, 1.0), alarm=False) == NOMINAL


def test_fixed_adapter_never_adapts(registry):
    a = adapter(registry, "fixed")
    a.reset()
    assert a.step(belief(0.0, 1.0), alarm=True) == NOMINAL
    assert all(a.step(belief(1.0, 0.0), alarm=t % 3 == 0) == NOMINAL for t in range(20))


def test_switch_follows_the_argmax_through_the_window_then_holds_once_confident(registry):
    a = adapter(registry, "belief", redecide_steps=3, confidence=0.9)
    a.reset()
    # the alarm fires while the type belief still names the old type (helper)
    assert a.step(belief(0.95, 0.05), alarm=True) == FAST
    assert a.step(belief(0.6, 0.4), alarm=False) == FAST
    assert a.step(belief(0.3, 0.7), alarm=False) == CAREFUL  # the belief caught up
    assert a.step(belief(0.2, 0.8), alarm=False) == CAREFUL  # window over, not yet confident
    assert a.step(belief(0.45, 0.55), alarm=False) == CAREFUL
    assert a.step(belief(0.05, 0.95), alarm=False) == CAREFUL  # confident: hold from here
    assert a.step(belief(1.0, 0.0), alarm=False) == CAREFUL
    assert a.step(belief(1.0, 0.0), alarm=True) == FAST  # a new alarm re-decides


def test_switch_with_no_window_is_the_alarm_instant_rule(registry):
    a = adapter(registry, "belief", redecide_steps=0, confidence=0.0)
    a.reset()
    assert a.step(belief(0.95, 0.05), alarm=True) == FAST
    assert a.step(belief(0.0, 1.0), alarm=False) == FAST  # later beliefs are ignored


def test_blend_follows_the_distribution_after_the_first_alarm(registry):
    a = adapter(registry, "belief", mode="blend", smoothing=0.5)
    a.reset()
    assert a.step(belief(0.0, 1.0), alarm=False) == NOMINAL
    first = a.step(belief(0.5, 0.5), alarm=True)  # helper -> fast, blocker -> careful
    assert first == pytest.approx({"nominal": 0.5, "fast": 0.25, "careful": 0.25})
    assert sum(first.values()) == pytest.approx(1.0)
