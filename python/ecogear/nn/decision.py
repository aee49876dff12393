"""The decision rule around the network's first pair, in NumPy: the current gear's logit
raised by the shift margin, then the best allowed gear (ties to the lower one), as the C
routine decides."""

from __future__ import annotations

import numpy as np


def shielded_argmax(scores: np.ndarray, allowed: np.ndarray) -> int:
    """Highest score among allowed gears; ties go to the lower gear index."""
    s = np.where(allowed, scores, -np.inf)
    return int(np.argmax(s))


def with_margin(z0: np.ndarray, gear: np.ndarray | int, margin: float) -> np.ndarray:
    """First-pair logits (..., G) with the current gear's raised by the margin, in float32
    as the C routine does it."""
    z = np.array(z0, dtype=np.float32, copy=True)
    g = np.asarray(gear)
    np.put_along_axis(z, g[..., None], np.take_along_axis(z, g[..., None], -1)
                      + np.float32(margin), -1)
    return z
