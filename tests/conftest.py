import subprocess
import sys
from pathlib import Path

import pytest

from ecogear.config import load_config
from ecogear.cycles import load_cycle
from ecogear.problem import CycleProblem, costs_from
from ecogear.vehicle import Vehicle

ROOT = Path(__file__).resolve().parents[1]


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


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Runs a console script the way a user does (python -m keeps it on this interpreter)."""
    prog, *rest = args
    code = f"import sys; from ecogear.cli import {prog.replace('ecogear-', '')}_main as m; " \
           "sys.exit(m(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *rest], capture_output=True, text=True,
                          cwd=cwd, timeout=1800)


@pytest.fixture(scope="session")
def trained_model(tmp_path_factory):
    """A short real training run (60 epochs) written through the CLI, shared by the tests."""
    out = tmp_path_factory.mktemp("model")
    r = run_cli("ecogear-train", "--out", str(out), "--epochs", "60", "--no-progress")
    assert r.returncode == 0, r.stderr
    return out
