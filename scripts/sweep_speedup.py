"""The sweep's speed-up on this machine, both runs in one go: a sweep file run with
`--num-cpus 1` (its units one after another) and with every core, each into a fresh folder;
prints the two wall times and their ratio, and splices them into docs/sweeps.md.

    .venv/bin/python scripts/sweep_speedup.py [examples/sweep_truck4.toml] [--docs docs]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path


def _unit_seconds(out: Path) -> float:
    """The units' own time (each record's `seconds`): what the wall time is compared with."""
    return sum(json.loads(f.read_text()).get("seconds", 0.0)
               for f in out.glob("*/*.json"))


def _run(sweep: Path, out: Path, extra: list[str]) -> float:
    exe = Path(sys.executable).with_name("ecogear-sweep")
    t0 = time.monotonic()
    r = subprocess.run([str(exe), str(sweep), "--out", str(out), "--no-progress", *extra],
                       capture_output=True, text=True)
    took = time.monotonic() - t0
    if r.returncode != 0:
        sys.exit(f"sweep_speedup: {' '.join(extra) or 'all cores'} failed: "
                 f"{r.stderr.strip().splitlines()[-1:]}")
    return took


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sweep", nargs="?", default="examples/sweep_truck4.toml")
    p.add_argument("--docs", metavar="DIR", help="splice the figures into DIR/sweeps.md")
    args = p.parse_args()
    sweep = Path(args.sweep)
    with tempfile.TemporaryDirectory(prefix="sweep-speedup.") as tmp:
        serial = _run(sweep, Path(tmp) / "serial", ["--num-cpus", "1"])
        serial_units = _unit_seconds(Path(tmp) / "serial")
        parallel = _run(sweep, Path(tmp) / "parallel", [])
        parallel_units = _unit_seconds(Path(tmp) / "parallel")
    from ecogear.bench.run import cpu_model

    cores = os.cpu_count()
    text = textwrap.fill(
        f"`{sweep}` on this machine ({cores} cores, {cpu_model()}), "
        f"{datetime.date.today()}, measured in one run of `scripts/sweep_speedup.py`: "
        f"{serial:.0f} s with `--num-cpus 1` (the units one after another), {parallel:.0f} s "
        f"on every core: **{parallel / serial:.2f}x** the serial time (each run includes "
        f"starting its local Ray). The units' own times add up to {serial_units:.0f} s one "
        f"after another and {parallel_units:.0f} s two at a time (what running two at once "
        f"costs each, or not, on these cores).", 92)
    print(text)
    if args.docs:
        from ecogear.report import splice_docs

        splice_docs(Path(args.docs), text + "\n", "sweep-speedup")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
