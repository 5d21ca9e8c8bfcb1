"""Benchmarks that print figures (never timed tests): per-step detector latency at batch 1,
training throughput of the parallel-scan implementation against a per-step loop, and
hyper-parameter sweeps that select on validation episodes only.

Detectors are built untrained: a learned detector implements `init_untrained(fit)`
(regime.core.training.LearnedDetector does), others need no fitting to step.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from regime.core.episode import detector_step, truth_at
from regime.core.factory import make_environment, make_plugin
from regime.core.fitting import FitContext
from regime.core.interfaces import Detector, DomainInfo, EpisodeContext
from regime.core.matrix import Matrix, Training, chosen, resolve_domain
from regime.core.registry import Registry
from regime.core.training import DomainIO, HeadOutput, LearnedDetector, SequenceModel

BUDGET_MS = 50.0  # paper Sec. "Metrics": a 50 ms control loop
FLOOR = "framework-floor"  # latency rows beside the detectors'
REFERENCE = "reference-eager"


def resolve_info(registry: Registry, domain: str | DomainInfo) -> DomainInfo:
    """A domain's DomainInfo without starting its simulator."""
    if isinstance(domain, DomainInfo):
        return domain
    cls = registry.get("domain", domain)
    partners = {p: registry.get("partner", p, domain=domain)()
                for p in registry.names("partner", domain=domain)}
    env = cls(None, partners)
    try:
        return env.info
    finally:
        env.close()


def _default_training() -> dict[str, Any]:
    """A matrix's default training options (its window): benchmarks that name no matrix
    time what a matrix that names none would run."""
    return Training().model_dump()


def _default_backbone(registry: Registry) -> dict[str, Any]:
    return {"name": registry.default("backbone"), "params": {}}


def build_untrained(registry: Registry, name: str, info: DomainInfo, params: dict[str, Any],
                    cache: Path, seed: int = 0, backbone: dict[str, Any] | None = None,
                    training: dict[str, Any] | None = None):
    """A detector with seeded, untrained weights, on `backbone` ({"name", "params"}) and with
    the matrix `training` options (its window); both default to a matrix's defaults."""
    cls = registry.get("detector", name)
    det = cls(cls.Config(**params), info)
    if hasattr(det, "init_untrained"):
        _init_untrained(det, registry, info, cache, seed, backbone, training)
    elif cls.learned:
        raise TypeError(f"{name} is learned but has no init_untrained(fit)")
    return det


def _init_untrained(det: Any, registry: Registry, info: DomainInfo, cache: Path, seed: int,
                    backbone: dict[str, Any] | None, training: dict[str, Any] | None) -> None:
    encoder = make_plugin("backbone", backbone or _default_backbone(registry), registry, info)
    det.init_untrained(FitContext(seed, training or _default_training(), encoder, cache, info))


def _inputs(info: DomainInfo, steps: int, seed: int):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(steps, info.obs_dim)).astype(np.float32)
    if info.action_kind == "discrete":
        actions: list[Any] = [int(a) for a in rng.integers(0, info.action_dim, steps)]
    else:
        actions = list(rng.normal(size=(steps, info.action_dim)).astype(np.float32))
    return obs, actions


