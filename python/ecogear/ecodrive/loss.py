"""The eco-drive MPC cost of relaxed controls, differentiable (torch): the training loss of the
network, as the paper trains the gear-only one directly on its MPC cost (no labels).

For a window from speed v0 in gear g0 with end speeds v_1..v_K and soft-argmax pairs b_k:

    J = sum_{k < n} [ sum_g b_kg (E_g(v_k, v_k+1) + env_g) + λ Δt_k + p (lo_k - v_k+1)+
                      + comfort_k ]
        + shift cost * sum_{k < n} (1 - <b_k, b_k-1>) - κ ½ δm v_n²

with n the steps the controller has authority over (the DP's window, ecogear.ecodrive.dp),
E_g the step model's energy (ecogear.ecodrive.physics, the torque saturated at the envelope),
env_g a penalty on traction beyond the gear's envelope and on motor over-speed (where the
DP has no transition), comfort_k one on accelerations beyond the driver's limits. Costs are
divided by a scale so the binary penalty weighs as in the gear-only problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..config import Config
from ..cycles import KMH
from ..nn.loss import viterbi
from ..vehicle import Vehicle
from .features import HOLD_EPS, SLACK_KMH

# Penalties where the DP has no transition: per unit of traction torque beyond the envelope
# (relative), per unit of motor speed beyond the limit (relative), per m/s^2 beyond comfort.
# Stiff enough that no time saved pays for them (a network asking 1 % more torque than the
# motor has pays 100 kJ, and the speed it would gain is worth a few kJ).
ENVELOPE_J = 1.0e7
OVERSPEED_J = 1.0e7
COMFORT_J_PER_MPS2 = 1.0e7


@dataclass(frozen=True)
class StepModel:
    """ecogear.ecodrive.physics.DistanceModel.steps in torch (float32)."""

    step_m: float
    delta_m: float
    aero: float
    mg: float
    rolling: float
    wheel_r: float
    eta: float
    ratios: torch.Tensor  # (G,)
    w_max: float
    t_peak: float
    p_peak: float
    rho: torch.Tensor  # (3, 3)
    t_scale: float
    w_scale: float
    accel_max: float
    decel_max: float

    @classmethod
    def of(cls, vehicle: Vehicle, step_m: float) -> StepModel:
        cfg: Config = vehicle.cfg
        v, poly = cfg.vehicle, vehicle.motor.poly
        return cls(step_m, v.rotating_mass_factor * v.mass_kg, v.aero_coeff_kg_per_m,
                   v.mass_kg * v.gravity_mps2, v.rolling_resistance, v.wheel_radius_m,
                   v.transmission_efficiency, torch.tensor(vehicle.ratios, dtype=torch.float32),
                   vehicle.motor.max_speed, cfg.motor.peak_torque_nm, cfg.motor.peak_power_w,
                   torch.tensor(poly.rho, dtype=torch.float32), poly.torque_scale,
                   poly.speed_scale, cfg.driver.accel_mps2, cfg.driver.decel_mps2)

    def costs(self, v0: torch.Tensor, v1: torch.Tensor, grade: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(energy (..., G), infeasibility penalty (..., G), Δt (...), acceleration (...))."""
        a = (v1 * v1 - v0 * v0) / (2.0 * self.step_m)
        v_mid = 0.5 * (v0 + v1)
        dt = 2.0 * self.step_m / (v0 + v1)
        root = torch.sqrt(1.0 + grade * grade)
        road = self.mg * (grade + self.rolling) / root
        tw = ((self.delta_m * a + self.aero * v_mid * v_mid + road) * self.wheel_r)[..., None]
        per_w = self.ratios / self.wheel_r
        w = v_mid[..., None] * per_w
        w_peak = torch.maximum(v0, v1)[..., None] * per_w
        # traction divides by the transmission's efficiency, regeneration multiplies by it
        pos = torch.relu(tw)
        t_req = pos / (self.ratios * self.eta) + (tw - pos) * (self.eta / self.ratios)
        t_max = torch.clamp(self.p_peak / torch.clamp(w, min=1e-9), max=self.t_peak)
        t = torch.maximum(torch.minimum(t_req, t_max), -t_max) / self.t_scale
        ws = w / self.w_scale
        r = self.rho
        c0 = r[0, 0] + ws * (r[0, 1] + ws * r[0, 2])
        c1 = r[1, 0] + ws * (r[1, 1] + ws * r[1, 2])
        c2 = r[2, 0] + ws * (r[2, 1] + ws * r[2, 2])
        energy = (c0 + t * (c1 + t * c2)) * dt[..., None]
        pen = (ENVELOPE_J * torch.relu(t_req / t_max - 1.0)
               + OVERSPEED_J * torch.relu(w_peak / self.w_max - 1.0))
        return energy, pen, dt, a


@dataclass(frozen=True)
class Weights:
    band_j_per_mps: float
    shift_j: float
    terminal_ke: float  # κ
    scale_j: float  # costs are divided by it


