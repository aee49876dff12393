import dataclasses

import pytest

from ecogear.config import load_config

from .conftest import error_from, run_cli


def test_defaults_match_paper_table1():
    cfg = load_config()
    v = cfg.vehicle
    assert (v.mass_kg, v.rolling_resistance, v.transmission_efficiency) == (1533.0, 0.01, 0.96)
    assert v.gear_ratios == (3.4, 1.5)
    assert (v.final_drive, v.aero_coeff_kg_per_m) == (3.94, 0.45864)
    assert (cfg.problem.horizon, cfg.problem.dt_s) == (8, 1.0)
    assert cfg.training.softargmax_k == 10.0 and cfg.training.hidden == (64, 64)


def test_paper_preset_switches_off_extensions():
    cfg = load_config(preset="paper")
    assert cfg.problem.shift_cost_j == 0.0 and cfg.problem.min_dwell_s == 0.0
    assert cfg.training.cycles == ("nedc",)
    assert load_config().problem.shift_cost_j > 0


def test_the_paper_presets_loss_scale_is_pinned():
    """Derived from the shift cost (0 there) the paper's loss scale would be 200 J and its cap
    1 kJ; it trains at the 1 kJ and 5 kJ it had before the scale was derived."""
    from ecogear.nn.data import training_problems, training_windows
    from ecogear.nn.train import cost_scales
    from ecogear.vehicle import Vehicle

    cfg = load_config(preset="paper")
    vehicle = Vehicle(cfg)
    ws, _ = training_windows(training_problems(vehicle, ["nedc"], 8, 1.0, False, False, 0), 2)
    s = cost_scales(cfg, ws)
    assert (s["cost_scale_j"], s["cost_cap_j"]) == (1000.0, 5000.0)
    derived = cost_scales(dataclasses.replace(cfg, training=dataclasses.replace(
        cfg.training, cost_scale_j=0.0, cost_cap_j=0.0)), ws)
    assert (derived["cost_scale_j"], derived["cost_cap_j"]) == (200.0, 1000.0)


def test_file_overrides_preset(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[vehicle]\ngear_ratios = [3.0, 2.0, 1.2]\nmass_kg = 1800\n")
    cfg = load_config(f, "paper")
    assert cfg.vehicle.gear_ratios == (3.0, 2.0, 1.2)
    assert cfg.vehicle.mass_kg == 1800.0 and isinstance(cfg.vehicle.mass_kg, float)
    assert cfg.problem.shift_cost_j == 0.0  # from the preset
    assert cfg.digest() != load_config(preset="paper").digest()


@pytest.mark.parametrize(
    "body, message",
    [
        ("[vehicle]\nmas_kg = 1\n", "c.toml: vehicle.mas_kg: unknown key"),
        ("[vehical]\n", "c.toml: unknown section [vehical]"),
        ("[vehicle]\nmass_kg = 'heavy'\n", "c.toml: vehicle.mass_kg: expected a number"),
        ("[vehicle]\nmass_kg = -5\n", "c.toml: vehicle.mass_kg: must be > 0"),
        ("[vehicle]\ngear_ratios = [3.4, 0]\n", "c.toml: vehicle.gear_ratios[1]: must be > 0"),
        ("[vehicle]\ngear_ratios = [1.5, 3.4]\n", "vehicle.gear_ratios: must be in descending"),
        ("[vehicle]\ngear_ratios = []\n", "vehicle.gear_ratios: expected a non-empty list"),
        ("[vehicle]\ntransmission_efficiency = 1.2\n", "must be in (0, 1]"),
        ("[problem]\nhorizon = 8.5\n", "c.toml: problem.horizon: expected an integer"),
        ("[training]\nuse_grade = 1\n", "c.toml: training.use_grade: expected a boolean"),
        ("[training]\nrestarts = 0\n", "c.toml: training.restarts: must be > 0"),
        ("[codegen]\nprefix = 'my-ctrl'\n", "codegen.prefix: 'my-ctrl' is not a C identifier"),
        # a C identifier, but not an AUTOSAR short name (no leading, double or trailing _)
        ("[codegen]\nprefix = '_ctl'\n", "codegen.prefix: '_ctl' is not a C identifier, A2L"),
        ("[codegen]\nprefix = 'my__ctl'\n", "codegen.prefix: 'my__ctl' is not"),
        ("[codegen]\nprefix = 'ctl_'\n", "codegen.prefix: 'ctl_' is not"),
        ("[codegen]\nprefix = 'gänge'\n", "codegen.prefix: 'gänge' is not"),
        ("[codegen]\nprefix = '" + "a" * 65 + "'\n", "codegen.prefix: 'aaaa"),
        ("[vehicle\n", "c.toml: invalid TOML"),
        ("vehicle = 3\n", "c.toml: [vehicle] must be a table"),
    ],
)
def test_bad_config_names_the_field(tmp_path, body, message):
    assert message in error_from(tmp_path / "c.toml", body, load_config)


def test_cli_reports_one_line(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[motor]\npeak_power_w = 0\n")
    r = run_cli("ecogear-eval", "--config", str(f), "--no-progress")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"ecogear-eval: error: {f}: motor.peak_power_w: must be > 0, got 0.0"
    ]
    r = run_cli("ecogear-eval", "--config", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and "missing.toml: config file not found" in r.stderr
    assert "Traceback" not in r.stderr
