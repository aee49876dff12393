"""The training objective (paper eqs. 15-19), outer-convexified single shooting.

With x_0 = 0 and sum_i b_ik = 1, eq. (15) gives x_N = sum_k sum_i b_ik E_ik, so the MPC cost
is linear in B; shifts enter relaxed as sum_k (1 - <b_k, b_k-1>) with b_-1 the current gear.

For training the per-step energies are centred (the best allowed gear of each step costs 0:
a per-step constant that leaves every argmin unchanged), divided by a fixed scale and capped;
gears that are not allowed cost the cap. This keeps gradients bounded, where a naive large
penalty for infeasible gears drowns the real cost differences and the net collapses to one gear.
"""

from __future__ import annotations

import numpy as np
import torch


def relaxed_objective(
    b: torch.Tensor, energy: torch.Tensor, gear0: torch.Tensor, shift_cost: float
) -> torch.Tensor:
    """x_N + shift cost for relaxed B: (batch,). b, energy: (batch, N, G); gear0: (batch, G)."""
    prev = torch.cat([gear0[:, None, :], b[:, :-1, :]], dim=1)
    shifts = (1.0 - (b * prev).sum(-1)).sum(-1)
    return (b * energy).sum((-2, -1)) + shift_cost * shifts


def binary_penalty(b: torch.Tensor) -> torch.Tensor:
    """xi(B) = sum B (1 - B): (batch,)."""
    return (b * (1.0 - b)).sum((-2, -1))


def training_costs(energy: np.ndarray, allowed: np.ndarray, scale_j: float,
                   cap: float) -> np.ndarray:
    """Centred, scaled, capped per-step costs; disallowed gears cost the cap."""
    e = np.where(allowed, energy, np.inf)
    rel = (e - e.min(axis=-1, keepdims=True)) / scale_j
    return np.minimum(np.where(allowed, rel, cap), cap).astype(np.float32)


def viterbi(c: torch.Tensor, shift: torch.Tensor, gear0: torch.Tensor) -> torch.Tensor:
    """The gear sequence (B, N) that minimises sum_k c[:, k, g_k] + shift[:, k] [g_k != g_k-1]
    from the current gear g_-1 (gear0 one-hot, (B, G)): the exact optimum of a window's
    integer controls by dynamic programming over the gears; c (B, N, G), shift (B, N)."""
    n, k_steps, g = c.shape
    cost = c[:, 0] + shift[:, :1] * (1.0 - gear0)
    stay = torch.arange(g).expand(n, g)
    came: list[torch.Tensor] = []
    for k in range(1, k_steps):
        low, arg = cost.min(-1, keepdim=True)
        switch = low + shift[:, k: k + 1] < cost  # cheaper to come from the best gear, shifted
        came.append(torch.where(switch, arg, stay))
        cost = torch.where(switch, low + shift[:, k: k + 1], cost) + c[:, k]
    gear = cost.argmin(-1)
    out = [gear]
    for prev in reversed(came):
        gear = prev.gather(1, gear[:, None])[:, 0]
        out.append(gear)
    return torch.stack(out[::-1], dim=1)
