"""NN vs DP cost per cross target for 2, 3 and 4 gears: the README's table.

    python3 scripts/gears_table.py [WORK]

Instruction counts and bytes depend on the sizes, not on the training, so each network is
trained for one epoch only (for 3 and 4 gears with the ratios below). Per routine and target:
median and max executed instructions inside PREFIX_step over the 255 benchmark windows
(qemu, the exec log filtered to the controller), .text+.rodata and the worst-case stack."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from ecogear.bench import native
from ecogear.codegen.generate import generate
from ecogear.codegen.targets import CROSS
from ecogear.config import load_config
from ecogear.cli import train_main

RATIOS = {2: None, 3: "[4.2, 2.5, 1.6]", 4: "[4.2, 2.8, 1.9, 1.3]"}


def main(work: Path) -> None:
    rows = []
    for g, ratios in RATIOS.items():
        cfg_file = work / f"g{g}.toml"
        cfg_file.write_text(f"[vehicle]\ngear_ratios = {ratios}\n" if ratios else "")
        model = work / f"model_g{g}"
        if not (model / "manifest.json").is_file():
            assert train_main(["--config", str(cfg_file), "--out", str(model), "--epochs", "1",
                               "--no-progress"]) == 0
        cfg = load_config(str(cfg_file))
        for target in CROSS:
            for controller in ("nn", "dp"):
                out = work / f"{controller}_g{g}_{target}"
                generate(model if controller == "nn" else None, out, target, None, True,
                         "scripts/gears_table.py", controller=controller, cfg=cfg)
                b = out / "build"
                lib = b / "libecogear_controller.a"
                counts = native.qemu_per_window(b / "ecogear_bench", lib, "ecogear", 255, target)
                sec = native.sections(lib, target)
                stack = native.max_stack(b, "ecogear")["step_path_bytes"]
                rows.append((g, target, controller, float(np.median(counts)), int(counts.max()),
                             sec["text"] + sec["rodata"], stack))
                print(rows[-1], flush=True)
    print("\n| gears | target | routine | instructions per call (median / max) "
          "| .text+.rodata B | stack B |\n|---|---|---|---|---|---|")
    for g, target, controller, med, mx, size, stack in rows:
        name = "network" if controller == "nn" else "DP"
        print(f"| {g} | {target} | {name} | {med:,.0f} / {mx:,} | {size:,} | {stack:,} |")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(Path(sys.argv[1]))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp))
