"""ctypes binding of a generated host controller (argtypes/restype declared for every call),
and a closed-loop Controller that runs the C."""

from __future__ import annotations

import ctypes
import json
from pathlib import Path

import numpy as np

from .errors import EcogearError
from .preview import Preview
from .problem import Window

STATUS = {0: "OK", 1: "HELD", 2: "SHIELDED", -1: "ERR_ARG", -2: "ERR_INTEGRITY"}
HELD = 1


class CLib:
    def __init__(self, path: str | Path, prefix: str | None = None) -> None:
        path = Path(path)
        if not path.is_file():
            raise EcogearError(f"{path}: shared library not found")
        prefix = prefix or path.name.removeprefix("lib").removesuffix("_controller.so")
        try:
            # RTLD_LOCAL and a fresh handle per path: two controllers never share symbols.
            self.lib = ctypes.CDLL(str(path.resolve()), mode=ctypes.RTLD_LOCAL)
            step = getattr(self.lib, f"{prefix}_step_graded")
            plan = getattr(self.lib, f"{prefix}_plan_graded")
            model_hash = getattr(self.lib, f"{prefix}_model_hash")
            preview = getattr(self.lib, f"{prefix}_preview")
            dims = getattr(self.lib, f"{prefix}_dims")
        except (OSError, AttributeError) as e:
            raise EcogearError(f"{path}: not an ecogear controller ({e})") from None
        fp = ctypes.POINTER(ctypes.c_float)
        step.argtypes = [fp, fp, fp, ctypes.c_int32, ctypes.POINTER(ctypes.c_int32)]
        step.restype = ctypes.c_int
        plan.argtypes = [fp, fp, fp, ctypes.c_int32, fp]
        plan.restype = ctypes.c_int
        for f in (model_hash, preview):
            f.argtypes = []
            f.restype = ctypes.c_char_p
        dims.argtypes = [ctypes.POINTER(ctypes.c_int32)]
        dims.restype = None
        d = (ctypes.c_int32 * 3)()
        dims(d)
        self.horizon, self.num_gears, self.num_inputs = int(d[0]), int(d[1]), int(d[2])
        self._step, self._plan = step, plan
        self.model_hash = model_hash().decode()
        self.preview = json.loads(preview().decode())
        self.path = path
        # Only in a DP routine: the DP itself, with the held steps for a minimum dwell.
        self._dp_solve = getattr(self.lib, f"{prefix}_dp_solve", None)
        if self._dp_solve is not None:
            self._dp_solve.argtypes = [fp, fp, fp, ctypes.c_int32, ctypes.c_int32,
                                       ctypes.POINTER(ctypes.c_int32),
                                       ctypes.POINTER(ctypes.c_double)]
            self._dp_solve.restype = ctypes.c_int
        # Only for a measured-signals preview: the routine's own predictor.
        self._predict = getattr(self.lib, f"{prefix}_predict", None)
        self._step_measured = getattr(self.lib, f"{prefix}_step_measured", None)
        if self._predict is not None and self._step_measured is not None:
            self._predict.argtypes = [ctypes.c_float, ctypes.c_float, fp, fp]
            self._predict.restype = ctypes.c_int
            self._step_measured.argtypes = [ctypes.c_float, ctypes.c_float, fp, ctypes.c_int32,
                                            ctypes.POINTER(ctypes.c_int32)]
            self._step_measured.restype = ctypes.c_int

    @property
    def is_dp(self) -> bool:
        """The exact MPC routine (ecogear-codegen --controller dp), not a network."""
        return self._dp_solve is not None

    def dp_solve(self, speed: np.ndarray, accel: np.ndarray, gear: int, held_steps: int,
                 grade: np.ndarray | None = None) -> tuple[int, np.ndarray, float]:
        """(status, plan, objective J) of PREFIX_dp_solve."""
        s, a, g = self._f32(speed), self._f32(accel), self._grade(grade)
        plan = np.full(self.horizon, -1, np.int32)
        obj = ctypes.c_double(float("nan"))
        fp = ctypes.POINTER(ctypes.c_float)
        st = self._dp_solve(s.ctypes.data_as(fp), a.ctypes.data_as(fp), g.ctypes.data_as(fp),
                            gear, held_steps, plan.ctypes.data_as(ctypes.POINTER(ctypes.c_int32)),
                            ctypes.byref(obj))
        return int(st), plan, float(obj.value)

    @property
    def has_predictor(self) -> bool:
        return self._step_measured is not None

    def _f32(self, a: np.ndarray) -> np.ndarray:
        """A float32 copy of a window, checked to be the routine's horizon long (the C reads
        exactly that many values through the pointer)."""
        out = np.ascontiguousarray(a, dtype=np.float32)
        if out.shape != (self.horizon,):
            raise EcogearError(f"{self.path}: expects windows of {self.horizon} steps, got "
                               f"shape {list(out.shape)}")
        return out

    def _grade(self, grade: np.ndarray | None) -> np.ndarray:
        return np.zeros(self.horizon, np.float32) if grade is None else self._f32(grade)

    def step(self, speed: np.ndarray, accel: np.ndarray, gear: int,
             grade: np.ndarray | None = None) -> tuple[int, int]:
        """(status, next gear) of PREFIX_step_graded (grade None: a flat road)."""
        s, a, g = self._f32(speed), self._f32(accel), self._grade(grade)
        out = ctypes.c_int32(-99)
        fp = ctypes.POINTER(ctypes.c_float)
        st = self._step(s.ctypes.data_as(fp), a.ctypes.data_as(fp), g.ctypes.data_as(fp), gear,
                        ctypes.byref(out))
        return int(st), int(out.value)

    def predict(self, speed_now: float, accel_last: float) -> tuple[int, np.ndarray, np.ndarray]:
        """(status, speed, accel) of the routine's predictor."""
        s, a = np.zeros(self.horizon, np.float32), np.zeros(self.horizon, np.float32)
        fp = ctypes.POINTER(ctypes.c_float)
        st = self._predict(speed_now, accel_last, s.ctypes.data_as(fp), a.ctypes.data_as(fp))
        return int(st), s, a

    def step_measured(self, speed_now: float, accel_last: float, gear: int,
                      grade: np.ndarray | None = None) -> tuple[int, int]:
        g = self._grade(grade)
        out = ctypes.c_int32(-99)
        st = self._step_measured(speed_now, accel_last,
                                 g.ctypes.data_as(ctypes.POINTER(ctypes.c_float)), gear,
                                 ctypes.byref(out))
        return int(st), int(out.value)

    def plan(self, speed: np.ndarray, accel: np.ndarray, gear: int,
             grade: np.ndarray | None = None) -> tuple[int, np.ndarray]:
        s, a, gr = self._f32(speed), self._f32(accel), self._grade(grade)
        n, g = self.horizon, self.num_gears
        scores = np.zeros(n * g, np.float32)
        fp = ctypes.POINTER(ctypes.c_float)
        st = self._plan(s.ctypes.data_as(fp), a.ctypes.data_as(fp), gr.ctypes.data_as(fp), gear,
                        scores.ctypes.data_as(fp))
        return int(st), scores.reshape(n, g)


