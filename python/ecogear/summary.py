"""README's key-results table, from the main job's results folder: per vehicle, the network's
gap to the exact MPC and its saving against the baseline a practitioner ships, for the
gear-only problem (eco-map, on the objective: energy plus the shift costs) and the eco-drive
problem (cruise control with eco-map, at equal trip time)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

NAMES = {"default": "car (2 gears)", "truck4": "truck4 (4 gears)",
         "truck12": "truck12 (12 gears)"}


def _span(values: list[float], fmt: str) -> str:
    if not values:
        return "-"
    lo, hi = min(values), max(values)
    return format(lo, fmt) if abs(hi - lo) < 5e-4 else f"{lo:{fmt}} to {hi:{fmt}}"


def summary_table(out: Path, presets: Sequence[str]) -> str:
    lines = ["| problem | vehicle | cycles / routes | network vs exact MPC % | exact MPC saves % "
             "| network saves % | against |", "|---|---|---|---|---|---|---|"]
    for p in presets:
        ev = json.loads((out / p / "eval.json").read_text(encoding="utf-8"))
        cyc = ev["cycles"]
        gap = [c["controllers"]["nn"]["gap_to_dp_pct"] for c in cyc.values()]
        eco = [c["controllers"]["eco-map"] for c in cyc.values()]
        dp = [c["controllers"]["dp"] for c in cyc.values()]
        nn = [c["controllers"]["nn"] for c in cyc.values()]
        save = [100 * (1 - d["objective_kwh"] / e["objective_kwh"]) for d, e in zip(dp, eco,
                                                                                    strict=True)]
        save_nn = [100 * (1 - n["objective_kwh"] / e["objective_kwh"]) for n, e in zip(nn, eco,
                                                                                      strict=True)]
        lines.append(f"| gear-only | {NAMES.get(p, p)} | {len(cyc)} | {_span(gap, '+.2f')} | "
                     f"{_span(save, '+.2f')} | {_span(save_nn, '+.2f')} | eco-map |")
        f = out / p / "ecodrive.json"
        if f.is_file():
            r = json.loads(f.read_text(encoding="utf-8"))["routes"]
            c = [v["controllers"] for v in r.values()]
            lines.append(f"| eco-drive | {NAMES.get(p, p)} | {len(r)} | "
                         f"{_span([x['nn']['gap_to_dp_pct'] for x in c], '+.2f')} | "
                         f"{_span([x['dp']['saving_vs_cc_pct'] for x in c], '+.2f')} | "
                         f"{_span([x['nn']['saving_vs_cc_pct'] for x in c], '+.2f')} | "
                         "cruise control + eco-map, at its trip time |")
    return "\n".join(lines) + "\n"
