"""Routes along distance and the driver model (ecogear.route), the bundled truck routes and
the EPA Phase 2 grade profile."""

import json
import math
import re

import numpy as np
import pytest

from ecogear.config import load_config
from ecogear.cycles import ROUTES, epa_grade_profile, load_cycle, load_route
from ecogear.errors import EcogearError
from ecogear.route import drive, parse_route_csv
from ecogear.vehicle import Vehicle

from .conftest import error_from, run_cli

# 40 CFR 1037 Appendix IV (the Phase 2 cruise grade profile as promulgated in 2016; the
# 2021 Appendix D adds 402 m of flat road and a 0.5 % bump in front of it), distance m and
# grade %, up to 14,008 m: every row the stored public copy of the table shows.
APPENDIX_IV_HEAD = [
    (0, 0), (808, 0), (820, -0.1), (832, 0), (842, 0), (892, 0.36), (942, 0), (952, 0),
    (1006, -0.28), (1102, -1.04), (1198, -0.28), (1252, 0), (1264, 0), (1390, 0.39),
    (1458, 0.66), (1534, 1.15), (1696, 2.44), (1858, 1.15), (1934, 0.66), (2002, 0.39),
    (2128, 0), (2146, 0), (2330, -0.46), (2398, -0.69), (2478, -1.08), (2546, -1.53),
    (2698, -2.75), (2850, -1.53), (2918, -1.08), (2998, -0.69), (3066, -0.46), (3250, 0),
    (3264, 0), (3340, 0.35), (3416, 0.9), (3502, 1.59), (3588, 0.9), (3664, 0.35), (3740, 0),
    (3756, 0), (3822, -0.1), (4094, -0.69), (4176, -0.97), (4262, -1.36), (4330, -1.78),
    (4514, -3.23), (4698, -1.78), (4766, -1.36), (4852, -0.97), (4934, -0.69), (5206, -0.1),
    (5272, 0), (5322, 0), (5406, 0.1), (5498, 0.17), (5720, 0.38), (5912, 0.58), (6052, 0.77),
    (6226, 1.09), (6312, 1.29), (6436, 1.66), (6562, 2.14), (6638, 2.57), (6710, 3),
    (6762, 3.27), (6800, 3.69), (6890, 5.01), (6980, 3.69), (7018, 3.27), (7070, 3),
    (7142, 2.57), (7218, 2.14), (7344, 1.66), (7468, 1.29), (7554, 1.09), (7728, 0.77),
    (7868, 0.58), (8060, 0.38), (8282, 0.17), (8374, 0.1), (8458, 0), (8502, 0),
    (8608, -0.38), (8668, -0.69), (8852, -2.13), (9036, -0.69), (9096, -0.38), (9202, 0),
    (9214, 0), (9262, 0.26), (9316, 0.7), (9370, 0.26), (9418, 0), (9428, 0), (9496, -0.34),
    (9622, -1.33), (9748, -0.34), (9816, 0), (9826, 0), (9914, 0.37), (9968, 0.7),
    (10112, 1.85), (10256, 0.7), (10310, 0.37), (10398, 0), (10410, 0), (10498, -0.37),
    (10552, -0.7), (10696, -1.85), (10840, -0.7), (10894, -0.37), (10982, 0), (10992, 0),
    (11060, 0.34), (11186, 1.33), (11312, 0.34), (11380, 0), (11390, 0), (11438, -0.26),
    (11492, -0.7), (11546, -0.26), (11594, 0), (11606, 0), (11712, 0.38), (11772, 0.69),
    (11956, 2.13), (12140, 0.69), (12200, 0.38), (12306, 0), (12350, 0), (12434, -0.1),
    (12526, -0.17), (12748, -0.38), (12940, -0.58), (13080, -0.77), (13254, -1.09),
    (13340, -1.29), (13464, -1.66), (13590, -2.14), (13666, -2.57), (13738, -3),
    (13790, -3.27), (13828, -3.69), (13918, -5.01), (14008, -3.69),
]


@pytest.fixture(scope="module")
def trucks():
    return {p: Vehicle(load_config(preset=p)) for p in ("truck4", "truck12")}


def test_epa_profile_is_the_regulation_table():
    """T3CO's per-second samples of the cruise cycles lie on 40 CFR 1037 Appendix IV's
    table wherever this test has the table (measured: 2.6e-5 of grade at worst), the profile
    spans the cycles' 20.05 km and climbs as much as it descends."""
    d, g = epa_grade_profile()
    tab = np.array(APPENDIX_IV_HEAD, float)
    head = d <= tab[-1, 0]
    assert head.sum() > 1000
    assert np.abs(np.interp(d[head], tab[:, 0], tab[:, 1] / 100) - g[head]).max() < 3e-5
    assert d[-1] == pytest.approx(20049.78, abs=0.01)
    assert abs(np.trapezoid(g, d)) < 0.01  # net rise, m
    assert g.max() == pytest.approx(0.0496, abs=1e-4) and g.min() == pytest.approx(-0.0500,
                                                                                   abs=1e-4)


