"""The eco-drive network's decision from its first step's outputs, without torch: what the
network asks for (its first step's end speed and the argmax of its first pair), and that made
drivable by the shield, as the C does. The closed-loop controller (ecogear.ecodrive.net) and
the code generator's golden vectors (from ONNX Runtime's outputs) both decide by it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import end_speeds
from .physics import DistanceModel
from .sim import Decision, shield

STATUS_OK, STATUS_SHIELDED = 0, 2


def asked(out: np.ndarray, hi0: float, lo0: float, v0: float, num_gears: int,
          margin: float = 0.0, gear: int = 0) -> Decision:
    """What the network asks for, from its first step's outputs (G logits, the raw speed);
    margin: added to the logit of the current gear (a calibrated routine's shift margin)."""
    z = np.array(out[:num_gears], np.float32)
    if margin:
        z[gear] += np.float32(margin)
    v1 = float(end_speeds(out[num_gears], hi0, lo0, v0))
    return Decision(v1, int(np.argmax(z)), scores=z.astype(np.float64))


@dataclass(frozen=True)
class Shielded:
    gear: int
    speed: float
    status: int  # OK, or SHIELDED where the shield moved the speed or the gear
    margin: float  # the first pair's top-2 logit margin (a near-tie if small)


def decision(model: DistanceModel, out: np.ndarray, hi0: float, lo0: float, v0: float,
             grade0: float, margin: float = 0.0, gear: int = 0) -> Shielded:
    want = asked(out, hi0, lo0, v0, model.num_gears, margin, gear)
    s = shield(model, v0, grade0, hi0, lo0, want)
    top = np.sort(np.asarray(want.scores))
    return Shielded(s.gear, s.speed, STATUS_SHIELDED if s.clipped or s.regeared else STATUS_OK,
                    float(top[-1] - top[-2]))
