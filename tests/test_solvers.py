import numpy as np
import pytest

from ecogear.controllers import DPController, full_cycle_optimum
from ecogear.problem import Costs, sequence_objective
from ecogear.sim import simulate
from ecogear.solvers.bonmin import BonminWindowSolver
from ecogear.solvers.brute import solve_brute_force
from ecogear.solvers.dp import solve_dp
from ecogear.solvers.rules import RuleController, RuleParams, nearest_allowed


@pytest.mark.slow  # brute force over NEDC's windows
def test_dp_equals_brute_force_on_nedc_windows(nedc_problem, costs):
    for t in range(0, nedc_problem.num_steps, 7):
        w = nedc_problem.window(t)
        for gear in (0, 1):
            s1, o1 = solve_dp(w.table.energy_j, w.table.allowed, gear, costs)
            s2, o2 = solve_brute_force(w.table.energy_j, w.table.allowed, gear, costs)
            assert o1 == pytest.approx(o2, rel=1e-12, abs=1e-9)
            assert sequence_objective(w.table.energy_j, s1, gear, costs.shift_cost_j) == \
                pytest.approx(o1, rel=1e-12, abs=1e-9)
            assert w.table.allowed[np.arange(8), s1].all()


@pytest.mark.parametrize("gears", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_dp_equals_brute_force_random_with_dwell(gears):
    rng = np.random.default_rng(gears)
    for _ in range(150):
        energy = rng.normal(size=(8, gears)) * 2000
        allowed = rng.random((8, gears)) > 0.2
        allowed[~allowed.any(axis=1), 0] = True
        c = Costs(float(rng.choice([0.0, 800.0, 3000.0])), int(rng.choice([0, 2, 3])))
        gear, held = int(rng.integers(gears)), int(rng.integers(1, 4))
        _, o1 = solve_dp(energy, allowed, gear, c, held)
        _, o2 = solve_brute_force(energy, allowed, gear, c, held)
        assert o1 == pytest.approx(o2, rel=1e-12) or (np.isinf(o1) and np.isinf(o2))


def test_dp_shift_cost_suppresses_hunting():
    energy = np.array([[0.0, 10.0], [10.0, 0.0]] * 4)  # alternating preference, 10 J
    allowed = np.ones_like(energy, bool)
    seq0, _ = solve_dp(energy, allowed, 0, Costs(0.0, 0))
    seq1, _ = solve_dp(energy, allowed, 0, Costs(100.0, 0))
    assert np.count_nonzero(np.diff(seq0)) == 7
    assert np.count_nonzero(np.diff(seq1)) == 0


@pytest.mark.slow
def test_bonmin_finds_dp_optimum_on_nedc_windows(nedc_problem, costs):
    """Every 5th NEDC window from both gears (ecogear-eval's Bonmin runs every window in
    closed loop, test_eval.py: the same objective as dp's)."""
    solver = BonminWindowSolver(8, 2, costs)
    worst = 0.0
    for t in range(0, nedc_problem.num_steps, 5):
        w = nedc_problem.window(t)
        for gear in (0, 1):
            if not w.table.allowed[0].any():
                continue
            seq, obj = solver.solve(w.table.energy_j, w.table.allowed, gear)
            _, ref = solve_dp(w.table.energy_j, w.table.allowed, gear, costs)
            exact = sequence_objective(w.table.energy_j, seq, gear, costs.shift_cost_j)
            scale = max(abs(ref), 1.0)
            worst = max(worst, abs(exact - ref) / scale, abs(obj - ref) / scale)
            assert w.table.allowed[np.arange(8), seq].all()
    assert worst <= 1e-6, worst


def test_full_cycle_optimum_is_a_lower_bound(nedc_problem, costs):
    dp = simulate(nedc_problem, DPController(costs), costs)
    bound = full_cycle_optimum(nedc_problem, costs)
    assert bound <= dp.objective_j + 1e-6
    assert dp.disallowed_steps == 0 and dp.infeasible_steps == 0


def test_rule_controller_respects_feasibility(nedc_problem, vehicle, costs):
    ctrl = RuleController(vehicle, RuleParams(0.9, 0.3, 0.1))  # would hold 1st gear too long
    r = simulate(nedc_problem, ctrl, costs)
    assert r.disallowed_steps == 0
    assert nearest_allowed(np.array([False, True]), 0) == 1


def test_simulator_enforces_dwell_for_everyone(cfg, vehicle):
    import dataclasses

    from ecogear.cycles import load_cycle
    from ecogear.problem import CycleProblem, costs_from

    c2 = dataclasses.replace(cfg, problem=dataclasses.replace(cfg.problem, min_dwell_s=4.0,
                                                               shift_cost_j=0.0))
    costs = costs_from(c2)
    assert costs.dwell_steps == 4
    problem = CycleProblem(load_cycle("nedc"), vehicle, 8)

    class Hunter:
        name = "hunter"

        def decide(self, window, gear, held):
            return 1 - gear if window.table.allowed[0, 1 - gear] else gear

    r = simulate(problem, Hunter(), costs)
    changes = np.flatnonzero(np.diff(np.concatenate([[0], r.gears])))
    assert np.all(np.diff(changes) >= 4)
    assert r.dwell_overrides > 0
    dp = simulate(problem, DPController(costs), costs)
    assert dp.dwell_overrides == 0  # DP plans with the dwell
