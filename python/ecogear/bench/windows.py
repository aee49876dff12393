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
