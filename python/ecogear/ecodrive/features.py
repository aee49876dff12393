"""The eco-drive network's inputs and outputs, in the layout the generated C builds them.

Input (float32): the grade of every step ahead [K], the band's top of every step's end speed
[K] (from the speed limits, ecogear.ecodrive.mission.band), the speed now, the set speed,
the time weight (in units of TIME_UNIT_W) and the gear one-hot [G].

Output per step k: G logits (the gear's soft-argmax pair) and one raw value y_k, the end
speed v_k+1 = lo_k - slack + (hi_k - lo_k + slack) sigmoid(y_k + logit(p0)): always within
the band (and up to `slack` below it, where a climb beyond the vehicle's power drags it), p0
the speed now's place in it (y = 0 holds the speed; end_speeds). The closed loop and the C
read the first step only; training reads the later ones from the speed now or, with
ecodrive.plan_hold_previous, from the plan's previous end speed
(ecogear.ecodrive.loss.plan_speeds).
"""

from __future__ import annotations

import numpy as np

from ..cycles import KMH

TIME_UNIT_W = 1.0e5  # the time weight enters the network in units of 100 kW
SLACK_KMH = 2.0  # how far below the band the network's end speeds reach
HOLD_EPS = 0.02  # a raw output of 0 holds the speed now, within this fraction of the band
# How a model's end-speed output is read (its manifest's problem.speed_output): "hold", a
# sigmoid across the band centred on the speed now (end_speeds); models of the earlier
# reading (the sigmoid alone, no such field) are refused.
SPEED_OUTPUT = "hold"


def segments(k: int, g: int) -> tuple[tuple[str, int], ...]:
    return (("grade", k), ("speed_top_mps", k), ("speed_now_mps", 1), ("set_speed_mps", 1),
            ("time_weight", 1), ("gear_onehot", g))


def inputs(grade: np.ndarray, hi: np.ndarray, v_now: np.ndarray, v_set: np.ndarray,
           time_w: np.ndarray, gear: np.ndarray, num_gears: int) -> np.ndarray:
    """(B, 2K + 3 + G) float32 from (B, K) horizons and (B,) scalars."""
    b = len(gear)
    onehot = np.eye(num_gears, dtype=np.float32)[np.asarray(gear)]
    scalars = np.stack([np.asarray(v_now, np.float32), np.asarray(v_set, np.float32),
                        (np.asarray(time_w, np.float64) / TIME_UNIT_W).astype(np.float32)],
                       axis=1).reshape(b, 3)
    return np.concatenate([np.asarray(grade, np.float32).reshape(b, -1),
                           np.asarray(hi, np.float32).reshape(b, -1), scalars, onehot], axis=1)


def end_speeds(y: np.ndarray, hi: np.ndarray, lo: np.ndarray, v0: float | np.ndarray
               ) -> np.ndarray:
    """v_k+1 from the raw outputs y (..., K), in float32 as the C computes it."""
    y, hi, lo, v0 = (np.asarray(a, np.float32) for a in (y, hi, lo, v0))
    slack = np.float32(SLACK_KMH * KMH)
    half, one, two = np.float32(0.5), np.float32(1.0), np.float32(2.0)
    span = (hi - lo) + slack
    p0 = np.clip((v0 - (lo - slack)) / span, np.float32(HOLD_EPS), one - np.float32(HOLD_EPS))
    t = np.tanh(half * y)
    return (lo - slack) + span * (p0 * (one + t) / (one + t * (two * p0 - one)))
