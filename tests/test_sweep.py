"""ecogear-sweep: the sweep file validated cell by cell before any work; on a real Ray head
(ray start --head, a second process) a small car sweep with one infeasible cell, a worker
killed mid-training and retried by Ray, and a second run that does no work."""

from __future__ import annotations

import csv
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ecogear.errors import EcogearError
from ecogear.sweep.spec import load_sweep

from .conftest import cli_argv, run_cli


def _sweep(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "sweep.toml"
    p.write_text(body)
    return p


@pytest.mark.parametrize("body, message", [
    ('seeds = [0]\n[grid]\n"vehicle.mass_kg" = [1500.0, -3.0]\n',
     "cell 1 (vehicle.mass_kg=-3.0): vehicle.mass_kg: must be > 0"),
    ('[grid]\n"vehicle.mass" = [1500.0]\n', "cell 0 (vehicle.mass=1500.0): vehicle.mass: "
                                           "unknown key"),
    ('[grid]\n"massive" = [1.0]\n', "grid.massive: expected a field as section.name"),
    ('[grid]\n"vehicle.gear_ratios" = [[4.0, 8.0]]\n',
     "cell 0 (vehicle.gear_ratios=[4.0, 8.0]): vehicle.gear_ratios: must be in descending"),
    ('seeds = [0, 0]\n', "seeds: repeated values"),
    ('seeds = "0"\n', "seeds: expected a non-empty list of integers"),
    ('cycles = ["nowhere.csv"]\n', "cycles[0]: 'nowhere.csv' is neither a bundled cycle"),
    ('baselines = ["nn"]\n', "baselines: unknown 'nn'"),
    ('previews = ["psychic"]\n', "previews: unknown 'psychic'"),
    ('epochs = 0\n', "epochs: expected an integer > 0"),
    ('target = "z80"\n', "target: unknown 'z80'"),
    ('colour = "red"\n', "unknown key 'colour'"),
    ('preset = "truck4"\nproblem_kind = 1\n', "unknown key 'problem_kind'"),
    ('preset = "bus"\n', "--preset: unknown preset 'bus'"),
    ('[grid]\n"problem.kind" = ["gearshift", "ecodrive"]\n',
     "cell 1 (problem.kind='ecodrive'): problem.kind: every cell solves the base's problem"),
    ('[grid]\n"vehicle.mass_kg" = [1500, 1500.0]\n', "[grid]: two cells give the same config"),
])
def test_a_bad_sweep_file_is_refused_naming_the_cell_and_field(tmp_path, body, message):
    path = _sweep(tmp_path, body)
    with pytest.raises(EcogearError) as e:
        load_sweep(path)
    assert message in str(e.value) and str(path) in str(e.value), str(e.value)
    assert "\n" not in str(e.value)


def test_the_grid_gives_every_combination_validated(tmp_path):
    path = _sweep(tmp_path, 'preset = "truck4"\nseeds = [0, 3]\ncycles = ["epa65"]\n'
                            '[grid]\n"vehicle.mass_kg" = [18000.0, 40000.0]\n'
                            '"problem.shift_cost_j" = [1000.0, 4000.0, 9000.0]\n')
    spec = load_sweep(path)
    assert len(spec.cells) == 6 and spec.seeds == [0, 3] and spec.cycles == ["epa65"]
    assert {(c.cfg.vehicle.mass_kg, c.cfg.problem.shift_cost_j) for c in spec.cells} == {
        (m, s) for m in (18000.0, 40000.0) for s in (1000.0, 4000.0, 9000.0)}
    assert spec.baselines == ["dp", "eco-map", "rule-tuned"]  # the gear-only problem's
    assert len({c.digest for c in spec.cells}) == 6


def test_the_cli_refuses_a_bad_cell_in_one_line_before_any_work(tmp_path):
    path = _sweep(tmp_path, '[grid]\n"motor.peak_power_w" = [60000.0, 0.0]\n')
    r = run_cli("ecogear-sweep", str(path), "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "cell 1 (motor.peak_power_w=0.0): motor.peak_power_w: must be > 0" in r.stderr
    assert not (tmp_path / "out").exists()


def test_the_local_ray_runs_its_workers_at_normal_priority(monkeypatch):
    """Ray starts workers at nice 15; a local sweep's units would then yield to anything
    else running (ecogear-sweep starts its local Ray with RAY_worker_niceness=0, unless the
    user set it)."""
    from ecogear.sweep.engine import WORKER_NICENESS, _ray_env

    monkeypatch.delenv(WORKER_NICENESS, raising=False)
    _ray_env()
    assert os.environ[WORKER_NICENESS] == "0"
    monkeypatch.setenv(WORKER_NICENESS, "10")
    _ray_env()
    assert os.environ[WORKER_NICENESS] == "10"


def test_the_cli_refuses_an_address_where_no_cluster_listens(tmp_path):
    path = _sweep(tmp_path, 'seeds = [0]\n')
    r = run_cli("ecogear-sweep", str(path), "--out", str(tmp_path / "out"), "--address",
                f"127.0.0.1:{_free_port()}")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "no Ray cluster there" in r.stderr and not (tmp_path / "out").exists()
    r = run_cli("ecogear-sweep", str(path), "--out", str(tmp_path / "out"), "--address", "head")
    assert r.returncode == 2 and "expected HOST:PORT" in r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# a head for the work, as docs/sweeps.md starts one: workers at normal priority (Ray's
# default, nice 15, starves them beside the suite's other worker: 334 s instead of 32 s)
RAY_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_AUTH_MODE": "token",
           "RAY_worker_niceness": "0"}


@pytest.fixture
def ray_head(tmp_path):
    """A Ray head of 2 CPUs on loopback, started as a user would (the venv's `ray`)."""
    ray = Path(sys.executable).with_name("ray")
    port = _free_port()
    # the cluster's token, for the head and the driver alike (a fresh machine has none in
    # ~/.ray, and a test does not write one there)
    env = {**os.environ, **RAY_ENV, "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    r = subprocess.run([str(ray), "start", "--head", f"--port={port}", "--num-cpus=2",
                        "--include-dashboard=false", "--disable-usage-stats"],
                       capture_output=True, text=True, env=env, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    try:
        yield f"127.0.0.1:{port}", env
    finally:
        subprocess.run([str(ray), "stop", "--force"], capture_output=True, env=env,
                       timeout=120)


SWEEP = """preset = "default"
seeds = [0]
cycles = ["nedc"]
baselines = ["dp", "rule"]
epochs = 2
[grid]
"problem.shift_cost_j" = [1000.0, 3000.0]
"motor.peak_power_w" = [60000.0, 3000.0]
"""


def _niceness(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])


