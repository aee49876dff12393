"""Closed-loop sequence training of the eco-drive network (the eco-drive form of
ecogear.nn.rollout): the network drives L consecutive steps of a training road from a state
its own closed loop reached, each decision fed the horizon at its point, the speed its
previous decision reached and the gear it chose, and is charged what the truck pays for each
step (the chosen speed clipped to the band and the comfort limits as the shield clips it,
its energy in the chosen gear, λ Δt, the shift cost and the envelope's penalty), plus the
relaxed plan of the window after the last step as the terminal cost. A rollout that reaches
a town or a stop (where the driver model takes over) ends there, its terminal cost the
kinetic energy it hands over at κ as the window loss values it: without such rollouts the
last kilometre before each was trained by the window loss alone, and truck4's network
coasted down too early before them.

The window loss trusts the whole plan it scores, but in closed loop only the first step of
each plan is driven and the plan is made again from the next point: a network whose plans
are each nearly optimal can still wander by a few km/h around the speed the DP holds (on
truck4's flat `regional`, ±3 km/h over 500 m). Rollouts charge that wandering directly.

The steps' gears are the shield's (the argmax, or the best-scoring gear that can drive the
step), as the controller drives them, and carry no gradient from their energies: the
rollouts train the speed, and the gears learn through the terminal plan and, with
w_step_gear (truck12's preset), by the cross-entropy of each driven step's gear towards the
best gears of the speeds driven (on `regional`'s flat last 9 km truck12 held 9th gear where
the DP drives 10th, 1.1 kJ a 50 m step). Charging
the steps in the relaxed gears (with the argmax's one-hot fed forward, straight-through)
made truck12's closed loop worse (mean validation gap 4.25 -> 7.6 %, where frozen gears
bring it to 2.1 %; truck4 alike either way): over 12 gears the relaxed gear's energy is not
the driven gear's, and its gradient moves the argmax where the cost does not say."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..cycles import KMH
from ..nn.loss import binary_penalty
from ..nn.model import GearNet
from .features import SLACK_KMH, TIME_UNIT_W
from .loss import (
    StepModel,
    Weights,
    band_speed,
    best_gears,
    gear_target_loglik,
    plan_cost,
    window_cost,
)
from .mission import Mission, band
from .setup import EcoSetup
from .windows import authority, log_uniform


@dataclass(frozen=True)
class Roads:
    """Every point's horizon of the training roads, end to end: (P, K) tensors."""

    grade: torch.Tensor
    hi: torch.Tensor
    lo: torch.Tensor
    steps: torch.Tensor  # (P,) steps with authority of the point's window
    v_set: torch.Tensor  # (P,)
    offsets: list[int]  # each mission's first point
    engaged: np.ndarray  # (P,) bool: the controller has authority at the point


def roads(s: EcoSetup, missions: list[Mission]) -> Roads:
    e = s.cfg.ecodrive
    k = s.horizon
    parts = []
    offsets, n = [], 0
    for m in missions:
        grade, limit = m.horizons(k)
        hi, lo = band(limit, m.set_speed, e, s.cfg.driver.decel_mps2)
        parts.append((grade, hi, lo, np.full(m.num_steps, m.set_speed, np.float32)))
        offsets.append(n)
        n += m.num_steps
    grade, hi, lo, v_set = (np.concatenate([p[i] for p in parts]) for i in range(4))
    engaged = hi[:, 0] >= np.float32(e.min_speed_kmh * KMH)  # mission.has_authority
    steps = authority(hi, e.min_speed_kmh * KMH)
    return Roads(*(torch.from_numpy(np.ascontiguousarray(a, np.float32))
                   for a in (grade, hi, lo)), torch.from_numpy(steps.astype(np.int64)),
                 torch.from_numpy(v_set), offsets, engaged)


