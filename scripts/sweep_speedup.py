"""The sweep's speed-up on this machine, both runs in one go: a sweep file run with
`--num-cpus 1` (its units one after another) and with every core, each into a fresh folder;
prints the two wall times and their ratio, and splices them into docs/sweeps.md.

    .venv/bin/python scripts/sweep_speedup.py [examples/sweep_truck4.toml] [--docs docs]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path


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
        parallel = _run(sweep, Path(tmp) / "parallel", [])
    cores = os.cpu_count()
    text = (f"`{sweep}` on this machine ({cores} cores), measured in one run of "
            f"`scripts/sweep_speedup.py`: {serial:.0f} s with `--num-cpus 1` (the units one "
            f"after another), {parallel:.0f} s on every core: **{parallel / serial:.2f}x** the "
            f"serial time (each run includes starting its local Ray).")
    print(text)
    if args.docs:
        page = Path(args.docs) / "sweeps.md"
        body = page.read_text()
        body = re.sub(r"(<!-- sweep-speedup:begin -->\n).*?(\n<!-- sweep-speedup:end -->)",
                      lambda m: m.group(1) + text + m.group(2), body, flags=re.S)
        page.write_text(body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
