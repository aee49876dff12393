"""A route as the eco-drive controller meets it: points every Δs along distance, each step's
grade (the altitude change over the step, so potential energy is exact), the speed limit at
each point (0 at a stop), stops and the set speed; and the horizon an ECU is given at a point
(an ADASIS-v2-like profile: the grade and the speed limit of each step ahead).

The speed band (what the controller may choose), from the horizon alone, the same in Python
and in the generated C (float32 arithmetic in the same order, so the two agree bit for bit):

    top    = v_set + over
    hi[K-1] = min(top, limit[K-1])
    hi[k]  = min(top, limit[k], sqrt(hi[k+1]² + 2 b Δs))    (brake at the driver's b for
                                                              every lower limit ahead)
    lo[k]  = min(max(v_set - under, v_min), hi[k])

hi[k] and lo[k] bound the speed at the end of step k. Where hi[0] < v_min (a stop or a slow
zone close ahead) the controller has no authority and the driver model drives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Config, EcoDriveConfig
from ..cycles import KMH, load_route
from ..errors import EcogearError
from ..route import Route

F32 = np.float32


@dataclass(frozen=True)
class Mission:
    name: str
    step_m: float
    grade: np.ndarray  # (M,) rise over run of step i: (h(s_i+1) - h(s_i)) / Δs
    limit: np.ndarray  # (M+1,) speed limit at point i, m/s (0: a stop)
    stop_s: np.ndarray  # (M+1,) standing time at point i
    flying: bool  # starts and ends at speed (no stop at the end)
    set_speed: float  # m/s
    start_speed: float  # m/s

    @property
    def num_steps(self) -> int:
        return len(self.grade)

    @property
    def length_m(self) -> float:
        return self.num_steps * self.step_m

    def horizons(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Every point's horizon at once: (M, k) grades and limits, as horizon(i, k)."""
        return self._ahead(np.arange(self.num_steps)[:, None] + np.arange(k)[None, :])

    def horizon(self, i: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """What the ECU is given at point i: the grade of steps i..i+k-1 and the speed limit
        at their end points, float32 (k,). Past the route's end the road is flat and the
        limit that of its end (0 at a stop)."""
        return self._ahead(np.arange(i, i + k))

    def _ahead(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = self.num_steps
        grade = np.where(idx < m, self.grade[np.minimum(idx, m - 1)], 0.0)
        limit = self.limit[np.minimum(idx + 1, m)]
        return grade.astype(F32), limit.astype(F32)


def band(limit: np.ndarray, set_speed: float | np.ndarray, e: EcoDriveConfig, decel: float
         ) -> tuple[np.ndarray, np.ndarray]:
    """(hi, lo) of every step's end speed from the horizon's limits (..., K), float32 as the
    C computes them; set_speed a scalar or one per horizon (...)."""
    limit = np.asarray(limit, dtype=F32)
    k = limit.shape[-1]
    v_set = np.asarray(set_speed, dtype=F32)[..., None]
    top = (v_set + F32(e.over_kmh * KMH)).astype(F32)
    floor = np.maximum((v_set - F32(e.under_kmh * KMH)).astype(F32),
                       F32(e.min_speed_kmh * KMH))
    brake = F32(2.0 * decel * e.step_m)
    hi = np.empty(np.broadcast_shapes(limit.shape, top.shape), F32)
    hi[..., k - 1] = np.minimum(top[..., 0], limit[..., k - 1])
    for j in range(k - 2, -1, -1):
        up = np.sqrt((hi[..., j + 1] * hi[..., j + 1] + brake).astype(F32))
        hi[..., j] = np.minimum(np.minimum(top[..., 0], limit[..., j]), up)
    lo = np.minimum(floor, hi)
    return hi, lo


def has_authority(hi0: float, e: EcoDriveConfig) -> bool:
    """Whether the controller may choose the next speed (else the driver model drives)."""
    return float(hi0) >= float(F32(e.min_speed_kmh * KMH))


def _altitude(route: Route, s: np.ndarray) -> np.ndarray:
    """h(s) = the integral of the route's grade, which is linear between its rows (exact)."""
    d, g = route.distance_m, route.grade
    h_rows = np.concatenate([[0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * np.diff(d))])
    s = np.clip(s, 0.0, None)
    j = np.clip(np.searchsorted(d, s, side="right") - 1, 0, len(d) - 2)
    x = s - d[j]
    span = d[j + 1] - d[j]
    slope = (g[j + 1] - g[j]) / span
    inside = s <= d[-1]
    h_in = h_rows[j] + g[j] * x + 0.5 * slope * x * x
    h_out = h_rows[-1] + g[-1] * (s - d[-1])  # past the last row: its grade goes on
    return np.where(inside, h_in, h_out)


def mission_from_route(route: Route, cfg: Config, top_speed: float) -> Mission:
    """The route on a grid of ecodrive.step_m: the last point at the nearest whole step to
    its end, each stop at the point nearest to it (at most half a step away; a stop a step
    after another is merged into it)."""
    e = cfg.ecodrive
    ds = e.step_m
    m = max(1, int(round(route.length_m / ds)))
    s = ds * np.arange(m + 1)
    h = _altitude(route, s)
    grade = np.diff(h) / ds
    limit_cap = top_speed * (1 - 1e-6)
    if cfg.driver.speed_limit_kmh > 0:
        limit_cap = min(limit_cap, cfg.driver.speed_limit_kmh * KMH)
    is_stop = (route.target_mps == 0) | (route.stop_s > 0)
    moving = np.flatnonzero(~is_stop)
    if len(moving) == 0:
        raise EcogearError(f"route {route.name}: every target speed is 0")
    # the target of the stretch from the last row at or before s (a stop row's stretch takes
    # the next moving row's), as the driver model reads it
    rows = np.searchsorted(route.distance_m, s, side="right") - 1
    nxt = moving[np.minimum(np.searchsorted(moving, rows), len(moving) - 1)]
    limit = np.minimum(route.target_mps[nxt], limit_cap)
    stop_s = np.zeros(m + 1)
    for r in np.flatnonzero(is_stop):
        if r == 0 and not route.flying:
            continue  # the start is a standstill anyway
        i = min(int(round(route.distance_m[r] / ds)), m)
        limit[i] = 0.0
        stop_s[i] += route.stop_s[r]
    if not route.flying:
        limit[m] = 0.0
    # A step cannot start and end at a standstill: a stop on the point after another is
    # merged into it (the later one), with both standing times.
    road = np.minimum(route.target_mps[nxt], limit_cap)
    for i in range(m):
        if limit[i] == 0.0 and limit[i + 1] == 0.0 and (i > 0 or route.flying):
            stop_s[i + 1] += stop_s[i]
            stop_s[i] = 0.0
            limit[i] = road[i]
    set_speed = e.set_speed_kmh * KMH
    start = min(set_speed, float(limit[0])) if route.flying else 0.0
    return Mission(route.name, ds, grade, limit, stop_s, route.flying, set_speed, start)


def load_mission(spec: str, cfg: Config, top_speed: float) -> Mission:
    """A bundled route by name or a route file (VECTO format) as an eco-drive mission."""
    from ..cycles import ROUTES, is_route

    if not is_route(spec):
        raise EcogearError(f"--route: {spec!r} is not a route along distance (bundled: "
                           f"{', '.join(ROUTES)}, or a VECTO .vdri / CSV with <s>,<v>)")
    return mission_from_route(load_route(spec), cfg, top_speed)
