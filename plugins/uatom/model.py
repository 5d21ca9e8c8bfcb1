"""The UA-ToM head (paper Sec. "UA-ToM Architecture"), one forward for training and window
mode and an O(1) streaming step (ring buffer for attention) that reproduces it.

Per step, with x_t = GELU(W_in [z_t; embed(a^c_{t-1})]) (the paper's z_t):
  Delta_t = softplus(W_D x_t + d)                       selective discretisation
  b_t     = exp(Delta_t * A) * b_{t-1} + Delta_t * (B x_t)   belief (diagonal A < 0)
  c_t     = Attn(Q = W_q b_t, K = V = x_{t-W+1..t})      re-anchoring over the last W steps
  e_t     = ||â^c_{t-1} - a^c_{t-1}||                    evidence, â from [b; c] (causal)
  sim_t   = cos(b_t, m_theta) for each type prototype m_theta
  f_t     = [b_t; c_t; psi(e_t); sim_t]
  h~_t    = MLP(f_t),  g_t = sigmoid(W_g f_t),  h_t = g_t h~_t + (1 - g_t) h_{t-1}
  outputs: type and switch from h_t; action â^c_t from [b_t; c_t]
Because g_t and h~_t do not depend on h_{t-1}, both recurrences (b and h) are diagonal
linear recurrences and train with the chunked `linear_scan`, not a loop over time.
e_t exists from a sequence's second step on (`error_evidence`); at its first step it is 0,
in training windows as at an episode's t = 0.
Training only: prototypes m_theta <- alpha m + (1 - alpha) mean(b_t | theta_t = theta) per
batch from the ground-truth types, a prototype cross-entropy on sim / tau, and the
multi-scale regulariser (an auxiliary readout of h_t predicting causal averages of e over
k in {1, 5, 20}, over the steps where e exists). In eval mode the prototypes are frozen and
types are never read.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from regime import DomainIO, HeadOutput, SequenceModel

SCALES = (1, 5, 20)  # paper Sec. "Prediction-error evidence": k in {1, 5, 20}


def _window_sums(x: Tensor, k: int) -> Tensor:
    """Sum of x over the last k steps (fewer at the start), along dim 1."""
    cs = F.pad(x.cumsum(1), (k, 0))
    return cs[:, k:] - cs[:, : x.shape[1]]


def causal_means(e: Tensor, k: int, evidence: Tensor) -> tuple[Tensor, Tensor]:
    """Mean of e over the steps of the last k where it exists (`evidence`), along dim 1, and
    where at least one such step exists (the only steps a multi-scale target is trained on)."""
    weight = evidence.to(e.dtype)
    count = _window_sums(weight, k)
    return _window_sums(e * weight, k) / count.clamp(min=1), count > 0


def error_evidence(io: DomainIO, prev: Tensor) -> Tensor:
    """Steps of a sequence where e_t exists: a^c_{t-1} is a real action and â^c_{t-1} was made
    inside the sequence. Not its first step: at an episode's t = 0 there is no action, and at a
    training window's start the zero-padded prediction would make e = ||a^c_{t-1}||, an error
    streaming never sees (docs/fidelity.md)."""
    evidence = io.has_action(prev)
    evidence[:, 0] = False
    return evidence


def multiscale_targets(e: Tensor, evidence: Tensor) -> tuple[Tensor, Tensor]:
    """(B, T, len(SCALES)) causal means of e over k in SCALES, and the (B, T) steps where every
    scale has evidence (all but a sequence's first step)."""
    means = [causal_means(e, k, evidence) for k in SCALES]
    return torch.stack([m for m, _ in means], -1), torch.stack([v for _, v in means]).all(0)


class UAToMHead(SequenceModel):
    def __init__(
        self,
        io: DomainIO,
        d_z: int,
        d: int,
        heads: int,
        window: int,
        d_e: int,
        alpha: float,
        tau: float,
        lambda_proto: float,
        lambda_ms: float,
        use_error: bool = True,
        use_attention: bool = True,
        use_ssm: bool = True,
        use_memory: bool = True,
        use_integration: bool = True,
        return_attention: bool = False,
    ) -> None:
        super().__init__(io)
        k = len(io.domain.partner_types)
        self.d, self.heads, self.window, self.k = d, heads, window, k
        self.alpha, self.tau = alpha, tau
        self.lambda_proto, self.lambda_ms = lambda_proto, lambda_ms
        self.use_error, self.use_attention, self.use_ssm = use_error, use_attention, use_ssm
        self.use_memory, self.use_integration = use_memory, use_integration
        self.return_attention = return_attention
        self.proj = nn.Linear(d_z + io.d_act, d)
        self.x_proj = nn.Linear(d, 4 * d)  # [W_D x + d, B x, K, V] in one matrix product
        self.A_log = nn.Parameter(torch.log(torch.linspace(0.05, 2.0, d)))
        with torch.no_grad():  # Delta = softplus(0.4) ~ 0.91 at init (paper: ~0.78 trained)
            self.x_proj.bias[:d].fill_(0.4)
        self.q = nn.Linear(d, d)
        self.attn_out = nn.Linear(d, d)
        self.err_embed = nn.Linear(1, d_e)
        f_dim = 2 * d + d_e + k
        self.fuse = nn.Linear(f_dim, 2 * d)  # [h~ pre-activation, gate pre-activation]
        self.fuse2 = nn.Linear(d, d)
        self.switch = nn.Sequential(
            nn.Linear(d, d // 2), nn.GELU(approximate="tanh"), nn.Linear(d // 2, 1)
        )
        self.ms = nn.Linear(d, len(SCALES))
        self.register_buffer("prototypes", torch.zeros(k, d))
        self.register_buffer("proto_ready", torch.zeros(k))

    # ---------------------------------------------------------------- pieces
    def _inputs(self, z: Tensor, prev: Tensor) -> Tensor:
        return F.gelu(self.proj(torch.cat([z, self.io.embed_action(prev)], dim=-1)),
                      approximate="tanh")

    def _split_x(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        delta_pre, bx, key, value = self.x_proj(x).chunk(4, dim=-1)
        return F.softplus(delta_pre), bx, key, value

    def _heads(self, x: Tensor) -> Tensor:  # (..., T, d) -> (..., heads, T, d/heads)
        shape = x.shape[:-1] + (self.heads, self.d // self.heads)
        return x.reshape(shape).transpose(-2, -3)

    def _attend(self, b: Tensor, key: Tensor, value: Tensor, mask: Tensor | None):
        q, kk, vv = self._heads(self.q(b)), self._heads(key), self._heads(value)
        weights = None
        if self.return_attention:
            scores = q @ kk.transpose(-1, -2) / (q.shape[-1] ** 0.5)
            if mask is not None:
                scores = scores.masked_fill(~mask, float("-inf"))
            weights = scores.softmax(-1)
            c = weights @ vv
        else:
            c = F.scaled_dot_product_attention(q, kk, vv, attn_mask=mask)
        c = c.transpose(-2, -3).reshape(b.shape)
        return self.attn_out(c), weights

    def _similarity(self, b: Tensor, prototypes: Tensor) -> Tensor:
        return F.normalize(b, dim=-1) @ F.normalize(prototypes, dim=-1).T

    def _fuse_inputs(self, b, c, e, sim) -> tuple[Tensor, Tensor]:
        ef = self.err_embed(e.unsqueeze(-1))
        if not self.use_error:
            ef = torch.zeros_like(ef)
        if not self.use_memory:
            sim = torch.zeros_like(sim)
        pre_h, pre_g = self.fuse(torch.cat([b, c, ef, sim], dim=-1)).chunk(2, dim=-1)
        h_tilde = self.fuse2(F.gelu(pre_h, approximate="tanh"))
        gate = torch.sigmoid(pre_g) if self.use_integration else torch.ones_like(pre_g)
        return h_tilde, gate

    def _outputs(self, h, action, internals, extra=None) -> HeadOutput:
        return HeadOutput(
            action=action,
            type_logits=self.io.types(h),
            switch_logits=self.switch(h).squeeze(-1),
            embedding=h,
            extra_loss=extra or {},
            internals=internals,
        )

    # ---------------------------------------------------------------- full sequence
    def forward(self, z: Tensor, prev: Tensor, types: Tensor | None = None) -> HeadOutput:
        x = self._inputs(z, prev)
        delta, bx, key, value = self._split_x(x)
        A = -torch.exp(self.A_log)
        if self.use_ssm:
            b = self.scan(torch.exp(delta * A), delta * bx)
        else:
            b = bx
        steps = x.shape[1]
        if self.use_attention:
            t = torch.arange(steps)
            lag = t[:, None] - t[None, :]
            mask = (lag >= 0) & (lag < self.window)
            c, weights = self._attend(b, key, value, mask)
        else:
            c, weights = torch.zeros_like(b), None
        action = self.io.action(torch.cat([b, c], dim=-1))
        pred_prev = F.pad(action, (0, 0, 1, 0))[:, :-1]
        evidence = error_evidence(self.io, prev)
        e = self.io.action_error(pred_prev, prev) * evidence
        prototypes = self.prototypes.clone()
        sim = self._similarity(b, prototypes)
        extra: dict[str, Tensor] = {}
        if self.training and types is not None:
            self._update_prototypes(b.detach(), types)
            if self.use_memory and self.lambda_proto > 0 and bool(self.proto_ready.all()):
                extra["proto"] = self.lambda_proto * F.cross_entropy(
                    (sim / self.tau).reshape(-1, self.k), types.reshape(-1)
                )
        h_tilde, gate = self._fuse_inputs(b, c, e, sim)
        h = self.scan(1 - gate, gate * h_tilde)
        if self.training and self.use_error and self.lambda_ms > 0:
            target, trained = multiscale_targets(e.detach(), evidence)
            extra["multiscale"] = self.lambda_ms * F.mse_loss(self.ms(h)[trained],
                                                              target[trained])
        b_prev = F.pad(b, (0, 0, 1, 0))[:, :-1]
        internals = {
            "delta": delta.mean(-1),
            "belief_update": (b - b_prev).norm(dim=-1),
            "pred_error": e,
            "gate": gate.mean(-1),
            "proto_sim": sim,
        }
        if weights is not None:
            internals["attention"] = weights.mean(1)  # (B, T, T), averaged over heads
        return self._outputs(h, action, internals, extra)

    @torch.no_grad()
    def _update_prototypes(self, b: Tensor, types: Tensor) -> None:
        """EMA of the belief per ground-truth type (training batches only)."""
        flat_b, flat_t = b.reshape(-1, self.d), types.reshape(-1)
        for theta in range(self.k):
            sel = flat_t == theta
            if not bool(sel.any()):
                continue
            mean = flat_b[sel].mean(0)
            if self.proto_ready[theta] > 0:
                mean = self.alpha * self.prototypes[theta] + (1 - self.alpha) * mean
            self.prototypes[theta] = mean
            self.proto_ready[theta] = 1.0

    # ---------------------------------------------------------------- streaming
    def _versions(self) -> tuple:
        return (self.io.active, *(t._version for t in self.state_dict().values()))

    @torch.no_grad()
    def fused(self) -> dict[str, Tensor]:
        """The step's weights with every linear map that follows another folded into one
        (input embedding, psi(e), attention scale, prototype normalisation), so a step is
        ~40 tensor ops; rebuilt whenever a parameter or buffer changes (training, load)."""
        key = self._versions()
        if getattr(self, "_fused_key", None) == key:
            return self._fused
        d, io = self.d, self.io
        w_in, b_in = self.proj.weight, self.proj.bias
        w_z, w_ia = w_in[:, : -io.d_act], w_in[:, -io.d_act :]
        act_in = io.act_in[io.active]
        f: dict[str, Tensor] = {}
        if io.discrete:  # one row per previous action (incl. "none yet")
            f["in_w"] = w_z.T.contiguous()
            f["in_table"] = act_in.weight @ w_ia.T + b_in
        else:
            f["in_w"] = torch.cat([w_z, w_ia @ act_in.weight], 1).T.contiguous()
            f["in_b"] = b_in + w_ia @ act_in.bias
        f["x_w"], f["x_b"] = self.x_proj.weight.T.contiguous(), self.x_proj.bias.clone()
        f["A"] = -torch.exp(self.A_log)
        scale = (d // self.heads) ** -0.5
        f["q_w"], f["q_b"] = (self.q.weight * scale).T.contiguous(), self.q.bias * scale
        f["o_w"], f["o_b"] = self.attn_out.weight.T.contiguous(), self.attn_out.bias.clone()
        out = io.act_out[io.active]
        f["a_w"], f["a_b"] = out.weight.T.contiguous(), out.bias.clone()
        f["protos"] = F.normalize(self.prototypes, dim=-1).T.contiguous()
        w_f = self.fuse.weight
        d_e = self.err_embed.out_features
        w_bc, w_ef, w_sim = w_f[:, : 2 * d], w_f[:, 2 * d : 2 * d + d_e], w_f[:, 2 * d + d_e :]
        if not self.use_memory:
            w_sim = torch.zeros_like(w_sim)
        f["f_w"] = torch.cat([w_bc, w_sim], 1).T.contiguous()
        f["f_b"] = self.fuse.bias.clone()
        f["f_e"] = torch.zeros(2 * d)
        if self.use_error:
            f["f_b"] += w_ef @ self.err_embed.bias
            f["f_e"] = (w_ef @ self.err_embed.weight)[:, 0]
        f["f2_w"], f["f2_b"] = self.fuse2.weight.T.contiguous(), self.fuse2.bias.clone()
        types, sw1, sw2 = io.type_out[io.active], self.switch[0], self.switch[2]
        f["o1_w"] = torch.cat([types.weight, sw1.weight]).T.contiguous()  # [types; switch]
        f["o1_b"] = torch.cat([types.bias, sw1.bias])
        f["s_w"], f["s_b"] = sw2.weight.T.contiguous(), sw2.bias.clone()
        f["eye"] = torch.eye(io.domain.action_dim)
        self._fused, self._fused_key = f, key
        return f

    def init_state(self) -> dict:
        return {
            "t": 0,
            "b": torch.zeros(1, self.d),
            "h": torch.zeros(1, self.d),
            "action": torch.zeros(1, self.io.domain.action_dim),
            "keys": torch.zeros(self.heads, self.window, self.d // self.heads),
            "values": torch.zeros(self.heads, self.window, self.d // self.heads),
            "mask": torch.full((1, 1, self.window), float("-inf")),  # 0 where a slot is filled
            "w": self.fused(),
        }

    def step(self, state, z, prev, context_t=None):
        """One step with the fused weights; equals `forward` (tests, to 1e-5)."""
        t, f, d, heads = state["t"], state["w"], self.d, self.heads
        k = len(self.io.domain.partner_types)  # the active domain's type head
        if self.io.discrete:
            x = torch.addmm(f["in_table"][prev], z, f["in_w"])
        else:
            x = torch.addmm(f["in_b"], torch.cat([z, prev], 1), f["in_w"])
        x = torch.addmm(f["x_b"], F.gelu(x, approximate="tanh"), f["x_w"])
        delta = F.softplus(x[:, :d])
        bx = x[:, d : 2 * d]
        b_old = state["b"]
        b = torch.addcmul(delta * bx, torch.exp(delta * f["A"]), b_old) if self.use_ssm else bx
        weights = None
        if self.use_attention:  # ring buffers (heads, W, d/heads); unfilled slots masked
            slot, dh = t % self.window, d // heads
            state["keys"][:, slot] = x[0, 2 * d : 3 * d].view(heads, dh)
            state["values"][:, slot] = x[0, 3 * d :].view(heads, dh)
            if t < self.window:
                state["mask"][0, 0, slot] = 0.0
            q = torch.addmm(f["q_b"], b, f["q_w"]).view(heads, 1, dh)
            scores = torch.baddbmm(state["mask"], q, state["keys"].transpose(1, 2))
            weights = scores.softmax(-1)  # (heads, 1, W)
            c = torch.bmm(weights, state["values"]).view(1, d)
            c = torch.addmm(f["o_b"], c, f["o_w"])
        else:
            c = torch.zeros_like(b)
        sim = (b @ f["protos"]) / b.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        bcs = torch.cat([b, c, sim], 1)
        action = torch.addmm(f["a_b"], bcs[:, : 2 * d], f["a_w"])
        if t == 0:
            e = torch.zeros(1)
        elif self.io.discrete:
            e = (state["action"].softmax(-1) - f["eye"][prev]).norm(dim=-1)
        else:
            e = (state["action"] - prev[:, :-1]).norm(dim=-1)
        pre = torch.addcmul(torch.addmm(f["f_b"], bcs, f["f_w"]), f["f_e"], e)
        h_tilde = torch.addmm(f["f2_b"], F.gelu(pre[:, :d], approximate="tanh"), f["f2_w"])
        gate = torch.sigmoid(pre[:, d:]) if self.use_integration else torch.ones_like(h_tilde)
        h = torch.lerp(state["h"], h_tilde, gate)  # g h~ + (1 - g) h_{t-1}
        o1 = torch.addmm(f["o1_b"], h, f["o1_w"])
        switch = torch.addmm(f["s_b"], F.gelu(o1[:, k:], approximate="tanh"), f["s_w"])
        state.update(t=t + 1, b=b, h=h, action=action)
        internals = {
            "delta": delta.sum(-1) * (1.0 / d),  # means (sum * 1/d is cheaper than mean)
            "belief_update": (b - b_old).norm(dim=-1),
            "pred_error": e,
            "gate": gate.sum(-1) * (1.0 / d),
            "proto_sim": sim,
        }
        if weights is not None and self.return_attention:  # oldest to newest of x_{t-n+1..t}
            order = torch.arange(max(t - self.window + 1, 0), t + 1) % self.window
            internals["attention"] = weights.mean(0)[:, order]
        out = HeadOutput(action=action, type_logits=o1[:, :k], switch_logits=switch[:, 0],
                         embedding=h, internals=internals)
        return out, state
