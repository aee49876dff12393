"""Synthetic roads for the eco-drive network to train on (it is evaluated on real and held-out
routes, never these): grades that are piecewise linear between random breakpoints 150 to
1,500 m apart, flat stretches, rolling hills and long climbs and descents up to the
steepness of a motorway (±6 %), speed limits that are mostly above the band with slower
zones now and then, and now and then a town or a stop where the driver model takes over
(a limit below ecodrive.min_speed_kmh). Deterministic for a seed."""

from __future__ import annotations

import numpy as np

from ..cycles import KMH
from ..route import Route

MAX_GRADE = 0.06
# Handovers per breakpoint stretch (about one every 8 km): without them the network learned
# the approach to a town or a stop (the band's top falling below the lowest speed the
# controller may drive) from the training routes' few alone, and braked too early before
# each (docs/ecodrive.md, "Towns and stops in the training").
HANDOVER_P = 0.10


def hilly_route(rng: np.random.Generator, length_m: float, name: str,
                towns: np.random.Generator | None = None) -> Route:
    """One flying route (it starts and ends at speed) of about length_m; `towns` draws its
    handovers (none without it)."""
    s, d, g = 0.0, [0.0], [0.0]
    while s < length_m:
        s += float(rng.uniform(150.0, 1500.0))
        kind = rng.random()
        if kind < 0.25:
            grade = rng.normal(0.0, 0.003)  # flat
        elif kind < 0.7:
            grade = rng.normal(0.0, 0.02)  # rolling
        else:
            grade = rng.choice([-1.0, 1.0]) * rng.uniform(0.02, MAX_GRADE)  # a long one
        d.append(s)
        g.append(float(np.clip(grade, -MAX_GRADE, MAX_GRADE)))
    dist = np.array(d)
    limit = np.full(len(dist), 100.0 * KMH)
    i = 0
    while i < len(dist):  # slower zones: a few hundred metres to a few kilometres
        if rng.random() < 0.08:
            n = int(rng.integers(1, 5))
            limit[i: i + n] = rng.choice([60.0, 70.0, 80.0]) * KMH
            i += n
        i += 1
    grade = np.array(g)
    stop_s = np.zeros(len(dist))
    if towns is not None:
        dist, limit, grade, stop_s = _with_handovers(towns, dist, limit, grade)
    return Route(name, dist, limit, grade, stop_s, flying=True)


def _with_handovers(rng: np.random.Generator, dist: np.ndarray, limit: np.ndarray,
                    grade: np.ndarray) -> tuple[np.ndarray, ...]:
    """New rows inside the breakpoint stretches (the grade interpolated there, so the road's
    profile is unchanged): a stop (standing 0-30 s) or a town of 20-45 km/h over 100-600 m,
    the stretch's limit again after it. Not in the first or last 2 km."""
    rows = [(float(s), float(v), float(gr), 0.0)
            for s, v, gr in zip(dist, limit, grade, strict=True)]
    for j in range(len(dist) - 1):
        a, b = float(dist[j]), float(dist[j + 1])
        if rng.random() >= HANDOVER_P:
            continue
        x = float(rng.uniform(a, b))
        if x < 2000.0 or x > dist[-1] - 2000.0:
            continue
        v_after = float(limit[j])  # the stretch's target goes on after the event
        if rng.random() < 0.5:
            ends = [(x, 0.0, float(rng.uniform(0.0, 30.0))), (x + 1.0, v_after, 0.0)]
        else:
            town = float(rng.uniform(20.0, 45.0)) * KMH
            ends = [(x, town, 0.0), (x + float(rng.uniform(100.0, 600.0)), v_after, 0.0)]
        for s, v, stand in ends:
            if s < b:
                rows.append((s, v, float(np.interp(s, dist, grade)), stand))
    rows.sort(key=lambda r: r[0])  # a town running past the next breakpoint ends there
    out = np.array(rows)
    return out[:, 0], out[:, 1], out[:, 2], out[:, 3]


def training_routes(seed: int, count: int, length_m: float) -> list[Route]:
    rng = np.random.default_rng(seed)
    towns = np.random.default_rng([seed, 1])  # its own stream: the hills stay as they were
    return [hilly_route(rng, length_m, f"synthetic{k}", towns) for k in range(count)]
