"""Per-call wall time of the methods that run in this Python process, on the benchmark's
windows: the generated C through ctypes, the exported model in ONNX Runtime and in PyTorch
(batch 1, inference only: the input row is built beforehand), and one MPC window solved by
the DP and by CasADi + Bonmin (vehicle table for the window included, as in closed loop)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ..nn.model import GearNet
from ..problem import Costs
from ..solvers.bonmin import BonminWindowSolver
from ..solvers.dp import solve_dp
from ..vehicle import Vehicle
from .stats import summary_ns


def time_calls(fn: Callable[[int], object], count: int, windows: int,
               warmup: int = 50) -> np.ndarray:
    """ns for each of `count` calls fn(i % windows), after `warmup` calls."""
    for i in range(warmup):
        fn(i % windows)
    out = np.empty(count)
    clock = time.perf_counter_ns
    for i in range(count):
        t0 = clock()
        fn(i % windows)
        out[i] = clock() - t0
    return out


def _entry(samples: np.ndarray, **extra: object) -> dict:
    return {"ns_per_call": summary_ns(samples), "calls": int(len(samples)), **extra}


def bench_ctypes(lib_path: Path, speed: np.ndarray, accel: np.ndarray, gears: np.ndarray,
                 count: int) -> dict:
    from ..harness import CLib

    lib = CLib(lib_path)
    return _entry(time_calls(lambda i: lib.step(speed[i], accel[i], int(gears[i])), count,
                             len(speed)))


def bench_onnxruntime(model_dir: Path, x: np.ndarray, count: int) -> dict:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(model_dir / "model.onnx"), opts,
                                providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    rows = [x[i: i + 1] for i in range(len(x))]
    return _entry(time_calls(lambda i: sess.run(None, {name: rows[i]}), count, len(x)),
                  version=ort.__version__, threads=1)


def bench_pytorch(net: GearNet, x: np.ndarray, count: int) -> dict:
    net = net.eval()
    rows = [torch.from_numpy(x[i: i + 1]) for i in range(len(x))]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            samples = time_calls(lambda i: net(rows[i]), count, len(x))
    finally:
        torch.set_num_threads(threads)
    return _entry(samples, version=torch.__version__, threads=1)


def bench_dp(vehicle: Vehicle, costs: Costs, speed: np.ndarray, accel: np.ndarray,
             gears: np.ndarray, count: int) -> dict:
    def solve(i: int) -> None:
        t = vehicle.step_table(speed[i].astype(float), accel[i].astype(float))
        solve_dp(t.energy_j, t.allowed, int(gears[i]), costs)

    return _entry(time_calls(solve, count, len(speed), warmup=5))


def bench_bonmin(vehicle: Vehicle, costs: Costs, speed: np.ndarray, accel: np.ndarray,
                 gears: np.ndarray, windows: int) -> dict:
    n, g = speed.shape[1], vehicle.num_gears
    solver = BonminWindowSolver(n, g, costs)
    # every k-th benchmark window, so the sample spans all three cycles
    pick = np.linspace(0, len(speed) - 1, windows).astype(int)

    def solve(i: int) -> None:
        j = pick[i]
        t = vehicle.step_table(speed[j].astype(float), accel[j].astype(float))
        solver.solve(t.energy_j, t.allowed, int(gears[j]))

    return _entry(time_calls(solve, windows, windows, warmup=2), windows=windows)

