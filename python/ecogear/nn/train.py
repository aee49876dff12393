"""Unsupervised training of the NN optimiser on the MIMPC cost (no DP or Bonmin labels;
DP is only used to measure)."""

from __future__ import annotations

import io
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
from ..problem import CycleProblem, costs_from
from ..sim import simulate
from ..vehicle import Vehicle
from .controller import NNController
from .data import WindowSet, training_windows
from .features import window_features
from .loss import binary_penalty, relaxed_objective, training_costs
from .model import GearNet, NetSpec

COST_SCALE_J = 1000.0  # per-step costs in kJ
COST_CAP = 5.0  # a disallowed gear costs 5 kJ more than the best one


@dataclass
class TrainResult:
    net: GearNet
    metrics: dict[str, Any]


def spec_from(cfg: Config, num_gears: int) -> NetSpec:
    t = cfg.training
    return NetSpec(cfg.problem.horizon, num_gears, tuple(t.hidden), t.softargmax_k, t.use_grade)


def _tensors(ws: WindowSet, spec: NetSpec) -> tuple[torch.Tensor, ...]:
    x = window_features(ws.speed, ws.accel, ws.gear, spec, ws.grade)
    costs = training_costs(ws.energy, ws.allowed, COST_SCALE_J, COST_CAP)
    g0 = np.eye(spec.num_gears, dtype=np.float32)[ws.gear]
    return torch.from_numpy(x), torch.from_numpy(costs), torch.from_numpy(g0)


def closed_loop_gap(net: GearNet, problem: CycleProblem, costs, dp_objective: float) -> float:
    """Closed-loop objective of the net relative to the DP MPC, in percent."""
    r = simulate(problem, NNController(net), costs)
    return 100.0 * (r.objective_j - dp_objective) / dp_objective


class TrainingInterrupted(Exception):
    """Ctrl-C or SIGTERM during training; `epoch` epochs are safe in the checkpoint."""

    def __init__(self, epoch: int) -> None:
        super().__init__(epoch)
        self.epoch = epoch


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


def train(cfg: Config, show_progress: bool = True, checkpoint: Path | None = None,
          resume: bool = False) -> TrainResult:
    """Trains from scratch, or with `resume` from `checkpoint` (written atomically after every
    epoch when given). A resumed run ends with the same weights as an uninterrupted one: the
    shuffling generator and the optimiser state are part of the checkpoint."""
    from ..controllers import DPController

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
        vehicle = Vehicle(cfg)
        costs = costs_from(cfg)
        spec = spec_from(cfg, vehicle.num_gears)
        ws = training_windows(vehicle, tc.cycles, cfg.problem.horizon, cfg.problem.dt_s,
                              tc.augment, tc.use_grade, tc.seed)
        x, c, g0 = _tensors(ws, spec)
        net = GearNet(spec)
        net.in_mean.copy_(x.mean(0))
        net.in_std.copy_(x.std(0).clamp_min(1e-3))
        opt = torch.optim.Adam(net.parameters(), lr=tc.learning_rate)
        shift = costs.shift_cost_j / COST_SCALE_J
        val = CycleProblem(load_cycle(tc.validation_cycle, cfg.problem.dt_s), vehicle,
                           cfg.problem.horizon)
        dp_obj = simulate(val, DPController(costs), costs).objective_j
        gen = torch.Generator().manual_seed(tc.seed)
        n = len(ws)
        history: list[float] = []
        gap = float("nan")
        start, before = 0, 0.0
        if resume and checkpoint is not None and checkpoint.is_file():
            state = _load_checkpoint(checkpoint, cfg)
            net.load_state_dict(state["net"])
            opt.load_state_dict(state["opt"])
            gen.set_state(state["gen"])
            start, history = int(state["epoch"]), list(state["history"])
            gap, before = float(state["gap"]), float(state["seconds"])
        bar = tqdm(range(start, tc.epochs), desc="training", disable=not show_progress or None,
                   dynamic_ncols=True, initial=start, total=tc.epochs)
        saved = start
        try:
            for epoch in bar:
                perm = torch.randperm(n, generator=gen)
                xp, cp, gp = x[perm], c[perm], g0[perm]
                total = torch.zeros(())
                for i in range(0, n, tc.batch_size):
                    sl = slice(i, i + tc.batch_size)
                    b = net(xp[sl])
                    loss = (tc.w_cost * relaxed_objective(b, cp[sl], gp[sl], shift)
                            + tc.w_binary * binary_penalty(b)).mean()
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    total += loss.detach() * b.shape[0]
                total = float(total)
                if epoch % 25 == 24 or epoch == tc.epochs - 1:
                    gap = closed_loop_gap(net, val, costs, dp_obj)
                history.append(total / n)
                bar.set_postfix(loss=f"{total / n:.4f}", gap=f"{gap:.3f}%")
                if checkpoint is not None:
                    _save_checkpoint(checkpoint, {
                        "epoch": epoch + 1, "net": net.state_dict(), "opt": opt.state_dict(),
                        "gen": gen.get_state(), "history": history, "gap": gap,
                        "seconds": before + time.perf_counter() - t0,
                        "config_sha256": cfg.digest()})
                    saved = epoch + 1
        except KeyboardInterrupt:
            raise TrainingInterrupted(saved if checkpoint is not None else 0) from None
        net.eval()
        metrics = {
            "epochs": tc.epochs,
            "windows": n,
            "final_loss": history[-1],
            "loss_history": history[:: max(1, len(history) // 50)],
            "validation_cycle": tc.validation_cycle,
            "validation_gap_pct": gap,  # measured after the last epoch
            "seconds": before + time.perf_counter() - t0,
            "resumed_from_epoch": start,
        }
        return TrainResult(net, metrics)
    finally:
        torch.set_num_threads(threads)
        if flush:
            torch.set_flush_denormal(False)
