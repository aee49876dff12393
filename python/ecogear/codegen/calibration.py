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
    lower: float | str  # a number or one of the markers below
    upper: float | str
    key: str  # the template context's entry with the initial value
    # the macro the routine reads the field by (calibration.c.j2): cal->name with
    # --calibration, else `fixed` (a format string over the template context; "" defines no
    # macro: the routine then does without the field)
    macro: str = ""
    fixed: str = ""


# upper (and for a floor, lower) limits: DWELL the dwell states generated; GENERATED the
# value generated (a guard or band may be narrowed, never widened beyond what the model and
# its physics were made for); TOP_SPEED the routine's top speed
DWELL, GENERATED, TOP_SPEED = "dwell", "generated", "top speed"
TOP_SPEED_GUARD = CalField("top_speed_mps", "float", "the input guard: speeds within [0, this]",
                           "CM_MPS", 0, GENERATED, "top_speed", "CAL_TOP_SPEED",
                           "{P}_TOP_SPEED_MPS")
GRADE_GUARD = CalField("max_grade", "float", "the input guard: |grade| at most (rise over run)",
                       "CM_GRADE", 0, GENERATED, "max_grade", "CAL_MAX_GRADE", "{max_grade}f")
GUARD = [TOP_SPEED_GUARD,
         CalField("max_accel_mps2", "float", "the input guard: |acceleration| at most",
                  "CM_MPS2", 0, GENERATED, "max_accel", "CAL_MAX_ACCEL", "{P}_MAX_ACCEL_MPS2"),
         GRADE_GUARD]
MARGIN_DESC = "added to the logit of the current gear before the argmax"
CAL_FIELDS = {
    "nn": [CalField("shift_margin", "float", MARGIN_DESC, "CM_LOGIT", -100, 100, "margin_lit"),
           *GUARD],
    "dp": [CalField("shift_cost_j", "float", "the DP's cost of one shift, J", "CM_J", 0, 1e7,
                    "shift_cost"),
           CalField("dwell_steps", "int32_t", "the DP's minimum dwell, steps (0 or 1: none; at "
                    "most the dwell generated)", "CM_STEPS", 0, DWELL, "dwell"), *GUARD],
    # the eco-drive band may be narrowed (a calibration engineer's PCC tuning), never widened
    # beyond the band the network was trained on
    "ecodrive": [
        CalField("shift_margin", "float", MARGIN_DESC, "CM_LOGIT", -100, 100, "margin_zero",
                 "CAL_MARGIN"),
        CalField("over_mps", "float", "the band above the set speed, m/s (at most the trained)",
                 "CM_MPS", 0, GENERATED, "over_mps", "CAL_OVER", "{over_mps}"),
        CalField("under_mps", "float", "the band below the set speed, m/s (at most the "
                 "trained)", "CM_MPS", 0, GENERATED, "under_mps", "CAL_UNDER", "{under_mps}"),
        CalField("min_speed_mps", "float", "the band's floor and the least set speed, m/s; no "
                 "authority where the band's top is below it (at least the trained)", "CM_MPS",
                 GENERATED, TOP_SPEED, "v_min_lit", "CAL_MIN_SPEED", "{P}_MIN_SPEED_MPS"),
        TOP_SPEED_GUARD, GRADE_GUARD],
}


def _number(lit: str) -> str:
    """A C literal of the context ("12.5f", "0.5", 3) as a plain number."""
    s = str(lit).rstrip("f")
    return s if "." not in s and "e" not in s else repr(float(s))


def _limit(ctx: dict, f: CalField, limit: float | str) -> float:
    if limit == DWELL:
        return float(ctx["D"])
    if limit == GENERATED:
        return float(_number(ctx[f.key]))
    if limit == TOP_SPEED:
        return float(_number(ctx["top_speed"]))
    return float(limit)


def cal_stamp(ctx: dict) -> dict:
    """What the reuse stamp keeps of the calibration: with --calibration, that it is there
    and each field's lower and upper limits for the A2L ({"calibration": True, "cal_lower":
    {field: value}, "cal_upper": {...}}); nothing without."""
    if not ctx["calibration"]:
        return {}
    fields = CAL_FIELDS[ctx["controller"]]
    return {"calibration": True,
            "cal_lower": {f.name: _limit(ctx, f, f.lower) for f in fields},
            "cal_upper": {f.name: _limit(ctx, f, f.upper) for f in fields}}


def _macros(ctx: dict) -> list[dict]:
    """The names the routine reads its calibrated values by: cal->field with --calibration,
    else the generated constant."""
    out = []
    for f in CAL_FIELDS[ctx["controller"]]:
        if f.macro and ctx["calibration"]:
            out.append({"name": f.macro, "expr": f"(cal->{f.name})"})
        elif f.macro and f.fixed:
            out.append({"name": f.macro, "expr": f.fixed.format(**ctx)})
    return out


def cal_context(ctx: dict) -> dict:
    """The calibration's fields with their initial values (C literals and plain numbers),
    and what the decision routines pass along: `cal_param`, the extra parameter of every
    function that reads the calibration, `cal_arg`, its argument, and `cal_own`, the
    argument that passes the routine's own PREFIX_calibration ("" without)."""
    if not ctx["calibration"]:
        return {"cal_fields": [], "cal_param": "", "cal_arg": "", "cal_own": "",
                "cal_macros": _macros(ctx)}
    fields = []
    for f in CAL_FIELDS[ctx["controller"]]:
        v = ctx[f.key]
        c = str(v) if f.ctype == "int32_t" else f"{str(v).rstrip('f')}f"
        fields.append({"name": f.name, "ctype": f.ctype, "desc": f.desc, "value_c": c,
                       "value": _number(v), "float": f.ctype == "float"})
    p = ctx["prefix"]
    return {"cal_fields": fields, "cal_param": f", const volatile {p}_cal *cal",
            "cal_arg": ", cal", "cal_own": f", &{p}_calibration",
            "cal_crc32": calibration_crc32(fields), "cal_macros": _macros(ctx)}
