"""The interfaces every plugin implements. Core knows these shapes and nothing of any domain.

Causality convention (one for every domain and detector): at control step t the environment
returns o_t and the partner action a^c_{t-1} that produced it. A detector's step(t) sees only
o_1..o_t and a^c_0..a^c_{t-1}, and predicts a^c_t (the action the partner takes next). Its
prediction error at t+1 is therefore e_{t+1} = ||â^c_t - a^c_t||, computable without look-ahead.
The partner switches type at t_s: a^c_{t_s} is the first action of the new type, first visible
to a detector at step t_s + 1.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict


class PluginConfig(BaseModel):
    """Base for every plugin's options: unknown keys are an error, not a silent typo."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class EmptyConfig(PluginConfig):
    """For plugins without options."""


# --------------------------------------------------------------------------- episodes


@dataclass(frozen=True)
class Schedule:
    """Which partner type acts when. segments[i] = (type, first step of that type).

    segments[0] starts at 0. `scored` indexes the segment whose start is the change a
    detector is scored on (for a single switch: 1). `switch_time` is that start, t_s.
    """

    segments: tuple[tuple[str, int], ...]
    scored: int = 1

    @property
    def switch_time(self) -> int:
        return self.segments[self.scored][1]

    @property
    def change_times(self) -> tuple[int, ...]:
        return tuple(start for _, start in self.segments[1:])

    @property
    def transition(self) -> str:
        """'before->after' of the scored change, e.g. 'helper->blocker'."""
        return f"{self.segments[self.scored - 1][0]}->{self.segments[self.scored][0]}"

    def type_at(self, t: int) -> str:
        current = self.segments[0][0]
        for name, start in self.segments:
            if start <= t:
                current = name
        return current

    def to_json(self) -> list[list[Any]]:
        return [[name, start] for name, start in self.segments]


@dataclass(frozen=True)
class DomainInfo:
    """What a detector may know about a domain before it sees any episode."""

    name: str
    obs_dim: int
    action_kind: Literal["continuous", "discrete"]
    action_dim: int  # vector length (continuous) or number of actions (discrete)
    partner_types: tuple[str, ...]
    strategies: tuple[str, ...]  # ego strategies an adapter may weight
    strategy_of_type: Mapping[str, str]  # the strategy that suits each partner type
    control_dt: float  # seconds per control step
    # The ego's strategy at the start of every episode, whatever the partner's type (so the
    # ego's own motion never tells a detector the initial type); No-Detect keeps it all
    # episode. None: strategies[0].
    initial_strategy: str | None = None

    def __post_init__(self) -> None:
        if self.initial_strategy is not None and self.initial_strategy not in self.strategies:
            raise ValueError(
                f"initial_strategy {self.initial_strategy!r} is not one of {self.strategies}"
            )

    def type_index(self, partner_type: str) -> int:
        return self.partner_types.index(partner_type)

    def initial_weights(self) -> dict[str, float]:
        """Strategy weights at the start of every episode (train, validation and test)."""
        start = self.initial_strategy or self.strategies[0]
        return {s: float(s == start) for s in self.strategies}


@dataclass(frozen=True)
class EpisodeContext:
    """Handed to a detector's reset: nothing that reveals the partner's type or switch."""

    domain: DomainInfo
    horizon: int
    seed: int


@dataclass(frozen=True)
class Truth:
    """Privileged knowledge at step t. Only detectors with `privileged = True` ever receive it,
    built by `regime.core.episode.truth_at`: the partner type of step t - `truth_delay` (the
    Oracle: the first step a switch is observable), or the episode's initial type when the
    detector's `truth_delay` is None (Context-Conditioned's context). It never carries t_s."""

    partner_type: str
    t: int


@dataclass
class StepRecord:
    """What one control step produced. `signals` carries the domain's safety/task values
    (e.g. ee_distance, collision, close_range, reward) that metrics read by name."""

    t: int
    obs: np.ndarray
    partner_action: np.ndarray | int | None  # a^c_{t-1}; None at t = 0
    partner_type: str  # ground truth at t (never shown to unprivileged detectors)
    signals: dict[str, float] = field(default_factory=dict)