class _Episode:
    """One long episode of a timed subject, a chunk of steps at a time (`take`): `warmup`
    untimed steps, then pairs of steps, one timed whole and one inside its networks
    (`_NetworkClock`). A Detector steps as episodes step it (`detector_step`: its step and
    the output check). Times are the thread's CPU time: other processes' load does not count
    (on a quiet machine it is the wall time)."""

    def __init__(self, det: Any, info: DomainInfo, steps: int, warmup: int, seed: int = 0):
        self.det, self.info = det, info
        self.obs, self.actions = _inputs(info, warmup + 2 * steps, seed)
        self.clock = _NetworkClock(det)
        det.reset(EpisodeContext(info, len(self.obs), seed))
        self.t = 0
        for _ in range(warmup):
            self._step()

    def _step(self) -> float:
        t, det = self.t, self.det
        truth = truth_at(det, lambda _: self.info.partner_types[0], t)
        action = None if t == 0 else self.actions[t - 1]
        self.t += 1
        start = time.thread_time()
        if isinstance(det, Detector):
            detector_step(det, self.info, self.obs[t], action, truth, t, 0)
        else:
            det.step(self.obs[t], action, truth)
        return time.thread_time() - start

    def take(self, n: int, networks: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The next n steps' times and, with `networks`, n more steps' network times (ms;
        else zeros)."""
        steps, inside = np.zeros(n), np.zeros(n)
        for i in range(n):
            steps[i] = self._step() * 1e3
            if networks:
                with self.clock:
                    self._step()
                inside[i] = self.clock.seconds * 1e3
        return steps, inside


class _Timed:
    """`target` whose calls, and those of its methods named in `methods`, add their time to
    `clock.seconds`; every other attribute passes through."""

    def __init__(self, target: Any, clock: _NetworkClock, methods: tuple[str, ...] = ()):
        self._target, self._clock, self._methods = target, clock, methods

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        start = time.thread_time()
        try:
            return self._target(*args, **kwargs)
        finally:
            self._clock.seconds += time.thread_time() - start

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._target, name)
        return _Timed(value, self._clock) if name in self._methods else value


class _NetworkClock:
    """Inside the block, the time spent in a subject's networks: a learned detector's
    backbone and its model's calls (forward, step; BToM's per_type and loglik), or the
    reference's net. Everything else a step does is the framework's and the method's own."""

    PARTS = {"model": ("step", "per_type", "loglik"), "backbone_module": (), "net": ()}

    def __init__(self, subject: Any) -> None:
        self.subject = vars(subject)
        self.seconds = 0.0

    def __enter__(self) -> _NetworkClock:
        self.seconds = 0.0
        self.saved = {k: self.subject[k] for k in self.PARTS if self.subject.get(k) is not None}
        for key, value in self.saved.items():
            self.subject[key] = _Timed(value, self, self.PARTS[key])
        return self

    def __exit__(self, *exc: Any) -> None:
        self.subject.update(self.saved)


class _Reference:
    """A throwaway eager model of UA-ToM's size (13 x Linear(276, 276) + tanh): its latency
    in the same rounds tells how loaded the machine is."""

    privileged = False

    def __init__(self) -> None:
        torch.manual_seed(0)
        layers: list[torch.nn.Module] = []
        for _ in range(13):
            layers += [torch.nn.Linear(276, 276), torch.nn.Tanh()]
        self.net = torch.nn.Sequential(torch.nn.LazyLinear(276), *layers).eval()

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.net.parameters())

    def reset(self, context: EpisodeContext) -> None:
        pass

    def step(self, obs, partner_action, truth=None) -> None:
        with torch.inference_mode():
            self.net(torch.from_numpy(obs)[None])


class _NoOpHead(SequenceModel):
    """A head whose step returns fixed outputs of a head's shapes (K types, the action, a
    d_z embedding): what is left of a learned step is the framework's work around it."""

    def __init__(self, io: DomainIO, d_z: int) -> None:
        super().__init__(io)
        domain = io.domain
        self.out = HeadOutput(torch.zeros(1, domain.action_dim),
                              torch.zeros(1, len(domain.partner_types)), torch.zeros(1),
                              torch.zeros(1, d_z))

    def init_state(self) -> None:
        return None

    def step(self, state, z, prev, context_t=None):
        return self.out, state


class _Floor(LearnedDetector):
    """The no-op learned detector: the default backbone and a `_NoOpHead`, stream mode."""

    name = FLOOR

    def build_model(self, domain: DomainInfo, d_z: int) -> SequenceModel:
        return _NoOpHead(DomainIO(domain, 1, 1, 1), d_z)


