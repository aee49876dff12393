"""Training windows: sliding windows over the training cycles, each with every current gear,
plus augmentation (speed-scaled copies and synthetic accelerate/cruise/brake traces)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..cycles import KMH, Cycle, load_cycle
from ..errors import EcogearError
from ..preview import Preview
from ..problem import CycleProblem
from ..route import Capability
from ..vehicle import Vehicle


@dataclass(frozen=True)
class WindowSet:
    speed: np.ndarray  # (W, N)
    accel: np.ndarray
    grade: np.ndarray
    energy: np.ndarray  # (W, N, G) J
    allowed: np.ndarray  # (W, N, G)
    gear: np.ndarray  # (W,) current gear

    def __len__(self) -> int:
        return len(self.gear)


def problem_windows(problem: CycleProblem, num_gears: int) -> WindowSet:
    """Every window of a cycle, once per current gear: the inputs are what the controller
    sees (the problem's preview), the costs are the true trace's."""
    n, steps = problem.horizon, problem.num_steps

    def win(a: np.ndarray) -> np.ndarray:
        return sliding_window_view(a, n, axis=0)[:steps]

    t = problem.table
    speed, accel, grade = problem.windows_arrays()
    energy = np.moveaxis(win(t.energy_j), -1, 1)
    allowed = np.moveaxis(win(t.allowed), -1, 1)
    reps = [np.repeat(a, num_gears, axis=0) for a in (speed, accel, grade, energy, allowed)]
    gear = np.tile(np.arange(num_gears), steps)
    return WindowSet(*reps, gear)


def within_vehicle(problem: CycleProblem) -> np.ndarray:
    """Per window (start step): whether some gear can drive every step of it. A trace
    beyond the vehicle (a speed-scaled copy above the limiter, a grade too steep for the
    speed) teaches the network nothing it will meet: solvers fall back to the least-bad gear
    there, a choice the MPC cost cannot rank."""
    ok = problem.table.feasible.any(axis=1)
    return sliding_window_view(ok, problem.horizon)[: problem.num_steps].all(axis=1)


@dataclass(frozen=True)
class Dropped:
    """What training left out of one cycle: its windows and steps beyond the vehicle."""

    cycle: str
    windows: int
    of_windows: int
    steps: int  # steps no gear can drive


def take(ws: WindowSet, keep: np.ndarray) -> WindowSet:
    return WindowSet(*(getattr(ws, f.name)[keep] for f in fields(WindowSet)))


def concat(sets: Sequence[WindowSet]) -> WindowSet:
    return WindowSet(*(np.concatenate([getattr(s, f.name) for s in sets])
                       for f in fields(WindowSet)))


def synthetic_cycle(rng: np.random.Generator, duration_s: int, dt: float, with_grade: bool,
                    vehicle: Vehicle) -> Cycle:
    """Random accelerate / cruise / brake / stop segments within +-3 m/s^2 and 140 km/h (or
    the vehicle's top speed and the driver's speed limit, if lower), each acceleration step
    capped at what the vehicle can do at its best gear (ecogear.route's capability), so the
    trace stays within the vehicle; with_grade: a random grade within +-6 % per minute."""
    cap = Capability(vehicle, dt)
    top_kmh = min(140.0, 0.98 * vehicle.top_speed_mps / KMH)
    if vehicle.cfg.driver.speed_limit_kmh > 0:
        top_kmh = min(top_kmh, vehicle.cfg.driver.speed_limit_kmh)
    blocks = (np.random.default_rng(int(rng.integers(2**32))).uniform(-0.06, 0.06, 10**5)
              if with_grade else None)
    v = [0.0]
    while len(v) * dt < duration_s:
        target = 0.0 if rng.random() < 0.15 else rng.uniform(5, top_kmh) * KMH
        rate = rng.uniform(0.2, 3.0) if target > v[-1] else rng.uniform(0.3, 3.0)
        while abs(v[-1] - target) > 1e-9:
            step = np.clip(target - v[-1], -rate * dt, rate * dt)
            if step > 0:
                g = 0.0 if blocks is None else float(blocks[(len(v) - 1) // 60])
                step = cap.limit(v[-1], step / dt, g) * dt
                if step < 1e-3 * dt:  # the vehicle cannot get closer: cruise here
                    target = v[-1]
                    step = 0.0
            v.append(v[-1] + step)
        v.extend([target] * int(rng.integers(1, 30)))
    speed = np.maximum(np.array(v), 0.0)
    grade = (np.repeat(blocks[: len(speed) // 60 + 1], 60)[: len(speed) - 1]
             if blocks is not None else np.zeros(len(speed) - 1))
    return Cycle("synthetic", dt, speed, grade)


def training_problems(vehicle: Vehicle, cycles: Sequence[str], horizon: int, dt: float,
                      augment: bool, use_grade: bool, seed: int,
                      preview: Preview | None = None) -> list[CycleProblem]:
    """The training cycles (and their augmented copies) as problems fed `preview`."""
    rng = np.random.default_rng(seed)
    base = [load_cycle(c, dt, vehicle) for c in cycles]
    all_cycles = list(base)
    if augment:
        for c in base:
            for s in (0.85, 1.15):
                all_cycles.append(Cycle(f"{c.name}x{s}", dt, c.speed_mps * s, c.grade))
        total = int(sum(c.duration_s for c in base))
        all_cycles.append(synthetic_cycle(rng, total, dt, use_grade, vehicle))
    return [CycleProblem(c, vehicle, horizon, preview) for c in all_cycles]


# a named training cycle with more of its steps beyond the vehicle is refused: the variant
# cannot drive it (the bundled presets' worst is 4 of 668 steps, truck12 on the ARB transient)
MAX_BEYOND = 0.05


def refuse_undrivable(problems: Sequence[CycleProblem]) -> None:
    """EcogearError if a training cycle has more than MAX_BEYOND of its steps beyond the
    vehicle in every gear (a motor too weak for it, a limiter below its speeds): the network
    would learn from what is left, and its figures would describe another cycle."""
    for i, p in enumerate(problems):
        bad = int((~p.table.feasible.any(axis=1)[: p.num_steps]).sum())
        if bad > MAX_BEYOND * p.num_steps:
            raise EcogearError(f"training.cycles[{i}]: {p.cycle.name!r}: {bad} of {p.num_steps} "
                               f"steps are beyond the vehicle in every gear (its motor's "
                               f"envelope or top speed): it cannot drive its training cycle")


def training_windows(problems: Sequence[CycleProblem],
                     num_gears: int) -> tuple[WindowSet, list[Dropped]]:
    """Every window of the problems within the vehicle, and per cycle what was dropped."""
    sets, dropped = [], []
    for p in problems:
        ok = within_vehicle(p)
        sets.append(take(problem_windows(p, num_gears), np.repeat(ok, num_gears)))
        bad = int((~p.table.feasible.any(axis=1)[: p.num_steps]).sum())
        if bad or not ok.all():
            dropped.append(Dropped(p.cycle.name, int((~ok).sum()), len(ok), bad))
    return concat(sets), dropped
