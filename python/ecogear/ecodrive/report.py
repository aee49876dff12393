"""Tables and plots of an eco-drive evaluation (ecogear.ecodrive.evaluate)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from ..atomic import atomic_path
from ..cycles import KMH
from .mission import Mission
from .sim import MissionResult
from .tradeoff import EQUAL_TIME_PCT, off_trip_time

LABELS = {"cc": "cruise control + eco-map", "pcc": "PCC rule (VECTO-style) + eco-map",
          "nn-gearshift": "cruise control + gear-only network", "dp": "exact MPC (DP, 1.5 km)",
          "dp-route": "DP over the whole route (bound)", "nn": "eco-drive network",
          "c": "its generated C"}


def _cell(e: dict, key: str, fmt: str) -> str:
    return "-" if key not in e else format(e[key], fmt)


def format_markdown(res: dict[str, Any]) -> str:
    lines = []
    missed = False
    for name, r in res["routes"].items():
        cc = r["controllers"]["cc"]
        lines += [f"**{name}** ({r['length_km']:.1f} km, set speed {r['set_speed_kmh']:g} km/h; "
                  f"cruise control {cc['objective_kwh']:.3f} kWh in {cc['time_s']:.0f} s)", "",
                  "| controller | objective kWh at cc's time | saving vs cc % | gap to dp % | "
                  "trip time vs cc % | shifts | band / limit violations | time weight kW |",
                  "|---|---|---|---|---|---|---|---|"]
        for ctrl, e in r["controllers"].items():
            obj = e.get("objective_at_cc_time_kwh", e["objective_kwh"])
            lam = _cell({k: v / 1e3 for k, v in e.items() if k == "time_weight_w"},
                        "time_weight_w", ".1f")
            extra = ""
            if "dp_at_same_time_saving_vs_cc_pct" in e:
                extra = f" (dp at its time: {e['dp_at_same_time_saving_vs_cc_pct']:+.2f})"
            saving = f"{e['saving_vs_cc_pct']:+.3f}{extra}"
            gap = _cell(e, "gap_to_dp_pct", "+.3f")
            if off_trip_time(e) is not None:
                saving = gap = "n/a"
                missed = True
            lines.append(
                f"| {LABELS.get(ctrl, ctrl)} | {obj:.4f} | {saving} | {gap} | "
                f"{e['time_vs_cc_pct']:+.3f} | {e['shifts']} | "
                f"{e['over_violations'] + e['under_violations']} | {lam} |")
        lines.append("")
    if missed:
        lines += [f"n/a: no time weight searched brings the controller within {EQUAL_TIME_PCT:g} "
                  "% of cruise control's trip time (its own is beside it), so its energy is "
                  "not comparable.", ""]
    return "\n".join(lines)


def format_text(res: dict[str, Any]) -> str:
    return format_markdown(res)


def plot_route(out: Path, mission: Mission, runs: dict[str, MissionResult]) -> None:
    """Speed, gear and grade along the route for every controller (NAME_speed.png)."""
    km = [i * mission.step_m / 1000.0 for i in range(mission.num_steps + 1)]
    fig, ax = plt.subplots(3, 1, figsize=(12, 8), sharex=True,
                           gridspec_kw={"height_ratios": [3, 1.3, 1]})
    for name, r in runs.items():
        ax[0].plot(km, r.speeds / KMH, lw=1, label=LABELS.get(name, name))
        ax[1].step(km[:-1], r.gears + 1, lw=0.8, where="post")
    ax[0].plot(km, mission.limit / KMH, "k:", lw=0.8, label="speed limit")
    ax[0].set_ylabel("speed, km/h")
    ax[0].set_ylim(max(0.0, min(r.speeds.min() for r in runs.values()) / KMH - 5),
                   max(r.speeds.max() for r in runs.values()) / KMH + 5)
    ax[0].legend(fontsize=7, loc="lower left")
    ax[1].set_ylabel("gear")
    ax[2].plot(km[:-1], 100 * mission.grade, "k", lw=0.8)
    ax[2].set_ylabel("grade, %")
    ax[2].set_xlabel("distance, km")
    ax[0].set_title(f"{mission.name}: speed and gear along the route, each at cruise control's "
                    "trip time")
    fig.tight_layout()
    with atomic_path(out / f"{mission.name}_speed.png") as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def plot_front(out: Path, name: str, r: dict[str, Any]) -> None:
    """The energy-time front over the time weight (NAME_front.png): the exact MPC's and the
    network's, with cruise control and the PCC rule as points."""
    fig, ax = plt.subplots(figsize=(7, 5))
    for ctrl, pts in r["fronts"].items():
        pts = sorted(pts, key=lambda p: p["time_s"])
        ax.plot([p["time_s"] for p in pts], [p["objective_kwh"] for p in pts], "o-", ms=3,
                label=f"{LABELS.get(ctrl, ctrl)} over the time weight")
    for ctrl in ("cc", "pcc", "nn-gearshift"):
        e = r["controllers"].get(ctrl)
        if e is not None:
            ax.plot([e["time_s"]], [e["objective_kwh"]], "s", label=LABELS[ctrl])
    ax.set_xlabel("trip time, s")
    ax.set_ylabel("objective (energy + shifts), kWh")
    ax.set_title(f"{name}: energy against trip time")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(out / f"{name}_front.png") as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
