"""The detector contract as probes, for any registered detector: `regime audit`, the
`regime.testing` pytest plugin and the project's own contract tests all run these.

- shapes: every step's DetectorOutput (finite score, type distribution over the domain's
  types, action prediction, embedding, JSON-able internals) and, for a learned detector,
  the model's full forward (action (B,T,A), type_logits (B,T,K), switch_logits (B,T)).
- causality: inputs (observations, partner actions, and the types behind a privileged
  detector's Truth) are perturbed after several cut points; no output field at or before a
  cut may change, in streaming and in a learned detector's full forwards. A learned detector
  must respond to the perturbation after the cut, so the check cannot pass vacuously.
- label-access: an unprivileged detector handed a random Truth straight to `step` gives
  what it gives with None, and a learned one's model in eval mode gives the same with random
  types as without.
- stream-vs-full: a learned detector's streaming outputs equal `forward_episodes`.
- determinism: two fits that each train (two fresh instances, untrained) agree, and an
  instance gives an episode's outputs again after streaming another.
- save-load: a learned detector, fresh from a fit that trained (state a checkpoint would not
  hold is then there to lose), saved and loaded into a differently seeded instance
  reproduces its outputs; fitted, a second fit from the same cache loads its checkpoint
  (no training) and reproduces them too.
- generalisation: a fitted detector's score peaks at the switch of the episodes it was
  fitted on not far more often than at fresh ones' (a memoriser peaks at every switch it
  was fitted on and at no fresh one).

Probes use only the public interfaces (Detector, LearnedDetector's fit / init_untrained /
forward_episodes / save / load, SequenceModel.forward) and report the largest deviation they
saw. A detector is fitted on one set of episodes and probed on `fresh` ones it never saw:
synthetic episodes of a DomainInfo's shapes (other seeds), HORIZON steps long unless told,
or real episodes given. Causality and label-access compare copies of one instance, so a
detector whose fits or runs differ fails determinism alone.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from regime.core.dataset import EpisodeSet, Splits
from regime.core.episode import SUM_TOLERANCE, truth_at
from regime.core.fitting import FitContext
from regime.core.interfaces import Detector, DetectorOutput, DomainInfo, EpisodeContext, Truth
from regime.core.matrix import Matrix
from regime.core.registry import Registry
from regime.core.training import visible_types

PROBES = ("shapes", "causality", "label-access", "stream-vs-full", "determinism", "save-load",
          "generalisation")
STATES = ("untrained", "fitted")

# Synthetic domains of both action kinds; the discrete one, like Overcooked, has a shared
# warm-up type first.
SYNTHETIC = {
    "continuous": DomainInfo(
        "probe-continuous", 10, "continuous", 4, ("helper", "competitor", "blocker", "passive"),
        ("share", "yield"),
        {"helper": "share", "competitor": "yield", "blocker": "yield", "passive": "share"}, 0.05,
    ),
    "discrete": DomainInfo(
        "probe-discrete", 14, "discrete", 6,
        ("cooperative", "reliable", "lazy", "saboteur", "erratic"), ("team", "solo"),
        {"cooperative": "team", "reliable": "team", "lazy": "solo", "saboteur": "solo",
         "erratic": "solo"}, 0.2,
    ),
}
# A matrix's default horizon: probe episodes run past every step a switch window holds, where a
# detector may act otherwise (one that reads labels only late in an episode)
HORIZON = Matrix.model_fields["horizon"].default
MIN_HORIZON = 8  # room for a switch in the middle half, with cut points either side of it
EPISODES = 8  # per synthetic training set, and fit or fresh episodes generalisation compares
FRESH_SEED = 0  # synthetic_set's seed for fresh episodes: synthetic_splits draws 2s + 1, 2s + 2
PEAK_WINDOW = 3  # a score peak up to this many steps after a switch is at it (a matrix's ±3)
# How much larger a share of fitted-on episodes than of fresh ones may peak at the switch
# before generalisation fails: brief fits of the built-in detectors on synthetic episodes,
# where only memory finds a switch, reach half; a memoriser reaches all.
MEMORISED = 0.75
# a brief fit: the matrix's `training` keys at toy size (window T = 16 < HORIZON, so window
# mode slides)
TRAINING = {"epochs": 1, "batch_size": 8, "lr": 1e-3, "weight_decay": 1e-4,
            "lambda_type": 1.0, "lambda_switch": 2.0, "window": 16}
FORWARD = (1e-6, 0.0)  # (atol, rtol): the same inputs through a full forward twice
STREAM_FULL = (1e-5, 1e-4)  # streaming against the full forward: two computation paths


@dataclass(frozen=True)
class Episode:
    """One probe input: o_t, a^c_{t-1} (row 0 is never given: None at t = 0), true types."""

    obs: np.ndarray  # (H, obs_dim)
    prev: np.ndarray  # (H, A) float or (H,) int
    types: np.ndarray  # (H,) indices into DomainInfo.partner_types
    switch_time: int
    seed: int

    def __len__(self) -> int:
        return len(self.obs)


@dataclass
class ProbeResult:
    probe: str
    status: str  # "pass", "fail" or "n/a"
    deviation: float | None = None  # the largest deviation seen (what the tolerance bounds)
    detail: str = ""

    def line(self) -> str:
        dev = "" if self.deviation is None else f" (largest deviation {self.deviation:.3g})"
        return f"{self.probe}: {self.status}{dev}{': ' + self.detail if self.detail else ''}"


# --------------------------------------------------------------------------- inputs


def synthetic_set(domain: DomainInfo, n: int, horizon: int = HORIZON, seed: int = 0) -> EpisodeSet:
    """n random episodes of the domain's shapes, each switching once between two types."""
    r = np.random.default_rng(seed)
    obs = r.normal(size=(n, horizon, domain.obs_dim)).astype(np.float32)
    if domain.action_kind == "discrete":
        actions = r.integers(0, domain.action_dim, (n, horizon)).astype(np.int64)
    else:
        actions = r.normal(size=(n, horizon, domain.action_dim)).astype(np.float32)
    k = len(domain.partner_types)
    before = r.integers(0, k, n)
    after = (before + r.integers(1, k, n)) % k
    ts = r.integers(horizon // 4, 3 * horizon // 4 + 1, n).astype(np.int64)
    types = np.where(np.arange(horizon)[None] < ts[:, None], before[:, None], after[:, None])
    names = domain.partner_types
    return EpisodeSet(domain, obs, actions, types.astype(np.int64), ts, ts[:, None],
                      np.arange(n, dtype=np.int64) + 1000 * seed,
                      [f"{names[b]}->{names[a]}" for b, a in zip(before, after, strict=True)])


def synthetic_splits(domain: DomainInfo, n: int = EPISODES, horizon: int = HORIZON,
                     seed: int = 0) -> Splits:
    """Training and validation sets from disjoint seeds."""
    return Splits(synthetic_set(domain, n, horizon, 2 * seed + 1),
                  synthetic_set(domain, max(n // 2, 2), horizon, 2 * seed + 2))


def episodes_of(data: EpisodeSet, count: int = 2) -> list[Episode]:
    prev = data.previous_actions()
    return [Episode(data.obs[i], prev[i], data.types[i], int(data.switch_times[i]),
                    int(data.seeds[i])) for i in range(min(count, len(data)))]


def true_truths(det: Detector, episode: Episode) -> list[Truth | None]:
    """What the runner hands `det` at each step of the episode (`truth_at`)."""
    names = det.domain.partner_types
    return [truth_at(det, lambda step: names[int(episode.types[step])], t)
            for t in range(len(episode))]


def stream(det: Detector, episode: Episode, truths: Sequence[Truth | None] | None = None
           ) -> list[DetectorOutput]:
    """One episode fed as the runner feeds it: Truth only to a privileged detector, unless
    `truths` says otherwise. Outputs are kept as returned (a detector that changes an output
    after returning it is caught by the comparisons)."""
    if truths is None:
        truths = true_truths(det, episode)
    det.reset(EpisodeContext(det.domain, len(episode), episode.seed))
    return [det.step(episode.obs[t], None if t == 0 else episode.prev[t], truths[t])
            for t in range(len(episode))]


def perturb(episode: Episode, domain: DomainInfo, cut: int, seed: int) -> Episode:
    """Every input after `cut` changed: observations, partner actions and true types."""
    r = np.random.default_rng(seed)
    obs, prev, types = episode.obs.copy(), episode.prev.copy(), episode.types.copy()
    later = slice(cut + 1, None)
    obs[later] += 3.0 * r.normal(size=obs[later].shape).astype(obs.dtype)
    if domain.action_kind == "discrete":
        prev[later] = (prev[later] + r.integers(1, domain.action_dim, prev[later].shape)) % (
            domain.action_dim)
    else:
        prev[later] += 3.0 * r.normal(size=prev[later].shape).astype(prev.dtype)
    types[later] = (types[later] + 1) % len(domain.partner_types)
    return Episode(obs, prev, types, episode.switch_time, episode.seed)


# --------------------------------------------------------------------------- comparison


@dataclass(frozen=True)
class Deviation:
    value: float = 0.0  # largest absolute difference
    where: str = ""  # "t=12 type_probs"
    over: bool = False  # beyond the tolerance somewhere

    def __or__(self, other: Deviation) -> Deviation:
        worst = max(self, other, key=lambda d: (d.over, d.value))
        return Deviation(max(self.value, other.value), worst.where, self.over or other.over)


def _numeric(value: Any) -> np.ndarray | None:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None


def field_deviation(x: Any, y: Any, where: str, tol: tuple[float, float] = (0.0, 0.0)
                    ) -> Deviation:
    """How far two values of one output field are apart (inf: absent on one side only, or
    of another shape)."""
    if x is None and y is None:
        return Deviation()
    xa, ya = _numeric(x), _numeric(y)
    if x is None or y is None or xa is None or ya is None or xa.shape != ya.shape:
        same = x is not None and y is not None and xa is None and ya is None and x == y
        return Deviation() if same else Deviation(math.inf, where, True)
    if xa.size == 0:
        return Deviation()
    same = (xa == ya) | (np.isnan(xa) & np.isnan(ya))
    diff = np.where(same, 0.0, np.abs(xa - ya))
    diff = np.where(np.isnan(diff), math.inf, diff)
    atol, rtol = tol
    over = bool((diff > atol + rtol * np.abs(np.nan_to_num(ya))).any())
    return Deviation(float(diff.max()), where, over)


def output_fields(out: DetectorOutput) -> dict[str, Any]:
    fields = {"switch_prob": out.switch_prob, "type_probs": out.type_probs,
              "action_pred": out.action_pred, "embedding": out.embedding}
    fields.update({f"internals.{k}": v for k, v in out.internals.items()})
    return fields


def compare_outputs(a: Sequence[DetectorOutput], b: Sequence[DetectorOutput], steps: range,
                    tol: tuple[float, float] = (0.0, 0.0)) -> Deviation:
    total = Deviation()
    for t in steps:
        fa, fb = output_fields(a[t]), output_fields(b[t])
        for name in sorted(set(fa) | set(fb)):
            total = total | field_deviation(fa.get(name), fb.get(name), f"t={t} {name}", tol)
    return total


def head_fields(out: Any, row: int = 0) -> dict[str, Any]:
    """A HeadOutput's fields for one batch row as (T, ...) arrays."""
    fields = {"action": out.action, "type_logits": out.type_logits,
              "switch_logits": out.switch_logits, "embedding": out.embedding}
    fields.update({f"internals.{k}": v for k, v in out.internals.items()})
    return {k: None if v is None else v[row].detach().double().numpy() for k, v in fields.items()}


def compare_heads(a: Any, b: Any, steps: range, label: str,
                  tol: tuple[float, float] = FORWARD) -> Deviation:
    """Two full forwards' fields at the given steps (batch row 0)."""
    fa, fb = head_fields(a), head_fields(b)
    total = Deviation()
    for name in sorted(set(fa) | set(fb)):
        x, y = fa.get(name), fb.get(name)
        for t in steps:
            total = total | field_deviation(None if x is None else x[t],
                                            None if y is None else y[t],
                                            f"{label} t={t} {name}", tol)
    return total


# --------------------------------------------------------------------------- subjects


@dataclass
class Subject:
    """One registered detector in one setting, built fresh as often as a probe needs.

    `state` "untrained": a learned detector with seeded random weights (`init_untrained`);
    "fitted": `fit` on `splits` with the brief `training`. A fit caches its checkpoint under
    `workdir/<tag>`, so building again with the same tag loads instead of training; a
    `fresh_tag()` fit trains. Probes run on `fresh` episodes, which no fit sees.
    """

    registry: Registry
    name: str
    params: dict[str, Any]
    domain: DomainInfo
    state: str
    workdir: Path
    splits: Splits | None = None  # fitted on; default: synthetic episodes of the domain's shapes
    fresh: EpisodeSet | None = None  # probed on (>= 2): drawn as `splits` were, other seeds
    horizon: int | None = None  # of synthetic episodes (given ones keep theirs); None: HORIZON
    backbone: str | None = None  # None: the registered default backbone
    training: dict[str, Any] = field(default_factory=lambda: dict(TRAINING))
    _tags: Iterator[int] = field(default_factory=itertools.count, init=False, repr=False,
                                 compare=False)

    def __post_init__(self) -> None:
        if self.state not in STATES:
            raise ValueError(f"state: expected one of {list(STATES)}; got {self.state!r}")
        if (self.splits is None) != (self.fresh is None):
            raise ValueError("splits and fresh: give both (episodes to fit on, and episodes "
                             "drawn alike that the fit never sees) or neither")
        self.cls = self.registry.get("detector", self.name)
        self.config = self.cls.Config.model_validate(self.params)
        if self.splits is None:
            self.horizon = HORIZON if self.horizon is None else self.horizon
            if self.horizon < MIN_HORIZON:
                raise ValueError(f"horizon: expected at least {MIN_HORIZON} steps; "
                                 f"got {self.horizon}")
            self.splits = synthetic_splits(self.domain, horizon=self.horizon)
            self.fresh = synthetic_set(self.domain, EPISODES, self.horizon, FRESH_SEED)
        self.episodes = episodes_of(self.fresh, 2)

    @property
    def learned(self) -> bool:
        return bool(getattr(self.cls, "learned", False))

    @property
    def privileged(self) -> bool:
        return bool(getattr(self.cls, "privileged", False))

    def context(self, seed: int = 0, tag: str = "a",
                progress: Callable[[str, int, int], None] | None = None) -> FitContext:
        backbone = None
        if self.learned:
            bcls = self.registry.get("backbone",
                                     self.backbone or self.registry.default("backbone"))
            backbone = bcls(bcls.Config(), self.domain)
        ctx = FitContext(seed, dict(self.training), backbone, self.workdir / tag, self.domain)
        if progress is not None:
            ctx.progress = progress
        return ctx

    def build(self, seed: int = 0, tag: str = "a",
              progress: Callable[[str, int, int], None] | None = None) -> Detector:
        det = self.cls(self.config, self.domain)
        ctx = self.context(seed, tag, progress)
        if self.state == "fitted":
            det.fit(self.splits, ctx)
        elif self.learned:
            det.init_untrained(ctx)
        return det

    def fresh_tag(self) -> str:
        """A cache directory no build has used: a fit there trains rather than loading the
        checkpoint most probes share, with whatever state training leaves."""
        return f"fresh-{next(self._tags)}"


# --------------------------------------------------------------------------- probes


def _verdict(probe: str, dev: Deviation) -> ProbeResult:
    if dev.over:
        return ProbeResult(probe, "fail", dev.value, f"at {dev.where}")
    return ProbeResult(probe, "pass", dev.value)


def _replay(pristine: Detector, episode: Episode, truths: Sequence[Truth | None] | None = None
            ) -> list[DetectorOutput]:
    """The episode streamed by a copy of `pristine`, an instance that has streamed nothing:
    copies start alike even where two builds differ or an instance keeps state across
    episodes (determinism's findings, not this probe's)."""
    return stream(copy.deepcopy(pristine), episode, truths)


def _unsteady(probe: str, pristine: Detector, episode: Episode,
              base: Sequence[DetectorOutput]) -> ProbeResult | None:
    """n/a when another copy gives other outputs for the same inputs: then no comparison of
    this probe's can be read, and determinism reports why."""
    dev = compare_outputs(base, _replay(pristine, episode), range(len(episode)))
    if not dev.over:
        return None
    return ProbeResult(probe, "n/a", dev.value, f"the same inputs gave other outputs at "
                       f"{dev.where}: see determinism")


def _model_inputs(det: Any, episodes: Sequence[Episode]) -> tuple[Any, Any, Any]:
    """z, encoded a^c_{t-1} and true types of whole episodes, as a learned model reads them."""
    z, prev = det.encode_episodes(np.stack([e.obs for e in episodes]),
                                  np.stack([e.prev for e in episodes]))
    return z, prev, torch.from_numpy(np.stack([e.types for e in episodes]).astype(np.int64))


TRUE_TYPES = object()  # _forward's default: the true types if the model is privileged


def _context(det: Any, types: Any) -> dict[str, Any]:
    """A privileged model's `context=` (the types its Truth carries); nothing otherwise."""
    if not det.model.privileged:
        return {}
    return {"context": torch.from_numpy(visible_types(types.numpy(), det.truth_delay))}


def _forward(det: Any, episodes: Sequence[Episode], types: Any = TRUE_TYPES) -> Any:
    """The model's full forward in eval mode, given labels `types` (a tensor or None; the
    default: none, and a privileged model's context from the true types)."""
    z, prev, true_types = _model_inputs(det, episodes)
    if types is TRUE_TYPES:
        types = None
    det.model.eval()
    with torch.inference_mode():
        return det.model(z, prev, types, **_context(det, true_types))


def _full(det: Any, episode: Episode) -> Any:
    return det.forward_episodes(episode.obs[None], episode.prev[None], episode.types[None])


def _output_problems(out: Any, domain: DomainInfo, t: int, embed: list[int]) -> list[str]:
    if not isinstance(out, DetectorOutput):
        return [f"t={t}: step returned {type(out).__name__}, not a DetectorOutput"]
    problems = []
    k, a = len(domain.partner_types), domain.action_dim
    score = _numeric(out.switch_prob)
    if score is None or score.shape != () or not np.isfinite(score):
        problems.append(f"t={t}: switch_prob {out.switch_prob!r} is not a finite number")
    probs = _numeric(out.type_probs)
    if probs is None or probs.shape != (k,):
        shape = None if probs is None else probs.shape
        problems.append(f"t={t}: type_probs has shape {shape}; expected ({k},), one per type")
    elif not (np.isfinite(probs).all() and probs.min() >= -SUM_TOLERANCE
            and abs(probs.sum() - 1) <= SUM_TOLERANCE):
        problems.append(f"t={t}: type_probs {probs.round(4).tolist()} is not a distribution")
    if out.action_pred is not None:
        pred = _numeric(out.action_pred)
        if pred is None or pred.shape != (a,) or not np.isfinite(pred).all():
            shape = None if pred is None else pred.shape
            problems.append(f"t={t}: action_pred has shape {shape} or is not finite; "
                            f"expected ({a},)")
        elif domain.action_kind == "discrete" and not (
                pred.min() >= -SUM_TOLERANCE and abs(pred.sum() - 1) <= SUM_TOLERANCE):
            problems.append(f"t={t}: action_pred of a discrete domain is not a distribution")
    if out.embedding is not None:
        emb = _numeric(out.embedding)
        if emb is None or emb.ndim != 1 or not np.isfinite(emb).all():
            problems.append(f"t={t}: embedding is not a finite vector")
        else:
            embed.append(emb.shape[0])
            if len(set(embed)) > 1:
                problems.append(f"t={t}: embedding length changed to {emb.shape[0]}")
    try:
        json.dumps(out.internals)
    except (TypeError, ValueError) as exc:
        problems.append(f"t={t}: internals are not JSON values ({exc})")
    return problems


def _head_problems(det: Any, episodes: Sequence[Episode], domain: DomainInfo) -> list[str]:
    """The full forward as training calls it (train mode, true types, batch of 2)."""
    z, prev, types = _model_inputs(det, episodes)
    b, h = types.shape
    k, a = len(domain.partner_types), domain.action_dim
    det.model.train()
    try:
        with torch.no_grad():
            out = det.model(z, prev, types, **_context(det, types))
    finally:
        det.model.eval()
    expected = {"action": (b, h, a), "type_logits": (b, h, k), "switch_logits": (b, h)}
    problems = [f"model forward: {name} has shape {tuple(getattr(out, name).shape)}; expected "
                f"{shape}" for name, shape in expected.items()
                if tuple(getattr(out, name).shape) != shape]
    if out.embedding is not None and tuple(out.embedding.shape[:2]) != (b, h):
        problems.append(f"model forward: embedding has shape {tuple(out.embedding.shape)}; "
                        f"expected ({b}, {h}, E)")
    for name, value in out.internals.items():
        if tuple(value.shape[:2]) != (b, h):
            problems.append(f"model forward: internals[{name!r}] has shape "
                            f"{tuple(value.shape)}; expected ({b}, {h}, ...)")
    return problems


def probe_shapes(subject: Subject) -> ProbeResult:
    det = subject.build()
    problems: list[str] = []
    embed: list[int] = []
    for t, out in enumerate(stream(det, subject.episodes[0])):
        problems += _output_problems(out, subject.domain, t, embed)
    if subject.learned:
        problems += _head_problems(det, subject.episodes[:2], subject.domain)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        return ProbeResult("shapes", "fail", None, problems[0] + more)
    return ProbeResult("shapes", "pass")


def cut_points(horizon: int) -> list[int]:
    return sorted({max(1, horizon * q // 4) for q in (1, 2, 3)})


def probe_causality(subject: Subject) -> ProbeResult:
    pristine = subject.build()
    episode = subject.episodes[0]
    det = copy.deepcopy(pristine)
    base = stream(det, episode)
    if unsteady := _unsteady("causality", pristine, episode, base):
        return unsteady
    full_base = _full(det, episode) if subject.learned else None
    model_base = _forward(det, [episode]) if subject.learned else None
    dev, responds = Deviation(), False
    for i, cut in enumerate(cut_points(len(episode))):
        changed = perturb(episode, subject.domain, cut, seed=i)
        outs = _replay(pristine, changed)
        dev = dev | compare_outputs(base, outs, range(cut + 1))
        responds |= compare_outputs(base, outs, range(cut + 1, len(episode))).value > 0
        if subject.learned:
            upto = range(cut + 1)
            dev = dev | compare_heads(full_base, _full(det, changed), upto,
                                      f"forward_episodes, cut {cut}:")
            dev = dev | compare_heads(model_base, _forward(det, [changed]), upto,
                                      f"model forward, cut {cut}:")
    if not dev.over and subject.learned and not responds:
        return ProbeResult("causality", "fail", dev.value,
                           "no output changes after any cut: a learned detector that ignores "
                           "its inputs cannot be checked")
    return _verdict("causality", dev)


def probe_label_access(subject: Subject) -> ProbeResult:
    if subject.privileged:
        return ProbeResult("label-access", "n/a", None, "privileged: receives Truth by design")
    pristine = subject.build()
    episode = subject.episodes[0]
    det = copy.deepcopy(pristine)
    base = stream(det, episode)  # unprivileged: no Truth at any step
    if unsteady := _unsteady("label-access", pristine, episode, base):
        return unsteady
    r = np.random.default_rng(7)
    names = subject.domain.partner_types
    random_truths = [Truth(names[int(r.integers(len(names)))], t) for t in range(len(episode))]
    dev = compare_outputs(base, _replay(pristine, episode, random_truths), range(len(episode)))
    if subject.learned:
        k = len(names)
        shape = (1, len(episode))
        random_types = torch.from_numpy(r.integers(0, k, shape).astype(np.int64))
        dev = dev | compare_heads(_forward(det, [episode], None),
                                  _forward(det, [episode], random_types), range(len(episode)),
                                  "eval-mode model forward with random types:", FORWARD)
    return _verdict("label-access", dev)


def probe_stream_vs_full(subject: Subject) -> ProbeResult:
    if not subject.learned:
        return ProbeResult("stream-vs-full", "n/a", None, "not learned: no full forward")
    mode = getattr(subject.config, "mode", "stream")
    if mode != "stream":
        return ProbeResult("stream-vs-full", "n/a", None,
                           f"mode {mode!r} re-runs the model over a window; checked in stream mode")
    discrete = subject.domain.action_kind == "discrete"
    dev = Deviation()
    for episode in subject.episodes:
        # forward_episodes takes no episode seeds: a stochastic detector (BToM's particle
        # filter) runs each episode as if seeded 0, so the stream is seeded 0 too
        episode = replace(episode, seed=0)
        det = subject.build()
        outs = stream(det, episode)
        full = head_fields(_full(det, episode))
        action = torch.from_numpy(full["action"])
        expected = {
            "switch_prob": 1 / (1 + np.exp(-full["switch_logits"])),
            "type_probs": torch.from_numpy(full["type_logits"]).softmax(-1).numpy(),
            "action_pred": (action.softmax(-1) if discrete else action).numpy(),
            "embedding": full["embedding"],
            **{k: v for k, v in full.items() if k.startswith("internals.")},
        }
        for t, out in enumerate(outs):
            got = output_fields(out)
            for name, values in expected.items():
                if values is None or got.get(name) is None:
                    continue  # a field only one side reports
                dev = dev | field_deviation(got[name], values[t], f"t={t} {name}", STREAM_FULL)
    return _verdict("stream-vs-full", dev)


def probe_determinism(subject: Subject) -> ProbeResult:
    builds = "two fits" if subject.state == "fitted" else "two instances"
    first = subject.build(tag=subject.fresh_tag())
    other = subject.build(tag=subject.fresh_tag())
    one, two = subject.episodes[0], subject.episodes[1]
    steps = range(len(one))
    b = stream(other, one)
    dev = compare_outputs(stream(first, one), b, steps)
    if dev.over:
        return ProbeResult("determinism", "fail", dev.value, f"{builds} differ at {dev.where}")
    stream(other, two)
    again = compare_outputs(b, stream(other, one), steps)
    if again.over:
        return ProbeResult("determinism", "fail", again.value,
                           f"an episode's outputs changed after another was streamed, at "
                           f"{again.where}: state kept across episodes?")
    return ProbeResult("determinism", "pass", (dev | again).value,
                       f"{builds} agree, and an episode repeats after another")


def probe_save_load(subject: Subject) -> ProbeResult:
    if not subject.learned:
        return ProbeResult("save-load", "n/a", None, "not learned: nothing to save")
    tag = subject.fresh_tag()
    det = subject.build(tag=tag)
    episode = subject.episodes[0]
    steps = range(len(episode))
    base = stream(det, episode)
    path = subject.workdir / f"{tag}.pt"
    det.save(path)
    other = subject.cls(subject.config, subject.domain)
    other.init_untrained(subject.context(seed=1, tag="c"))  # other weights before the load
    differs = compare_outputs(base, stream(other, episode), steps).value > 0
    other.load(path)
    dev = compare_outputs(base, stream(other, episode), steps)
    if dev.over:
        return ProbeResult("save-load", "fail", dev.value,
                           f"an instance loaded from the save differs at {dev.where}: state "
                           f"kept outside the saved weights?")
    if subject.state == "fitted":  # a second fit from the same cache loads the checkpoint
        trained: list[str] = []
        again = subject.build(tag=tag, progress=lambda stage, done, total: trained.append(stage))
        if trained:
            return ProbeResult("save-load", "fail", None,
                               f"a second fit from the same cache trained again ({trained[0]}): "
                               "its checkpoint was not found (is checkpoint_key stable?)")
        cached = compare_outputs(base, stream(again, episode), steps)
        if cached.over:
            return ProbeResult("save-load", "fail", cached.value,
                               f"a second fit, loading the first one's checkpoint, differs at "
                               f"{cached.where}: state a fit keeps outside its checkpoint?")
        dev = dev | cached
    note = "" if differs else "an instance seeded otherwise already gave the same outputs"
    return ProbeResult("save-load", "pass", dev.value, note)


def peak_share(det: Detector, episodes: Sequence[Episode]) -> float:
    """The share of episodes whose highest score lies at the switch (up to PEAK_WINDOW steps
    after it), above every other step's: what a memoriser gets right on its training
    episodes only."""
    peaks = 0
    for episode in episodes:
        scores = np.array([float(out.switch_prob) for out in stream(det, episode)])
        near = np.zeros(len(scores), dtype=bool)
        near[episode.switch_time:episode.switch_time + PEAK_WINDOW + 1] = True
        peaks += bool(scores[near].max() > scores[~near].max())
    return peaks / len(episodes)


def probe_generalisation(subject: Subject) -> ProbeResult:
    if subject.state != "fitted":
        return ProbeResult("generalisation", "n/a", None, "untrained: fitted on nothing")
    det = subject.build()
    seen = peak_share(det, episodes_of(subject.splits.train, EPISODES))
    fresh = peak_share(det, episodes_of(subject.fresh, EPISODES))
    found = (f"its score peaks at the switch on {seen:.0%} of the episodes it was fitted on "
             f"and {fresh:.0%} of fresh ones")
    if seen - fresh >= MEMORISED:
        return ProbeResult("generalisation", "fail", seen - fresh,
                           f"{found}: it did not generalise (it looks memorised)")
    return ProbeResult("generalisation", "pass", seen - fresh, found)


RUNNERS: dict[str, Callable[[Subject], ProbeResult]] = {
    "shapes": probe_shapes,
    "causality": probe_causality,
    "label-access": probe_label_access,
    "stream-vs-full": probe_stream_vs_full,
    "determinism": probe_determinism,
    "save-load": probe_save_load,
    "generalisation": probe_generalisation,
}


def run_probe(subject: Subject, probe: str) -> ProbeResult:
    """One probe, single-threaded as the runner's workers run; a detector that raises fails
    it with the exception as the detail."""
    if subject.state == "untrained" and not subject.learned:
        return ProbeResult(probe, "n/a", None, "not learned: nothing to train (see fitted)")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return RUNNERS[probe](subject)
    except Exception as exc:  # the detector under test broke: that is the finding
        return ProbeResult(probe, "fail", None, f"raised {type(exc).__name__}: {exc}")
    finally:
        torch.set_num_threads(threads)


def run_probes(subject: Subject, probes: Sequence[str] = PROBES) -> list[ProbeResult]:
    return [run_probe(subject, p) for p in probes]
