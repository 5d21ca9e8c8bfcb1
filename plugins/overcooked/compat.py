"""Workarounds for overcooked-ai 1.1.0 (the only release, from 2021); see ENVIRONMENT.md.

Each fault of the package and what this domain does about it:

- Planner caches are pickled into ``site-packages/overcooked_ai_py/data/planners/`` on first
  use, so a read-only install raises PermissionError at the first ``env.step``, and they are
  read back with ``pickle.load`` (also while planning), so anything written into that
  folder runs code. `use_planner_dir` points the package's ``PLANNERS_DIR`` (read as a
  module global by ``data.planners`` and ``planning.planners``) at a cache of ours and
  routes the package's planner reads and writes through `_load_planner` / `_save_planner`:
  each file carries a sha256 regime wrote (regime.core.cache), is read only when its bytes
  match, and then only through an unpickler that admits the planner classes alone. A
  planted or altered file is recomputed, never run. `load_layout` keeps one planner per
  layout per process; a file lock makes parallel workers compute it once.
- The ``Overcooked`` gym wrapper is broken: `make_env` wraps ``OvercookedEnv`` directly and
  hands it the cached planner, so it never recomputes one.
- ``GreedyHumanModel.action`` draws its unstuck moves from the unseeded global
  ``np.random``: only its deterministic task choice (``ml_action``) is used, through
  `greedy_goals`; movement and unsticking are ours, seeded (cook.py).
- ``Action.sample`` calls ``np.random.choice`` on a ragged list and fails: `sample_action`
  draws an index from a seeded Generator instead.
- ``LayoutGenerator`` uses the removed ``np.int``: layouts are loaded by name
  (``OvercookedGridworld.from_layout_name``), never generated.
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import pickle
import threading
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from regime import CacheWarning, cache_dir, read_verified, write_verified

# overcooked_ai_py imports gym 0.26, which prints a deprecation banner; other modules of
# this package import the game through here (Action and Direction are re-exported)
with contextlib.redirect_stderr(io.StringIO()):
    import overcooked_ai_py.data.planners as _data_planners
    import overcooked_ai_py.planning.planners as _planners
    import overcooked_ai_py.static as _static
    from overcooked_ai_py.agents.agent import GreedyHumanModel
    from overcooked_ai_py.mdp.actions import Action
    from overcooked_ai_py.mdp.actions import Direction as Direction  # re-exported
    from overcooked_ai_py.mdp.overcooked_env import OvercookedEnv
    from overcooked_ai_py.mdp.overcooked_mdp import OvercookedGridworld
    from overcooked_ai_py.planning.planners import (
        NO_COUNTERS_PARAMS,
        MediumLevelActionManager,
        MotionPlanner,
    )

_lock = threading.Lock()
_layouts: dict[tuple[str, str], Kitchen] = {}
_planner_dir: Path | None = None
_greedy_models: dict[tuple[int, int], GreedyHumanModel] = {}


def default_planner_dir() -> Path:
    return cache_dir() / "overcooked-planners"


def use_planner_dir(path: str | Path) -> Path:
    """Make the package read and write its planner pickles under `path`."""
    global _planner_dir
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    for module in (_static, _data_planners, _planners):
        module.PLANNERS_DIR = str(path)
    # every planner file the package reads or writes goes through the verified pair
    _planners.load_saved_action_manager = _load_planner
    _planners.load_saved_motion_planner = _load_planner
    MotionPlanner.save_to_file = _save_planner
    MediumLevelActionManager.save_to_file = _save_planner
    _planner_dir = path
    return path


def planner_dir() -> Path:
    """The planner cache in use, set to the default on first call."""
    return _planner_dir if _planner_dir is not None else use_planner_dir(default_planner_dir())


@dataclass(frozen=True)
class Kitchen:
    """A layout with its planners. `mlam` is the package's medium-level action manager (task
    goals, features); `mp` a motion planner that may also target counters, for drops and
    pickups there (the NO_COUNTERS action manager cannot; one with counters takes minutes)."""

    name: str
    mdp: OvercookedGridworld
    mlam: MediumLevelActionManager
    mp: MotionPlanner

    def __deepcopy__(self, memo: dict) -> Kitchen:
        return self  # read-only planning tables: a copied policy (a bench shadow) shares them


def load_layout(name: str) -> Kitchen:
    """A layout and its planners, computed once per machine and loaded once per process.

    The process cache is keyed by planner folder too, so pointing at a new folder rebuilds.
    """
    folder = planner_dir()
    key = (name, str(folder))
    with _lock:
        if key not in _layouts:
            mdp = OvercookedGridworld.from_layout_name(name)
            with open(folder / f"{name}.lock", "w") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)  # one worker computes, the others then load
                with contextlib.redirect_stdout(io.StringIO()):  # the package prints progress
                    mlam = MediumLevelActionManager.from_pickle_or_compute(mdp, NO_COUNTERS_PARAMS)
                    mp = MotionPlanner.from_pickle_or_compute(
                        mdp, mdp.get_counter_locations(), custom_filename=f"{name}_counters_mp.pkl"
                    )
            _layouts[key] = Kitchen(name, mdp, mlam, mp)
        return _layouts[key]


# Every global a planner pickle (protocol 5, as `_save_planner` writes it) refers to.
_PLANNER_GLOBALS = {
    ("builtins", "list"),
    ("collections", "defaultdict"),
    ("numpy", "dtype"),
    ("numpy.core.numeric", "_frombuffer"),
    ("scipy.sparse._csr", "csr_matrix"),
    ("overcooked_ai_py.mdp.overcooked_mdp", "OvercookedGridworld"),
    ("overcooked_ai_py.planning.planners", "JointMotionPlanner"),
    ("overcooked_ai_py.planning.planners", "MediumLevelActionManager"),
    ("overcooked_ai_py.planning.planners", "MotionPlanner"),
    ("overcooked_ai_py.planning.search", "Graph"),
}


class _PlannerUnpickler(pickle.Unpickler):
    """Admits the classes a planner is made of and nothing else (no os.system, no eval)."""

    def find_class(self, module: str, name: str):
        if (module, name) not in _PLANNER_GLOBALS:
            raise pickle.UnpicklingError(f"{module}.{name} is not part of a planner")
        return super().find_class(module, name)


def _load_planner(filename: str):
    """The package's planner loader, made safe: only a file whose bytes match the hash
    regime wrote, through `_PlannerUnpickler`. Anything else is FileNotFoundError, on
    which the package computes the planner (and saves it with `_save_planner`)."""
    path = Path(_planners.PLANNERS_DIR) / filename
    data = read_verified(path)
    if data is None:
        raise FileNotFoundError(path)
    try:
        return _PlannerUnpickler(io.BytesIO(data)).load()
    except Exception as exc:
        warnings.warn(f"{path}: {type(exc).__name__}: {exc}; recomputing it", CacheWarning,
                      stacklevel=2)
        raise FileNotFoundError(path) from exc


def _save_planner(planner, filename: str) -> None:
    """The package's planner writer: the pickle, with its content hash beside it."""
    write_verified(Path(filename), pickle.dumps(planner, protocol=5))


