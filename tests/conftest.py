import contextlib
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ecogear.config import load_config
from ecogear.cycles import load_cycle
from ecogear.problem import CycleProblem, costs_from
from ecogear.vehicle import Vehicle

ROOT = Path(__file__).resolve().parents[1]

# Tests that need one of these train a model or build C: they are the slow lane. Develop with
# `pytest -m "not slow"`; CI runs everything.
SLOW_FIXTURES = {"trained_model", "host", "arm", "aarch64", "cortex_m7", "decay_model",
                 "decay_host", "decay_arm", "grade_model", "grade_host", "grade_arm", "bench",
                 "dp_builds", "dwell_dp", "fmu_out", "arm_cal", "eco_model", "eco_host"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


# The exhaustive tanh sweep (about 3 min of CPU) runs in a background process from the start
# of the session, at low priority: most of the suite waits on one subprocess at a time, so
# a core is often idle. Under pytest-xdist the controller starts it once (before the workers
# exist, so they inherit where its result goes); without xdist the session does, if it
# selected the sweep's test. The process writes sweep.json, its log and its exit status.
_SWEEP_TEST = "test_tanh.py::test_tanh_exhaustive_error_bound"
_SWEEP_ENV = "ECOGEAR_TANH_SWEEP_DIR"
_SWEEP = pytest.StashKey[tuple]()


def _start_sweep(config) -> None:
    import os
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="ecogear_tanh_"))
    sweep = shlex.quote(str(ROOT / "tests" / "tanh_exhaustive.py"))
    script = f"{shlex.quote(sys.executable)} {sweep} sweep.json > log 2>&1; echo $? > rc"
    # its own process group, so that stopping it stops the sweep under the shell too
    proc = subprocess.Popen(["sh", "-c", script], cwd=folder, preexec_fn=lambda: os.nice(10),
                            start_new_session=True)
    config.stash[_SWEEP] = (proc, folder)
    os.environ[_SWEEP_ENV] = str(folder)


def _xdist_controller(config) -> bool:
    return bool(getattr(config.option, "numprocesses", None)) and \
        not hasattr(config, "workerinput")


def pytest_configure(config):
    fast_lane = "not slow" in (config.option.markexpr or "")
    if _xdist_controller(config) and not fast_lane:
        _start_sweep(config)


def pytest_collection_finish(session):
    import os

    if os.environ.get(_SWEEP_ENV) or hasattr(session.config, "workerinput"):
        return  # started by the xdist controller (or a worker without one: none)
    if any(item.nodeid.endswith(_SWEEP_TEST) for item in session.items):
        _start_sweep(session.config)


def tanh_sweep_result(config) -> dict:
    """The background sweep's result (waits for it, up to 30 min)."""
    import json
    import os
    import time

    folder = os.environ.get(_SWEEP_ENV)
    assert folder, "the tanh sweep was not started (see tests/conftest.py)"
    rc = Path(folder) / "rc"
    deadline = time.monotonic() + 1800
    while not (rc.is_file() and rc.read_text().strip()):
        assert time.monotonic() < deadline, "the tanh sweep did not finish in 30 min"
        time.sleep(1)
    log = (Path(folder) / "log").read_text()
    assert rc.read_text().strip() == "0", log[-3000:]
    return json.loads((Path(folder) / "sweep.json").read_text())


def pytest_unconfigure(config):
    proc, folder = config.stash.get(_SWEEP, (None, None))
    if proc is not None:
        import os
        import signal

        with contextlib.suppress(ProcessLookupError):  # the shell and the sweep, if running
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        shutil.rmtree(folder, ignore_errors=True)


def shared_dir(tmp_path_factory, name: str, make) -> Path:
    """A session fixture's folder, made once per run: under pytest-xdist the first worker
    that needs it makes it (under a file lock, make(path)) and the others reuse it; a make
    that fails leaves nothing marked done, so the next one that needs it tries again."""
    import os

    from filelock import FileLock

    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # this run's, shared by its workers
    root = base / "shared"
    root.mkdir(parents=True, exist_ok=True)
    out, done = root / name, root / f"{name}.done"
    with FileLock(str(root / f"{name}.lock")):
        if not done.exists():
            shutil.rmtree(out, ignore_errors=True)
            make(out)
            done.touch()
    return out