@dataclass
class DetectorOutput:
    """One streaming step's belief: s_t, p(theta_t), predicted a^c_t, and analysis internals."""

    switch_prob: float
    type_probs: np.ndarray  # over DomainInfo.partner_types
    action_pred: np.ndarray | None = None  # continuous: vector; discrete: probabilities
    embedding: np.ndarray | None = None  # representation for separability analysis
    internals: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ActionDistribution:
    """What a partner policy does at one step before its random draw: the observability bench
    (core/benchmarks/observability.py) compares it with what the previous type would have done.

    Continuous: the action is clip(mean + sd * N(0, 1), *clip) per component (sd 0: that
    component is deterministic). Discrete: `probs[i]` is the chance of action index i.
    `phase` names the policy's stage at this step (e.g. "approach", "rest"), for per-phase
    figures; None where the type has no phases.
    """

    mean: np.ndarray | None = None
    sd: np.ndarray | None = None
    probs: np.ndarray | None = None
    clip: tuple[float, float] | None = None
    phase: str | None = None


@dataclass(frozen=True)
class ActionChange:
    """How the observability bench measures a change in the partner's actions: the distance
    between the mean of the last `window` actions and the mean of the `window` before, over
    `components` (continuous, Euclidean; None: every component) or over one-hot action
    frequencies (discrete, total variation). Continuous domains name their motion components
    (a gripper's open/close is not motion); discrete ones compare frequencies over a few steps,
    since one sampled action carries little evidence."""

    components: tuple[int, ...] | None = None
    window: int = 1


# --------------------------------------------------------------------------- plugins


class PartnerPolicy(ABC):
    """One behavioural type of the collaborating agent in one domain.

    A domain asks its partner policies for actions; `view` is whatever domain-specific state
    the domain passes (documented by the domain). Randomness comes only from `rng`.

    Implement `act`, or, to support `regime bench observability`, `decide` (advance the
    policy's state and return this step's ActionDistribution) and, where the default draw does
    not fit the domain's action type, `draw`; `act` is then `draw(decide(view))`.
    """

    name: ClassVar[str]
    domain: ClassVar[str]
    Config: ClassVar[type[PluginConfig]] = EmptyConfig
    code_version: ClassVar[int] = 1  # bump when behaviour changes: part of every cell's identity

    def __init__(self, config: PluginConfig | None = None) -> None:
        self.config = config or self.Config()

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def act(self, view: Any) -> Any:
        """The partner's action given the domain's view of the world."""
        return self.draw(self.decide(view))

    def decide(self, view: Any) -> ActionDistribution:
        """This step's action distribution; advances the policy's state exactly as `act`."""
        raise NotImplementedError(
            f"partner {type(self).__name__} implements neither act nor decide")

    def draw(self, dist: ActionDistribution) -> Any:
        """One action from `dist`, from `self.rng`: a clipped Gaussian vector (continuous) or
        an action index (discrete)."""
        if dist.probs is not None:
            return int(self.rng.choice(len(dist.probs), p=dist.probs))
        action = np.array(dist.mean, dtype=float)
        if dist.sd is not None:
            noisy = np.asarray(dist.sd) > 0  # a deterministic component draws nothing
            action[noisy] += np.asarray(dist.sd)[noisy] * self.rng.standard_normal(
                int(noisy.sum()))
        return action if dist.clip is None else np.clip(action, *dist.clip)

    @classmethod
    def observable(cls) -> bool:
        """Whether the policy exposes its action distribution (implements `decide`)."""
        return cls.decide is not PartnerPolicy.decide


