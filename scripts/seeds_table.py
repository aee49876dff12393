"""The training's spread over seeds (issue 27's yardstick), from the sweeps of
examples/seeds/*.toml (`ecogear-sweep examples/seeds/PRESET.toml --out DIR/PRESET`): per
vehicle and cycle the network's gap to the exact MPC, median and worst over the seeds,
against the target (0.15 % for the car, 0.5 % for the trucks); spliced into docs/results.md
and README.md between their `seeds` markers.

    .venv/bin/python scripts/seeds_table.py DIR [--docs docs] [--readme README.md]
"""

from __future__ import annotations

import argparse
import csv
import datetime
import os
import statistics
from pathlib import Path

TARGET_PCT = {"default": 0.15, "truck4": 0.5, "truck12": 0.5}
NAMES = {"default": "car (2 gears)", "truck4": "truck4 (4 gears)", "truck12": "truck12 (12 gears)"}


def _gaps(path: Path) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    with open(path) as f:
        for r in csv.DictReader(f):
            if r["controller"] == "nn" and not r["error"]:
                out.setdefault(r["route"], []).append(float(r["gap_to_dp_pct"]))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root", help="the folder holding one sweep folder per preset")
    p.add_argument("--docs", metavar="DIR")
    p.add_argument("--readme", metavar="PATH")
    args = p.parse_args()
    rows = ["| vehicle | cycle | seeds | median gap to dp % | worst % | target % | met |",
            "|---|---|---|---|---|---|---|"]
    summary = []
    for preset, target in TARGET_PCT.items():
        csv_path = Path(args.root) / preset / "results.csv"
        if not csv_path.is_file():
            continue
        gaps = _gaps(csv_path)
        worst_all = []
        for route, g in gaps.items():
            worst = max(g)
            worst_all.append((worst, route))
            rows.append(f"| {NAMES[preset]} | {route} | {len(g)} | {statistics.median(g):+.3f} "
                        f"| {worst:+.3f} | {target:g} | {'yes' if worst <= target else 'no'} |")
        w, where = max(worst_all)
        meds = [statistics.median(g) for g in gaps.values()]
        summary.append(f"{NAMES[preset]}: median {min(meds):+.2f} to {max(meds):+.2f} %, worst "
                       f"seed {w:+.2f} % ({where}; target {target:g} %)")
    from ecogear.bench.run import cpu_model
    from ecogear.report import splice_docs, splice_readme

    # the seeds' spread depends on the CPU's float rounding (issue 27): say where it was run
    where_run = f"{os.cpu_count()} cores, {cpu_model()}, {datetime.date.today()}"
    table = "\n".join(rows) + f"\n\nMeasured on {where_run}.\n"
    line = ("Over training seeds 0-4 (`ecogear-sweep examples/seeds/PRESET.toml`, "
            f"`scripts/seeds_table.py`; {where_run}), the network's gap to the exact MPC per "
            "cycle: " + "; ".join(summary) + ".\n")
    print(table + "\n" + line)

    if args.docs:
        splice_docs(Path(args.docs), table, "seeds")
    if args.readme:
        splice_readme(Path(args.readme), line, "seeds")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
