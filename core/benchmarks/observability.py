"""What a domain lets any detector see of a switch: `regime bench observability`.

On open-loop episodes of a matrix cell (the ego keeps its initial strategy), the domain asks
for every partner action through `Environment.partner_act`; a `PartnerWatch` then records the
acting policy's ActionDistribution and, from each change of type on, that of a shadow: a copy
of the previous type's policy taken at the switch and stepped on the very same views, so it
says what the old type would have done. From these records:

- divergence: per switch, d = the first step (counted from t_s: a^c_{t_s} is seen at t_s + 1,
  so d = 1 means "visible at once") whose mean actions, new vs shadow, differ by more than
  2 noise sd (continuous: the Euclidean norm of the difference in units of the larger noise
  sd per component, a deterministic component counting when it differs at all; discrete:
  total variation >= 0.5), and the step at which the log-likelihood ratio of the observed
  actions, new vs old, passes log 100 (the ideal observer's evidence);
- pseudo-switches: steps inside a segment where the mean action changes (the domain's
  ActionChange measure) by more than it does at 90% of the true switches;
- the jump rule: the same change measure on the sampled actions, thresholded for one false
  alarm per 200 steps on steps without a switch, scored by the one detection definition
  (core/detection.py) at +-3 and +-5: the simplest detector there is;
- type identifiability: logistic regression and a random forest on the last w steps of
  [o_t, a^c_{t-1}], accuracy at w = 1, 3, 5, 10 (steps whose window spans a switch left out).

Calibration and classifiers are cross-fitted over two halves of the episodes (each half is
scored by what the other half trained), so every episode is scored and none by what it saw.

The figures carry what they measured (`identity`): the resolved domain spec, its content hash,
the episode key of the cell seed (the runner's, so the episodes are that seed's cells' test
episodes) and the code identity of the environment and each partner type, as a cell's spec
names them; a report shows a stored bench beside a matrix's domain only when all of them are
what today's code gives that domain (`regime.results.match_observability`).
"""

from __future__ import annotations

import copy
import math
import warnings
from collections import defaultdict
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from regime.core.detection import onset_mask, score_episode
from regime.core.interfaces import ActionChange, ActionDistribution, PartnerPolicy

# what the bench computes: bump it when a measure changes, so stored benches of the old
# measures turn stale (part of `identity`)
BENCH_VERSION = 1
DIVERGENCE_SD = 2.0  # mean actions this many noise sd apart have diverged
DIVERGENCE_TV = 0.5  # discrete: total variation at which two action distributions diverged
EVIDENCE = math.log(100.0)  # log-likelihood ratio an ideal observer needs
FALSE_ALARM_RATE = 1 / 200  # the jump rule's calibrated false alarms per switch-free step
WITHIN = (1, 2, 3, 5)
TOLERANCES = (3, 5)
WINDOWS = (1, 3, 5, 10)
PSEUDO_QUANTILE = 0.1  # the true switches' change exceeds this threshold 90% of the time
MAX_TRAIN_ROWS = 6000  # classifier rows per fold (a seeded subsample beyond it)


class PartnerWatch:
    """Set as `Environment.partner_watch`: plays each partner action as `act` would, and logs
    the acting policy's distribution beside a shadow of the policy that acted before it."""

    def __init__(self) -> None:
        self.start()

    def start(self) -> None:
        """A new episode: forget the previous one's policies."""
        self.acting: PartnerPolicy | None = None
        self.shadow: PartnerPolicy | None = None
        self.dists: list[ActionDistribution] = []
        self.shadows: list[ActionDistribution | None] = []

    def act(self, policy: PartnerPolicy, view: Any) -> Any:
        if policy is not self.acting:
            # a new type acts: the old one, untouched since its last step, continues as shadow
            self.shadow = copy.deepcopy(self.acting) if self.acting is not None else None
            self.acting = policy
        dist = policy.decide(view)
        action = policy.draw(dist)
        shadow = None
        if self.shadow is not None:
            shadow = self.shadow.decide(view)
            self.shadow.draw(shadow)  # its rng and state move on as a real continuation's
        self.dists.append(dist)
        self.shadows.append(shadow)
        return action


