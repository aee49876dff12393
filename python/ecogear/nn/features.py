"""Network inputs from MPC windows, in the layout of NetSpec.input_layout()."""

from __future__ import annotations

import numpy as np

from ..problem import Window
from .spec import NetSpec


def window_features(
    speed: np.ndarray, accel: np.ndarray, gear: np.ndarray, spec: NetSpec,
    grade: np.ndarray | None = None,
) -> np.ndarray:
    """speed, accel, grade: (B, N); gear: (B,) -> (B, num_inputs) float32."""
    onehot = np.eye(spec.num_gears, dtype=np.float32)[gear]
    parts = [speed, accel, onehot]
    if spec.use_grade:
        parts.append(np.zeros_like(speed) if grade is None else grade)
    return np.concatenate([np.asarray(p, dtype=np.float32) for p in parts], axis=1)


def single(window: Window, gear: int, spec: NetSpec) -> np.ndarray:
    return window_features(window.speed_mps[None], window.accel_mps2[None],
                           np.array([gear]), spec, window.grade[None])[0]