def _check_trace(route, cycle, vehicle):
    """What every driven trace must satisfy: each step feasible in some gear, within the
    driver's limits and the top speed, and the route's distance covered."""
    drv = vehicle.cfg.driver
    t = vehicle.step_table(cycle.step_speed_mps, cycle.accel_mps2, cycle.grade)
    assert t.feasible.any(axis=-1).all(), "a step beyond the vehicle at its best gear"
    assert cycle.accel_mps2.max() <= drv.accel_mps2 + 1e-9
    assert cycle.accel_mps2.min() >= -drv.decel_mps2 - 1e-9
    assert cycle.speed_mps.max() <= min(vehicle.top_speed_mps,
                                        drv.speed_limit_kmh / 3.6 or math.inf) + 1e-9
    km = route.length_m / 1000
    if route.flying:
        assert km <= cycle.distance_km <= km + cycle.speed_mps[-1] * cycle.dt_s / 1000
    else:
        assert cycle.distance_km == pytest.approx(km, abs=1e-3)
        assert cycle.speed_mps[0] == 0 and cycle.speed_mps[-1] == 0


@pytest.mark.slow  # drives every bundled route with both trucks (about 2 s a route)
@pytest.mark.parametrize("name", ROUTES)
@pytest.mark.parametrize("preset", ["truck4", "truck12"])
def test_bundled_routes_are_driven_within_the_truck(trucks, preset, name):
    vehicle = trucks[preset]
    route = load_route(name)
    cycle = load_cycle(name, 1.0, vehicle)
    _check_trace(route, cycle, vehicle)
    # every stop is kept: standing at least its time, where the route has it
    s = np.concatenate([[0.0], np.cumsum(0.5 * (cycle.speed_mps[1:] + cycle.speed_mps[:-1]))])
    for at, stop in zip(route.distance_m[1:-1], route.stop_s[1:-1], strict=True):
        if stop > 0:
            here = (np.abs(s - at) <= 1.0) & (cycle.speed_mps == 0)
            assert here.sum() >= math.ceil(stop), f"stop at {at} m not kept"
    _no_phantom_stops(route, cycle)


def _no_phantom_stops(route, cycle) -> None:
    """The car stands only at the route's stops, its start and its end (within a few
    metres)."""
    s = np.concatenate([[0.0], np.cumsum(0.5 * (cycle.speed_mps[1:] + cycle.speed_mps[:-1]))])
    stops = route.distance_m[(route.target_mps == 0) | (route.stop_s > 0)]
    stops = np.concatenate([stops, [0.0, route.distance_m[-1]]])
    stand = s[cycle.speed_mps == 0]
    far = stand[np.min(np.abs(stand[:, None] - stops[None, :]), axis=1) > 5.0]
    assert len(far) == 0, f"standstills away from any stop: {len(far)}, at {far[:5]} m"


@pytest.mark.slow
def test_the_car_stands_only_at_stops_on_every_bundled_route():
    """A lower target closer than a step's own travel once had no end speed that met it but
    standing still: longhaul-traffic stood seven times where it has no stop (every preset;
    the trucks' drives are checked in test_bundled_routes_are_driven_within_the_truck)."""
    cfg = load_config(preset="default")
    vehicle = Vehicle(cfg)
    for name in ROUTES:
        route = load_route(name)
        _no_phantom_stops(route, drive(route, vehicle, cfg.driver, 1.0))


def test_a_target_falling_metre_by_metre_is_followed_without_stopping(tmp_path, trucks):
    """Targets 0.05 km/h lower every metre from 20 m (the review's route): once driven as
    3.6, 2.2, 3.5, 3.3, 3.5, 0, 3.4, 0.2, ... km/h; the car slows along them instead."""
    f = tmp_path / "ramp.csv"
    f.write_text("<s>,<v>\n0,3.6\n" + "".join(f"{20 + k},{3.6 - 0.05 * (k + 1):.2f}\n"
                                              for k in range(10)) + "200,0\n")
    route = parse_route_csv(f)
    cycle = drive(route, trucks["truck4"], trucks["truck4"].cfg.driver, 1.0)
    v = cycle.speed_mps * 3.6
    s = np.concatenate([[0.0], np.cumsum(0.5 * (cycle.speed_mps[1:] + cycle.speed_mps[:-1]))])
    along = (s > 19.0) & (s < 30.0)
    assert v[along].min() > 3.0  # no dip towards standstill
    assert np.all(np.diff(v[along]) <= 1e-9)  # slowing, never bouncing
    _no_phantom_stops(route, cycle)