# ----------------------------------------------------------------------------- episodes


@dataclass
class Watched:
    """One open-loop episode as the bench reads it (arrays over t = 0..H-1)."""

    index: int
    transition: str
    switch_time: int
    change_times: tuple[int, ...]
    types: list[str]  # the type acting at t (the one that takes a^c_t)
    segment: np.ndarray  # (H,) the schedule segment of step t
    obs: np.ndarray  # (H, obs_dim) o_t
    actions: np.ndarray  # (H, A) a^c_t (discrete: one-hot)
    mean: np.ndarray  # (H, A) acting distribution (discrete: probabilities)
    sd: np.ndarray  # (H, A) its noise sd (discrete: unused zeros)
    shadow_mean: np.ndarray  # (H, A), NaN where no shadow acts
    shadow_sd: np.ndarray
    phases: list[str | None]
    clip: tuple[float, float] | None = None
    horizon: int = field(init=False)

    def __post_init__(self) -> None:
        self.horizon = len(self.types)


def _watched(index: int, trace: Any, watch: PartnerWatch, discrete: bool,
             n_actions: int) -> Watched:
    schedule, horizon = trace.schedule, trace.horizon
    starts = [start for _, start in schedule.segments]
    segment = np.searchsorted(starts, np.arange(horizon), side="right") - 1

    def rows(dists: Sequence[ActionDistribution | None], what: str) -> np.ndarray:
        out = np.full((horizon, n_actions), np.nan)
        for t, dist in enumerate(dists[:horizon]):
            if dist is None:
                continue
            if discrete:
                out[t] = dist.probs if what == "mean" else 0.0
            else:
                value = dist.mean if what == "mean" else dist.sd
                out[t] = np.zeros(n_actions) if value is None else value
        return out

    actions = trace.partner_actions()
    if discrete:
        actions = np.eye(n_actions)[actions.astype(int)]
    return Watched(
        index=index,
        transition=schedule.transition,
        switch_time=schedule.switch_time,
        change_times=schedule.change_times,
        types=[schedule.type_at(t) for t in range(horizon)],
        segment=segment,
        obs=np.stack([r.obs for r in trace.records[:horizon]]).astype(float),
        actions=np.asarray(actions, dtype=float),
        mean=rows(watch.dists, "mean"),
        sd=rows(watch.dists, "sd"),
        shadow_mean=rows(watch.shadows, "mean"),
        shadow_sd=rows(watch.shadows, "sd"),
        phases=[d.phase for d in watch.dists[:horizon]],
        clip=None if discrete else watch.dists[0].clip,
    )


def episode_key(domain: dict[str, Any], seed: int) -> str:
    """The key of cell seed `seed`'s episodes of a resolved domain spec, as the runner's
    (core/matrix/expansion.py `Cell.episode_key`)."""
    from regime.core.matrix import content_hash

    return content_hash({"domain": domain, "seed": seed})


def identity(registry: Any, domain: dict[str, Any], seed: int) -> dict[str, Any]:
    """What identifies the episodes and code a bench of (domain, seed) measures: the resolved
    domain spec and its content hash, the episode key, and the code of the environment and
    each partner type (class `code_version`, distribution and version) as a cell names it."""
    from regime.core.matrix import content_hash, domain_code

    return {"spec": domain, "domain_hash": content_hash(domain),
            "episode_key": episode_key(domain, seed), "code": domain_code(registry, domain),
            "bench_version": BENCH_VERSION}


_WORKER: dict[str, Any] = {}


