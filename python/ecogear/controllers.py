"""The controllers `ecogear-eval --controller` knows, built from one context."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from .config import Config
from .errors import EcogearError
from .preview import Preview
from .problem import Costs, CycleProblem, Window
from .solvers.bonmin import BonminWindowSolver
from .solvers.dp import solve_dp
from .solvers.ecomap import ECO_GRID, EcoMapController, EcoMapParams, EcoMapTable, tune_eco_map
from .solvers.rules import RULE_GRID, RuleController, RuleParams, tune_rules
from .solvers.tuning import grid_size
from .vehicle import Vehicle


class DPController:
    """Exact MPC: the first gear of the DP-optimal window plan."""

    name = "dp"

    def __init__(self, costs: Costs) -> None:
        self.costs = costs

    def decide(self, window: Window, gear: int, held_steps: int) -> int:
        seq, _ = solve_dp(window.table.energy_j, window.table.allowed, gear, self.costs,
                          held_steps)
        return int(seq[0])


class BonminController:
    """The same MPC window solved as a MINLP by CasADi + Bonmin."""

    name = "bonmin"

    def __init__(self, horizon: int, num_gears: int, costs: Costs) -> None:
        self.solver = BonminWindowSolver(horizon, num_gears, costs)

    def decide(self, window: Window, gear: int, held_steps: int) -> int:
        seq, _ = self.solver.solve(window.table.energy_j, window.table.allowed, gear,
                                   held_steps)
        return int(seq[0])


@dataclass
class Context:
    cfg: Config
    vehicle: Vehicle
    costs: Costs
    training_problems: Callable[[], Sequence[CycleProblem]]
    model_dir: str | None = None
    c_lib: str | None = None
    progress: Callable[[str, int], Callable[[int], None]] | None = None
    tuned_rule: RuleParams | None = None
    tuned_eco_map: EcoMapParams | None = None
    preview: Preview | None = None  # what every controller of the run is fed


KNOWN = ("dp", "bonmin", "rule", "rule-tuned", "eco-map", "nn", "c")


def build_controller(name: str, ctx: Context):
    cfg = ctx.cfg
    if name == "dp":
        return DPController(ctx.costs)
    if name == "bonmin":
        return BonminController(cfg.problem.horizon, ctx.vehicle.num_gears, ctx.costs)
    if name == "rule":
        return RuleController(ctx.vehicle, RuleParams.from_config(cfg.rules), "rule")
    if name == "rule-tuned":
        if ctx.tuned_rule is None:
            tick = ctx.progress("tuning rule", grid_size(RULE_GRID)) if ctx.progress else None
            ctx.tuned_rule, _ = tune_rules(ctx.vehicle, ctx.training_problems(), ctx.costs,
                                           tick)
        return RuleController(ctx.vehicle, ctx.tuned_rule, "rule-tuned")
    if name == "eco-map":
        table = EcoMapTable(ctx.vehicle)
        if ctx.tuned_eco_map is None:
            tick = ctx.progress("tuning eco-map", grid_size(ECO_GRID)) if ctx.progress else None
            ctx.tuned_eco_map = tune_eco_map(ctx.vehicle, table, ctx.training_problems(),
                                             ctx.costs, tick)
        return EcoMapController(ctx.vehicle, table, ctx.tuned_eco_map, ctx.costs)
    def no_dwell(what: str) -> None:
        if ctx.costs.dwell_steps > 1:
            raise EcogearError(f"--controller {name}: problem.min_dwell_s = "
                               f"{cfg.problem.min_dwell_s:g}: {what} does not honour a minimum "
                               "dwell (dp, bonmin, the rules and the generated DP routine do); "
                               "set it to 0")

    if name == "nn":
        no_dwell("the network")
    if name == "nn":
        if ctx.model_dir is None:
            raise EcogearError("--controller nn: needs --model DIR")
        from .nn.controller import NNController

        return NNController.from_dir(ctx.model_dir, ctx.vehicle)
    if name == "c":
        if ctx.c_lib is None:
            raise EcogearError("--controller c: needs --c-lib PATH (host shared library)")
        from .harness import CController

        ctrl = CController(ctx.c_lib, ctx.preview)
        lib = ctrl.lib
        if (lib.horizon, lib.num_gears) != (cfg.problem.horizon, ctx.vehicle.num_gears):
            raise EcogearError(f"{lib.path}: built for horizon {lib.horizon} and "
                               f"{lib.num_gears} gears, the config has "
                               f"{cfg.problem.horizon} and {ctx.vehicle.num_gears}")
        if lib.is_dp:
            if ctx.model_dir is not None:
                raise EcogearError(f"{lib.path}: the generated DP MPC needs no --model")
            if lib.model_hash != "dp:" + cfg.physics_digest():
                raise EcogearError(f"{lib.path}: generated from another config (sha256 "
                                   f"{lib.model_hash[3:15]}) than this run's "
                                   f"({cfg.physics_digest()[:12]})")
            return ctrl
        no_dwell("the C generated from a network")
        if ctx.model_dir is not None:
            from .nn.manifest import read_manifest

            want = read_manifest(ctx.model_dir)["weights_sha256"]
            if lib.model_hash != want:
                raise EcogearError(f"{lib.path}: generated from another model (weights "
                                   f"{lib.model_hash[:12]}) than --model {ctx.model_dir} "
                                   f"({want[:12]})")
        return ctrl
    raise EcogearError(f"--controller: unknown controller {name!r} (known: {', '.join(KNOWN)})")


def full_cycle_optimum(problem: CycleProblem, costs: Costs, initial_gear: int = 0) -> float:
    """DP over the whole cycle with perfect knowledge: the absolute lower bound (J)."""
    t = problem.cycle_table
    _, obj = solve_dp(t.energy_j, t.allowed, initial_gear, costs)
    return obj