# Programs only the slow lane may start; and a test outside it may not train or build,
# in process or in a CLI subprocess (run_cli installs the same guard in the child).
SLOW_PROGRAMS = {"cmake", "qemu-arm", "qemu-aarch64", "qemu-system-arm", "valgrind"}
_FAST: dict[str, str] = {}  # the running test's id, while it is a fast-lane test
# Installed in a fast-lane test's CLI child: when ecogear.nn.train, ecogear.ecodrive.train or
# ecogear.codegen.output is imported (lazily, as the CLI does: importing them up front would
# cost the child torch's import), its train or build is replaced by an exit naming the test.
_CHILD_GUARD = """
import importlib.abc, importlib.machinery, sys
_STOP = {{"ecogear.nn.train": "train", "ecogear.ecodrive.train": "train",
         "ecogear.codegen.output": "build"}}
def _stop(*a, **k):
    sys.exit("{test} trains or builds: mark it @pytest.mark.slow")
class _Guard(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name not in _STOP:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        run = spec.loader.exec_module
        def exec_module(module):
            run(module)
            setattr(module, _STOP[name], _stop)
        spec.loader.exec_module = exec_module
        return spec
sys.meta_path.insert(0, _Guard())
"""


@pytest.fixture(autouse=True)
def _fast_lane_guard(request, monkeypatch):
    """A test not marked slow fails if it trains, builds, or runs qemu or valgrind: the fast
    lane stays fast by construction."""
    if request.node.get_closest_marker("slow") is not None:
        yield
        return
    import ecogear.codegen.output as output
    import ecogear.ecodrive.train as eco_train
    import ecogear.nn.train as train

    test = request.node.nodeid

    def stop(*args, **kwargs):
        pytest.fail(f"{test} trains or builds: mark it @pytest.mark.slow")

    monkeypatch.setattr(train, "train", stop)
    # and what train() itself calls, for a test that imported train before the patch
    monkeypatch.setattr(train, "_setup", stop)
    monkeypatch.setattr(eco_train, "train", stop)
    monkeypatch.setattr(output, "build", stop)
    for name in ("run", "Popen"):
        real = getattr(subprocess, name)

        def guarded(cmd, *args, _real=real, **kwargs):
            argv = cmd if isinstance(cmd, list | tuple) else [cmd]
            if argv and Path(str(argv[0])).name in SLOW_PROGRAMS:
                pytest.fail(f"{test} runs {Path(str(argv[0])).name}: mark it "
                            "@pytest.mark.slow")
            return _real(cmd, *args, **kwargs)

        monkeypatch.setattr(subprocess, name, guarded)
    _FAST["test"] = test
    yield
    _FAST.clear()


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(scope="session")
def vehicle(cfg):
    return Vehicle(cfg)


@pytest.fixture(scope="session")
def costs(cfg):
    return costs_from(cfg)


@pytest.fixture(scope="session")
def nedc_problem(cfg, vehicle):
    return CycleProblem(load_cycle("nedc"), vehicle, cfg.problem.horizon)


def error_from(path: Path, body: str, load) -> str:
    """Writes body to path, calls load(path) and returns the EcogearError message it raises."""
    from ecogear.errors import EcogearError

    path.write_text(body)
    with pytest.raises(EcogearError) as e:
        load(path)
    return str(e.value)


def cli_argv(prog: str, *args: str) -> list[str]:
    """The command line of a console script on this interpreter (python -c, so it runs the
    way a user's does, with this checkout's package)."""
    code = f"import sys; from ecogear.cli import {prog.replace('ecogear-', '')}_main as m; " \
           "sys.exit(m(sys.argv[1:]))"
    if _FAST:  # a fast-lane test: the child may not train or build either
        code = _CHILD_GUARD.format(test=_FAST["test"]) + "\n" + code
    return [sys.executable, "-c", code, *args]


