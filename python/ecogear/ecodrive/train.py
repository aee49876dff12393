"""Training of the eco-drive network directly on the MPC cost (no DP or Bonmin labels; the DP
only measures), as the paper trains the gear-only one: each window's relaxed cost
(ecogear.ecodrive.loss) plus the binary penalty B(1-B), with the soft-argmax K and the
binary penalty annealed as the trucks' gear-only training is, plus a cross-entropy of the
gears towards the window's best gears at the plan's own speeds (ecodrive.gear_target_weight;
a Viterbi pass over the same cost, ecogear.ecodrive.loss.best_gears): once the softmax
saturates on one gear the relaxed cost no longer moves it, and over 12 gears it saturates
on the gear that is safe on the steepest synthetic climbs.

Data: windows of synthetic hilly roads and the configured training routes, at random points
with random set speeds, time weights, speeds and gears; then, in rounds, the states the
network's own closed loop drives into on those roads (so it learns where it goes, not only
where random states lie). The snapshot kept is the one whose closed loop is best on the
validation roads: its mean gap at the configured time weight to the exact MPC's cost."""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from ..config import Config
from ..nn.loss import binary_penalty
from ..nn.model import GearNet
from ..nn.spec import NetSpec
from . import rollout as rollouts
from .controllers import DPController
from .features import segments
from .loss import StepModel, Weights, gear_target_loglik, plan_cost
from .mission import Mission, mission_from_route
from .net import EcoNetController
from .setup import EcoSetup
from .sim import simulate
from .synthetic import training_routes
from .windows import WindowSet, concat, make_windows


def spec_for(cfg: Config, num_gears: int) -> NetSpec:
    t = cfg.training
    k = round(cfg.ecodrive.horizon_m / cfg.ecodrive.step_m)
    return NetSpec(k, num_gears, tuple(t.hidden), t.softargmax_k, False, 1,
                   segments(k, num_gears))


@dataclass
class TrainResult:
    net: GearNet
    metrics: dict[str, Any]


@dataclass(frozen=True)
class _Batch:
    """Windows as tensors: a whole WindowSet (of_windows) or a batch's rows of one (take)."""

    x: torch.Tensor
    grade: torch.Tensor
    hi: torch.Tensor
    lo: torch.Tensor
    mask: torch.Tensor  # the steps with authority
    last: torch.Tensor  # v index of the last step
    v0: torch.Tensor
    time_w: torch.Tensor
    gear0: torch.Tensor  # one-hot

    @classmethod
    def of_windows(cls, ws: WindowSet, num_gears: int) -> _Batch:
        k = ws.hi.shape[1]
        mask = (np.arange(k)[None] < ws.steps[:, None]).astype(np.float32)
        return cls(torch.from_numpy(ws.x), torch.from_numpy(ws.grade.astype(np.float32)),
                   torch.from_numpy(ws.hi.astype(np.float32)),
                   torch.from_numpy(ws.lo.astype(np.float32)), torch.from_numpy(mask),
                   torch.from_numpy(ws.steps.astype(np.int64)),
                   torch.from_numpy(ws.v0.astype(np.float32)),
                   torch.from_numpy(ws.time_w.astype(np.float32)),
                   torch.eye(num_gears)[torch.from_numpy(ws.gear.astype(np.int64))])

    def take(self, idx: torch.Tensor) -> _Batch:
        """The rows idx. Gathered before the compiled loss, so that its shapes are the
        batch's, not the window set's: the set grows every round, and a graph compiled for
        one size (dynamic=False) would be compiled again for each (~30 s cold, each)."""
        return _Batch(*(getattr(self, f.name)[idx] for f in dataclasses.fields(self)))

    def __len__(self) -> int:
        return len(self.x)


