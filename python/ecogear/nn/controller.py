"""The trained network as a closed-loop controller: argmax of the first pair, the current
gear's logit raised by the shift margin (hysteresis against chatter under an uncertain
preview), restricted to the gears allowed at this step (the same feasibility shield the C
routine applies)."""

from __future__ import annotations

import numpy as np
import torch

from ..problem import Window
from ..vehicle import Vehicle
from .artifacts import load_model
from .decision import shielded_argmax, with_margin
from .features import single
from .manifest import check_matches
from .model import GearNet


class NNController:
    name = "nn"

    def __init__(self, net: GearNet, shift_margin: float = 0.0) -> None:
        self.net = net.eval()
        self.spec = net.spec
        self.shift_margin = shift_margin

    @classmethod
    def from_dir(cls, model_dir: str, vehicle: Vehicle) -> NNController:
        net, manifest = load_model(model_dir)
        check_matches(model_dir, manifest, vehicle.cfg)
        return cls(net, float(manifest["controller"]["shift_margin"]))

    def first_logits(self, window: Window, gear: int) -> np.ndarray:
        x = torch.from_numpy(single(window, gear, self.spec))[None]
        with torch.no_grad():
            return self.net.logits(x)[0, 0].numpy()

    def decide(self, window: Window, gear: int, held_steps: int) -> int:
        z = with_margin(self.first_logits(window, gear), gear, self.shift_margin)
        return shielded_argmax(z, window.table.allowed[0])
