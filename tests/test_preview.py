"""Preview models: the windows each gives, the recorded-CSV format, evaluation that books
energy on the true trace, training for a preview, and the generated C predictor against
Python on host and ARM."""

import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ecogear.config import load_config
from ecogear.controllers import DPController
from ecogear.cycles import CAR_CYCLES, Cycle, load_cycle
from ecogear.errors import EcogearError
from ecogear.harness import CLib
from ecogear.nn.artifacts import load_model
from ecogear.nn.closed_loop import MARGIN_GRID, first_logits_table
from ecogear.nn.controller import NNController
from ecogear.nn.decision import shielded_argmax, with_margin
from ecogear.preview import Preview, measured_signals, parse_recorded_csv, preview_from
from ecogear.problem import CycleProblem, costs_from
from ecogear.sim import simulate
from ecogear.solvers.rules import RuleController, RuleParams
from ecogear.vehicle import Vehicle

from .conftest import DECAY_MARGIN, host_and_target_lines, run_cli, run_main

C_DIR = Path(__file__).parent / "c"
ARM_CC = ["arm-linux-gnueabihf-gcc", "-std=c99", "-O2", "-fno-math-errno",
          "-mcpu=cortex-a15", "-mfpu=neon-vfpv4",
          "-mfloat-abi=hard", "-static"]


def _preview(model: str, **kw) -> Preview:
    cfg = load_config()
    cfg = dataclasses.replace(cfg, preview=dataclasses.replace(cfg.preview, model=model, **kw))
    return preview_from(cfg, Vehicle(cfg).top_speed_mps)


def _problem(model: str, cycle: str = "udds", **kw) -> CycleProblem:
    cfg = load_config()
    return CycleProblem(load_cycle(cycle), Vehicle(cfg), cfg.problem.horizon,
                        _preview(model, **kw))


# ------------------------------------------------------------------------ the preview models

def test_perfect_preview_is_the_true_window(nedc_problem):
    p = _problem("perfect", "nedc")
    for t in (0, 100, 600, nedc_problem.num_steps - 1):
        a, b = p.window(t), nedc_problem.true_window(t)
        assert np.array_equal(a.speed_mps, b.speed_mps)
        assert np.array_equal(a.accel_mps2, b.accel_mps2)
        assert np.array_equal(a.table.energy_j, b.table.energy_j)


def test_measured_signals_are_speed_now_and_last_step():
    c = load_cycle("udds")
    v, a = measured_signals(c)
    assert a[0] == 0.0
    t = 50
    assert v[t] == np.float32(c.speed_mps[t])
    assert a[t] == np.float32((c.speed_mps[t] - c.speed_mps[t - 1]) / c.dt_s)


def test_hold_is_constant_speed():
    p = _problem("hold")
    sp, ac, _ = p.windows_arrays()
    assert np.array_equal(sp, np.repeat(p.speed_now[:, None], p.horizon, 1))
    assert not ac.any()


@pytest.mark.parametrize("model", ["const-accel", "decay"])
def test_extrapolation_follows_its_gains_and_stays_in_range(model):
    p = _problem(model)
    pv = p.preview
    sp, ac, _ = p.windows_arrays()
    gains = pv.gains()
    if model == "decay":
        assert np.allclose(gains, 0.6 ** np.arange(1, 9))
    else:
        assert np.array_equal(gains, np.ones(8))
    assert sp.min() >= 0 and sp.max() <= pv.top_speed
    assert np.array_equal(sp[:, 0], p.speed_now)
    # each step ends where the next starts
    assert np.allclose(sp[:, 1:], sp[:, :-1] + ac[:, :-1] * p.cycle.dt_s, atol=1e-9)
    # unclipped steps accelerate at a_last * gain; clipped ones end on 0 (a stop)
    want = p.accel_last[:, None] * gains
    clipped = ~np.isclose(ac, want, atol=1e-12)
    assert clipped.any(), "UDDS decelerates into stops: some extrapolations must clip at 0"
    end = sp + ac * p.cycle.dt_s
    assert np.allclose(end[clipped], 0.0, atol=1e-9)


