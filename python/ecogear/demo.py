"""The main job (`ecogear-demo`, run by `bash scripts/main.sh`): every vehicle preset end to
end. Per vehicle: train (and a model for each study preview), generate and build the C for
the host and the Cortex-A15, run both self-tests (the ARM one under its qemu), evaluate every
controller in closed loop on the vehicle's cycles and routes, and run the preview study; then
the benchmark of the car's routines on every target, and the README's tables.

Independent trainings and evaluations run two at a time (the machine's cores; each training
is single-threaded and bit-reproducible), so the job's wall time is about half its work.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from .config import PRESETS, TRUCK_ROUTES, load_config
from .cycles import CAR_CYCLES
from .errors import EcogearError

# preset -> the cycles and routes it is evaluated on (the trucks' include routes they never
# train on)
VEHICLES = {
    "default": CAR_CYCLES,
    "truck4": (*PRESETS["truck4"]["training"]["cycles"], *TRUCK_ROUTES),
    "truck12": (*PRESETS["truck12"]["training"]["cycles"], *TRUCK_ROUTES),
}
# trained besides perfect, per vehicle (hold too for the car, as its README table has had)
STUDY_PREVIEWS = {"default": ("hold", "decay", "planner"), "truck4": ("decay", "planner"),
                  "truck12": ("decay", "planner")}
CONTROLLERS = ("dp", "bonmin", "rule", "rule-tuned", "eco-map", "nn", "c")
# the vehicles the eco-drive problem runs for (the trucks: predictive cruise is a truck
# feature), and its controllers
ECO_VEHICLES = ("truck4", "truck12")
ECO_CONTROLLERS = ("cc", "pcc", "nn-gearshift", "dp", "dp-route", "nn", "c")
ECO_FIGURES = ("epa65-return",)  # fronts and speed profiles copied into docs/ for README
BONMIN_GEARS = 2  # Bonmin on the car only: a truck's 4-12 gears make its branch-and-bound
# per window too slow for the main job (dp is the exact optimum anyway)
PREVIEW_FIGURE = "udds_preview.png"  # the planner's windows over UDDS, shown in README
WORKERS = 2


def _readme_name(kind: str, preset: str) -> str:
    """The README marker of a vehicle's table (the car's keep their historic names)."""
    return kind if preset == "default" else f"{kind}-{preset}"


def _call(fn: Callable[[list[str]], int], argv: list[str]) -> int:
    return fn(argv)


def _train(argv: list[str]) -> int:
    from .cli import train_main

    return train_main(argv)


def _eval(argv: list[str]) -> int:
    from .cli import eval_main

    return eval_main(argv)


def _study(argv: list[str]) -> int:
    """The preview study of one vehicle (argv: preset, out) into OUT/PRESET/previews.*."""
    from .atomic import write_json, write_text
    from .cli import _run
    from .study import format_study, preview_study

    preset, out = argv[0], Path(argv[1])
    root = out / preset

    def body() -> int:
        models = {k: str(v) for k, v in _models(out, preset).items()}
        study = preview_study(load_config(preset=preset), models, VEHICLES[preset], c_libs={
            "decay": str(root / "c_host_decay/build/libecogear_controller.so")})
        write_json(root / "previews.json", study)
        write_text(root / "previews.md", format_study(study))
        print(f"{preset}:\n{format_study(study)}", flush=True)
        return 0

    return _run(f"ecogear-demo ({preset} preview study)", body)


def _parallel(jobs: Sequence[tuple[Callable[[list[str]], int], list[str]]]) -> None:
    """Runs the CLI jobs two at a time; the first failure stops the main job."""
    with ProcessPoolExecutor(WORKERS, mp_context=get_context("spawn")) as pool:
        codes = list(pool.map(_call, [j[0] for j in jobs], [j[1] for j in jobs]))
    for (fn, argv), rc in zip(jobs, codes, strict=True):
        if rc:
            raise EcogearError(f"{fn.__name__[1:]} failed: {' '.join(argv)}")


def _selftest(exe: Path, target: str) -> None:
    from .codegen.targets import TARGETS

    cmd = TARGETS[target].command(str(exe))
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    except subprocess.TimeoutExpired:
        raise EcogearError(f"{target} self-test: no exit after 600 s: {' '.join(cmd)}") \
            from None
    print(r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr, flush=True)
    if r.returncode:
        raise EcogearError(f"{target} self-test failed: {' '.join(cmd)}")


def _models(out: Path, preset: str) -> dict[str, Path]:
    root = out / preset
    return {"perfect": root / "model",
            **{p: root / f"model_{p}" for p in STUDY_PREVIEWS[preset]}}


def run(out: Path, presets: Sequence[str], readme: Path | None,
        docs: Path | None = None) -> None:
    from .cli import bench_main, codegen_main
    from .report import splice_docs, splice_readme

    print("== train " + ", ".join(f"{p} ({', '.join(_models(out, p))})" for p in presets),
          flush=True)
    # the slowest trainings (eco-drive, then most gears) first, so the two workers finish
    # together
    by_gears = sorted(presets, key=lambda p: -len(load_config(preset=p).vehicle.gear_ratios))
    eco = [p for p in by_gears if p in ECO_VEHICLES]
    _parallel([(_train, ["--preset", preset, "--problem", "ecodrive", "--out",
                         str(out / preset / "model_eco"), "--no-progress"]) for preset in eco]
              + [(_train, ["--preset", preset, "--out", str(model), "--preview", preview,
                           "--no-progress"])
                 for preset in by_gears for preview, model in _models(out, preset).items()])

    for preset in presets:
        models = _models(out, preset)
        for target in ("host", "arm"):
            print(f"== {preset}: generate, build and self-test for {target}", flush=True)
            gen = out / preset / f"c_{target}"
            if codegen_main(["--model", str(models["perfect"]), "--target", target, "--out",
                             str(gen), "--build"]):
                raise EcogearError(f"{preset}: code generation for {target} failed")
            _selftest(gen / "build" / "ecogear_selftest", target)
        if codegen_main(["--model", str(models["decay"]), "--target", "host", "--out",
                         str(out / preset / "c_host_decay"), "--build"]):
            raise EcogearError(f"{preset}: code generation of the decay model failed")
        if preset in ECO_VEHICLES:
            for target in ("host", "arm"):
                print(f"== {preset}: the eco-drive routine for {target}", flush=True)
                gen = out / preset / f"c_eco_{target}"
                if codegen_main(["--model", str(out / preset / "model_eco"), "--target", target,
                                 "--out", str(gen), "--build"]):
                    raise EcogearError(f"{preset}: eco-drive code generation for {target} "
                                       "failed")
                _selftest(gen / "build" / "ecogear_selftest", target)

    print("== closed-loop evaluation of every vehicle", flush=True)
    jobs = []
    for preset in presets:
        root = out / preset
        gears = len(load_config(preset=preset).vehicle.gear_ratios)
        ctrls = [c for c in CONTROLLERS if c != "bonmin" or gears <= BONMIN_GEARS]
        argv = ["--preset", preset, "--no-progress", "--model", str(root / "model"),
                "--c-lib", str(root / "c_host/build/libecogear_controller.so"),
                "--json", str(root / "eval.json"), "--markdown", str(root / "eval.md"),
                "--plot", str(root / "plots")]
        for c in VEHICLES[preset]:
            argv += ["--cycle", c]
        for c in ctrls:
            argv += ["--controller", c]
        jobs.append((_eval, argv))
        if preset in ECO_VEHICLES:
            argv = ["--preset", preset, "--problem", "ecodrive", "--no-progress",
                    "--model", str(root / "model_eco"),
                    "--c-lib", str(root / "c_eco_host/build/libecogear_controller.so"),
                    "--gear-model", str(root / "model"), "--json", str(root / "ecodrive.json"),
                    "--markdown", str(root / "ecodrive.md"), "--plot", str(root / "plots_eco")]
            for c in ECO_CONTROLLERS:
                argv += ["--controller", c]
            jobs.insert(0, (_eval, argv))  # the longest first
    _parallel(jobs)

    if "default" in presets:
        print("== benchmark (the car's network and DP routine on every target)", flush=True)
        root = out / "default"
        if bench_main(["--model", str(root / "model"), "--work", str(root / "bench"),
                       "--json", str(root / "bench.json"),
                       "--markdown", str(root / "bench.md")]):
            raise EcogearError("benchmark failed")

    for preset in (p for p in presets if p in ECO_VEHICLES):
        print(f"== benchmark ({preset}'s eco-drive routine on every target)", flush=True)
        root = out / preset
        if bench_main(["--model", str(root / "model_eco"), "--work", str(root / "bench_eco"),
                       "--json", str(root / "bench_eco.json"),
                       "--markdown", str(root / "bench_eco.md")]):
            raise EcogearError(f"{preset}: eco-drive benchmark failed")

    print("== preview study of every vehicle", flush=True)
    _parallel([(_study, [preset, str(out)]) for preset in presets])

    if "default" in presets:
        _preview_figure(out / "default")
    if docs is not None:
        for preset in presets:
            root = out / preset
            splice_docs(docs, (root / "eval.md").read_text(encoding="utf-8"),
                        _readme_name("results", preset))
            splice_docs(docs, (root / "previews.md").read_text(encoding="utf-8"),
                        _readme_name("previews", preset))
            if preset in ECO_VEHICLES:
                splice_docs(docs, (root / "ecodrive.md").read_text(encoding="utf-8"),
                            f"ecodrive-{preset}")
                for route in ECO_FIGURES:
                    for kind in ("front", "speed"):
                        shutil.copyfile(root / "plots_eco" / f"{route}_{kind}.png",
                                        docs / f"ecodrive_{preset}_{route}_{kind}.png")
        if "default" in presets:
            splice_docs(docs, (out / "default/bench.md").read_text(encoding="utf-8"), "bench")
            shutil.copyfile(out / "default/plots_planner" / PREVIEW_FIGURE,
                            docs / PREVIEW_FIGURE)
        eco_bench = [p for p in ECO_VEHICLES if (out / p / "bench_eco.md").is_file()]
        if eco_bench:
            splice_docs(docs, "\n".join(f"**{p}**\n\n" + (out / p / "bench_eco.md").read_text(
                encoding="utf-8") for p in eco_bench), "ecodrive-bench")
    if readme is not None:
        from .summary import summary_table

        splice_readme(readme, summary_table(out, presets), "summary")


def _preview_figure(root: Path) -> None:
    """The predicted windows of the planner over UDDS, for README."""
    from .cycles import load_cycle
    from .preview import preview_from
    from .problem import CycleProblem
    from .report import plot_preview
    from .vehicle import Vehicle

    cfg = load_config()
    vehicle = Vehicle(cfg)
    udds = CycleProblem(load_cycle("udds", cfg.problem.dt_s), vehicle, cfg.problem.horizon,
                        preview_from(cfg, vehicle.top_speed_mps, "planner"))
    plot_preview(root / "plots_planner", udds)


def main(argv: Sequence[str] | None = None) -> int:
    from .cli import _run

    p = argparse.ArgumentParser(prog="ecogear-demo",
                                description="Run the whole pipeline for every vehicle preset "
                                            "and write a report.")
    p.add_argument("--out", metavar="DIR", default="results", help="output folder")
    p.add_argument("--vehicle", action="append", choices=tuple(VEHICLES),
                   help="a vehicle preset; repeatable (default: " + ", ".join(VEHICLES) + ")")
    p.add_argument("--readme", metavar="PATH",
                   help="splice the key-results table into this README between its markers")
    p.add_argument("--docs", metavar="DIR",
                   help="splice the result tables and figures into the manual's pages in DIR")
    args = p.parse_args(argv)
    presets = tuple(dict.fromkeys(args.vehicle or VEHICLES))

    def body() -> int:
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise EcogearError(f"--out: {out} exists and is not a folder")
        run(out, presets, Path(args.readme) if args.readme else None,
            Path(args.docs) if args.docs else None)
        return 0

    return _run("ecogear-demo", body)


if __name__ == "__main__":
    sys.exit(main())
