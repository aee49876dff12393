"""How exact the eco-drive window DP is with its speed lattice: a sample of the windows of its
own closed loop on a route, each solved again with the speeds truly continuous
(ecogear.ecodrive.continuous):

- Ipopt on the DP's gears, over the whole window: the lattice's error in the speed alone;
- Bonmin (B-BB) with the gears free too, on the first `--bonmin-steps` steps of some of the
  windows (half of them where the DP shifts there), cut off at the Ipopt plan's cost: either
  a cheaper plan, or none below it.

The gains are given in % of the window's cost without its terminal term (motor energy plus
λ·trip time), on windows where the DP's plan pays no band penalty (a band squeezed between
limits off the lattice makes the DP pay up to p·½ cell per step, which a continuous speed
avoids: counted apart).

    .venv/bin/python scripts/ecodrive_exactness.py results/truck4/model_eco epa65 regional \
        --windows 30 --bonmin 6 --json /tmp/exact_truck4.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ecogear.codegen.ecodrive import setup_of
from ecogear.ecodrive.continuous import plan_cost, refine_speeds, solve_mixed
from ecogear.ecodrive.controllers import DPController, authority_steps
from ecogear.ecodrive.dp import solve
from ecogear.ecodrive.mission import band
from ecogear.ecodrive.sim import simulate
from ecogear.errors import EcogearError
from ecogear.nn.manifest import read_manifest


def _window(s, dp, m, r, before, i, steps=None):
    """Window i of the closed loop r (before: the gear when each point is decided), its first
    `steps` steps if given, and the DP's plan of it."""
    e = s.cfg.ecodrive
    grade, limit = m.horizon(int(i), s.horizon)
    hi, lo = band(limit, m.set_speed, e, s.cfg.driver.decel_mps2)
    n = authority_steps(hi, s.cfg)
    n = min(n, steps) if steps else n
    g0 = int(before[i])
    v0 = float(r.speeds[i])
    p = solve(dp.table, int(i), v0, g0, hi[:n], lo[:n], dp.weights, dp.slack)
    floor = np.minimum(lo[:n] - dp.slack, p.speeds[1:]) if p.feasible else None
    return grade[:n], hi[:n], lo[:n], floor, g0, p


def _scale(s, dp, grade, p) -> float:
    """The window's motor energy plus λ times its trip time (J): what the gains are of."""
    energy = sum(float(s.model.steps(p.speeds[k], p.speeds[k + 1], float(grade[k]))
                       .energy_j[p.gears[k]]) for k in range(len(p.gears)))
    t = float(np.sum(s.model.duration(p.speeds[:-1], p.speeds[1:])))
    return abs(energy) + dp.weights.time_w * t


def _penalised(lo, speeds) -> bool:
    return bool(np.any(np.asarray(lo) - np.asarray(speeds[1:]) > 1e-9))


