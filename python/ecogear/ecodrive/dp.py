"""The exact eco-drive MPC by dynamic programming over (point, speed, gear): the optimum of
one window (the MPC's own, in receding horizon) or of a whole stretch of the route (the
bound), on a lattice of speeds.

A window of K steps from the exact speed v0 and gear g0 minimises

    sum_k [ E_g(v_k, v_k+1, grade_k) + λ Δt(v_k, v_k+1) + p max(lo_k - v_k+1, 0) ]
      + shift cost * (gear changes, the first included) - κ ½ δm v_K²

over end speeds v_k+1 on the lattice within [lo_k - slack, hi_k] and gears that can drive
each step within the comfort limits. λ weighs trip time, p is the band penalty (a climb
beyond the vehicle's power may force the speed below the band; going there by choice pays
p per m/s), κ values the kinetic energy left at the window's end. The window ends early at
the first point where the controller has no authority (hi < v_min).

The lattice spans [v_min - slack, v_set + over] in steps of ecodrive.grid_kmh; the energy of
every lattice step within the comfort limits is tabulated once per mission (it does not
depend on the window, λ or the band), so a window costs a few hundred thousand lookups.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ..config import Config
from ..cycles import KMH
from ..vehicle import LIMIT_TOL
from .mission import Mission
from .physics import DistanceModel

# A window's lattice reaches FLOOR_SLACK_KMH below its band, and below that only where full
# power cannot keep the speed up: down to FLOOR_MARGIN cells under the highest reachable.
FLOOR_SLACK_KMH = 2.0
FLOOR_MARGIN = 12
ROUNDING = 1e-3  # of a lattice cell: float32 bands round to the lattice point they mean
BLOCK = 64  # mission points per cached table block (a block holds BLOCK + horizon points)


@dataclass(frozen=True)
class Lattice:
    base: float  # m/s of index 0
    step: float  # m/s between indices
    size: int
    reach: int  # D: the comfort limits move at most D indices per step (offsets 0..2D)

    def speed(self, j: np.ndarray | int) -> np.ndarray:
        return self.base + self.step * np.asarray(j, dtype=float)

    def floor_index(self, v: np.ndarray) -> np.ndarray:
        """The highest index at or below v (-1 if below the lattice), with a margin of
        ROUNDING cells: a band computed in float32 (as the C does) maps a lattice speed to
        its own index (85 km/h in float32 lies 4e-7 m/s below the float64 lattice point)."""
        return np.floor((np.asarray(v, dtype=float) - self.base) / self.step
                        + ROUNDING).astype(np.int64)

    def ceil_index(self, v: np.ndarray) -> np.ndarray:
        return np.ceil((np.asarray(v, dtype=float) - self.base) / self.step
                       - ROUNDING).astype(np.int64)


def lattice_for(cfg: Config, model: DistanceModel) -> Lattice:
    e = cfg.ecodrive
    step = e.grid_kmh * KMH
    lo = max(e.min_speed_kmh - e.grid_slack_kmh, e.grid_kmh) * KMH
    base = step * math.floor(lo / step + 1e-9)
    top = (e.set_speed_kmh + e.over_kmh) * KMH
    size = int(math.floor((top - base) / step + 1e-9)) + 1
    # the largest speed change the comfort limits allow over one step, anywhere on it
    two_ds = 2.0 * e.step_m
    v_top = base + step * (size - 1)
    up = math.sqrt(base * base + two_ds * model.accel_max) - base
    down = v_top - math.sqrt(max(v_top * v_top - two_ds * model.decel_max, 0.0))
    reach = int(math.ceil(max(up, down) / step)) + 1
    return Lattice(base, step, size, reach)


class MissionTable:
    """Every lattice step's energy per gear at the points of a mission, float32
    (points, J, 2D+1, G), +inf where the gear cannot drive it or comfort forbids it, built a
    block at a time as the horizon slides (a 100 km route's whole table would take
    gigabytes); and each lattice step's duration (J, 2D+1).

    The step model is ecogear.ecodrive.physics's, evaluated in a form that the grade enters
    only through the road force: per lattice step and gear the motor speed, the envelope and
    the power polynomial's coefficients in the torque are computed once, and a point adds
    its road force (tests/test_ecodrive.py holds it to DistanceModel.steps)."""

    def __init__(self, mission: Mission, model: DistanceModel, lattice: Lattice,
                 horizon: int) -> None:
        self.mission, self.model, self.lattice = mission, model, lattice
        self.horizon = horizon
        veh = model.vehicle
        cv = veh.cfg.vehicle
        j, d = lattice.size, 2 * lattice.reach + 1
        a = np.arange(j)[:, None]
        b = a + np.arange(d)[None, :] - lattice.reach
        inside = (b >= 0) & (b < j)
        v0 = lattice.speed(a) * np.ones((1, d))
        v1 = lattice.speed(np.clip(b, 0, j - 1))
        lo, hi = model.comfort_range(v0)
        ok = inside & (v1 >= lo - 1e-9) & (v1 <= hi + 1e-9)
        self.dt = np.where(ok, model.duration(v0, v1), np.inf)
        # offsets within comfort per start index (the kernel's loop bounds)
        self.d_lo = np.argmax(ok, axis=1).astype(np.int64)
        self.d_hi = (d - 1 - np.argmax(ok[:, ::-1], axis=1)).astype(np.int64)
        v_mid = 0.5 * (v0 + v1)
        # force without the road term (which a point adds): delta m a + A v_mid^2
        self.f_dyn = model.delta_m * model.accel(v0, v1) + cv.aero_coeff_kg_per_m * v_mid ** 2
        w = veh.motor_speed(v_mid)  # (J, D, G)
        self.t_max = veh.motor.max_torque(w)
        self.speed_ok = (veh.motor_speed(np.maximum(v0, v1))
                         <= veh.motor.max_speed * (1 + LIMIT_TOL)) & ok[..., None]
        poly = veh.motor.poly
        ws = w / poly.speed_scale
        wp = np.stack([np.ones_like(ws), ws, ws * ws])  # (3, J, D, G)
        # P(T, w) = c0 + c1 T + c2 T^2 with c_i = sum_j rho_ij (w/w_s)^j / T_s^i
        self.c = [np.einsum("j,j...->...", poly.rho[i], wp) / poly.torque_scale ** i
                  for i in range(3)]
        self.trac = cv.wheel_radius_m / (veh.ratios * cv.transmission_efficiency)
        self.regen = cv.wheel_radius_m * cv.transmission_efficiency / veh.ratios
        self.first_gear = np.argmax(self.speed_ok.any(axis=1), axis=1).astype(np.int64)
        self._blocks: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def points(self, i0: int, n: int) -> np.ndarray:
        """The tables of points i0..i0+n-1 (steps of the mission; past its end, flat)."""
        mission, veh = self.mission, self.model.vehicle
        cv = veh.cfg.vehicle
        m = mission.num_steps
        idx = np.arange(i0, i0 + n)
        grade = np.where(idx < m, mission.grade[np.minimum(idx, m - 1)], 0.0)
        root = np.sqrt(1.0 + grade * grade)
        road = cv.mass_kg * cv.gravity_mps2 * (grade / root + cv.rolling_resistance / root)
        out = np.empty((n, *self.speed_ok.shape), np.float32)
        top = np.empty((n, self.lattice.size), np.int64)
        _tables(road, self.f_dyn, self.dt, self.d_lo, self.d_hi, self.speed_ok, self.t_max,
                self.c[0], self.c[1], self.c[2], self.trac, self.regen, 1.0 + LIMIT_TOL, out,
                top)
        return out, top

    def block(self, i0: int) -> tuple[np.ndarray, np.ndarray, int]:
        """(tables, highest drivable offsets, first point) holding points i0 .. i0 +
        horizon - 1."""
        b = i0 // BLOCK
        if b not in self._blocks:
            if len(self._blocks) >= 2:  # the horizon slides forward: drop the oldest
                self._blocks.pop(min(self._blocks))
            self._blocks[b] = self.points(b * BLOCK, BLOCK + self.horizon)
        return (*self._blocks[b], b * BLOCK)

    def first_step(self, i: int, v0: float) -> tuple[np.ndarray, np.ndarray]:
        """The energies (J, G) and durations (J,) of step i from the exact speed v0 to every
        lattice speed (inf where infeasible or beyond comfort)."""
        lat = self.lattice
        v1 = lat.speed(np.arange(lat.size))
        lo, hi = self.model.comfort_range(v0)
        ok = (v1 >= lo - 1e-9) & (v1 <= hi + 1e-9)
        grade = self.mission.grade[min(i, self.mission.num_steps - 1)]
        st = self.model.steps(np.full(lat.size, v0), v1, np.full(lat.size, grade))
        e = np.where(st.feasible & ok[:, None], st.energy_j, np.inf)
        return e, np.where(ok, st.dt_s, np.inf)


@dataclass(frozen=True)
class Plan:
    speeds: np.ndarray  # (n+1,) from v0: the planned end speed of every step
    gears: np.ndarray  # (n,)
    objective: float  # the window's cost (J)

    @property
    def feasible(self) -> bool:
        return math.isfinite(self.objective)


@dataclass(frozen=True)
class Weights:
    """The cost's weights: λ (J/s), the band penalty p (J per m/s), the shift cost (J), κ."""

    time_w: float
    band_j_per_mps: float
    shift_j: float
    terminal_ke: float


