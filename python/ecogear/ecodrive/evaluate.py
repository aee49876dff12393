"""`ecogear-eval --problem ecodrive`: every controller over every route in the same closed
loop, each with a time weight run at cruise control's trip time (ecogear.ecodrive.tradeoff),
and the energy-time front of the exact MPC and the network over the time weight.

Controllers:
- cc: cruise control at the set speed, eco-map's gears (the baseline every saving is against);
- pcc: the VECTO-style predictive cruise rule, eco-map's gears;
- nn-gearshift: cruise control's speed, the gear-only network's gears (today's ecogear);
- dp: the exact MPC of each window in receding horizon; dp-route: the DP over each whole
  stretch the controller has authority over, the route known (the bound);
- nn: the eco-drive network (PyTorch); c: its generated C through ctypes.

A saving is the objective -- motor energy, the kinetic energy short at a flying route's end
booked at face value, and the shifts' cost -- below cruise control's, at its trip time.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..config import Config
from ..errors import EcogearError
from ..solvers.ecomap import EcoMapParams
from .controllers import DPController, GearOnlyCruise, RouteDPController
from .cruise import CruiseControl
from .mission import Mission
from .names import CALIBRATED, CONTROLLERS
from .pcc import PCCRule
from .setup import EcoSetup, eco_setup
from .sim import MissionResult, simulate
from .tradeoff import at_trip_time

FRONT = ("dp", "nn")  # their energy-time fronts
BRACKET = (0.8, 1.25)  # the equal-time search starts within these factors of it
# The front's time weights, as factors of the derived one, besides the equal-time search's
# own runs: its bracket's two come free
FRONT_FACTORS = tuple(sorted((0.6, 1.0, 1.6, *BRACKET)))
LIMITS = (0.25, 4.0)  # and goes no further than these


def _result(r: MissionResult, cc: MissionResult) -> dict[str, Any]:
    e = r.summary()
    e["saving_vs_cc_pct"] = 100.0 * (1.0 - r.objective_j / cc.objective_j)
    e["time_vs_cc_pct"] = 100.0 * (r.time_s / cc.time_s - 1.0)
    return e


def _makers(s: EcoSetup, controllers: Sequence[str], model_dir: str | None,
            c_lib: str | None, gear_model: str | None) -> dict:
    cfg = s.cfg
    make: dict[str, Any] = {
        "cc": lambda: CruiseControl(s.driver()),
        "pcc": lambda: PCCRule(cfg, s.model, s.driver()),
        "dp": lambda w: DPController(cfg, s.model, w),
        "dp-route": lambda w: RouteDPController(cfg, s.model, w),
    }
    if "nn" in controllers:
        if model_dir is None:
            raise EcogearError("--controller nn: needs --model DIR (an eco-drive model)")
        from .artifacts import load_eco_net

        net = load_eco_net(model_dir, cfg)
        from .net import EcoNetController

        make["nn"] = lambda w: EcoNetController(net, w)
    if "c" in controllers:
        if c_lib is None:
            raise EcogearError("--controller c: needs --c-lib PATH (an eco-drive host library)")
        from .harness import EcoCController

        make["c"] = lambda w: EcoCController(c_lib, s, w, model_dir)
    if "nn-gearshift" in controllers:
        if gear_model is None:
            raise EcogearError("--controller nn-gearshift: needs --gear-model DIR (a gear-only "
                               "model of the same vehicle)")
        from ..nn.controller import NNController

        gears = NNController.from_dir(gear_model, s.vehicle)
        make["nn-gearshift"] = lambda: GearOnlyCruise(s, gears)
    return make


def evaluate_route(s: EcoSetup, mission: Mission, controllers: Sequence[str], make: dict,
                   front: bool = True) -> dict[str, Any]:
    cfg, model = s.cfg, s.model
    cc = simulate(mission, make["cc"](), cfg, model, s.driver())
    runs: dict[str, MissionResult] = {"cc": cc}
    out: dict[str, Any] = {"length_km": mission.length_m / 1000.0,
                           "set_speed_kmh": cfg.ecodrive.set_speed_kmh, "controllers": {},
                           "fronts": {}}
    lam = s.time_weight
    for name in controllers:
        if name == "cc":
            continue
        if name not in CALIBRATED:
            runs[name] = r = simulate(mission, make[name](), cfg, model, s.driver())
            out["controllers"][name] = _result(r, cc)
            continue
        cal = at_trip_time(lambda w, n=name: simulate(mission, make[n](w), cfg, model,
                                                       s.driver()),
                           cc.time_s, BRACKET[0] * lam, BRACKET[1] * lam,
                           (LIMITS[0] * lam, LIMITS[1] * lam))
        e = _result(cal.result, cc)
        e.update({"time_weight_w": cal.time_w, "time_error_pct": 100.0 * cal.time_error,
                  "objective_at_cc_time_kwh": cal.objective_j / 3.6e6,
                  "booked_energy_at_cc_time_kwh": cal.booked_energy_j / 3.6e6,
                  "saving_vs_cc_pct": 100.0 * (1.0 - cal.objective_j / cc.objective_j),
                  "runs": len(cal.runs)})
        out["controllers"][name] = e
        runs[name] = cal.result
        if front and name in FRONT:
            pts = {w: (t, o) for w, t, o in cal.runs}
            for w in (f * lam for f in FRONT_FACTORS):
                if w not in pts:
                    r = simulate(mission, make[name](w), cfg, model, s.driver())
                    pts[w] = (r.time_s, r.objective_j)
            out["fronts"][name] = [{"time_weight_w": w, "time_s": t, "objective_kwh": o / 3.6e6}
                                   for w, (t, o) in sorted(pts.items())]
    out["controllers"] = {"cc": {**cc.summary(), "saving_vs_cc_pct": 0.0,
                                 "time_vs_cc_pct": 0.0}, **out["controllers"]}
    dp = out["controllers"].get("dp")
    if dp is not None:
        for name, e in out["controllers"].items():
            if name in CALIBRATED and name != "dp":
                e["gap_to_dp_pct"] = 100.0 * (e["objective_at_cc_time_kwh"]
                                              / dp["objective_at_cc_time_kwh"] - 1.0)
    if "dp" in out["fronts"] and "pcc" in runs:  # the exact MPC at the rule's trip time
        f = sorted(out["fronts"]["dp"], key=lambda p: p["time_s"])
        t = [p["time_s"] for p in f]
        if t[0] <= runs["pcc"].time_s <= t[-1]:
            o = float(np.interp(runs["pcc"].time_s, t, [p["objective_kwh"] for p in f]))
            out["controllers"]["pcc"]["dp_at_same_time_saving_vs_cc_pct"] = \
                100.0 * (1.0 - o * 3.6e6 / cc.objective_j)
    out["_runs"] = runs
    return out


def evaluate(cfg: Config, routes: Sequence[str], controllers: Sequence[str],
             model_dir: str | None = None, c_lib: str | None = None,
             gear_model: str | None = None, plot_dir: Path | None = None,
             eco_map: EcoMapParams | None = None, front: bool = True) -> dict[str, Any]:
    """Every controller on every route (cruise control always: the reference)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one decision at a time: more threads only wait on each other
    try:
        if eco_map is None and model_dir is not None:  # the calibration the model trained with
            from ..nn.manifest import read_manifest

            eco_map = EcoMapParams(**read_manifest(model_dir, only=())["problem"]["eco_map"])
        s = eco_setup(cfg, eco_map)
        ctrls = list(dict.fromkeys(["cc", *controllers]))
        unknown = [c for c in ctrls if c not in CONTROLLERS]
        if unknown:
            raise EcogearError(f"--controller: {unknown[0]!r} is not an eco-drive controller "
                               f"(known: {', '.join(CONTROLLERS)})")
        make = _makers(s, ctrls, model_dir, c_lib, gear_model)
        out: dict[str, Any] = {"problem": "ecodrive", "time_weight_w": s.time_weight,
                               "eco_map_params": vars(s.eco_map), "routes": {}}
        for spec in routes:
            m = s.mission(spec)
            res = evaluate_route(s, m, ctrls, make, front)
            runs = res.pop("_runs")
            out["routes"][m.name] = res
            if plot_dir is not None:
                from .report import plot_front, plot_route

                plot_route(plot_dir, m, runs)
                plot_front(plot_dir, m.name, res)
        return out
    finally:
        torch.set_num_threads(threads)