class CController:
    """The generated routine in closed loop. When the run's preview is the measured-signals
    preview the routine was generated for, it gets only the measured signals and predicts
    the window itself (PREFIX_step_measured); otherwise it is passed the run's window."""

    name = "c"

    def __init__(self, lib_path: str | Path, preview: Preview | None = None) -> None:
        self.lib = CLib(lib_path)
        self.measured = (preview is not None and preview.measured and self.lib.has_predictor
                         and self.lib.preview == preview.describe())

    def decide(self, window: Window, gear: int, held_steps: int) -> int:
        if self.lib.is_dp:  # the DP honours the dwell: the held steps go to PREFIX_dp_solve
            speed, accel = window.speed_mps, window.accel_mps2
            st = 0
            if self.measured:  # the routine's own predictor first
                st, speed, accel = self.lib.predict(window.speed_now, window.accel_last)
            if st == 0:
                st, plan, _ = self.lib.dp_solve(speed, accel, gear, held_steps, window.grade)
            g = int(plan[0]) if st == 0 else gear
        elif self.measured:
            st, g = self.lib.step_measured(window.speed_now, window.accel_last, gear,
                                           window.grade)
        else:
            st, g = self.lib.step(window.speed_mps, window.accel_mps2, gear, window.grade)
        if st < 0:
            raise EcogearError(f"{self.lib.path}: step returned {STATUS.get(st, st)}")
        if st == HELD:  # an input out of range: the current gear is kept, by every entry point
            return gear
        return g
