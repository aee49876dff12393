"""Unsupervised training of the NN optimiser on the MIMPC cost (no DP or Bonmin labels;
DP is only used to measure)."""

from __future__ import annotations

import copy
import dataclasses
import io
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ..atomic import atomic_path
from ..config import Config
from ..cycles import load_cycle
from ..errors import EcogearError
from ..preview import TRAINING_REALISATION, preview_from
from ..problem import CycleProblem, costs_from
from ..sim import simulate
from ..vehicle import Vehicle
from .closed_loop import ClosedLoopScore
from .controller import NNController
from .data import WindowSet, refuse_undrivable, training_problems, training_windows
from .features import window_features
from .loss import binary_penalty, relaxed_objective, training_costs, viterbi
from .model import GearNet
from .rollout import RolloutData, rollout_data, rollout_loss
from .spec import NetSpec


def round_125(x: float) -> float:
    """The nearest of 1, 2 and 5 times a power of ten (in ratio): nearby vehicles share a
    scale, and the same data gives the same number bit for bit."""
    k = math.floor(math.log10(x))
    return min((m * 10.0**e for e in (k, k + 1) for m in (1, 2, 5)),
               key=lambda c: abs(math.log(c / x)))


def cost_scales(cfg: Config, ws: WindowSet) -> dict[str, Any]:
    """The loss's per-step cost scale and cap (J), unless the config sets them:
    - scale: the mean of the shift cost and the median energy spread between the allowed
      gears of a step (a decision's typical stake), rounded to 1-2-5; the compact car's is
      1 kJ, the trucks' 10 kJ;
    - cap (what a disallowed gear costs, and the most an allowed one can): 5 scales, and at
      least two shifts, so that a disallowed gear never costs less than leaving it.
    Costs are divided by the scale, so the binary penalty B(1-B) weighs the same against a
    decision's stake on every vehicle."""
    tc, shift = cfg.training, cfg.problem.shift_cost_j
    g = ws.energy.shape[-1]
    e, a = ws.energy[::g, 0], ws.allowed[::g, 0]  # every window's first step once
    multi = a.sum(-1) > 1
    spread = float(np.median((np.where(a, e, -np.inf).max(-1) - np.where(a, e, np.inf).min(-1))
                             [multi])) if multi.any() else 0.0
    stake = 0.5 * (shift + spread)
    scale = tc.cost_scale_j or (round_125(stake) if stake > 0 else 1000.0)
    cap = tc.cost_cap_j or max(5.0 * scale, 2.0 * shift)
    return {"cost_scale_j": scale, "cost_cap_j": cap, "median_energy_spread_j": spread,
            "derived": {"scale": tc.cost_scale_j == 0, "cap": tc.cost_cap_j == 0}}


@dataclass
class TrainResult:
    net: GearNet
    metrics: dict[str, Any]


def spec_from(cfg: Config, num_gears: int) -> NetSpec:
    t = cfg.training
    return NetSpec(cfg.problem.horizon, num_gears, tuple(t.hidden), t.softargmax_k, t.use_grade)


def _tensors(ws: WindowSet, spec: NetSpec, scales: dict) -> tuple[torch.Tensor, ...]:
    x = window_features(ws.speed, ws.accel, ws.gear, spec, ws.grade)
    scale = scales["cost_scale_j"]
    costs = training_costs(ws.energy, ws.allowed, scale, scales["cost_cap_j"] / scale)
    g0 = np.eye(spec.num_gears, dtype=np.float32)[ws.gear]
    return torch.from_numpy(x), torch.from_numpy(costs), torch.from_numpy(g0)


def closed_loop_gap(net: GearNet, problem: CycleProblem, costs, dp_objective: float,
                    margin: float = 0.0) -> float:
    """Closed-loop objective of the net relative to the DP MPC, in percent."""
    r = simulate(problem, NNController(net, margin), costs)
    return 100.0 * (r.objective_j - dp_objective) / abs(dp_objective)


class TrainingInterrupted(Exception):
    """Ctrl-C or SIGTERM during training; `epoch` epochs of restart `restart` (0-based) are
    safe in that restart's checkpoint, `path`."""

    def __init__(self, epoch: int, restart: int = 0, path: Path | None = None) -> None:
        super().__init__(epoch)
        self.epoch, self.restart, self.path = epoch, restart, path


