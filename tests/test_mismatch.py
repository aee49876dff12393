"""A model, a config and a library that do not belong together are refused in one line with
exit 2, naming what differs; so is a minimum dwell with the controllers that ignore it."""

import numpy as np
import pytest

from ecogear.errors import EcogearError
from ecogear.harness import CLib

from .conftest import run_cli


def _one_line_error(r, prog: str) -> str:
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), r.stderr
    return lines[0]


@pytest.mark.parametrize("toml, differs", [
    ("[problem]\nhorizon = 6\n", "problem.horizon (model 8, config 6)"),
    ("[problem]\ndt_s = 0.5\n", "problem.dt_s (model 1.0, config 0.5)"),
    ("[vehicle]\ngear_ratios = [3.6, 1.5]\n", "vehicle.gear_ratios (model [3.4, 1.5], config "
                                              "[3.6, 1.5])"),
    ("[vehicle]\nmass_kg = 2600.0\ngear_ratios = [4.2, 2.5, 1.6]\n",
     "vehicle.mass_kg (model 1533.0, config 2600.0); vehicle.gear_ratios (model [3.4, 1.5], "
     "config [4.2, 2.5, 1.6])"),
])
def test_config_for_another_problem_is_refused(trained_model, tmp_path, toml, differs):
    cfg = tmp_path / "other.toml"
    cfg.write_text(toml)
    r = run_cli("ecogear-eval", "--config", str(cfg), "--controller", "nn", "--model",
                str(trained_model), "--no-progress")
    line = _one_line_error(r, "ecogear-eval")
    assert line.endswith(f"trained for another vehicle or problem than the config: {differs}")


def test_library_for_another_gear_count_is_refused(host, tmp_path):
    cfg = tmp_path / "van.toml"
    cfg.write_text("[vehicle]\ngear_ratios = [4.2, 2.5, 1.6]\n")
    lib = host / "build" / "libecogear_controller.so"
    r = run_cli("ecogear-eval", "--config", str(cfg), "--controller", "c", "--c-lib", str(lib),
                "--no-progress")
    line = _one_line_error(r, "ecogear-eval")
    assert line.endswith("built for horizon 8 and 2 gears, the config has 8 and 3")


def test_library_from_another_model_is_refused(trained_model, decay_host):
    lib = decay_host / "build" / "libecogear_controller.so"
    r = run_cli("ecogear-eval", "--controller", "c", "--c-lib", str(lib), "--model",
                str(trained_model), "--no-progress")
    line = _one_line_error(r, "ecogear-eval")
    assert "generated from another model (weights " in line
    assert f"than --model {trained_model}" in line


def test_bindings_check_lengths_before_every_call(host):
    lib = CLib(host / "build" / "libecogear_controller.so")
    assert (lib.horizon, lib.num_gears, lib.num_inputs) == (8, 2, 18)
    z = np.zeros(8, np.float32)
    with pytest.raises(EcogearError, match=r"expects windows of 8 steps, got shape \[7\]"):
        lib.step(z[:7], z, 0)
    with pytest.raises(EcogearError, match=r"expects windows of 8 steps, got shape \[2, 8\]"):
        lib.plan(z, np.zeros((2, 8)), 0)


def test_dwell_with_network_controllers_is_refused(trained_model, tmp_path):
    cfg = tmp_path / "dwell.toml"
    cfg.write_text("[problem]\nmin_dwell_s = 3.0\n")
    r = run_cli("ecogear-eval", "--config", str(cfg), "--controller", "nn", "--model",
                str(trained_model), "--no-progress")
    assert _one_line_error(r, "ecogear-eval").endswith(
        "--controller nn: problem.min_dwell_s = 3: the network does not honour a minimum "
        "dwell (dp, bonmin, the rules and the generated DP routine do); set it to 0")
    r = run_cli("ecogear-train", "--config", str(cfg), "--out", str(tmp_path / "m"),
                "--epochs", "1", "--no-progress")
    assert "problem.min_dwell_s = 3: the network and the C generated from it do not honour" \
        in _one_line_error(r, "ecogear-train")
    assert not (tmp_path / "m").exists()
    # dp honours it, and the overrides it caused are reported
    out = tmp_path / "r.json"
    r = run_cli("ecogear-eval", "--config", str(cfg), "--controller", "dp", "--controller",
                "rule", "--json", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "dwell overrides" in r.stdout
