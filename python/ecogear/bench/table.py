"""The benchmark table: our figures beside the paper's, each method's ratio to c_host."""

from __future__ import annotations

from pathlib import Path

from ..codegen.targets import TARGETS

ROWS = [
    ("c_host", "generated C, host benchmark (warm)", None),
    ("ctypes", "generated C through ctypes", None),
    ("onnxruntime", "ONNX Runtime, batch 1, 1 thread", None),
    ("pytorch", "PyTorch eager, batch 1, no grad", None),
    ("dp_c", "MPC window by DP in C (exact optimum)", None),
    ("dp_python", "MPC window by DP (Python: NumPy table, numba DP)", None),
    ("bonmin", "MPC window by CasADi + Bonmin", "bonmin_desktop_ms"),
]


def _t(ns: float) -> str:
    if ns < 1e4:
        return f"{ns:,.0f} ns"
    if ns < 1e7:
        return f"{ns / 1e3:,.1f} µs"
    return f"{ns / 1e6:,.1f} ms"


def format_bench(res: dict, markdown: bool = False) -> str:
    m, ratio, paper = res["methods"], res["ratio_to_c_host_median"], res["paper"]
    head = ["method", "median", "p99", "max", "× c_host", "paper (mean / worst)"]
    rows = []
    for key, desc, pkey in ROWS:
        s = m[key]["ns_per_call"]
        p = paper.get(pkey) if pkey else None
        rows.append([f"{key}: {desc}", _t(s["median"]), _t(s["p99"]), _t(s["max"]),
                     f"{ratio[key]:,.1f}",
                     f"{p['mean']:g} / {p['max']:g} ms" if p else ""])
    cold = m["c_host"]["cold_ns_per_call"]
    cold_ratio = cold["median"] / m["c_host"]["ns_per_call"]["median"]
    rows.insert(1, ["c_host cold cache (16 MiB evicted before each call)", _t(cold["median"]),
                    _t(cold["p99"]), _t(cold["max"]), f"{cold_ratio:,.1f}", ""])
    nn = paper["nn_microautobox_ms"]
    for target in res["targets"]:
        for kind, what in (("c", "network"), ("dp", "DP MPC")):
            key = f"{kind}_{TARGETS[target].key}"
            a = m[key]
            rows.append([f"{key}: {what} on {target} (qemu), instructions per call",
                         f"{a['instructions_per_call']:,.0f}", "", "", "",
                         f"{nn['mean']:g} / {nn['max']:g} ms on the target"
                         if (kind, target) == ("c", "arm") else ""])
    lines = []
    if markdown:
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        lines += ["| " + " | ".join(r) + " |" for r in rows]
    else:
        widths = [max(len(r[i]) for r in rows + [head]) for i in range(len(head))]
        lines.append("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
        lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.append("")
    for target in res["targets"]:
        for kind in ("c", "dp"):
            key = f"{kind}_{TARGETS[target].key}"
            a = m[key]
            cw = a["controller_instructions_per_call"]
            lines.append(
                f"{key}: {a['instructions_per_call']:,.0f} executed instructions per "
                f"call of the benchmark program (two call counts differenced); inside the "
                f"routine {cw['min']:,}-{cw['max']:,} (median {cw['median']:,.0f}) over the "
                f"{cw['windows']} windows"
                + (f", {a['every_window']['min']:,}-{a['every_window']['max']:,} over every "
                   f"one of {a['every_window']['windows']:,} (the maximum at "
                   f"{a['every_window']['max_at']['cycle']} step "
                   f"{a['every_window']['max_at']['step']})" if "every_window" in a else "")
                + f"; .text+.rodata {a['text_rodata_bytes']:,} B, "
                f".data+.bss {a['data_bss_bytes']:,} B, stack {a['max_stack_bytes']:,} B"
                + (f"; integrity check {a['integrity_instructions_per_check']:,.0f}"
                   if "integrity_instructions_per_check" in a else "") + ".")
    lines.append(
        f"dp_c: the exact MPC routine (vehicle table and DP, double precision), "
        f"{m['dp_c']['x86_instructions_per_call']:,.0f} x86-64 instructions per call.")
    lines.append(
        f"c_host: {m['c_host']['x86_instructions_per_call']:,.0f} x86-64 instructions per call "
        f"(callgrind); {m['c_host']['compiler']} {m['c_host']['flags']} on "
        f"{res['machine']['cpu']}; {res['windows']} windows from "
        f"{', '.join(Path(c).stem for c in res['window_cycles'])}; "
        f"bonmin on {m['bonmin']['windows']} of them.")
    return "\n".join(lines) + "\n"
