"""The fast lane (`pytest -m "not slow"`, under a minute): what makes a test slow (the
fixtures that train or build), the guard that fails a fast test that trains, builds or runs
qemu or valgrind (in process, or in a CLI child it starts), and the ways a test runs a
console script (a subprocess as a user would, or its entry function in process)."""

import subprocess
import sys
from pathlib import Path

import pytest

# Tests that need one of these train a model or build C: they are the slow lane. Develop with
# `pytest -m "not slow"`; CI runs everything.
SLOW_FIXTURES = {"trained_model", "host", "arm", "aarch64", "cortex_m7", "decay_model",
                 "decay_host", "decay_arm", "grade_model", "grade_host", "grade_arm", "bench",
                 "dp_builds", "dwell_dp", "fmu_out", "arm_cal", "eco_model", "eco_host"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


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
