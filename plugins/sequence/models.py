"""Sequence heads on backbone features: x_t = [z_t; embed(a^c_{t-1})] -> core -> outputs.

Every head reads the action, type and switch outputs off the same hidden h_t. Each has a
full-sequence forward (training, window mode) and an O(1)-per-step (ring buffer for the
Transformer) streaming step that reproduces the forward exactly.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from mambapy.mamba import Mamba, MambaConfig
from torch import Tensor, nn

from regime import DomainIO, HeadOutput, SequenceModel, linear_scan_loop
from regime.plugins.sequence.scan import selective_scan


class _Heads(SequenceModel):
    """Input embedding and the three outputs, shared by the sequence baselines."""

    def __init__(self, io: DomainIO, d_z: int, d_in: int, d_h: int) -> None:
        super().__init__(io)
        self.d_z = d_z
        self.switch = nn.Linear(d_h, 1)
        self.d_in = d_in

    def inputs(self, z: Tensor, prev: Tensor) -> Tensor:
        return torch.cat([z, self.io.embed_action(prev)], dim=-1)

    def outputs(self, h: Tensor) -> HeadOutput:
        return HeadOutput(
            action=self.io.action(h),
            type_logits=self.io.types(h),
            switch_logits=self.switch(h).squeeze(-1),
            embedding=h,
        )


class GRUHead(_Heads):
    """Stacked GRU (paper: two layers)."""

    def __init__(self, io: DomainIO, d_z: int, hidden: int, layers: int, d_extra: int = 0):
        super().__init__(io, d_z, d_z + io.d_act + d_extra, hidden)
        self.gru = nn.GRU(self.d_in, hidden, layers, batch_first=True)
        self.hidden, self.layers = hidden, layers

    def forward(self, z: Tensor, prev: Tensor, types: Tensor | None = None) -> HeadOutput:
        h, _ = self.gru(self.inputs(z, prev))
        return self.outputs(h)

    def init_state(self) -> Tensor:
        return torch.zeros(self.layers, 1, self.hidden)

    def step(self, state, z, prev, context_t=None):
        h, state = self.gru(self.inputs(z, prev)[:, None], state)
        return self.outputs(h[:, 0]), state


class ContextGRUHead(GRUHead):
    """GRU that also reads a context type (privileged Context-Conditioned control): the type
    its Truth carries (the episode's initial type by default), never the per-step label."""

    privileged = True

    def __init__(self, io: DomainIO, d_z: int, hidden: int, layers: int, d_type: int):
        super().__init__(io, d_z, hidden, layers, d_extra=d_type)
        self.type_embed = nn.Embedding(len(io.domain.partner_types), d_type)

    def inputs_with_context(self, z: Tensor, prev: Tensor, context: Tensor) -> Tensor:
        return torch.cat([self.inputs(z, prev), self.type_embed(context)], dim=-1)

    def forward(self, z: Tensor, prev: Tensor, types: Tensor | None = None,
                context: Tensor | None = None) -> HeadOutput:
        if context is None:
            raise ValueError("context-conditioned needs its context types")
        h, _ = self.gru(self.inputs_with_context(z, prev, context))
        return self.outputs(h)

    def step(self, state, z, prev, context_t=None):
        h, state = self.gru(self.inputs_with_context(z, prev, context_t)[:, None], state)
        return self.outputs(h[:, 0]), state


class _Block(nn.Module):
    """Pre-LayerNorm Transformer block; attention over the last `window` steps with a learned
    bias per head and lag (relative positions: the same at any t, so a block trained on
    T-step windows runs unchanged on a stream)."""

    def __init__(self, d: int, heads: int, ff: int, window: int) -> None:
        super().__init__()
        self.heads = heads
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)
        self.ff = nn.Sequential(nn.Linear(d, ff), nn.GELU(), nn.Linear(ff, d))
        self.lag_bias = nn.Parameter(torch.zeros(heads, window))

    def _split(self, x: Tensor) -> Tensor:  # (B, T, d) -> (B, heads, T, d/heads)
        b, t, d = x.shape
        return x.view(b, t, self.heads, d // self.heads).transpose(1, 2)

    def bias(self, lag: Tensor) -> Tensor:
        """Additive attention mask (heads, ...) for lags t - s; -inf outside [0, window)."""
        window = self.lag_bias.shape[1]
        valid = (lag >= 0) & (lag < window)
        b = self.lag_bias[:, lag.clamp(0, window - 1)]
        return b.masked_fill(~valid, float("-inf"))

    def forward(self, x: Tensor, lag: Tensor) -> Tensor:
        q, k, v = self.qkv(self.ln1(x)).chunk(3, dim=-1)
        a = F.scaled_dot_product_attention(
            self._split(q), self._split(k), self._split(v), attn_mask=self.bias(lag)
        )
        x = x + self.out(a.transpose(1, 2).reshape(x.shape))
        return x + self.ff(self.ln2(x))

    def step(self, x: Tensor, keys: Tensor, values: Tensor, slot: int, idx: Tensor,
             invalid: Tensor) -> Tensor:
        """x (1, d); keys/values (window, d) ring buffers written at `slot`; idx: each slot's
        lag (clamped), invalid: unfilled slots. Plain products: one query is too small for
        SDPA's kernels to pay off."""
        q, k, v = self.qkv(self.ln1(x)).chunk(3, dim=-1)
        keys[slot], values[slot] = k[0], v[0]
        heads, window = self.lag_bias.shape
        dh = x.shape[-1] // heads
        bias = self.lag_bias[:, idx].masked_fill(invalid, float("-inf")).unsqueeze(1)
        kk = keys.view(window, heads, dh).permute(1, 2, 0)  # (heads, dh, window)
        scores = torch.baddbmm(bias, q.view(heads, 1, dh), kk, alpha=dh**-0.5)
        a = torch.bmm(scores.softmax(-1), values.view(window, heads, dh).transpose(0, 1))
        x = x + self.out(a.reshape(x.shape))
        return x + self.ff(self.ln2(x))


class TransformerHead(_Heads):
    """Causal Transformer over the last `window` steps (paper: 4 layers, 4 heads, 64-d)."""

    def __init__(self, io: DomainIO, d_z: int, d: int, layers: int, heads: int, ff: int,
                 window: int) -> None:
        super().__init__(io, d_z, d_z + io.d_act, d)
        self.proj = nn.Linear(self.d_in, d)
        self.blocks = nn.ModuleList([_Block(d, heads, ff, window) for _ in range(layers)])
        self.norm = nn.LayerNorm(d)
        self.d, self.window = d, window

    def forward(self, z: Tensor, prev: Tensor, types: Tensor | None = None) -> HeadOutput:
        t = torch.arange(z.shape[1])
        lag = t[:, None] - t[None, :]
        x = self.proj(self.inputs(z, prev))
        for block in self.blocks:
            x = block(x, lag)
        return self.outputs(self.norm(x))

    def init_state(self) -> dict:
        shape = (len(self.blocks), self.window, self.d)
        return {"t": 0, "keys": torch.zeros(shape), "values": torch.zeros(shape),
                "times": torch.full((self.window,), -(10**9), dtype=torch.long)}

    def step(self, state, z, prev, context_t=None):
        t = state["t"]
        slot = t % self.window
        state["times"][slot] = t
        lag = t - state["times"]  # unfilled slots get a huge lag and are masked
        invalid = lag >= self.window
        idx = lag.clamp(max=self.window - 1)
        x = self.proj(self.inputs(z, prev))
        for i, block in enumerate(self.blocks):
            x = block.step(x, state["keys"][i], state["values"][i], slot, idx, invalid)
        state["t"] = t + 1
        return self.outputs(self.norm(x)), state


class MambaHead(_Heads):
    """A mambapy selective-SSM stack, streamed with its step API; trained with the stepwise
    CPU selective scan of scan.py (`parallel`: mambapy's own parallel scan, the same maths
    with other rounding and 4x slower on CPU; the only one until Mamba's code_version 2)."""

    def __init__(self, io: DomainIO, d_z: int, d: int, layers: int, d_state: int,
                 expand: int, d_conv: int, scan: str = "stepwise") -> None:
        super().__init__(io, d_z, d_z + io.d_act, d)
        self.proj = nn.Linear(self.d_in, d)
        self.cfg = MambaConfig(d_model=d, n_layers=layers, d_state=d_state,
                               expand_factor=expand, d_conv=d_conv, pscan=True)
        self.mamba = Mamba(self.cfg)
        if scan == "stepwise":
            for layer in self.mamba.layers:
                layer.mixer.selective_scan = selective_scan

    def forward(self, z: Tensor, prev: Tensor, types: Tensor | None = None) -> HeadOutput:
        self.cfg.pscan = self.scan is not linear_scan_loop  # the benchmark's naive baseline
        return self.outputs(self.mamba(self.proj(self.inputs(z, prev))))

    def init_state(self) -> list:
        inner = self.cfg.d_inner
        return [(None, torch.zeros(1, inner, self.cfg.d_conv - 1)) for _ in self.mamba.layers]

    def step(self, state, z, prev, context_t=None):
        y, state = self.mamba.step(self.proj(self.inputs(z, prev)), state)
        return self.outputs(y), state