def _loss(net: GearNet, model: StepModel, w: Weights, bt: _Batch, k: torch.Tensor,
          w_binary: torch.Tensor, shift: torch.Tensor, w_gear: float = 0.0,
          hold_previous: bool = False) -> torch.Tensor:
    """The mean relaxed cost of a batch's windows (k, w_binary and the shift cost's factor:
    0-d tensors, so that annealing them does not recompile the compiled loss), plus w_gear
    times the cross-entropy of the gears towards the window's best gears at the plan's own
    speeds (ecogear.ecodrive.loss.best_gears); hold_previous: how the plans' later end
    speeds are read (ecogear.ecodrive.loss.plan_speeds)."""
    out = net.outputs(bt.x)
    cost, b, v = plan_cost(model, w, out, bt.v0, bt.grade, bt.hi, bt.lo, bt.mask, bt.last,
                        bt.time_w, bt.gear0, k, shift, hold_previous)
    # the kinetic energy the window starts with is a constant: taken out for readable losses
    ke0 = w.terminal_ke * 0.5 * model.delta_m * bt.v0 ** 2 / w.scale_j
    loss = cost + ke0 + w_binary * binary_penalty(b)
    if w_gear > 0.0:
        loss = loss - gear_target_loglik(model, w, out, v, bt.grade, bt.mask, bt.gear0, k,
                                         w_gear, shift)
    return loss.mean()


def _epoch(opt: torch.optim.Optimizer, n: int, batch: int, gen: torch.Generator,
           loss_of: Callable[[torch.Tensor], torch.Tensor],
           after_step: Callable[[], None] | None = None) -> tuple[float, int]:
    """One pass over n samples in a random order, whole batches only (the remainder comes
    round in another epoch's order): (summed loss, samples); after_step runs after each
    optimiser step."""
    perm = torch.randperm(n, generator=gen)
    total, count = 0.0, 0
    for i in range(0, n - batch + 1, batch):
        idx = perm[i: i + batch]
        loss = loss_of(idx)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if after_step is not None:
            after_step()
        total += float(loss.detach()) * len(idx)
        count += len(idx)
    return total, count


def _kept(best: dict[str, Any], score: float, epoch: int, phase: str,
          net: GearNet) -> dict[str, Any]:
    """The better of the kept snapshot and the network now, by closed-loop score."""
    if score < best["score"]:
        return {"score": score, "epoch": epoch, "phase": phase,
                "net": copy.deepcopy(net.state_dict())}
    return best


def _ramp(epoch: int, length: float, start: float) -> float:
    return 1.0 if length <= 0 else start + (1.0 - start) * min(1.0, epoch / length)


class _Scorer:
    """Closed-loop gap of a network on the validation roads at the configured time weight,
    in percent of the DP's J = objective + λ time: (J_nn - J_dp) / J_dp. Not of the DP's
    energy, which a road that descends more than it climbs brings near zero or below (a
    synthetic road of -3.3 kWh made one road's 1.7-12 % of J read as 13-95 % and outweigh
    the other roads of the mean)."""

    def __init__(self, s: EcoSetup, missions: list[Mission]) -> None:
        self.s, self.missions = s, missions
        self.time_w = s.time_weight
        self.dp = []
        for m in missions:
            r = simulate(m, DPController(s.cfg, s.model, self.time_w), s.cfg, s.model,
                         s.driver())
            self.dp.append(r.objective_j + self.time_w * r.time_s)

    def gaps(self, net: GearNet) -> list[float]:
        out = []
        for m, j_dp in zip(self.missions, self.dp, strict=True):
            r = simulate(m, EcoNetController(net, self.time_w), self.s.cfg, self.s.model,
                         self.s.driver())
            out.append(100.0 * (r.objective_j + self.time_w * r.time_s - j_dp) / j_dp)
        return out


def _time_weight_range(s: EcoSetup) -> tuple[float, float]:
    """The training's time weights (W): ecodrive.time_weight_span times the derived weight."""
    lo_f, hi_f = s.cfg.ecodrive.time_weight_span
    return lo_f * s.time_weight, hi_f * s.time_weight


