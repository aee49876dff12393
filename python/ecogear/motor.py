"""Traction motor: torque/power envelope, an efficiency map (the paper's "test data") and the
fitted power polynomial P_m(T, n) = sum_{i,j<=2} rho_ij T^i n^j (paper eq. 7) that every
solver and the simulator use.

Sign convention: T > 0 motoring, T < 0 generating; P_m is electrical power drawn from the
battery (negative when regenerating). Speeds are rad/s inside, rpm at the user's boundary.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import MotorConfig
from .errors import EcogearError

RPM = math.pi / 30.0  # rad/s per rpm
# Below this motor speed the constant-power branch of the envelope is evaluated at it (no
# division by zero at standstill). Shared with the generated C (step_model.c.j2).
SPEED_FLOOR_RAD_S = 1e-9


@dataclass(frozen=True)
class MotorMap:
    """Scattered operating points with their electrical power."""

    torque_nm: np.ndarray
    speed_rad_s: np.ndarray
    power_w: np.ndarray
    source: str


@dataclass(frozen=True)
class PowerPolynomial:
    """P_m(T, w) = sum_ij rho[i, j] (T/T_s)^i (w/w_s)^j, fitted in scaled variables for a
    well-conditioned least-squares problem; `rho_si` gives the coefficients in N*m and rpm."""

    rho: np.ndarray  # (3, 3), scaled variables
    torque_scale: float
    speed_scale: float
    rms_error_w: float
    max_error_w: float
    rms_rel_error: float  # RMS error / RMS |P| over the map
    worst_at: tuple[float, float] = (0.0, 0.0)  # (torque N*m, speed rpm) of the max error

    def fit_report(self) -> dict[str, float]:
        """How well the polynomial fits its map (ecogear-train prints it; the manifest keeps
        it)."""
        return {"rms_error_w": self.rms_error_w, "max_error_w": self.max_error_w,
                "rms_rel_error": self.rms_rel_error, "worst_torque_nm": self.worst_at[0],
                "worst_speed_rpm": self.worst_at[1]}

    def __call__(self, torque_nm: np.ndarray, speed_rad_s: np.ndarray) -> np.ndarray:
        t = np.asarray(torque_nm) / self.torque_scale
        w = np.asarray(speed_rad_s) / self.speed_scale
        tp = np.stack([np.ones_like(t), t, t * t])
        wp = np.stack([np.ones_like(w), w, w * w])
        return np.einsum("ij,i...,j...->...", self.rho, tp, wp)

    def rho_si(self) -> np.ndarray:
        """rho_ij for T in N*m and n in rpm, as written in the paper."""
        i = np.arange(3)[:, None]
        j = np.arange(3)[None, :]
        return self.rho / self.torque_scale**i / (self.speed_scale / RPM) ** j


class Motor:
    def __init__(self, cfg: MotorConfig, base_dir: str | Path = ".") -> None:
        self.cfg = cfg
        self.peak_torque = cfg.peak_torque_nm
        self.peak_power = cfg.peak_power_w
        self.max_speed = cfg.max_speed_rpm * RPM
        self.base_speed = self.peak_power / self.peak_torque
        if cfg.map_csv:
            self.map = load_map_csv(Path(base_dir) / cfg.map_csv)
            if not cfg.allow_extrapolation:
                check_envelope(self.map, cfg, Path(base_dir) / cfg.map_csv)
        else:
            self.map = generate_map(cfg)
        self.poly = fit_polynomial(self.map, self.peak_torque, self.max_speed)

    def max_torque(self, speed_rad_s: np.ndarray) -> np.ndarray:
        """Envelope: peak torque up to base speed, then constant power."""
        w = np.maximum(np.asarray(speed_rad_s, dtype=float), SPEED_FLOOR_RAD_S)
        return np.minimum(self.peak_torque, self.peak_power / w)

    def power(self, torque_nm: np.ndarray, speed_rad_s: np.ndarray) -> np.ndarray:
        return self.poly(torque_nm, speed_rad_s)


def loss_model_w(cfg: MotorConfig, torque_nm: np.ndarray, speed_rad_s: np.ndarray) -> np.ndarray:
    """Physical loss model the default map is generated from (see MotorConfig)."""
    w = np.asarray(speed_rad_s, dtype=float)
    t = np.asarray(torque_nm, dtype=float)
    wb = cfg.peak_power_w / cfg.peak_torque_nm
    fw = np.maximum(w / wb - 1.0, 0.0) ** 2
    return (
        cfg.copper_w_per_nm2 * t * t
        + cfg.hysteresis_w_s_per_rad * w
        + cfg.eddy_w_s2_per_rad2 * w * w
        + cfg.windage_w_s3_per_rad3 * w**3
        + cfg.constant_w
        + cfg.field_weakening_w * fw
    )


def generate_map(cfg: MotorConfig, n_torque: int = 41, n_speed: int = 49) -> MotorMap:
    """Grid over the full envelope, motoring and generating, from the loss model."""
    wmax = cfg.max_speed_rpm * RPM
    w = np.linspace(0.0, wmax, n_speed)
    frac = np.linspace(-1.0, 1.0, n_torque)
    tmax = np.minimum(cfg.peak_torque_nm, cfg.peak_power_w / np.maximum(w, SPEED_FLOOR_RAD_S))
    T = frac[:, None] * tmax[None, :]
    W = np.broadcast_to(w[None, :], T.shape)
    P = T * W + loss_model_w(cfg, T, W)
    return MotorMap(T.ravel(), W.ravel().copy(), P.ravel(), "loss model (MotorConfig)")


def load_map_csv(path: Path) -> MotorMap:
    """CSV with header torque_nm, speed_rpm and either power_w (electrical) or efficiency
    (mechanical/electrical when motoring, electrical/mechanical when generating)."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise EcogearError(f"{path}: motor map not found (motor.map_csv)") from None
    except (IsADirectoryError, UnicodeDecodeError) as e:
        raise EcogearError(f"{path}: cannot read motor map: {e}") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise EcogearError(f"{path}: empty motor map")
    header = [h.strip() for h in rows[0]]
    need = {"torque_nm", "speed_rpm"}
    if not need <= set(header) or not ({"power_w", "efficiency"} & set(header)):
        raise EcogearError(
            f"{path}: line 1: header must have torque_nm, speed_rpm and power_w or efficiency, "
            f"got {','.join(header)}"
        )
    col = {h: i for i, h in enumerate(header)}
    value_col = "power_w" if "power_w" in col else "efficiency"
    T, W, P = [], [], []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            t = float(row[col["torque_nm"]])
            n = float(row[col["speed_rpm"]])
            cell = row[col[value_col]].strip()
            # An empty or NaN cell (a common supplier export) is a point outside the envelope.
            if cell == "" or math.isnan(float(cell)):
                continue
            if "power_w" in col:
                p = float(cell)
            else:
                eta = float(cell)
                if 10 <= eta <= 100:  # a supplier sheet in percent (60-98 typical)
                    raise EcogearError(f"{path}: line {lineno}: efficiency {cell} is a fraction, "
                                       f"not percent (write {eta / 100:g})")
                if not 0 < eta <= 1:
                    raise EcogearError(f"{path}: line {lineno}: efficiency must be in (0, 1]")
                mech = t * n * RPM
                p = mech / eta if mech >= 0 else mech * eta
        except (ValueError, IndexError):
            raise EcogearError(f"{path}: line {lineno}: expected numbers, got {row}") from None
        if not all(map(math.isfinite, (t, n, p))) or n < 0:
            raise EcogearError(f"{path}: line {lineno}: non-finite value or negative speed")
        T.append(t)
        W.append(n * RPM)
        P.append(p)
    if len(T) < 9:
        raise EcogearError(f"{path}: need at least 9 operating points to fit 9 coefficients")
    return MotorMap(np.array(T), np.array(W), np.array(P), str(path))


