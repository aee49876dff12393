"""Tables (text and Markdown) and plots of closed-loop evaluations."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_path, write_text
from .errors import EcogearError
from .paper import table2_line
from .problem import CycleProblem
from .sim import SimResult
from .vehicle import Vehicle


def cycle_rows(cycle: dict[str, Any]) -> list[list[str]]:
    ctrls = cycle["controllers"]
    dp = ctrls.get("dp", {}).get("objective_kwh")

    def rel(name: str, r: dict, base: str, key: str, fmt: str) -> str:
        # The base against itself is 0 by definition; cycle_entry leaves that field out.
        if base not in ctrls:
            return "-"
        return format(r.get(key, 0.0) if name != base else 0.0, fmt)

    rows = []
    for name, r in ctrls.items():
        vs_dp = rel(name, r, "dp", "gap_to_dp_pct", "+.3f")
        saving = rel(name, r, "rule", "saving_vs_rule_pct", "+.2f")
        saving_t = rel(name, r, "rule-tuned", "saving_vs_rule_tuned_pct", "+.2f")
        saving_e = rel(name, r, "eco-map", "saving_vs_eco_map_pct", "+.2f")
        energy_e = rel(name, r, "eco-map", "energy_saving_vs_eco_map_pct", "+.2f")
        differs = f"{100 * r['differs_from_dp']:.1f}" if "differs_from_dp" in r else "-"
        rows.append([
            name, f"{r['energy_kwh']:.4f}", f"{r['objective_kwh']:.4f}", vs_dp, saving_e,
            energy_e, saving, saving_t, differs,
            str(r["shifts"]), str(r["infeasible_steps"]), str(r["dwell_overrides"]),
            f"{r['solve_ms']['mean']:.3f}", f"{r['solve_ms']['max']:.3f}",
        ])
    rows.append(["full-cycle optimum", "-", f"{cycle['full_cycle_optimum_kwh']:.4f}",
                 f"{100 * (cycle['full_cycle_optimum_kwh'] - dp) / abs(dp):+.3f}" if dp else "-",
                 "-", "-", "-", "-", "-", "-", "-", "-", "-", "-"])
    return rows


# "vs dp" and the savings are on the objective (energy + shift costs), what every controller
# optimises; the energy saving against eco-map beside it
HEADER = ["method", "energy kWh", "objective kWh", "vs dp %", "saving vs eco-map %",
          "energy saving vs eco-map %", "saving vs rule %",
          "saving vs rule-tuned %", "steps != dp %", "shifts", "infeasible", "dwell overrides",
          "solve mean ms",
          "solve worst ms"]


def format_text(results: dict[str, Any]) -> str:
    out = []
    for name, cyc in results["cycles"].items():
        out.append(f"{name}: {cyc['duration_s']:.0f} s, {cyc['distance_km']:.2f} km")
        rows = [HEADER] + cycle_rows(cyc)
        widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER))]
        for r in rows:
            out.append("  ".join(c.rjust(w) if i else c.ljust(w)
                                 for i, (c, w) in enumerate(zip(r, widths, strict=True))))
        if name == "nedc":
            out.append("  " + table2_line())
        out.append("")
    return "\n".join(out)


def format_markdown(results: dict[str, Any]) -> str:
    out = []
    for name, cyc in results["cycles"].items():
        out.append(f"**{name}** ({cyc['duration_s']:.0f} s, {cyc['distance_km']:.2f} km)\n")
        out.append("| " + " | ".join(HEADER) + " |")
        out.append("|" + "---|" * len(HEADER))
        for r in cycle_rows(cyc):
            out.append("| " + " | ".join(r) + " |")
        out.append("")
    return "\n".join(out)




def splice_docs(docs: Path, table_md: str, name: str) -> Path:
    """splice_readme into the page of the manual (docs/*.md) that holds the `name` markers;
    returns that page."""
    begin = f"<!-- {name}:begin -->"
    pages = [p for p in sorted(docs.glob("*.md")) if begin in p.read_text(encoding="utf-8")]
    if len(pages) != 1:
        raise EcogearError(f"{docs}: {len(pages)} pages with the {begin} marker, expected one")
    splice_readme(pages[0], table_md, name)
    return pages[0]


def splice_readme(readme: Path, table_md: str, name: str = "results") -> None:
    """Replaces the text between the `<!-- name:begin -->` and `<!-- name:end -->` markers
    with a freshly generated table."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    text = readme.read_text(encoding="utf-8")
    if begin not in text or end not in text:
        raise EcogearError(f"{readme}: no {begin} ... {end} markers")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    write_text(readme, f"{head}{begin}\n{table_md.strip()}\n{end}{tail}")


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def plot_cycle(
    out_dir: Path, problem: CycleProblem, runs: list[SimResult], vehicle: Vehicle
) -> list[Path]:
    """Speed and gear over time per controller (paper Fig. 3) and motor operating points over
    the efficiency map (Fig. 4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name = problem.cycle.name
    t = np.arange(problem.num_steps) * problem.cycle.dt_s
    fig, axes = plt.subplots(len(runs) + 1, 1, figsize=(11, 1.6 * (len(runs) + 1) + 1),
                             sharex=True)
    axes[0].plot(t, problem.cycle.step_speed_mps * 3.6, color="k", lw=1)
    axes[0].set_ylabel("speed km/h")
    axes[0].set_title(f"{name}: speed and gear per controller")
    for ax, r in zip(axes[1:], runs, strict=True):
        ax.step(t, r.gears + 1, where="post", lw=1)
        ax.set_ylabel(r.controller, rotation=0, ha="right", va="center")
        ax.set_yticks(range(1, vehicle.num_gears + 1))
    axes[-1].set_xlabel("time s")
    fig.tight_layout()
    paths = [out_dir / f"{name}_gears.png"]
    _save(fig, paths[0])
    plt.close(fig)

    motor = vehicle.motor
    w = np.linspace(1.0, motor.max_speed, 200)
    tq = np.linspace(-motor.peak_torque, motor.peak_torque, 200)
    W, T = np.meshgrid(w, tq)
    P = motor.power(T, W)
    mech = T * W
    eff = np.where(mech >= 0, mech / np.maximum(P, 1e-9), P / np.minimum(mech, -1e-9))
    eff = np.where(np.abs(T) <= motor.max_torque(W), np.clip(eff, 0, 1), np.nan)
    fig, ax = plt.subplots(figsize=(9, 6))
    cs = ax.contourf(W * 30 / np.pi, T, eff, levels=[0.5, 0.7, 0.8, 0.85, 0.88, 0.9, 0.92,
                                                     0.94, 0.95, 0.96, 0.97, 1.0], cmap="viridis")
    fig.colorbar(cs, ax=ax, label="efficiency (fitted polynomial)")
    ax.plot(w * 30 / np.pi, motor.max_torque(w), "k", lw=1)
    ax.plot(w * 30 / np.pi, -motor.max_torque(w), "k", lw=1)
    idx = np.arange(problem.num_steps)
    for r, marker in zip(runs, "o^sxd+v*", strict=False):
        ax.scatter(problem.table.speed_rad_s[idx, r.gears] * 30 / np.pi,
                   problem.table.torque_nm[idx, r.gears], s=8, marker=marker,
                   label=r.controller, alpha=0.6)
    ax.set_xlabel("motor speed rpm")
    ax.set_ylabel("motor torque N*m")
    ax.set_title(f"{name}: motor operating points")
    ax.legend(loc="upper right")
    fig.tight_layout()
    paths.append(out_dir / f"{name}_operating_points.png")
    _save(fig, paths[1])
    plt.close(fig)
    return paths


def busiest_stretch(problem: CycleProblem, length: int) -> int:
    """Start of the `length`-step stretch with the most acceleration (for the preview plot)."""
    a = np.abs(problem.cycle.accel_mps2)
    if len(a) <= length:
        return 0
    sums = np.convolve(a, np.ones(length), mode="valid")
    return int(np.argmax(sums))


def plot_preview(out_dir: Path, problem: CycleProblem, length: int = 120,
                 every: int = 2) -> Path:
    """The true speed over the busiest stretch of the cycle, with the window the controller
    was given at every `every`-th decision time drawn from where it was predicted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name, dt, n = problem.cycle.name, problem.cycle.dt_s, problem.horizon
    t0 = busiest_stretch(problem, length)
    ts = np.arange(t0, min(t0 + length, problem.num_steps))
    fig, ax = plt.subplots(figsize=(11, 4))
    ax.plot(ts * dt, problem.cycle.step_speed_mps[ts] * 3.6, color="k", lw=1.6, label="true")
    speed, accel, _ = problem.windows_arrays()
    for i, t in enumerate(ts[::every]):
        v = np.concatenate([speed[t], [max(speed[t, -1] + accel[t, -1] * dt, 0.0)]])
        ax.plot((t + np.arange(n + 1)) * dt, v * 3.6, color="tab:orange", lw=0.8, alpha=0.6,
                label="predicted windows" if i == 0 else None)
    model = problem.preview.model if problem.preview is not None else "perfect"
    ax.set_title(f"{name}: {model} preview, the {n}-step window at every {every}nd decision")
    ax.set_xlabel("time s")
    ax.set_ylabel("speed km/h")
    ax.legend(loc="upper right")
    fig.tight_layout()
    path = out_dir / f"{name}_preview.png"
    _save(fig, path)
    plt.close(fig)
    return path
