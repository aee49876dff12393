"""Reliability: interrupted training resumes to the same weights; codegen replaces all of OUT
on changed inputs; the generated C on hostile inputs (hypothesis through ctypes, libFuzzer
with ASan+UBSan), under sanitizers and valgrind, and the same gear on host and every target
for every window of every cycle (the instruction count over every window: ecogear-bench,
tests/test_bench.py)."""

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ecogear.codegen.targets import TARGETS
from ecogear.config import load_config
from ecogear.cycles import CAR_CYCLES, load_cycle
from ecogear.harness import CLib
from ecogear.problem import CycleProblem
from ecogear.vehicle import Vehicle

from .conftest import cli_argv, host_and_target_lines, run_cli, target_cc

C_DIR = Path(__file__).parent / "c"
# the guard's top speed: the car's (its motor's top speed in top gear, 63.79 m/s), not
# a round figure (230 km/h let hypothesis find a window the C rightly held)
TOP = Vehicle(load_config()).top_speed_mps


# ---------------------------------------------------------------- training: interrupt, resume

# two restarts of 20 epochs: an interruption in the second resumes across the first
TRAIN = ("--epochs", "20", "--restarts", "2", "--no-progress")


def _default_sigint() -> None:
    # a suite started in the background (`cmd &` without job control) hands its children
    # SIGINT ignored, and Python then installs no KeyboardInterrupt handler: the training
    # would rightly run on through the test's Ctrl-C
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _train(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(cli_argv("ecogear-train", "--out", str(out), *TRAIN, *extra),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)


def _checkpoint_epoch(path: Path) -> int:
    try:
        return int(torch.load(path, weights_only=False)["epoch"])
    except Exception:  # noqa: BLE001 - not there yet
        return -1


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full") / "m"
    p = _train(out)
    assert p.wait(timeout=600) == 0, p.stderr.read()
    assert not (out / "checkpoint.pt").exists()  # removed once the artifacts are written
    return json.loads((out / "manifest.json").read_text())["weights_sha256"]


@pytest.mark.slow
@pytest.mark.parametrize("sig, restart", [(signal.SIGINT, 0), (signal.SIGTERM, 1)])
def test_interrupted_training_resumes_to_the_same_weights(sig, restart, uninterrupted,
                                                           tmp_path):
    """Interrupted in the first restart or in the second (the first one's finished
    checkpoint reused), resumed, it ends with the uninterrupted run's weights."""
    out = tmp_path / "m"
    ck = out / ("checkpoint.pt" if restart == 0 else "checkpoint.r1.pt")
    p = _train(out)
    deadline = time.time() + 300
    while _checkpoint_epoch(ck) < 5:
        assert p.poll() is None and time.time() < deadline, "training ended before epoch 5"
        time.sleep(0.2)
    p.send_signal(sig)
    assert p.wait(timeout=120) == 130
    err = p.stderr.read().strip()
    assert "interrupted; " in err and f"of restart {restart + 1}/2 are in {ck}, continue " \
        "with --resume" in err, err
    assert "\n" not in err
    assert not (out / "manifest.json").exists()  # no half-finished model
    done = _checkpoint_epoch(ck)
    assert 5 <= done < 20
    r = run_cli("ecogear-train", "--out", str(out), *TRAIN, "--resume")
    assert r.returncode == 0, r.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    # the epochs taken from checkpoints: the first restart's 20 when the second was cut
    assert manifest["training"]["resumed_from_epoch"] == done + 20 * restart
    assert manifest["weights_sha256"] == uninterrupted
    assert sorted(f.name for f in out.iterdir() if "checkpoint" in f.name) == []


@pytest.mark.slow
def test_resume_refuses_a_missing_or_foreign_checkpoint(tmp_path):
    r = run_cli("ecogear-train", "--out", str(tmp_path / "m"), "--resume")
    assert r.returncode == 2 and "checkpoint.pt not found" in r.stderr
    out = tmp_path / "m2"
    p = _train(out)
    while _checkpoint_epoch(out / "checkpoint.pt") < 1:
        assert p.poll() is None
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=120) == 130
    r = run_cli("ecogear-train", "--out", str(out), "--preset", "paper", "--resume")
    assert r.returncode == 2 and "written with a different configuration" in r.stderr
    (out / "checkpoint.pt").write_bytes(b"junk")
    r = run_cli("ecogear-train", "--out", str(out), "--resume")
    assert r.returncode == 2 and "not a readable checkpoint" in r.stderr


def test_codegen_on_changed_inputs_replaces_everything(trained_model, tmp_path):
    out = tmp_path / "g"
    assert run_cli("ecogear-codegen", "--model", str(trained_model), "--target", "host",
                   "--out", str(out)).returncode == 0
    (out / "stale.txt").write_text("from before")
    r = run_cli("ecogear-codegen", "--model", str(trained_model), "--target", "host",
                "--out", str(out), "--prefix", "other")
    assert r.returncode == 0 and "written" in r.stdout
    assert not (out / "stale.txt").exists() and not (out / "ecogear_controller.c").exists()
    assert (out / "other_controller.c").is_file()