def test_planner_error_grows_with_look_ahead_and_is_consistent():
    sigma = 2.0
    p = _problem("planner", "wltc3b", planner_error_mps=sigma)
    sp, ac, _ = p.windows_arrays()
    n, dt = p.horizon, p.cycle.dt_s
    steps = p.num_steps
    ahead = sp[:, 1:]  # predicted speeds at t+1..t+N-1
    idx = np.arange(steps)[:, None] + np.arange(1, n)
    truth = np.concatenate([p.cycle.speed_mps, np.zeros(n + 1)])[idx]
    err = ahead - truth
    assert np.array_equal(sp[:, 0], p.speed_now)  # the speed now is measured, not predicted
    moving = truth > 5.0  # away from the clip at 0
    std = [err[:, k][moving[:, k]].std() for k in range(n - 1)]
    assert all(b > a for a, b in zip(std, std[1:], strict=False))
    # the error at the horizon's end is about sigma (k/N scaling, unit OU process)
    assert 0.7 * sigma * (n - 1) / n < std[-1] < 1.3 * sigma * (n - 1) / n
    # consistent: the prediction of the same instant made one step later moves by
    # sigma / N * e (the error shrinks by one step of look-ahead), never jumps
    later = sp[1:, 1:-1] - sp[:-1, 2:]
    assert np.abs(later[moving[1:, :-1] & moving[:-1, 1:]]).max() < 5 * sigma / n
    # the accelerations are the differences of the predicted speeds
    assert np.allclose(sp[:, 1:], sp[:, :-1] + ac[:, :-1] * dt)


def test_planner_realisations_differ_and_repeat():
    a = _problem("planner", "nedc").windows_arrays()[0]
    b = _problem("planner", "nedc").windows_arrays()[0]
    c = _problem("planner", "nedc", planner_seed=1).windows_arrays()[0]
    pv = dataclasses.replace(_preview("planner"), realisation=1)
    cfg = load_config()
    d = CycleProblem(load_cycle("nedc"), Vehicle(cfg), 8, pv).windows_arrays()[0]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, d)


# --------------------------------------------------------------- recorded predictions (CSV)

def _write_recorded(folder: Path, cycle: str, ahead: np.ndarray, dt: float = 1.0) -> Path:
    folder.mkdir(exist_ok=True)
    n = ahead.shape[1]
    lines = ["time_s," + ",".join(f"speed_{k}_mps" for k in range(1, n + 1))]
    lines += [f"{t * dt:g}," + ",".join(repr(float(v)) for v in row)
              for t, row in enumerate(ahead)]
    path = folder / f"{cycle}.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_recorded_preview_reads_back_what_was_logged(tmp_path):
    planner = _problem("planner", "nedc")
    sp, ac, _ = planner.windows_arrays()
    ahead = np.concatenate([sp[:, 1:], (sp[:, -1] + ac[:, -1])[:, None]], axis=1)
    _write_recorded(tmp_path / "rec", "nedc", ahead)
    cfg = load_config()
    pc = dataclasses.replace(cfg.preview, model="recorded", recorded_dir="rec")
    pv = Preview(pc, 8, 1.0, _preview("hold").top_speed, str(tmp_path))
    rec = CycleProblem(load_cycle("nedc"), Vehicle(cfg), 8, pv).windows_arrays()
    assert np.allclose(rec[0], sp, atol=1e-12) and np.allclose(rec[1], ac, atol=1e-12)


def _cell_set(rows: list[str], i: int, col: int, value: str) -> list[str]:
    parts = rows[i].split(",")
    parts[col] = value
    return rows[:i] + [",".join(parts)] + rows[i + 1:]


