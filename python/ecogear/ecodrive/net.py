"""The trained eco-drive network as a closed-loop controller: its first step's end speed and
the argmax of its first pair, which the shield then makes drivable (as the C does). The
decision from the first step's outputs is one function, also what the code generator's
golden vectors come from (there from ONNX Runtime's outputs)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..nn.model import GearNet
from .features import end_speeds, inputs
from .mission import Mission
from .physics import DistanceModel
from .sim import Decision, Observation, shield

STATUS_OK, STATUS_SHIELDED = 0, 2


def first_outputs(net: GearNet, x: np.ndarray) -> np.ndarray:
    """The first step's outputs (B, G + 1) of input vectors (B, inputs)."""
    with torch.no_grad():
        return net.outputs(torch.from_numpy(np.ascontiguousarray(x, np.float32)))[:, 0].numpy()


def asked(out: np.ndarray, hi0: float, lo0: float, v0: float, num_gears: int,
          margin: float = 0.0, gear: int = 0) -> Decision:
    """What the network asks for, from its first step's outputs (G logits, the raw speed);
    margin: added to the logit of the current gear (a calibrated routine's shift margin)."""
    z = np.array(out[:num_gears], np.float32)
    if margin:
        z[gear] += np.float32(margin)
    v1 = float(end_speeds(out[num_gears], hi0, lo0))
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


class FirstStep:
    """The network's first step in NumPy float32 from its exported layers (the input
    normalisation folded into layer 1, as model.onnx has them): one decision at a time costs
    some 20 µs here against a millisecond of PyTorch's per-call overhead, and only the first
    step's G + 1 output rows are computed, as the C does."""

    def __init__(self, net: GearNet) -> None:
        from ..nn.export import folded_layers

        layers = folded_layers(net)
        rows = net.spec.outputs_per_step
        self.hidden = [(w.T.copy(), b) for w, b in layers[:-1]]
        w, b = layers[-1]
        self.out = (w[:rows].T.copy(), b[:rows])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, np.float32)
        for w, b in self.hidden:
            h = np.tanh(h @ w + b)
        return h @ self.out[0] + self.out[1]


class EcoNetController:
    name = "nn"

    def __init__(self, net: GearNet, time_w: float) -> None:
        self.net = net.eval()
        self.first = FirstStep(net)
        self.time_w = float(time_w)
        self.g = net.spec.num_gears

    def reset(self, mission: Mission) -> None:
        pass

    def decide(self, obs: Observation) -> Decision:
        x = inputs(obs.grade[None], obs.hi[None], [obs.speed], [obs.set_speed], [self.time_w],
                   [obs.gear], self.g)
        return asked(self.first(x)[0], float(obs.hi[0]), float(obs.lo[0]), obs.speed, self.g)
