"""The preview study of the main job: for each preview model, every controller is fed that
preview on a vehicle's cycles and measured against the exact MPC with the true future
(perfect-preview DP) and against eco-map, the shift map that reads only the current step
and so is the same under every preview."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .config import Config
from .evaluate import evaluate, savings
from .solvers.ecomap import EcoMapParams
from .solvers.rules import RuleParams

# Controller names in the study: the DP fed the preview (certainty-equivalent MPC), the
# default model (trained on perfect previews) fed it, the model trained for it, and the two
# schedules, which read only the current step and so are the same under every preview.
ROWS = (
    ("dp", "DP fed the preview (certainty-equivalent MPC)"),
    ("nn-perfect", "NN trained on perfect previews"),
    ("nn", "NN trained for this preview"),
    ("c", "generated C of that NN"),
    ("eco-map", "eco-map (reads only the current step)"),
    ("rule-tuned", "rule-tuned (reads only the current step)"),
)
SCHEDULES = ("eco-map", "rule-tuned")


def preview_study(cfg: Config, models: Mapping[str, str], cycles: Sequence[str],
                  c_libs: Mapping[str, str] | None = None,
                  show_progress: bool = False) -> dict[str, Any]:
    """models: preview model -> folder of the model trained for it ("perfect" required);
    c_libs: preview model -> host library generated from that model (optional)."""
    c_libs = c_libs or {}
    rule: RuleParams | None = None
    eco: EcoMapParams | None = None
    out: dict[str, Any] = {}
    for preview, model_dir in models.items():
        base = evaluate(cfg, cycles, ["dp", *SCHEDULES, "nn"], model_dir=models["perfect"],
                        show_progress=show_progress, preview_model=preview, tuned_rule=rule,
                        tuned_eco_map=eco)
        rule = RuleParams(**base["rule_tuned_params"])
        eco = EcoMapParams(**base["eco_map_params"])
        # Under the perfect preview the model trained for it is the default model, which
        # `base` has run already.
        own = (["nn"] if preview != "perfect" else []) + (["c"] if preview in c_libs else [])
        trained = evaluate(cfg, cycles, own, model_dir=model_dir, c_lib=c_libs.get(preview),
                           show_progress=show_progress, preview_model=preview) if own else None
        for name, cyc in base["cycles"].items():
            ctrls = cyc["controllers"]
            ctrls["nn-perfect"] = ctrls.pop("nn")
            if trained is None:
                continue
            for k, v in trained["cycles"][name]["controllers"].items():
                # savings against the schedules of the other run
                for sched in SCHEDULES:
                    b = ctrls[sched]
                    v.update(savings(v["objective_kwh"], v["energy_kwh"], b["objective_kwh"],
                                     b["energy_kwh"], sched))
                ctrls[k] = v
        out[preview] = {"preview": base["preview"], "cycles": base["cycles"]}
    return {"previews": out, "rule_tuned_params": vars(rule) if rule else None,
            "eco_map_params": vars(eco) if eco else None}


def _cell(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def format_study(study: dict[str, Any]) -> str:
    """Markdown: one row per preview and controller, the gap to perfect-preview DP and the
    saving against eco-map (objective: energy + shift costs) on each cycle, and the shift
    counts."""
    previews = study["previews"]
    cycles = list(next(iter(previews.values()))["cycles"])
    head = (["preview", "controller"] + [f"{c} gap %" for c in cycles]
            + [f"{c} vs eco-map %" for c in cycles] + ["shifts " + " / ".join(cycles)])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, entry in previews.items():
        for key, label in ROWS:
            per = [entry["cycles"][c]["controllers"].get(key) for c in cycles]
            if all(p is None for p in per):
                continue
            gaps = [_cell(p and p["gap_to_perfect_dp_pct"], "+.3f") for p in per]
            save = ["0" if key == "eco-map" else
                    _cell(p and p.get("saving_vs_eco_map_pct"), "+.2f") for p in per]
            shifts = " / ".join("-" if p is None else str(p["shifts"]) for p in per)
            lines.append("| " + " | ".join([name, label, *gaps, *save, shifts]) + " |")
    return "\n".join(lines) + "\n"