@pytest.mark.parametrize("edit, message", [
    (lambda rows: ["time_s,speed_1_mps"] + rows[1:], "line 1: header must be time_s,speed_1_mps,"),
    (lambda rows: rows[:-1], "prediction rows, the cycle nedc has 1180 decision times"),
    (lambda rows: _cell_set(rows, 5, 0, "9"), "line 6: time_s 9, expected 4"),
    (lambda rows: _cell_set(rows, 3, 8, "-1"), "line 4: predicted speed outside [0, 63.8] m/s"),
    (lambda rows: _cell_set(rows, 3, 8, "nan"), "line 4: non-finite value"),
    (lambda rows: _cell_set(rows, 3, 1, "30"), "line 4: speed_1_mps implies 30.0 m/s^2, beyond"),
    (lambda rows: rows[:3] + [rows[3] + ",1"] + rows[4:], "line 4: 10 fields, header has 9"),
])
def test_recorded_csv_errors_name_the_line(tmp_path, edit, message):
    ahead = np.repeat(load_cycle("nedc").step_speed_mps[:, None], 8, 1)
    path = _write_recorded(tmp_path, "nedc", ahead)
    rows = path.read_text().splitlines()
    path.write_text("\n".join(edit(rows)) + "\n")
    with pytest.raises(EcogearError, match="^" + str(path).replace(".", r"\.") + ": ") as e:
        parse_recorded_csv(path, load_cycle("nedc"), 8, _preview("hold").top_speed)
    assert message in str(e.value)


