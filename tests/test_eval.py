import json

import pytest

from .conftest import run_cli


@pytest.mark.slow
def test_bonmin_in_closed_loop_drives_as_the_dp(tmp_path):
    """Bonmin (CasADi's, a solve per step) on the first two urban cycles of NEDC (390 s, a
    user's CSV): its closed loop is the DP's (test_solvers checks the two window by window;
    the main job runs the whole of NEDC)."""
    from ecogear.cycles import load_cycle

    nedc = load_cycle("nedc")
    trip = tmp_path / "ece2.csv"
    trip.write_text("time_s,speed_mps\n" + "".join(
        f"{t},{float(v)!r}\n" for t, v in enumerate(nedc.speed_mps[:391])))
    out = tmp_path / "res.json"
    r = run_cli("ecogear-eval", "--cycle", str(trip), "--controller", "dp", "--controller",
                "bonmin", "--json", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    ctrls = json.loads(out.read_text())["cycles"]["ece2"]["controllers"]
    assert set(ctrls) == {"dp", "bonmin"}
    assert ctrls["dp"]["shifts"] >= 4
    assert abs(ctrls["bonmin"]["objective_kwh"] - ctrls["dp"]["objective_kwh"]) < 1e-6
    assert ctrls["bonmin"]["shifts"] == ctrls["dp"]["shifts"]


@pytest.mark.slow
def test_eval_nedc_end_to_end(tmp_path):
    out = tmp_path / "res.json"
    plots = tmp_path / "plots"
    r = run_cli("ecogear-eval", "--cycle", "nedc", "--json", str(out), "--plot", str(plots),
                "--markdown", str(tmp_path / "t.md"), "--no-progress",
                *[a for c in ("dp", "rule", "rule-tuned", "eco-map") for a in ("--controller", c)])
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    nedc = res["cycles"]["nedc"]
    assert nedc["duration_s"] == 1180
    # built from the regulation's table: 11.0282 km (+0.16 % of the nominal 11.01)
    assert nedc["distance_km"] == pytest.approx(11.028194, abs=1e-6)
    ctrls = nedc["controllers"]
    assert set(ctrls) == {"dp", "rule", "rule-tuned", "eco-map"}
    for c in ctrls.values():
        assert set(c) >= {"energy_kwh", "objective_kwh", "shifts", "infeasible_steps",
                          "solve_ms"}
        assert set(c["solve_ms"]) == {"mean", "p50", "max"}
        assert c["disallowed_steps"] == 0
        # no controller beats the full-cycle optimum
        assert c["objective_kwh"] >= nedc["full_cycle_optimum_kwh"] - 1e-9
    assert ctrls["dp"]["objective_kwh"] <= ctrls["rule"]["objective_kwh"]
    assert ctrls["dp"]["objective_kwh"] <= ctrls["eco-map"]["objective_kwh"]
    assert set(res["eco_map_params"]) == {"hold_s", "deadband", "persist"}
    assert "saving vs eco-map %" in (tmp_path / "t.md").read_text()
    eco = ctrls["eco-map"]
    for name, c in ctrls.items():  # the headline on the objective, the energy beside it
        if name == "eco-map":
            continue
        assert c["saving_vs_eco_map_pct"] == pytest.approx(
            100 * (1 - c["objective_kwh"] / eco["objective_kwh"]), abs=1e-9), name
        assert c["energy_saving_vs_eco_map_pct"] == pytest.approx(
            100 * (1 - c["energy_kwh"] / eco["energy_kwh"]), abs=1e-9), name
    for c in ctrls.values():
        shift_j = c["objective_kwh"] - c["energy_kwh"]
        assert abs(shift_j * 3.6e6 - 1500.0 * c["shifts"]) < 1e-3
    assert "nedc" in r.stdout and "full-cycle optimum" in r.stdout
    assert {p.name for p in plots.iterdir()} == {"nedc_gears.png", "nedc_operating_points.png"}
    for p in plots.iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_eval_bad_cycle_is_one_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,speed_mps\n0,0\n1,-1\n")
    r = run_cli("ecogear-eval", "--cycle", str(bad), "--controller", "rule",
                "--json", str(tmp_path / "o.json"))
    assert r.returncode == 2
    assert r.stderr.strip() == f"ecogear-eval: error: {bad}: line 3: negative speed -1"
    assert not (tmp_path / "o.json").exists()


def test_eval_plot_dir_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = run_cli("ecogear-eval", "--controller", "rule", "--plot", str(f))
    assert r.returncode == 2 and "exists and is not a folder" in r.stderr


def test_gaps_count_worse_as_positive_when_the_objective_is_negative():
    """On a long descent the car regenerates more than it uses: -2 kWh is worse than -3."""
    from ecogear.evaluate import pct_above

    assert pct_above(-2.0, -3.0) == pytest.approx(100 / 3)
    assert pct_above(3.0, 2.0) == pytest.approx(50.0)
