import numpy as np
import pytest

from ecogear.cycles import load_cycle, nedc_trace, parse_cycle_csv
from ecogear.errors import EcogearError

from .conftest import error_from


def test_nedc_regulation_figures():
    c = load_cycle("nedc")
    assert c.duration_s == 1180
    # the regulation's nominal 11.01 km to its table's rounding (measured: +0.16 %)
    assert c.distance_km == pytest.approx(11.01, rel=0.002)
    assert c.distance_km == pytest.approx(11.028194, abs=1e-6)
    assert c.speed_mps.max() * 3.6 == pytest.approx(120.0)
    v = nedc_trace() * 3.6
    # ECE-15 repeats 4 times (195 s each) then EUDC (400 s)
    for k in range(1, 4):
        assert np.allclose(v[195 * k: 195 * (k + 1) + 1], v[:196])
    # gear-change plateau: 15 km/h held for 2 s at 54-56 s
    assert np.allclose(v[54:57], 15.0)
    assert np.allclose(v[780 + 336: 780 + 347], 120.0)  # EUDC 120 km/h for 10 s


@pytest.mark.parametrize("name, duration, km", [("wltc3b", 1800, 23.266278),
                                               ("udds", 1369, 11.990433)])
def test_bundled_cycles(name, duration, km):
    c = load_cycle(name)
    assert c.duration_s == duration
    assert c.distance_km == pytest.approx(km, abs=1e-6)  # vendored data: exact


def test_user_csv_kmh_grade_and_resampling(tmp_path):
    f = tmp_path / "c.csv"
    f.write_text("time_s,speed_kmh,grade\n0,0,0\n2,36,0.02\n4,36,0.02\n")
    c = parse_cycle_csv(f, 1.0)
    assert c.speed_mps.tolist() == pytest.approx([0, 5, 10, 10, 10])
    assert c.grade.tolist() == pytest.approx([0.005, 0.015, 0.02, 0.02])
    c2 = parse_cycle_csv(f, 0.5)
    assert c2.num_steps == 8
    assert load_cycle(str(f)).name == "c"


@pytest.mark.parametrize("body, msg", [
    ("", "line 1: empty file"),
    ("t,v\n0,1\n", "line 1: header needs time_s and speed_mps or speed_kmh"),
    ("time_s,speed_mps\n0,0\n1,nan\n", "line 3: non-finite value"),
    ("time_s,speed_mps\n0,0\n1,-2\n", "line 3: negative speed"),
    ("time_s,speed_mps\n0,0\n1,1\n1,2\n", "line 4: time 1.0 does not increase"),
    ("time_s,speed_mps\n0,0\n1,abc\n", "line 3: expected numbers"),
    ("time_s,speed_mps\n0,0\n1,1,5\n", "line 3: 3 fields, header has 2"),
    ("time_s,speed_mps\n0,0\n", "need at least two data rows"),
    ("time_s,speed_mps\n0,0\n1,30\n", "acceleration 30.0 m/s^2 at t=0 s"),
    ("time_s,speed_mps,grade\n0,0,0\n1,1,0.9\n", "line 3: grade 0.9"),
])
def test_bad_csv_names_the_line(tmp_path, body, msg):
    f = tmp_path / "bad.csv"
    err = error_from(f, body, lambda p: parse_cycle_csv(p, 1.0))
    assert msg in err and str(f) in err


def test_unknown_cycle_name():
    with pytest.raises(EcogearError, match="neither a bundled cycle"):
        load_cycle("ftp75")
