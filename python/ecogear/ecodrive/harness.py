"""ctypes binding of a generated eco-drive routine (argtypes and restype declared for every
call), and a closed-loop controller that runs it: the C gets exactly what an ECU would, the
horizon, the speed now, the set speed, the time weight and the gear, and its shielded
decision goes to the plant."""

from __future__ import annotations

import ctypes
import json
from pathlib import Path

import numpy as np

from ..errors import EcogearError
from .mission import Mission
from .setup import EcoSetup
from .sim import Decision, Observation

STATUS = {0: "OK", 1: "HELD", 2: "SHIELDED", 3: "STANDBY", -1: "ERR_ARG", -2: "ERR_INTEGRITY"}
F32P = ctypes.POINTER(ctypes.c_float)


class EcoCLib:
    def __init__(self, path: str | Path, prefix: str | None = None) -> None:
        path = Path(path)
        if not path.is_file():
            raise EcogearError(f"{path}: shared library not found")
        prefix = prefix or path.name.removeprefix("lib").removesuffix("_controller.so")
        try:
            self.lib = ctypes.CDLL(str(path.resolve()), mode=ctypes.RTLD_LOCAL)
            step = getattr(self.lib, f"{prefix}_step")
            first = getattr(self.lib, f"{prefix}_first")
            band = getattr(self.lib, f"{prefix}_band")
            model_hash = getattr(self.lib, f"{prefix}_model_hash")
            problem = getattr(self.lib, f"{prefix}_preview")
            dims = getattr(self.lib, f"{prefix}_dims")
            integrity = getattr(self.lib, f"{prefix}_integrity")
        except (OSError, AttributeError) as e:
            raise EcogearError(f"{path}: not an ecogear eco-drive routine ({e})") from None
        f, i32 = ctypes.c_float, ctypes.c_int32
        step.argtypes = [F32P, F32P, f, f, f, i32, ctypes.POINTER(i32), F32P]
        first.argtypes = [F32P, F32P, f, f, f, i32, F32P]
        band.argtypes = [F32P, f, F32P, F32P]
        for fn in (step, first, band):
            fn.restype = ctypes.c_int
        integrity.argtypes = []
        integrity.restype = ctypes.c_int
        for fn in (model_hash, problem):
            fn.argtypes = []
            fn.restype = ctypes.c_char_p
        dims.argtypes = [ctypes.POINTER(i32)]
        dims.restype = None
        d = (i32 * 3)()
        dims(d)
        self.horizon, self.num_gears, self.num_inputs = int(d[0]), int(d[1]), int(d[2])
        self._step, self._first, self._band = step, first, band
        self._integrity = integrity
        self.model_hash = model_hash().decode()
        self.problem = json.loads(problem().decode())
        if self.problem.get("kind") != "ecodrive":
            raise EcogearError(f"{path}: not an eco-drive routine")
        self.path = path

    def _f32(self, a: np.ndarray) -> np.ndarray:
        out = np.ascontiguousarray(a, dtype=np.float32)
        if out.shape != (self.horizon,):
            raise EcogearError(f"{self.path}: expects horizons of {self.horizon} steps, got "
                               f"shape {list(out.shape)}")
        return out

    def step(self, grade: np.ndarray, limit: np.ndarray, speed_now: float, set_speed: float,
             time_weight: float, gear: int) -> tuple[int, int, float]:
        """(status, next gear, target speed) of PREFIX_step."""
        g, lim = self._f32(grade), self._f32(limit)
        out, v = ctypes.c_int32(-99), ctypes.c_float(float("nan"))
        st = self._step(g.ctypes.data_as(F32P), lim.ctypes.data_as(F32P), speed_now, set_speed,
                        time_weight, gear, ctypes.byref(out), ctypes.byref(v))
        return int(st), int(out.value), float(v.value)

    def first(self, grade: np.ndarray, limit: np.ndarray, speed_now: float, set_speed: float,
              time_weight: float, gear: int) -> tuple[int, np.ndarray]:
        g, lim = self._f32(grade), self._f32(limit)
        scores = np.zeros(self.num_gears + 1, np.float32)
        st = self._first(g.ctypes.data_as(F32P), lim.ctypes.data_as(F32P), speed_now,
                         set_speed, time_weight, gear, scores.ctypes.data_as(F32P))
        return int(st), scores

    def integrity(self) -> int:
        """PREFIX_integrity: 0 (OK) or -2 (ERR_INTEGRITY, latched)."""
        return int(self._integrity())

    def band(self, limit: np.ndarray, set_speed: float) -> tuple[np.ndarray, np.ndarray]:
        lim = self._f32(limit)
        hi, lo = np.zeros(self.horizon, np.float32), np.zeros(self.horizon, np.float32)
        self._band(lim.ctypes.data_as(F32P), set_speed, hi.ctypes.data_as(F32P),
                   lo.ctypes.data_as(F32P))
        return hi, lo


class EcoCController:
    """The generated routine in the eco-drive closed loop."""

    name = "c"

    def __init__(self, lib_path: str | Path, s: EcoSetup, time_w: float,
                 model_dir: str | Path | None = None) -> None:
        self.lib = EcoCLib(lib_path)
        if (self.lib.horizon, self.lib.num_gears) != (s.horizon, s.vehicle.num_gears):
            raise EcogearError(f"{self.lib.path}: built for a horizon of {self.lib.horizon} "
                               f"steps and {self.lib.num_gears} gears, the config has "
                               f"{s.horizon} and {s.vehicle.num_gears}")
        if model_dir is not None:
            from ..nn.manifest import read_manifest

            want = read_manifest(model_dir)["weights_sha256"]
            if self.lib.model_hash != want:
                raise EcogearError(f"{self.lib.path}: generated from another model (weights "
                                   f"{self.lib.model_hash[:12]}) than --model {model_dir} "
                                   f"({want[:12]})")
        self.time_w = float(np.float32(time_w))

    def reset(self, mission: Mission) -> None:
        # the ECU's start-up check, before the first decision
        if self.lib.integrity() != 0:
            raise EcogearError(f"{self.lib.path}: the integrity check failed (the weights in "
                               f"the image are not the generated ones)")

    def decide(self, obs: Observation) -> Decision:
        st, g, v = self.lib.step(obs.grade, obs.limit, float(np.float32(obs.speed)),
                                 float(np.float32(obs.set_speed)), self.time_w, obs.gear)
        if st < 0 or st == 3:
            raise EcogearError(f"{self.lib.path}: step returned {STATUS.get(st, st)} at point "
                               f"{obs.i} of {obs.mission.name}")
        if st == 1:  # HELD: an input out of range (the guard): the gear kept, the speed held
            return Decision(obs.speed, obs.gear)
        return Decision(v, g)
