"""The trained eco-drive network as a closed-loop controller: its first step's outputs, from
which ecogear.ecodrive.decide asks for an end speed and a gear (the shield then makes them
drivable, as the C does)."""

from __future__ import annotations

import numpy as np
import torch

from ..nn.model import GearNet
from .decide import asked
from .features import inputs
from .mission import Mission
from .sim import Decision, Observation


def first_outputs(net: GearNet, x: np.ndarray) -> np.ndarray:
    """The first step's outputs (B, G + 1) of input vectors (B, inputs)."""
    with torch.no_grad():
        return net.outputs(torch.from_numpy(np.ascontiguousarray(x, np.float32)))[:, 0].numpy()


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
