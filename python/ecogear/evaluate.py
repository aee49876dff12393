"""`ecogear-eval`: every controller over every cycle in the same simulator."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from .config import Config
from .controllers import Context, DPController, build_controller, full_cycle_optimum
from .cycles import load_cycle
from .preview import preview_from
from .problem import CycleProblem, costs_from
from .report import plot_cycle, plot_preview
from .sim import SimResult, simulate
from .solvers.ecomap import EcoMapParams
from .solvers.rules import RuleParams
from .vehicle import Vehicle


def _bar(desc: str, total: int):
    bar = tqdm(total=total, desc=desc, leave=False, dynamic_ncols=True, mininterval=0.5,
               disable=None)  # None: only on a terminal

    def tick(n: int) -> None:
        bar.update(n)
        if bar.n >= total:
            bar.close()

    return tick


def evaluate(
    cfg: Config,
    cycles: Sequence[str],
    controllers: Sequence[str],
    model_dir: str | None = None,
    c_lib: str | None = None,
    plot_dir: Path | None = None,
    show_progress: bool = True,
    preview_model: str | None = None,
    tuned_rule: RuleParams | None = None,
    tuned_eco_map: EcoMapParams | None = None,
) -> dict[str, Any]:
    """Every controller on every cycle, all fed the same preview (the config's, or
    `preview_model`); energy is booked on the true trace. `tuned_rule`, `tuned_eco_map`:
    rule-tuned's and eco-map's parameters from an earlier run (else grid-searched on the
    training cycles)."""
    vehicle = Vehicle(cfg)
    costs = costs_from(cfg)
    n = cfg.problem.horizon
    dt = cfg.problem.dt_s
    preview = preview_from(cfg, vehicle.top_speed_mps, preview_model)
    loaded = [load_cycle(c, dt, vehicle) for c in cycles]
    problems = [CycleProblem(c, vehicle, n, preview) for c in loaded]
    ctx = Context(
        cfg, vehicle, costs,
        training_problems=lambda: [CycleProblem(load_cycle(cfg.cycle_path(c), dt, vehicle),
                                                vehicle, n) for c in cfg.training.cycles],
        model_dir=model_dir, c_lib=c_lib, progress=_bar if show_progress else None,
        preview=preview, tuned_rule=tuned_rule, tuned_eco_map=tuned_eco_map,
    )
    built = [build_controller(name, ctx) for name in controllers]
    out: dict[str, Any] = {"preview": preview.describe(), "cycles": {}}
    for problem in problems:
        runs: list[SimResult] = []
        for ctrl in built:
            tick = (_bar(f"{problem.cycle.name}/{ctrl.name}", problem.num_steps)
                    if show_progress else None)
            runs.append(simulate(problem, ctrl, costs, progress=tick))
        by = {r.controller: r for r in runs}
        if preview.model == "perfect" and "dp" in by:
            yardstick = by["dp"].objective_j
        else:  # the exact MPC with the true future: what a perfect preview would give
            truth = CycleProblem(problem.cycle, vehicle, n)
            yardstick = simulate(truth, DPController(costs), costs).objective_j
        out["cycles"][problem.cycle.name] = cycle_entry(problem, runs, costs, yardstick)
        if plot_dir is not None:
            plot_cycle(plot_dir, problem, runs, vehicle)
            if preview.model != "perfect":
                plot_preview(plot_dir, problem)
    if ctx.tuned_rule is not None:
        out["rule_tuned_params"] = vars(ctx.tuned_rule)
    if ctx.tuned_eco_map is not None:
        out["eco_map_params"] = vars(ctx.tuned_eco_map)
    return out


# The shift schedules every controller's saving is given against; eco-map's is the headline.
BASELINES = ("rule", "rule-tuned", "eco-map")


def pct_above(value: float, ref: float) -> float:
    """How far value lies above ref, in percent of |ref|: on a long descent the objective
    is negative (net regeneration), and more is still worse."""
    return 100.0 * (value - ref) / abs(ref)


def savings(objective: float, energy: float, base_objective: float, base_energy: float,
            base: str) -> dict[str, float]:
    """The saving against a baseline on what every controller optimises (energy + shift
    costs), and the energy saving beside it, in percent."""
    key = base.replace("-", "_")
    return {f"saving_vs_{key}_pct": -pct_above(objective, base_objective),
            f"energy_saving_vs_{key}_pct": -pct_above(energy, base_energy)}


def cycle_entry(problem: CycleProblem, runs: Sequence[SimResult], costs,
                perfect_dp_j: float) -> dict[str, Any]:
    entry: dict[str, Any] = {
        "duration_s": problem.cycle.duration_s,
        "distance_km": problem.cycle.distance_km,
        "full_cycle_optimum_kwh": full_cycle_optimum(problem, costs) / 3.6e6,
        "perfect_dp_objective_kwh": perfect_dp_j / 3.6e6,
        "controllers": {r.controller: r.summary() for r in runs},
    }
    by = {r.controller: r for r in runs}
    for r in runs:
        e = entry["controllers"][r.controller]
        e["gap_to_perfect_dp_pct"] = pct_above(r.objective_j, perfect_dp_j)
        if "dp" in by and r.controller != "dp":
            e["gap_to_dp_pct"] = pct_above(r.objective_j, by["dp"].objective_j)
            e["differs_from_dp"] = float(np.mean(r.gears != by["dp"].gears))
        for base in BASELINES:
            if base in by and r.controller != base:
                e.update(savings(r.objective_j, r.energy_j, by[base].objective_j,
                                 by[base].energy_j, base))
    return entry
