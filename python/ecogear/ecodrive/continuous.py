"""The eco-drive window with its speeds truly continuous: the yardstick of the window DP's
speed lattice (ecogear.ecodrive.dp). For a window the DP has solved, Ipopt (in CasADi) moves
its end speeds off the lattice with its gears kept, minimising the same cost

    sum_k [ E_g(v_k, v_k+1) + λ Δt_k + p max(lo_k - v_k+1, 0) ] + shift cost * changes
      - κ ½ δm v_K²

under the same constraints (band, comfort, every chosen gear's speed limit and traction
envelope). The step model is ecogear.ecodrive.physics's, written in CasADi with the motor
torque a variable τ_k: τ_k >= the torque the wheel force asks for (traction through the
gearbox's efficiency, regeneration back through it: the larger of two lines) and >= the
envelope's regeneration limit, so the friction brake takes what regeneration cannot. The
motor's power grows with its torque, so the optimum puts τ_k on that bound; the plan found
is priced again in the physics itself (plan_cost), which does not rely on that.

The DP's plan is the starting point, so the difference is the lattice's error in the speed
alone for the DP's gears (docs/ecodrive.md, "How exact is the DP")."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import EcogearError
from ..motor import SPEED_FLOOR_RAD_S
from ..solvers.bonmin import QUIET, quiet_stdout
from .dp import Weights
from .physics import DistanceModel

SCALE_J = 1.0e5  # the cost in units of 100 kJ for Ipopt
# the limits a little inside the physics' own (which allow LIMIT_TOL): Ipopt's solution may
# lie on a constraint to within its tolerance, and plan_cost must still find it feasible
INSIDE = 1.0 - 1e-7


def plan_cost(model: DistanceModel, grade: np.ndarray, speeds: np.ndarray,
              gears: np.ndarray, g0: int, lo: np.ndarray, w: Weights) -> float:
    """A plan's cost (J) in the step model itself (DistanceModel.steps), as the DP counts it;
    inf where a step is not feasible in its gear."""
    v = np.asarray(speeds, dtype=float)
    n = len(gears)
    total = 0.0
    for k in range(n):
        st = model.steps(v[k], v[k + 1], float(grade[k]))
        g = int(gears[k])
        if not st.feasible[g]:
            return float("inf")
        total += float(st.energy_j[g]) + w.time_w * float(st.dt_s) \
            + w.band_j_per_mps * max(float(lo[k]) - v[k + 1], 0.0)
    shifts = int(np.count_nonzero(np.diff(np.concatenate([[g0], gears]))))
    return total + w.shift_j * shifts - w.terminal_ke * 0.5 * model.delta_m * v[n] ** 2


class _Step:
    """One step's terms in CasADi, from end speeds v0 -> v1 on a grade in a gear of ratio r
    with the motor torque tau: its motor energy, its duration, the torque's bounds (always
    kept: the friction brake adds only drag) and the gear's own limits (speed, traction
    envelope), each as (expression, upper bound)."""

    def __init__(self, model: DistanceModel, v0, v1, grade: float, r: float, tau) -> None:
        veh = model.vehicle
        cv, mot = veh.cfg.vehicle, veh.cfg.motor
        poly, ds, eta, rw = veh.motor.poly, model.step_m, cv.transmission_efficiency, \
            cv.wheel_radius_m
        a = (v1 * v1 - v0 * v0) / (2.0 * ds)
        vm = 0.5 * (v0 + v1)
        self.dt = 2.0 * ds / (v0 + v1)
        force = (model.delta_m * a + cv.aero_coeff_kg_per_m * vm * vm
                 + cv.mass_kg * cv.gravity_mps2 * (grade + cv.rolling_resistance)
                 / np.sqrt(1.0 + grade * grade))
        tw = force * rw
        om = vm * r / rw
        t_trac = tw / (r * eta)
        ts, wsc, rho = tau / poly.torque_scale, om / poly.speed_scale, poly.rho
        power = (rho[0, 0] + wsc * (rho[0, 1] + wsc * rho[0, 2])
                 + ts * (rho[1, 0] + wsc * (rho[1, 1] + wsc * rho[1, 2])
                         + ts * (rho[2, 0] + wsc * (rho[2, 1] + wsc * rho[2, 2]))))
        self.energy = power * self.dt
        # tau >= the torque asked for in traction and in regeneration, and >= regeneration's
        # envelope (the power limit's form needs the motor above its speed floor)
        self.torque = [(t_trac - tau, 0.0), (tw * eta / r - tau, 0.0),
                       (-tau, mot.peak_torque_nm), (-tau * om, mot.peak_power_w),
                       (SPEED_FLOOR_RAD_S - om, 0.0)]
        w_lim = veh.motor.max_speed * INSIDE
        self.gear = [(t_trac, mot.peak_torque_nm * INSIDE),
                     (t_trac * om, mot.peak_power_w * INSIDE),
                     (v0 * r / rw, w_lim), (v1 * r / rw, w_lim)]


def _start(model: DistanceModel, grade: np.ndarray, speeds: np.ndarray) -> list:
    return [model.steps(float(speeds[k]), float(speeds[k + 1]), float(grade[k]))
            for k in range(len(speeds) - 1)]


def _window_bounds(speeds, hi, lo, floor, model, n):
    """The end speeds' bounds and the comfort constraints' limits."""
    v_start = np.asarray(speeds[1:], dtype=float)
    two_ds = 2.0 * model.step_m
    comfort = (-two_ds * model.decel_max * INSIDE, two_ds * model.accel_max * INSIDE)
    return (v_start, np.minimum(floor, v_start), np.maximum(hi, v_start),
            np.maximum(np.asarray(lo, dtype=float) - v_start, 0.0), comfort)


def refine_speeds(model: DistanceModel, grade: np.ndarray, hi: np.ndarray, lo: np.ndarray,
                  floor: np.ndarray, speeds: np.ndarray, gears: np.ndarray, g0: int,
                  w: Weights) -> tuple[np.ndarray, float]:
    """The window's end speeds minimising its cost with `gears` kept (Ipopt), from the plan
    `speeds` (v0 first, fixed): each end speed within [floor_k, hi_k] (floor: the lowest the
    DP may plan there) and the comfort limits. Returns the speeds and their cost by
    plan_cost."""
    n = len(gears)
    v, tau, u = ca.SX.sym("v", n), ca.SX.sym("tau", n), ca.SX.sym("u", n)
    v_all = ca.vertcat(float(speeds[0]), v)
    v_start, lbv, ubv, u_start, comfort = _window_bounds(speeds, hi, lo, floor, model, n)
    f, g_expr, lbg, ubg = 0.0, [], [], []
    for k in range(n):
        st = _Step(model, v_all[k], v_all[k + 1], float(grade[k]),
                   float(model.vehicle.ratios[int(gears[k])]), tau[k])
        f += (st.energy + w.time_w * st.dt + w.band_j_per_mps * u[k]) / SCALE_J
        for e, ub in st.torque + st.gear:
            g_expr.append(e)
            lbg.append(-ca.inf)
            ubg.append(ub)
        g_expr += [v_all[k + 1] ** 2 - v_all[k] ** 2, u[k] + v_all[k + 1]]  # u >= lo - v
        lbg += [comfort[0], float(lo[k])]
        ubg += [comfort[1], ca.inf]
    f -= w.terminal_ke * 0.5 * model.delta_m * v[n - 1] ** 2 / SCALE_J
    solver = ca.nlpsol("ecodrive_window", "ipopt",
                       {"x": ca.vertcat(v, tau, u), "f": f, "g": ca.vertcat(*g_expr)},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes",
                                                       "tol": 1e-10, "max_iter": 500}})
    tau_start = [float(s.torque_nm[int(gears[k])])
                 for k, s in enumerate(_start(model, grade, speeds))]
    res = solver(x0=np.concatenate([v_start, tau_start, u_start]),
                 lbx=np.concatenate([lbv, np.full(n, -np.inf), np.zeros(n)]),
                 ubx=np.concatenate([ubv, np.full(2 * n, np.inf)]), lbg=lbg, ubg=ubg)
    status = solver.stats()["return_status"]
    if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
        raise EcogearError(f"ipopt: eco-drive window failed ({status})")
    out = np.concatenate([[float(speeds[0])], np.array(res["x"][:n]).ravel()])
    return out, plan_cost(model, grade, out, gears, g0, lo, w)


def solve_mixed(model: DistanceModel, grade: np.ndarray, hi: np.ndarray, lo: np.ndarray,
                floor: np.ndarray, speeds: np.ndarray, gears: np.ndarray, g0: int,
                w: Weights, cutoff_j: float, time_limit_s: float = 120.0
                ) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The window with its end speeds continuous and its gears integer, by Bonmin (B-BB):
    outer convexification as the gear-only window (solvers.bonmin), binary b_kg with
    sum_g b_kg = 1, the energy sum_g b_kg E_g(v_k, v_k+1, tau_kg), each gear's own limits
    vanishing where it is not chosen (b_kg (limit expression - limit) <= 0), shifts
    s_k >= b_kg - b_k-1,g. Started from the plan (speeds, gears). The problem is nonconvex
    (the binaries multiply the energies), so B-BB's answer is a local one: the yardstick
    compares it with the DP's and with refine_speeds' on the DP's gears. cutoff_j: only plans
    cheaper than this count (refine_speeds' cost on the DP's gears: the search then prunes
    every node that cannot beat it). Returns the speeds, the gears and their cost by
    plan_cost; None where B-BB finds no plan below the cutoff. Raises when the time limit
    strikes first."""
    n, g_count = len(gears), model.num_gears
    ratios = model.vehicle.ratios
    v = ca.SX.sym("v", n)
    b = ca.SX.sym("b", g_count, n)
    tau = ca.SX.sym("tau", g_count, n)
    u, sft = ca.SX.sym("u", n), ca.SX.sym("s", n)
    v_all = ca.vertcat(float(speeds[0]), v)
    v_start, lbv, ubv, u_start, comfort = _window_bounds(speeds, hi, lo, floor, model, n)
    onehot = np.eye(g_count)[int(g0)]
    f, g_expr, lbg, ubg = 0.0, [], [], []
    for k in range(n):
        energy = 0.0
        dt = None
        for g in range(g_count):
            st = _Step(model, v_all[k], v_all[k + 1], float(grade[k]), float(ratios[g]),
                       tau[g, k])
            dt = st.dt
            energy += b[g, k] * st.energy
            for e, ub in st.torque:
                g_expr.append(e)
                lbg.append(-ca.inf)
                ubg.append(ub)
            for e, ub in st.gear:  # vanishing where the gear is not chosen
                g_expr.append(b[g, k] * (e - ub))
                lbg.append(-ca.inf)
                ubg.append(0.0)
            prev = onehot[g] if k == 0 else b[g, k - 1]
            g_expr.append(sft[k] - (b[g, k] - prev))
            lbg.append(0.0)
            ubg.append(ca.inf)
        f += (energy + w.time_w * dt + w.band_j_per_mps * u[k] + w.shift_j * sft[k]) / SCALE_J
        g_expr += [ca.sum1(b[:, k]) - 1.0, v_all[k + 1] ** 2 - v_all[k] ** 2,
                   u[k] + v_all[k + 1]]
        lbg += [0.0, comfort[0], float(lo[k])]
        ubg += [0.0, comfort[1], ca.inf]
    f -= w.terminal_ke * 0.5 * model.delta_m * v[n - 1] ** 2 / SCALE_J
    x = ca.vertcat(v, ca.vec(b), ca.vec(tau), u, sft)
    solver = ca.nlpsol("ecodrive_mixed", "bonmin",
                       {"x": x, "f": f, "g": ca.vertcat(*g_expr)},
                       {"discrete": [False] * n + [True] * (g_count * n)
                        + [False] * (g_count * n + 2 * n), "print_time": False,
                        "bonmin": {"algorithm": "B-BB", "print_level": 0, "sb": "yes",
                                   "time_limit": time_limit_s, "cutoff": cutoff_j / SCALE_J,
                                   **QUIET}})
    st0 = _start(model, grade, speeds)
    b_start = np.eye(g_count)[np.asarray(gears, dtype=int)].T  # (G, n)
    tau_start = np.array([[float(s.torque_nm[g]) for s in st0] for g in range(g_count)])
    shifts = (np.diff(np.concatenate([[g0], gears])) != 0).astype(float)
    x0 = np.concatenate([v_start, b_start.ravel(order="F"), tau_start.ravel(order="F"),
                         u_start, shifts])
    lbx = np.concatenate([lbv, np.zeros(g_count * n), np.full(g_count * n, -np.inf),
                          np.zeros(2 * n)])
    ubx = np.concatenate([ubv, np.ones(g_count * n), np.full(g_count * n, np.inf),
                          np.full(n, np.inf), np.ones(n)])
    with quiet_stdout():
        res = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    status = solver.stats()["return_status"]
    if status == "INFEASIBLE":  # nothing below the cutoff
        return None
    if status != "SUCCESS":
        raise EcogearError(f"bonmin: eco-drive window failed ({status})")
    xs = np.array(res["x"]).ravel()
    out_v = np.concatenate([[float(speeds[0])], xs[:n]])
    out_g = np.argmax(xs[n:n + g_count * n].reshape(n, g_count), axis=1)
    return out_v, out_g, plan_cost(model, grade, out_v, out_g, g0, lo, w)
