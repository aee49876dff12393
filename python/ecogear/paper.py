"""The reference paper's figures (arXiv 2402.18076, Table 2, NEDC), in one place: the
evaluation report and the benchmark table print them beside ours."""

from __future__ import annotations

# rule-based schedule, CasADi + Bonmin (desktop CPU), the network (dSPACE MicroAutoBox III)
TABLE2_NEDC = {
    "rule": {"energy_kwh": 1.2470},
    "bonmin": {"energy_kwh": 1.1651, "solve_ms": {"mean": 229.0, "max": 2315.0}},
    "nn": {"energy_kwh": 1.1720, "solve_ms": {"mean": 0.045, "max": 0.053}},
}


def table2_line() -> str:
    """One line of the paper's NEDC figures for the evaluation report."""
    r, b, n = (TABLE2_NEDC[k] for k in ("rule", "bonmin", "nn"))
    return (f"paper (NEDC, Table 2): rule {r['energy_kwh']:.4f} kWh; Bonmin "
            f"{b['energy_kwh']:.4f} kWh, {b['solve_ms']['mean']:g} ms mean, "
            f"{b['solve_ms']['max']:g} ms worst [desktop CPU]; NN {n['energy_kwh']:.4f} kWh, "
            f"{n['solve_ms']['mean']:g}/{n['solve_ms']['max']:g} ms [dSPACE]")


def bench_figures() -> dict:
    """The per-call times the benchmark table sets beside ours."""
    return {"nn_microautobox_ms": TABLE2_NEDC["nn"]["solve_ms"],
            "bonmin_desktop_ms": TABLE2_NEDC["bonmin"]["solve_ms"]}