def latency(
    registry: Registry,
    detector_names: list[str],
    domain_info: str | DomainInfo,
    steps: int = 500,
    warmup: int = 50,
    modes: tuple[str, ...] = ("stream", "window"),
    reference: bool = True,
    params: dict[str, Any] | None = None,
    rounds: int = 20,
) -> list[dict[str, Any]]:
    """Per-step latency at batch 1, one thread, for each detector; learned detectors in each
    of `modes` (stream: one step; window: the paper's re-run over the last T = 50 steps), or
    in `params["mode"]` only. `params` are options of every detector, recorded with each row
    as `options` (the inference table labels such rows apart from the defaults). With
    `reference`, two more rows: the framework's floor (a no-op learned detector) and a
    same-size throwaway eager model (machine load). See `_latency` for the figures."""
    timed = [(name, name, dict(params or {})) for name in detector_names]
    return _latency(registry, timed, resolve_info(registry, domain_info), steps, warmup, modes,
                    reference, rounds=rounds)


def matrix_latency(registry: Registry, matrix: Matrix, steps: int = 500,
                   warmup: int = 50) -> list[dict[str, Any]]:
    """`latency` of each detector entry of `matrix` as the matrix runs it: the entry's params,
    the matrix's backbone and window, its first evaluated domain as its cells resolve it.
    Rows are named by the entry's label; what differs from the defaults is recorded as
    `options`, so the inference table never shows such a row as the default's."""
    entry = next(d for d in matrix.domains if d.evaluate)
    env = make_environment(resolve_domain(matrix, entry, registry), registry)
    try:  # the DomainInfo its cells get: the entry's options and partner types
        info = env.info
    finally:
        env.close()
    backbone = chosen(matrix, "backbone", registry).model_dump()
    training = matrix.training.model_dump()
    setup: dict[str, Any] = {}
    if backbone != _default_backbone(registry):
        setup["backbone"] = backbone["name"] + (
            f"({', '.join(f'{k}={v}' for k, v in sorted(backbone['params'].items()))})"
            if backbone["params"] else "")
    if training["window"] != _default_training()["window"]:
        setup["window"] = training["window"]
    entries = {d.key: d for d in matrix.detectors}  # one row set per label
    timed = [(key, d.name, dict(d.params)) for key, d in entries.items()]
    return _latency(registry, timed, info, steps, warmup, ("stream", "window"), True,
                    backbone, training, setup)


@dataclass
class _Subject:
    """One row being timed: its labels, the built detector (None: `error`), its episode and
    the figures of each round."""

    row: dict[str, Any]
    det: Any = None
    error: str | None = None
    episode: _Episode | None = None
    steps: list[np.ndarray] = field(default_factory=list)  # per round, ms per step
    networks: list[np.ndarray] = field(default_factory=list)
    beside: list[float] = field(default_factory=list)  # the reference's median just before

    def medians(self) -> np.ndarray:
        return np.array([np.median(s) for s in self.steps])


def _subjects(registry: Registry, timed: list[tuple[str, str, dict[str, Any]]],
              info: DomainInfo, modes: tuple[str, ...], reference: bool, cache: Path,
              backbone: dict[str, Any] | None, training: dict[str, Any] | None,
              setup: dict[str, Any] | None) -> list[_Subject]:
    subjects = []
    for label, name, params in timed:
        options = dict(params)
        run_modes = (options.pop("mode"),) if "mode" in options else modes
        shown = {**options, **(setup or {})}
        labelled = {"options": shown} if shown else {}
        has_mode = "mode" in registry.get("detector", name).Config.model_fields
        for mode in run_modes if has_mode else ("stream",):
            subject = _Subject({"detector": label, "mode": mode, **labelled})
            try:  # one broken detector must not hide the rest
                subject.det = build_untrained(registry, name, info,
                                              {**options, "mode": mode} if has_mode else options,
                                              cache, backbone=backbone, training=training)
            except Exception as exc:
                subject.error = repr(exc)
            subjects.append(subject)
    if reference:
        floor = _Floor(None, info)
        _init_untrained(floor, registry, info, cache, 0, backbone, training)
        subjects.append(_Subject({"detector": FLOOR, "mode": "stream"}, floor))
    return subjects


