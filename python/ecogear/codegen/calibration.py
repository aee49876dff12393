"""The run-time calibration (`--calibration`): the fields of PREFIX_cal for each controller,
one table for the C struct and its initial values, the A2L's CHARACTERISTICs and the ARXML's
parameter type."""

from __future__ import annotations

from dataclasses import dataclass

from .integrity import calibration_crc32


@dataclass(frozen=True)
class CalField:
    name: str
    ctype: str  # "float" or "int32_t"
    desc: str
    compu: str  # the A2L COMPU_METHOD
    lower: float
    # a number; DWELL: the dwell states generated; GENERATED: the value generated (a guard
    # may be narrowed, never widened beyond what the model and its physics were made for)
    upper: float | str
    key: str  # the template context's entry with the initial value


DWELL, GENERATED = "dwell", "generated"
GUARD = [CalField("top_speed_mps", "float", "the input guard: speeds within [0, this]",
                  "CM_MPS", 0, GENERATED, "top_speed"),
         CalField("max_accel_mps2", "float", "the input guard: |acceleration| at most",
                  "CM_MPS2", 0, GENERATED, "max_accel"),
         CalField("max_grade", "float", "the input guard: |grade| at most (rise over run)",
                  "CM_GRADE", 0, GENERATED, "max_grade")]
CAL_FIELDS = {
    "nn": [CalField("shift_margin", "float", "added to the logit of the current gear before "
                    "the argmax", "CM_LOGIT", -100, 100, "margin_lit"), *GUARD],
    "dp": [CalField("shift_cost_j", "float", "the DP's cost of one shift, J", "CM_J", 0, 1e7,
                    "shift_cost"),
           CalField("dwell_steps", "int32_t", "the DP's minimum dwell, steps (0 or 1: none; at "
                    "most the dwell generated)", "CM_STEPS", 0, DWELL, "dwell"), *GUARD],
}


def _number(lit: str) -> str:
    """A C literal of the context ("12.5f", "0.5", 3) as a plain number."""
    s = str(lit).rstrip("f")
    return s if "." not in s and "e" not in s else repr(float(s))


def cal_upper(ctx: dict) -> dict[str, float]:
    """Each calibration field's upper limit for the A2L (the generator's stamp keeps them)."""
    out = {}
    for f in CAL_FIELDS[ctx["controller"]]:
        if f.upper == DWELL:
            out[f.name] = float(ctx["D"])
        elif f.upper == GENERATED:
            out[f.name] = float(_number(ctx[f.key]))
        else:
            out[f.name] = float(f.upper)
    return out


def cal_context(ctx: dict) -> dict:
    """The calibration's fields with their initial values (C literals and plain numbers),
    and what the decision routines pass along: `cal_param`, the extra parameter of every
    function that reads the calibration, `cal_arg`, its argument, and `cal_own`, the
    argument that passes the routine's own PREFIX_calibration ("" without)."""
    if not ctx["calibration"]:
        return {"cal_fields": [], "cal_param": "", "cal_arg": "", "cal_own": ""}
    fields = []
    for f in CAL_FIELDS[ctx["controller"]]:
        v = ctx[f.key]
        c = str(v) if f.ctype == "int32_t" else f"{str(v).rstrip('f')}f"
        fields.append({"name": f.name, "ctype": f.ctype, "desc": f.desc, "value_c": c,
                       "value": _number(v), "float": f.ctype == "float"})
    p = ctx["prefix"]
    return {"cal_fields": fields, "cal_param": f", const volatile {p}_cal *cal",
            "cal_arg": ", cal", "cal_own": f", &{p}_calibration",
            "cal_crc32": calibration_crc32(fields)}
