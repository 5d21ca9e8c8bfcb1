"""Checkpoints (plain, verified state_dicts) and their data keys, and backbone preparation:
a backbone that can be trained implements `fit(episodes, fit)` and `cache_key`; it is fitted
once per (domain, data, seed), cached, and frozen (`prepare_backbone`)."""

from __future__ import annotations

import hashlib
import io
import json
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from regime.core.cache import CacheWarning, read_verified, write_verified
from regime.core.dataset import EpisodeSet
from regime.core.fitting import FitContext
from regime.core.interfaces import Backbone


def data_key(data: EpisodeSet) -> str:
    """The dataset's cache key, or a hash of its arrays for sets built in memory."""
    if data.key:
        return data.key
    h = hashlib.sha256()
    for arr in (data.obs, data.actions, data.types, data.switch_times, data.seeds):
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def save_state(module: nn.Module, path: Path) -> None:
    """A plain state_dict (no pickled objects), written atomically with its content hash."""
    buffer = io.BytesIO()
    torch.save(module.state_dict(), buffer)
    write_verified(path, buffer.getvalue())


def load_state(module: nn.Module, path: Path) -> bool:
    """Load a checkpoint; False (nothing loaded, the module as it was) when it is missing,
    fails its hash, or does not load as this module's plain state_dict: the caller then
    recomputes it. Only the safe loader is ever used (never `weights_only=False`)."""
    data = read_verified(path)
    if data is None:
        return False
    before = {k: v.clone() for k, v in module.state_dict().items()}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # the unpickler's protocol notes
            module.load_state_dict(torch.load(io.BytesIO(data), weights_only=True))
    except Exception as exc:  # any unreadable checkpoint: the same remedy, recompute
        module.load_state_dict(before)  # a failed load may have copied some tensors
        warnings.warn(f"{path}: does not load as a checkpoint ({_load_failure(exc)}); "
                      "recomputing it", CacheWarning, stacklevel=2)
        return False
    return True


def _load_failure(exc: Exception) -> str:
    """Why a checkpoint did not load, without PyTorch's advice to retry with the unsafe
    loader (`weights_only=False` would run whatever the file's pickle says)."""
    text = str(exc)
    if isinstance(exc, pickle.UnpicklingError):
        found = re.search(r"WeightsUnpickler error:\s*(.+?)(?:\n\s*\n|$)", text, re.S)
        detail = f": {found.group(1).strip()}" if found else ""
        return f"it holds more than tensors, which the safe loader refuses{detail}"
    return f"{type(exc).__name__}: {text.strip().splitlines()[0] if text.strip() else ''}"


def save_history(history: dict[str, Any], path: Path) -> None:
    """A fit's history (losses and per-term learning curves) as JSON beside its checkpoint."""
    write_verified(path, json.dumps(history).encode())


def load_history(path: Path) -> dict[str, Any] | None:
    """The history saved beside a checkpoint; None when it is missing or fails its hash."""
    data = read_verified(path)
    return None if data is None else json.loads(data)


def prepare_backbone(backbone: Backbone, data: EpisodeSet, fit: FitContext) -> nn.Module:
    """Fit a trainable backbone once (it caches itself by content) and return it frozen."""
    if not backbone.fitted:
        backbone.fit(data, fit)
    module = backbone.module()
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module