def _play(job: tuple[dict[str, Any], int, list[int]]) -> tuple[Any, list[Watched]]:
    """Play open-loop test episodes `indices` of the cell (domain, seed), watched; returns
    the domain's DomainInfo with them."""
    from regime.core.dataset import episode_schedule
    from regime.core.episode import run_episode
    from regime.core.factory import make_environment
    from regime.core.matrix import content_hash
    from regime.core.registry import load_registry
    from regime.core.seeding import derive_seed

    domain, seed, indices = job
    key = episode_key(domain, seed)  # a matrix cell's episode_key
    env_key = content_hash(domain)
    if _WORKER.get("key") != env_key:
        if "env" in _WORKER:
            _WORKER["env"].close()
        _WORKER.update(key=env_key, env=make_environment(domain, load_registry()))
    env = _WORKER["env"]
    watch = PartnerWatch()
    env.partner_watch = watch
    discrete = env.info.action_kind == "discrete"
    played = []
    try:
        for i in indices:
            watch.start()
            schedule = episode_schedule(env, domain, key + "/test", i)
            trace = run_episode(env, schedule, derive_seed(key, "test", i), domain["horizon"],
                                i)
            played.append(_watched(i, trace, watch, discrete, env.info.action_dim))
    finally:
        env.partner_watch = None
    return env.info, played


def release() -> None:
    """Close the environment this process keeps between `_play` calls."""
    if _WORKER.get("env") is not None:
        _WORKER.pop("env").close()
    _WORKER.pop("key", None)


def play(domain: dict[str, Any], seed: int, episodes: int, workers: int = 1
         ) -> tuple[Any, list[Watched]]:
    """The first `episodes` test episodes of cell seed `seed` of a resolved domain spec, open
    loop, in `workers` processes (the same episodes whatever the number), with the domain's
    DomainInfo."""
    chunks = [list(range(episodes))[w::workers] for w in range(workers)]
    jobs = [(domain, seed, chunk) for chunk in chunks if chunk]
    if workers == 1:
        parts = [_play(job) for job in jobs]
        release()
    else:
        import multiprocessing as mp

        from regime.core.runner import exit_with_parent

        with ProcessPoolExecutor(len(jobs), mp_context=mp.get_context("spawn"),
                                 initializer=exit_with_parent) as pool:
            parts = list(pool.map(_play, jobs))
    played = sorted((ep for _, part in parts for ep in part), key=lambda ep: ep.index)
    return parts[0][0], played


def check_observable(registry: Any, domain: dict[str, Any]) -> str | None:
    """Why the domain's partners cannot be watched (one line), or None."""
    blind = [p for p in domain["partners"]
             if not registry.get("partner", p, domain=domain["name"]).observable()]
    if blind:
        return (f"domain {domain['name']!r} does not support observability: partner types "
                f"{blind} do not expose their action distribution (PartnerPolicy.decide)")
    return None


# ----------------------------------------------------------------------------- measures


def change(x: np.ndarray, window: int, discrete: bool) -> np.ndarray:
    """c_t: distance between the mean of x[t-w+1..t] and the mean of x[t-2w+1..t-w] (rows of
    x over time; NaN for t < 2w - 1): Euclidean, or total variation for frequencies."""
    horizon = len(x)
    out = np.full(horizon, np.nan)
    cum = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    t = np.arange(2 * window - 1, horizon)
    recent = (cum[t + 1] - cum[t + 1 - window]) / window
    before = (cum[t + 1 - window] - cum[t + 1 - 2 * window]) / window
    diff = recent - before
    out[t] = 0.5 * np.abs(diff).sum(axis=1) if discrete else np.sqrt((diff**2).sum(axis=1))
    return out


def within_segment(segment: np.ndarray, span: int) -> np.ndarray:
    """(H,) True where steps t-span+1..t all lie in one schedule segment."""
    out = np.zeros(len(segment), dtype=bool)
    if span <= len(segment):
        out[span - 1:] = segment[span - 1:] == segment[: len(segment) - span + 1]
    return out


def _clipped_logpdf(a: np.ndarray, mean: np.ndarray, sd: np.ndarray,
                    clip: tuple[float, float] | None) -> float:
    """log density of a clipped Gaussian action (a point mass at each bound); a deterministic
    component (sd 0) is certain at its clipped mean and impossible elsewhere."""
    from scipy.stats import norm

    lo, hi = clip if clip is not None else (-np.inf, np.inf)
    total = 0.0
    for ai, mi, si in zip(a, mean, sd, strict=True):
        if si <= 0:
            total += 0.0 if abs(ai - np.clip(mi, lo, hi)) < 1e-9 else -np.inf
        elif ai >= hi - 1e-12:
            total += float(norm.logsf(hi, mi, si))
        elif ai <= lo + 1e-12:
            total += float(norm.logcdf(lo, mi, si))
        else:
            total += float(norm.logpdf(ai, mi, si))
    return total


