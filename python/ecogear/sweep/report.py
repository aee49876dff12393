"""The sweep's results: one tidy table (a row per cell, seed, cycle or route, and
controller; the baselines have no seed), its CSV, a Markdown summary per variant and two
plots (the network's saving against the headline baseline, and its gap to the exact MPC,
over the seeds). Every file is written atomically."""

from __future__ import annotations

import csv
import io
import statistics
from collections import defaultdict
from pathlib import Path
from typing import Any

from ..atomic import atomic_path, write_text
from ..ecodrive.tradeoff import off_trip_time
from .engine import EXACT_MPC, Unit
from .spec import SweepSpec

COLUMNS = ("cell", "variant", "config_sha256", "seed", "preview", "route", "controller",
           "energy_kwh", "objective_kwh", "shifts", "trip_time_s", "gap_to_dp_pct",
           "saving_pct", "saving_vs", "instructions_per_call", "error")


def saving_baseline(spec: SweepSpec) -> str | None:
    """What the savings are against: the problem's headline baseline if the sweep runs it,
    else its first baseline other than the exact MPC."""
    from ..problems import of_config

    headline = of_config(spec.cells[0].cfg).headline
    if headline in spec.baselines:
        return headline
    return next((b for b in spec.baselines if b != EXACT_MPC), None)


def rows(spec: SweepSpec, todo: list[Unit]) -> list[dict[str, Any]]:
    from ..evaluate import pct_above
    from ..problems import of_config

    out: list[dict[str, Any]] = []
    cells = {c.index: c for c in spec.cells}
    vs = saving_baseline(spec)
    builds = {(u.cell, u.seed, u.preview): u.result for u in todo if u.kind == "build"}
    problem = of_config(spec.cells[0].cfg)
    key, gap_field = problem.entries_key, problem.gap_field
    baselines = {(u.cell, u.preview): u.result["results"][key] for u in todo
                 if u.kind == "baselines" and u.result and u.result["ok"]}
    for u in todo:
        if u.kind not in ("baselines", "network"):
            continue
        cell = cells[u.cell]
        base = {"cell": u.cell, "variant": cell.label, "config_sha256": cell.digest[:12],
                "seed": u.seed, "preview": u.preview or ""}
        res = u.result or {"ok": False, "error": "no result"}
        if not res["ok"]:
            out.append({**base, "route": "", "controller": "nn" if u.kind == "network"
                        else "baselines", "error": res["error"]})
            continue
        build = builds.get((u.cell, u.seed, u.preview)) or {}
        keep = ("nn",) if u.kind == "network" else tuple(spec.baselines)
        ref = baselines.get((u.cell, u.preview), {})
        for route, entry in res["results"][key].items():
            cell_runs = ref.get(route, {}).get("controllers", {})
            against, dp = cell_runs.get(vs), cell_runs.get(EXACT_MPC)
            for name, c in entry["controllers"].items():
                if name not in keep:
                    continue
                # the problem's own figure where its evaluation has one (the eco-drive's is
                # at the baseline's trip time), else on the objective, as ecogear-eval's
                saving = c.get(f"saving_vs_{(vs or '').replace('-', '_')}_pct")
                if saving is None and against is not None and name != vs:
                    saving = -pct_above(c["objective_kwh"], against["objective_kwh"])
                row = {**base, "route": route, "controller": name,
                       "energy_kwh": c["energy_kwh"], "objective_kwh": c["objective_kwh"],
                       "shifts": c["shifts"],
                       "trip_time_s": c.get("time_s", entry.get("duration_s")),
                       "gap_to_dp_pct": (_gap(c, dp, gap_field) if u.kind == "network"
                                         else c.get("gap_to_dp_pct",
                                                    0.0 if name == EXACT_MPC else None)),
                       "saving_pct": 0.0 if name == vs else saving, "saving_vs": vs or "",
                       "error": ""}
                if (off := off_trip_time(c)) is not None:  # no saving, no gap
                    row.update(saving_pct=None, gap_to_dp_pct=None, error=(
                        f"not at {vs}'s trip time: {off:+.2f} % at the time weight searched "
                        f"closest ({c.get('time_weight_w', 0):.0f} W); no saving or gap"))
                if name == "nn" and build:
                    row["instructions_per_call"] = build.get("instructions_per_call")
                    if not build.get("ok"):
                        row["error"] = f"build: {build.get('error')}"
                out.append(row)
    return out


def _gap(c: dict, dp: dict | None, field: str) -> float | None:
    """A network's gap to its cell's exact MPC (the baselines unit's dp), on the problem's
    field; None without a dp run."""
    from ..evaluate import pct_above

    if dp is None or c.get(field) is None or dp.get(field) is None:
        return None
    return pct_above(c[field], dp[field])


