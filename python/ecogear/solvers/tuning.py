"""Grid search of a shift schedule's parameters in closed loop on the training cycles: the
same machinery tunes `rule-tuned` and `eco-map`."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..problem import Costs, CycleProblem
from ..sim import simulate


def grid_size(grid: Mapping[str, Sequence[Any]]) -> int:
    return int(np.prod([len(v) for v in grid.values()]))


def grid_search(make: Callable[..., Any], grid: Mapping[str, Sequence[Any]],
                problems: Sequence[CycleProblem], costs: Costs,
                progress: Callable[[int], None] | None = None) -> tuple[dict[str, Any], float]:
    """The grid point whose controller, make(**point), has the least summed closed-loop
    objective over `problems`, and that objective (J). Ties keep the first point."""
    best, best_obj = None, np.inf
    for values in itertools.product(*grid.values()):
        point = dict(zip(grid, values, strict=True))
        ctrl = make(**point)
        obj = sum(simulate(p, ctrl, costs).objective_j for p in problems)
        if obj < best_obj:
            best, best_obj = point, obj
        if progress is not None:
            progress(1)
    assert best is not None
    return best, float(best_obj)