def divergence(ep: Watched, discrete: bool, actions: np.ndarray | None = None
               ) -> tuple[int | None, int | None]:
    """(d, d_evidence) of the scored switch: steps from t_s (1 = visible at once) to the first
    divergence of mean actions and to the log-likelihood ratio passing log 100; None: not
    within the segment."""
    ts = ep.switch_time
    end = next((c for c in ep.change_times if c > ts), ep.horizon)
    d = d_llr = None
    llr = 0.0
    raw = ep.actions if actions is None else actions
    for k in range(ts, end):
        new, old = ep.mean[k], ep.shadow_mean[k]
        if np.isnan(old).any():
            break
        if discrete:
            apart = 0.5 * float(np.abs(new - old).sum()) >= DIVERGENCE_TV
            a = int(np.argmax(raw[k]))
            p_new, p_old = float(new[a]), float(old[a])
            llr += math.inf if p_old <= 0 else math.log(max(p_new, 1e-300) / p_old)
        else:
            sd = np.maximum(ep.sd[k], ep.shadow_sd[k])
            diff = np.abs(new - old)
            if np.any((sd <= 0) & (diff > 1e-9)):
                apart = True
            else:
                z = np.where(sd > 0, diff / np.where(sd > 0, sd, 1.0), 0.0)
                apart = float(np.sqrt((z**2).sum())) > DIVERGENCE_SD
            llr += (_clipped_logpdf(raw[k], new, ep.sd[k], ep.clip)
                    - _clipped_logpdf(raw[k], old, ep.shadow_sd[k], ep.clip))
        if d is None and apart:
            d = k - ts + 1
        if d_llr is None and llr >= EVIDENCE:
            d_llr = k - ts + 1
        if d is not None and d_llr is not None:
            break
    return d, d_llr


def _motion(x: np.ndarray, spec: ActionChange, discrete: bool) -> np.ndarray:
    return x if discrete or spec.components is None else x[:, list(spec.components)]


@dataclass
class Changes:
    """Per episode: the change measure of the mean and of the sampled actions."""

    mean: np.ndarray  # (n, H) c_t of the acting distribution's mean
    sampled: np.ndarray  # (n, H) c_t of the sampled actions
    inside: np.ndarray  # (n, H) bool: the 2w steps of c_t lie in one segment


def changes(episodes: list[Watched], spec: ActionChange, discrete: bool) -> Changes:
    w = spec.window
    mean = np.stack([change(_motion(ep.mean, spec, discrete), w, discrete) for ep in episodes])
    sampled = np.stack([change(_motion(ep.actions, spec, discrete), w, discrete)
                        for ep in episodes])
    inside = np.stack([within_segment(ep.segment, 2 * w) for ep in episodes])
    return Changes(mean, sampled, inside)


def _onsets(mask: np.ndarray) -> np.ndarray:
    before = np.concatenate([np.zeros_like(mask[..., :1]), mask[..., :-1]], axis=-1)
    return mask & ~before


def pseudo_switches(episodes: list[Watched], ch: Changes, window: int
                    ) -> tuple[float, np.ndarray]:
    """(threshold, per-episode counts): onsets of a mean-action change above the level the
    true switches exceed 90% of the time, at steps inside a segment."""
    at_switch = [ch.mean[i, ep.switch_time + window - 1] for i, ep in enumerate(episodes)
                 if ep.switch_time + window - 1 < ep.horizon]
    at_switch = np.asarray([v for v in at_switch if np.isfinite(v)])
    threshold = float(np.quantile(at_switch, PSEUDO_QUANTILE)) if len(at_switch) else np.inf
    above = ch.inside & (np.nan_to_num(ch.mean, nan=-np.inf) > threshold)
    return threshold, _onsets(above)