def write_csv(path: Path, table: list[dict[str, Any]]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in table:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in COLUMNS})
    write_text(path, buf.getvalue())


def _spread(values: list[float]) -> str:
    if not values:
        return "-"
    return (f"{statistics.median(values):+.3f} (worst {max(values):+.3f})"
            if len(values) > 1 else f"{values[0]:+.3f}")


def _by_variant(table: list[dict[str, Any]]) -> dict[tuple, dict[str, list]]:
    out: dict[tuple, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for r in table:
        if r.get("energy_kwh") is None:  # a failed unit
            continue
        key = (r["cell"], r["variant"], r["preview"], r["route"])
        out[key][r["controller"]].append(r)
    return out


def summary(spec: SweepSpec, table: list[dict[str, Any]], seconds: float, ran: int,
            total: int) -> str:
    groups = _by_variant(table)
    saving_vs = saving_baseline(spec) or "the baseline"
    baselines = [b for b in spec.baselines if b != saving_vs]
    lines = [f"# Sweep {spec.path.name}", "",
             f"{len(spec.cells)} variants x {len(spec.seeds)} seeds"
             + (f" x {len(spec.previews)} previews" if spec.previews != [None] else "")
             + f", {len(spec.cycles)} cycles or routes; {ran} of {total} units run now "
             f"({seconds:.0f} s), the rest stored from an earlier run.", "",
             f"The network's saving against {saving_vs} and its gap to the exact MPC (dp), in "
             f"% of the objective: the median over the seeds (and the worst). "
             f"The baselines' savings against {saving_vs} beside it.", "",
             "| variant | preview | route | nn saving % | nn gap to dp % | "
             + " | ".join(f"{b} saving %" for b in baselines) + " |",
             "|---|---|---|---|---|" + "---|" * len(baselines)]
    for (_, variant, preview, route), by in sorted(groups.items()):
        nn = by.get("nn", [])
        # the saving's worst is its smallest, the gap's its largest
        sav = [r["saving_pct"] for r in nn if r["saving_pct"] is not None]
        sav_text = (f"{statistics.median(sav):+.3f} (worst {min(sav):+.3f})" if len(sav) > 1
                    else (f"{sav[0]:+.3f}" if sav else "-"))
        gap = _spread([r["gap_to_dp_pct"] for r in nn if r["gap_to_dp_pct"] is not None])
        base = [by[b][0]["saving_pct"] if by.get(b) and by[b][0]["saving_pct"] is not None
                else None for b in baselines]
        lines.append(f"| {variant} | {preview or '-'} | {route} | {sav_text} | {gap} | "
                     + " | ".join("-" if v is None else f"{v:+.3f}" for v in base) + " |")
    errors = [r for r in table if r.get("error")]
    if errors:
        lines += ["", "## Failed", "", "| variant | seed | what | error |", "|---|---|---|---|"]
        for r in errors:
            lines.append(f"| {r['variant']} | {'' if r['seed'] is None else r['seed']} | "
                         f"{r['controller']} | {r['error']} |")
    lines += ["", "Plots: `saving.png`, `gap.png`. Every row: `results.csv`.", ""]
    return "\n".join(lines)


def plots(out: Path, table: list[dict[str, Any]]) -> list[Path]:
    """saving.png and gap.png: per variant (and route) the network's median over the seeds
    as a bar, the seeds' range as a whisker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _by_variant(table)
    keys = sorted(k for k in groups if groups[k].get("nn"))
    written = []
    for name, field, title in (("saving.png", "saving_pct", "nn saving vs {base} %"),
                               ("gap.png", "gap_to_dp_pct", "nn gap to dp %")):
        fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(keys) + 2), 3.6))
        base = next((r["saving_vs"] for r in table if r.get("saving_vs")), "")
        for i, k in enumerate(keys):
            v = [r[field] for r in groups[k]["nn"] if r[field] is not None]
            if not v:
                continue
            med = statistics.median(v)
            ax.bar(i, med, color="tab:blue")
            ax.errorbar(i, med, yerr=[[med - min(v)], [max(v) - med]], color="k", capsize=3)
        ax.set_xticks(range(len(keys)))
        ax.set_xticklabels([f"{k[1]}\n{k[3]}" + (f" ({k[2]})" if k[2] else "") for k in keys],
                           fontsize=7, rotation=20, ha="right")
        ax.set_ylabel(title.format(base=base))
        ax.axhline(0, color="0.5", lw=0.8)
        ax.set_title("median over seeds, whiskers: min-max", fontsize=9)
        fig.tight_layout()
        with atomic_path(out / name) as tmp:
            fig.savefig(tmp, format="png", dpi=110)
        plt.close(fig)
        written.append(out / name)
    return written
