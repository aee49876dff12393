"""Summary statistics of per-call samples, in the JSON shape ecogear-bench reports."""

from __future__ import annotations

import numpy as np


def summary_ns(samples_ns: np.ndarray) -> dict[str, float]:
    s = np.sort(np.asarray(samples_ns, dtype=float))
    return {"min": float(s[0]), "median": float(np.median(s)),
            "p99": float(s[min(len(s) - 1, int(len(s) * 0.99))]), "max": float(s[-1])}
