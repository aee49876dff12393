"""Closed-loop scoring of a network on the training cycles, fed the preview it is trained
for (its training realisation), energy booked on the true trace, as a mean gap to the exact
MPC with the true future. Two uses:

- Snapshot selection: the training loss is a surrogate; which snapshot drives the car best
  is measured, and the best one is kept (it cuts the seed-to-seed spread of the
  closed-loop gaps).
- The shift margin: hysteresis on the first-pair logits. Under an uncertain preview the
  argmax flips with the prediction noise and every flip costs a shift; raising the current
  gear's logit by a margin keeps the gear unless the network prefers another one clearly.
  It is grid-searched here after training.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..problem import Costs, CycleProblem, Window
from ..sim import simulate
from .decision import shielded_argmax, with_margin
from .features import window_features
from .model import GearNet

# Logit units (softmax(K z) with K = 10: a margin of 0.1 is a factor e^1 in probability).
MARGIN_GRID = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0)


def first_logits_table(net: GearNet, problem: CycleProblem) -> np.ndarray:
    """z of the first pair for every decision time and current gear: (T, G, G)."""
    spec = net.spec
    speed, accel, grade = problem.windows_arrays()
    g = spec.num_gears
    t = problem.num_steps
    gears = np.tile(np.arange(g), t)
    x = window_features(np.repeat(speed, g, 0), np.repeat(accel, g, 0), gears, spec,
                        np.repeat(grade, g, 0))
    with torch.no_grad():
        z = net.logits(torch.from_numpy(x))[:, 0].numpy()
    return z.reshape(t, g, g)


class _TableController:
    """The network's decisions from precomputed logits (same rule as NNController)."""

    name = "nn"

    def __init__(self, table: np.ndarray, margin: float) -> None:
        self.table, self.margin = table, margin

    def decide(self, window: Window, gear: int, held_steps: int) -> int:
        z = with_margin(self.table[window.t, gear], gear, self.margin)
        return shielded_argmax(z, window.table.allowed[0])


class ClosedLoopScore:
    """Mean closed-loop gap (percent) of a network over `problems` to the perfect-preview DP
    objective of each (so a long cycle does not outweigh a short one)."""

    def __init__(self, problems: Sequence[CycleProblem], costs: Costs) -> None:
        from ..controllers import DPController

        self.problems, self.costs = list(problems), costs
        self.dp = np.array([
            simulate(CycleProblem(p.cycle, p.vehicle, p.horizon), DPController(costs),
                     costs).objective_j for p in self.problems])

    def gaps(self, net: GearNet, margins: Sequence[float]) -> np.ndarray:
        """(len(margins), len(problems)) closed-loop gaps in percent."""
        tables = [first_logits_table(net, p) for p in self.problems]
        obj = np.array([[simulate(p, _TableController(z, m), self.costs).objective_j
                         for p, z in zip(self.problems, tables, strict=True)]
                        for m in margins])
        return 100.0 * (obj - self.dp) / np.abs(self.dp)

    def score(self, net: GearNet, margin: float = 0.0) -> float:
        return float(self.gaps(net, [margin]).mean())

    def tune_margin(self, net: GearNet) -> tuple[float, dict[str, float]]:
        """The grid margin with the lowest mean gap, and every margin's mean gap for the
        record. Ties keep the smaller margin."""
        mean = self.gaps(net, MARGIN_GRID).mean(axis=1)
        best = min(range(len(MARGIN_GRID)), key=lambda i: (mean[i], i))
        return MARGIN_GRID[best], {format(m, "g"): float(g)
                                   for m, g in zip(MARGIN_GRID, mean, strict=True)}
