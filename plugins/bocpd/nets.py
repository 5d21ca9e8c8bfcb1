"""The GRU action predictor whose prediction errors BOCPD watches (paper Sec. "Baselines")."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from regime import DomainIO, HeadOutput, SequenceModel


class GRUPredictor(SequenceModel):
    """x_t = [z_t; embed(a^c_{t-1})] -> stacked GRU -> action, type and switch heads.

    Trained with the shared objective like every learned baseline; BOCPD reads its action
    predictions (for the errors) and its type head, not its switch head. The buffers hold
    the error standardisation fitted on validation episodes, so they travel with the weights.
    """

    def __init__(self, io: DomainIO, d_z: int, hidden: int, layers: int) -> None:
        super().__init__(io)
        self.gru = nn.GRU(d_z + io.d_act, hidden, layers, batch_first=True)
        self.switch = nn.Linear(hidden, 1)
        self.hidden, self.layers = hidden, layers
        self.register_buffer("error_mean", torch.zeros(()))
        self.register_buffer("error_std", torch.ones(()))

    def _outputs(self, h: Tensor) -> HeadOutput:
        return HeadOutput(
            action=self.io.action(h),
            type_logits=self.io.types(h),
            switch_logits=self.switch(h).squeeze(-1),
            embedding=h,
        )

    def forward(self, z: Tensor, prev: Tensor, types: Tensor | None = None) -> HeadOutput:
        h, _ = self.gru(torch.cat([z, self.io.embed_action(prev)], dim=-1))
        return self._outputs(h)

    def init_state(self) -> Tensor:
        return torch.zeros(self.layers, 1, self.hidden)

    def step(self, state, z, prev, context_t=None):
        x = torch.cat([z, self.io.embed_action(prev)], dim=-1)
        h, state = self.gru(x[:, None], state)
        return self._outputs(h[:, 0]), state
