"""The trained network as a closed-loop controller: argmax of the first pair, restricted to
the gears allowed at this step (the same feasibility shield the C routine applies)."""

from __future__ import annotations

import numpy as np
import torch

from ..problem import Window
from ..vehicle import Vehicle
from .artifacts import load_model
from .features import single
from .model import GearNet


def shielded_argmax(scores: np.ndarray, allowed: np.ndarray) -> int:
    """Highest score among allowed gears; ties go to the lower gear index."""
    s = np.where(allowed, scores, -np.inf)
    return int(np.argmax(s))


class NNController:
    name = "nn"

    def __init__(self, net: GearNet) -> None:
        self.net = net.eval()
        self.spec = net.spec

    @classmethod
    def from_dir(cls, model_dir: str, vehicle: Vehicle) -> NNController:
        net, _ = load_model(model_dir)
        if net.spec.num_gears != vehicle.num_gears:
            from ..errors import EcogearError

            raise EcogearError(f"{model_dir}: model has {net.spec.num_gears} gears, "
                               f"config has {vehicle.num_gears}")
        return cls(net)

    def first_logits(self, window: Window, gear: int) -> np.ndarray:
        x = torch.from_numpy(single(window, gear, self.spec))[None]
        with torch.no_grad():
            return self.net.logits(x)[0, 0].numpy()

    def decide(self, window: Window, gear: int, held_steps: int) -> int:
        return shielded_argmax(self.first_logits(window, gear), window.table.allowed[0])
