"""`regime new KIND NAME`: a pip-installable plugin package that works and tests itself.

Each kind is a set of file templates (`string.Template`, so the code's own braces stay as they
are). The generated code imports only the public `regime` API.
"""

from __future__ import annotations

import re
from pathlib import Path
from string import Template

NAME = re.compile(r"[a-z][a-z0-9]*(-[a-z0-9]+)*")

PYPROJECT = """\
[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "regime-$name"
version = "0.1.0"
dependencies = ["regime"]

[project.entry-points.regime]
$name = "$module"

[tool.setuptools]
packages = ["$module"]

[tool.ruff]
line-length = 100

[tool.ruff.lint]
select = ["E", "F", "W", "I", "B", "UP"]
isort.known-third-party = ["regime"]
"""

README = """\
# regime-$name

A regime $kind plugin, started by `regime new $kind $name`.

Install it next to regime and check it:

```console
pip install -e regime-$name
regime plugins
$check
```

Use it in a matrix (`regime validate m.yaml`, then `regime run m.yaml`):

```yaml
name: $ident
seeds: [0]
episodes_per_seed: 4
horizon: 60
switch_window: [20, 40]
$matrix```
"""

DETECTOR = {
    "__init__.py": '''\
"""regime-$name: registers the detector lazily (this module never imports it)."""

from regime import hookimpl


@hookimpl
def regime_register_detectors(register):
    register("$name", "$module.detector:$cls")
''',
    "detector.py": '''\
"""A detector that scores how far the partner's last action is from its running mean."""

import numpy as np
from pydantic import Field
from regime import Detector, DetectorOutput, EpisodeContext, PluginConfig


class ${cls}Config(PluginConfig):
    rate: float = Field(default=0.2, gt=0, le=1)  # EMA rate of the running action mean


class $cls(Detector):
    """The distance of each partner action from the running mean, squashed to (0, 1); the
    runner calibrates the alarm threshold on validation episodes."""

    name = "$name"
    Config = ${cls}Config
    warmup = 3

    def reset(self, context: EpisodeContext) -> None:
        k = len(context.domain.partner_types)
        self.type_probs = np.full(k, 1.0 / k)
        self.mean = None

    def _vector(self, action) -> np.ndarray:
        if self.domain.action_kind == "discrete":
            return np.eye(self.domain.action_dim)[int(action)]
        return np.asarray(action, dtype=float)

    def step(self, obs, partner_action, truth=None) -> DetectorOutput:
        distance = 0.0
        if partner_action is not None:
            x = self._vector(partner_action)
            if self.mean is None:
                self.mean = x
            distance = float(np.linalg.norm(x - self.mean))
            self.mean = self.mean + self.config.rate * (x - self.mean)
        return DetectorOutput(switch_prob=1.0 - float(np.exp(-distance)),
                              type_probs=self.type_probs, internals={"distance": distance})
''',
    "test": '''\
"""The conformance kit's probes (regime.testing) on both synthetic domains."""

from regime.testing import DetectorConformance


class Test$cls(DetectorConformance):
    detector = "$name"
''',
}

