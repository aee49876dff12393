"""Console entry points. User mistakes end in one line on stderr and a non-zero exit."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from .config import PRESETS, PREVIEW_MODELS, Config, load_config
from .errors import EcogearError


def _parser(prog: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--config", metavar="FILE", help="TOML configuration (overrides the preset)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="default",
                   help="base configuration (default: %(default)s)")
    return p


def _config(args: argparse.Namespace) -> Config:
    cfg = load_config(args.config, args.preset)
    kind = getattr(args, "problem", None)
    if kind is not None and kind != cfg.problem.kind:
        import dataclasses

        from .config import _validate

        cfg = dataclasses.replace(cfg, problem=dataclasses.replace(cfg.problem, kind=kind))
        _validate(cfg, f"--problem {kind}")
    return cfg


def _problem_arg(p: argparse.ArgumentParser) -> None:
    from .config import PROBLEM_KINDS

    p.add_argument("--problem", choices=PROBLEM_KINDS,
                   help="which MPC: gearshift (the gear over a given speed trace, the paper's) "
                        "or ecodrive (speed within a band and the gear together along "
                        "distance); overrides problem.kind of the config")


def _run(prog: str, body: Callable[[], int | None]) -> int:
    try:
        return int(body() or 0)
    except EcogearError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except OSError as e:  # the environment, not a bug: full disk, read-only folder, ...
        where = f"{e.filename}: " if e.filename else ""
        print(f"{prog}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2


def eval_main(argv: Sequence[str] | None = None) -> int:
    from .controllers import KNOWN
    from .cycles import BUNDLED
    from .ecodrive.names import CONTROLLERS as ECO_CONTROLLERS

    p = _parser("ecogear-eval", "Run controllers in closed loop over driving cycles (the "
                                "gear-only problem) or routes (--problem ecodrive).")
    p.add_argument("--cycle", action="append", metavar="NAME|FILE",
                   help="bundled cycle or route (" + ", ".join(BUNDLED) + "), a time-trace "
                        "CSV or a route along distance (VECTO .vdri or CSV with <s>,<v>): "
                        "the config's driver model drives a route; repeatable (default: "
                        "training.validation_cycle, nedc for the car; for --problem ecodrive "
                        "the routes of ecodrive.routes)")
    p.add_argument("--controller", action="append",
                   choices=tuple(dict.fromkeys((*KNOWN, *ECO_CONTROLLERS))),
                   help="repeatable (default: dp, bonmin, rule, rule-tuned, eco-map; for "
                        "--problem ecodrive: cc, pcc, dp, dp-route)")
    p.add_argument("--model", metavar="DIR", help="trained model folder (for --controller nn)")
    p.add_argument("--c-lib", metavar="PATH", help="host shared library (for --controller c)")
    p.add_argument("--gear-model", metavar="DIR",
                   help="a gear-only model of the vehicle (--problem ecodrive, for "
                        "--controller nn-gearshift: cruise control's speed, its gears)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--markdown", metavar="PATH", help="write the results table as Markdown")
    p.add_argument("--plot", metavar="DIR", help="write PNG plots into DIR")
    p.add_argument("--preview", choices=PREVIEW_MODELS,
                   help="what every controller is told about the next N steps (overrides "
                        "preview.model of the config; default: the config's, perfect)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    _problem_arg(p)
    args = p.parse_args(argv)

    def body() -> int:
        from .atomic import write_json, write_text
        from .problems import of_config

        cfg = _config(args)
        if args.plot and Path(args.plot).exists() and not Path(args.plot).is_dir():
            raise EcogearError(f"--plot: {args.plot} exists and is not a folder")
        problem = of_config(cfg)
        res = problem.evaluate(cfg, args)
        print(problem.text(res))
        if args.json:
            write_json(args.json, res)
        if args.markdown:
            write_text(args.markdown, problem.markdown(res))
        return 0

    return _run("ecogear-eval", body)


def train_main(argv: Sequence[str] | None = None) -> int:
    p = _parser("ecogear-train", "Train the soft-argmax NN optimiser on the MIMPC cost.")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="artifact folder: model.pt, model.onnx, manifest.json")
    p.add_argument("--epochs", type=int,
                   help="override the problem's epochs (training.epochs; ecodrive.epochs)")
    p.add_argument("--restarts", type=int,
                   help="override training.restarts: train this many networks from "
                        "different seeds and keep the one best in closed loop on the "
                        "training cycles (the gear-only problem)")
    p.add_argument("--resume", action="store_true",
                   help="continue from OUT/checkpoint.pt of an interrupted run")
    p.add_argument("--preview", choices=PREVIEW_MODELS,
                   help="train for this preview (overrides preview.model of the config)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _problem_arg(p)
    args = p.parse_args(argv)

    def body() -> int:
        import dataclasses
        import signal

        from .nn.artifacts import save_artifacts
        from .nn.train import TrainingInterrupted
        from .problems import of_config

        cfg = _config(args)
        if args.epochs is not None:
            if args.epochs <= 0:
                raise EcogearError(f"--epochs: must be > 0, got {args.epochs}")
            from .problems import with_epochs

            cfg = with_epochs(cfg, args.epochs)
        if args.restarts is not None:
            from .config import with_overrides

            cfg = with_overrides(cfg, {"training": {"restarts": args.restarts}}, "--restarts")
        if args.preview is not None:
            if args.preview == "recorded" and not cfg.preview.recorded_dir:
                raise EcogearError("--preview recorded: needs preview.recorded_dir in the "
                                   "config (a folder of CYCLE.csv prediction logs)")
            cfg = dataclasses.replace(
                cfg, preview=dataclasses.replace(cfg.preview, model=args.preview))
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise EcogearError(f"--out: {out} exists and is not a folder")
        checkpoint = out / "checkpoint.pt"
        if args.resume and not checkpoint.is_file():
            raise EcogearError(f"--resume: {checkpoint} not found")

        def on_term(signum: int, frame: object) -> None:
            raise KeyboardInterrupt

        problem = of_config(cfg)
        previous = signal.signal(signal.SIGTERM, on_term)  # kill: same clean stop as Ctrl-C
        try:
            result = problem.train(cfg, not args.no_progress, checkpoint, args.resume)
        except TrainingInterrupted as e:
            which = (f" of restart {e.restart + 1}/{cfg.training.restarts}"
                     if cfg.training.restarts > 1 else "")
            print(f"ecogear-train: interrupted; {e.epoch} of {cfg.training.epochs} epochs"
                  f"{which} are in {e.path or checkpoint}, continue with --resume",
                  file=sys.stderr)
            return 130
        finally:
            signal.signal(signal.SIGTERM, previous)
        manifest = save_artifacts(out, result.net, cfg, result.metrics,
                                  problem.manifest_section(cfg, result.metrics))
        checkpoint.unlink(missing_ok=True)
        m = result.metrics
        print(problem.summary(m))
        f = m["motor_fit"]
        print(f"motor polynomial fit to {cfg.motor.map_csv or 'the loss-model map'}: RMS "
              f"{f['rms_error_w']:.0f} W ({100 * f['rms_rel_error']:.2f} % of RMS power), worst "
              f"{f['max_error_w']:.0f} W at {f['worst_torque_nm']:.0f} N*m, "
              f"{f['worst_speed_rpm']:.0f} rpm")
        print(f"wrote {out}/model.pt, model.onnx, manifest.json "
              f"(weights {manifest['weights_sha256'][:12]})")
        return 0

    return _run("ecogear-train", body)


def codegen_main(argv: Sequence[str] | None = None) -> int:
    from .codegen.generate import FORMATS
    from .codegen.targets import TARGETS

    p = argparse.ArgumentParser(
        prog="ecogear-codegen",
        description="Generate the C controller: the network from model.onnx (--controller nn) "
                    "or the exact DP MPC from a config (--controller dp).")
    p.add_argument("--controller", choices=("nn", "dp"), default="nn",
                   help="nn: the trained network (needs --model); dp: the exact MPC (needs no "
                        "model: --config/--preset)")
    p.add_argument("--model", metavar="DIR", help="folder from ecogear-train (--controller nn)")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (--controller dp)")
    p.add_argument("--preset", choices=sorted(PRESETS),
                   help="base configuration (--controller dp; default: default)")
    p.add_argument("--target", choices=(*TARGETS, *FORMATS), default="arm",
                   help="what --build builds for: " + "; ".join(
                       f"{t.name}: {t.description}" for t in TARGETS.values())
                   + "; fmu: the host build plus OUT/PREFIX.fmu, an FMI 2.0 co-simulation FMU "
                     "for simulation tools (an output format, not a target)")
    p.add_argument("--out", metavar="OUT", required=True, help="output folder (replaced)")
    p.add_argument("--prefix", help="C symbol prefix (default: codegen.prefix of the config)")
    p.add_argument("--build", action="store_true", help="configure and build with CMake")
    p.add_argument("--calibration", action="store_true",
                   help="run-time calibration: the routine reads its shift margin (the DP: "
                        "shift cost and dwell; eco-drive: also the speed band) and the input "
                        "guard's limits from PREFIX_calibration at every call (a section a "
                        "calibration tool can write) instead of constants")
    p.add_argument("--a2l", action="store_true",
                   help="also write OUT/PREFIX.a2l (ASAM MCD-2 MC 1.7) for the target build's "
                        "ECU task: its measurement and, with --calibration, the calibration "
                        "(needs --build; addresses from the linked ELF)")
    p.add_argument("--autosar", action="store_true",
                   help="also write OUT/autosar/: the routine as an AUTOSAR Classic software "
                        "component (PREFIX_swc.arxml, AUTOSAR 4.3.0, checked in strict mode), "
                        "its runnable PREFIX_swc.c and a test RTE that builds and tests it")
    args = p.parse_args(argv)
    if args.controller == "nn" and args.model is None:
        p.error("--controller nn needs --model DIR")
    if args.controller == "nn" and (args.config or args.preset):
        p.error("--config/--preset: the network's config is its manifest's (--controller nn)")
    if args.controller == "dp" and args.model is not None:
        p.error("--model: the DP needs no model, only a config (--controller dp)")

    def body() -> int:
        import shlex

        from .codegen.generate import generate

        command = shlex.join(["ecogear-codegen", *(argv if argv is not None else sys.argv[1:])])
        cfg = load_config(args.config, args.preset or "default") \
            if args.controller == "dp" else None
        # an output format is written over the host build
        fmt = (args.target,) if args.target in FORMATS else ()
        res = generate(Path(args.model) if args.model else None, Path(args.out),
                       "host" if fmt else args.target, args.prefix, args.build, command,
                       controller=args.controller, cfg=cfg,
                       formats=fmt + (("a2l",) if args.a2l else ())
                       + (("autosar",) if args.autosar else ()),
                       calibration=args.calibration)
        state = "unchanged (inputs hash match)" if res["unchanged"] else "written"
        what = "DP MPC" if args.controller == "dp" else "network"
        print(f"{args.out}: {res['prefix']} controller ({what}) for {args.target}, {state}"
              + (", built in build/" if args.build else ""))
        return 0

    return _run("ecogear-codegen", body)


def bench_main(argv: Sequence[str] | None = None) -> int:
    from .codegen.targets import CROSS

    p = argparse.ArgumentParser(
        prog="ecogear-bench",
        description="Per-call cost of the generated C, network and DP MPC (host timing, "
                    "instruction counts on each cross target), ctypes, ONNX Runtime, PyTorch, "
                    "the Python DP and Bonmin, in one run.")
    p.add_argument("--model", metavar="DIR", required=True, help="folder from ecogear-train")
    p.add_argument("--config", metavar="FILE",
                   help="TOML configuration the model must belong to (default: its manifest's)")
    p.add_argument("--preset", choices=sorted(PRESETS),
                   help="base configuration the model must belong to (with or without --config)")
    p.add_argument("--windows", action="append", metavar="NAME|CSV",
                   help="cycle the benchmark windows come from; repeatable (default: nedc, "
                        "wltc3b, udds)")
    p.add_argument("--target", action="append", metavar="NAME",
                   help="cross target to measure both routines on; repeatable (default: "
                        "every cross target: " + ", ".join(CROSS) + ")")
    p.add_argument("--work", metavar="DIR",
                   help="where the builds go (default: a temporary folder)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--markdown", metavar="PATH", help="write the table as Markdown")
    p.add_argument("--baseline", metavar="FILE",
                   help="fail (exit 1, a line per figure) if a routine's maximum instructions "
                        "over every window moved by more than the file's tolerance (2 %%) or "
                        "its stack exceeds its budget (benchmarks/baseline.json; gear-only)")
    p.add_argument("--write-baseline", metavar="FILE",
                   help="write this run's maxima and stacks as a baseline (a deliberate "
                        "change: commit it with the reason)")
    args = p.parse_args(argv)

    def body() -> int:
        import tempfile

        from .atomic import write_json, write_text
        from .nn.manifest import read_manifest

        model = Path(args.model)
        if args.work and Path(args.work).exists() and not Path(args.work).is_dir():
            raise EcogearError(f"--work: {args.work} exists and is not a folder")
        manifest = read_manifest(model)  # a damaged folder fails before torch is imported
        from .problems import of_manifest

        problem = of_manifest(manifest)
        run_bench, format_bench = problem.bench, problem.bench_table
        if (args.baseline or args.write_baseline) and problem.kind != "gearshift":
            raise EcogearError("--baseline, --write-baseline: only for a gear-only model (the "
                               "eco-drive routine's counts are on its benchmark page)")
        if args.baseline:
            from .bench.gate import read_baseline

            baseline = read_baseline(Path(args.baseline))  # a bad file fails before the run

        def log(msg: str) -> None:
            print(f"== {msg}", flush=True)

        cfg = (load_config(args.config, args.preset or "default")
               if args.config or args.preset else None)
        for t in args.target or ():
            if t not in CROSS:
                raise EcogearError(f"--target: {t!r} is not a cross target (one of "
                                   f"{', '.join(CROSS)})")
        opts = {"windows": args.windows, "cfg": cfg,
                "targets": tuple(dict.fromkeys(args.target or CROSS))}
        if args.work:
            res = run_bench(model, Path(args.work), log, **opts)
        else:
            with tempfile.TemporaryDirectory(prefix="ecogear-bench.") as tmp:
                res = run_bench(model, Path(tmp), log, **opts)
        print(format_bench(res))
        if args.json:
            write_json(args.json, res)
        if args.markdown:
            write_text(args.markdown, format_bench(res, markdown=True))
        if args.write_baseline:
            from .bench.gate import baseline_of

            write_json(args.write_baseline, baseline_of(res, manifest))
        if args.baseline:
            from .bench.gate import violations

            bad = violations(res, manifest, baseline, args.baseline)
            for line in bad:
                print(f"ecogear-bench: {line}", file=sys.stderr)
            if bad:
                return 1
            print(f"ecogear-bench: within {args.baseline} (every maximum within "
                  f"{baseline['tolerance_pct']:g} %, every stack within its budget)")
        return 0

    return _run("ecogear-bench", body)


def sweep_main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="ecogear-sweep",
        description="Train and evaluate a family of variants (a grid of config overrides x "
                    "seeds x previews) on Ray: one task per training, one per evaluation. "
                    "Resumable: each unit is stored under its digest in OUT.")
    p.add_argument("sweep", metavar="SWEEP.toml", help="the sweep file (docs/sweeps.md)")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="the sweep's folder: models, evaluations, results.csv, summary.md")
    p.add_argument("--address", metavar="HOST:PORT",
                   help="a running Ray cluster (ray start --head); default: a local Ray on "
                        "this machine's cores")
    p.add_argument("--num-cpus", type=int, metavar="N",
                   help="cores of the local Ray (default: all; 1 runs the units one after "
                        "another)")
    p.add_argument("--no-progress", action="store_true",
                   help="a line per finished unit instead of a progress bar")
    args = p.parse_args(argv)

    def body() -> int:
        import fcntl
        import time

        from .atomic import write_text
        from .sweep import engine, report
        from .sweep.spec import load_sweep

        if args.num_cpus is not None and args.num_cpus <= 0:
            raise EcogearError(f"--num-cpus: must be > 0, got {args.num_cpus}")
        if args.address and args.num_cpus:
            raise EcogearError("--num-cpus: only for a local Ray (the cluster has its own)")
        spec = load_sweep(args.sweep)  # every cell validated before any work
        if args.address:
            engine.check_address(args.address)
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise EcogearError(f"--out: {out} exists and is not a folder")
        out.mkdir(parents=True, exist_ok=True)
        with open(out / ".lock", "w") as lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise EcogearError(f"--out: {out} is in use by another ecogear-sweep") from None
            todo = engine.plan(spec, out)
            ran = sum(not u.done for u in todo)
            t0 = time.monotonic()
            engine.run(todo, args.address, args.num_cpus,
                       engine.stderr_progress(ran, not args.no_progress and sys.stderr.isatty()))
            seconds = time.monotonic() - t0
            table = report.rows(spec, todo)
            report.write_csv(out / "results.csv", table)
            report.plots(out, table)
            text = report.summary(spec, table, seconds, ran, len(todo))
            write_text(out / "summary.md", text)
        print(text)
        failed = [u for u in todo if not (u.result or {}).get("ok")]
        print(f"ecogear-sweep: {len(todo)} units ({ran} run now, {len(failed)} failed) in "
              f"{seconds:.1f} s; {out}/results.csv, summary.md, saving.png, gap.png")
        return 1 if failed else 0

    return _run("ecogear-sweep", body)
