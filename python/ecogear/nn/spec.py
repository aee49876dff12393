"""The network's shape and input layout (no torch): horizon N, gears G, hidden widths, the
soft-argmax K and whether the grade is an input."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class NetSpec:
    horizon: int
    num_gears: int
    hidden: tuple[int, ...]
    softargmax_k: float
    use_grade: bool

    @property
    def num_inputs(self) -> int:
        return self.horizon * (3 if self.use_grade else 2) + self.num_gears

    def input_layout(self) -> list[dict]:
        n, g = self.horizon, self.num_gears
        layout = [
            {"name": "speed_mps", "offset": 0, "size": n},
            {"name": "accel_mps2", "offset": n, "size": n},
            {"name": "gear_onehot", "offset": 2 * n, "size": g},
        ]
        if self.use_grade:
            layout.append({"name": "grade", "offset": 2 * n + g, "size": n})
        return layout