def test_recorded_needs_its_folder(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[preview]\nmodel = "recorded"\n')
    r = run_main("ecogear-eval", "--config", str(cfg), "--controller", "rule")
    assert r.returncode == 2
    assert r.stderr.strip() == (f"ecogear-eval: error: {cfg}: preview.recorded_dir: needed "
                                "for preview.model = 'recorded' (a folder of CYCLE.csv "
                                "prediction logs)")
    r = run_main("ecogear-eval", "--preview", "recorded", "--controller", "rule")
    assert r.returncode == 2 and "--preview recorded: needs preview.recorded_dir" in r.stderr
    cfg.write_text('[preview]\nmodel = "crystal-ball"\n')
    r = run_main("ecogear-eval", "--config", str(cfg), "--controller", "rule")
    assert r.returncode == 2 and "preview.model: unknown model 'crystal-ball'" in r.stderr


# ---------------------------------------------------------------------------- evaluation

def test_energy_and_feasibility_are_booked_on_the_true_trace(costs):
    # Launches at 2.8 m/s^2: beyond 2nd gear's torque (about 2.3 m/s^2), so only 1st gear
    # can follow them.
    v = np.concatenate([np.zeros(5), np.arange(1, 11) * 2.8, np.full(20, 28.0),
                        28.0 - np.arange(1, 11) * 2.8, np.zeros(5), np.arange(1, 11) * 2.8])
    cfg = load_config()
    cycle = Cycle("launches", 1.0, v, np.zeros(len(v) - 1))
    p = CycleProblem(cycle, Vehicle(cfg), 8, _preview("hold"))
    r = simulate(p, DPController(costs), costs)
    idx = np.arange(p.num_steps)
    assert r.energy_j == pytest.approx(p.table.energy_j[idx, r.gears].sum(), rel=1e-12)
    assert r.infeasible_steps == np.count_nonzero(~p.table.feasible[idx, r.gears])
    assert r.disallowed_steps == np.count_nonzero(~p.table.allowed[idx, r.gears])
    # the hold preview hides every acceleration from the DP: it picks gears the true steps
    # cannot follow, and they are counted, not hidden
    assert r.disallowed_steps > 0
    truth = CycleProblem(p.cycle, p.vehicle, p.horizon)
    assert simulate(truth, DPController(costs), costs).disallowed_steps == 0


def test_rule_reads_the_current_step_whatever_the_preview(costs, vehicle):
    rule = RuleController(vehicle, RuleParams(0.3, 0.3, 0.1))
    a = simulate(_problem("hold", "nedc"), rule, costs)
    b = simulate(_problem("perfect", "nedc"), rule, costs)
    assert np.array_equal(a.gears, b.gears)


@pytest.mark.slow
def test_eval_preview_override_and_json(tmp_path):
    out = tmp_path / "r.json"
    plots = tmp_path / "plots"
    r = run_cli("ecogear-eval", "--preview", "decay", "--cycle", "nedc", "--controller", "dp",
                "--controller", "rule", "--json", str(out), "--plot", str(plots),
                "--no-progress")
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["preview"] == {"model": "decay", "decay_per_s": 0.6}
    nedc = res["cycles"]["nedc"]
    dp = nedc["controllers"]["dp"]
    # the DP fed a predicted window is worse than the DP with the true future
    assert dp["objective_kwh"] > nedc["perfect_dp_objective_kwh"]
    assert dp["gap_to_perfect_dp_pct"] == pytest.approx(
        100 * (dp["objective_kwh"] / nedc["perfect_dp_objective_kwh"] - 1), rel=1e-9)
    assert {"dwell_overrides", "infeasible_steps", "disallowed_steps"} <= set(dp)
    assert (plots / "nedc_preview.png").read_bytes()[:4] == b"\x89PNG"


# -------------------------------------------------------------------------- the shift margin

def test_margin_keeps_the_current_gear_unless_another_is_clearly_better():
    z = np.array([[1.0, 1.3], [1.0, 1.6]], np.float32)
    allowed = np.array([True, True])
    assert [shielded_argmax(with_margin(r, 0, 0.5), allowed) for r in z] == [0, 1]
    assert [shielded_argmax(with_margin(r, 0, 0.0), allowed) for r in z] == [1, 1]
    # the margin never overrides the shield
    assert shielded_argmax(with_margin(z[0], 0, 5.0), np.array([False, True])) == 1


# ------------------------------------------------------------------ training for a preview

def test_decay_model_records_its_preview_and_margin(decay_model):
    net, manifest = load_model(decay_model)
    assert manifest["preview"] == {"model": "decay", "decay_per_s": 0.6}
    assert manifest["config"]["preview"]["model"] == "decay"
    assert manifest["controller"] == {"shift_margin": DECAY_MARGIN}
    # its inputs were the decay windows: the controller gets the same in closed loop
    ctrl = NNController.from_dir(str(decay_model), Vehicle(load_config()))
    assert ctrl.shift_margin == DECAY_MARGIN


def test_tuned_margin_is_the_best_of_the_grid(trained_model):
    """The tuning itself: re-scored in closed loop on the training cycles, independently of
    what the manifest records, the tuned margin drives no worse than the smallest and the
    largest margin of the grid."""
    from ecogear.nn.closed_loop import ClosedLoopScore

    net, manifest = load_model(trained_model)
    tuned = manifest["controller"]["shift_margin"]
    assert tuned in MARGIN_GRID and len(manifest["training"]["shift_margin_gap_pct"]) == \
        len(MARGIN_GRID)
    cfg = load_config()
    vehicle = Vehicle(cfg)
    problems = [CycleProblem(load_cycle(c), vehicle, 8) for c in cfg.training.cycles]
    others = [m for m in (MARGIN_GRID[0], MARGIN_GRID[-1]) if m != tuned]
    gaps = ClosedLoopScore(problems, costs_from(cfg)).gaps(net, [tuned, *others]).mean(axis=1)
    assert all(gaps[0] <= g for g in gaps[1:]), dict(zip([tuned, *others], gaps, strict=True))


# ------------------------------------------------------------- the C predictor and margin

def _measured_rows(cycles=CAR_CYCLES):
    rows = []
    for name in cycles:
        v, a = measured_signals(load_cycle(name))
        for t in range(len(v)):
            for g in range(2):
                rows.append((g, np.float32(v[t]), np.float32(a[t]), name, t))
    return rows


def _records(rows) -> str:
    def hx(x: np.float32) -> str:
        return f"{np.array(x, np.float32).view(np.uint32):08x}"

    return "".join(f"{g} {hx(v)} {hx(a)}\n" for g, v, a, _, _ in rows)


def test_c_predictor_matches_python_on_every_window(decay_host):
    lib = CLib(decay_host / "build" / "libecogear_controller.so")
    assert lib.has_predictor and lib.preview == {"model": "decay", "decay_per_s": 0.6}
    cfg = load_config()
    vehicle = Vehicle(cfg)
    pv = _preview("decay")
    differ = total = 0
    for name in CAR_CYCLES:
        p = CycleProblem(load_cycle(name), vehicle, 8, pv)
        sp, ac, _ = p.windows_arrays()
        for t in range(p.num_steps):
            st, s, a = lib.predict(p.speed_now[t], p.accel_last[t])
            assert st == 0
            # bit for bit: the same double operations, rounded to float32 on the way out
            differ += int(not (np.array_equal(s, sp[t].astype(np.float32))
                               and np.array_equal(a, ac[t].astype(np.float32))))
            total += 1
    print(f"C predictor vs Python: {differ} of {total} windows differ after float32 rounding")
    assert total > 4000 and differ == 0


def test_c_decides_as_python_in_closed_loop_from_measured_signals(decay_model, decay_host):
    """nn (PyTorch on Python's predicted window) and c (the routine predicting its own window
    from speed now and last acceleration, with the shift margin) over the bundled cycles."""
    lib = decay_host / "build" / "libecogear_controller.so"
    out = decay_host.parent / "cl.json"
    cfg = decay_model.parent / "decay.toml"
    r = run_cli("ecogear-eval", "--config", str(cfg), "--cycle", "nedc", "--cycle", "wltc3b",
                "--cycle", "udds", "--controller", "nn", "--controller", "c", "--model",
                str(decay_model), "--c-lib", str(lib), "--json", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["preview"]["model"] == "decay"
    for name, cyc in res["cycles"].items():
        nn, c = cyc["controllers"]["nn"], cyc["controllers"]["c"]
        assert nn["energy_kwh"] == c["energy_kwh"] and nn["shifts"] == c["shifts"], name


def test_every_gear_from_measured_signals_matches_python_on_host_and_arm(
        decay_model, decay_host, decay_arm, tmp_path):
    """Every decision time of the bundled cycles from both gears: the C predictor's window
    (bit patterns) and step_measured's gear are the same on host and ARM under qemu, and the
    gear is PyTorch's (with the margin and shield) wherever PyTorch's top-2 margin is not a
    near-tie."""
    rows = _measured_rows()
    rec = tmp_path / "measured.txt"
    rec.write_text(_records(rows))
    h, a = tmp_path / "pred_host", tmp_path / "pred_arm"
    subprocess.run(["gcc", "-std=c99", "-O2", "-fno-math-errno",
                    f"-I{decay_host}", f"-I{decay_host / 'runtime'}",
                    str(C_DIR / "predict_all.c"), str(decay_host / "ecogear_controller.c"),
                    str(decay_host / "ecogear_weights.c"), "-o", str(h)], check=True)
    subprocess.run(ARM_CC + [f"-I{decay_arm}", str(C_DIR / "predict_all.c"),
                             str(decay_arm / "build" / "libecogear_controller.a"), "-o", str(a)],
                   check=True)
    lines_h, lines_a = host_and_target_lines(h, a, rec)
    assert len(lines_h) == len(rows) == len(lines_a)
    assert lines_h == lines_a
    net, manifest = load_model(decay_model)
    margin = manifest["controller"]["shift_margin"]
    cfg = load_config()
    vehicle = Vehicle(cfg)
    pv = _preview("decay")
    tables = {n: (CycleProblem(load_cycle(n), vehicle, 8, pv)) for n in CAR_CYCLES}
    logits = {n: first_logits_table(net, p) for n, p in tables.items()}
    mismatches = []
    for line, (g, _, _, name, t) in zip(lines_h, rows, strict=True):
        st, gear = (int(x) for x in line.split()[-2:])
        z = with_margin(logits[name][t, g], g, margin)
        want = shielded_argmax(z, tables[name].window(t).table.allowed[0])
        top = np.sort(z)
        if gear != want and top[-1] - top[-2] >= 1e-5:
            mismatches.append((name, t, g, gear, want))
        assert st in (0, 2)
    print(f"{len(rows)} measured-signal calls: host == ARM; {len(mismatches)} differ from "
          "PyTorch beyond near-ties")
    assert not mismatches
