"""The network's shape and input layout (no torch): horizon N, gears G, hidden widths, the
soft-argmax K, the input segments, and how many bounded continuous outputs each step has
beside its soft-argmax pair (0 for the gear-only problem; the eco-drive problem's is the
speed at the end of the step)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class NetSpec:
    horizon: int
    num_gears: int
    hidden: tuple[int, ...]
    softargmax_k: float
    use_grade: bool = False
    continuous: int = 0
    # (name, size) of each input segment in order; () is the gear-only problem's layout
    # (speeds, accelerations, the gear one-hot, and the grades if use_grade)
    inputs: tuple[tuple[str, int], ...] = ()

    def segments(self) -> tuple[tuple[str, int], ...]:
        if self.inputs:
            return self.inputs
        n, g = self.horizon, self.num_gears
        segs = (("speed_mps", n), ("accel_mps2", n), ("gear_onehot", g))
        return segs + ((("grade", n),) if self.use_grade else ())

    @property
    def num_inputs(self) -> int:
        return sum(size for _, size in self.segments())

    @property
    def outputs_per_step(self) -> int:
        return self.num_gears + self.continuous

    def input_layout(self) -> list[dict]:
        layout, offset = [], 0
        for name, size in self.segments():
            layout.append({"name": name, "offset": offset, "size": size})
            offset += size
        return layout

    @classmethod
    def from_dict(cls, d: dict) -> NetSpec:
        """A spec as dataclasses.asdict wrote it (JSON lists back to tuples)."""
        d = dict(d)
        d["hidden"] = tuple(d["hidden"])
        d["inputs"] = tuple((str(n), int(s)) for n, s in d.get("inputs", ()))
        return cls(**d)
