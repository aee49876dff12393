"""The eco-drive problem in Python: step model, missions and band, the DP against brute force,
the shield, the closed loop and its baselines, the equal-trip-time search, the relaxed cost
against the step model, and the network's ONNX head."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
import torch

from ecogear.config import load_config
from ecogear.cycles import KMH, load_route
from ecogear.ecodrive.controllers import DPController, RouteDPController
from ecogear.ecodrive.cruise import CruiseControl
from ecogear.ecodrive.dp import MissionTable, Weights, lattice_for, solve
from ecogear.ecodrive.features import segments
from ecogear.ecodrive.loss import StepModel, best_gears, window_cost
from ecogear.ecodrive.loss import Weights as LossWeights
from ecogear.ecodrive.mission import Mission, band, mission_from_route
from ecogear.ecodrive.pcc import PCCRule
from ecogear.ecodrive.physics import DistanceModel, steady_time_weight
from ecogear.ecodrive.setup import EcoSetup
from ecogear.ecodrive.sim import Decision, Observation, shield, simulate
from ecogear.ecodrive.synthetic import hilly_route, training_routes
from ecogear.ecodrive.tradeoff import at_trip_time
from ecogear.errors import EcogearError
from ecogear.route import Route
from ecogear.solvers.ecomap import EcoMapParams, EcoMapTable
from ecogear.vehicle import Vehicle

ECO = EcoMapParams(4.0, 0.0, 1)


def _cfg(preset: str = "truck4", **eco):
    cfg = load_config(preset=preset)
    return dataclasses.replace(cfg, problem=dataclasses.replace(cfg.problem, kind="ecodrive"),
                               ecodrive=dataclasses.replace(cfg.ecodrive, **eco))


@pytest.fixture(scope="module")
def truck4():
    cfg = _cfg()
    veh = Vehicle(cfg)
    return EcoSetup(cfg, veh, DistanceModel(veh, cfg.ecodrive.step_m), ECO, EcoMapTable(veh))


def _route(grades, limit_kmh=100.0, step=500.0, flying=True) -> Route:
    d = step * np.arange(len(grades))
    return Route("test", d, np.full(len(d), limit_kmh * KMH), np.array(grades, float),
                 np.zeros(len(d)), flying=flying)


def test_a_distance_step_is_the_time_step_model(truck4):
    """A step of Δs from v0 to v1 books what the gear-only model books for the same motion:
    the time step of Δt = 2 Δs / (v0 + v1) at the constant acceleration between them."""
    m = truck4.model
    v0, v1, grade = 20.0, 21.0, 0.02
    st = m.steps(v0, v1, grade)
    dt = 2 * 50.0 / (v0 + v1)
    cfg = dataclasses.replace(truck4.cfg, problem=dataclasses.replace(truck4.cfg.problem,
                                                                      dt_s=dt))
    ref = Vehicle(cfg).step_table(np.array([v0]), np.array([(v1 - v0) / dt]),
                                  np.array([grade]))
    assert np.allclose(st.energy_j, ref.energy_j[0], rtol=1e-12)
    assert np.array_equal(st.feasible, ref.feasible[0])
    assert st.dt_s == pytest.approx(dt)


@pytest.mark.parametrize("preset", ["truck4", "truck12"])
def test_one_step_is_the_vectorised_step(preset):
    """The closed loop's scalar path books what the arrays book, over the cases that branch:
    standstill, braking, the envelope, the speed limit."""
    cfg = _cfg(preset)
    m = DistanceModel(Vehicle(cfg), cfg.ecodrive.step_m)
    rng = np.random.default_rng(0)
    cases = [(0.0, 0.0, 0.0), (0.0, 2.0, 0.05), (2.0, 0.0, -0.02), (25.0, 25.0, 0.08),
             (30.0, 40.0, 0.0), (22.0, 18.0, -0.06)]
    cases += [tuple(x) for x in np.column_stack([rng.uniform(0, 35, 300), rng.uniform(0, 35, 300),
                                                 rng.uniform(-0.08, 0.08, 300)])]
    seen = set()
    for v0, v1, grade in cases:
        one = m.steps(v0, v1, grade)
        vec = m.steps(np.array([v0]), np.array([v1]), np.array([grade]))
        assert np.array_equal(one.feasible, vec.feasible[0]), (v0, v1, grade)
        assert np.allclose(one.energy_j, vec.energy_j[0], rtol=1e-12, atol=1e-9)
        assert np.array_equal(one.torque_nm, vec.torque_nm[0])
        assert float(one.dt_s) == float(vec.dt_s[0])
        assert float(one.accel_mps2) == float(vec.accel_mps2[0])
        seen.add((bool(one.feasible.all()), bool(one.feasible.any())))
    assert seen == {(True, True), (False, True), (False, False)}  # every branch was reached


def test_the_route_grid_keeps_the_altitude_and_the_stops():
    cfg = _cfg()
    r = Route("s", np.array([0.0, 1000.0, 1012.0, 3000.0, 3030.0, 5000.0]),
              np.array([80, 80, 0, 80, 0, 80]) * KMH, np.array([0.0, 0.04, 0.04, -0.02, 0, 0]),
              np.array([0, 0, 30.0, 0, 20.0, 0]))
    m = mission_from_route(r, cfg, 30.0)
    h = np.concatenate([[0], np.cumsum(0.5 * (r.grade[1:] + r.grade[:-1]) * np.diff(r.distance_m))])
    assert m.grade.sum() * 50.0 == pytest.approx(h[-1], abs=1e-9)  # potential energy exact
    stops = np.flatnonzero(m.limit == 0)
    assert list(stops) == [20, 61, 100]  # 1012 m, 3030 m and the end
    assert m.stop_s[20] == 30.0 and m.stop_s[61] == 20.0


def test_stops_a_step_apart_are_merged():
    """A step cannot start and end at a standstill: the second stop takes both times."""
    cfg = _cfg()
    r = Route("s", np.array([0.0, 1000.0, 1050.0, 3000.0]), np.array([80, 0, 0, 80]) * KMH,
              np.zeros(4), np.array([0, 10.0, 5.0, 0]))
    m = mission_from_route(r, cfg, 30.0)
    assert m.limit[20] > 0 and m.limit[21] == 0 and m.stop_s[21] == 15.0


def test_the_synthetic_roads_hand_over_to_the_driver_now_and_then():
    """Towns and stops (the band's top below the lowest speed the controller may drive) on
    the training roads, none near their ends, and the hills' profile as without them."""
    cfg = _cfg()
    routes = training_routes(0, 16, 30_000.0)
    handovers, stops = 0, 0
    for r in routes:
        m = mission_from_route(r, cfg, 30.0)
        hi, _ = band(m.limit[1:], m.set_speed, cfg.ecodrive, cfg.driver.decel_mps2)
        engaged = hi >= np.float32(cfg.ecodrive.min_speed_kmh * KMH)
        off = np.flatnonzero(engaged[:-1] & ~engaged[1:])
        assert r.flying and engaged[:30].all() and engaged[-30:].all()  # 2 km less braking
        handovers += len(off)
        stops += int((m.limit == 0).sum())
    assert handovers >= 16 and stops >= 8  # about 2 a road, half of them stops
    again = training_routes(0, 16, 30_000.0)
    for r, s in zip(routes, again, strict=True):
        assert np.array_equal(r.distance_m, s.distance_m)  # deterministic
    # the rows added for them sit on the grade profile of the same road without them
    rng = np.random.default_rng(0)
    bare = [hilly_route(rng, 30_000.0, f"synthetic{k}") for k in range(16)]
    for r, b in zip(routes, bare, strict=True):
        assert set(b.distance_m) <= set(r.distance_m)
        assert np.allclose(np.interp(r.distance_m, b.distance_m, b.grade), r.grade)


def test_the_band_brakes_in_time_for_every_lower_limit():
    e = _cfg().ecodrive
    limit = np.full(30, 100 * KMH, np.float32)
    limit[12], limit[25] = 60 * KMH, 0.0
    hi, lo = band(limit, 80 * KMH, e, 1.0)
    assert hi.dtype == np.float32 and np.all(lo <= hi) and np.all(hi <= limit)
    assert hi[0] == np.float32(85 * KMH) and lo[0] == np.float32(72 * KMH)
    # never faster than braking at 1 m/s^2 over the 50 m steps can bring down
    assert np.all(hi[:-1] ** 2 <= hi[1:] ** 2 + 2 * 1.0 * 50.0 + 1e-3)
    assert hi[25] == 0 and hi[24] == pytest.approx(10.0)
    hb, lb = band(np.stack([limit, limit]), np.array([80 * KMH, 70 * KMH]), e, 1.0)
    assert np.array_equal(hb[0], hi) and hb[1][0] == np.float32(75 * KMH)


def test_the_dp_finds_the_brute_force_optimum():
    """Every end-speed sequence on a coarse lattice and every gear sequence of a 3-step
    window, costed by the step model: the DP's plan and objective are the best of them."""
    cfg = _cfg(grid_kmh=2.0)
    veh = Vehicle(cfg)
    model = DistanceModel(veh, 50.0)
    lat = lattice_for(cfg, model)
    m = Mission("t", 50.0, np.array([0.02, -0.01, 0.03, 0.0]), np.full(5, 25.0), np.zeros(5),
                True, 80 * KMH, 80 * KMH)
    table = MissionTable(m, model, lat, 3)
    hi = np.full(3, np.float32(85 * KMH))
    lo = np.full(3, np.float32(72 * KMH))
    w = Weights(90_000.0, 1e6, 15_000.0, 1.2)
    v0, g0 = 21.7, 3
    plan = solve(table, 0, v0, g0, hi, lo, w, 12 * KMH)
    speeds = lat.speed(np.arange(lat.size))
    cand = speeds[(speeds >= lo[0] - 12 * KMH - 1e-9) & (speeds <= hi[0] + 1e-9)]
    best = math.inf
    for vs in itertools.product(cand, repeat=3):
        v = (v0, *vs)
        lo_c, hi_c = model.comfort_range(np.array(v[:-1]))
        if np.any(np.array(v[1:]) < lo_c - 1e-9) or np.any(np.array(v[1:]) > hi_c + 1e-9):
            continue
        st = model.steps(np.array(v[:-1]), np.array(v[1:]), m.grade[:3])
        for gs in itertools.product(range(veh.num_gears), repeat=3):
            if not all(st.feasible[k, g] for k, g in enumerate(gs)):
                continue
            cost = sum(st.energy_j[k, g] + w.time_w * st.dt_s[k]
                       + w.band_j_per_mps * max(float(lo[k]) - v[k + 1], 0.0)
                       for k, g in enumerate(gs))
            cost += w.shift_j * sum(a != b for a, b in zip((g0, *gs), gs, strict=False))
            cost -= w.terminal_ke * 0.5 * model.delta_m * v[3] ** 2
            best = min(best, cost)
    assert plan.objective == pytest.approx(best, rel=1e-6)  # the tables are float32


@pytest.mark.parametrize("preset", ["truck12", "paper"])
def test_reach_is_the_highest_drivable_end_speed(preset):
    """The closed-form reach against the step model's own feasibility test on a grid of
    speeds (past the motor's limit), grades (past the motor's climb) and every gear: the
    speed returned is drivable, one a hair above it is not (unless comfort caps it), and
    -inf exactly where not even the slowest comfortable end speed is drivable."""
    cfg = load_config(preset=preset)
    veh = Vehicle(cfg)
    m = DistanceModel(veh, cfg.ecodrive.step_m)
    kinds = {"hi": 0, "root": 0, "none": 0}
    for v0 in np.linspace(0.0, veh.top_speed_mps * 1.05, 23):
        for grade in np.linspace(-0.12, 0.12, 13):
            lo, hi = (float(x) for x in m.comfort_range(v0))
            feasible = m.steps(v0, np.linspace(lo, hi, 2), grade).feasible
            for g in range(veh.num_gears):
                r = m.reach(float(v0), float(grade), g)
                if not math.isfinite(r):
                    assert not feasible[0, g]
                    kinds["none"] += 1
                    continue
                assert m.steps(v0, r, grade).feasible[g], (v0, grade, g, r)
                if r == hi:
                    kinds["hi"] += 1
                elif r > lo:
                    above = r + 1e-6 * max(r, 1.0)
                    assert not m.steps(v0, above, grade).feasible[g], (v0, grade, g, r)
                    kinds["root"] += 1
    assert min(kinds.values()) > 0, kinds  # the grid reaches every branch


def test_the_shield_makes_a_decision_drivable(truck4):
    m = truck4.model
    # beyond the band and comfort (on a descent, where the motor can give it): clipped
    s = shield(m, 15.0, -0.03, 23.6, 13.9, Decision(40.0, 3))
    assert s.speed == pytest.approx(float(m.comfort_range(15.0)[1]))
    assert s.clipped and m.steps(15.0, s.speed, -0.03).feasible[s.gear]
    # on the flat, 600 kW do not give 1 m/s^2 at 72 km/h: as fast as the strongest gear can
    s = shield(m, 20.0, 0.0, 23.6, 20.0, Decision(40.0, 3))
    g, reach = m.max_effort(20.0, 23.6, 0.0, 3)
    assert s.speed == pytest.approx(reach) and s.gear == g
    assert s.speed < float(m.comfort_range(20.0)[1])
    # a climb beyond the motor: the strongest gear, as fast as it can
    s = shield(m, 20.0, 0.12, 23.6, 20.0, Decision(21.0, 3))
    assert s.speed < 20.0 and m.steps(20.0, s.speed, 0.12).feasible[s.gear]
    # first gear cannot turn at 80 km/h: the best-scoring gear that can
    s = shield(m, 22.0, 0.0, 23.6, 20.0, Decision(22.0, 0, np.array([5.0, 1.0, 4.0, 2.0])))
    assert s.gear == 2 and s.regeared


def test_cruise_control_holds_the_set_speed_on_a_gentle_road(truck4):
    m = mission_from_route(_route([0.0, 0.01, -0.005, 0.0] * 3), truck4.cfg, 30.0)
    r = simulate(m, CruiseControl(truck4.driver()), truck4.cfg, truck4.model, truck4.driver())
    assert np.allclose(r.speeds, 80 * KMH) and r.over_violations == r.under_violations == 0
    assert r.time_s == pytest.approx(m.length_m / (80 * KMH))


def test_pcc_coasts_before_a_descent_and_gains_on_it(truck4):
    """VECTO's use cases on a 4 % descent (rows 500 m apart, the descent from 2.5 km): the
    speed falls before the crest, rises to the band's top on the descent instead of braking,
    and coasts back to the set speed; on a road without such a descent it is cruise control."""
    m = mission_from_route(_route([0.0] * 6 + [-0.04] * 3 + [0.0] * 6), truck4.cfg, 30.0)
    pcc = simulate(m, PCCRule(truck4.cfg, truck4.model, truck4.driver()), truck4.cfg,
                   truck4.model, truck4.driver())
    crest = int(2500 / 50)
    assert pcc.speeds[crest] < 75 * KMH  # coasted before the crest, not below the band
    assert pcc.speeds.min() >= 72 * KMH - 1e-6
    assert pcc.speeds.max() == pytest.approx(85 * KMH, abs=1e-5)  # the band's top
    assert pcc.speeds[-1] == pytest.approx(80 * KMH, abs=1e-5)
    assert pcc.over_violations == pcc.under_violations == 0
    gentle = mission_from_route(_route([0.0, 0.01, -0.005, 0.0] * 3), truck4.cfg, 30.0)
    pcc = simulate(gentle, PCCRule(truck4.cfg, truck4.model, truck4.driver()), truck4.cfg,
                   truck4.model, truck4.driver())
    cc = simulate(gentle, CruiseControl(truck4.driver()), truck4.cfg, truck4.model,
                  truck4.driver())
    assert np.array_equal(pcc.speeds, cc.speeds) and pcc.energy_j == cc.energy_j


def test_the_receding_dp_approaches_the_whole_route_dp(truck4):
    m = mission_from_route(_route([0.0, 0.03, 0.03, -0.03, -0.03, 0.0, 0.02, -0.02, 0.0]),
                           truck4.cfg, 30.0)
    lam = steady_time_weight(truck4.model, 80 * KMH)
    dp = simulate(m, DPController(truck4.cfg, truck4.model, lam), truck4.cfg, truck4.model,
                  truck4.driver())
    route = simulate(m, RouteDPController(truck4.cfg, truck4.model, lam), truck4.cfg,
                     truck4.model, truck4.driver())
    cc = simulate(m, CruiseControl(truck4.driver()), truck4.cfg, truck4.model,
                  truck4.driver())
    j = [r.objective_j + lam * r.time_s for r in (dp, route, cc)]
    assert j[1] <= j[0] + 1.0 and j[0] < j[2]  # the bound is a bound; the MPC beats cc
    assert dp.over_violations == dp.under_violations == 0


def test_the_whole_route_dp_follows_its_plan_where_the_band_is_narrower_than_a_cell(
        truck4, monkeypatch):
    """In a 71.1 km/h zone (below the band's 72 km/h bottom, off the 0.25 km/h lattice) the
    band's top and bottom meet on the limit: the plan lies a cell below it, the shield lifts
    the car onto the band, and the plan still holds (one solve), where it was solved again
    at every such point."""
    from ecogear.ecodrive import controllers

    d = np.array([0.0, 2000.0, 2600.0, 5000.0])
    route = Route("zone", d, np.array([100.0, 71.1, 100.0, 100.0]) * KMH, np.zeros(4),
                  np.zeros(4), flying=True)
    m = mission_from_route(route, truck4.cfg, 30.0)
    hi, lo = band(m.limit[1:], m.set_speed, truck4.cfg.ecodrive, truck4.cfg.driver.decel_mps2)
    lat = lattice_for(truck4.cfg, truck4.model)
    narrow = (lat.floor_index(hi) < lat.ceil_index(lo)) & (hi >= 50 * KMH)
    assert narrow.sum() >= 3  # the case this test is about
    solves = []
    real = controllers.solve
    monkeypatch.setattr(controllers, "solve", lambda *a, **k: solves.append(1) or real(*a, **k))
    lam = steady_time_weight(truck4.model, 80 * KMH)
    r = simulate(m, RouteDPController(truck4.cfg, truck4.model, lam), truck4.cfg, truck4.model,
                 truck4.driver())
    assert len(solves) == 1
    assert r.over_violations == r.under_violations == 0


@pytest.mark.slow  # Ipopt and Bonmin solves: 4 s
def test_continuous_speeds_improve_the_dp_window_by_little_and_bonmin_no_further(truck4):
    """The speed lattice's error, window by window on ±3 % hills: Ipopt moving the DP plan's
    end speeds off the lattice (its gears kept) finds a plan no dearer and less than 0.2 %
    cheaper (measured on the bundled routes: at most 0.1 %, docs/ecodrive.md); the DP's
    objective is its plan's cost in the step model; Bonmin with the gears free too, cut off
    at the Ipopt plan's cost, finds nothing cheaper on the first steps of a window."""
    from ecogear.ecodrive.continuous import plan_cost, refine_speeds, solve_mixed
    from ecogear.ecodrive.controllers import authority_steps

    cfg, model = truck4.cfg, truck4.model
    m = mission_from_route(_route([0.0, 0.03, 0.03, -0.03, -0.03, 0.0, 0.02, -0.02, 0.0]),
                           cfg, 30.0)
    lam = steady_time_weight(model, 80 * KMH)
    dp = DPController(cfg, model, lam)
    dp.reset(m)
    cc = simulate(m, CruiseControl(truck4.driver()), cfg, model, truck4.driver())
    gains = []
    for i in range(0, 60, 12):
        grade, limit = m.horizon(i, dp.table.horizon)
        hi, lo = band(limit, m.set_speed, cfg.ecodrive, cfg.driver.decel_mps2)
        n = authority_steps(hi, cfg)
        v0, g0 = float(cc.speeds[i]), int(cc.gears[i])
        p = solve(dp.table, i, v0, g0, hi[:n], lo[:n], dp.weights, dp.slack)
        assert plan_cost(model, grade, p.speeds, p.gears, g0, lo, dp.weights) == \
            pytest.approx(p.objective, rel=1e-6)
        floor = np.minimum(lo[:n] - dp.slack, p.speeds[1:])
        v, c = refine_speeds(model, grade[:n], hi[:n], lo[:n], floor, p.speeds, p.gears, g0,
                             dp.weights)
        assert np.all(v[1:] <= hi[:n] + 1e-6) and np.all(v[1:] >= floor - 1e-6)  # (Ipopt)
        energy = sum(float(model.steps(p.speeds[k], p.speeds[k + 1], float(grade[k]))
                           .energy_j[p.gears[k]]) for k in range(n))
        scale = abs(energy) + lam * float(np.sum(model.duration(p.speeds[:-1], p.speeds[1:])))
        gains.append((p.objective - c) / scale)
        assert c <= p.objective + 1e-9 * abs(p.objective)
    assert max(gains) < 0.002 and sum(g > 0 for g in gains) >= 3, gains
    k = 6  # Bonmin on the window's first six steps (24 binaries)
    grade, limit = m.horizon(24, dp.table.horizon)
    hi, lo = band(limit, m.set_speed, cfg.ecodrive, cfg.driver.decel_mps2)
    p = solve(dp.table, 24, float(cc.speeds[24]), int(cc.gears[24]), hi[:k], lo[:k],
              dp.weights, dp.slack)
    floor = np.minimum(lo[:k] - dp.slack, p.speeds[1:])
    v, c = refine_speeds(model, grade[:k], hi[:k], lo[:k], floor, p.speeds, p.gears,
                         int(cc.gears[24]), dp.weights)
    res = solve_mixed(model, grade[:k], hi[:k], lo[:k], floor, p.speeds, p.gears,
                      int(cc.gears[24]), dp.weights, c + 1e-6 * abs(c) + 1.0)
    assert res is None or res[2] <= c + 1e-6 * abs(c) + 1.0


def test_the_derived_time_weight_makes_the_set_speed_the_flat_road_optimum(truck4):
    lam = steady_time_weight(truck4.model, 80 * KMH)
    m = truck4.model
    v = np.linspace(70, 90, 41) * KMH
    st = m.steps(v, v, np.zeros_like(v))
    cost = (np.where(st.feasible, st.energy_j, np.inf).min(-1) + lam * st.dt_s)
    assert v[int(np.argmin(cost))] == pytest.approx(80 * KMH, abs=0.5 * KMH)


def test_the_trip_time_search_brackets_and_interpolates():
    """A controller whose trip time falls with the weight: the search lands within its
    tolerance and interpolates the objective to the target."""

    class R:
        def __init__(self, w):
            self.time_s = 1000.0 * (80_000.0 / w) ** 0.3
            self.objective_j = 2e7 - 1e4 * self.time_s
            self.booked_energy_j = self.objective_j

    cal = at_trip_time(R, 1000.0 * (80_000 / 50_000) ** 0.3, 70_000, 100_000)
    assert abs(cal.time_error) < 2e-4
    assert cal.objective_j == pytest.approx(2e7 - 1e4 * 1000.0 * 1.6 ** 0.3, rel=1e-6)
    out = at_trip_time(R, 10.0, 70_000, 100_000, limits=(20_000, 400_000))  # unreachable
    assert out.time_w == 400_000 and out.time_error > 0.5


def test_the_front_adds_to_the_equal_time_searchs_own_runs(truck4):
    """The energy-time front of a calibrated controller is the equal-time search's runs plus
    the front's factors it has not run, each weight run once, in the order of the weight."""
    from ecogear.ecodrive.evaluate import FRONT_FACTORS, evaluate_route

    m = mission_from_route(_route([0.0, 0.03, -0.03, 0.0, 0.02, -0.02, 0.0]), truck4.cfg,
                           30.0)
    ran: list[float] = []

    def dp(w: float) -> DPController:
        ran.append(w)
        return DPController(truck4.cfg, truck4.model, w)

    out = evaluate_route(truck4, m, ["cc", "dp"], {"cc": lambda: CruiseControl(
        truck4.driver()), "dp": dp})
    weights = [p["time_weight_w"] for p in out["fronts"]["dp"]]
    searched = out["controllers"]["dp"]["runs"]
    assert len(ran) == len(set(ran)) == len(weights)  # no weight run twice
    assert weights == sorted(set(ran))
    assert {f * truck4.time_weight for f in FRONT_FACTORS} <= set(weights)
    assert len(weights) < searched + len(FRONT_FACTORS)  # the bracket's two came free


def test_the_relaxed_cost_is_the_step_model(truck4):
    sm = StepModel.of(truck4.vehicle, 50.0)
    rng = np.random.default_rng(1)
    v0 = rng.uniform(15, 24, 2000)
    v1 = v0 + rng.uniform(-2, 1, 2000)
    gr = rng.uniform(-0.06, 0.06, 2000)
    st = truck4.model.steps(v0, v1, gr)
    e, pen, dt, a = (x.numpy() for x in sm.costs(*(torch.tensor(x, dtype=torch.float32)
                                                   for x in (v0, v1, gr))))
    f = st.feasible
    assert np.array_equal(pen == 0, f)  # the penalty is on exactly the infeasible gears
    rel = np.abs(e[f] - st.energy_j[f]) / np.maximum(np.abs(st.energy_j[f]), 1e3)
    assert rel.max() < 3e-3  # float32


def test_the_gear_targets_are_the_windows_best_gears_at_its_speeds(truck4):
    """best_gears against every gear sequence of short windows, scored by window_cost with
    one-hot gears (shifts, the envelope's penalty, steps without authority)."""
    sm = StepModel.of(truck4.vehicle, 50.0)
    w = LossWeights(1e6, 15_000.0, 1.2, 10_000.0)
    rng = np.random.default_rng(3)
    n, k, g = 64, 4, truck4.vehicle.num_gears
    v = torch.tensor(rng.uniform(8, 28, (n, k + 1)), dtype=torch.float32)
    grade = torch.tensor(rng.uniform(-0.06, 0.06, (n, k)), dtype=torch.float32)
    mask = torch.ones(n, k)
    mask[: n // 4, 3] = 0.0  # a window whose authority ends early
    gear0 = torch.eye(g)[torch.from_numpy(rng.integers(0, g, n))]
    zeros = torch.zeros(n)
    no_floor = torch.full_like(grade, -1.0)  # no band penalty: gear-independent anyway
    best = best_gears(sm, w, v, grade, mask, gear0)
    seqs = list(itertools.product(range(g), repeat=k))
    costs = torch.stack([window_cost(sm, w, torch.eye(g)[list(q)].expand(n, k, g), v, grade,
                                     no_floor, mask, zeros, gear0, zeros)
                         for q in seqs], dim=1)
    got = window_cost(sm, w, torch.nn.functional.one_hot(best, g).float(), v, grade,
                      no_floor, mask, zeros, gear0, zeros)
    assert torch.allclose(got, costs.min(1).values, rtol=1e-6, atol=1e-6)
    # the climbs make some gears infeasible: the optimum is not the trivial hold
    assert (best != gear0.argmax(-1)[:, None]).any()


def test_a_zero_speed_output_holds_the_speed_now_and_torch_reads_it_as_numpy():
    """The end speed is a sigmoid across the band centred on the speed now: a raw output of
    0 holds it (clamped within HOLD_EPS of the band's ends), large outputs reach the band's
    ends, and the slope in the output stays a sigmoid's (<= 1/4 of the span). The network
    then learns departures from holding: with a plain sigmoid its first step on a flat road
    settled 2 km/h above the set speed (truck4)."""
    from ecogear.ecodrive.features import HOLD_EPS, SLACK_KMH, end_speeds
    from ecogear.ecodrive.loss import band_speed

    rng = np.random.default_rng(3)
    hi = rng.uniform(14.0, 24.0, 500).astype(np.float32)
    lo = (hi - rng.uniform(0.0, 4.0, 500)).astype(np.float32)
    slack = np.float32(SLACK_KMH * KMH)
    span = hi - lo + slack
    inside = (lo - slack + span * rng.uniform(HOLD_EPS, 1 - HOLD_EPS, 500)).astype(np.float32)
    assert np.allclose(end_speeds(np.zeros(500), hi, lo, inside), inside, atol=2e-6)
    far = end_speeds(np.zeros(500), hi, lo, hi + 5.0)  # above the band: held at its top
    assert np.allclose(far, lo - slack + span * np.float32(1 - HOLD_EPS), atol=2e-6)
    for v0 in (inside, hi + 5.0, lo - 5.0):
        assert np.allclose(end_speeds(np.full(500, 30.0), hi, lo, v0), hi, atol=1e-5)
        assert np.allclose(end_speeds(np.full(500, -30.0), hi, lo, v0), lo - slack, atol=1e-5)
        y = rng.normal(0.0, 3.0, 500).astype(np.float32)
        v = end_speeds(y, hi, lo, v0)
        t = band_speed(*(torch.from_numpy(np.asarray(a, np.float32)) for a in (y, hi, lo, v0)))
        assert np.allclose(t.numpy(), v, atol=2e-6)
        slope = (end_speeds(y + 1e-2, hi, lo, v0) - end_speeds(y - 1e-2, hi, lo, v0)) / 2e-2
        assert (slope >= -1e-3).all() and (slope <= 0.25 * span + 1e-3).all()


def test_a_plan_held_against_its_previous_speed_moves_its_rest_with_one_output():
    """plan_speeds: from the speed now, each step's end speed is end_speeds' of its own
    output; held against the previous end speed (ecodrive.plan_hold_previous), the first
    step reads the same (the closed loop and the C read it alone), zero outputs hold the
    speed along the whole plan, and one step's lower output lowers every later step (the
    early coasting down of the DP's plans, one move), each step still inside its band."""
    from ecogear.ecodrive.features import SLACK_KMH, end_speeds
    from ecogear.ecodrive.loss import plan_speeds

    rng = np.random.default_rng(5)
    b, k = 64, 30
    hi = np.full((b, k), 85 * KMH, np.float32)
    hi[:, -6:] = np.linspace(80, 50, 6) * KMH  # a limit falling at the window's end
    lo = np.minimum(np.float32(72 * KMH), hi)
    v0 = rng.uniform(74, 84, b).astype(np.float32) * np.float32(KMH)
    y = rng.normal(0.0, 2.0, (b, k)).astype(np.float32)
    t = [torch.from_numpy(a) for a in (y, hi, lo, v0)]
    now = plan_speeds(*t).numpy()
    prev = plan_speeds(*t, hold_previous=True).numpy()
    assert np.allclose(now[:, 1:], end_speeds(y, hi, lo, v0[:, None]), atol=2e-6)
    assert np.array_equal(now[:, :2], prev[:, :2])
    want = [v0]
    for j in range(k):
        want.append(end_speeds(y[:, j], hi[:, j], lo[:, j], want[-1]))
    assert np.allclose(prev, np.stack(want, axis=1), atol=1e-5)
    slack = np.float32(SLACK_KMH * KMH)
    assert (prev[:, 1:] <= hi + 1e-5).all() and (prev[:, 1:] >= lo - slack - 1e-5).all()
    zero = torch.zeros(b, k)
    held = plan_speeds(zero, *t[1:], hold_previous=True).numpy()
    assert np.allclose(held[:, 1:-6], v0[:, None], atol=1e-5)
    dip = zero.clone()
    dip[:, 3] = -1.0
    lower = plan_speeds(dip, *t[1:], hold_previous=True).numpy()
    assert (lower[:, 4:-6] < held[:, 4:-6] - 0.01).all()  # the rest follows the dip
    lower_now = plan_speeds(dip, *t[1:]).numpy()
    assert np.allclose(lower_now[:, 5:], plan_speeds(zero, *t[1:]).numpy()[:, 5:])


def test_the_network_exports_its_continuous_head_and_the_reader_accepts_only_that():
    import onnx
    import onnxruntime as ort

    from ecogear.codegen.ir import read_graph
    from ecogear.nn.export import to_onnx
    from ecogear.nn.model import GearNet
    from ecogear.nn.spec import NetSpec

    torch.manual_seed(0)
    net = GearNet(NetSpec(30, 4, (16, 16), 10.0, False, 1, segments(30, 4))).eval()
    model = to_onnx(net)
    ir = read_graph(model, "m.onnx")
    assert (ir.horizon, ir.num_gears, ir.continuous, ir.num_inputs) == (30, 4, 1, 67)
    x = np.random.default_rng(0).normal(size=(3, 67)).astype(np.float32)
    logits, u = ort.InferenceSession(model.SerializeToString()).run(["logits", "u"], {"x": x})
    with torch.no_grad():
        out = net.outputs(torch.from_numpy(x)).numpy()
    assert np.allclose(logits, out[..., :4], atol=1e-6) and np.allclose(u, out[..., 4:],
                                                                        atol=1e-6)
    bad = onnx.ModelProto()
    bad.CopyFrom(model)
    split = next(t for t in bad.graph.initializer if t.name == "split")
    split.CopyFrom(onnx.numpy_helper.from_array(np.array([4, 2], np.int64), "split"))
    with pytest.raises(EcogearError, match="split of the last axis"):
        read_graph(bad, "bad.onnx")


def test_epa65_return_is_the_same_road_driven_back():
    out, back = load_route("epa65"), load_route("epa65-return")
    assert back.length_m == pytest.approx(out.length_m)
    s = np.linspace(0, out.length_m, 500)
    assert np.allclose(back.grade_at(s), -out.grade_at(out.length_m - s))
    assert back.grade.min() < -0.02  # descents steeper than -2 %


def test_a_bad_eco_drive_config_is_one_line():
    cfg = _cfg()
    from ecogear.config import _validate

    bad = dataclasses.replace(cfg, ecodrive=dataclasses.replace(cfg.ecodrive, horizon_m=1234.0))
    with pytest.raises(EcogearError, match="ecodrive.horizon_m: must be 2 to 64 whole steps"):
        _validate(bad, "t.toml")
    bad = dataclasses.replace(cfg, ecodrive=dataclasses.replace(cfg.ecodrive,
                                                                rollout_ema_decay=1.0))
    with pytest.raises(EcogearError, match=r"^t.toml: ecodrive.rollout_ema_decay: must be "
                                           r"below 1 \(0: no average\), got 1$"):
        _validate(bad, "t.toml")
    # a dwell is refused, not silently ignored (the eco-drive problem has none yet)
    bad = dataclasses.replace(cfg, problem=dataclasses.replace(cfg.problem, min_dwell_s=3.0))
    with pytest.raises(EcogearError, match=r"^t.toml: problem.min_dwell_s: the eco-drive "
                                           r"problem has no minimum dwell yet"):
        _validate(bad, "t.toml")


def test_the_table_withholds_a_saving_off_cruise_controls_trip_time():
    """A calibrated controller that no time weight brings within 0.5 % of cruise control's
    trip time has no saving or gap in ecogear-eval's table (the quick recipe's network ended
    about 7 % slower on epa65-return and once read as 6 % 'saved')."""
    from ecogear.ecodrive.report import format_markdown

    def entry(time_vs, saving, off=None):
        e = {"objective_kwh": 20.0, "saving_vs_cc_pct": saving, "time_vs_cc_pct": time_vs,
             "time_s": 900.0, "shifts": 0, "over_violations": 0, "under_violations": 0}
        if off is not None:
            e |= {"time_error_pct": off, "objective_at_cc_time_kwh": 19.0,
                  "gap_to_dp_pct": -2.0, "time_weight_w": 9e4}
        return e

    res = {"routes": {"epa65": {"length_km": 20.1, "set_speed_kmh": 80.0, "controllers": {
        "cc": entry(0.0, 0.0), "dp": entry(0.01, 0.7, 0.01), "nn": entry(6.9, 6.0, 6.9)}}}}
    text = format_markdown(res)
    rows = {ln.split(" | ")[0].lstrip("| "): ln.split(" | ") for ln in text.splitlines()
            if ln.startswith("| ") and "controller" not in ln}
    nn = next(v for k, v in rows.items() if "network" in k)
    dp = next(v for k, v in rows.items() if "exact MPC" in k)
    assert nn[2:5] == ["n/a", "n/a", "+6.900"] and dp[2] == "+0.700"
    assert "n/a: no time weight searched brings the controller within 0.5 %" in text
    res["routes"]["epa65"]["controllers"]["nn"] = entry(0.3, 0.5, 0.3)
    assert "n/a" not in format_markdown(res)


def test_the_dp_brakes_in_the_gear_that_regenerates_most_where_its_lattice_cannot():
    """A limit falling as fast as comfort braking allows leaves the lattice no reachable end
    speed (its rounding asks a little more). The DP then brakes to the band's top in the gear
    that drives that step for the least energy and shift cost, not in the gear it is in."""
    cfg = _cfg("truck12")
    veh = Vehicle(cfg)
    model = DistanceModel(veh, cfg.ecodrive.step_m)
    d = np.array([0.0, 3000.0, 3500.0])
    r = Route("brake", d, np.array([80.0, 0.0, 80.0]) * KMH, np.zeros(3), np.array([0, 10, 0.0]),
              flying=True)
    m = mission_from_route(r, cfg, veh.top_speed_mps)
    k = round(cfg.ecodrive.horizon_m / cfg.ecodrive.step_m)
    dp = DPController(cfg, model, 9.0e4)
    dp.reset(m)
    top = veh.num_gears - 1
    seen = 0
    for i in range(40, 60):
        grade, limit = m.horizon(i, k)
        hi, lo = band(limit, m.set_speed, cfg.ecodrive, cfg.driver.decel_mps2)
        if hi[0] < cfg.ecodrive.min_speed_kmh * KMH or hi[0] >= hi[-1]:
            continue
        # on the braking envelope: the speed now is the band's top of the step before
        v0 = float(np.sqrt(hi[0] ** 2 + 2.0 * cfg.driver.decel_mps2 * cfg.ecodrive.step_m))
        obs = Observation(i, v0, top, grade, limit, hi, lo, m.set_speed, m)
        if dp.plan(obs).feasible:
            continue
        seen += 1
        want = dp.decide(obs)
        st = model.steps(v0, want.speed, float(grade[0]))
        cost = st.energy_j + cfg.problem.shift_cost_j * (np.arange(veh.num_gears) != top)
        assert want.speed == pytest.approx(float(hi[0]), abs=1e-4)
        assert want.gear == int(np.argmin(np.where(st.feasible, cost, np.inf)))
        assert want.gear != top and cost[want.gear] < cost[top] - 1e5  # 100 kJ more regen
    assert seen >= 1