def run_main(prog: str, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """A console script's entry function (ecogear.cli's PROG_main, what the script calls)
    in this process, its exit status and output as run_cli gives them: for the many
    error-path checks, which would otherwise pay a fresh interpreter and torch's import each
    (run_cli keeps the process-level ones)."""
    import contextlib
    import io

    from ecogear import cli

    main = getattr(cli, f"{prog.replace('ecogear-', '')}_main")
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
            contextlib.chdir(cwd or Path.cwd()):
        try:
            code = main(list(args))
        except SystemExit as e:  # argparse's usage errors
            code = e.code if isinstance(e.code, int) else 2
    return subprocess.CompletedProcess([prog, *args], code, out.getvalue(), err.getvalue())


def run_cli(*args: str, cwd: Path | None = None, **kwargs) -> subprocess.CompletedProcess:
    """Runs a console script the way a user does; kwargs go to subprocess.run."""
    return subprocess.run(cli_argv(*args), capture_output=True, text=True, cwd=cwd,
                          timeout=1800, **kwargs)


@pytest.fixture(scope="session")
def trained_model(tmp_path_factory):
    """A short real training run (60 epochs) written through the CLI, shared by the tests."""
    def make(out: Path) -> None:
        r = run_cli("ecogear-train", "--out", str(out), "--epochs", "60", "--no-progress")
        assert r.returncode == 0, r.stderr

    return shared_dir(tmp_path_factory, "model", make)


def _generate(model: Path, tmp_path_factory, target: str, *extra: str) -> Path:
    def make(out: Path) -> None:
        r = run_cli("ecogear-codegen", "--model", str(model), "--target", target, "--out",
                    str(out), "--build", *extra)
        assert r.returncode == 0, r.stderr

    return shared_dir(tmp_path_factory, f"gen_{model.name}_{target}"
                      + "".join(extra).replace("--", "_"), make)


@pytest.fixture(scope="session")
def host(trained_model, tmp_path_factory):
    """The trained model generated and built for the host (read-only for the tests)."""
    return _generate(trained_model, tmp_path_factory, "host")


def host_and_target_lines(host_exe: Path, arm_exe: Path, stdin: Path,
                       target: str = "arm") -> tuple[list, list]:
    """stdout lines of the same program built for the host and for a cross target (run under
    its qemu, e.g. qemu-arm -cpu cortex-a15), both fed `stdin`."""
    from ecogear.codegen.targets import TARGETS

    out = []
    for cmd in ([str(host_exe)], TARGETS[target].command(str(arm_exe))):
        with open(stdin) as f:
            r = subprocess.run(cmd, stdin=f, capture_output=True, text=True, check=True,
                               timeout=600)
        out.append(r.stdout.splitlines())
    return out[0], out[1]


def target_cc(target: str, gen: Path) -> list[str]:
    """The command that compiles and links a test program for a cross target as the
    generated project's toolchain file does: static for qemu-user, or with the board's
    start-up code, memory map and newlib's semihosting (from the generated folder `gen`) on
    bare metal."""
    from ecogear.codegen.targets import TARGETS

    t = TARGETS[target]
    cmd = [t.cc, "-std=c99", "-O2", "-fno-math-errno", *t.flags.split()]
    if t.bare_metal:
        return cmd + ["--specs=rdimon.specs", "-T", str(gen / "cmake" / "mps2-an500.ld"),
                      str(gen / "cmake" / "mps2-an500-startup.c")]
    return cmd + ["-static"]


def _need_cross_tools() -> None:
    """Every cross toolchain and its qemu must be there: fail, not skip."""
    from ecogear.codegen.targets import CROSS, TARGETS

    for name in CROSS:
        t = TARGETS[name]
        for tool in (t.cc, t.tools + "nm", t.emulator[0]):
            assert shutil.which(tool), f"{tool} missing: run scripts/install.sh"


def _train_with(tmp_path_factory, name: str, toml: str) -> Path:
    """A short training (60 epochs) through the CLI with the config `toml`; the config is
    kept beside the model folder as NAME.toml."""
    def make(out: Path) -> None:
        cfg = out.parent / f"{name}.toml"
        cfg.write_text(toml)
        r = run_cli("ecogear-train", "--config", str(cfg), "--out", str(out), "--epochs", "60",
                    "--no-progress")
        assert r.returncode == 0, r.stderr

    return shared_dir(tmp_path_factory, f"{name}_model", make)


@pytest.fixture(scope="session")
def arm(trained_model, tmp_path_factory):
    """The same for the Cortex-A15."""
    _need_cross_tools()
    return _generate(trained_model, tmp_path_factory, "arm")


@pytest.fixture(scope="session")
def aarch64(trained_model, tmp_path_factory):
    """The same for the Cortex-A53 (AArch64)."""
    _need_cross_tools()
    return _generate(trained_model, tmp_path_factory, "aarch64")


@pytest.fixture(scope="session")
def cortex_m7(trained_model, tmp_path_factory):
    """The same for the bare-metal Cortex-M7 (qemu's MPS2-AN500 board)."""
    _need_cross_tools()
    return _generate(trained_model, tmp_path_factory, "cortex-m7")


@pytest.fixture(scope="session")
def arm_cal(trained_model, tmp_path_factory):
    """The trained model for the Cortex-A15 with run-time calibration, its A2L and its AUTOSAR
    component (--calibration --a2l --autosar), built: the production ECU build's artefacts."""
    _need_cross_tools()
    return _generate(trained_model, tmp_path_factory, "arm", "--calibration", "--a2l",
                     "--autosar")


def generate_dp(out: Path, target: str, *extra: str) -> Path:
    """The DP MPC routine generated and built for `target` (extra: --config/--preset)."""
    r = run_cli("ecogear-codegen", "--controller", "dp", *extra, "--target", target, "--out",
                str(out), "--build")
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="session")
def dp_builds(tmp_path_factory):
    """The default config's DP routine for the host and every cross target."""
    from ecogear.codegen.targets import CROSS

    _need_cross_tools()

    def make(root: Path) -> None:
        for t in ("host", *CROSS):
            generate_dp(root / t, t)

    root = shared_dir(tmp_path_factory, "dp", make)
    return {t: root / t for t in ("host", *CROSS)}