def check_envelope(m: MotorMap, cfg: MotorConfig, path: Path) -> None:
    """A user map must cover the motor's envelope, or the polynomial extrapolates silently
    (motor.allow_extrapolation = true to accept it): speeds up to 95 % of the limit,
    generating as well as motoring, torques up to 90 % of the envelope in both directions."""
    wmax = cfg.max_speed_rpm * RPM
    tmax = np.minimum(cfg.peak_torque_nm, cfg.peak_power_w / np.maximum(m.speed_rad_s,
                                                                        SPEED_FLOOR_RAD_S))
    rel = m.torque_nm / tmax
    missing = []
    if m.speed_rad_s.max() < 0.95 * wmax:
        missing.append(f"speeds above {m.speed_rad_s.max() / RPM:.0f} rpm (limit "
                       f"{cfg.max_speed_rpm:.0f})")
    if rel.min() > -0.9:
        missing.append("generating torque (negative)" if rel.min() >= 0 else
                       f"generating torque beyond {100 * -rel.min():.0f} % of the envelope")
    if rel.max() < 0.9:
        missing.append(f"motoring torque beyond {100 * max(rel.max(), 0):.0f} % of the envelope")
    if missing:
        raise EcogearError(f"{path}: the map does not cover the motor's envelope: "
                           f"{'; '.join(missing)} (the fit would extrapolate; set "
                           "motor.allow_extrapolation = true to accept it)")


def fit_polynomial(m: MotorMap, torque_scale: float, speed_scale: float) -> PowerPolynomial:
    t = m.torque_nm / torque_scale
    w = m.speed_rad_s / speed_scale
    A = np.stack([t**i * w**j for i in range(3) for j in range(3)], axis=1)
    coef, *_ = np.linalg.lstsq(A, m.power_w, rcond=None)
    err = A @ coef - m.power_w
    rms = float(np.sqrt(np.mean(err**2)))
    return PowerPolynomial(
        rho=coef.reshape(3, 3),
        torque_scale=torque_scale,
        speed_scale=speed_scale,
        rms_error_w=rms,
        max_error_w=float(np.max(np.abs(err))),
        rms_rel_error=rms / float(np.sqrt(np.mean(m.power_w**2))),
        worst_at=(float(m.torque_nm[np.argmax(np.abs(err))]),
                  float(m.speed_rad_s[np.argmax(np.abs(err))] / RPM)),
    )
