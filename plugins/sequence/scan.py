"""Mamba's selective scan for CPU training: one step at a time on a (batch, d_inner, d_state)
state that stays in cache, forward and backward written out, instead of mambapy's parallel
scan over (batch, length, d_inner, d_state) tensors, whose many passes through memory made
Mamba the slowest fit by far (docs/fidelity.md (detectors)).

h_t = exp(delta_t A) * h_{t-1} + (delta_t B_t) * x_t,  y_t = h_t C_t + D x_t

with each step's operations in the order of mambapy's own streaming step (`ssm_step`), so a
trained model streams what it was trained on.
"""

from __future__ import annotations

import torch
from torch import Tensor


class _Scan(torch.autograd.Function):
    """y_t = h_t C_t over a sequence (without the D x_t skip term)."""

    @staticmethod
    def forward(ctx, x: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor) -> Tensor:
        batch, steps, inner = x.shape
        # time-major copies: every step reads contiguous slices
        xs, ds, bs, cs = (v.transpose(0, 1).contiguous() for v in (x, delta, B, C))
        hs = x.new_empty(steps, batch, inner, A.shape[1])
        ys = x.new_empty(steps, batch, inner)
        h = x.new_zeros(batch, inner, A.shape[1])
        for t in range(steps):
            delta_a = torch.exp(ds[t].unsqueeze(-1) * A)
            bx = (ds[t].unsqueeze(-1) * bs[t].unsqueeze(1)) * xs[t].unsqueeze(-1)
            h = delta_a * h + bx
            hs[t] = h
            ys[t] = (h @ cs[t].unsqueeze(-1)).squeeze(-1)
        ctx.save_for_backward(xs, ds, A, bs, cs, hs)
        return ys.transpose(0, 1)

    @staticmethod
    def backward(ctx, grad_y: Tensor) -> tuple[Tensor, ...]:
        xs, ds, A, bs, cs, hs = ctx.saved_tensors
        gys = grad_y.transpose(0, 1).contiguous()
        gx, gd = torch.empty_like(xs), torch.empty_like(ds)
        gb, gc = torch.empty_like(bs), torch.empty_like(cs)
        ga = torch.zeros_like(A)
        gh = torch.zeros_like(hs[0])  # dL/dh_t from the steps after t
        for t in range(len(xs) - 1, -1, -1):
            gc[t] = (gys[t].unsqueeze(1) @ hs[t]).squeeze(1)
            gh = gh + gys[t].unsqueeze(-1) * cs[t].unsqueeze(1)
            delta_a = torch.exp(ds[t].unsqueeze(-1) * A)
            s = (gh @ bs[t].unsqueeze(-1)).squeeze(-1)  # dL/d(delta_t x_t)
            gb[t] = ((ds[t] * xs[t]).unsqueeze(1) @ gh).squeeze(1)
            gx[t] = s * ds[t]
            if t:
                g_exp = gh * hs[t - 1] * delta_a  # dL/d(delta_t A) through exp
                gd[t] = s * xs[t] + (g_exp * A).sum(-1)
                ga += (g_exp * ds[t].unsqueeze(-1)).sum(0)
            else:  # h_{-1} = 0: no gradient through exp(delta_0 A)
                gd[t] = s * xs[t]
            gh = gh * delta_a
        return (gx.transpose(0, 1), gd.transpose(0, 1), ga, gb.transpose(0, 1),
                gc.transpose(0, 1))


def selective_scan(x: Tensor, delta: Tensor, A: Tensor, B: Tensor, C: Tensor,
                   D: Tensor) -> Tensor:
    """mambapy's `MambaBlock.selective_scan(x, delta, A, B, C, D)`: x, delta (batch, L,
    d_inner); A (d_inner, d_state); B, C (batch, L, d_state); D (d_inner) -> (batch, L,
    d_inner)."""
    return _Scan.apply(x, delta, A, B, C) + D * x