def _kill_first_training(proc: subprocess.Popen, timeout: float = 300) -> tuple[int, int]:
    """SIGKILL the first Ray worker seen running a training (its title ray::ecogear-train);
    its pid and niceness."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout and proc.poll() is None:
        out = subprocess.run(["pgrep", "-f", "ray::ecogear-train"], capture_output=True,
                             text=True).stdout.split()
        for pid in map(int, out):
            time.sleep(2)  # mid-training, not at its start
            try:
                if b"ecogear-train" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    nice = _niceness(pid)
                    os.kill(pid, signal.SIGKILL)
                    return pid, nice
            except (FileNotFoundError, ProcessLookupError):
                pass  # that training finished meanwhile
        time.sleep(0.5)
    raise AssertionError("no training worker seen")


@pytest.mark.slow
def test_a_sweep_on_a_ray_head_survives_a_killed_worker_and_resumes(ray_head, tmp_path):
    address, env = ray_head
    path = _sweep(tmp_path, SWEEP)
    out = tmp_path / "out"
    argv = cli_argv("ecogear-sweep", str(path), "--out", str(out), "--address", address,
                    "--no-progress")
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    killed, nice = _kill_first_training(proc)
    stdout, stderr = proc.communicate(timeout=900)
    # the infeasible cells (3 kW cannot drive NEDC) fail, the others complete
    assert proc.returncode == 1, stdout + stderr
    assert killed > 0 and nice == 0  # the head's workers at normal priority
    with open(out / "results.csv") as f:
        table = list(csv.DictReader(f))
    keys = [(r["cell"], r["seed"], r["route"], r["controller"]) for r in table]
    assert len(keys) == len(set(keys))  # nothing counted twice
    ok = [r for r in table if not r["error"]]
    # the baselines drive every cell (a 3 kW car falls short of NEDC, and they say so in
    # energy); the network of an infeasible cell is never trained
    assert sorted((r["cell"], r["controller"]) for r in ok) == sorted(
        [(c, k) for c in "0123" for k in ("dp", "rule")] + [("0", "nn"), ("2", "nn")])
    failed = [r for r in table if r["error"]]
    assert sorted((r["cell"], r["controller"]) for r in failed) == [("1", "nn"), ("3", "nn")]
    assert all("cannot drive its training cycle" in r["error"] for r in failed), failed
    for r in ok:
        assert float(r["energy_kwh"]) > 0 and r["route"] == "nedc"
        if r["controller"] == "nn":
            assert float(r["gap_to_dp_pct"]) >= -1e-9 and r["saving_vs"] == "rule"
    summary = (out / "summary.md").read_text()
    assert "cannot drive its training cycle" in summary and "| nedc |" in summary
    assert (out / "saving.png").stat().st_size > 0 and (out / "gap.png").stat().st_size > 0
    # a second run of the same sweep: every unit stored, nothing trained, Ray not needed
    before = (out / "results.csv").read_text()
    t0 = time.monotonic()
    r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=120)
    took = time.monotonic() - t0
    assert r.returncode == 1 and "0 run now" in r.stdout, r.stdout + r.stderr
    assert (out / "results.csv").read_text() == before
    print(f"killed worker {killed}; second run {took:.1f} s")


@pytest.mark.parametrize("path", sorted(
    p for p in (Path(__file__).resolve().parents[1] / "examples").rglob("*.toml")
    if "sweep" in p.name or p.parent.name == "seeds"), ids=lambda p: p.stem)
def test_the_bundled_sweep_files_are_valid(path):
    spec = load_sweep(path)
    assert spec.cells and spec.seeds and spec.cycles


def test_an_eco_drive_sweep_plans_the_problems_own_units(tmp_path):
    """The sweep does not branch on the problem: an eco-drive base gets its baselines (cruise
    control, the PCC rule, dp), no preview, and the network's evaluation alone: cruise
    control (its equal trip time) runs in it anyway, and dp (its gap) once per cell with the
    baselines, not once per seed."""
    from ecogear.sweep.engine import TRAINED, plan

    quick = Path(__file__).resolve().parents[1] / "examples" / "ecodrive_quick.toml"
    path = _sweep(tmp_path, f'preset = "truck4"\nconfig = "{quick}"\nseeds = [0, 1]\n'
                            '[grid]\n"vehicle.mass_kg" = [30000.0, 40000.0]\n')
    spec = load_sweep(path)
    assert spec.previews == [None] and spec.baselines == ["cc", "pcc", "dp"]
    assert spec.cycles == ["epa65"]  # the config's routes
    units = plan(spec, tmp_path / "out")
    kinds = [u.kind for u in units]
    assert kinds == ["train"] * 4 + ["baselines"] * 2 + ["network"] * 4
    net = [u for u in units if u.kind == "network"]
    assert all(u.args[3] == ["nn"] and u.args[5] is TRAINED for u in net)
    assert all(u.args[3] == ["cc", "pcc", "dp"] for u in units if u.kind == "baselines")
    # baselines without the exact MPC: it still runs once per cell, for the networks' gap
    lean = load_sweep(_sweep(tmp_path, f'preset = "truck4"\nconfig = "{quick}"\n'
                                       'baselines = ["cc"]\n'))
    assert [u.args[3] for u in plan(lean, tmp_path / "o2") if u.kind == "baselines"] == [
        ["cc", "dp"]]
    assert {u.needs.record for u in net} == {u.record for u in units if u.kind == "train"}
    assert len({u.record for u in units}) == len(units)  # every unit its own digest
    with pytest.raises(EcogearError, match="previews: the ecodrive problem takes no speed"):
        load_sweep(_sweep(tmp_path, f'preset = "truck4"\nconfig = "{quick}"\n'
                                    'previews = ["hold"]\n'))


def test_a_network_off_the_baselines_trip_time_has_no_saving(tmp_path):
    """Eco-drive savings are at the baseline's trip time: a network whose time-weight search
    ends farther than 0.5 % from it gets no saving or gap in the table, and says why (a quick
    model once showed +4.4 % 'saved' by driving 4.4 % slower)."""
    from ecogear.sweep.engine import plan
    from ecogear.sweep.report import rows

    quick = Path(__file__).resolve().parents[1] / "examples" / "ecodrive_quick.toml"
    spec = load_sweep(_sweep(tmp_path, f'preset = "truck4"\nconfig = "{quick}"\n'))
    units = plan(spec, tmp_path / "out")

    def entry(name, time_s, time_error_pct=None):
        e = {"energy_kwh": 20.0, "objective_kwh": 20.0, "shifts": 0, "time_s": time_s,
             "saving_vs_cc_pct": 4.4, "gap_to_dp_pct": -3.9}
        return {**e, "time_error_pct": time_error_pct} if time_error_pct is not None else e

    for u in units:
        ctrls = ({"cc": entry("cc", 900.0), "dp": entry("dp", 900.0, 0.01)}
                 if u.kind == "baselines" else
                 {"nn": entry("nn", 940.0, 4.4)})
        u.result = {"ok": True, "results": {"routes": {"epa65": {"controllers": ctrls}}}}
    table = rows(spec, units)
    nn = [r for r in table if r["controller"] == "nn"]
    assert len(nn) == 1 and nn[0]["saving_pct"] is None and nn[0]["gap_to_dp_pct"] is None
    assert nn[0]["error"].startswith("not at cc's trip time: +4.40 %")
    dp = next(r for r in table if r["controller"] == "dp")
    assert dp["error"] == "" and dp["saving_pct"] == 4.4
    # at cc's trip time the network's gap is to its cell's dp, at that time
    for u in units:
        c = u.result["results"]["routes"]["epa65"]["controllers"]
        for name, at in (("nn", 20.3), ("dp", 20.0)):
            if name in c:
                c[name].update(time_error_pct=0.01, objective_at_cc_time_kwh=at)
    nn = [r for r in rows(spec, units) if r["controller"] == "nn"]
    assert nn[0]["error"] == "" and nn[0]["gap_to_dp_pct"] == pytest.approx(1.5)


def test_a_unit_runs_only_on_the_sweeps_own_source(tmp_path):
    """Every stored result is keyed by ecogear's source, and a worker whose source is not
    the driver's (the code edited during a sweep, another version on a node) runs nothing
    and stores nothing, nor does the unit that needs its training: a sweep once gave one
    seed's network other bits than a fresh training of the same config."""
    from ecogear import provenance
    from ecogear.sweep.engine import _call, plan

    quick = Path(__file__).resolve().parents[1] / "examples" / "ecodrive_quick.toml"
    spec = load_sweep(_sweep(tmp_path, f'preset = "truck4"\nconfig = "{quick}"\n'))
    now = provenance.source_files()
    edited = {**now, "package/ecodrive/loss.py": "0" * 64}
    assert provenance.changed(now, edited) == ["package/ecodrive/loss.py"]
    assert provenance.source_digest(now) != provenance.source_digest(edited)
    units, other = plan(spec, tmp_path / "out"), plan(spec, tmp_path / "out", edited)
    assert all(u.source == now for u in units)
    assert not {u.record for u in units} & {u.record for u in other}  # nothing reused
    calls = []
    ran = _call(now, lambda *a: calls.append(a) or {"ok": True}, 1)
    assert ran == {"ok": True} and calls == [(1,)]
    refused = _call(edited, lambda *a: calls.append(a) or {"ok": True}, 1)
    assert not refused["ok"] and refused["transient"] and len(calls) == 1
    assert "package/ecodrive/loss.py differ): not run" in refused["error"]
    needing = _call(now, lambda *a: calls.append(a) or {"ok": True}, refused)
    assert needing is refused and len(calls) == 1
    assert not list((tmp_path / "out").rglob("*.json"))