def solve(table: MissionTable, i0: int, v0: float, g0: int, hi: np.ndarray, lo: np.ndarray,
          w: Weights, slack_mps: float) -> Plan:
    """The optimal plan of the len(hi) steps from point i0 (v0, gear g0), with the bands
    (hi, lo) of every step's end speed: the lattice indices within [lo - slack, hi]. A long
    stretch is solved backwards a block of tables at a time."""
    lat = table.lattice
    n = len(hi)
    lo = np.asarray(lo, dtype=float)
    top = np.minimum(lat.floor_index(hi), lat.size - 1)
    bottom = np.maximum(lat.ceil_index(lo - slack_mps), 0)
    if n <= table.horizon:
        # A window reaches below its band only where full power cannot keep to it: the
        # highest speed reachable at each point (from the drivable offsets) bounds it.
        energy, d_top, first = table.block(i0)
        bottom = _floors(d_top, i0 - first, int(lat.floor_index(v0)), top, bottom,
                         lat.ceil_index(lo - FLOOR_SLACK_KMH * KMH), lat.reach, FLOOR_MARGIN)
    j_count, g_count = lat.size, table.model.num_gears
    value = np.full((j_count, g_count), np.inf)
    v_end = lat.speed(np.arange(j_count))
    end = slice(bottom[n - 1], top[n - 1] + 1)
    value[end] = -w.terminal_ke * 0.5 * table.model.delta_m * (v_end[end] ** 2)[:, None]
    choice_b = np.zeros((n, j_count, g_count), np.int32)
    choice_g = np.zeros((n, j_count, g_count), np.int32)
    k = n
    while k > 1:  # steps k-1 .. 1 of the window are points i0 + k-1 .. i0 + 1
        if n <= table.horizon:
            energy, d_top, first = table.block(i0)
            ks = 1
        else:
            ks = max(1, k - BLOCK)
            (energy, d_top), first = table.points(i0 + ks, k - ks), i0 + ks
        value = _backward(energy, d_top, i0 - first, table.dt, table.d_lo, table.d_hi,
                          table.first_gear, ks, k, value, choice_b, choice_g, top, bottom, lo,
                          lat.base, lat.step, lat.reach, w.time_w, w.band_j_per_mps, w.shift_j)
        k = ks
    e0, dt0 = table.first_step(i0, v0)
    b0, gb, obj = _first(e0, dt0, value, top[0], bottom[0], lo[0], lat.base, lat.step,
                         w.time_w, w.band_j_per_mps, w.shift_j, int(g0))
    if b0 < 0:
        return Plan(np.full(n + 1, v0), np.full(n, g0), np.inf)
    b, g = _recover(choice_b, choice_g, b0, gb, n)
    return Plan(np.concatenate([[v0], lat.speed(b)]), g, float(obj))


