"""The sweep's units of work, each a plain function of what it computes from: one training,
one evaluation (the baselines of a cell, or one network beside the exact MPC), one build of
the C with its instruction count. Each stores its result under its digest in the sweep's
folder, atomically, and returns it; a unit whose result is stored is done. A user's mistake
or an infeasible variant (EcogearError) is its result too, so one bad cell does not stop
the others. The engine (ecogear.sweep.engine) runs them; nothing here knows of it."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from types import SimpleNamespace

from ..atomic import write_json
from ..config import Config, config_from_dict
from ..errors import EcogearError


def stored(path: Path) -> dict | None:
    """A unit's stored result, or None if it has none (yet)."""
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, ValueError):
        return None


def _cfg(cfg_dict: dict, base_dir: str) -> Config:
    return config_from_dict(cfg_dict, "sweep cell", base_dir)


def _limit_threads() -> None:
    """One core per unit: the engine runs as many units as there are cores."""
    import torch

    torch.set_num_threads(1)


def train_unit(cfg_dict: dict, base_dir: str, model_dir: str) -> dict:
    """Train one network into model_dir (a folder named by the unit's digest). An attempt
    killed mid-way leaves its checkpoint in model_dir.partial; the retry resumes from it
    (the same weights as an uninterrupted run)."""
    from ..nn.artifacts import save_artifacts
    from ..problems import of_config

    out = Path(model_dir)
    record = out.with_suffix(".json")
    if (done := stored(record)) is not None:
        return done
    partial = out.with_name(out.name + ".partial")
    t0 = time.monotonic()
    try:
        _limit_threads()
        cfg = _cfg(cfg_dict, base_dir)
        problem = of_config(cfg)
        partial.mkdir(parents=True, exist_ok=True)
        checkpoint = partial / "checkpoint.pt"
        result = problem.train(cfg, False, checkpoint, checkpoint.is_file())
        manifest = save_artifacts(partial, result.net, cfg, result.metrics,
                                  problem.manifest_section(cfg, result.metrics))
        checkpoint.unlink(missing_ok=True)
        if out.exists():  # an earlier attempt got this far and was killed before its record
            shutil.rmtree(out)
        os.replace(partial, out)
        res = {"ok": True, "model_dir": str(out), "weights_sha256": manifest["weights_sha256"],
               "seconds": time.monotonic() - t0, "summary": problem.summary(result.metrics)}
    except EcogearError as e:
        res = {"ok": False, "error": str(e), "seconds": time.monotonic() - t0}
    write_json(record, res)
    return res


def eval_unit(cfg_dict: dict, base_dir: str, cycles: list[str], controllers: list[str],
              preview: str | None, trained: dict | None, record: str) -> dict:
    """The closed loop of `controllers` on `cycles` (with the network of `trained`, a
    train_unit result, if given): the problem's own evaluation, as ecogear-eval runs it."""
    from ..problems import of_config

    path = Path(record)
    if (done := stored(path)) is not None:
        return done
    t0 = time.monotonic()
    if trained is not None and not trained["ok"]:
        res = {"ok": False, "error": f"no network: {trained['error']}", "seconds": 0.0}
    else:
        try:
            _limit_threads()
            cfg = _cfg(cfg_dict, base_dir)
            args = SimpleNamespace(cycle=cycles, controller=controllers, preview=preview,
                                   model=trained["model_dir"] if trained else None,
                                   c_lib=None, plot=None, no_progress=True, gear_model=None)
            res = {"ok": True, "results": of_config(cfg).evaluate(cfg, args),
                   "seconds": time.monotonic() - t0}
        except EcogearError as e:
            res = {"ok": False, "error": str(e), "seconds": time.monotonic() - t0}
    write_json(path, res)
    return res


def build_unit(cfg_dict: dict, base_dir: str, trained: dict, target: str, out_dir: str,
               record: str) -> dict:
    """The network's C generated and built for `target`, and its executed instructions per
    call of the benchmark's windows under the target's emulator (differenced counts)."""
    from ..bench.native import qemu_per_call
    from ..codegen.generate import generate

    path = Path(record)
    if (done := stored(path)) is not None:
        return done
    if not trained["ok"]:
        res = {"ok": False, "error": f"no network: {trained['error']}"}
    else:
        try:
            cfg = _cfg(cfg_dict, base_dir)
            out = Path(out_dir)
            generate(Path(trained["model_dir"]), out, target, None, True, "ecogear-sweep")
            exe = out / "build" / f"{cfg.codegen.prefix}_bench"
            res = {"ok": True, "target": target,
                   "instructions_per_call": qemu_per_call(exe, target, (16, 16 + 255))}
        except EcogearError as e:
            res = {"ok": False, "error": str(e)}
    write_json(path, res)
    return res
