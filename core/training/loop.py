"""`optimise(...)` is the training loop itself (Adam, the paper's settings); `train_model`
wraps it with the paper's objective L = L_act + lambda_type L_type + lambda_switch L_sw
(+ model extras)."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from regime.core.training.data import SequenceData, batches
from regime.core.training.model import SequenceModel


@contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Run the block on torch's global generator seeded with `seed`, then give the caller's
    state back: module initialisers and dropout draw from the global generator (they take no
    Generator of their own), so this is how a fit's draws come from its seed alone."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def optimise(
    module: nn.Module,
    loss_fn: Callable[[Any], Tensor],
    epoch_batches: Callable[[int], Iterator[Any]],
    training: dict[str, Any],
    progress: Callable[[str, int, int], None],
    stage: str,
    epochs: int | None = None,
    val_fn: Callable[[], float] | None = None,
    epoch_end: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """The training loop: Adam(lr, weight decay) from the matrix's `training` section
    (paper: lr 1e-3, wd 1e-4, 50 epochs), gradient norm clipped at 1. With `val_fn`, the
    weights with the lowest validation loss are kept; `epoch_end(epoch)` runs after each
    epoch (learning curves)."""
    epochs = epochs or int(training.get("epochs", 50))
    params = [p for p in module.parameters() if p.requires_grad]
    lr = float(training.get("lr", 1e-3))
    opt = torch.optim.Adam(params, lr=lr, weight_decay=float(training.get("weight_decay", 1e-4)))
    history: dict[str, Any] = {"train_loss": [], "val_loss": []}
    best, best_state = math.inf, None
    for epoch in range(epochs):
        module.train()
        total, count = 0.0, 0
        for batch in epoch_batches(epoch):
            loss = loss_fn(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            total, count = total + float(loss.detach()), count + 1
        history["train_loss"].append(total / max(count, 1))
        if val_fn is not None:
            module.eval()
            with torch.no_grad():
                val = float(val_fn())
            history["val_loss"].append(val)
            if val < best:
                best, best_state = val, copy.deepcopy(module.state_dict())
        if epoch_end is not None:
            epoch_end(epoch)
        progress(stage, epoch + 1, epochs)
    if best_state is not None:
        module.load_state_dict(best_state)
        history["best_epoch"] = int(np.argmin(history["val_loss"]))
    module.eval()
    return history


def objective(
    model: SequenceModel, batch: dict, training: dict[str, Any], pos_weight: float
) -> tuple[Tensor, dict[str, float]]:
    """L = L_act + lambda_type L_type + lambda_switch L_sw (+ model extras), paper Sec.
    "Training objective"; the switch CE is a weighted binary CE (class balance). Labels reach
    the model only in training; a privileged model gets its context, never the labels."""
    types = batch["types"] if model.training else None
    context = {"context": batch["context"]} if model.privileged else {}
    out = model(batch["z"], batch["prev"], types, **context)
    l_act = model.io.action_loss(out.action, batch["actions"])
    l_type = F.cross_entropy(
        out.type_logits.reshape(-1, out.type_logits.shape[-1]), batch["types"].reshape(-1)
    )
    l_sw = F.binary_cross_entropy_with_logits(
        out.switch_logits,
        batch["switch"],
        pos_weight=torch.tensor(pos_weight, dtype=out.switch_logits.dtype),
    )
    loss = (
        l_act
        + float(training.get("lambda_type", 1.0)) * l_type
        + float(training.get("lambda_switch", 2.0)) * l_sw
    )
    parts = {"act": l_act.item(), "type": l_type.item(), "switch": l_sw.item()}
    for name, value in out.extra_loss.items():
        loss = loss + value
        parts[name] = value.item()
    parts["total"] = loss.item()
    return loss, parts


def train_model(
    model: SequenceModel,
    train: SequenceData,
    val: SequenceData | None,
    training: dict[str, Any],
    seed: int,
    progress: Callable[[str, int, int], None] = lambda s, d, t: None,
    stage: str = "train",
    window: int | None = None,
    pos_weight: float | None = None,
    epochs: int | None = None,
    select_best: bool = False,
    curves: bool = False,
) -> dict[str, Any]:
    """Fit `model` on `train` with the paper's objective; deterministic by `seed` on CPU.
    history["terms"]["train"] holds each epoch's loss terms (the objective's parts: act,
    type, switch, a model's extras, total), averaged over its batches; with `curves`,
    ["val"] holds them on the validation episodes after each epoch (`_TrackedObjective.
    val_terms`: no random number is drawn and nothing of the fitted model changes, so the fit
    is the same)."""
    generator = torch.Generator().manual_seed(seed)  # the batches' draws
    if pos_weight is None:
        pos_weight = _balanced_pos_weight(train)
    batch_size = int(training.get("batch_size", 64))
    fit = _TrackedObjective(model, val, training, pos_weight, batch_size, curves)
    with seeded(seed):  # dropout's draws
        history = optimise(
            model,
            fit.loss,
            lambda epoch: batches(train, batch_size, generator, window),
            training,
            progress,
            stage,
            epochs=epochs,
            val_fn=fit.val_loss if (select_best and val is not None) else None,
            epoch_end=fit.epoch_end,
        )
    history["terms"] = fit.terms
    history["pos_weight"] = pos_weight
    if val is not None:
        model.eval()
        with torch.no_grad():
            history["final_val_loss"] = fit.val_loss()
    return history


def _balanced_pos_weight(train: SequenceData) -> float:
    """n_neg / n_pos over the training switch labels, so the rare switch steps weigh as
    much in the switch CE as the many steps without one."""
    pos = float(train.switch.sum())
    return (train.switch.numel() - pos) / max(pos, 1.0)


def _val_indices(n: int, batch_size: int) -> Iterator[Tensor]:
    """The validation episodes in order, `batch_size` at a time (no shuffling: no draws)."""
    for i in range(0, n, batch_size):
        yield torch.arange(i, min(i + batch_size, n))


class _TrackedObjective:
    """The objective of one fit as `optimise` calls it (loss, validation loss, end of
    epoch), recording each epoch's loss terms on the way for history["terms"]."""

    def __init__(self, model: SequenceModel, val: SequenceData | None,
                 training: dict[str, Any], pos_weight: float, batch_size: int,
                 curves: bool) -> None:
        self.model, self.val, self.training = model, val, training
        self.pos_weight, self.batch_size, self.curves = pos_weight, batch_size, curves
        self.sums: dict[str, list[float]] = {}  # this epoch's batch values of each term
        self.terms: dict[str, list[dict[str, float]]] = {"train": [], "val": []}

    def loss(self, batch: dict) -> Tensor:
        loss, parts = objective(self.model, batch, self.training, self.pos_weight)
        for name, value in parts.items():
            self.sums.setdefault(name, []).append(value)
        return loss

    def epoch_end(self, epoch: int) -> None:
        self.terms["train"].append({name: float(np.mean(v)) for name, v in self.sums.items()})
        self.sums.clear()
        if self.curves and self.val is not None:
            self.terms["val"].append(self.val_terms())

    def val_loss(self) -> float:
        val = self.val
        assert val is not None
        losses = [
            objective(self.model, val.take(index), self.training, self.pos_weight)[0]
            for index in _val_indices(len(val), self.batch_size)
        ]
        return float(torch.stack(losses).mean())

    def val_terms(self) -> dict[str, float]:
        """The training objective's terms on the validation episodes: in training mode (so a
        model's own terms, e.g. UA-ToM's prototype loss, exist) on a copy of the model, so no
        weight or buffer of the model being fitted changes."""
        val = self.val
        assert val is not None
        probe = copy.deepcopy(self.model).train()
        totals: dict[str, float] = {}
        with torch.no_grad():
            for index in _val_indices(len(val), self.batch_size):
                for name, value in objective(probe, val.take(index), self.training,
                                             self.pos_weight)[1].items():
                    totals[name] = totals.get(name, 0.0) + value * len(index)
        return {name: value / len(val) for name, value in totals.items()}
