"""The preview study of the main job: for each preview model, every controller is fed that
preview on the bundled cycles and measured against the exact MPC with the true future
(perfect-preview DP) and against the tuned shift schedule, which reads only the current
step and so is the same under every preview."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .config import Config
from .evaluate import evaluate, pct_above
from .solvers.rules import RuleParams

# Controller names in the study: the DP fed the preview (certainty-equivalent MPC), the
# default model (trained on perfect previews) fed it, and the model trained for it.
ROWS = (
    ("dp", "DP fed the preview (certainty-equivalent MPC)"),
    ("nn-perfect", "NN trained on perfect previews"),
    ("nn", "NN trained for this preview"),
    ("c", "generated C of that NN"),
    ("rule-tuned", "rule-tuned (reads only the current step)"),
)


def preview_study(cfg: Config, models: Mapping[str, str], cycles: Sequence[str],
                  c_libs: Mapping[str, str] | None = None,
                  show_progress: bool = False) -> dict[str, Any]:
    """models: preview model -> folder of the model trained for it ("perfect" required);
    c_libs: preview model -> host library generated from that model (optional)."""
    c_libs = c_libs or {}
    tuned: RuleParams | None = None
    out: dict[str, Any] = {}
    for preview, model_dir in models.items():
        base = evaluate(cfg, cycles, ["dp", "rule-tuned", "nn"], model_dir=models["perfect"],
                        show_progress=show_progress, preview_model=preview, tuned_rule=tuned)
        tuned = RuleParams(**base["rule_tuned_params"])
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
                # savings against the rule of the other run
                rule_kwh = ctrls["rule-tuned"]["energy_kwh"]
                v["saving_vs_rule_tuned_pct"] = -pct_above(v["energy_kwh"], rule_kwh)
                ctrls[k] = v
        out[preview] = {"preview": base["preview"], "cycles": base["cycles"]}
    return {"previews": out, "rule_tuned_params": vars(tuned) if tuned else None}


def _cell(v: float | None, fmt: str) -> str:
    return "-" if v is None else format(v, fmt)


def format_study(study: dict[str, Any]) -> str:
    """Markdown: one row per preview and controller, the gap to perfect-preview DP and the
    energy saving against rule-tuned on each cycle, and the shift counts."""
    previews = study["previews"]
    cycles = list(next(iter(previews.values()))["cycles"])
    head = (["preview", "controller"] + [f"{c} gap %" for c in cycles]
            + [f"{c} vs rule-tuned %" for c in cycles] + ["shifts " + " / ".join(cycles)])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, entry in previews.items():
        for key, label in ROWS:
            per = [entry["cycles"][c]["controllers"].get(key) for c in cycles]
            if all(p is None for p in per):
                continue
            gaps = [_cell(p and p["gap_to_perfect_dp_pct"], "+.3f") for p in per]
            save = ["0" if key == "rule-tuned" else
                    _cell(p and p.get("saving_vs_rule_tuned_pct"), "+.2f") for p in per]
            shifts = " / ".join("-" if p is None else str(p["shifts"]) for p in per)
            lines.append("| " + " | ".join([name, label, *gaps, *save, shifts]) + " |")
    return "\n".join(lines) + "\n"
