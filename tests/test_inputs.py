"""Inputs that are read, not guessed: paths relative to the config file, motor maps that must
cover the envelope (or say so), supplier-style map cells, speeds in the wrong unit, the
config hash, and what training reports."""

import json
from pathlib import Path

import numpy as np
import pytest

from ecogear.config import load_config
from ecogear.motor import RPM, generate_map

from .conftest import run_cli, run_main


def _map_csv(path: Path, keep=lambda t, n: True, eff: bool = False, percent: bool = False,
             blank_outside: bool = False) -> Path:
    """The default loss-model map as a user CSV, keeping the points `keep` selects."""
    cfg = load_config().motor
    m = generate_map(cfg, 21, 25)
    head = "torque_nm,speed_rpm," + ("efficiency" if eff else "power_w")
    lines = [head]
    for t, w, p in zip(m.torque_nm.tolist(), m.speed_rad_s.tolist(), m.power_w.tolist(),
                       strict=True):
        n = w / RPM
        if not keep(t, n):
            if blank_outside:
                lines.append(f"{t!r},{n!r},")
            continue
        if eff:
            mech = t * w
            if mech == 0:
                continue
            e = mech / p if mech > 0 else p / mech
            lines.append(f"{t!r},{n!r},{100 * e if percent else e!r}")
        else:
            lines.append(f"{t!r},{n!r},{p!r}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _config_with_map(tmp_path: Path, csv: Path, extra: str = "") -> Path:
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(f'[motor]\nmap_csv = "{csv.name}"\n{extra}')
    return cfg


def _error_line(r) -> str:
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.parametrize("keep, missing", [
    (lambda t, n: t >= 0, "generating torque (negative)"),
    (lambda t, n: n <= 5000, "speeds above 5000 rpm (limit 12000)"),
])
def test_a_map_short_of_the_envelope_is_refused(tmp_path, keep, missing):
    csv = _map_csv(tmp_path / "map.csv", keep)
    cfg = _config_with_map(tmp_path, csv)
    r = run_main("ecogear-eval", "--config", str(cfg), "--controller", "rule", "--no-progress")
    line = _error_line(r)
    assert line.startswith(f"ecogear-eval: error: {csv}: the map does not cover the motor's "
                           "envelope: ")
    assert missing in line and "motor.allow_extrapolation = true" in line
    ok = _config_with_map(tmp_path, csv, "allow_extrapolation = true\n")
    r = run_main("ecogear-eval", "--config", str(ok), "--controller", "rule", "--no-progress")
    assert r.returncode == 0, r.stderr


def test_empty_and_nan_cells_are_outside_the_envelope(tmp_path):
    """A supplier grid with blank cells beyond the torque limit reads like the points alone."""
    from ecogear.motor import load_map_csv

    full = load_map_csv(_map_csv(tmp_path / "a.csv"))
    cfg = load_config().motor
    grid = generate_map(cfg, 21, 25)
    tmax = np.minimum(cfg.peak_torque_nm, cfg.peak_power_w / np.maximum(grid.speed_rad_s, 1e-9))
    lines = ["torque_nm,speed_rpm,power_w"]
    for t, w, p, lim in zip(grid.torque_nm.tolist(), grid.speed_rad_s.tolist(),
                            grid.power_w.tolist(), tmax.tolist(), strict=True):
        lines.append(f"{t!r},{w / RPM!r},{p!r}")
        lines.append(f"{1.5 * lim!r},{w / RPM!r},")  # beyond the envelope: empty
        lines.append(f"{-1.5 * lim!r},{w / RPM!r},nan")
    (tmp_path / "b.csv").write_text("\n".join(lines) + "\n")
    b = load_map_csv(tmp_path / "b.csv")
    assert np.array_equal(b.power_w, full.power_w)


def test_efficiency_in_percent_is_named(tmp_path):
    from ecogear.errors import EcogearError
    from ecogear.motor import load_map_csv

    csv = _map_csv(tmp_path / "m.csv", eff=True, percent=True)
    with pytest.raises(EcogearError, match=r"line 2: efficiency [0-9.]+ is a fraction, not "
                                           r"percent \(write 0\.[0-9]+\)"):
        load_map_csv(csv)


def test_speed_in_kmh_under_a_mps_header_is_caught(tmp_path):
    csv = tmp_path / "trip.csv"
    csv.write_text("time_s,speed_mps\n0,0\n1,2\n" + "".join(
        f"{t},{min(2 * t, 240)}\n" for t in range(2, 200)))
    r = run_cli("ecogear-eval", "--cycle", str(csv), "--controller", "rule", "--no-progress")
    line = _error_line(r)
    assert line == (f"ecogear-eval: error: {csv}: line 122: speed_mps 240 m/s (864 km/h) is "
                    "implausible for a road vehicle; if the column is in km/h, name it "
                    "speed_kmh")


@pytest.mark.slow
def test_cycle_paths_in_a_config_are_relative_to_the_config_file(tmp_path):
    d = tmp_path / "project"
    d.mkdir()
    (d / "route.csv").write_text("time_s,speed_kmh\n" + "".join(
        f"{t},{50 + 30 * np.sin(t / 20):.3f}\n" for t in range(300)))
    cfg = d / "van.toml"
    cfg.write_text('[training]\ncycles = ["route.csv"]\nvalidation_cycle = "route.csv"\n'
                   "augment = false\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = run_cli("ecogear-train", "--config", str(cfg), "--out", str(elsewhere / "m"),
                "--epochs", "2", "--no-progress", cwd=elsewhere)
    assert r.returncode == 0, r.stderr
    assert "closed-loop gap to perfect-preview dp on route.csv" in r.stdout


def test_loss_model_fields_leave_the_hash_when_a_map_replaces_them(tmp_path):
    csv = _map_csv(tmp_path / "map.csv")
    a = load_config(_config_with_map(tmp_path, csv, "copper_w_per_nm2 = 0.1\n"))
    b = load_config(_config_with_map(tmp_path, csv, "copper_w_per_nm2 = 0.2\n"))
    assert a.digest() == b.digest()
    (tmp_path / "c.toml").write_text("[motor]\ncopper_w_per_nm2 = 0.2\n")
    assert load_config(tmp_path / "c.toml").digest() != load_config().digest()


@pytest.mark.slow
def test_training_reports_the_fit_and_progress_off_a_terminal(tmp_path):
    out = tmp_path / "m"
    # progress on, no tty; one short network (the default trains three)
    r = run_cli("ecogear-train", "--out", str(out), "--epochs", "10", "--restarts", "1")
    assert r.returncode == 0, r.stderr
    assert "epoch 10/10: loss " in r.stderr and "closed-loop gap on nedc" in r.stderr
    assert "motor polynomial fit to the loss-model map: RMS " in r.stdout
    fit = json.loads((out / "manifest.json").read_text())["training"]["motor_fit"]
    assert set(fit) == {"rms_error_w", "max_error_w", "rms_rel_error", "worst_torque_nm",
                        "worst_speed_rpm"}
    assert 0 < fit["rms_error_w"] < fit["max_error_w"]
