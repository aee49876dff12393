"""Where the generated network's instructions go on each cross target: the benchmark's
executed guest instructions per call (two call counts differenced, as ecogear-bench counts
them), split by the source function each instruction came from (DWARF line tables of a -g
build of the same sources; -g changes no code) into the dense layers, the tanh, the output
rows, the input guard, the shield and the rest (argument checks, argmax, calls).

    .venv/bin/python scripts/layer_split.py [--bench results/default/bench] [--targets arm ...]

It reads the generated folders ecogear-bench left in BENCH (c_arm, c_aarch64, c_cortex_m7),
builds each again with -g beside them (build-g) and prints a Markdown table."""

from __future__ import annotations

import argparse
import collections
import os
import re
import subprocess
import sys
from pathlib import Path

from ecogear.bench.native import _trace
from ecogear.codegen.targets import CROSS, TARGETS

# innermost-first: the first function of an instruction's inline chain that is named here
# decides its part
PARTS = [
    ("tanh", re.compile(r"ecogear_rt_tanh")),
    ("dense", re.compile(r"ecogear_rt_(block|half|dense)|^hidden$")),
    ("output", re.compile(r"ecogear_rt_dot|^logits$")),
    ("guard", re.compile(r"ecogear_rt_inputs_ok|^grades_ok$")),
    ("shield", re.compile(r"^(step_gears|allowed_gears|most_pull|road_force)$")),
]
ORDER = ["dense", "tanh", "output", "guard", "shield", "rest"]
CALLS = (16, 48)


def _run(cmd: list[str], **kw) -> None:
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed: {(r.stderr or r.stdout).strip()[-300:]}")


def build_g(gen: Path, target: str) -> Path:
    t = TARGETS[target]
    gen = gen.resolve()
    b = gen / "build-g"
    cmd = ["cmake", "-S", str(gen), "-B", str(b), "-DCMAKE_BUILD_TYPE=Release"]
    if t.toolchain:
        cmd.append(f"-DCMAKE_TOOLCHAIN_FILE={gen / 'cmake' / t.toolchain}")
    env = dict(os.environ, CFLAGS="-g")
    _run(cmd, env=env)
    _run(["cmake", "--build", str(b), "--target", "ecogear_bench"], env=env)
    return b / "ecogear_bench"


def pc_counts(exe: Path, target: str, calls: int) -> collections.Counter:
    pat = re.compile(rb"\[[0-9a-f]+/([0-9a-f]+)/")
    c: collections.Counter = collections.Counter()
    for line in _trace(exe, [str(calls), "--count-only"], target):
        m = pat.search(line)
        if m:
            c[int(m.group(1), 16)] += 1
    return c


def parts_of(exe: Path, target: str, pcs: list[int]) -> dict[int, str]:
    """The part of each PC, from addr2line's inline chains."""
    t = TARGETS[target]
    r = subprocess.run([t.tools + "addr2line", "-a", "-f", "-i", "-e", str(exe)],
                       input="".join(f"0x{pc:x}\n" for pc in pcs), capture_output=True,
                       text=True, check=True)
    # -a prints each address, then (function, file:line) pairs of its inline chain
    chains: dict[int, list[str]] = {}
    cur: list[str] = []
    lines = r.stdout.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("0x"):
            cur = chains.setdefault(int(lines[i], 16), [])
            i += 1
        else:
            cur.append(lines[i])
            i += 2
    out: dict[int, str] = {}
    for pc in pcs:
        out[pc] = next((name for fn in chains.get(pc, []) for name, rx in PARTS
                        if rx.search(fn)), "rest")
    return out


def split(gen: Path, target: str) -> dict[str, float]:
    exe = build_g(gen, target)
    lo, hi = (pc_counts(exe, target, n) for n in CALLS)
    pcs = sorted(set(lo) | set(hi))
    part = parts_of(exe, target, pcs)
    res = dict.fromkeys(ORDER, 0.0)
    for pc in pcs:
        res[part[pc]] += (hi[pc] - lo[pc]) / (CALLS[1] - CALLS[0])
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, default=Path("results/default/bench"))
    ap.add_argument("--targets", nargs="+", default=list(CROSS), choices=CROSS,
                    help="cross targets (the host has callgrind instead)")
    a = ap.parse_args()
    rows = []
    for target in a.targets:
        gen = a.bench / f"c_{TARGETS[target].key}"
        if not gen.is_dir():
            sys.exit(f"{gen}: no generated folder (run ecogear-bench first)")
        rows.append((target, split(gen, target)))
    print("| target | " + " | ".join(ORDER) + " | total |")
    print("|---|" + "---|" * (len(ORDER) + 1))
    for target, r in rows:
        print(f"| {target} | " + " | ".join(f"{r[k]:,.0f}" for k in ORDER) +
              f" | {sum(r.values()):,.0f} |")


if __name__ == "__main__":
    main()
