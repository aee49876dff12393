"""The NN optimiser (paper section 3): an MLP whose output is N pairs (one per horizon step)
of G logits z, turned into relaxed binary controls by soft-argmax b = softmax(K z), and,
for a problem with continuous controls, that many raw outputs per step after each pair
(the problem bounds them: ecogear.ecodrive maps its one through a sigmoid into the band).

Input (raw physical units, one float32 vector): speed_mps[N], accel_mps2[N],
gear_onehot[G], then grade[N] if the grade input is enabled. The normalisation is a fixed
affine map inside the model (fitted to the training data), so callers never scale inputs;
the exporter folds it into the first layer.
"""

from __future__ import annotations

import torch
from torch import nn

from .spec import NetSpec


class GearNet(nn.Module):
    def __init__(self, spec: NetSpec) -> None:
        super().__init__()
        self.spec = spec
        self.register_buffer("in_mean", torch.zeros(spec.num_inputs))
        self.register_buffer("in_std", torch.ones(spec.num_inputs))
        layers: list[nn.Module] = []
        width = spec.num_inputs
        for h in spec.hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        layers.append(nn.Linear(width, spec.horizon * spec.outputs_per_step))
        self.mlp = nn.Sequential(*layers)

    def outputs(self, x: torch.Tensor) -> torch.Tensor:
        """Every step's outputs: (batch, N, G + continuous), the G logits first."""
        z = self.mlp[-1](self._hidden(x))
        return z.reshape(-1, self.spec.horizon, self.spec.outputs_per_step)

    def _hidden(self, x: torch.Tensor) -> torch.Tensor:
        """The last hidden layer's activations of raw inputs x."""
        return self.mlp[:-1]((x - self.in_mean) / self.in_std)

    def first_outputs(self, x: torch.Tensor) -> torch.Tensor:
        """The first step's outputs only, (batch, G + continuous): outputs(x)[:, 0] without
        the other steps' rows of the last layer (a closed loop drives only the first)."""
        h = self._hidden(x)
        last = self.mlp[-1]
        n = self.spec.outputs_per_step
        return torch.nn.functional.linear(h, last.weight[:n], last.bias[:n])

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """z: (batch, N, G)."""
        return self.outputs(x)[..., : self.spec.num_gears]

    def forward(self, x: torch.Tensor, k: float | None = None) -> torch.Tensor:
        """Relaxed binary controls B = softmax(K z) over gears: (batch, N, G); k: another K
        (training's continuation), else the spec's."""
        k = self.spec.softargmax_k if k is None else k
        return torch.softmax(k * self.logits(x), dim=-1)

    def linear_layers(self) -> list[nn.Linear]:
        return [m for m in self.mlp if isinstance(m, nn.Linear)]