@numba.njit(cache=True)
def _tables(road, f_dyn, dt, d_lo, d_hi, speed_ok, t_max, c0, c1, c2, trac, regen, tol,
            out, top):  # pragma: no cover - compiled
    """out[p, a, d, g]: the energy of lattice step (a, d) in gear g at a point of road force
    road[p] (DistanceModel.steps term by term), +inf where infeasible or beyond comfort;
    top[p, a]: the highest offset d some gear can drive (-1: none)."""
    j_count, d_count, g_count = speed_ok.shape
    for p in range(len(road)):
        for a in range(j_count):
            top[p, a] = -1
            for d in range(d_count):
                if d < d_lo[a] or d > d_hi[a]:
                    for g in range(g_count):
                        out[p, a, d, g] = np.inf
                    continue
                force = f_dyn[a, d] + road[p]
                for g in range(g_count):
                    tm = t_max[a, d, g]
                    t = force * trac[g] if force >= 0.0 else force * regen[g]
                    if not speed_ok[a, d, g] or t > tm * tol:
                        out[p, a, d, g] = np.inf
                        continue
                    if t < -tm:
                        t = -tm
                    out[p, a, d, g] = (c0[a, d, g] + t * (c1[a, d, g] + t * c2[a, d, g])) \
                        * dt[a, d]
                    top[p, a] = d