def _latency(registry: Registry, timed: list[tuple[str, str, dict[str, Any]]],
             info: DomainInfo, steps: int, warmup: int, modes: tuple[str, ...],
             reference: bool, backbone: dict[str, Any] | None = None,
             training: dict[str, Any] | None = None,
             setup: dict[str, Any] | None = None, rounds: int = 20) -> list[dict[str, Any]]:
    """Rows for each (label, detector, params) of `timed`; `setup`: non-default backbone or
    window, recorded in every row's `options`. Each row's detector plays one episode, timed in
    `rounds` interleaved rounds of steps // rounds steps each (`_Episode`): the step, and the
    time inside its networks; the reference is timed just before each. mean_ms and p99_ms:
    over all timed steps; median_ms, network_ms, ratio_to_reference (step / the reference's
    step just before), step_to_network and window_speedup (window / stream step): the median
    over rounds of each round's median, so machine load moves both sides of every ratio;
    overhead_ms = median_ms - network_ms."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rounds = max(1, min(rounds, steps))
    per_round = steps // rounds
    try:
        with tempfile.TemporaryDirectory() as tmp:
            subjects = _subjects(registry, timed, info, modes, reference, Path(tmp), backbone,
                                 training, setup)
            ref = _Subject({"detector": REFERENCE, "mode": "stream"}, _Reference())
            everyone = [*subjects, ref] if reference else subjects
            _start_episodes(everyone, ref, info, per_round * rounds, warmup)
            _time_rounds(everyone, ref if reference else None, rounds, per_round)
    finally:
        torch.set_num_threads(threads)
    return _latency_rows(everyone, info, rounds, reference)


def _start_episodes(everyone: list[_Subject], ref: _Subject, info: DomainInfo, length: int,
                    warmup: int) -> None:
    """Each subject's episode with its warm-up steps, before any round is timed; the
    reference's is long enough to be timed beside every row's. A subject that fails here
    becomes an `error` row."""
    for subject in everyone:
        if subject.error is None:
            try:
                subject.episode = _Episode(subject.det, info,
                                           length * (len(everyone) if subject is ref else 1),
                                           warmup)
            except Exception as exc:
                subject.error = repr(exc)


def _time_rounds(everyone: list[_Subject], ref: _Subject | None, rounds: int,
                 per_round: int) -> None:
    """The interleaved rounds: each subject's next `per_round` steps, each just after as
    many of the reference's (`ref`; None: no reference), so machine load moves both."""
    for _ in range(rounds):
        for subject in everyone:
            if subject.error is not None:
                continue
            beside = None if ref is None or subject is ref else np.median(
                ref.episode.take(per_round, networks=False)[0])
            try:
                step, network = subject.episode.take(per_round)
            except Exception as exc:
                subject.error = repr(exc)
                continue
            subject.steps.append(step)
            subject.networks.append(network)
            subject.beside.append(float(np.median(step) if beside is None else beside))


def _latency_rows(everyone: list[_Subject], info: DomainInfo, rounds: int,
                  reference: bool) -> list[dict[str, Any]]:
    """One row per subject: its figures and the ratios to the reference and between a
    detector's window and stream modes, or its error."""
    timed_ok = {(s.row["detector"], s.row["mode"]): s for s in everyone if s.error is None}
    rows = []
    for subject in everyone:
        if subject.error is not None:
            rows.append({**subject.row, "error": subject.error})
            continue
        row = _figures(subject, info, rounds)
        step = subject.medians()
        if reference:
            row["ratio_to_reference"] = round(float(np.median(step / subject.beside)), 3)
        window = timed_ok.get((row["detector"], "window"))
        if row["mode"] == "stream" and window is not None:
            row["window_speedup"] = round(float(np.median(window.medians() / step)), 2)
        rows.append(row)
    return rows


