import numpy as np
import pytest

from ecogear.config import load_config
from ecogear.motor import RPM, generate_map, load_map_csv, loss_model_w
from ecogear.vehicle import Vehicle

from .conftest import error_from


def test_wheel_force_matches_hand_calculation(vehicle):
    # v = 10 m/s, a = 0.5 m/s^2, flat: delta*m*a + A_v v^2 + m g f
    f = vehicle.wheel_force(np.array(10.0), np.array(0.5), np.array(0.0))
    assert f == pytest.approx(1.05 * 1533 * 0.5 + 0.45864 * 100 + 1533 * 9.81 * 0.01)
    # 5 % grade adds m g (sin a + f cos a) instead of m g f
    a = np.arctan(0.05)
    f = vehicle.wheel_force(np.array(10.0), np.array(0.0), np.array(0.05))
    assert f == pytest.approx(0.45864 * 100 + 1533 * 9.81 * (np.sin(a) + 0.01 * np.cos(a)))
    # standstill: the brakes hold the car
    assert vehicle.wheel_force(np.array(0.0), np.array(0.0), np.array(0.05)) == 0.0


def test_motor_speed_eq6(vehicle):
    w = vehicle.motor_speed(np.array(10.0))
    assert w / RPM == pytest.approx([30 * 3.94 / (np.pi * 0.3) * g * 10 for g in (3.4, 1.5)])


def test_step_table_torque_per_gear_and_regen(vehicle):
    # step from 9.75 m/s at 0.5 m/s^2 for 1 s: mid-step speed 10 m/s
    t = vehicle.step_table(np.array([9.75]), np.array([0.5]))
    f = 1.05 * 1533 * 0.5 + 0.45864 * 100 + 1533 * 9.81 * 0.01
    i = np.array([3.4, 1.5]) * 3.94
    assert t.torque_nm[0] == pytest.approx(f * 0.3 / (i * 0.96))
    assert t.speed_rad_s[0] == pytest.approx(10 * i / 0.3)
    p = vehicle.motor.power(t.torque_nm[0], t.speed_rad_s[0])
    assert t.energy_j[0] == pytest.approx(p * 1.0)
    assert t.feasible[0].all()
    # braking: regeneration with eta_t on the way back
    t = vehicle.step_table(np.array([10.5]), np.array([-1.0]))
    f = -1.05 * 1533 + 0.45864 * 100 + 1533 * 9.81 * 0.01
    assert t.torque_nm[0] == pytest.approx(f * 0.3 * 0.96 / i)
    assert (t.energy_j[0] < 0).all()
    # hard braking at speed: the motor saturates at its envelope, the brake takes the rest
    t = vehicle.step_table(np.array([25.0]), np.array([-8.0]))
    tmax = vehicle.motor.max_torque(t.speed_rad_s[0])
    assert t.torque_nm[0] == pytest.approx(-tmax)
    assert t.feasible[0].all()


def test_feasibility_speed_limit_and_envelope(vehicle):
    # 120 km/h: 1st gear over-speeds (12,000 rpm limit at ~101 km/h)
    t = vehicle.step_table(np.array([120 / 3.6]), np.array([0.0]))
    assert t.feasible[0].tolist() == [False, True]
    assert t.allowed[0].tolist() == [False, True]
    # 3 m/s^2 at 130 km/h is beyond the 80 kW envelope in every gear: saturated, and the
    # least-bad (speed-feasible) gear is allowed
    t = vehicle.step_table(np.array([130 / 3.6]), np.array([3.0]))
    assert not t.feasible[0].any()
    assert t.allowed[0].tolist() == [False, True]
    assert t.torque_nm[0, 1] == pytest.approx(vehicle.motor.max_torque(t.speed_rad_s[0, 1]))


def test_polynomial_fit_error_is_small(vehicle):
    poly = vehicle.motor.poly
    assert poly.rms_rel_error < 0.01
    assert poly.rms_error_w < 150
    m = generate_map(load_config().motor)
    assert np.max(np.abs(poly(m.torque_nm, m.speed_rad_s) - m.power_w)) == pytest.approx(
        poly.max_error_w)
    # the paper's coefficients in N*m and rpm reproduce the scaled evaluation
    rho = poly.rho_si()
    t, n = 57.0, 4321.0
    direct = sum(rho[i, j] * t**i * n**j for i in range(3) for j in range(3))
    assert direct == pytest.approx(float(poly(np.array(t), np.array(n * RPM))), rel=1e-9)


def test_default_map_is_physical():
    cfg = load_config().motor
    m = generate_map(cfg)
    mech = m.torque_nm * m.speed_rad_s
    assert np.all(m.power_w > mech)  # losses are positive everywhere
    motoring = mech > 1000
    eff = mech[motoring] / m.power_w[motoring]
    assert 0.94 < eff.max() < 0.99
    assert loss_model_w(cfg, np.array(0.0), np.array(0.0)) == cfg.constant_w


def test_user_map_csv(tmp_path):
    cfg = load_config().motor
    m = generate_map(cfg, 11, 13)
    rows = ["torque_nm,speed_rpm,power_w"] + [
        f"{t},{w / RPM},{p}" for t, w, p in zip(m.torque_nm, m.speed_rad_s, m.power_w, strict=True)
    ]
    f = tmp_path / "map.csv"
    f.write_text("\n".join(rows))
    toml = tmp_path / "c.toml"
    toml.write_text('[motor]\nmap_csv = "map.csv"\n')
    v = Vehicle(load_config(toml))
    assert v.motor.map.source == str(f)
    assert v.motor.poly.rms_rel_error < 0.01
    # efficiency form
    g = tmp_path / "eff.csv"
    g.write_text("torque_nm,speed_rpm,efficiency\n" + "\n".join(
        f"{t},{n},0.9" for t in (10, 50, 100) for n in (1000, 3000, 6000)))
    mm = load_map_csv(g)
    assert mm.power_w[0] == pytest.approx(10 * 1000 * RPM / 0.9)


@pytest.mark.parametrize("body, msg", [
    ("speed_rpm,power_w\n1,2\n", "line 1: header must have"),
    ("torque_nm,speed_rpm,power_w\n1,x,3\n", "line 2: expected numbers"),
    ("torque_nm,speed_rpm,power_w\n1,-5,3\n", "line 2: non-finite value or negative speed"),
    ("torque_nm,speed_rpm,efficiency\n1,5,1.5\n", "line 2: efficiency must be in (0, 1]"),
    ("torque_nm,speed_rpm,power_w\n1,5,3\n", "need at least 9 operating points"),
    ("", "empty motor map"),
])
def test_bad_map_csv(tmp_path, body, msg):
    f = tmp_path / "m.csv"
    err = error_from(f, body, load_map_csv)
    assert msg in err and str(f) in err


def test_any_number_of_gears(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[vehicle]\ngear_ratios = [3.6, 2.2, 1.4]\n")
    v = Vehicle(load_config(f))
    t = v.step_table(np.array([5.0, 30.0]), np.array([1.0, 0.0]))
    assert t.energy_j.shape == (2, 3)