DECAY_MARGIN = 0.5  # fixed, so the margin code path is exercised whatever tuning would pick


@pytest.fixture(scope="session")
def decay_model(tmp_path_factory):
    """Trained for the decay preview with a fixed shift margin."""
    return _train_with(tmp_path_factory, "decay",
                       "[preview]\nmodel = \"decay\"\n[training]\ntune_shift_margin = false\n"
                       f"shift_margin = {DECAY_MARGIN}\n")


@pytest.fixture(scope="session")
def decay_host(decay_model, tmp_path_factory):
    return _generate(decay_model, tmp_path_factory, "host")


@pytest.fixture(scope="session")
def decay_arm(decay_model, tmp_path_factory):
    _need_cross_tools()
    return _generate(decay_model, tmp_path_factory, "arm")


@pytest.fixture(scope="session")
def grade_model(tmp_path_factory):
    """Trained with the grade input (training.use_grade = true)."""
    return _train_with(tmp_path_factory, "grade", "[training]\nuse_grade = true\n")


@pytest.fixture(scope="session")
def grade_host(grade_model, tmp_path_factory):
    return _generate(grade_model, tmp_path_factory, "host")


@pytest.fixture(scope="session")
def grade_arm(grade_model, tmp_path_factory):
    _need_cross_tools()
    return _generate(grade_model, tmp_path_factory, "arm")


# README's quick eco-drive training (examples/ecodrive_quick.toml): the eco-drive tests'
# model
QUICK_ECODRIVE = Path(__file__).resolve().parents[1] / "examples" / "ecodrive_quick.toml"


@pytest.fixture(scope="session")
def eco_model(tmp_path_factory):
    def make(out: Path) -> None:
        r = run_cli("ecogear-train", "--preset", "truck4", "--config", str(QUICK_ECODRIVE),
                    "--out", str(out), "--no-progress")
        assert r.returncode == 0, r.stderr

    return shared_dir(tmp_path_factory, "eco_model", make)


@pytest.fixture(scope="session")
def eco_host(eco_model, tmp_path_factory):
    """The quick eco-drive model generated and built for the host."""
    return _generate(eco_model, tmp_path_factory, "host")
