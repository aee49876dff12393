import shutil
import subprocess
from pathlib import Path

import pytest

from ecogear.config import load_config
from ecogear.cycles import load_cycle
from ecogear.problem import CycleProblem, costs_from
from ecogear.vehicle import Vehicle

# the fast lane's marks and guard, the CLI runners, the tanh sweep's hooks: imported so
# pytest registers their hooks and fixtures with this conftest (and tests import them here)
from .fast_lane import (  # noqa: F401
    SLOW_FIXTURES,
    _fast_lane_guard,
    cli_argv,
    pytest_collection_modifyitems,
    run_cli,
    run_main,
)
from .tanh_sweep import (  # noqa: F401
    pytest_collection_finish,
    pytest_configure,
    pytest_unconfigure,
    tanh_sweep_result,
)

ROOT = Path(__file__).resolve().parents[1]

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


@pytest.fixture(scope="session")
def trained_model(tmp_path_factory):
    """A short real training run (60 epochs, one restart: README's quick start) written
    through the CLI, shared by the tests."""
    def make(out: Path) -> None:
        r = run_cli("ecogear-train", "--out", str(out), "--epochs", "60", "--restarts", "1",
                    "--no-progress")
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
    """A short training (60 epochs, one restart) through the CLI with the config `toml`; the
    config is kept beside the model folder as NAME.toml."""
    def make(out: Path) -> None:
        cfg = out.parent / f"{name}.toml"
        cfg.write_text(toml)
        r = run_cli("ecogear-train", "--config", str(cfg), "--out", str(out), "--epochs", "60",
                    "--restarts", "1", "--no-progress")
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
