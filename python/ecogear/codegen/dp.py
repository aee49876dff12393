"""`ecogear-codegen --controller dp`: the exact MPC (vehicle table + DP, as
ecogear.solvers.dp) as a C routine behind the network's header and API, from a config alone.
Its self-test checks the plan and objective against the Python DP on golden windows."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..bench.windows import sample_windows
from ..config import Config
from ..preview import preview_from
from ..problem import Costs, costs_from
from ..solvers.dp import solve_dp
from ..vehicle import Vehicle
from .calibration import cal_stamp
from .context import (
    GOLDEN_WINDOWS,
    bench_context,
    dlit,
    golden_grades,
    golden_problems,
    guard_rows,
    lit,
    physics_context,
    with_prefix,
)
from .output import inputs_digest
from .templates import render_files

# The objective must agree with Python's to this relative error: in double precision the
# same operations in another order (measured: 1.5e-16); in float (a single-precision FPU)
# measured 3.3e-5 over every window of the bundled cycles.
TOL_OBJECTIVE = 1e-12
TOL_OBJECTIVE_FLOAT = 1e-4


def dp_hash(cfg: Config) -> str:
    """What PREFIX_model_hash returns for a DP routine: "dp:" and the config's physics."""
    return "dp:" + cfg.physics_digest()


def first_gear_margin(energy: np.ndarray, allowed: np.ndarray, gear: int, costs: Costs,
                      held: int) -> float:
    """How much more the best plan that starts in another gear costs than the optimum,
    relative to max(1, |optimum|) (inf if no other first gear is permitted): the DP's
    near-tie measure, as the top-2 logit margin is the network's."""
    d = max(costs.dwell_steps, 1)
    s0 = min(max(held, 1), d)
    may_shift = s0 >= d or not allowed[0, gear]
    totals = []
    for first in range(energy.shape[1]):
        if not allowed[0, first] or (first != gear and not may_shift):
            continue
        nxt = min(s0 + 1, d) if first == gear else 1
        rest = solve_dp(energy[1:], allowed[1:], first, costs, nxt)[1] if len(energy) > 1 else 0.0
        totals.append(energy[0, first] + rest + (costs.shift_cost_j if first != gear else 0.0))
    totals.sort()
    if len(totals) < 2:
        return float("inf")
    return (totals[1] - totals[0]) / max(1.0, abs(totals[0]))


def _golden(vehicle: Vehicle, cfg: Config, problems: list, n: int, g: int) -> list[dict]:
    """Golden windows (every other on a grade) with every current gear and, with a minimum
    dwell, each held count: the Python DP's plan and objective on the same float32 inputs."""
    costs = costs_from(cfg)
    sp, ac, now, last = sample_windows(problems, GOLDEN_WINDOWS, 1)
    grade = golden_grades(len(sp), n)
    d = max(costs.dwell_steps, 1)
    cases = []
    for k in range(len(sp)):
        t = vehicle.step_table(sp[k].astype(np.float64), ac[k].astype(np.float64),
                               grade[k].astype(np.float64))
        for gear in range(g):
            for held in sorted({1, d}):
                plan, obj = solve_dp(t.energy_j, t.allowed, gear, costs, held)
                margin = first_gear_margin(t.energy_j, t.allowed, gear, costs, held)
                cases.append({
                    "speed": ", ".join(lit(v) for v in sp[k]),
                    "accel": ", ".join(lit(v) for v in ac[k]),
                    "grade": ", ".join(lit(v) for v in grade[k]), "flat": not grade[k].any(),
                    "now": lit(now[k]), "last": lit(last[k]), "gear": gear, "held": held,
                    "plan": ", ".join(str(int(x)) for x in plan), "objective": dlit(obj),
                    "margin": dlit(min(margin, 1e300))})
    return cases


def _key(cfg: Config, bench_cycles: list[str]) -> dict:
    p = cfg.codegen.prefix
    # the physics (a user map by its contents), and where the golden windows come from
    inputs = {"controller": "dp", "physics": cfg.physics_digest(),
              "windows": list(cfg.codegen.windows), "driver": cfg.to_dict()["driver"]}
    return {"prefix": p, "controller": "dp",
            "inputs_sha256": inputs_digest(inputs, p, bench_cycles)}


def _cycles(cfg: Config, bench_cycles: Sequence[str] | None) -> list[str]:
    return list(bench_cycles or [cfg.cycle_path(c) for c in cfg.codegen.windows])


def request_key(cfg: Config, prefix: str | None,
                bench_cycles: Sequence[str] | None = None) -> dict:
    """The stamp's inputs part of render_dp's generation, from the config alone."""
    cfg = with_prefix(cfg, prefix)
    return _key(cfg, _cycles(cfg, bench_cycles))


def render_dp(cfg: Config, prefix: str | None, command: str,
              bench_cycles: Sequence[str] | None = None,
              formats: Sequence[str] = (),
              calibration: bool = False) -> tuple[dict[str, str], dict]:
    """The generated files of the DP routine and the reuse stamp's derived part (request_key:
    its inputs part). calibration: the shift cost, the dwell and the guard's limits read at
    run time from PREFIX_calibration."""
    cfg = with_prefix(cfg, prefix)
    vehicle = Vehicle(cfg)
    n, g = cfg.problem.horizon, vehicle.num_gears
    preview = preview_from(cfg, vehicle.top_speed_mps)
    # the routine depends on the physics alone (not the training): its provenance and its
    # reuse stamp name the physics digest, as its model hash does
    ctx = physics_context(cfg, vehicle, preview.describe(), n, g, dp_hash(cfg),
                          cfg.physics_digest(), command)
    bench_cycles = _cycles(cfg, bench_cycles)
    problems, bench_problems = golden_problems(cfg, vehicle, bench_cycles)
    ctx.update(controller="dp", num_inputs=0, cases=_golden(vehicle, cfg, problems, n, g),
               tol_objective=format(TOL_OBJECTIVE, "g"),
               tol_objective_float=format(TOL_OBJECTIVE_FLOAT, "g"), **guard_rows(n),
               **bench_context(bench_problems, problems), calibration=calibration)
    stamp = {"weights_sha256": ctx["weights_hash"]}
    stamp |= cal_stamp(ctx)  # the A2L's limits: narrowed, never widened
    return render_files(ctx, formats), stamp
