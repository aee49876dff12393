"""Preview models: what the controller is told about the next N steps at each decision time.

The simulator books energy and feasibility on the true trace; only the controller's window
(its speeds, accelerations and the step table computed from them) comes from here. One
Preview serves the closed-loop evaluation, the training data and the generated C predictor,
so the three cannot drift apart.

What the car measures at decision time t (every model starts from it, rounded to float32 as
an ECU receives it): the speed now v_t and the acceleration over the last step
a_last = (v_t - v_{t-1}) / dt (0 at t = 0).

- perfect: the true future (a planned trajectory: automated driving, a test bench).
- hold, const-accel, decay: extrapolation from (v_t, a_last). Step k accelerates at
  a_last * gain_k with gain_k = 0 (hold), 1 (const-accel) or decay_per_s^((k+1) dt) (decay:
  the AR(1) forecast of the acceleration). Speeds stay within [0, top speed]; a step that
  hits a bound gets the acceleration that ends on it. The C routine's predictor does the
  same double-precision operations with the same gains.
- planner: the true future plus a smooth error that grows with look-ahead and is the same
  from one call to the next: v_hat(t + k | t) = clip(v(t + k) + sigma * k / N * e(t + k)),
  with e a unit Ornstein-Uhlenbeck process along the route (correlation time
  planner_correlation_s, seeded by planner_seed and the cycle name). sigma =
  planner_error_mps is the error's standard deviation at the end of the horizon (default
  2 m/s at 8 s); the speed now is exact. Accelerations are the differences of the predicted
  speeds.
- recorded: predictions logged from the user's own predictor, read from
  recorded_dir/CYCLE.csv (format in parse_recorded_csv).
"""

from __future__ import annotations

import csv
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .config import Config, PreviewConfig
from .cycles import MAX_ACCEL_MPS2, Cycle, window_index
from .errors import EcogearError

MEASURED = ("hold", "const-accel", "decay")  # computed on the ECU from measured signals


def measured_signals(cycle: Cycle) -> tuple[np.ndarray, np.ndarray]:
    """(speed now, last step's acceleration) at every decision time, as float32 values."""
    v = cycle.step_speed_mps
    a = np.concatenate([[0.0], cycle.accel_mps2[:-1]])
    return (v.astype(np.float32).astype(np.float64), a.astype(np.float32).astype(np.float64))


