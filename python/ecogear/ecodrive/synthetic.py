"""Synthetic roads for the eco-drive network to train on (it is evaluated on real and held-out
routes, never these): grades that are piecewise linear between random breakpoints 150 to
1,500 m apart, flat stretches, rolling hills and long climbs and descents up to the
steepness of a motorway (±6 %), speed limits that are mostly above the band with slower
zones now and then. Deterministic for a seed."""

from __future__ import annotations

import numpy as np

from ..cycles import KMH
from ..route import Route

MAX_GRADE = 0.06


def hilly_route(rng: np.random.Generator, length_m: float, name: str) -> Route:
    """One flying route (it starts and ends at speed) of about length_m."""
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
    return Route(name, dist, limit, np.array(g), np.zeros(len(dist)), flying=True)


def training_routes(seed: int, count: int, length_m: float) -> list[Route]:
    rng = np.random.default_rng(seed)
    return [hilly_route(rng, length_m, f"synthetic{k}") for k in range(count)]