def _runs(engaged: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point of one mission: how many consecutive points from it have authority, and
    whether that run ends at a point without (a handover) rather than at the mission's end."""
    n = len(engaged)
    run = np.zeros(n + 1, np.int64)
    for i in range(n - 1, -1, -1):
        run[i] = run[i + 1] + 1 if engaged[i] else 0
    nxt = np.minimum(np.arange(n) + run[:n], n)  # the first point without, or n
    return run[:n], nxt < n


def starts(r: Roads, missions: list[Mission], length: int,
           states: list[tuple[np.ndarray, np.ndarray, float]], approach_repeat: int = 0
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rollout starts where the controller has authority and the closed loop was in its band:
    (point, speed, gear, time weight, handover) tensors, handover the steps driven before the
    driver model takes over (length + 1: it does not within the rollout, which then needs
    authority over all length + 1 points of its mission). A start whose window reaches a
    handover (an approach to a town or a stop) is there 1 + approach_repeat times."""
    p_all, v_all, g_all, w_all, h_all = [], [], [], [], []
    for off, m, (speeds, gears, w) in zip(r.offsets, missions, states, strict=True):
        eng = r.engaged[off: off + m.num_steps]
        run, handed = _runs(eng)
        lo0 = r.lo[off: off + m.num_steps, 0].numpy()
        ok = ((run >= length + 1) | (handed & (run >= 1))) \
            & (speeds >= lo0 - SLACK_KMH * KMH)
        idx = np.flatnonzero(ok)
        near = r.steps[off + idx].numpy() < r.hi.shape[1]
        idx = np.concatenate([idx] + [idx[near]] * approach_repeat)
        p_all.append(off + idx)
        v_all.append(speeds[idx])
        g_all.append(gears[idx])
        w_all.append(np.full(len(idx), w))
        h_all.append(np.minimum(run[idx], length + 1))
    cat = np.concatenate
    return (torch.from_numpy(cat(p_all).astype(np.int64)),
            torch.from_numpy(cat(v_all).astype(np.float32)),
            torch.from_numpy(cat(g_all).astype(np.int64)),
            torch.from_numpy(cat(w_all).astype(np.float32)),
            torch.from_numpy(cat(h_all).astype(np.int64)))


def start_time_weights(rng: np.random.Generator, n: int, lo_w: float, hi_w: float
                       ) -> torch.Tensor:
    """n time weights (W), one per rollout start, log-uniform in [lo_w, hi_w] as the
    closed loops' are drawn (train's ecodrive.rollout_start_time_weights)."""
    return torch.from_numpy(log_uniform(rng, lo_w, hi_w, n).astype(np.float32))


def rollout_loss(net: GearNet, model: StepModel, w: Weights, r: Roads, point: torch.Tensor,
                 v: torch.Tensor, gear: torch.Tensor, time_w: torch.Tensor, length: int,
                 k: float, w_binary: float, trace: list[torch.Tensor] | None = None,
                 w_gear: float = 0.0, handover: torch.Tensor | None = None,
                 compiled: bool = False, w_step_gear: float = 0.0,
                 hold_previous: bool = False) -> torch.Tensor:
    """Mean over the batch of `length` closed-loop steps plus the terminal window's relaxed
    cost (and w_gear times its gears' cross-entropy, as the window loss has), scaled as the
    window loss; a rollout whose `handover` (starts()) is within `length` steps drives that
    many and books -κ times the kinetic energy it hands over instead of the terminal window
    (after it its speed and gear stay); `trace` collects each step's (speed reached, gear);
    `compiled`: each step and the terminal plan through torch.compile (training's
    ecodrive.compile_loss; the same loss to float rounding, 2.3x faster a batch);
    w_step_gear: that times the cross-entropy of each driven step's first gear towards the
    best gears of the speeds driven (then of the terminal plan's); hold_previous: how the
    terminal plan's later end speeds are read (ecogear.ecodrive.loss.plan_speeds)."""
    g_count = net.spec.num_gears
    g = torch.nn.functional.one_hot(gear, g_count).to(torch.float32)
    g_start = g
    logits, speeds, grades, alives = [], [v.detach()], [], []
    tw = (time_w / TIME_UNIT_W)[:, None]
    if handover is None:
        handover = torch.full_like(point, length + 1)
    # the start's kinetic energy (the window loss adds it too: a constant)
    total = w.terminal_ke * 0.5 * model.delta_m * v * v / w.scale_j
    drive = _drive_compiled if compiled else _drive
    if compiled and torch.is_grad_enabled():
        # every step's speed then carries a gradient, the first's into this leaf (unused):
        # one compiled graph of the step instead of two (~10 s each, cold)
        v = v.detach().requires_grad_()

    def at(t: int, v: torch.Tensor, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Step t's points and network inputs from speed v in gear g; a handed-over
        rollout reads its last point with authority again (finite, unused)."""
        p = point + torch.clamp(handover - 1, max=t)
        return p, torch.cat([r.grade[p], r.hi[p], v[:, None], r.v_set[p, None], tw, g], dim=1)

    for t in range(length):
        alive = t < handover
        p, x = at(t, v, g)
        first = net.first_outputs(x)
        step, v1, hard, gear_t = drive(model, w, first, v, g, r.grade[p, 0],
                                       r.hi[p, 0], r.lo[p, 0], time_w)
        if trace is not None:
            trace.append(torch.stack([v1.detach(), gear_t.to(v1.dtype)], dim=1)
                         * alive[:, None])
        total = total + alive * step
        g, v = torch.where(alive[:, None], hard, g), torch.where(alive, v1, v)
        if w_step_gear > 0.0:
            logits.append(first[:, :g_count])
            speeds.append(v.detach())
            grades.append(r.grade[p, 0])
            alives.append(alive)
    # the window after the last step, as the MPC would plan it
    alive = length < handover
    p, x = at(length, v, g)
    out = net.outputs(x)
    n = r.steps[p]  # the terminal window's steps with authority
    mask = (torch.arange(r.hi.shape[1])[None] < n[:, None]).to(torch.float32)
    tail, plan = (_terminal_compiled if compiled else _terminal)(
        model, w, out, v, g, r.grade[p], r.hi[p], r.lo[p], mask, n, time_w, k, w_binary,
        w_gear, hold_previous)
    handed = -w.terminal_ke * 0.5 * model.delta_m * v * v / w.scale_j
    loss = total + torch.where(alive, tail, handed)
    if w_step_gear > 0.0 and length:
        steps = torch.stack(alives, dim=1).to(torch.float32)
        in_plan = mask * alive[:, None]
        # the exact best gears with the speeds held (ecogear.ecodrive.loss.best_gears) of
        # the speeds driven, then of the terminal plan's, so that the last steps driven
        # have a future to shift for: the steps' gears carry no gradient from their
        # energies (the rollouts train the speed), so this is how a driven step's gear
        # learns what suits what is driven
        best = best_gears(
            model, w, torch.cat([torch.stack(speeds, dim=1), plan[:, 1:].detach()], dim=1),
            torch.cat([torch.stack(grades, dim=1), r.grade[p]], dim=1),
            torch.cat([steps, in_plan], dim=1), g_start)[:, :length]
        logp = torch.log_softmax(k * torch.stack(logits, dim=1), dim=-1)
        logp = logp.gather(-1, best[..., None])[..., 0]
        loss = loss - w_step_gear * (logp * steps).sum(-1) / steps.sum(-1).clamp_min(1.0)
    return loss.mean()


def _terminal(model: StepModel, w: Weights, out: torch.Tensor, v: torch.Tensor,
              g: torch.Tensor, grade: torch.Tensor, hi: torch.Tensor, lo: torch.Tensor,
              mask: torch.Tensor, n: torch.Tensor, time_w: torch.Tensor, k: float,
              w_binary: float, w_gear: float, hold_previous: bool = False
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """The terminal cost (B,): the relaxed plan of the window after the last step (n its
    steps with authority, mask them as (B, K) floats) and its binary penalty, less w_gear
    times its gears' target log-likelihood; and the plan's speeds (B, K + 1)."""
    tail, b, speeds = plan_cost(model, w, out, v, grade, hi, lo, mask, n, time_w, g, k,
                                hold_previous=hold_previous)
    tail = tail + w_binary * binary_penalty(b)
    if w_gear > 0.0:
        tail = tail - gear_target_loglik(model, w, out, speeds, grade, mask, g, k, w_gear)
    return tail, speeds


def _drive(model: StepModel, w: Weights, first: torch.Tensor, v: torch.Tensor,
           g: torch.Tensor, grade: torch.Tensor, hi: torch.Tensor, lo: torch.Tensor,
           time_w: torch.Tensor
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One closed-loop step from speed v (B,) in gear g (B, G one-hot) on the first step's
    outputs (B, G + 1): (its cost / scale, the speed reached, the driven gear one-hot and
    index)."""
    g_count = g.shape[-1]
    v1 = band_speed(first[:, g_count], hi, lo, v)
    # the shield (ecogear.ecodrive.sim.shield): the band, the comfort limits, then the
    # band's top again (a limit beats comfort braking); clamped above 0 before the root,
    # whose gradient at 0 is infinite (and 0 * inf is NaN)
    two_ds = 2.0 * model.step_m
    v1 = torch.minimum(torch.maximum(v1, lo), hi)
    c_lo = torch.sqrt(torch.clamp(v * v - two_ds * model.decel_max, min=1e-6))
    c_hi = torch.sqrt(v * v + two_ds * model.accel_max)
    v1 = torch.minimum(torch.minimum(torch.maximum(v1, c_lo), c_hi), hi)
    # the shield's gear: the asked one if it can drive the step, else the best-scoring
    # one that can (if none can, the asked one, and the envelope's penalty moves the
    # speed)
    logits = first[:, :g_count].detach()
    _, pen, _, _ = model.costs(v.detach(), v1.detach(), grade)
    can = pen <= 0.0
    can = can | ~can.any(-1, keepdim=True)
    gear = torch.where(can, logits, -torch.inf).argmax(-1)
    hard = torch.nn.functional.one_hot(gear, g_count).to(torch.float32)
    # the step as a one-step window ending nowhere (no terminal value): energy in the
    # driven gear, λ Δt, the band's and comfort's penalties, the shift from g
    step = window_cost(model, w, hard[:, None], torch.stack([v, v1], dim=1), grade[:, None],
                       lo[:, None], torch.ones_like(v)[:, None], time_w, g,
                       torch.zeros_like(v))
    return step, v1, hard, gear


# fused by torch.compile (one graph per batch shape: the batches have one size)
_drive_compiled = torch.compile(_drive, dynamic=False)
_terminal_compiled = torch.compile(_terminal, dynamic=False)