def route_report(model_dir: Path, route: str, windows: int, bonmin: int, bonmin_steps: int,
                 time_limit_s: float, seed: int) -> dict:
    s = setup_of(read_manifest(model_dir), model_dir)
    m = s.mission(route)
    dp = DPController(s.cfg, s.model, s.time_weight)
    r = simulate(m, dp, s.cfg, s.model, s.driver())
    dp.reset(m)
    rng = np.random.default_rng(seed)
    engaged = np.flatnonzero(r.engaged)
    before = np.concatenate([[r.gears[0]], r.gears[:-1]])
    gains, penalised, price = [], 0, 0.0
    for i in np.sort(rng.choice(engaged, size=min(windows, len(engaged)), replace=False)):
        grade, hi, lo, floor, g0, p = _window(s, dp, m, r, before, i)
        if not p.feasible:
            continue
        scale = _scale(s, dp, grade, p)
        price = max(price, abs(plan_cost(s.model, grade, p.speeds, p.gears, g0, lo, dp.weights)
                               - p.objective) / scale)
        v, c = refine_speeds(s.model, grade, hi, lo, floor, p.speeds, p.gears, g0, dp.weights)
        if _penalised(lo, p.speeds):
            penalised += 1
            continue
        gains.append(100.0 * (p.objective - c) / scale)
    # Bonmin: half the windows where the DP shifts within the first steps
    shifts = np.flatnonzero(np.diff(r.gears) != 0)
    shifting = np.array([np.any((shifts >= i) & (shifts < i + bonmin_steps)) for i in engaged],
                        dtype=bool)
    near_shift, calm = engaged[shifting], engaged[~shifting]
    pick = list(rng.choice(near_shift, size=min(bonmin // 2, len(near_shift)), replace=False)) \
        + list(rng.choice(calm, size=min(bonmin - bonmin // 2, len(calm)), replace=False))
    mixed = []
    for i in sorted(pick):
        grade, hi, lo, floor, g0, p = _window(s, dp, m, r, before, i, bonmin_steps)
        if not p.feasible:
            continue
        scale = _scale(s, dp, grade, p)
        v, c = refine_speeds(s.model, grade, hi, lo, floor, p.speeds, p.gears, g0, dp.weights)
        t0 = time.monotonic()
        try:
            res = solve_mixed(s.model, grade, hi, lo, floor, p.speeds, p.gears, g0, dp.weights,
                              c + 1e-6 * abs(c) + 1.0, time_limit_s)
            # within the cutoff's margin of the Ipopt plan: that plan again, not a cheaper one
            cheaper = res is not None and res[2] < c - 1e-7 * scale
            outcome = "cheaper" if cheaper else "none cheaper"
        except EcogearError as e:
            res, outcome = None, f"unfinished ({e})"
        entry = {"point": int(i), "dp_shifts": int(np.count_nonzero(np.diff(
            np.concatenate([[g0], p.gears])))), "outcome": outcome,
                 "seconds": round(time.monotonic() - t0, 1),
                 "penalised": _penalised(lo, p.speeds),
                 "ipopt_gain_pct": 100.0 * (p.objective - c) / scale}
        if res is not None:
            entry["bonmin_gain_pct"] = 100.0 * (p.objective - res[2]) / scale
            entry["bonmin_gears_differ"] = int(np.count_nonzero(res[1] != p.gears))
        mixed.append(entry)
        print(f"  {route} point {i}: {entry}", file=sys.stderr, flush=True)
    g = np.array(gains)
    return {"model": str(model_dir), "route": route, "windows": len(gains) + penalised,
            "penalised": penalised, "ipopt_gain_pct": {
                "median": float(np.median(g)), "max": float(g.max()), "min": float(g.min())},
            "dp_price_error_pct": 100.0 * price, "bonmin_steps": bonmin_steps,
            "bonmin": mixed}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", type=Path, help="an eco-drive model folder")
    ap.add_argument("routes", nargs="+")
    ap.add_argument("--windows", type=int, default=30)
    ap.add_argument("--bonmin", type=int, default=6)
    ap.add_argument("--bonmin-steps", type=int, default=10)
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    out = [route_report(a.model, r, a.windows, a.bonmin, a.bonmin_steps, a.time_limit, a.seed)
           for r in a.routes]
    print("| route | windows (penalised) | Ipopt on the DP's gears: gain median / max (%) "
          "| Bonmin windows: none cheaper / cheaper / unfinished |")
    print("|---|---|---|---|")
    for e in out:
        kinds = [b["outcome"].split(" (")[0] for b in e["bonmin"]]
        print(f"| {e['route']} | {e['windows']} ({e['penalised']}) | "
              f"{e['ipopt_gain_pct']['median']:.4f} / {e['ipopt_gain_pct']['max']:.4f} | "
              f"{kinds.count('none cheaper')} / {kinds.count('cheaper')} / "
              f"{kinds.count('unfinished')} |")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