def _detector_scores(ch: Changes) -> tuple[np.ndarray, np.ndarray]:
    """The jump rule's score at detector step t is c_{t-1} of the sampled actions (a^c_{t-1}
    is the newest action it has seen); eligible: those actions lie in one segment."""
    s = np.full_like(ch.sampled, -np.inf)
    s[:, 1:] = np.nan_to_num(ch.sampled[:, :-1], nan=-np.inf)
    eligible = np.zeros_like(ch.inside)
    eligible[:, 1:] = ch.inside[:, :-1]
    return s, eligible


def calibrate_jump(scores: np.ndarray, eligible: np.ndarray, warmup: int) -> float:
    """The lowest threshold whose alarm onsets on switch-free steps are at most one per
    200 such steps (bisection over the observed scores)."""
    masked = np.where(eligible, scores, -np.inf)
    candidates = np.unique(masked[eligible & np.isfinite(masked)])
    n = max(int(eligible.sum()), 1)

    def rate(tau: float) -> float:
        return float((onset_mask(masked, tau, warmup) & eligible).sum()) / n

    lo, hi = 0, len(candidates) - 1
    if hi < 0 or rate(candidates[hi]) > FALSE_ALARM_RATE:
        return float(np.inf) if hi < 0 else float(np.nextafter(candidates[hi], np.inf))
    while lo < hi:
        mid = (lo + hi) // 2
        if rate(candidates[mid]) <= FALSE_ALARM_RATE:
            hi = mid
        else:
            lo = mid + 1
    return float(candidates[lo])


