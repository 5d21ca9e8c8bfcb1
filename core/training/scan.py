"""`linear_scan(a, u, h0)` solves h_t = a_t * h_{t-1} + u_t as a chunked scan (O(sqrt T)
vectorised steps, no per-step Python loop); `linear_scan_loop` is the naive reference the
throughput benchmark compares against."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor


def linear_scan(a: Tensor, u: Tensor, h0: Tensor | None = None) -> Tensor:
    """h_t = a_t * h_{t-1} + u_t along dim 1, as a chunked scan: C = ceil(sqrt(T)) steps
    inside all chunks at once, then one carry per chunk, so O(sqrt(T)) vectorised steps
    instead of T, and no division (exact for any a, including a = 0)."""
    batch, steps = u.shape[:2]
    size = max(1, math.ceil(math.sqrt(steps)))
    n = math.ceil(steps / size)
    pad = n * size - steps
    if pad:
        spec = (0, 0) * (u.dim() - 2) + (0, pad)
        a, u = F.pad(a, spec), F.pad(u, spec)
    # unbind, not indexing: one backward node per tensor instead of one full-size zero
    # gradient per indexed step (the same values; UA-ToM trains ~15% faster)
    a_c = a.reshape(batch, n, size, *a.shape[2:]).unbind(2)
    u_c = u.reshape(batch, n, size, *u.shape[2:]).unbind(2)
    h, p = u_c[0], a_c[0]
    hs, ps = [h], [p]
    for c in range(1, size):  # within every chunk in parallel, from a zero state
        h = a_c[c] * h + u_c[c]
        p = p * a_c[c]
        hs.append(h)
        ps.append(p)
    local, decay = torch.stack(hs, 2), torch.stack(ps, 2)
    carry = torch.zeros_like(u_c[0][:, 0]) if h0 is None else h0
    carries = []
    for last, kept in zip(hs[-1].unbind(1), ps[-1].unbind(1), strict=True):
        carries.append(carry)  # the state entering each chunk
        carry = last + kept * carry
    out = local + decay * torch.stack(carries, 1).unsqueeze(2)
    return out.reshape(batch, n * size, *out.shape[3:])[:, :steps]


def linear_scan_loop(a: Tensor, u: Tensor, h0: Tensor | None = None) -> Tensor:
    """The same recurrence as a per-step Python loop (reference and benchmark baseline)."""
    h = torch.zeros_like(u[:, 0]) if h0 is None else h0
    out = []
    for t in range(u.shape[1]):
        h = a[:, t] * h + u[:, t]
        out.append(h)
    return torch.stack(out, dim=1)
