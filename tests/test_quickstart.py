"""Every command of README's quick start, as written there: the ones the session's fixtures
already run (the car's 60-epoch training, its A15 generation, the quick eco-drive training and
its generation) are checked to be the fixtures' own commands; the others run here, in a
folder that holds the fixtures' outputs under README's names."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
from pathlib import Path

import pytest

from .conftest import QUICK_ECODRIVE, cli_argv

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


def quickstart() -> list[list[str]]:
    """The indented command lines of README's Quick start (continuations joined)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    cmds, cur = [], ""
    for line in section.splitlines():
        if not line.startswith("    "):  # prose and fenced code end a command block
            continue
        cur += " " + line.strip()
        if cur.endswith("\\"):  # continued on the next line
            cur = cur[:-1]
            continue
        cmds.append(shlex.split(cur))
        cur = ""
    return cmds


def test_the_quick_start_runs(trained_model, host, arm, dp_builds, tmp_path):
    cmds = quickstart()
    assert [c[0] for c in cmds] == ["ecogear-train", "ecogear-codegen", "qemu-arm",
                                    "ecogear-eval", "ecogear-bench", "ecogear-train",
                                    "ecogear-codegen", "ecogear-eval"]
    # what the fixtures ran (tests/conftest.py, tests/test_ecodrive_c.py)
    assert cmds[0] == ["ecogear-train", "--out", "model/", "--epochs", "60", "--restarts", "1"]
    assert cmds[1] == ["ecogear-codegen", "--model", "model/", "--target", "arm", "--out",
                       "gen_arm/", "--build"]
    assert cmds[5] == ["ecogear-train", "--preset", "truck4", "--config",
                       "examples/ecodrive_quick.toml", "--out", "eco4/"]
    assert QUICK_ECODRIVE == ROOT / "examples" / "ecodrive_quick.toml"
    assert cmds[6] == ["ecogear-codegen", "--model", "eco4/", "--target", "arm", "--out",
                       "eco_arm/", "--build"]  # conftest's _generate(eco_model, .., "arm")
    # README's names for the fixtures' outputs
    (tmp_path / "model").symlink_to(trained_model, target_is_directory=True)
    (tmp_path / "gen_arm").symlink_to(arm, target_is_directory=True)
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    env = {**os.environ, "PATH": f"{Path(cli_argv('x')[0]).parent}:{os.environ['PATH']}"}
    # the selftest under qemu, the evaluation
    for cmd in (cmds[2], cmds[3]):
        argv = cli_argv(*cmd) if cmd[0].startswith("ecogear-") else cmd
        r = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=900,
                           env=env)
        assert r.returncode == 0, f"{shlex.join(cmd)}: {r.stdout[-2000:]} {r.stderr[-2000:]}"
    assert "0 failures" in subprocess.run(cmds[2], cwd=tmp_path, capture_output=True,
                                          text=True, timeout=600).stdout
    # the benchmark, its builds where the session made them (--work: nothing built twice)
    from ecogear.codegen.targets import TARGETS

    work = tmp_path / "work"
    work.mkdir()
    for target, gen in {"host": host, "arm": arm}.items():
        (work / f"c_{TARGETS[target].key}").symlink_to(gen, target_is_directory=True)
        (work / f"dp_{TARGETS[target].key}").symlink_to(dp_builds[target],
                                                        target_is_directory=True)
    r = subprocess.run(cli_argv(*cmds[4], "--work", str(work)), cwd=tmp_path,
                       capture_output=True, text=True, timeout=1800, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    bench = json.loads((tmp_path / "bench.json").read_text())
    assert bench["methods"]["c_arm"]["instructions_per_call"] > 0


def test_the_eco_drive_quick_start_runs(eco_model, tmp_path):
    cmds = quickstart()
    (tmp_path / "eco4").symlink_to(eco_model, target_is_directory=True)
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    r = subprocess.run(cli_argv(*cmds[7]), cwd=tmp_path, capture_output=True, text=True,
                       timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "eco-drive network" in r.stdout and "epa65-return" in r.stdout