class Environment(ABC):
    """A domain: an ego, a partner that follows a Schedule of types, and safety signals.

    The runner calls reset(seed, schedule) then step(strategy) `horizon` times. `strategy`
    is the adapter's weighting over `info.strategies` (weights sum to 1); the domain's ego
    controller blends accordingly.
    """

    name: ClassVar[str]
    Config: ClassVar[type[PluginConfig]] = EmptyConfig
    code_version: ClassVar[int] = 1  # bump when behaviour changes: part of every cell's identity
    info: DomainInfo
    # the schedule protocols a matrix may ask of this domain (`protocol:`), the first the default
    protocols: ClassVar[tuple[str, ...]] = ("single-switch",)
    # how `regime bench observability` measures a change of the partner's actions
    action_change: ClassVar[ActionChange] = ActionChange()
    # set by the observability bench: sees every partner action (`partner_act`); None in runs
    partner_watch: Any = None

    def __init__(self, config: PluginConfig | None, partners: Mapping[str, PartnerPolicy]):
        self.config = config or self.Config()
        self.partners = dict(partners)

    @classmethod
    def bench(cls, steps: int = 400) -> dict[str, float] | None:
        """The domain's own speed figures for `regime bench env` (steps per second, ...);
        None: it has none."""
        return None

    def partner_act(self, policy: PartnerPolicy, view: Any) -> Any:
        """The acting partner policy's action for `view`. Domains ask for every partner action
        through here, so that `regime bench observability` can step a shadow of the previous
        type beside the acting one on the very same views."""
        if self.partner_watch is None:
            return policy.act(view)
        return self.partner_watch.act(policy, view)

    @abstractmethod
    def reset(self, seed: int, schedule: Schedule, horizon: int) -> StepRecord:
        """Start an episode; returns the record for t = 0."""

    @abstractmethod
    def step(self, strategy: Mapping[str, float]) -> StepRecord:
        """Advance one control step under the ego strategy; returns the record for t + 1."""

    @classmethod
    def describe(cls, config: PluginConfig, partners: Sequence[str]) -> DomainInfo | None:
        """The `info` an instance with these partner types will have, known without building
        a simulator, so a matrix can be checked before it runs (adapter mappings); None: not
        known until built. Raise ValueError for partner types the domain cannot serve."""
        return None

    @classmethod
    def check_schedule(
        cls, config: PluginConfig, horizon: int, switch_window: tuple[int, int], protocol: str
    ) -> list[tuple[tuple[str, ...], str]]:
        """Problems that stop `schedule` fitting every episode in the horizon, each as (field
        path within the domain entry, message); checked before a matrix runs."""
        start, end = switch_window
        if not 0 < start <= end < horizon:
            return [(("switch_window",), f"expected 0 < start <= end < horizon ({horizon}); "
                     f"got {list(switch_window)}")]
        return []

    def schedule(
        self,
        rng: np.random.Generator,
        index: int,
        horizon: int,
        switch_window: tuple[int, int],
        transitions: Sequence[tuple[str, str]],
        protocol: str,
    ) -> Schedule:
        """One switch at t_s ~ U[window], transitions balanced over episode indices."""
        before, after = transitions[index % len(transitions)]
        t_s = int(rng.integers(switch_window[0], switch_window[1] + 1))
        return Schedule(segments=((before, 0), (after, t_s)), scored=1)

    @classmethod
    def raw_steps_per_s(cls, config: PluginConfig, steps: int = 200) -> float | None:
        """Steps/s of the bare simulator on one core, without agents, detectors or observation
        assembly: the floor `regime bench matrix` and `regime run --profile` compare stages
        with. None: the domain does not say."""
        return None

    def close(self) -> None:
        """Release simulator resources."""


class Backbone(ABC):
    """A frozen feature extractor o_t -> z_t that learned detectors sit on (the paper's VLA).

    `fit` trains it once without type or switch labels (state-mlp: to predict the partner's
    next action through a linear probe it then discards), and it stays frozen after.
    """

    name: ClassVar[str]
    Config: ClassVar[type[PluginConfig]] = EmptyConfig
    code_version: ClassVar[int] = 1  # bump when behaviour changes: part of every cell's identity
    out_dim: int
    # True once `fit` has trained it (or loaded its cached weights): the runner fits a
    # backbone that is not, so one that trains must set it in `fit`
    fitted: bool = False

    def __init__(self, config: PluginConfig | None, domain: DomainInfo) -> None:
        self.config = config or self.Config()
        self.domain = domain

    def fit(self, data: Any, fit: Any) -> None:
        """Train once on an EpisodeSet (no labels), then stay frozen and set `fitted`;
        default: nothing to train. `fit` is the regime.core.fitting.FitContext."""
        self.fitted = True

    @abstractmethod
    def module(self) -> Any:
        """A frozen torch.nn.Module mapping (..., obs_dim) -> (..., out_dim)."""


