"""The truck presets, the motor's per-unit loss scaling, the eco-map baseline and the
training scales that come from the vehicle."""

import dataclasses

import numpy as np
import pytest

from ecogear.config import MotorConfig, load_config, per_unit_losses
from ecogear.controllers import DPController
from ecogear.cycles import load_cycle
from ecogear.motor import loss_model_w
from ecogear.nn.data import WindowSet, problem_windows
from ecogear.nn.train import cost_scales, round_125
from ecogear.problem import CycleProblem, costs_from
from ecogear.sim import simulate
from ecogear.solvers.ecomap import (
    ECO_GRID,
    EcoMapController,
    EcoMapParams,
    EcoMapTable,
    tune_eco_map,
)
from ecogear.vehicle import Vehicle

# FASTSim 2.1.5's efficiency of a motor of 75 kW and more against the fraction of peak
# output power (parameters.py: large_baseline_eff, raised so its best is modern_max 0.95).
FASTSIM_POWER = np.array([0.02, 0.04, 0.06, 0.08, 0.10, 0.20, 0.40, 0.60, 0.80, 1.00])
FASTSIM_EFF = np.array([0.85, 0.87, 0.89, 0.90, 0.91, 0.93, 0.94, 0.94, 0.93, 0.92]) + 0.01


@pytest.fixture(scope="module", params=["truck4", "truck12"])
def truck(request):
    cfg = load_config(preset=request.param)
    return cfg, Vehicle(cfg)


def test_presets_are_the_documented_trucks():
    t4, t12 = load_config(preset="truck4"), load_config(preset="truck12")
    assert len(t4.vehicle.gear_ratios) == 4 and len(t12.vehicle.gear_ratios) == 12
    for cfg in (t4, t12):
        assert cfg.vehicle.mass_kg == 40_000
        assert cfg.vehicle.aero_coeff_kg_per_m == pytest.approx(0.5 * 1.2 * 0.546 * 10.4)
        assert cfg.problem.shift_cost_j == 15_000 and cfg.problem.min_dwell_s == 0
        assert cfg.training.use_grade
    assert t4.motor.peak_power_w == 600e3 and t12.motor.peak_power_w == 490e3
    # Volvo: 28,000 N*m out of the I-Shift in 1st (14.94), axle 3.08
    assert t12.motor.peak_torque_nm * t12.vehicle.gear_ratios[0] == \
        pytest.approx(28_000, rel=1e-3)
    assert t12.vehicle.final_drive == 3.08
    # truck4's 1st gear starts 40 t on a 25 % ramp; 4th reaches 112 km/h at 10,000 rpm
    v4 = Vehicle(t4)
    pull = t4.motor.peak_torque_nm * v4.ratios[0] * t4.vehicle.transmission_efficiency \
        / t4.vehicle.wheel_radius_m
    need = 40_000 * 9.81 * (np.sin(np.arctan(0.25)) + 0.005 * np.cos(np.arctan(0.25)))
    assert pull >= need
    assert v4.top_speed_mps * 3.6 == pytest.approx(112.0, abs=0.1)


@pytest.mark.parametrize("preset", ["truck4", "truck12"])
def test_losses_scale_per_unit(preset):
    """At the same per-unit torque and speed every loss term is the same fraction of the
    rated power as the default machine's."""
    cfg = load_config(preset=preset).motor
    ref = MotorConfig()
    assert {k: getattr(cfg, k) for k in per_unit_losses(1, 1)} == \
        per_unit_losses(cfg.peak_torque_nm, cfg.peak_power_w)
    def frac(m: MotorConfig, tau: float, s: float) -> float:
        wb = m.peak_power_w / m.peak_torque_nm
        return float(loss_model_w(m, np.array(tau * m.peak_torque_nm),
                                  np.array(s * wb))) / m.peak_power_w

    for tau, s in [(0.1, 0.3), (0.5, 1.0), (1.0, 0.8), (0.3, 2.2)]:
        assert frac(cfg, tau, s) == pytest.approx(frac(ref, tau, s), rel=1e-12)


def test_truck_motor_efficiency_beside_fastsim(truck):
    """README's check against FASTSim's large-motor curve: at every power fraction from 20 %
    the map's median efficiency over its speed range lies within 3.6 points of FASTSim's
    (above it: 0.94-0.965 against 0.93-0.95); below 20 % FASTSim's lies between the map's
    median and its best speed."""
    _, vehicle = truck
    mot = vehicle.motor
    w = np.linspace(0.05, 1.0, 200) * mot.max_speed
    for f, fs in zip(FASTSIM_POWER, FASTSIM_EFF, strict=True):
        p = f * mot.peak_power
        t = p / w
        eff = (p / mot.power(t, w))[t <= mot.max_torque(w)]
        med, best = np.median(eff), eff.max()
        if f >= 0.2:
            assert abs(med - fs) <= 0.036, (f, med, fs)
        else:
            assert med <= fs <= best, (f, med, fs, best)