def window_cost(model: StepModel, w: Weights, b: torch.Tensor, v: torch.Tensor,
                grade: torch.Tensor, lo: torch.Tensor, mask: torch.Tensor,
                time_w: torch.Tensor, gear0: torch.Tensor, v_end: torch.Tensor,
                shift: torch.Tensor | float = 1.0) -> torch.Tensor:
    """J / scale per window: b (B, K, G) relaxed gears, v (B, K+1) speeds from v0, grade and
    lo (B, K), mask (B, K) the steps with authority, time_w (B,), gear0 (B, G) one-hot,
    v_end (B,) the speed at the last step with authority; `shift` scales the shift cost
    (training's continuation)."""
    energy, pen, dt, a = model.costs(v[:, :-1], v[:, 1:], grade)
    step = (b * (energy + pen)).sum(-1) + time_w[:, None] * dt
    step = step + w.band_j_per_mps * torch.relu(lo - v[:, 1:])
    step = step + COMFORT_J_PER_MPS2 * (torch.relu(a - model.accel_max)
                                        + torch.relu(-model.decel_max - a))
    prev = torch.cat([gear0[:, None, :], b[:, :-1, :]], dim=1)
    shifts = 1.0 - (b * prev).sum(-1)
    total = ((step + w.shift_j * shift * shifts) * mask).sum(-1)
    total = total - w.terminal_ke * 0.5 * model.delta_m * v_end * v_end
    return total / w.scale_j


def band_speed(y: torch.Tensor, hi: torch.Tensor, lo: torch.Tensor, v0: torch.Tensor
               ) -> torch.Tensor:
    """The end speed of raw outputs y (ecogear.ecodrive.features.end_speeds in torch)."""
    slack = SLACK_KMH * KMH
    span = hi - lo + slack
    p0 = torch.clamp((v0 - (lo - slack)) / span, HOLD_EPS, 1.0 - HOLD_EPS)
    t = torch.tanh(0.5 * y)
    return lo - slack + span * (p0 * (1.0 + t) / (1.0 + t * (2.0 * p0 - 1.0)))


def plan_speeds(y: torch.Tensor, hi: torch.Tensor, lo: torch.Tensor, v0: torch.Tensor,
                hold_previous: bool = False) -> torch.Tensor:
    """The plan's speeds (B, K + 1) from v0 (B,) and the raw outputs y (B, K): each step's
    end speed held (at y = 0) against the speed now, or with hold_previous against the
    plan's previous end speed (ecodrive.plan_hold_previous). The first step reads the same
    either way, and it is all the closed loop and the C read."""
    if not hold_previous:
        return torch.cat([v0[:, None], band_speed(y, hi, lo, v0[:, None])], dim=1)
    v = [v0]
    for j in range(y.shape[-1]):
        v.append(band_speed(y[:, j], hi[:, j], lo[:, j], v[-1]))
    return torch.stack(v, dim=1)


def plan_cost(model: StepModel, w: Weights, out: torch.Tensor, v0: torch.Tensor,
              grade: torch.Tensor, hi: torch.Tensor, lo: torch.Tensor, mask: torch.Tensor,
              last: torch.Tensor, time_w: torch.Tensor, gear0: torch.Tensor,
              k: torch.Tensor | float, shift: torch.Tensor | float = 1.0,
              hold_previous: bool = False
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(window_cost, b, v) of the plan a network's outputs (B, K, G + 1) make from v0 (B,):
    the gears b = softmax(k z), the speeds v (B, K + 1) in the band (plan_speeds); last (B,)
    the steps with authority."""
    g = gear0.shape[-1]
    b = torch.softmax(k * out[..., :g], dim=-1)
    v = plan_speeds(out[..., g], hi, lo, v0, hold_previous)
    v_last = v.gather(1, last[:, None])[:, 0]
    return window_cost(model, w, b, v, grade, lo, mask, time_w, gear0, v_last, shift), b, v


@torch.no_grad()
def best_gears(model: StepModel, w: Weights, v: torch.Tensor, grade: torch.Tensor,
               mask: torch.Tensor, gear0: torch.Tensor, shift: torch.Tensor | float = 1.0
               ) -> torch.Tensor:
    """The gear sequence (B, K) that minimises the window's cost at the plan's own speeds v
    (B, K+1): a Viterbi pass over the gears on the same step energies, envelope penalties
    and shift cost as window_cost (the speed-dependent terms do not depend on the gear).
    It is the MPC's exact optimum over its integer controls with the continuous ones held,
    computed from the cost itself (no DP over speeds, no labels); steps without authority
    cost nothing and keep the gear."""
    energy, pen, _, _ = model.costs(v[:, :-1], v[:, 1:], grade)
    c = (energy + pen) * mask[..., None] / w.scale_j
    s = w.shift_j * shift / w.scale_j * mask  # (B, K)
    return viterbi(c, s, gear0)


def gear_target_loglik(model: StepModel, w: Weights, out: torch.Tensor, v: torch.Tensor,
                       grade: torch.Tensor, mask: torch.Tensor, gear0: torch.Tensor,
                       k: torch.Tensor | float, weight: float,
                       shift: torch.Tensor | float = 1.0) -> torch.Tensor:
    """Per window (B,): `weight` times the log-likelihood of best_gears at the plan's own
    speeds v (B, K + 1, plan_cost's) under the plan's gears softmax(k z), averaged over the
    steps with authority (a loss subtracts it: the gears' cross-entropy)."""
    g = gear0.shape[-1]
    best = best_gears(model, w, v.detach(), grade, mask, gear0, shift)
    logp = torch.log_softmax(k * out[..., :g], dim=-1).gather(-1, best[..., None])[..., 0]
    return weight * (logp * mask).sum(-1) / mask.sum(-1).clamp_min(1.0)
