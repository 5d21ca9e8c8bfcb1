"""Speed of the shared-workspace loop against the raw simulator, and across processes.

`run` measures side by side, alternating rounds in one process: (a) the full episode loop,
regime.core.episode.run_episode with both scripted agents, 48-D observation assembly, the
no-detect detector and the belief adapter, its steps timed apart from the episode's reset
(a scene rebuild, reported on its own); (b) raw `TwoRobotPickCube-v1` stepping with random
actions in the same control mode (pd_ee_delta_pos) with its dense reward off (reward_mode
"none"). Both step the unwrapped ManiSkill env, so wrappers cost neither side. Then 1 vs 2
worker processes (spawn), each running whole episodes (reset included), timed from a shared
barrier. The environment comes from the registry, like a matrix cell's (this module imports
nothing of the domain's). Both sides use the domain's quaternion fast path (fastpath.py);
`loop_without_fastpath_steps_per_s` is the loop on ManiSkill's own products, same run.
What detection does in closed loop is `regime bench adaptation`;
`python -m regime.plugins.maniskill.bench separability` says how far one frame tells the
partner's type.
"""

from __future__ import annotations

import multiprocessing as mp
import statistics
import time
from typing import Any

ROUNDS = 3
WARMUP = 20


def _domain_env(registry: Any) -> Any:
    from regime import make_environment

    partners = sorted(registry.names("partner", domain="maniskill"))
    return make_environment({"name": "maniskill", "partners": partners, "options": {}}, registry)