# ---------------------------------------------------------------- the C on hostile inputs

floats32 = st.floats(width=32, allow_nan=True, allow_infinity=True, allow_subnormal=True)
plausible = st.floats(min_value=-12.0, max_value=float(np.float32(TOP + 5)), width=32)
preview = st.lists(st.one_of(floats32, plausible), min_size=8, max_size=8)


@pytest.fixture(scope="module")
def reference(trained_model, host):
    """What the routine must answer on a valid window: ONNX Runtime's first-pair logits with
    the model's shift margin, restricted to the Python vehicle model's allowed gears."""
    import onnxruntime as ort

    from ecogear.nn.decision import shielded_argmax, with_margin
    from ecogear.nn.manifest import read_manifest

    margin = read_manifest(trained_model)["controller"]["shift_margin"]
    sess = ort.InferenceSession(str(trained_model / "model.onnx"),
                                providers=["CPUExecutionProvider"])
    vehicle = Vehicle(load_config())

    def want(s: np.ndarray, a: np.ndarray, gear: int) -> tuple[int, int] | None:
        """(status, gear), or None on a near-tie (top-2 within 1e-5)."""
        x = np.concatenate([s, a, np.eye(2, dtype=np.float32)[gear]])[None]
        z = with_margin(sess.run(["logits"], {"x": x})[0][0, 0], gear, margin)
        top = np.sort(z)
        if top[-1] - top[-2] < 1e-5:
            return None
        allowed = vehicle.step_table(s[:1].astype(np.float64), a[:1].astype(np.float64)
                                     ).allowed[0]
        g = shielded_argmax(z, allowed)
        return (0 if g == int(np.argmax(z)) else 2), g

    return CLib(host / "build" / "libecogear_controller.so"), want