def _figures(subject: _Subject, info: DomainInfo, rounds: int) -> dict[str, Any]:
    det, row = subject.det, subject.row
    every = np.concatenate(subject.steps)
    step = subject.medians()
    network = np.array([np.median(n) for n in subject.networks])
    mean = float(every.mean())
    out = {
        **row,
        "timed": (f"each step re-runs the last {det.T} steps" if row["mode"] == "window"
                  else "one step"),
        "params": int(det.parameter_count()),
        "mean_ms": round(mean, 4),
        "p99_ms": round(float(np.percentile(every, 99)), 4),
        "median_ms": round(float(np.median(step)), 4),
        "network_ms": round(float(np.median(network)), 4),
        "overhead_ms": round(float(np.median(step) - np.median(network)), 4),
        "budget_pct": round(100 * mean / BUDGET_MS, 2),
        "steps": len(every),
        "rounds": rounds,
        "domain": info.name,
    }
    if network.all():
        out["step_to_network"] = round(float(np.median(step / network)), 3)
    return out


def train_throughput(
    registry: Registry,
    detector: str,
    domain: str | DomainInfo | None = None,
    shapes: tuple[tuple[int, int], ...] = ((64, 50), (16, 200)),
    iters: int = 3,
    seed: int = 0,
    params: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Training windows per CPU second (forward + backward + Adam step, one thread) with the
    model's scan and with the naive per-step loop (`linear_scan_loop`), in the same run, for
    each (batch, window): T = 50 windows (window mode) and whole 200-step episodes (stream
    mode). `params`: the detector's options."""
    return [_throughput(registry, detector, domain, b, w, iters, seed, params or {})
            for b, w in shapes]


def _throughput(registry: Registry, detector: str, domain: str | DomainInfo | None,
                batch: int, window: int, iters: int, seed: int,
                params: dict[str, Any]) -> dict[str, Any]:
    from regime.core.training import linear_scan, linear_scan_loop, objective

    info = DomainInfo(
        "bench", 48, "continuous", 4, ("a", "b", "c", "d"), ("s",), {}, 0.05
    ) if domain is None else resolve_info(registry, domain)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            det = build_untrained(registry, detector, info, params, Path(tmp), seed)
        model = det.model
        gen = torch.Generator().manual_seed(seed)
        z = torch.randn(batch, window, det.backbone.out_dim, generator=gen)
        if info.action_kind == "discrete":
            prev = torch.randint(0, info.action_dim, (batch, window), generator=gen)
            actions = torch.randint(0, info.action_dim, (batch, window), generator=gen)
        else:
            prev = torch.cat([torch.randn(batch, window, info.action_dim, generator=gen),
                              torch.zeros(batch, window, 1)], -1)
            actions = torch.randn(batch, window, info.action_dim, generator=gen)
        types = torch.randint(0, len(info.partner_types), (batch, window), generator=gen)
        data = {"z": z, "prev": prev, "actions": actions, "types": types, "context": types,
                "switch": (torch.rand(batch, window, generator=gen) < 0.05).float()}
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        model.train()
        out: dict[str, Any] = {"detector": detector, "batch": batch, "window": window,
                               "params": int(model.parameter_count())}
        for label, scan in (("scan", linear_scan), ("loop", linear_scan_loop)):
            model.scan = scan
            for i in range(iters + 1):
                if i == 1:
                    start = time.process_time()  # CPU time: others' load does not move it
                loss = objective(model, data, {}, 10.0)[0]
                opt.zero_grad()
                loss.backward()
                opt.step()
            out[f"{label}_windows_per_s"] = round(batch * iters / (time.process_time() - start),
                                                  1)
        model.scan = linear_scan
        model.eval()
        out["speedup"] = round(out["scan_windows_per_s"] / out["loop_windows_per_s"], 2)
        return out
    finally:
        torch.set_num_threads(threads)


def small_run(
    registry: Registry,
    domain: dict[str, Any],
    detectors: list[str],
    train: int = 48,
    val: int = 16,
    test: int = 16,
    epochs: int = 5,
    seed: int = 0,
    tolerance: int = 3,
    cache: Path | None = None,
) -> list[dict[str, Any]]:
    """Fit each detector on a small real episode set through the one pipeline, calibrate
    its threshold on validation episodes and score open-loop test episodes (disjoint seeds):
    fit seconds, validation F1, test switch F1 and hard detection at +-tolerance, and type
    accuracy. `domain` is a resolved domain spec (regime.core.matrix.resolve_domain)."""
    from regime.core.dataset import Splits, generate

    env = make_environment(domain, registry)
    splits = Splits(generate(env, domain, seed, "train", train),
                    generate(env, domain, seed, "val", val))
    held_out = generate(env, domain, seed, "test", test)
    env.close()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for name in detectors:
                rows.append(_small_run_row(registry, name, splits, held_out, epochs, seed,
                                           tolerance, cache or Path(tmp)))
    finally:
        torch.set_num_threads(threads)
    return rows


def _small_run_row(registry: Registry, name: str, splits: Any, held_out: Any, epochs: int,
                   seed: int, tolerance: int, cache: Path) -> dict[str, Any]:
    """One detector of `small_run`: fitted (thread CPU seconds, so others' load does not
    count), calibrated on the validation episodes, scored on the held-out ones."""
    from regime.core.calibration import calibrate, stream_scores
    from regime.core.detection import alarm_onsets, score_episode, switch_f1

    info = splits.train.domain
    cls = registry.get("detector", name)
    params = {"epochs": epochs} if "epochs" in cls.Config.model_fields else {}
    det = cls(cls.Config(**params), info)
    backbone = make_plugin("backbone", _default_backbone(registry), registry, info)
    fit = FitContext(seed, _default_training(), backbone, cache, info)
    start = time.thread_time()
    det.fit(splits, fit)
    fit_s = time.thread_time() - start
    cal = calibrate(det, splits.val, tolerance) if cls.calibrated else {
        "threshold": 0.5, "f1": float("nan")}
    scores = stream_scores(det, held_out)
    alarms = [alarm_onsets(s, cal["threshold"], det.warmup) for s in scores]
    changes = [[int(c) for c in row if c >= 0] for row in held_out.change_times]
    f1 = switch_f1(alarms, changes, tolerance, det.warmup)
    hits = [score_episode(a, int(ts), held_out.horizon, tolerance, det.warmup, ch)
            for a, ts, ch in zip(alarms, held_out.switch_times, changes, strict=True)]
    return {
        "detector": name, "domain": info.name, "params": det.parameter_count(),
        "epochs": epochs, "fit_s": round(fit_s, 1),
        "threshold": round(cal["threshold"], 4), "val_f1": round(cal["f1"], 3),
        "test_f1": round(f1["f1"], 3),
        f"test_detect_pm{tolerance}": round(float(np.mean([h.detected for h in hits])), 3),
        "test_false_alarms": round(float(np.mean([h.false_alarms for h in hits])), 2),
        "type_acc": _type_accuracy(det, held_out),
    }


def _type_accuracy(det, data) -> float | None:
    """Argmax type = true type over all test steps (full forward = streaming, by test)."""
    out = det.forward_episodes(data.obs, data.previous_actions(), data.types)
    if out is None:
        return None
    return round(float((out.type_logits.argmax(-1).numpy() == data.types).mean()), 3)


def sweep(
    registry: Registry,
    matrix: Any,
    domain_label: str,
    detector: str,
    grid: dict[str, list[Any]],
    base: dict[str, Any] | None = None,
    seed: int = 0,
    train: int | None = None,
    val: int | None = None,
    epochs: int | None = None,
) -> list[dict[str, Any]]:
    """A hyper-parameter sweep that sees validation episodes only: for each point of `grid`
    (the product of its values, over `base` params), fit on the matrix domain's training
    episodes, calibrate the threshold on its validation episodes (the runner's rule) and
    report the calibrated validation switch F1, hard detection and false alarms at the
    matrix's calibration tolerance. The row with the highest F1 (first on ties) is marked
    `selected`. No test episode is generated. Checkpoints are cached like the runner's."""
    from itertools import product

    from regime.core.dataset import cache_dir

    splits, training = _sweep_data(registry, matrix, domain_label, seed, train, val, epochs)
    tolerance = matrix.calibration.tolerance
    info, data = splits.train.domain, splits.val
    cls = registry.get("detector", detector)
    chosen_backbone = chosen(matrix, "backbone", registry)
    bcls = registry.get("backbone", chosen_backbone.name)
    changes = [[int(c) for c in row if c >= 0] for row in data.change_times]
    rows = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for values in product(*grid.values()):
            point = dict(zip(grid, values, strict=True))
            det = cls(cls.Config.model_validate({**(base or {}), **point}), info)
            backbone = bcls(bcls.Config.model_validate(chosen_backbone.params), info)
            fit = FitContext(seed, training, backbone, cache_dir() / "checkpoints", info)
            rows.append({**point, **_sweep_figures(det, splits, fit, changes, tolerance)})
    finally:
        torch.set_num_threads(threads)
    best = max(range(len(rows)), key=lambda i: (rows[i]["val_f1"], -i))
    for i, row in enumerate(rows):
        row["selected"] = i == best
    return rows


def _sweep_data(registry: Registry, matrix: Any, domain_label: str, seed: int,
                train: int | None, val: int | None,
                epochs: int | None) -> tuple[Any, dict[str, Any]]:
    """The matrix domain's training and validation episodes of `seed` (no test episode),
    and the matrix's training options with the sweep's overrides."""
    from regime.core.dataset import Splits, generate

    entry = next(d for d in matrix.domains if d.key == domain_label)
    domain = resolve_domain(matrix, entry, registry)
    training = matrix.training.model_dump(mode="json")
    training.update({k: v for k, v in (("train_episodes", train), ("val_episodes", val),
                                       ("epochs", epochs)) if v is not None})
    env = make_environment(domain, registry)
    try:
        splits = Splits(generate(env, domain, seed, "train", training["train_episodes"]),
                        generate(env, domain, seed, "val", training["val_episodes"]))
    finally:
        env.close()
    return splits, training


def _sweep_figures(det: Any, splits: Any, fit: FitContext, changes: list[list[int]],
                   tolerance: int) -> dict[str, Any]:
    """Fit one sweep point (cached like the runner's fits) and score it on the validation
    episodes at the threshold the runner's rule calibrates there."""
    from regime.core.calibration import choose_threshold, stream_scores
    from regime.core.detection import alarm_onsets, score_episode

    data = splits.val
    fit.cache_dir.mkdir(parents=True, exist_ok=True)
    start = time.thread_time()
    det.fit(splits, fit)
    fit_s = time.thread_time() - start
    scores = stream_scores(det, data)
    cal = choose_threshold(scores, changes, det.warmup, tolerance)
    alarms = [alarm_onsets(s, cal["threshold"], det.warmup) for s in scores]
    hits = [score_episode(a, int(ts), data.horizon, tolerance, det.warmup, ch)
            for a, ts, ch in zip(alarms, data.switch_times, changes, strict=True)]
    return {"val_f1": round(cal["f1"], 3), "threshold": round(cal["threshold"], 4),
            f"val_detect_pm{tolerance}": round(float(np.mean([h.detected for h in hits])), 3),
            "val_false_alarms": round(float(np.mean([h.false_alarms for h in hits])), 2),
            "fit_s": round(fit_s, 1)}


def adaptation(
    registry: Registry,
    domain: str,
    detectors: list[str],
    episodes: int = 48,
    seed: int = 0,
    protocol: str | None = None,
) -> list[dict[str, Any]]:
    """What detection does in closed loop: every detector faces the same test episodes of
    `domain` under a matrix's default protocol (200 steps, t_s ~ U[30, 100], every ordered
    transition balanced, the default adapter; `protocol` None: the domain's first), played by
    the runner's episode task (the one episode loop and every metric plugin that applies).
    Detectors must need no fitting or calibration (e.g. no-detect, oracle). Rows: per detector
    the mean of each metric over all episodes (transition "all"), then per transition.
    Episodes are those of a matrix cell with the same domain and `seed`: tune on seeds no
    reported figure uses."""
    from regime.core.matrix import DetectorEntry, DomainEntry, expand
    from regime.core.runner import DEFAULT_THRESHOLD, episode_task

    if protocol is None:
        protocol = getattr(registry.get("domain", domain), "protocols", ("single-switch",))[0]
    matrix = Matrix(name="bench-adaptation", seeds=[seed], episodes_per_seed=episodes,
                    domains=[DomainEntry(name=domain, protocol=protocol)],
                    detectors=[DetectorEntry(name=name) for name in detectors])
    cells = expand(matrix, registry)
    needy = [c.detector for c in cells if "training" in c.spec]
    if needy:
        raise ValueError(f"detectors {needy} need fitting or calibration; bench adaptation "
                         "runs only detectors that need neither")
    rows: list[dict[str, Any]] = []
    for cell in cells:
        played = [episode_task(cell, i, DEFAULT_THRESHOLD, keep_trace=False)
                  for i in range(episodes)]
        groups: dict[str, list[dict[str, float]]] = {"all": []}
        for result in played:
            groups["all"].append(result["metrics"])
            groups.setdefault(result["episode"]["transition"], []).append(result["metrics"])
        for transition, metrics in groups.items():
            names = list(dict.fromkeys(k for m in metrics for k in m))
            row: dict[str, Any] = {"detector": cell.detector, "transition": transition,
                                   "episodes": len(metrics)}
            for name in names:
                values = np.array([m.get(name, np.nan) for m in metrics], dtype=float)
                finite = values[np.isfinite(values)]
                row[name] = round(float(finite.mean()), 4) if len(finite) else None
            rows.append(row)
    return rows


def sample_matrix(matrix: Any, episodes: int, train: int, val: int, epochs: int) -> Any:
    """A matrix at sample scale, to price its work: its first seed, `episodes` test episodes
    per cell, training on `train` / `val` episodes for `epochs` epochs (a detector's own
    `epochs` option stays); every domain, detector and stage as in the matrix."""
    training = matrix.training.model_copy(
        update={"train_episodes": train, "val_episodes": val, "epochs": epochs})
    return matrix.model_copy(update={"name": f"{matrix.name}-sample", "seeds": matrix.seeds[:1],
                                     "episodes_per_seed": episodes, "training": training})


def run_sample(registry: Registry, sample: Any, workers: int = 1, progress: Any = None) -> Any:
    """Run a sample matrix through the runner into a throwaway db and a fresh cache (so no
    fit is a checkpoint-cache hit); returns its RunSummary, whose timings price the work."""
    import os

    import yaml

    from regime.core.runner import run_matrix

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{sample.name}.yaml"
        path.write_text(yaml.safe_dump(sample.model_dump(mode="json"), sort_keys=False))
        previous = os.environ.get("REGIME_CACHE")
        os.environ["REGIME_CACHE"] = str(Path(tmp) / "cache")  # workers inherit it
        try:
            return run_matrix(path, Path(tmp) / "sample.db", workers, registry, progress,
                              command="regime bench matrix (sample)", max_episodes=None)
        finally:
            if previous is None:
                os.environ.pop("REGIME_CACHE", None)
            else:
                os.environ["REGIME_CACHE"] = previous


def domain_floors(registry: Registry, matrix: Any) -> dict[str, float]:
    """Raw simulator steps/s of each domain entry that has a floor (by domain label)."""
    floors: dict[str, float] = {}
    measured: dict[str, float | None] = {}
    for entry in matrix.domains:
        cls = registry.get("domain", entry.name)
        config = cls.Config.model_validate(entry.options)
        key = f"{entry.name}:{config.model_dump_json()}"
        if key not in measured:
            measured[key] = cls.raw_steps_per_s(config)
        if measured[key]:
            floors[entry.key] = float(measured[key])
    return floors
