"""Closed-loop sequence training: the network drives L consecutive decisions of a cycle,
each fed the preview's window and the gear its own previous decision chose, and is charged
what the car really pays (the true first step's energy and every shift), plus the relaxed
plan of the window after the last decision as the terminal cost.

The window loss (loss.py) trusts the plan it scores; in closed loop the plan is re-made
every step from a new preview, so with a noisy preview each flip of the argmax costs a
shift. Training on rollouts charges the net for that chatter, so it learns to hedge. The
gear fed forward is the hard one-hot of the argmax with the soft-argmax's gradient
(straight-through), as the controller will see a hard gear."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..cycles import window_index
from ..problem import CycleProblem
from .loss import binary_penalty, relaxed_objective, training_costs
from .model import GearNet


@dataclass(frozen=True)
class RolloutData:
    before: torch.Tensor  # (T, 2N) speed, accel windows of the preview
    after: torch.Tensor  # (T, N) grade windows, or (T, 0)
    step_cost: torch.Tensor  # (T, G) true first-step cost (centred, scaled, capped)
    window_cost: torch.Tensor  # (T, N, G) true window costs
    starts: torch.Tensor  # valid rollout starts (a rollout never crosses cycles)


def rollout_data(problems: Sequence[CycleProblem], use_grade: bool, steps: int,
                 scale_j: float, cap: float) -> RolloutData:
    before, after, c0, cw, starts = [], [], [], [], []
    offset = 0
    for p in problems:
        n, t = p.horizon, p.num_steps
        speed, accel, grade = p.windows_arrays()
        idx = window_index(t, n)
        energy, allowed = p.table.energy_j[idx], p.table.allowed[idx]
        before.append(np.concatenate([speed, accel], axis=1))
        after.append(grade if use_grade else np.zeros((t, 0)))
        cw.append(training_costs(energy, allowed, scale_j, cap))
        c0.append(cw[-1][:, 0])
        if t > steps:
            starts.append(offset + np.arange(t - steps))
        offset += t

    def cat(parts: list[np.ndarray]) -> torch.Tensor:
        return torch.from_numpy(np.concatenate(parts).astype(np.float32))

    return RolloutData(cat(before), cat(after), cat(c0), cat(cw),
                       torch.from_numpy(np.concatenate(starts)))


def rollout_loss(net: GearNet, data: RolloutData, starts: torch.Tensor, gear0: torch.Tensor,
                 steps: int, shift_cost: float, w_binary: float) -> torch.Tensor:
    """Mean over the batch of the closed-loop cost of `steps` decisions from `starts`."""
    g = gear0
    total = torch.zeros(len(starts))
    for k in range(steps + 1):
        i = starts + k
        b = net(torch.cat([data.before[i], g, data.after[i]], dim=1))
        if k == steps:  # terminal: the plan of the window after the last decision
            return (total + relaxed_objective(b, data.window_cost[i], g, shift_cost)
                    + w_binary * binary_penalty(b)).mean() / (steps + 1)
        first = b[:, 0]
        total = total + (first * data.step_cost[i]).sum(-1) \
            + shift_cost * (1.0 - (first * g).sum(-1)) \
            + w_binary * (first * (1.0 - first)).sum(-1)
        hard = torch.nn.functional.one_hot(first.argmax(-1), first.shape[-1]).to(first.dtype)
        g = hard + first - first.detach()
    raise AssertionError("unreachable")