@settings(max_examples=4000, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(speed=preview, accel=preview, gear=st.integers(-3, 4))
def test_step_on_any_input_through_ctypes(reference, speed, accel, gear):
    """Hostile floats and gears: out of range ones give ERR_ARG or HELD as specified, and
    every valid window gets ONNX Runtime's gear with the margin and the Python shield."""
    lib, want = reference
    s, a = np.array(speed, np.float32), np.array(accel, np.float32)
    status, nxt = lib.step(s, a, gear)
    again = lib.step(s, a, gear)
    assert again == (status, nxt)  # deterministic
    if gear < 0 or gear > 1:
        assert (status, nxt) == (-1, -99)
        return
    ok = bool(np.all((s >= 0) & (s <= np.float32(TOP)) & (a >= -10) & (a <= 10)))
    if not ok:
        assert (status, nxt) == (1, gear)
        return
    expected = want(s, a, gear)
    if expected is not None:
        assert (status, nxt) == expected


def test_libfuzzer_with_asan_and_ubsan_finds_nothing(host, tmp_path):
    exe = tmp_path / "fuzz_step"
    subprocess.run(["clang", "-std=c99", "-O1", "-g", "-fno-math-errno",
                    "-fsanitize=fuzzer,address,undefined",
                    "-fno-sanitize-recover=all", f"-I{host}", f"-I{host / 'runtime'}",
                    str(C_DIR / "fuzz_step.c"), str(host / "ecogear_controller.c"),
                    str(host / "ecogear_weights.c"), "-o", str(exe)], check=True)
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    seed = np.concatenate([np.full(8, 12.0, np.float32), np.zeros(8, np.float32)]).tobytes()
    (corpus / "cruise").write_bytes(seed + b"\x01\x00\x00\x00")
    r = subprocess.run([str(exe), "-max_total_time=12", "-timeout=5", "-print_final_stats=1",
                        str(corpus)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    runs = int(next(ln.rsplit(":", 1)[1] for ln in r.stderr.splitlines()
                    if ln.startswith("stat::number_of_executed_units")))
    print(f"libFuzzer: {runs} inputs in 12 s, no finding")
    assert runs > 10_000
    # The same harness as a plain program under valgrind memcheck: the corpus libFuzzer
    # kept, then random inputs.
    plain = tmp_path / "fuzz_plain"
    subprocess.run(["gcc", "-std=c99", "-O1", "-g", "-fno-math-errno",
                    "-DECOGEAR_FUZZ_MAIN", f"-I{host}",
                    f"-I{host / 'runtime'}", str(C_DIR / "fuzz_step.c"),
                    str(host / "ecogear_controller.c"), str(host / "ecogear_weights.c"), "-lm",
                    "-o", str(plain)], check=True)
    files = sorted(str(f) for f in corpus.iterdir())
    r = subprocess.run(["valgrind", "--error-exitcode=3", "--leak-check=full", str(plain),
                        *files, "COUNT=20000"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "ERROR SUMMARY: 0 errors" in r.stderr
    print(r.stdout.strip())


@pytest.mark.parametrize("tool", ["sanitizers", "valgrind"])
def test_selftest_clean_under_sanitizers_and_valgrind(host, tmp_path, tool):
    exe = tmp_path / "selftest"
    src = [str(host / f) for f in ("ecogear_selftest.c", "ecogear_controller.c",
                                   "ecogear_weights.c")]
    flags = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-O1", "-g"] \
        if tool == "sanitizers" else ["-O2", "-g"]
    subprocess.run(["gcc", "-std=c99", "-fno-math-errno", *flags,
                    f"-I{host}", f"-I{host / 'runtime'}", *src,
                    "-lm", "-o", str(exe)], check=True)
    cmd = [str(exe)] if tool == "sanitizers" else \
        ["valgrind", "--error-exitcode=3", "--leak-check=full", "--errors-for-leak-kinds=all",
         str(exe)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    assert "0 failures" in r.stdout
    if tool == "valgrind":
        assert "ERROR SUMMARY: 0 errors" in r.stderr


def _all_windows() -> list[tuple[int, np.ndarray, np.ndarray]]:
    """Every window of every bundled cycle, from every current gear."""
    cfg = load_config()
    vehicle = Vehicle(cfg)
    rows = []
    for name in CAR_CYCLES:
        p = CycleProblem(load_cycle(name), vehicle, cfg.problem.horizon)
        for t in range(p.num_steps):
            w = p.window(t)
            for g in range(vehicle.num_gears):
                rows.append((g, w.speed_mps.astype(np.float32), w.accel_mps2.astype(np.float32)))
    return rows


def _records(rows) -> str:
    def hx(a: np.ndarray) -> str:
        return " ".join(f"{v:08x}" for v in a.view(np.uint32))

    return "".join(f"{g} {hx(s)} {hx(a)}\n" for g, s, a in rows)


@pytest.fixture(scope="module")
def windows_file(tmp_path_factory):
    rows = _all_windows()
    path = tmp_path_factory.mktemp("win") / "windows.txt"
    path.write_text(_records(rows))
    return path, len(rows)


def _gears_programs(host: Path, cross: Path, tmp: Path, target: str) -> tuple[Path, Path]:
    h, a = tmp / "gears_host", tmp / f"gears_{target}"
    subprocess.run(["gcc", "-std=c99", "-O2", "-fno-math-errno", f"-I{host}",
                    f"-I{host / 'runtime'}",
                    str(C_DIR / "gears_all.c"), str(host / "ecogear_controller.c"),
                    str(host / "ecogear_weights.c"), "-o", str(h)], check=True)
    subprocess.run(target_cc(target, cross) + [f"-I{cross}", str(C_DIR / "gears_all.c"),
                                               str(cross / "build" / "libecogear_controller.a"),
                                               "-o", str(a)], check=True)
    return h, a


@pytest.mark.parametrize("target", ["arm", "aarch64", "cortex-m7"])
def test_same_gear_on_host_and_target_for_every_window(host, target, windows_file, tmp_path,
                                                       request):
    """The Cortex-M7 too, with its float shield and fused scalar kernels: the same status
    and gear on every window."""
    path, n = windows_file
    h, a = _gears_programs(host, request.getfixturevalue(TARGETS[target].key), tmp_path,
                           target)
    lines_h, lines_a = host_and_target_lines(h, a, path, target)
    assert len(lines_h) == n == len(lines_a)
    differ = [i for i, (x, y) in enumerate(zip(lines_h, lines_a, strict=True)) if x != y]
    print(f"{n} windows x gears: host and {target} differ on {len(differ)}")
    assert not differ


@pytest.mark.slow
def test_model_with_a_user_motor_map_carries_it(tmp_path):
    """The model folder keeps its own copy of the motor map, so codegen works from another
    folder and after the original CSV is gone."""
    from ecogear.motor import RPM, generate_map

    m = generate_map(load_config().motor, 11, 13)
    src = tmp_path / "cfg"
    src.mkdir()
    (src / "map.csv").write_text("torque_nm,speed_rpm,power_w\n" + "\n".join(
        f"{t},{w / RPM},{p}" for t, w, p in zip(m.torque_nm, m.speed_rad_s, m.power_w,
                                                strict=True)))
    (src / "c.toml").write_text('[motor]\nmap_csv = "map.csv"\n[training]\nepochs = 1\n')
    model = tmp_path / "model"
    r = run_cli("ecogear-train", "--config", str(src / "c.toml"), "--out", str(model),
                "--no-progress")
    assert r.returncode == 0, r.stderr
    manifest = json.loads((model / "manifest.json").read_text())
    assert manifest["config"]["motor"]["map_csv"] == "motor_map.csv"
    assert "motor_map.csv" in manifest["files"]
    (src / "map.csv").unlink()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = run_cli("ecogear-codegen", "--model", str(model), "--target", "host", "--out", "g",
                cwd=elsewhere)
    assert r.returncode == 0, r.stderr