def _closed_loop_states(s: EcoSetup, net: GearNet, missions: list[Mission],
                        rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Each mission driven by the network at a random time weight: its speeds and gears at
    every point (where it had authority)."""
    lo_w, hi_w = _time_weight_range(s)
    out = []
    for m in missions:
        w = float(math.exp(rng.uniform(math.log(lo_w), math.log(hi_w))))
        r = simulate(m, EcoNetController(net, w), s.cfg, s.model, s.driver())
        gears = np.concatenate([[r.gears[0]], r.gears[:-1]])  # the gear engaged at point i
        out.append((r.speeds[:-1], gears, w))
    return out


def _sequence_training(s: EcoSetup, net: GearNet, model: StepModel, w: Weights,
                       train_m: list[Mission], scorer: _Scorer, rng: np.random.Generator,
                       gen: torch.Generator, best: dict[str, Any], log: list[dict[str, Any]],
                       scores: list[dict[str, Any]], show_progress: bool, t0: float
                       ) -> dict[str, Any]:
    """ecodrive.rollout_epochs of closed-loop rollouts (ecogear.ecodrive.rollout) from the
    selected snapshot, in ecodrive.rounds rounds, each from the states the network's closed
    loop drives into at that point; every round's end, and every rollout_score_every epochs
    within a round, is scored as the window rounds are (into `scores`), and the best
    snapshot of either phase is kept: the rollouts' closed-loop gap moves by a few tenths
    from one epoch to the next. With ecodrive.rollout_ema_decay the snapshots scored are
    the weights' exponential moving average (from the start, updated every step)."""
    tc, e = s.cfg.training, s.cfg.ecodrive
    length = e.rollout_steps
    rd = rollouts.roads(s, train_m)
    opt = torch.optim.Adam(net.parameters(), lr=e.rollout_learning_rate)
    # the snapshots scored and kept are an exponential moving average of the weights: the
    # iterates' closed-loop gap moves by a tenth of a point from one epoch to the next
    scored, after = net, None
    if e.rollout_ema_decay:
        ema = AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(e.rollout_ema_decay))
        ema.update_parameters(net)  # the average starts at the rollouts' start
        scored, after = ema.module, functools.partial(ema.update_parameters, net)
    per_round = -(-e.rollout_epochs // e.rounds)
    epoch = 0
    for rnd in range(e.rounds):
        states = _closed_loop_states(s, net, train_m, rng)
        point, v0, gear, time_w, handover = rollouts.starts(rd, train_m, length, states,
                                                            e.rollout_approach_repeat)
        if e.rollout_start_time_weights:  # else the weight each road's closed loop drove at
            time_w = rollouts.start_time_weights(rng, len(point), *_time_weight_range(s))
        batch = min(e.rollout_batch, len(point))  # short roads: one batch of them all
        total, count = 0.0, 0
        round_end = min((rnd + 1) * per_round, e.rollout_epochs)  # scored below
        for _ in range(per_round):
            if epoch >= e.rollout_epochs or not batch:  # no road is a rollout long
                break
            t, c = _epoch(opt, len(point), batch, gen,
                          lambda idx, p=point, v=v0, g=gear, tw=time_w, h=handover:
                          rollouts.rollout_loss(
                              net, model, w, rd, p[idx], v[idx], g[idx], tw[idx], length,
                              net.spec.softargmax_k, tc.w_binary,
                              w_gear=e.rollout_gear_target_weight, handover=h[idx],
                              compiled=e.compile_loss,
                              w_step_gear=e.rollout_step_gear_weight,
                              hold_previous=e.plan_hold_previous), after)
            total, count = total + t, count + c
            epoch += 1
            if e.rollout_score_every and epoch % e.rollout_score_every == 0 \
                    and epoch < round_end:
                score = float(np.mean(scorer.gaps(scored)))
                scores.append({"epoch": epoch, "gap_pct": score})
                best = _kept(best, score, epoch, "rollout", scored)
        gaps = scorer.gaps(scored)
        score = float(np.mean(gaps))
        scores.append({"epoch": epoch, "gap_pct": score})
        log.append({"epoch": epoch, "starts": len(point), "loss": total / max(count, 1),
                    "gaps_pct": gaps})
        if show_progress:
            print(f"rollout round {rnd + 1}/{e.rounds}: epoch {epoch}, {len(point)} starts, "
                  f"loss {total / max(count, 1):.4f}, closed-loop gap {score:+.3f} % "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
        best = _kept(best, score, epoch, "rollout", scored)
    return best


def train(s: EcoSetup, show_progress: bool = True) -> TrainResult:
    cfg = s.cfg
    tc, e = cfg.training, cfg.ecodrive
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    flush = torch.set_flush_denormal(True)
    t0 = time.perf_counter()
    try:
        g = s.vehicle.num_gears
        spec = spec_for(cfg, g)
        routes = training_routes(tc.seed, e.synthetic_routes + e.validation_routes,
                                 e.synthetic_length_m)
        top = s.vehicle.top_speed_mps
        synth = [mission_from_route(r, cfg, top) for r in routes]
        real = s.missions(e.training_routes)
        train_m = synth[: e.synthetic_routes] + real
        val_m = synth[e.synthetic_routes:] + real
        points = [np.repeat(np.arange(m.num_steps), e.windows_per_point) for m in train_m]
        data = make_windows(s, train_m, points, rng)
        net = GearNet(spec)
        gen = torch.Generator().manual_seed(tc.seed)
        x = torch.from_numpy(data.x)
        net.in_mean.copy_(x.mean(0))
        net.in_std.copy_(x.std(0).clamp_min(1e-3))
        model = StepModel.of(s.vehicle, e.step_m)
        scale = tc.cost_scale_j or 10_000.0
        w = Weights(e.band_penalty_j_per_mps, cfg.problem.shift_cost_j, e.terminal_ke_weight,
                    scale)
        scorer = _Scorer(s, val_m)
        opt = torch.optim.Adam(net.parameters(), lr=tc.learning_rate)
        # the relaxed cost is a few hundred elementwise tensor operations: compiled, they are
        # fused (4x faster here); it takes batches of one size, so it compiles once
        loss_fn = torch.compile(_loss, dynamic=False) if e.compile_loss else _loss
        epochs = e.epochs
        rounds = e.rounds
        per_round = -(-epochs // rounds)
        best: dict[str, Any] = {"score": math.inf, "epoch": 0, "phase": "window", "net": None}
        history, scores = [], []
        epoch = 0
        for rnd in range(rounds):
            if rnd > 0:  # the states the network drove into
                states = _closed_loop_states(s, net, train_m, rng)
                pts = [np.arange(m.num_steps) for m in train_m]
                data = concat([data, make_windows(s, train_m, pts, rng, states)])
            bt = _Batch.of_windows(data, g)
            for _ in range(per_round):
                if epoch >= epochs:
                    break
                k = spec.softargmax_k * _ramp(epoch, tc.k_ramp * epochs, 0.1)
                r = _ramp(epoch, tc.binary_ramp * epochs, 0.0)
                w_bin = r * tc.w_binary - (1.0 - r) * tc.binary_start
                shift = _ramp(epoch, tc.shift_ramp * epochs, 0.0)
                for group in opt.param_groups:  # cosine decay to a hundredth
                    group["lr"] = tc.learning_rate * (0.01 + 0.99 * 0.5 * (
                        1.0 + math.cos(math.pi * epoch / epochs)))
                kt, wbt, sht = torch.tensor(k), torch.tensor(w_bin), torch.tensor(shift)
                total, count = _epoch(
                    opt, len(bt), e.batch_size, gen,
                    lambda idx, bt=bt, kt=kt, wbt=wbt, sht=sht: loss_fn(
                        net, model, w, bt.take(idx), kt, wbt, sht, e.gear_target_weight,
                        e.plan_hold_previous))
                history.append(total / max(count, 1))
                epoch += 1
            gaps = scorer.gaps(net)
            score = float(np.mean(gaps))
            scores.append({"epoch": epoch, "windows": len(bt), "gaps_pct": gaps})
            if show_progress:
                print(f"round {rnd + 1}/{rounds}: epoch {epoch}, {len(bt)} windows, loss "
                      f"{history[-1]:.4f}, closed-loop gap {score:+.3f} % "
                      f"({time.perf_counter() - t0:.0f} s)", flush=True)
            best = _kept(best, score, epoch, "window", net)
        net.load_state_dict(best["net"])
        sequences: list[dict[str, Any]] = []
        rollout_scores: list[dict[str, Any]] = []
        if e.rollout_epochs:
            best = _sequence_training(s, net, model, w, train_m, scorer, rng, gen, best,
                                      sequences, rollout_scores, show_progress, t0)
            net.load_state_dict(best["net"])
        net.eval()
        return TrainResult(net, {
            "epochs": epochs, "rounds": rounds, "windows": len(bt),
            "final_loss": history[-1], "loss_history": history,
            "selected_epoch": best["epoch"], "selected_phase": best["phase"],
            "selected_score_pct": best["score"],
            "round_scores": scores, "sequence_rounds": sequences,
            "rollout_scores": rollout_scores, "cost_scale_j": scale,
            "validation_routes": [m.name for m in val_m],
            "time_weight_w": s.time_weight, "eco_map": dataclasses.asdict(s.eco_map),
            "motor_fit": s.vehicle.motor.poly.fit_report(),
            "seconds": time.perf_counter() - t0})
    finally:
        torch.set_num_threads(threads)
        if flush:
            torch.set_flush_denormal(False)

