"""NN vs DP cost per cross target from 2 to 12 gears and at horizons 8 and 16: the manual's
table (docs/benchmarks.md).

    python3 scripts/gears_table.py [WORK]

Instruction counts and bytes depend on the sizes, not on the training, so each network is
trained for one epoch only. Up to 4 gears the car (a flat-road network, as the default
preset ships); from 6 gears the truck12 preset with the gear counts below (a grade network,
as the truck presets ship). Per routine and target: median and max executed instructions
inside the step routine over the 255 benchmark windows (qemu, the exec log filtered to the
controller), .text+.rodata and the worst-case stack."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from ecogear.bench import native
from ecogear.cli import train_main
from ecogear.codegen.generate import generate
from ecogear.codegen.targets import CROSS
from ecogear.config import load_config

# gears -> (preset, [vehicle] gear_ratios or None for the preset's own)
I_SHIFT = [14.94, 11.73, 9.04, 7.09, 5.54, 4.35, 3.44, 2.70, 2.08, 1.63, 1.27, 1.00]
SIZES = {
    2: ("default", None), 3: ("default", [4.2, 2.5, 1.6]), 4: ("default", [4.2, 2.8, 1.9, 1.3]),
    6: ("truck12", I_SHIFT[::2]), 8: ("truck12", [14.94, 9.04, 5.54, 4.35, 3.44, 2.08, 1.27, 1.0]),
    12: ("truck12", None),
}
HORIZONS = {2: (8,), 3: (8,), 4: (8,), 6: (8, 16), 8: (8, 16), 12: (8, 16)}


def main(work: Path) -> None:
    rows = []
    for g, (preset, ratios) in SIZES.items():
        for n in HORIZONS[g]:
            cfg_file = work / f"g{g}_n{n}.toml"
            body = f"[problem]\nhorizon = {n}\n"
            if ratios:
                body += f"[vehicle]\ngear_ratios = {ratios}\n"
            cfg_file.write_text(body)
            model = work / f"model_g{g}_n{n}"
            if not (model / "manifest.json").is_file():
                assert train_main(["--preset", preset, "--config", str(cfg_file), "--out",
                                   str(model), "--epochs", "1", "--no-progress"]) == 0
            cfg = load_config(str(cfg_file), preset)
            for target in CROSS:
                for controller in ("nn", "dp"):
                    out = work / f"{controller}_g{g}_n{n}_{target}"
                    generate(model if controller == "nn" else None, out, target, None, True,
                             "scripts/gears_table.py", controller=controller, cfg=cfg)
                    b = out / "build"
                    lib = b / "libecogear_controller.a"
                    grade = controller == "nn" and cfg.training.use_grade
                    step = native.step_symbol("ecogear", grade)
                    counts = native.qemu_per_window(b / "ecogear_bench", lib, "ecogear", 255,
                                                    target, step=step)
                    sec = native.sections(lib, target)
                    stack = native.max_stack(b, "ecogear", step)["step_path_bytes"]
                    rows.append((g, n, grade, target, controller, float(np.median(counts)),
                                 int(counts.max()), sec["text"] + sec["rodata"], stack))
                    print(rows[-1], flush=True)
    print("\n| gears | horizon | target | routine | instructions per call (median / max) "
          "| .text+.rodata B | stack B |\n|---|---|---|---|---|---|---|")
    for g, n, grade, target, controller, med, mx, size, stack in rows:
        name = ("network" + (" (grade)" if grade else "")) if controller == "nn" else "DP"
        print(f"| {g} | {n} | {target} | {name} | {med:,.0f} / {mx:,} | {size:,} | {stack:,} |")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(Path(sys.argv[1]))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp))
