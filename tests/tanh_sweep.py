"""The exhaustive tanh sweep's launcher: a background process started with the session, its
result waited for by tests/test_tanh.py."""

import contextlib
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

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
