"""The eco-drive network's generated C: a short real training through the CLI, its routine
built for the host and every cross target, the self-tests there, the C against Python on
every window of the training routes, the closed loop in C against Python, and truck12's
routine within the Cortex-M7's flash and RAM."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import torch

from ecogear.codegen.targets import TARGETS
from ecogear.config import load_config
from ecogear.ecodrive.artifacts import load_eco_net
from ecogear.ecodrive.cruise import CruiseControl
from ecogear.ecodrive.decide import decision
from ecogear.ecodrive.features import inputs
from ecogear.ecodrive.harness import EcoCController, EcoCLib
from ecogear.ecodrive.mission import band
from ecogear.ecodrive.net import EcoNetController, first_outputs
from ecogear.ecodrive.physics import DistanceModel
from ecogear.ecodrive.setup import EcoSetup
from ecogear.ecodrive.sim import simulate
from ecogear.solvers.ecomap import EcoMapParams, EcoMapTable
from ecogear.vehicle import Vehicle

from .conftest import _generate, _need_cross_tools, run_cli

pytestmark = pytest.mark.slow

TOL_SPEED = 1e-3  # m/s, the target speed C against Python (docs/ecodrive.md)


def _setup(model) -> EcoSetup:
    import json

    from ecogear.config import config_from_dict

    manifest = json.loads((model / "manifest.json").read_text())
    cfg = config_from_dict(manifest["config"], "manifest", model)
    veh = Vehicle(cfg)
    return EcoSetup(cfg, veh, DistanceModel(veh, cfg.ecodrive.step_m),
                    EcoMapParams(**manifest["problem"]["eco_map"]), EcoMapTable(veh))


def _run(cmd) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=900)


def test_the_self_test_passes_on_the_host(eco_host):
    r = _run([str(eco_host / "build" / "ecogear_selftest")])
    assert r.returncode == 0, r.stdout + r.stderr
    assert " 0 failures" in r.stdout


@pytest.mark.parametrize("target", ["arm", "aarch64", "cortex-m7"])
def test_the_self_test_passes_on_every_target(eco_model, tmp_path_factory, target):
    _need_cross_tools()
    gen = _generate(eco_model, tmp_path_factory, target)
    r = _run(TARGETS[target].command(str(gen / "build" / "ecogear_selftest")))
    assert r.returncode == 0, r.stdout + r.stderr
    assert " 0 failures" in r.stdout


def _windows(s: EcoSetup, net) -> list[tuple]:
    """Every window of the training routes where the routine has authority, along both
    cruise control's and the network's own trajectory."""
    out = []
    for spec in s.cfg.ecodrive.training_routes:
        m = s.mission(spec)
        for ctrl in (CruiseControl(s.driver()), EcoNetController(net, s.time_weight)):
            r = simulate(m, ctrl, s.cfg, s.model, s.driver())
            gears = np.concatenate([[r.gears[0]], r.gears[:-1]])
            for i in np.flatnonzero(r.engaged):
                grade, limit = m.horizon(int(i), s.horizon)
                out.append((grade, limit, float(np.float32(r.speeds[i])), int(gears[i])))
    return out


def test_the_c_decides_as_python_on_every_window_of_the_training_routes(eco_model, eco_host):
    """Same gear (bar near-ties of the first pair's logits), the target speed within
    TOL_SPEED and so the wheel force within what that speed moves it."""
    s = _setup(eco_model)
    net = load_eco_net(eco_model, s.cfg)
    lib = EcoCLib(eco_host / "build" / "libecogear_controller.so")
    v_set = float(np.float32(s.cfg.ecodrive.set_speed_kmh / 3.6))
    lam = float(np.float32(s.time_weight))
    ws = _windows(s, net)
    hi = np.stack([band(w[1], v_set, s.cfg.ecodrive, s.cfg.driver.decel_mps2)[0] for w in ws])
    x = inputs(np.stack([w[0] for w in ws]), hi, [w[2] for w in ws], np.full(len(ws), v_set),
               np.full(len(ws), lam), [w[3] for w in ws], s.vehicle.num_gears)
    torch.set_num_threads(1)
    outs = first_outputs(net, x)
    diff_gear = near = 0
    worst_v = worst_f = 0.0
    for (grade, limit, v0, gear), out in zip(ws, outs, strict=True):
        h, lo = band(limit, v_set, s.cfg.ecodrive, s.cfg.driver.decel_mps2)
        d = decision(s.model, out, float(h[0]), float(lo[0]), v0, float(grade[0]))
        st, g, v = lib.step(grade, limit, v0, v_set, lam, gear)
        assert st in (0, 2)
        if d.margin < 1e-4:
            near += 1
            continue
        diff_gear += g != d.gear
        worst_v = max(worst_v, abs(v - d.speed))
        f = [float(s.vehicle.wheel_force(np.array(0.5 * (v0 + u)), s.model.accel(v0, u),
                                         np.array(float(grade[0])))) for u in (v, d.speed)]
        worst_f = max(worst_f, abs(f[0] - f[1]))
    assert len(ws) > 300 and diff_gear == 0
    assert worst_v <= TOL_SPEED
    assert worst_f <= s.model.delta_m * 25.0 * TOL_SPEED / s.model.step_m  # δm v Δv / Δs


def test_the_c_in_closed_loop_drives_as_python(eco_model, eco_host):
    s = _setup(eco_model)
    net = load_eco_net(eco_model, s.cfg)
    m = s.mission("epa65")
    lam = float(np.float32(s.time_weight))
    torch.set_num_threads(1)
    py = simulate(m, EcoNetController(net, lam), s.cfg, s.model, s.driver())
    c = simulate(m, EcoCController(eco_host / "build" / "libecogear_controller.so", s, lam,
                                   eco_model), s.cfg, s.model, s.driver())
    assert np.array_equal(py.gears, c.gears)
    assert np.max(np.abs(py.speeds - c.speeds)) < 0.01
    assert c.energy_j == pytest.approx(py.energy_j, rel=1e-4)
    assert c.over_violations == c.under_violations == 0


def test_truck12s_routine_fits_the_m7s_flash_and_ram(tmp_path):
    """The default horizon (1,500 m, 30 steps) and 12 gears, the network untrained (the
    sizes do not depend on the weights): under 64 KiB of flash and 4 KiB of RAM, stack
    included (GCC's -fstack-usage of the step's call chain)."""
    import dataclasses

    from ecogear.ecodrive.train import spec_for
    from ecogear.nn.artifacts import save_artifacts
    from ecogear.nn.model import GearNet
    from ecogear.problems import of_config

    _need_cross_tools()
    cfg = load_config(preset="truck12")
    cfg = dataclasses.replace(cfg, problem=dataclasses.replace(cfg.problem, kind="ecodrive"),
                              ecodrive=dataclasses.replace(cfg.ecodrive, routes=("epa65",)))
    torch.manual_seed(0)
    net = GearNet(spec_for(cfg, 12))
    metrics = {"time_weight_w": 80_000.0, "eco_map": {"hold_s": 4.0, "deadband": 0.0,
                                                      "persist": 1}}
    model = tmp_path / "eco12"
    save_artifacts(model, net, cfg, metrics, of_config(cfg).manifest_section(cfg, metrics))
    out = tmp_path / "m7"
    r = run_cli("ecogear-codegen", "--model", str(model), "--target", "cortex-m7", "--out",
                str(out), "--build")
    assert r.returncode == 0, r.stderr
    size = _run(["arm-none-eabi-size", "-A", str(out / "build" / "libecogear_controller.a")])
    sections: dict[str, int] = {}
    for line in size.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            sections[parts[0]] = sections.get(parts[0], 0) + int(parts[1])
    flash = sum(v for k, v in sections.items() if k.startswith((".text", ".rodata")))
    ram = sum(v for k, v in sections.items() if k.startswith((".data", ".bss")))
    # every frame of the routine's functions added up: a bound on any call chain's stack
    stack = sum(int(ln.split()[1]) for f in (out / "build").rglob("ecogear_controller.c.su")
                for ln in f.read_text().splitlines())
    print(f"truck12 eco-drive on the M7: flash {flash} B, RAM {ram} B, stack <= {stack} B")
    assert flash <= 64 * 1024 and ram == 4  # the integrity latch, nothing else mutable
    assert stack <= 4 * 1024


def test_a_model_of_the_earlier_speed_output_is_refused_in_one_line(eco_model, tmp_path):
    """A model whose manifest does not say its end speed is read as end_speeds reads it (the
    plain sigmoid of an earlier ecogear) would drive other speeds: evaluation and codegen
    refuse it, naming the field, and leave nothing behind."""
    import json
    import shutil

    old = tmp_path / "old"
    shutil.copytree(eco_model, old)
    manifest = json.loads((old / "manifest.json").read_text())
    del manifest["problem"]["speed_output"]
    (old / "manifest.json").write_text(json.dumps(manifest))
    for cmd in (["ecogear-codegen", "--model", str(old), "--target", "host", "--out",
                 str(tmp_path / "gen")],
                ["ecogear-eval", "--preset", "truck4", "--problem", "ecodrive", "--model",
                 str(old), "--controller", "nn", "--cycle", "epa65"]):
        r = run_cli(*cmd)
        assert r.returncode == 2, r.stdout + r.stderr
        assert "manifest.json: problem.speed_output is None" in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "gen").exists()