@numba.njit(cache=True)
def _backward(energy, d_top, off, dt, d_lo, d_hi, first_gear, ks, ke, value, choice_b,
              choice_g, top, bottom, lo, base, step, reach, lam, pen, shift):  # pragma: no cover
    """Steps ke-1 down to ks (>= 1) of a window: step k's tables are energy[off + k]. Returns
    the value (J, G) at step ks's start; fills the choices."""
    j_count, g_count = energy.shape[1], energy.shape[3]
    inf = np.inf
    u = np.empty(g_count)
    ub = np.empty(g_count, np.int32)
    for k in range(ke - 1, ks - 1, -1):
        new = np.full((j_count, g_count), inf)
        lo_k = lo[k]
        e_k = energy[off + k]
        for a in range(bottom[k - 1], top[k - 1] + 1):
            g0 = first_gear[a]
            for g in range(g_count):
                u[g] = inf
                ub[g] = -1
            d0 = max(d_lo[a], bottom[k] - a + reach)
            d1 = min(d_hi[a], top[k] - a + reach, d_top[off + k, a])
            for d in range(d0, d1 + 1):
                b = a + d - reach
                vb = base + step * b
                extra = lam * dt[a, d]
                if vb < lo_k:
                    extra += pen * (lo_k - vb)
                for g in range(g0, g_count):  # branch-free: inf + x stays inf
                    c = e_k[a, d, g] + extra + value[b, g]
                    better = c < u[g]
                    u[g] = c if better else u[g]
                    ub[g] = b if better else ub[g]
            # from the previous gear gp: keep it, or change to the best one for the shift cost
            g_best = 0
            for g in range(1, g_count):
                if u[g] < u[g_best]:
                    g_best = g
            for gp in range(g_count):
                if u[gp] <= u[g_best] + shift:
                    new[a, gp] = u[gp]
                    choice_g[k, a, gp] = gp
                    choice_b[k, a, gp] = ub[gp]
                else:
                    new[a, gp] = u[g_best] + shift
                    choice_g[k, a, gp] = g_best
                    choice_b[k, a, gp] = ub[g_best]
        value = new
    return value