def test_round_125():
    assert [round_125(x) for x in (935, 1000, 1400, 1500, 3162, 3163, 9324, 12775, 0.3)] == \
        [1000, 1000, 1000, 2000, 2000, 5000, 10000, 10000, 0.2]


def test_cost_scales_come_from_the_vehicle(cfg, vehicle):
    """The car keeps its 1 kJ / 5 kJ; the formula on made-up windows; a config's own values
    win."""
    import dataclasses

    p = CycleProblem(load_cycle("udds"), vehicle, 8)
    s = cost_scales(cfg, problem_windows(p, 2))
    assert (s["cost_scale_j"], s["cost_cap_j"]) == (1000.0, 5000.0)
    # two windows' first steps spread by 4 kJ and 6 kJ: stake (15 kJ + 5 kJ) / 2 = 10 kJ
    e = np.zeros((2, 8, 3))
    e[0, 0] = [0, 4e3, 1e3]
    e[1, 0] = [2e3, 8e3, 5e3]
    ws = WindowSet(*(np.zeros((2, 8)),) * 3, e, np.ones((2, 8, 3), bool), np.zeros(2, int))
    truck = load_config(preset="truck4")
    ws3 = WindowSet(*(np.repeat(a, 3, 0) for a in (ws.speed, ws.accel, ws.grade, ws.energy,
                                                    ws.allowed)), np.tile([0, 1, 2], 2))
    s = cost_scales(truck, ws3)
    assert s["median_energy_spread_j"] == 5e3
    assert (s["cost_scale_j"], s["cost_cap_j"]) == (10e3, 50e3)
    own = dataclasses.replace(truck, training=dataclasses.replace(truck.training,
                                                                  cost_scale_j=3e3))
    s = cost_scales(own, ws3)
    assert (s["cost_scale_j"], s["cost_cap_j"], s["derived"]) == \
        (3e3, 30e3, {"scale": False, "cap": True})


def test_eco_map_cells_hold_the_least_power_gear(truck):
    """Each cell's powers are the vehicle's own operating points there; in closed loop with
    no hysteresis the schedule takes the cell's best allowed gear at every step."""
    cfg, vehicle = truck
    table = EcoMapTable(vehicle)
    rng = np.random.default_rng(0)
    for i, j in zip(rng.integers(0, len(table.speeds), 50), rng.integers(0, len(table.forces),
                                                                        50), strict=True):
        v, f = table.speeds[i], table.forces[j]
        op = vehicle.operating_points(np.array(v), np.array(v), np.array(f))
        want = np.where(op.feasible, op.power_w, np.inf)
        assert np.array_equal(table.cell(v, f), want)
    # in closed loop, against a yardstick the schedule does not share: each step's least-
    # energy allowed gear from the cycle's own energy table (the exact step, not the map's
    # cell); the map's cells (2 km/h, a force grid) may only tip the choice near a tie
    costs = costs_from(cfg)
    problem = CycleProblem(load_cycle("arb-transient", 1.0, vehicle), vehicle, 8)
    ctrl = EcoMapController(vehicle, table, EcoMapParams(1e-9, 0.0, 1),
                            costs.__class__(0.0, 0))
    r = simulate(problem, ctrl, costs)
    tab = problem.table
    e = np.where(tab.allowed, tab.energy_j, np.inf)[: problem.num_steps]
    choice = (tab.allowed[: problem.num_steps].sum(1) > 1) & np.isfinite(e).any(1)
    best = np.argmin(e, axis=1)
    agree = r.gears[choice] == best[choice]
    # where they differ, the map's gear costs little more than the best one
    idx = np.flatnonzero(choice)[~agree]
    excess = e[idx, r.gears[idx]] - e[idx, best[idx]]
    print(f"eco-map vs the least-energy gear: {agree.mean():.3f} of {choice.sum()} steps")
    assert agree.mean() >= 0.9, agree.mean()
    assert (excess <= 0.05 * np.abs(e[idx, best[idx]]) + 2e3).all(), excess.max()