def folds(episodes: list[Watched]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Two (fit, score) index splits: the first and second half of the episodes, each scored
    by the other (transitions cycle with the index, so each half holds every one)."""
    n = len(episodes)
    first, second = np.arange(n // 2), np.arange(n // 2, n)
    return [(second, first), (first, second)]


def jump_rule(episodes: list[Watched], ch: Changes, window: int) -> dict[str, Any]:
    """Per episode: detected at +-3 / +-5 and false alarms, with cross-fitted thresholds."""
    scores, eligible = _detector_scores(ch)
    warmup = 2 * window
    detected = {k: np.zeros(len(episodes), dtype=bool) for k in TOLERANCES}
    alarms_false = np.zeros(len(episodes))
    thresholds = []
    for fit, scored in folds(episodes):
        tau = calibrate_jump(scores[fit], eligible[fit], warmup)
        thresholds.append(tau)
        onsets = onset_mask(scores[scored], tau, warmup)
        for row, i in enumerate(scored):
            ep = episodes[i]
            alarms = np.flatnonzero(onsets[row]).tolist()
            for k in TOLERANCES:
                det = score_episode(alarms, ep.switch_time, ep.horizon, k, warmup,
                                    ep.change_times)
                detected[k][i] = det.detected
                if k == TOLERANCES[0]:
                    alarms_false[i] = det.false_alarms
    return {"detected": detected, "false_alarms": alarms_false, "thresholds": thresholds}


def _frames(ep: Watched, w: int) -> tuple[np.ndarray, np.ndarray, list[str], list[Any]]:
    """Rows [o_t, a_{t-1}, ..., o_{t-w+1}, a_{t-w}] for the steps t whose actions a_{t-w}..
    a_{t-1} share one segment; labels are the type that took them, phases those of a_{t-1}."""
    previous = np.vstack([np.zeros((1, ep.actions.shape[1])), ep.actions[:-1]])
    frame = np.hstack([ep.obs, previous])  # row t: [o_t, a_{t-1}]
    keep = [t for t in range(w, ep.horizon) if ep.segment[t - w] == ep.segment[t - 1]]
    x = np.stack([frame[t - w + 1:t + 1][::-1].ravel() for t in keep]) if keep else None
    return x, np.array(keep), [ep.types[t - 1] for t in keep], [ep.phases[t - 1] for t in keep]


def window_accuracy(episodes: list[Watched], types: Sequence[str], seed: int
                    ) -> dict[str, Any]:
    """Cross-fitted accuracy of two classifiers at each window, with each scored step's
    episode, label and phase, so any grouping can be read off `correct`."""
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    out: dict[str, Any] = {}
    for w in WINDOWS:
        per_ep = [_frames(ep, w) for ep in episodes]
        result: dict[str, Any] = {"episode": [], "label": [], "phase": [],
                                  "logistic_regression": [], "random_forest": []}
        for fit, scored in folds(episodes):
            x_fit = np.vstack([per_ep[i][0] for i in fit if per_ep[i][0] is not None])
            y_fit = np.array([types.index(y) for i in fit for y in per_ep[i][2]])
            rng = np.random.default_rng([seed, w, len(result["episode"])])
            if len(y_fit) > MAX_TRAIN_ROWS:
                pick = rng.choice(len(y_fit), MAX_TRAIN_ROWS, replace=False)
                x_fit, y_fit = x_fit[pick], y_fit[pick]
            models = {
                "logistic_regression": make_pipeline(StandardScaler(),
                                                     LogisticRegression(max_iter=500)),
                "random_forest": RandomForestClassifier(n_estimators=100, random_state=0,
                                                        n_jobs=1),
            }
            x_test = np.vstack([per_ep[i][0] for i in scored if per_ep[i][0] is not None])
            y_test = np.array([types.index(y) for i in scored for y in per_ep[i][2]])
            for name, model in models.items():
                if len(set(y_fit)) < 2:
                    pred = np.full(len(y_test), y_fit[0] if len(y_fit) else -1)
                else:
                    with warnings.catch_warnings():  # the better of the two is reported
                        warnings.simplefilter("ignore", ConvergenceWarning)
                        pred = model.fit(x_fit, y_fit).predict(x_test)
                result[name] += (pred == y_test).tolist()
            for i in scored:
                result["episode"] += [i] * len(per_ep[i][2])
                result["label"] += per_ep[i][2]
                result["phase"] += per_ep[i][3]
        out[str(w)] = result
    return out


# ----------------------------------------------------------------------------- summary


def _share(values: Sequence[bool]) -> float | None:
    return round(float(np.mean(values)), 4) if len(values) else None


def _within(ds: Sequence[int | None]) -> dict[str, float | None]:
    return {str(k): _share([d is not None and d <= k for d in ds]) for k in WITHIN}


def _accuracy(acc: dict[str, Any], pick: np.ndarray | None = None) -> dict[str, float | None]:
    """The better classifier's accuracy at each window (on the rows `pick` selects)."""
    out = {}
    for w, result in acc.items():
        best = None
        for name in ("logistic_regression", "random_forest"):
            correct = np.asarray(result[name], dtype=bool)
            rows = correct if pick is None else correct[pick(result)]
            if len(rows):
                best = max(best or 0.0, float(rows.mean()))
        out[w] = None if best is None else round(best, 4)
    return out


def summarise(episodes: list[Watched], types: Sequence[str], spec: ActionChange,
              discrete: bool, seed: int) -> dict[str, Any]:
    """Every figure of the bench: overall, per ordered transition and per type."""
    ds = [divergence(ep, discrete) for ep in episodes]
    ch = changes(episodes, spec, discrete)
    pseudo_threshold, pseudo = pseudo_switches(episodes, ch, spec.window)
    jumps = jump_rule(episodes, ch, spec.window)
    acc = window_accuracy(episodes, types, seed)

    def block(idx: list[int]) -> dict[str, Any]:
        return {
            "episodes": len(idx),
            "diverged_within": _within([ds[i][0] for i in idx]),
            "evidence_within": _within([ds[i][1] for i in idx]),
            "pseudo_switches_per_episode": round(float(pseudo[idx].sum()) / len(idx), 4),
            "jump_rule_detection": {str(k): _share(jumps["detected"][k][idx])
                                    for k in TOLERANCES},
            "jump_rule_false_alarms": round(float(jumps["false_alarms"][idx].mean()), 4),
            "window_accuracy": _accuracy(
                acc, lambda r, s=set(idx): np.array([e in s for e in r["episode"]])),
        }

    by_transition: dict[str, list[int]] = defaultdict(list)
    for i, ep in enumerate(episodes):
        by_transition[ep.transition].append(i)
    order = list(dict.fromkeys(ep.transition for ep in episodes))
    type_rows = []
    for name in dict.fromkeys(t for ep in episodes for t in ep.types):
        at = [np.array([t == name for t in ep.types]) for ep in episodes]
        mask = np.stack(at) & ch.inside
        steps = int(mask.sum())
        phases = sorted({p for ep, a in zip(episodes, at, strict=True)
                         for p, here in zip(ep.phases, a, strict=True) if here and p},
                        key=str)
        type_rows.append({
            "type": name,
            "steps": steps,
            "pseudo_switches_per_200_steps": round(200 * float((pseudo & mask).sum())
                                                   / max(steps, 1), 4),
            "action_change_p995": _quantile(ch.sampled[mask], 0.995),
            "mean_change_p995": _quantile(ch.mean[mask], 0.995),
            "window_accuracy": _accuracy(acc, lambda r, n=name: np.array(
                [label == n for label in r["label"]])),
            "phases": {p: _accuracy(acc, lambda r, n=name, p=p: np.array(
                [label == n and phase == p for label, phase in
                 zip(r["label"], r["phase"], strict=True)]))["1"] for p in phases},
        })
    return {
        "overall": block(list(range(len(episodes)))),
        "transitions": [{"transition": t, **block(by_transition[t])} for t in order],
        "types": type_rows,
        "pseudo_threshold": round(pseudo_threshold, 4),
        "jump_thresholds": [round(t, 4) for t in jumps["thresholds"]],
        "median_divergence": _median([d for d, _ in ds]),
        "median_evidence": _median([d for _, d in ds]),
    }


def _quantile(values: np.ndarray, q: float) -> float | None:
    values = values[np.isfinite(values)]
    return round(float(np.quantile(values, q)), 4) if len(values) else None


def _median(ds: Sequence[int | None]) -> float | None:
    """Median steps to divergence, a switch that never diverges counting as infinite."""
    values = [math.inf if d is None else d for d in ds]
    if not values:
        return None
    m = float(np.median(values))
    return None if math.isinf(m) else m


def observability(registry: Any, domain: dict[str, Any], seed: int, episodes: int,
                  workers: int = 1) -> dict[str, Any]:
    """The bench for one resolved domain spec (a matrix entry) on cell seed `seed`."""
    problem = check_observable(registry, domain)
    if problem:
        raise ValueError(problem)
    cls = registry.get("domain", domain["name"])
    info, played = play(domain, seed, episodes, workers)
    discrete = info.action_kind == "discrete"
    figures = summarise(played, list(info.partner_types), cls.action_change, discrete, seed)
    return {"domain": domain["label"], "name": domain["name"], "protocol": domain["protocol"],
            "seed": seed, "episodes": len(played), "horizon": domain["horizon"],
            "action_kind": info.action_kind, "change_window": cls.action_change.window,
            **identity(registry, domain, seed), **figures}


def watched_domains(registry: Any, domain: str | None, protocol: str | None,
                    matrix: Any = None) -> list[dict[str, Any]]:
    """Resolved domain specs to watch: a matrix's evaluated entries (`domain` picks one by
    label), or the domain `domain` as a matrix with its defaults would run it (200 steps,
    t_s ~ U[30, 100], every ordered transition; `protocol` None: the domain's first)."""
    from regime.core.matrix import DomainEntry, Matrix, resolve_domain

    if matrix is not None:
        entries = [d for d in matrix.domains if d.evaluate and domain in (None, d.key)]
        if not entries:
            labels = [d.key for d in matrix.domains if d.evaluate]
            raise ValueError(f"--domain: expected one of {labels}; got {domain!r}")
        return [resolve_domain(matrix, d, registry) for d in entries]
    cls = registry.get("domain", domain)
    protocol = protocol or cls.protocols[0]
    entry = DomainEntry(name=domain, protocol=protocol)
    bare = Matrix(name="bench-observability", seeds=[0], episodes_per_seed=1, domains=[entry],
                  detectors=[{"name": "unused"}])  # resolve_domain reads only the domain
    return [resolve_domain(bare, entry, registry)]