def _save_checkpoint(path: Path, state: dict) -> None:
    buf = io.BytesIO()  # serialise first: torch.save reports a failed write as RuntimeError
    torch.save(state, buf)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


def _load_checkpoint(path: Path, cfg: Config) -> dict:
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
        ok = isinstance(state, dict) and {"epoch", "net", "opt", "gen"} <= state.keys()
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same user error
        raise EcogearError(f"{path}: not a readable checkpoint ({type(e).__name__}); delete "
                           "it to start over") from None
    if not ok:
        raise EcogearError(f"{path}: not an ecogear checkpoint; delete it to start over")
    if state.get("config_sha256") != cfg.digest():
        raise EcogearError(f"{path}: written with a different configuration "
                           f"(config sha256 {str(state.get('config_sha256'))[:12]}, now "
                           f"{cfg.digest()[:12]}); delete it or drop --resume")
    return state


def _select_now(epoch: int, all_epochs: int, every: int) -> bool:
    """Whether to score the snapshot after `epoch` (0-based) for selection."""
    done = epoch + 1
    return every > 0 and done >= all_epochs // 3 and (done % every == 0 or done == all_epochs)


def _ramp(epoch: int, length: float, start: float) -> float:
    """A continuation's factor at `epoch`: from `start` to 1 over `length` epochs (1 at once
    for length 0)."""
    return 1.0 if length <= 0 else start + (1.0 - start) * min(1.0, epoch / length)


def _window_epoch(net: GearNet, opt: torch.optim.Optimizer, x: torch.Tensor, c: torch.Tensor,
                  g0: torch.Tensor, gen: torch.Generator, tc, shift: float, k: float,
                  w_binary: float, best: torch.Tensor | None = None) -> float:
    """One pass over the windows (the paper's loss, plus the gears' cross-entropy towards
    `best` with training.gear_target_weight); the mean loss."""
    n = len(x)
    perm = torch.randperm(n, generator=gen)
    xp, cp, gp = x[perm], c[perm], g0[perm]
    bp = best[perm] if best is not None else None
    total = torch.zeros(())
    for i in range(0, n, tc.batch_size):
        sl = slice(i, i + tc.batch_size)
        z = k * net.logits(xp[sl])
        b = torch.softmax(z, dim=-1)
        loss = (tc.w_cost * relaxed_objective(b, cp[sl], gp[sl], shift)
                + w_binary * binary_penalty(b))
        if bp is not None:
            logp = torch.log_softmax(z, dim=-1).gather(-1, bp[sl][..., None])[..., 0]
            loss = loss - tc.gear_target_weight * logp.mean(-1)
        loss = loss.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        total += loss.detach() * b.shape[0]
    return float(total) / n


def _rollout_epoch(net: GearNet, opt: torch.optim.Optimizer, roll: RolloutData,
                   gen: torch.Generator, tc, shift: float, num_gears: int) -> float:
    """One pass over every rollout start, each from a random current gear."""
    starts = roll.starts[torch.randperm(len(roll.starts), generator=gen)]
    gears = torch.randint(num_gears, (len(starts),), generator=gen)
    eye = torch.eye(num_gears)
    total = 0.0
    for i in range(0, len(starts), tc.rollout_batch):
        sl = slice(i, i + tc.rollout_batch)
        loss = tc.w_cost * rollout_loss(net, roll, starts[sl], eye[gears[sl]],
                                        tc.rollout_steps, shift, tc.w_binary)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        total += loss.item() * len(starts[sl])
    return total / len(starts)


@dataclass
class _Setup:
    """Everything a run needs before its first epoch (the same for a fresh and a resumed
    run)."""

    vehicle: Vehicle
    costs: Any
    spec: NetSpec
    preview: Any
    reps: int
    problems: list
    x: torch.Tensor
    c: torch.Tensor
    g0: torch.Tensor
    # each window's exact MPC gears under the training costs (with gear_target_weight)
    targets: torch.Tensor | None
    net: GearNet
    opt: torch.optim.Optimizer
    shift: float
    scales: dict
    dropped: list  # per cycle, the windows beyond the vehicle left out (nn.data.Dropped)
    val: CycleProblem
    dp_obj: float
    gen: torch.Generator
    window_epochs: int
    all_epochs: int
    scorer: ClosedLoopScore


