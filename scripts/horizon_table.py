"""What the horizon buys on the trucks, N dt in {8, 16, 32} s: the manual's table
(docs/benchmarks.md).

    python3 scripts/horizon_table.py [WORK]

Per truck preset and horizon, over its cycles and routes (perfect preview): the exact MPC's
(dp) energy saving against eco-map, the network trained at that horizon (the preset's
recipe) as its gap to that dp and its saving against eco-map, and on the Cortex-A15 the
instructions per call of both routines (median over the 255 benchmark windows)."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from ecogear.bench import native
from ecogear.cli import train_main
from ecogear.codegen.generate import generate
from ecogear.config import load_config
from ecogear.demo import VEHICLES
from ecogear.evaluate import evaluate

HORIZONS = (8, 16, 32)


def main(work: Path) -> None:
    rows = []
    for preset in ("truck4", "truck12"):
        for n in HORIZONS:
            cfg_file = work / f"{preset}_n{n}.toml"
            cfg_file.write_text(f"[problem]\nhorizon = {n}\n")
            cfg = load_config(str(cfg_file), preset)
            model = work / f"{preset}_n{n}"
            if not (model / "manifest.json").is_file():
                assert train_main(["--preset", preset, "--config", str(cfg_file), "--out",
                                   str(model), "--no-progress"]) == 0
            res = evaluate(cfg, VEHICLES[preset], ["dp", "eco-map", "nn"], model_dir=str(model),
                           show_progress=False)
            per = res["cycles"].values()
            dp_save = np.mean([c["controllers"]["dp"]["saving_vs_eco_map_pct"] for c in per])
            nn_gap = np.mean([c["controllers"]["nn"]["gap_to_dp_pct"] for c in per])
            nn_save = np.mean([c["controllers"]["nn"]["saving_vs_eco_map_pct"] for c in per])
            counts = {}
            for controller in ("nn", "dp"):
                out = work / f"{controller}_{preset}_n{n}_arm"
                generate(model if controller == "nn" else None, out, "arm", None, True,
                         "scripts/horizon_table.py", controller=controller, cfg=cfg)
                b = out / "build"
                step = native.step_symbol("ecogear", controller == "nn"
                                          and cfg.training.use_grade)
                counts[controller] = float(np.median(native.qemu_per_window(
                    b / "ecogear_bench", b / "libecogear_controller.a", "ecogear", 255, "arm",
                    step=step)))
            rows.append((preset, n, dp_save, nn_gap, nn_save, counts["nn"], counts["dp"]))
            print(rows[-1], flush=True)
    print("\n| preset | horizon | dp saving vs eco-map % | nn gap to dp % | nn saving vs "
          "eco-map % | A15 network instructions | A15 DP instructions |\n"
          "|---|---|---|---|---|---|---|")
    for preset, n, dps, gap, nns, cn, cd in rows:
        print(f"| {preset} | {n} s | {dps:+.2f} | {gap:+.3f} | {nns:+.2f} | {cn:,.0f} | "
              f"{cd:,.0f} |")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(Path(sys.argv[1]))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp))