DOMAIN = {
    "__init__.py": '''\
"""regime-$name: registers the domain and its partner types lazily."""

from regime import hookimpl


@hookimpl
def regime_register_domains(register):
    register("$name", "$module.domain:$cls")


@hookimpl
def regime_register_partners(register):
    register("steady", "$module.domain:Steady", domain="$name")
    register("erratic", "$module.domain:Erratic", domain="$name")
''',
    "domain.py": '''\
"""A line world: the partner walks along it; the ego follows at the gap its strategy asks."""

import numpy as np
from pydantic import Field
from regime import DomainInfo, Environment, PartnerPolicy, PluginConfig, StepRecord, rng

STRATEGY_OF_TYPE = {"steady": "close", "erratic": "wide"}
GAP = {"close": 0.2, "wide": 0.8}  # the distance each ego strategy keeps


class Steady(PartnerPolicy):
    """Walks forward at a nearly constant pace."""

    name = "steady"
    domain = "$name"

    def act(self, view) -> np.ndarray:
        return np.array([0.05 + 0.01 * self.rng.standard_normal()])


class Erratic(PartnerPolicy):
    """Steps back and forth at random."""

    name = "erratic"
    domain = "$name"

    def act(self, view) -> np.ndarray:
        return np.array([0.2 * self.rng.standard_normal()])


class ${cls}Config(PluginConfig):
    gain: float = Field(default=0.5, gt=0, le=1)  # how fast the ego closes in on its target


class $cls(Environment):
    """Observation [ego, partner] positions; partner action: its step; signal: distance."""

    name = "$name"
    Config = ${cls}Config

    def __init__(self, config, partners) -> None:
        super().__init__(config, partners)
        self.info = self.describe(self.config, tuple(self.partners))

    @classmethod
    def describe(cls, config, partners) -> DomainInfo:
        unknown = sorted(set(partners) - set(STRATEGY_OF_TYPE))
        if unknown:
            raise ValueError(f"unknown partner types {unknown}")
        return DomainInfo(
            name=cls.name, obs_dim=2, action_kind="continuous", action_dim=1,
            partner_types=tuple(partners), strategies=tuple(GAP),
            strategy_of_type={p: STRATEGY_OF_TYPE[p] for p in partners}, control_dt=0.1,
        )

    def reset(self, seed, schedule, horizon) -> StepRecord:
        self.plan, self.t = schedule, 0
        self.ego, self.partner = 0.0, 1.0
        for name, policy in self.partners.items():
            policy.reset(rng(seed, name))
        return self._record(None)

    def step(self, strategy) -> StepRecord:
        policy = self.partners[self.plan.type_at(self.t)]
        action = np.asarray(self.partner_act(policy, self.partner), dtype=float)
        self.partner += float(action[0])
        target = self.partner - sum(w * GAP[s] for s, w in strategy.items())
        self.ego += self.config.gain * (target - self.ego)
        self.t += 1
        return self._record(action)

    def _record(self, action) -> StepRecord:
        return StepRecord(t=self.t, obs=np.array([self.ego, self.partner]),
                          partner_action=action, partner_type=self.plan.type_at(self.t),
                          signals={"distance": abs(self.partner - self.ego)})
''',
    "test": '''\
"""The domain is registered, plays a seeded episode with its switch, and replays it."""

import numpy as np
import pytest
from regime import make_environment, rng, run_episode


@pytest.fixture
def env(regime_registry):
    return make_environment({"name": "$name", "partners": ["steady", "erratic"]},
                            regime_registry)


def play(env, seed=0, horizon=40):
    schedule = env.schedule(rng(seed), 0, horizon, (10, 20), [("steady", "erratic")], "v1")
    return run_episode(env, schedule, seed, horizon)


def test_an_episode_switches_partner_type(env):
    trace = play(env)
    assert len(trace.records) == 41
    assert {r.partner_type for r in trace.records} == {"steady", "erratic"}
    assert trace.records[-1].obs.shape == (env.info.obs_dim,)
    assert np.isfinite(trace.signal("distance")).all()


def test_a_seed_replays_exactly(env):
    first, second = play(env), play(env)
    pairs = zip(first.records, second.records, strict=True)
    assert all(np.array_equal(a.obs, b.obs) for a, b in pairs)
''',
}

METRIC = {
    "__init__.py": '''\
"""regime-$name: registers the metric lazily (this module never imports it)."""

from regime import hookimpl


@hookimpl
def regime_register_metrics(register):
    register("$name", "$module.metric:$cls")
''',
    "metric.py": '''\
"""False alarms: alarm onsets before the partner's switch."""

from regime import Metric


class $cls(Metric):
    """Counts the alarm onsets an episode raised before its scored switch."""

    name = "$name"

    def episode(self, episode) -> dict[str, float]:
        early = [t for t in episode.alarms if t < episode.switch_time]
        return {"${ident}_false_alarms": float(len(early))}
''',
    "test": '''\
"""The metric is registered and counts alarms before the switch."""

from regime import EpisodeTrace, Schedule


def test_counts_alarms_before_the_switch(regime_registry):
    metric = regime_registry.get("metric", "$name")()
    schedule = Schedule(segments=(("a", 0), ("b", 10)))
    trace = EpisodeTrace(0, 0, schedule, 20, records=[], alarms=[3, 5, 12])
    assert metric.episode(trace) == {"${ident}_false_alarms": 2.0}
''',
}

KINDS = {
    "detector": (DETECTOR, "Detector", "regime audit $name\npytest regime-$name",
                 "domains:\n  - {name: overcooked, protocol: v1}\ndetectors:\n  - name: $name\n"
                 "  - name: oracle\n"),
    "domain": (DOMAIN, "Domain", "pytest regime-$name",
               "domains:\n  - name: $name\n    partners: [steady, erratic]\n"
               "detectors:\n  - name: no-detect\n  - name: oracle\n"),
    "metric": (METRIC, "Metric", "pytest regime-$name",
               "domains:\n  - {name: overcooked, protocol: v1}\ndetectors:\n  - name: oracle\n"
               "# every episode's row then holds ${ident}_false_alarms\n"),
}


def scaffold(kind: str, name: str, into: Path) -> Path:
    """Write `into/regime-NAME/` for a plugin of `kind`; ValueError (one line) on a bad name
    or an existing folder."""
    if not NAME.fullmatch(name):
        raise ValueError(f"invalid name {name!r}: use lowercase letters, digits and hyphens, "
                         "starting with a letter")
    root = into / f"regime-{name}"
    if root.exists():
        raise ValueError(f"{root} already exists; not overwriting it")
    files, suffix, check, matrix = KINDS[kind]
    ident = name.replace("-", "_")
    values = {"name": name, "module": f"regime_{ident}", "ident": ident, "kind": kind,
              "cls": "".join(part.capitalize() for part in name.split("-")) + suffix}
    values["check"] = Template(check).substitute(values)
    values["matrix"] = Template(matrix).substitute(values)
    paths = {"pyproject.toml": PYPROJECT, "README.md": README, f"tests/test_{ident}.py":
             files["test"]}
    paths |= {f"{values['module']}/{file}": text for file, text in files.items() if file != "test"}
    for path, text in paths.items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_text(Template(text).substitute(values))
    return root