class Detector(ABC):
    """Streams a belief about the partner: reset per episode, step per control step.

    `fit` sees training and validation episodes (from disjoint seeds); unprivileged
    detectors never receive Truth at step time. Learned detectors implement fit through
    regime.core.training, the one training loop.
    """

    name: ClassVar[str]
    Config: ClassVar[type[PluginConfig]] = EmptyConfig
    privileged: ClassVar[bool] = False  # receives Truth at step time (Oracle, Ctx-Cond.)
    # a privileged detector's Truth at t holds the type of step t - truth_delay; None: the
    # episode's initial type at every step
    truth_delay: int | None = 0  # checked by `truth_delay_problem`: never negative
    learned: ClassVar[bool] = False  # trains through regime.core.training on a Backbone
    calibrated: ClassVar[bool] = True  # alarm threshold chosen on validation episodes
    code_version: ClassVar[int] = 1  # bump when behaviour changes: part of every cell's identity
    # how tables treat its rows: "method" (compared), "oracle" (the control that knows the
    # switch: first block) or "no-detection" (the control that never alarms: last block, the
    # baseline of the benefit table); stored with each cell
    role: ClassVar[Literal["method", "oracle", "no-detection"]] = "method"
    # steps after reset before an alarm counts (a detector needs some history)
    warmup: int = 0
    # True when the last `fit` loaded a stored result (a checkpoint) instead of fitting:
    # stored with the cell (fit_info.cached) so cost estimates price real fits only
    fit_cached: bool = False

    def __init__(self, config: PluginConfig | None, domain: DomainInfo) -> None:
        self.config = config or self.Config()
        self.domain = domain

    def fit(self, data: Any, fit: Any) -> None:
        """Learn from episodes. `data` is a regime.core.dataset.Splits; `fit` a FitContext."""

    @classmethod
    def transfer_problem(
        cls, config: PluginConfig, trained: DomainInfo, evaluated: DomainInfo
    ) -> str | None:
        """Why a detector fitted on `trained` must not be evaluated on `evaluated` (one line,
        naming the option that would allow it), or None. Matrix validation asks it for every
        cross-domain cell."""
        return None

    @abstractmethod
    def reset(self, context: EpisodeContext) -> None:
        """Forget the previous episode."""

    @abstractmethod
    def step(
        self, obs: np.ndarray, partner_action: np.ndarray | int | None, truth: Truth | None = None
    ) -> DetectorOutput:
        """Belief after seeing o_t and a^c_{t-1}. `truth` is None unless privileged."""

    def forward_episodes(
        self, obs: np.ndarray, prev: np.ndarray, types: np.ndarray | None = None
    ) -> Any:
        """Whole episodes (N, H, ...) from t = 0 in one pass, equal to streaming them (a
        HeadOutput: switch and type logits, internals), for benches that read per-step
        internals; None (the default): the detector has no such pass. Learned detectors have
        one (regime.core.training)."""
        return None

    def parameter_count(self) -> int:
        return 0


class Adapter(ABC):
    """Turns a detector's belief into the ego's strategy, every step.

    Every episode starts from the domain's type-independent initial strategy
    (DomainInfo.initial_strategy): nothing about the partner is known before the first alarm,
    and the ego's own motion must not reveal the initial type. From its first alarm a
    detector's belief may revise it.
    """

    name: ClassVar[str]
    Config: ClassVar[type[PluginConfig]] = EmptyConfig
    code_version: ClassVar[int] = 1  # bump when behaviour changes: part of every cell's identity
    # False for an adapter that never revises the ego's strategy: its cells' episodes are
    # open loop (tables say so), whatever the detector alarms
    adapts: ClassVar[bool] = True

    def __init__(self, config: PluginConfig | None, domain: DomainInfo) -> None:
        self.config = config or self.Config()
        self.domain = domain

    @classmethod
    def check(cls, config: PluginConfig, domain: DomainInfo) -> list[tuple[tuple[str, ...], str]]:
        """Problems of these options in this domain (e.g. a mapping to a strategy the domain
        lacks), each as (field path within params, message); checked before a matrix runs."""
        return []

    def reset(self) -> dict[str, float]:
        """Start of an episode: the domain's initial strategy, whatever the partner."""
        return self.domain.initial_weights()

    @abstractmethod
    def step(self, belief: DetectorOutput, alarm: bool) -> dict[str, float]:
        """The strategy for the next step given this step's belief and alarm."""


class Metric(ABC):
    """A measured quantity: per-episode values at run time, aggregated by the tables.

    `episode` reads one finished episode (its StepRecords, alarms and schedule) and returns
    named floats that the store keeps.
    """

    name: ClassVar[str]
    domains: ClassVar[tuple[str, ...] | None] = None  # None: applies to every domain
    code_version: ClassVar[int] = 1  # bump when behaviour changes: part of every cell's identity

    @abstractmethod
    def episode(self, episode: Any) -> dict[str, float]:
        """Per-episode values; `episode` is a regime.core.episode.EpisodeTrace."""


def truth_delay_problem(detector: Any) -> str | None:
    """Why a detector's `truth_delay` is unusable (None when it is usable): a negative delay
    would hand a privileged control the partner's type of a step still to come."""
    delay = getattr(detector, "truth_delay", 0)
    if delay is None or (isinstance(delay, int) and not isinstance(delay, bool) and delay >= 0):
        return None
    name = getattr(detector, "name", type(detector).__name__)
    return (f"detector {name!r}: truth_delay must be None or an integer >= 0 (the type of "
            f"step t - delay); got {delay!r}, which would show it the future")