def _setup(cfg: Config) -> _Setup:
    """Problems and windows for the training preview, the network with its input
    normalisation, the optimiser, the validation yardstick and the epoch counts."""
    from ..controllers import DPController

    tc = cfg.training
    vehicle = Vehicle(cfg)
    costs = costs_from(cfg)
    spec = spec_from(cfg, vehicle.num_gears)
    preview = preview_from(cfg, vehicle.top_speed_mps, realisation=TRAINING_REALISATION)
    reps = tc.preview_realisations if preview.model == "planner" else 1
    cycles = [cfg.cycle_path(c) for c in tc.cycles]
    problems = [p for r in range(reps) for p in training_problems(
        vehicle, cycles, cfg.problem.horizon, cfg.problem.dt_s, tc.augment, tc.use_grade,
        tc.seed, dataclasses.replace(preview, realisation=preview.realisation + r))]
    refuse_undrivable(problems[: len(cycles)])  # the named cycles, before their copies
    ws, dropped = training_windows(problems, vehicle.num_gears)
    scales = cost_scales(cfg, ws)
    x, c, g0 = _tensors(ws, spec, scales)
    shift = costs.shift_cost_j / scales["cost_scale_j"]
    targets = (viterbi(c, torch.full(c.shape[:2], shift), g0)
               if tc.gear_target_weight > 0.0 else None)
    net = GearNet(spec)
    net.in_mean.copy_(x.mean(0))
    net.in_std.copy_(x.std(0).clamp_min(1e-3))
    val = CycleProblem(load_cycle(cfg.cycle_path(tc.validation_cycle), cfg.problem.dt_s,
                                  vehicle),
                       vehicle, cfg.problem.horizon, preview_from(cfg, vehicle.top_speed_mps))
    # The yardstick is the exact MPC with the true future, whatever the preview.
    val_true = CycleProblem(val.cycle, vehicle, cfg.problem.horizon)
    # training.epochs counts passes over one realisation's worth of windows, so a planner
    # model with several realisations trains in the same time.
    window_epochs = -(-tc.epochs // reps)
    return _Setup(
        vehicle=vehicle, costs=costs, spec=spec, preview=preview, reps=reps,
        problems=problems, x=x, c=c, g0=g0, targets=targets, net=net,
        opt=torch.optim.Adam(net.parameters(), lr=tc.learning_rate),
        shift=shift, scales=scales, dropped=dropped,
        val=val,
        dp_obj=simulate(val_true, DPController(costs), costs).objective_j,
        gen=torch.Generator().manual_seed(tc.seed), window_epochs=window_epochs,
        all_epochs=window_epochs + tc.rollout_epochs,
        # the real training cycles (not the augmented copies), fed the training preview
        scorer=ClosedLoopScore(problems[: len(tc.cycles)], costs))


def _metrics(cfg: Config, s: _Setup, history: list[float], best: dict, gap: float,
             margin: float, by_margin: dict, score: float, seconds: float,
             start: int) -> dict:
    tc = cfg.training
    return {
        "epochs": s.window_epochs,
        "rollout_epochs": tc.rollout_epochs,
        "preview_realisations": s.reps,
        "windows": len(s.x),
        # windows beyond the vehicle (some step no gear can drive), left out, per cycle
        "dropped_windows": [dataclasses.asdict(d) for d in s.dropped],
        # the loss's per-step cost scale and cap, and how they were chosen
        "cost_scales": s.scales,
        "final_loss": history[-1],
        "loss_history": history[:: max(1, len(history) // 50)],
        "validation_cycle": tc.validation_cycle,
        "validation_gap_pct": gap,  # of the kept net, with the shift margin
        # the kept snapshot and its mean closed-loop gap on training.cycles (margin 0)
        "selected_epoch": best["epoch"] or s.all_epochs,
        "selected_score_pct": best["score"] if best["net"] is not None else None,
        "preview": s.preview.describe(),
        "motor_fit": s.vehicle.motor.poly.fit_report(),
        "shift_margin": margin,
        # each margin's mean closed-loop gap on training.cycles, percent
        "shift_margin_gap_pct": by_margin,
        # the kept net's mean closed-loop gap on training.cycles with that margin (what
        # training.restarts chooses by)
        "training_score_pct": score,
        "seconds": seconds,
        "resumed_from_epoch": start,
    }


# Restart r trains from seed training.seed + RESTART_SEED_STRIDE * r: restart 0 is the seed
# itself, and a sweep's seeds 0, 1, 2, ... never share a restart's draw.
RESTART_SEED_STRIDE = 1000


def restart_checkpoint(checkpoint: Path | None, r: int) -> Path | None:
    """Restart r's checkpoint: `checkpoint` itself for the first, checkpoint.rR.pt beside it
    for the others (train() removes those when every restart is done)."""
    if checkpoint is None or r == 0:
        return checkpoint
    return checkpoint.with_name(f"{checkpoint.stem}.r{r}{checkpoint.suffix}")


def train(cfg: Config, show_progress: bool = True, checkpoint: Path | None = None,
          resume: bool = False) -> TrainResult:
    """Trains from scratch, or with `resume` from `checkpoint` (written atomically after every
    epoch when given). A resumed run ends with the same weights as an uninterrupted one: the
    shuffling generator and the optimiser state are part of the checkpoint.

    With training.restarts > 1 it trains that many networks (restart r from seed
    training.seed + 1000 r, each with its own checkpoint) and keeps the one with the lowest
    mean closed-loop gap on the training cycles; the metrics list every restart's."""
    tc = cfg.training
    if cfg.problem.min_dwell_s > 0:
        raise EcogearError(f"problem.min_dwell_s = {cfg.problem.min_dwell_s:g}: the network and "
                           "the C generated from it do not honour a minimum dwell; set it to 0 "
                           "to train (dp, bonmin, the rules and ecogear-codegen --controller dp "
                           "honour it)")
    seeds = [tc.seed + RESTART_SEED_STRIDE * r for r in range(tc.restarts)]
    results = []
    for r, seed in enumerate(seeds):
        seeded = dataclasses.replace(cfg, training=dataclasses.replace(tc, seed=seed))
        ck = restart_checkpoint(checkpoint, r)
        desc = "training" if tc.restarts == 1 else f"training {r + 1}/{tc.restarts}"
        try:
            results.append(_train_one(seeded, show_progress, ck, resume, desc))
        except TrainingInterrupted as e:
            raise TrainingInterrupted(e.epoch, r, ck) from None
    kept = min(range(len(results)),
               key=lambda r: (results[r].metrics["training_score_pct"], r))
    metrics = {**results[kept].metrics,
               "seed": seeds[kept],
               "seconds": sum(x.metrics["seconds"] for x in results),
               # epochs taken from the restarts' checkpoints, not trained again (0: none)
               "resumed_from_epoch": sum(x.metrics["resumed_from_epoch"] for x in results),
               "restarts": [{"seed": seed, **{k: x.metrics[k] for k in (
                                 "training_score_pct", "validation_gap_pct", "seconds",
                                 "resumed_from_epoch")}}
                            for seed, x in zip(seeds, results, strict=True)]}
    for r in range(1, tc.restarts):
        ck = restart_checkpoint(checkpoint, r)
        if ck is not None:
            ck.unlink(missing_ok=True)
    return TrainResult(results[kept].net, metrics)


def _train_one(cfg: Config, show_progress: bool, checkpoint: Path | None, resume: bool,
               desc: str) -> TrainResult:
    """One network from training.seed (train() without the restarts)."""
    tc = cfg.training
    torch.manual_seed(tc.seed)
    np.random.seed(tc.seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny matrices: one thread is fast enough, and bit-reproducible
    # Saturated tanh/softmax gradients go denormal late in training and make each epoch
    # several times slower on x86; flushing them to zero changes nothing measurable.
    flush = torch.set_flush_denormal(True)
    t0 = time.perf_counter()
    try:
        s = _setup(cfg)
        net, opt, gen, all_epochs = s.net, s.opt, s.gen, s.all_epochs
        history: list[float] = []
        gap = float("nan")
        start, before = 0, 0.0
        best: dict[str, Any] = {"score": float("inf"), "epoch": 0, "net": None}
        if resume and checkpoint is not None and checkpoint.is_file():
            state = _load_checkpoint(checkpoint, cfg)
            net.load_state_dict(state["net"])
            opt.load_state_dict(state["opt"])
            gen.set_state(state["gen"])
            start, history = int(state["epoch"]), list(state["history"])
            gap, before = float(state["gap"]), float(state["seconds"])
            best = state["best"]
        scale = s.scales["cost_scale_j"]
        roll = (rollout_data(s.problems, tc.use_grade, tc.rollout_steps, scale,
                             s.scales["cost_cap_j"] / scale) if tc.rollout_epochs else None)
        bar = tqdm(range(start, all_epochs), desc=desc,
                   disable=not show_progress or None, dynamic_ncols=True, initial=start,
                   total=all_epochs)
        saved = start
        try:
            for epoch in bar:
                if epoch < s.window_epochs:
                    shift = s.shift * _ramp(epoch, tc.shift_ramp * s.window_epochs, 0.0)
                    k = s.spec.softargmax_k * _ramp(epoch, tc.k_ramp * s.window_epochs, 0.1)
                    r = _ramp(epoch, tc.binary_ramp * s.window_epochs, 0.0)
                    w_binary = r * tc.w_binary - (1.0 - r) * tc.binary_start
                    mean_loss = _window_epoch(net, opt, s.x, s.c, s.g0, gen, tc, shift, k,
                                              w_binary, s.targets)
                else:
                    assert roll is not None
                    for group in opt.param_groups:
                        group["lr"] = tc.rollout_learning_rate
                    mean_loss = _rollout_epoch(net, opt, roll, gen, tc, s.shift,
                                               s.spec.num_gears)
                if epoch % 25 == 24 or epoch == all_epochs - 1:
                    gap = closed_loop_gap(net, s.val, s.costs, s.dp_obj)
                    if show_progress and not sys.stderr.isatty():
                        # no bar off a terminal: a line a CI log or a file can show
                        print(f"epoch {epoch + 1}/{all_epochs}: loss {mean_loss:.4f}, "
                              f"closed-loop gap on {tc.validation_cycle} {gap:.3f} %",
                              file=sys.stderr, flush=True)
                if _select_now(epoch, all_epochs, tc.select_every):
                    score = s.scorer.score(net)
                    if score < best["score"]:
                        best = {"score": score, "epoch": epoch + 1,
                                "net": copy.deepcopy(net.state_dict())}
                history.append(mean_loss)
                bar.set_postfix(loss=f"{mean_loss:.4f}", gap=f"{gap:.3f}%")
                if checkpoint is not None:
                    _save_checkpoint(checkpoint, {
                        "epoch": epoch + 1, "net": net.state_dict(), "opt": opt.state_dict(),
                        "gen": gen.get_state(), "history": history, "gap": gap, "best": best,
                        "seconds": before + time.perf_counter() - t0,
                        "config_sha256": cfg.digest()})
                    saved = epoch + 1
        except KeyboardInterrupt:
            raise TrainingInterrupted(saved if checkpoint is not None else 0) from None
        if best["net"] is not None:
            net.load_state_dict(best["net"])
        net.eval()
        if tc.tune_shift_margin:
            margin, by_margin = s.scorer.tune_margin(net)
        else:
            margin, by_margin = tc.shift_margin, {}
        gap = closed_loop_gap(net, s.val, s.costs, s.dp_obj, margin)
        # what the restarts are chosen by: the kept net's mean gap on the training cycles
        score = by_margin[format(margin, "g")] if by_margin else s.scorer.score(net, margin)
        return TrainResult(net, _metrics(cfg, s, history, best, gap, margin, by_margin,
                                         score, before + time.perf_counter() - t0, start))
    finally:
        torch.set_num_threads(threads)
        if flush:
            torch.set_flush_denormal(False)
