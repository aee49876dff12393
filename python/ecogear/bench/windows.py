"""The windows the generated C and the benchmark are fed: the benchmark's (the same for every
method, baked into PREFIX_bench.c) and the self-tests' golden ones, drawn evenly from the
cycles' problems."""

from __future__ import annotations

import numpy as np

BENCH_WINDOWS = 256


def sample_windows(problems: list, count: int, seed: int) -> tuple[np.ndarray, ...]:
    """`count` windows spread evenly over the cycles, as the controller sees them (the
    problems' preview): float32 (speed, accel), (count, N), and the measured signals
    (speed now, last acceleration), (count,)."""
    rng = np.random.default_rng(seed)
    speeds, accels, now, last = [], [], [], []
    for p in problems:
        k = count // len(problems)
        for t in rng.choice(p.num_steps, k, replace=k > p.num_steps):
            w = p.window(int(t))
            speeds.append(w.speed_mps)
            accels.append(w.accel_mps2)
            now.append(w.speed_now)
            last.append(w.accel_last)
    return (np.array(speeds, np.float32), np.array(accels, np.float32),
            np.array(now, np.float32), np.array(last, np.float32))


def bench_windows(problems: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The benchmark's windows (float32 speed, accel, (BENCH_WINDOWS, N)) and current gears
    (window w starts in gear w % G, as the C benchmark does); ecogear-bench gives the other
    methods the same ones."""
    sp, ac, _, _ = sample_windows(problems, BENCH_WINDOWS, 2)
    return sp, ac, np.arange(len(sp)) % problems[0].vehicle.num_gears


def hex_floats(a) -> str:
    """float32 values as the hex bit patterns the C programs read (exact)."""
    return " ".join(f"{v:08x}" for v in np.asarray(a, np.float32).view(np.uint32))


def every_window(cfg, vehicle, cycles: list[str]) -> tuple[str, str, list[tuple[str, int]]]:
    """Every window of `cycles`, each with the gear the exact MPC is in there when it drives
    the cycle in closed loop: the benchmark's --replay records (bench.c.j2) on a flat road
    and with the grades (a grade network's), and per record (cycle, step)."""
    from ..controllers import DPController
    from ..cycles import load_cycle
    from ..problem import CycleProblem, costs_from
    from ..sim import simulate

    costs = costs_from(cfg)
    flat, graded, labels = [], [], []
    for name in cycles:
        p = CycleProblem(load_cycle(name, cfg.problem.dt_s, vehicle), vehicle,
                         cfg.problem.horizon)
        gears = simulate(p, DPController(costs), costs).gears
        before = np.concatenate([[0], gears[:-1]])  # the gear when step t is decided
        for t in range(p.num_steps):
            w = p.window(t)
            rec = f"{int(before[t])} {hex_floats(w.speed_mps)} {hex_floats(w.accel_mps2)}"
            flat.append(rec + "\n")
            graded.append(f"{rec} {hex_floats(w.grade)}\n")
            labels.append((p.cycle.name, t))
    return "".join(flat), "".join(graded), labels
