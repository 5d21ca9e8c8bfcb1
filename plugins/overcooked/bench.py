"""Figures for the Overcooked domain (printed, never asserted): planner cost on first use and
from the cache, episode-loop steps/s, and soups delivered per partner type.

    python -m regime.plugins.overcooked.bench [--seeds 3] [--horizon 200]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from regime import Schedule, load_registry, make_environment, make_plugin, run_episode
from regime.plugins.overcooked import compat
from regime.plugins.overcooked.env import OvercookedConfig

LAYOUTS = OvercookedConfig.model_fields["layout"].annotation.__args__
PARTNERS = ["reliable", "lazy", "saboteur", "erratic"]


def planner_costs() -> None:
    previous = compat.planner_dir()
    with tempfile.TemporaryDirectory() as folder:
        compat.use_planner_dir(folder)
        for layout in LAYOUTS:
            t0 = time.perf_counter()
            compat.load_layout(layout)
            first = time.perf_counter() - t0
            compat.forget_layouts()
            t0 = time.perf_counter()
            compat.load_layout(layout)
            disk = time.perf_counter() - t0
            t0 = time.perf_counter()
            compat.load_layout(layout)
            memory = time.perf_counter() - t0
            print(f"planners {layout:26s} first use {first:6.2f} s   from disk {disk:6.3f} s   "
                  f"in process {memory * 1e6:6.1f} us")
    compat.use_planner_dir(previous)
    compat.forget_layouts()


def episodes(seeds: int, horizon: int, t_div: int = 40) -> None:
    registry = load_registry()
    for layout in LAYOUTS:
        env = make_environment(
            {"name": "overcooked", "partners": PARTNERS, "options": {"layout": layout}}, registry
        )
        steps, elapsed, rows = 0, 0.0, []
        for partner in PARTNERS:
            schedule = Schedule((("cooperative", 0), (partner, t_div)), scored=1)
            soups = {}
            for method in ("no-detect", "oracle"):
                after = []
                for seed in range(seeds):
                    detector = adapter = None
                    if method == "oracle":
                        detector = make_plugin("detector", {"name": "oracle"}, registry, env.info)
                        adapter = make_plugin("adapter", {"name": "belief"}, registry, env.info)
                    t0 = time.perf_counter()
                    trace = run_episode(env, schedule, seed, horizon, detector=detector,
                                        adapter=adapter)
                    elapsed += time.perf_counter() - t0
                    steps += horizon
                    after.append(np.nansum(trace.signal("soups")[t_div + 1:]))
                soups[method] = float(np.mean(after))
            rows.append(f"{partner}: no-detect {soups['no-detect']:.2f}, "
                        f"oracle {soups['oracle']:.2f}")
        print(f"episodes {layout:26s} {steps / elapsed:7.0f} steps/s; soups after t_div="
              f"{t_div} (mean of {seeds} seeds, horizon {horizon}): " + "; ".join(rows))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--horizon", type=int, default=200)
    args = parser.parse_args()
    planner_costs()
    episodes(args.seeds, args.horizon)


if __name__ == "__main__":
    main()