def test_eco_map_hysteresis_and_debounce(truck):
    """A payback time too short to repay any shift (1e-12 s) never shifts for economy (the
    gear stays unless it cannot drive the step: not allowed, or out of reach in its map
    cell);
    with persist = k a shift happens only after k calls asking for the same gear."""
    cfg, vehicle = truck
    costs = costs_from(cfg)
    table = EcoMapTable(vehicle)
    problem = CycleProblem(load_cycle("epa55", 1.0, vehicle), vehicle, 8)
    stay = simulate(problem, EcoMapController(vehicle, table, EcoMapParams(1e-12, 0.0, 1),
                                              costs), costs)
    moved = np.flatnonzero(np.diff(np.concatenate([[0], stay.gears])))
    assert len(moved) >= 1  # from the start gear, not allowed at 88 km/h
    for t in moved:  # and then only where the gear engaged cannot drive the step
        before = stay.gears[t - 1] if t else 0
        w = problem.true_window(t)
        v_mid = 0.5 * (w.speed_mps[0] + max(w.speed_mps[0] + w.accel_mps2[0], 0.0))
        force = vehicle.wheel_force(np.array(v_mid), np.array(w.accel_mps2[0]),
                                    np.array(w.grade[0]))
        out_of_reach = np.isinf(table.cell(v_mid, float(force))[before])
        assert not w.table.allowed[0, before] or out_of_reach
    base = EcoMapParams(4.0, 0.0, 1)
    eager = simulate(problem, EcoMapController(vehicle, table, base, costs), costs)
    slow = simulate(problem, EcoMapController(vehicle, table, EcoMapParams(4.0, 0.0, 3),
                                              costs), costs)
    assert slow.shifts <= eager.shifts
    # a window where the current gear draws far more than the economy one: with persist 3
    # the first two calls keep the gear, the third shifts; a new run (t = 0) starts over
    ctrl = EcoMapController(vehicle, table, EcoMapParams(4.0, 0.0, 3), costs)
    arb = CycleProblem(load_cycle("arb-transient", 1.0, vehicle), vehicle, 8)
    for t in range(1, arb.num_steps):
        w = arb.true_window(t)
        e = np.where(w.table.allowed[0], w.table.energy_j[0], np.nan)
        if np.nanmax(e) - np.nanmin(e) > 4 * ctrl.threshold_w:
            break
    worst = int(np.nanargmax(e))
    calls = [ctrl.decide(w, worst, 1) for _ in range(3)]
    assert calls[:2] == [worst, worst] and calls[2] != worst
    assert w.table.allowed[0, calls[2]]
    # two calls asking for the shift, then the same window as a new run's first (t = 0):
    # the count starts over, so the gear stays; without the restart the third call shifts
    new_run = dataclasses.replace(w, t=0)

    def third(ctrl) -> int:
        ctrl.decide(w, worst, 1), ctrl.decide(w, worst, 1)
        return ctrl.decide(new_run, worst, 1)

    assert third(EcoMapController(vehicle, table, EcoMapParams(4.0, 0.0, 3), costs)) == worst
    stuck = EcoMapController(vehicle, table, EcoMapParams(4.0, 0.0, 3), costs)
    stuck.restart = lambda: None  # what the test must tell apart
    assert third(stuck) != worst


@pytest.mark.slow  # a grid search and closed-loop runs on 12 gears
def test_eco_map_tuning_beats_the_grid_points_it_passed_over(truck):
    """The tuned hysteresis has the least summed closed-loop objective on the training
    cycles of the grid: re-evaluating two other grid points in closed loop does not beat
    it."""
    cfg, vehicle = truck
    costs = costs_from(cfg)
    problems = [CycleProblem(load_cycle(c, 1.0, vehicle), vehicle, 8)
                for c in ("arb-transient", "epa55")]
    table = EcoMapTable(vehicle)
    best = tune_eco_map(vehicle, table, problems, costs)

    def total(p: EcoMapParams) -> float:
        return sum(simulate(pr, EcoMapController(vehicle, table, p, costs), costs).objective_j
                   for pr in problems)

    assert best.hold_s in ECO_GRID["hold_s"]
    for other in (EcoMapParams(ECO_GRID["hold_s"][0], 0.05, 5),
                  EcoMapParams(ECO_GRID["hold_s"][-1], 0.0, 1)):
        assert total(best) <= total(other)
    dp = sum(simulate(pr, DPController(costs), costs).objective_j for pr in problems)
    assert dp <= total(best)


@pytest.mark.slow
def test_training_data_stays_within_the_vehicle():
    """truck4's training windows: none with a step no gear can drive (the x1.15 copy of the
    EPA 65 mph cruise is above the limiter everywhere, the synthetic trace's +-6 % grades
    beyond the motor in places); every other window kept; what was dropped is counted."""
    from ecogear.nn.data import training_problems, training_windows, within_vehicle

    cfg = load_config(preset="truck4")
    vehicle, tc = Vehicle(cfg), cfg.training
    problems = training_problems(vehicle, [cfg.cycle_path(c) for c in tc.cycles],
                                 cfg.problem.horizon, cfg.problem.dt_s, tc.augment,
                                 tc.use_grade, tc.seed)
    ws, dropped = training_windows(problems, vehicle.num_gears)
    by = {d.cycle: d for d in dropped}
    assert by["epa65x1.15"].windows == by["epa65x1.15"].of_windows == 691
    assert by["synthetic"].steps > 0
    kept = 0
    for p in problems:
        drivable = p.table.feasible.any(axis=1)
        ok = within_vehicle(p)
        for t in np.flatnonzero(ok)[::97]:  # a kept window: every step drivable
            assert drivable[t: t + p.horizon].all()
        for t in np.flatnonzero(~ok):  # a dropped one: some step is not
            assert not drivable[t: t + p.horizon].all()
        assert (p.cycle.name in by) == (not ok.all())
        kept += int(ok.sum())
    assert len(ws) == kept * vehicle.num_gears