class _Loop:
    """The full loop: one episode of `steps` control steps per call, a switch at steps / 3."""

    def __init__(self) -> None:
        from regime import load_registry, make_plugin

        registry = load_registry()
        self.env = _domain_env(registry)
        self.detector = make_plugin("detector", {"name": "no-detect"}, registry, self.env.info)
        self.adapter = make_plugin("adapter", {"name": "belief"}, registry, self.env.info)
        self.seconds(WARMUP, seed=0)

    def seconds(self, steps: int, seed: int) -> float:
        """Seconds of the steps alone (the episode's reset is timed by `reset_seconds`)."""
        return self.episode(steps, seed) - self.reset_seconds(steps, seed)

    def episode(self, steps: int, seed: int) -> float:
        from regime import run_episode

        start = time.perf_counter()
        run_episode(self.env, self._schedule(steps), seed, steps, 0, self.detector, self.adapter)
        return time.perf_counter() - start

    def reset_seconds(self, steps: int, seed: int) -> float:
        start = time.perf_counter()
        self.env.reset(seed, self._schedule(steps), steps)
        return time.perf_counter() - start

    @staticmethod
    def _schedule(steps: int) -> Any:
        from regime import Schedule

        return Schedule((("helper", 0), ("blocker", max(1, steps // 3))))


class _Raw:
    """TwoRobotPickCube-v1 with random actions, dense reward off, with the domain's
    quaternion fast path (fastpath.py: the same numbers, faster)."""

    def __init__(self) -> None:
        import gymnasium as gym
        import mani_skill.envs  # noqa: F401  (registers ManiSkill's tasks)

        from .fastpath import install

        install()  # the floor steps ManiSkill as the domain does (bit-identical products)
        self.env = gym.make(
            "TwoRobotPickCube-v1",
            obs_mode="state",
            reward_mode="none",
            control_mode="pd_ee_delta_pos",
            sim_backend="cpu",
            render_backend="none",
        ).unwrapped
        self.seconds(WARMUP, seed=0)

    def seconds(self, steps: int, seed: int, clock: Any = time.perf_counter) -> float:
        self.env.reset(seed=seed)
        self.env.action_space.seed(seed)
        actions = [self.env.action_space.sample() for _ in range(steps)]
        start = clock()
        for action in actions:
            self.env.step(action)
        return clock() - start


def raw_steps_per_s(steps: int = 200, rounds: int = ROUNDS) -> float:
    """Median steps per CPU second of the raw simulator alone (the floor of a ManiSkill
    stage; CPU time, so that other processes' load does not move it)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        raw = _Raw()
        seconds = [raw.seconds(steps, seed=r + 1, clock=time.process_time)
                   for r in range(rounds)]
        raw.env.close()
    finally:
        torch.set_num_threads(threads)
    return steps / statistics.median(seconds)


def side_by_side(steps: int = 400, rounds: int = ROUNDS) -> dict[str, float]:
    """Median steps/s of the loop and the raw step over alternating rounds."""
    import torch

    from . import fastpath

    torch.set_num_threads(1)
    loop, raw = _Loop(), _Raw()
    loop_s, raw_s, reset_s, plain_s = [], [], [], []
    for r in range(rounds):
        loop_s.append(loop.seconds(steps, seed=r + 1))
        reset_s.append(loop.reset_seconds(steps, seed=r + 1))
        raw_s.append(raw.seconds(steps, seed=r + 1))
        fastpath.uninstall()  # the same loop on ManiSkill's own quaternion products
        try:
            plain_s.append(loop.seconds(steps, seed=r + 1))
        finally:
            fastpath.install()
    loop.env.close()
    raw.env.close()
    loop_sps = steps / statistics.median(loop_s)
    raw_sps = steps / statistics.median(raw_s)
    reset = statistics.median(reset_s)
    return {
        "loop_steps_per_s": loop_sps,
        "raw_steps_per_s": raw_sps,
        "loop_cost_ratio": raw_sps / loop_sps,  # target <= 1.3
        "episode_reset_s": reset,  # the scene rebuild (Config.fresh_scene)
        "episode_200_steps_per_s": 200 / (200 / loop_sps + reset),  # incl. the reset
        "loop_without_fastpath_steps_per_s": steps / statistics.median(plain_s),
    }


def _worker(steps: int, seed: int, barrier: Any, out: Any) -> None:
    import torch

    torch.set_num_threads(1)
    loop = _Loop()
    barrier.wait()
    start = time.time()
    loop.episode(steps, seed)
    out.put((start, time.time()))
    loop.env.close()


def processes(steps: int = 400, workers: int = 2) -> float:
    """Aggregate loop steps/s of `workers` spawned processes started together."""
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(workers), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(steps, i + 1, barrier, out)) for i in range(workers)]
    for p in procs:
        p.start()
    spans = [out.get(timeout=600) for _ in procs]
    for p in procs:
        p.join()
    wall = max(end for _, end in spans) - min(start for start, _ in spans)
    return workers * steps / wall


def run(steps: int = 400, with_processes: bool = True) -> dict[str, float]:
    figures = side_by_side(steps)
    if with_processes:
        one = processes(steps, 1)
        two = processes(steps, 2)
        figures.update(
            {
                "one_process_steps_per_s": one,
                "two_process_steps_per_s": two,
                "two_process_speedup": two / one,  # target >= 1.8 on 2 cores
            }
        )
    return figures


def separability(episodes: int = 36, horizon: int = 120, seed: int = 0) -> dict[str, float]:
    """How far one frame (o_t, a^c_{t-1}) tells the partner's type: open-loop episodes (the ego
    on its initial strategy, balanced transitions, t_s ~ U[30, 60]), classifiers trained on the
    first two thirds of the episodes, accuracy on the rest (chance: 1 / number of types)."""
    from itertools import permutations

    import numpy as np
    import torch
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from regime import load_registry, rng, run_episode

    torch.set_num_threads(1)
    env = _domain_env(load_registry())
    types = env.info.partner_types
    transitions = list(permutations(types, 2))
    frames, labels = [], []
    for i in range(episodes):
        schedule = env.schedule(rng("separability", seed, i), i, horizon, (30, 60), transitions,
                                "single-switch")
        trace = run_episode(env, schedule, 9000 + 100 * seed + i, horizon)
        prev = [np.zeros(4)] + [np.asarray(r.partner_action) for r in trace.records[1:horizon]]
        frames.append(np.hstack([np.stack([r.obs for r in trace.records[:horizon]]),
                                 np.stack(prev)]))
        labels.append([types.index(r.partner_type) for r in trace.records[:horizon]])
    env.close()
    cut = 2 * episodes // 3
    x_train, x_test = np.concatenate(frames[:cut]), np.concatenate(frames[cut:])
    y_train, y_test = np.concatenate(labels[:cut]), np.concatenate(labels[cut:])
    models = {
        "logistic_regression": make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000)),
        "random_forest": RandomForestClassifier(n_estimators=200, random_state=0, n_jobs=1),
    }
    out = {"chance": 1.0 / len(types)}
    for name, model in models.items():
        out[name] = float(model.fit(x_train, y_train).score(x_test, y_test))
    return out


if __name__ == "__main__":
    import sys

    figures = separability() if sys.argv[1:] == ["separability"] else run()
    for key, value in figures.items():
        print(f"{key}: {value:.3f}")
