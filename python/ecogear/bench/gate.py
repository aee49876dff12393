"""The bench's regression gate (`ecogear-bench --baseline FILE`): each routine's maximum
instruction count over every window (every_window.max, per cross target) may move by at most
the baseline's tolerance (2 %) either way, and its worst-case stack may not exceed its
budget. Instruction counts under qemu and GCC's stack figures are deterministic for a given
compiler, and the network's path does not depend on its weights (only the guard and the
shield branch), so a baseline holds for every model of the same shape: CI checks the suite's
own short training against the committed file. A deliberate change rewrites the file with
`--write-baseline` and says so in its commit."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..errors import EcogearError

TOLERANCE_PCT = 2.0
# The stack an integrator reserves for one call of a gear-only routine (network or DP), on
# every target: its deepest call chain, from GCC's call graph (-fcallgraph-info=su). 1 KiB
# up to 4 gears; 2 KiB beyond, where the DP's value table grows with the gears (truck12's
# DP: 1,440 B on the A15)
def stack_budget(num_gears: int) -> int:
    return 1024 if num_gears <= 4 else 2048


def shape(manifest: dict) -> str:
    """What the counts depend on: the network's shape and inputs, the horizon, the gears."""
    n = manifest["network"]
    return (f"horizon {n['horizon']}, {n['num_gears']} gears, hidden {n['hidden']}, grade "
            f"{'read' if n['use_grade'] else 'not read'}")


def baseline_of(res: dict, manifest: dict) -> dict[str, Any]:
    """A baseline from one bench run: every cross method's maximum and stack."""
    methods = {k: {"every_window_max": v["every_window"]["max"],
                   "max_stack_bytes": v["max_stack_bytes"],
                   "stack_budget_bytes": stack_budget(manifest["network"]["num_gears"])}
               for k, v in res["methods"].items() if "every_window" in v}
    return {"shape": shape(manifest), "tolerance_pct": TOLERANCE_PCT,
            "every_window_cycles": res.get("every_window_cycles", []), "methods": methods}


def read_baseline(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise EcogearError(f"{path}: baseline not found") from None
    except ValueError as e:
        raise EcogearError(f"{path}: not valid JSON ({e})") from None
    for key in ("shape", "tolerance_pct", "methods"):
        if key not in data:
            raise EcogearError(f"{path}: no {key!r} (write one with --write-baseline)")
    return data


def violations(res: dict, manifest: dict, base: dict, where: str) -> list[str]:
    """One line per figure outside the baseline (empty: the gate passes)."""
    if base["shape"] != shape(manifest):
        return [f"{where}: a baseline for {base['shape']}, this model is {shape(manifest)}"]
    out = []
    tol = float(base["tolerance_pct"])
    for key, want in base["methods"].items():
        got = res["methods"].get(key)
        if got is None or "every_window" not in got:
            out.append(f"{where}: {key}: not measured in this run (--target)")
            continue
        new, old = got["every_window"]["max"], want["every_window_max"]
        moved = 100.0 * (new - old) / old
        if abs(moved) > tol:
            out.append(f"{where}: {key}: maximum instructions per call over every window "
                       f"{new:,} against {old:,} ({moved:+.2f} %, more than {tol:g} %)")
        if got["max_stack_bytes"] > want["stack_budget_bytes"]:
            out.append(f"{where}: {key}: worst-case stack {got['max_stack_bytes']} B over its "
                       f"budget of {want['stack_budget_bytes']} B")
    return out