def test_the_driver_loses_speed_on_a_climb_beyond_the_power(tmp_path, trucks):
    """A 6 % climb at 90 km/h needs ~640 kW at 40 t: the 600 kW truck slows on it and
    recovers after it; a 3 % climb it holds."""
    f = tmp_path / "hill.vdri"
    f.write_text("# a test route\n<s>,<v>,<grad>,<stop>\n0,90,0,0\n3000,90,0,0\n3100,90,6,0\n"
                 "5000,90,6,0\n5100,90,0,0\n7000,90,0,0\n7100,90,3,0\n9000,90,3,0\n"
                 "9100,90,0,0\n11000,0,0,0\n")
    vehicle = trucks["truck4"]
    route = parse_route_csv(f)
    c = drive(route, vehicle, vehicle.cfg.driver, 1.0)
    _check_trace(route, c, vehicle)
    s = np.cumsum(0.5 * (c.speed_mps[1:] + c.speed_mps[:-1]))
    on_6 = (s > 3500) & (s < 5000)
    on_3 = (s > 7500) & (s < 9000)
    assert c.speed_mps[1:][on_6].min() < 80 / 3.6
    assert c.speed_mps[1:][on_3].min() > 89.9 / 3.6
    assert c.speed_mps[1:][(s > 6500) & (s < 7000)].min() > 89.9 / 3.6


def test_a_stop_in_a_vecto_file_read_as_it_is(tmp_path, trucks):
    """VECTO's column names in another order, a stop row (v = 0) with its standing time,
    comments: the truck stops there for 20 s and arrives at the end."""
    f = tmp_path / "delivery.vdri"
    f.write_text("<s>,<stop>,<grad>,<v>\n# depot\n0,0,0,50\n1000,20,0,0\n1001,0,-1,60\n"
                 "2500,0,0,0\n")
    vehicle = trucks["truck12"]
    route = parse_route_csv(f)
    c = drive(route, vehicle, vehicle.cfg.driver, 1.0)
    _check_trace(route, c, vehicle)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (c.speed_mps[1:] + c.speed_mps[:-1]))])
    standing = (np.abs(s - 1000) <= 1.0) & (c.speed_mps == 0)
    assert standing.sum() >= 20
    assert c.speed_mps.max() == pytest.approx(60 / 3.6)


def test_a_route_beyond_the_vehicle_is_refused(tmp_path, trucks):
    f = tmp_path / "wall.vdri"
    f.write_text("<s>,<v>,<grad>\n0,30,40\n500,0,40\n")
    vehicle = trucks["truck4"]
    with pytest.raises(EcogearError, match="cannot move on at 0 m .grade 40.0 %"):
        drive(parse_route_csv(f), vehicle, vehicle.cfg.driver, 1.0)


@pytest.mark.parametrize("body, want", [
    ("", "empty route"),
    ("s,v\n0,50\n100,0\n", r"line 1: header needs <s> and <v>"),
    ("<s>,<v>\n0,50\n100,nan\n", "line 3: non-finite value"),
    ("<s>,<v>\n0,50\n100,x\n", "line 3: expected numbers"),
    ("<s>,<v>\n0,50\n100,40\n100,0\n", "line 4: distance 100 m does not increase"),
    ("<s>,<v>\n5,50\n100,0\n", "line 2: the first row must be at 0 m"),
    ("<s>,<v>\n0,-5\n100,0\n", "line 2: negative speed"),
    ("<s>,<v>,<grad>\n0,50,60\n100,0,0\n", "line 2: grade 60 % beyond"),
    ("<s>,<v>\n0,50,1\n100,0\n", "line 2: 3 fields, header has 2"),
    ("<s>,<v>\n0,50\n", "need at least two rows"),
    ("<s>,<v>\n0,0\n100,0\n", "every target speed is 0"),
])
def test_bad_route_rows_are_refused_with_the_line(tmp_path, body, want):
    msg = error_from(tmp_path / "r.vdri", body, parse_route_csv)
    assert msg.startswith(f"{tmp_path / 'r.vdri'}: ")
    assert re.search(want, msg), msg


@pytest.mark.slow
def test_eval_drives_a_user_route_and_refuses_a_bad_one(tmp_path):
    """`ecogear-eval --cycle route.csv`: a route (a CSV whose header has <s>) is driven by
    the config's driver model; a bad row ends in one line naming the file and line."""
    good = tmp_path / "trip.csv"
    good.write_text("<s>,<v>,<grad>,<stop>\n0,60,0,0\n1500,60,2,0\n3000,0,0,0\n")
    # (rule rather than eco-map: eco-map's tuning on truck4's training cycles is a minute)
    r = run_cli("ecogear-eval", "--preset", "truck4", "--cycle", str(good), "--controller",
                "dp", "--controller", "rule", "--no-progress",
                "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "r.json").read_text())["cycles"]["trip"]
    assert res["distance_km"] == pytest.approx(3.0, abs=1e-3)
    assert res["controllers"]["dp"]["infeasible_steps"] == 0
    bad = tmp_path / "bad.vdri"
    bad.write_text("<s>,<v>\n0,60\n10,oops\n")
    r = run_cli("ecogear-eval", "--preset", "truck4", "--cycle", str(bad), "--controller",
                "dp", "--no-progress")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0
    assert f"{bad}: line 3: expected numbers" in r.stderr