def forget_layouts() -> None:
    """Drop the process cache (the next load reads the pickles, as a new worker would)."""
    with _lock:
        _layouts.clear()
        _greedy_models.clear()


def make_env(kitchen: Kitchen, horizon: int) -> OvercookedEnv:
    """``OvercookedEnv`` over the layout that uses the cached planners (no gym wrapper)."""
    env = OvercookedEnv.from_mdp(kitchen.mdp, horizon=horizon, info_level=0)
    env._mlam = kitchen.mlam
    env._mp = kitchen.mlam.motion_planner
    return env


def greedy_goals(mlam: MediumLevelActionManager, state, index: int) -> list:
    """GreedyHumanModel's motion goals for player `index`: its deterministic task choice."""
    model = _greedy_models.get((id(mlam), index))
    if model is None:
        model = GreedyHumanModel(mlam, auto_unstuck=False)
        model.set_agent_index(index)
        _greedy_models[(id(mlam), index)] = model
    return model.ml_action(state)


def sample_action(probs: np.ndarray, rng: np.random.Generator):
    """A seeded ``Action.sample``: one of Action.ALL_ACTIONS drawn with `probs`."""
    return Action.INDEX_TO_ACTION[int(rng.choice(len(Action.ALL_ACTIONS), p=probs))]