def extrapolate(v_now: np.ndarray, a_last: np.ndarray, gains: np.ndarray, dt: float,
                top_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """Windows (T, N) from measured signals (T,). The C predictor mirrors this loop."""
    v = np.asarray(v_now, dtype=np.float64).copy()
    n = len(gains)
    speed = np.empty((len(v), n))
    accel = np.empty((len(v), n))
    for k in range(n):
        a = a_last * gains[k]
        nv = v + a * dt
        clipped = (nv < 0.0) | (nv > top_speed)
        nv = np.clip(nv, 0.0, top_speed)
        a = np.where(clipped, (nv - v) / dt, a)
        speed[:, k] = v
        accel[:, k] = a
        v = nv
    return speed, accel


def ou_process(length: int, dt: float, correlation_s: float,
               rng: np.random.Generator) -> np.ndarray:
    """Stationary unit-variance Ornstein-Uhlenbeck samples every dt."""
    phi = math.exp(-dt / correlation_s)
    xi = rng.standard_normal(length)
    e = np.empty(length)
    e[0] = xi[0]
    s = math.sqrt(1.0 - phi * phi)
    for i in range(1, length):
        e[i] = phi * e[i - 1] + s * xi[i]
    return e


def _windows_from_speeds(v_now: np.ndarray, ahead: np.ndarray,
                         dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Windows from the speed now (T,) and predicted speeds at t+1..t+N (T, N)."""
    full = np.concatenate([v_now[:, None], ahead], axis=1)
    return full[:, :-1], np.diff(full, axis=1) / dt


def parse_recorded_csv(path: Path, cycle: Cycle, horizon: int,
                       top_speed: float) -> np.ndarray:
    """Logged predictions: a header `time_s,speed_1_mps,...,speed_N_mps`, then one row per
    decision time t = 0, dt, ..., (T-1) dt, in order, with the speeds the predictor expected
    at t + dt, ..., t + N dt. Returns (T, N)."""
    header_want = ["time_s"] + [f"speed_{k}_mps" for k in range(1, horizon + 1)]
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise EcogearError(f"{path}: recorded preview not found (preview.recorded_dir "
                           f"needs one CSV per cycle, {cycle.name}.csv)") from None
    except (IsADirectoryError, UnicodeDecodeError) as e:
        raise EcogearError(f"{path}: cannot read recorded preview: {e}") from None
    rows = [r for r in csv.reader(text.splitlines())]
    if not rows or [h.strip() for h in rows[0]] != header_want:
        got = ",".join(h.strip() for h in rows[0]) if rows else "nothing"
        raise EcogearError(f"{path}: line 1: header must be {','.join(header_want)} "
                           f"(horizon {horizon}), got {got}")
    data = [(i, r) for i, r in enumerate(rows[1:], start=2) if any(c.strip() for c in r)]
    steps, dt = cycle.num_steps, cycle.dt_s
    if len(data) != steps:
        raise EcogearError(f"{path}: {len(data)} prediction rows, the cycle {cycle.name} has "
                           f"{steps} decision times (one row per step of {dt:g} s)")
    out = np.empty((steps, horizon))
    v_now = cycle.step_speed_mps
    for t, (lineno, row) in enumerate(data):
        if len(row) != horizon + 1:
            raise EcogearError(f"{path}: line {lineno}: {len(row)} fields, header has "
                               f"{horizon + 1}")
        try:
            vals = [float(c) for c in row]
        except ValueError:
            raise EcogearError(f"{path}: line {lineno}: expected numbers, got {row}") from None
        if not all(math.isfinite(x) for x in vals):
            raise EcogearError(f"{path}: line {lineno}: non-finite value (NaN or Inf)")
        if abs(vals[0] - t * dt) > 1e-6:
            raise EcogearError(f"{path}: line {lineno}: time_s {vals[0]:g}, expected "
                               f"{t * dt:g} (one row per decision time, in order)")
        pred = np.array(vals[1:])
        if pred.min() < 0 or pred.max() > top_speed:
            raise EcogearError(f"{path}: line {lineno}: predicted speed outside "
                               f"[0, {top_speed:.1f}] m/s (the vehicle's top speed)")
        jumps = np.abs(np.diff(np.concatenate([[v_now[t]], pred]))) / dt
        if jumps.max() > MAX_ACCEL_MPS2:
            k = int(np.argmax(jumps))
            raise EcogearError(f"{path}: line {lineno}: speed_{k + 1}_mps implies "
                               f"{jumps[k]:.1f} m/s^2, beyond +-{MAX_ACCEL_MPS2:g}")
        out[t] = pred
    return out


@dataclass(frozen=True)
class Preview:
    cfg: PreviewConfig
    horizon: int
    dt: float
    top_speed: float  # float32-representable, as the C routine's constant
    base_dir: str = "."
    # planner: which error realisation. Evaluation uses 0; training uses its own (1), so a
    # model never sees during training the noise it is evaluated on.
    realisation: int = 0

    @property
    def model(self) -> str:
        return self.cfg.model

    @property
    def measured(self) -> bool:
        """True when the ECU computes the window itself from measured signals."""
        return self.model in MEASURED

    def gains(self) -> np.ndarray:
        """Per-step multipliers of the last acceleration (measured models)."""
        k = np.arange(1, self.horizon + 1)
        if self.model == "hold":
            return np.zeros(self.horizon)
        if self.model == "const-accel":
            return np.ones(self.horizon)
        if self.model == "decay":
            return self.cfg.decay_per_s ** (k * self.dt)
        raise ValueError(f"{self.model} is not a measured-signals preview")

    def describe(self) -> dict[str, Any]:
        """The model and the parameters that matter for it (the JSON's "preview")."""
        c = self.cfg
        d: dict[str, Any] = {"model": self.model}
        if self.model == "decay":
            d["decay_per_s"] = c.decay_per_s
        elif self.model == "planner":
            d.update(planner_error_mps=c.planner_error_mps,
                     planner_correlation_s=c.planner_correlation_s, planner_seed=c.planner_seed)
        elif self.model == "recorded":
            d["recorded_dir"] = c.recorded_dir
        return d

    def windows(self, cycle: Cycle, true_speed: np.ndarray,
                true_accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The controller's (speed, accel) windows, (T, N), at every decision time of the
        cycle; true_speed/true_accel are the cycle's padded per-step arrays."""
        n, steps, dt = self.horizon, cycle.num_steps, self.dt
        idx = window_index(steps, n)
        if self.model == "perfect":
            return true_speed[idx], true_accel[idx]
        if self.measured:
            v, a = measured_signals(cycle)
            return extrapolate(v, a, self.gains(), dt, self.top_speed)
        v_now = measured_signals(cycle)[0]
        if self.model == "planner":
            c = self.cfg
            truth = np.concatenate([cycle.speed_mps, np.zeros(n + 1)])
            rng = np.random.default_rng([c.planner_seed, zlib.crc32(cycle.name.encode()),
                                         self.realisation])
            e = ou_process(len(truth), dt, c.planner_correlation_s, rng)
            ahead_idx = window_index(steps, n, first=1)
            scale = c.planner_error_mps * np.arange(1, n + 1) / n
            ahead = np.clip(truth[ahead_idx] + scale * e[ahead_idx], 0.0, self.top_speed)
            return _windows_from_speeds(v_now, ahead, dt)
        path = Path(self.base_dir) / self.cfg.recorded_dir / f"{cycle.name}.csv"
        ahead = parse_recorded_csv(path, cycle, n, self.top_speed)
        return _windows_from_speeds(v_now, ahead, dt)


TRAINING_REALISATION = 1


def preview_from(cfg: Config, top_speed_mps: float, model: str | None = None,
                 realisation: int = 0) -> Preview:
    """The config's preview, or `model` instead of preview.model (ecogear-eval --preview)."""
    import dataclasses

    pc = cfg.preview if model is None else dataclasses.replace(cfg.preview, model=model)
    if pc.model == "recorded" and not pc.recorded_dir:
        raise EcogearError("--preview recorded: needs preview.recorded_dir in the config "
                           "(a folder of CYCLE.csv prediction logs)")
    return Preview(pc, cfg.problem.horizon, cfg.problem.dt_s,
                   float(np.float32(top_speed_mps)), cfg.base_dir, realisation)
