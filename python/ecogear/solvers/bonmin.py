"""The MPC window as a MINLP in CasADi, solved by Bonmin (B-BB), formulated as in the paper:
binary controls b_ik, the energy state x_k, and the outer-convexified dynamics

    x_0 = 0,  x_{k+1} = x_k + sum_i b_ik f_i(p_k),  sum_i b_ik = 1,

which equals eq. (13a) x_{k+1} = sum_i b_ik (x_k + f_i) once sum_i b_ik = 1 holds; the
linear form keeps the relaxation convex, so branch-and-bound is exact. Shifts enter through
s_k >= b_ik - b_i,k-1 (s_k = 1 for a change), dwell through sum of s over d steps <= 1.
Energies are scaled to kJ for Ipopt. Gears not allowed at a step get the bound b_ik <= 0.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

import casadi as ca
import numpy as np

from ..errors import EcogearError
from ..problem import Costs

SCALE_J = 1000.0
# Bonmin's own logs off (its node log needs quiet_stdout besides)
QUIET = {k: 0 for k in ("bb_log_level", "nlp_log_level", "fp_log_level", "lp_log_level",
                        "milp_log_level", "oa_log_level")}


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Bonmin's node log (NLP0014I ...) ignores its log-level options and writes to the C
    stdout; send file descriptor 1 to /dev/null for the duration of a solve."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class BonminWindowSolver:
    def __init__(self, horizon: int, num_gears: int, costs: Costs) -> None:
        n, g = horizon, num_gears
        self.n, self.g, self.costs = n, g, costs
        b = ca.SX.sym("b", g, n)
        x = ca.SX.sym("x", n + 1)
        s = ca.SX.sym("s", n)
        energy = ca.SX.sym("E", g, n)
        gear0 = ca.SX.sym("gear0", g)
        cons, lbg, ubg = [x[0]], [0.0], [0.0]
        for k in range(n):
            cons.append(x[k + 1] - x[k] - ca.dot(b[:, k], energy[:, k]))
            cons.append(ca.sum1(b[:, k]) - 1)
            lbg += [0.0, 0.0]
            ubg += [0.0, 0.0]
            prev = gear0 if k == 0 else b[:, k - 1]
            for i in range(g):
                cons.append(s[k] - (b[i, k] - prev[i]))
                lbg.append(0.0)
                ubg.append(ca.inf)
        d = costs.dwell_steps
        if d >= 2:
            for k in range(n):
                cons.append(ca.sum1(s[k : min(k + d, n)]))
                lbg.append(-ca.inf)
                ubg.append(1.0)
        self.lbg, self.ubg = lbg, ubg
        w = ca.vertcat(ca.vec(b), x, s)
        f = x[n] + (costs.shift_cost_j / SCALE_J) * ca.sum1(s)
        nlp = {"x": w, "p": ca.vertcat(ca.vec(energy), gear0), "f": f, "g": ca.vertcat(*cons)}
        opts = {
            "discrete": [True] * (g * n) + [False] * (2 * n + 1),
            "print_time": False,
            "bonmin": {"algorithm": "B-BB", "print_level": 0, "sb": "yes", **QUIET,
                       "integer_tolerance": 1e-9, "allowable_gap": 0.0,
                       "allowable_fraction_gap": 0.0},
        }
        self.solver = ca.nlpsol("ecogear_window", "bonmin", nlp, opts)
        self.nw = g * n + 2 * n + 1

    def solve(
        self, energy: np.ndarray, allowed: np.ndarray, current_gear: int,
        held_steps: int | None = None,
    ) -> tuple[np.ndarray, float]:
        """Gear sequence and objective (J); energy and allowed are (N, G)."""
        n, g = self.n, self.g
        onehot = np.zeros(g)
        onehot[current_gear] = 1.0
        p = np.concatenate([(energy / SCALE_J).ravel(), onehot])  # vec(E) is column-major
        ubx = np.concatenate([allowed.astype(float).ravel(), np.full(n + 1, np.inf),
                              np.ones(n)])
        lbx = np.concatenate([np.zeros(g * n), np.full(n + 1, -np.inf), np.zeros(n)])
        d = self.costs.dwell_steps
        if d >= 2 and held_steps is not None:
            for k in range(max(d - held_steps, 0)):
                if allowed[k, current_gear]:
                    ubx[g * n + n + 1 + k] = 0.0
        x0 = np.concatenate([np.tile(onehot, n), np.zeros(n + 1), np.zeros(n)])
        x0 = np.minimum(x0, ubx)
        with quiet_stdout():
            r = self.solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
        status = self.solver.stats()["return_status"]
        if status != "SUCCESS":
            raise EcogearError(f"bonmin: window solve failed ({status})")
        bsol = np.array(r["x"][: g * n]).reshape(n, g)
        return np.argmax(bsol, axis=1), float(r["f"]) * SCALE_J
