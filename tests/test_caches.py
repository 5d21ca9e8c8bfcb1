"""Caches are verified: an altered dataset or checkpoint is recomputed (with a warning),
never loaded, and nothing planted in the Overcooked planner cache can run code."""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from regime.core.cache import CacheWarning, read_verified, write_verified
from regime.core.dataset import generate
from regime.core.factory import make_environment
from regime.core.registry import load_registry

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_training import domain, fit_gru  # noqa: E402

REGISTRY = load_registry()
DOMAIN = {"name": "overcooked", "label": "overcooked", "horizon": 60, "switch_window": [20, 40],
          "partners": ["erratic", "lazy", "reliable", "saboteur"],
          "transitions": [["lazy", "reliable"], ["reliable", "lazy"]], "protocol": "v1",
          "options": {"layout": "cramped_room"}}


def test_verified_round_trip_and_every_kind_of_tampering(tmp_path):
    path = tmp_path / "x.bin"
    assert read_verified(path) is None  # absent: quietly None
    write_verified(path, b"regime's bytes")
    assert read_verified(path) == b"regime's bytes"
    path.write_bytes(b"someone else's")
    with pytest.warns(CacheWarning, match="content hash mismatch"):
        assert read_verified(path) is None
    (tmp_path / "x.bin.sha256").unlink()
    with pytest.warns(CacheWarning, match="no content hash"):
        assert read_verified(path) is None


def test_an_altered_dataset_is_regenerated(tmp_path, monkeypatch):
    monkeypatch.setenv("REGIME_CACHE", str(tmp_path))
    env = make_environment(DOMAIN, REGISTRY)
    first = generate(env, DOMAIN, 0, "train", 2)
    (path,) = (tmp_path / "datasets").glob("*.npz")
    good = path.read_bytes()
    # a well-formed npz with other numbers: loading it unchecked gives wrong results
    tampered = {k: v for k, v in np.load(path).items()}
    tampered["switch_times"] = tampered["switch_times"] + 7
    np.savez_compressed(path, **tampered)
    assert path.read_bytes() != good
    with pytest.warns(CacheWarning, match="content hash mismatch"):
        again = generate(env, DOMAIN, 0, "train", 2)
    assert np.array_equal(again.switch_times, first.switch_times)
    assert np.array_equal(again.obs, first.obs)
    assert path.read_bytes() == good  # regenerated bit for bit, and verified from now on
    assert np.array_equal(generate(env, DOMAIN, 0, "train", 2).obs, first.obs)


def test_an_altered_checkpoint_is_retrained(tmp_path):
    info = domain()
    trained, _ = fit_gru(info, tmp_path)
    path = Path(trained.checkpoint)
    weights = {k: v.clone() for k, v in trained.model.state_dict().items()}
    torch.save({k: torch.zeros_like(v) for k, v in weights.items()}, path)  # valid, wrong
    with pytest.warns(CacheWarning, match="content hash mismatch"):
        refit, _ = fit_gru(info, tmp_path)
    state = refit.model.state_dict()
    assert all(torch.equal(state[k], weights[k]) for k in weights)  # retrained, not zeros
    assert hashlib.sha256(path.read_bytes()).hexdigest() == \
        (path.parent / (path.name + ".sha256")).read_text().strip()


@pytest.mark.parametrize("content", ["pickled-object", "wrong-shapes"])
def test_a_verified_checkpoint_that_does_not_load_is_retrained(tmp_path, content):
    """Its sha256 matches (regime wrote it), yet it does not load: the warning names the file,
    never passes on PyTorch's advice to load it unsafely, and the fit is redone exactly."""
    info = domain()
    trained, _ = fit_gru(info, tmp_path)
    path = Path(trained.checkpoint)
    weights = {k: v.clone() for k, v in trained.model.state_dict().items()}
    buffer = io.BytesIO()
    if content == "pickled-object":
        torch.save({"weights": weights, "extra": _Planted(tmp_path / "ran")}, buffer)
    else:
        torch.save({k: v[..., :1] for k, v in weights.items()}, buffer)
    write_verified(path, buffer.getvalue())
    with pytest.warns(CacheWarning) as caught:
        refit, _ = fit_gru(info, tmp_path)
    (message,) = [str(w.message) for w in caught if "does not load" in str(w.message)]
    assert message.startswith(f"{path}: does not load as a checkpoint")
    assert message.endswith("recomputing it") and "weights_only" not in message
    assert not (tmp_path / "ran").exists()
    state = refit.model.state_dict()
    assert all(torch.equal(state[k], weights[k]) for k in weights)  # the same fit again
    again, _ = fit_gru(info, tmp_path)  # and the rewritten checkpoint loads from now on
    assert again.fit_cached


class _Planted:
    """Unpickling this writes a file: what a crafted planner cache could do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture
def planner_folder(tmp_path):
    from regime.plugins.overcooked import compat

    previous = compat.planner_dir()
    compat.forget_layouts()
    compat.use_planner_dir(tmp_path / "planners")
    yield tmp_path / "planners"
    compat.use_planner_dir(previous)
    compat.forget_layouts()


def test_a_planted_planner_pickle_never_runs(planner_folder, tmp_path):
    from regime.plugins.overcooked import compat

    marker = tmp_path / "pwned"
    payload = pickle.dumps(_Planted(marker), protocol=5)
    pickle.loads(pickle.dumps(_Planted(tmp_path / "live"), protocol=5))
    assert (tmp_path / "live").exists()  # the payload does run when unpickled plainly
    names = ["cramped_room_am.pkl", "cramped_room_mp.pkl", "cramped_room_counters_mp.pkl"]
    for name in names:  # planted alone (no hash beside it)
        (planner_folder / name).write_bytes(payload)
    with pytest.warns(CacheWarning, match="no content hash"):
        kitchen = compat.load_layout("cramped_room")
    assert not marker.exists()
    game = compat.make_env(kitchen, horizon=5)
    game.step(((0, 0), (0, 0)))
    # planted with a forged hash beside it: the unpickler admits planner classes only
    compat.forget_layouts()
    for name in names:
        (planner_folder / name).write_bytes(payload)
        (planner_folder / (name + ".sha256")).write_text(hashlib.sha256(payload).hexdigest())
    with pytest.warns(CacheWarning, match="system is not part of a planner"):
        again = compat.load_layout("cramped_room")
    assert not marker.exists()
    assert again.mlam.mdp == kitchen.mlam.mdp
    # the package's own entry point reads through the same door
    compat.forget_layouts()
    (planner_folder / "cramped_room_mp.pkl").write_bytes(payload)
    with pytest.warns(CacheWarning):
        compat.MotionPlanner.from_pickle_or_compute(kitchen.mdp, [])
    assert not marker.exists()
    # what regime wrote loads back (no recomputation, no warning)
    compat.forget_layouts()
    assert read_verified(planner_folder / "cramped_room_am.pkl") is not None
    assert compat.load_layout("cramped_room").mlam.mdp == kitchen.mdp