@numba.njit(cache=True)
def _floors(d_top, off, j0, top, bottom_wide, bottom_band, reach,
            margin):  # pragma: no cover - compiled
    """Each point's lowest lattice index of a window: the band's (bottom_band) unless the
    highest speed reachable at full effort from v0 (index j0) lies below it, then that less
    `margin` cells; never below the wide bottom."""
    n = len(top)
    out = np.empty(n, np.int64)
    fwd = j0
    for k in range(n):  # step k is point i0 + k, from the highest speed reached before it
        hi_d = d_top[off + k, fwd] if 0 <= fwd < d_top.shape[1] else -1
        fwd = min(top[k], fwd + hi_d - reach) if hi_d >= 0 else bottom_wide[k]
        out[k] = max(bottom_wide[k], min(bottom_band[k], fwd - margin))
    return out


@numba.njit(cache=True)
def _first(e0, dt0, value, top0, bottom0, lo0, base, step, lam, pen, shift,
           g0):  # pragma: no cover - compiled
    """The first step from the exact speed and gear: (index, gear, objective); -1 if none."""
    best = np.inf
    best_b = -1
    best_g = g0
    for g in range(e0.shape[1]):
        for b in range(bottom0, top0 + 1):
            e = e0[b, g]
            if e == np.inf:
                continue
            c = e + lam * dt0[b] + value[b, g]
            vb = base + step * b
            if vb < lo0:
                c += pen * (lo0 - vb)
            if g != g0:
                c += shift
            if c < best:
                best = c
                best_b = b
                best_g = g
    return best_b, best_g, best


@numba.njit(cache=True)
def _recover(choice_b, choice_g, b0, g0, n):  # pragma: no cover - compiled
    out_b = np.zeros(n, np.int64)
    out_g = np.zeros(n, np.int64)
    out_b[0] = b0
    out_g[0] = g0
    a, gp = b0, g0
    for k in range(1, n):
        out_b[k] = choice_b[k, a, gp]
        out_g[k] = choice_g[k, a, gp]
        a, gp = out_b[k], out_g[k]
    return out_b, out_g


def stage_evaluations(table: MissionTable, i0: int, v0: float, hi: np.ndarray,
                      lo: np.ndarray, slack_mps: float) -> int:
    """How many (state, next speed, gear) transitions solve() evaluates for this window: the
    same loop bounds as its kernels (a deterministic count of its work)."""
    lat = table.lattice
    lo = np.asarray(lo, dtype=float)
    top = np.minimum(lat.floor_index(hi), lat.size - 1)
    bottom = np.maximum(lat.ceil_index(lo - slack_mps), 0)
    energy, d_top, first = table.block(i0)
    bottom = _floors(d_top, i0 - first, int(lat.floor_index(v0)), top, bottom,
                     lat.ceil_index(lo - FLOOR_SLACK_KMH * KMH), lat.reach, FLOOR_MARGIN)
    return int(_count(d_top, i0 - first, table.d_lo, table.d_hi, table.first_gear, len(hi),
                      top, bottom, lat.reach, energy.shape[3]))


@numba.njit(cache=True)
def _count(d_top, off, d_lo, d_hi, first_gear, n, top, bottom, reach,
           g_count):  # pragma: no cover - compiled
    total = (top[0] - bottom[0] + 1) * g_count  # the first step from v0
    for k in range(n - 1, 0, -1):
        for a in range(bottom[k - 1], top[k - 1] + 1):
            d0 = max(d_lo[a], bottom[k] - a + reach)
            d1 = min(d_hi[a], top[k] - a + reach, d_top[off + k, a])
            if d1 >= d0:
                total += (d1 - d0 + 1) * (g_count - first_gear[a])
    return total
