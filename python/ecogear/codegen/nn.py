"""The network's routine: model.onnx + manifest.json -> the template context (weights in the
kernels' blocked layout, the shift margin folded into the biases) and the self-test's
golden logits from ONNX Runtime. It reads nothing else of the model folder (a user motor
map's copy aside), and the weights must match the manifest's hash."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnx

from ..bench.windows import sample_windows
from ..config import Config, config_from_dict
from ..errors import EcogearError
from ..nn.decision import shielded_argmax, with_margin
from ..nn.features import window_features
from ..nn.manifest import MOTOR_MAP, load_onnx, read_manifest, weights_digest
from ..nn.spec import NetSpec
from ..vehicle import Vehicle
from .calibration import cal_stamp
from .context import (
    GOLDEN_WINDOWS,
    bench_context,
    golden_grades,
    golden_problems,
    guard_rows,
    lit,
    lits,
    physics_context,
    with_prefix,
)
from .integrity import integrity_context
from .ir import Dense, GraphIR, blocked, pad, padded, read_graph
from .output import inputs_digest
from .templates import render_files

# Self-test bound on a logit: TOL_LOGIT plus what an error of TOL_HIDDEN in every last hidden
# activation can move it, ||W_out[r]||_1 * TOL_HIDDEN (a tanh output's float32 error is
# 4.2e-7; TOL_HIDDEN leaves room for the rounding of the layers before it). So a model with
# large output weights (logits of +-22 with 3 gears) cannot fail a correct build.
TOL_LOGIT = 1e-5
TOL_HIDDEN = 2e-6
TOL_MARGIN = 1e-5


def layers_context(ir: GraphIR, layout: list[dict], where: str, rows: int | None = None
                   ) -> dict:
    """The hidden layers in the kernels' blocked layout, layer 1's one-hot gear columns folded
    into one bias row per gear (the input segment named gear_onehot, wherever the layout puts
    it; the other columns keep their order), and the output layer row-major: its first `rows`
    rows (all by default; a routine that computes only the first step's outputs needs no
    more)."""
    if ir.layers[0].activation == "none" or len(ir.layers) < 2:
        raise EcogearError(f"{where}: need at least one hidden layer")
    seg = {d["name"]: d for d in layout}
    gear = seg["gear_onehot"]
    g0, g = gear["offset"], gear["size"]
    hidden: list[dict[str, Any]] = []
    for i, layer in enumerate(ir.layers[:-1]):
        w = layer.weight
        entry: dict[str, Any] = {"n_out": w.shape[0], "n_pad": padded(w.shape[0]),
                                 "act": layer.activation}
        if i == 0:
            cols = np.concatenate([w[:, :g0], w[:, g0 + g:]], axis=1)
            gear_bias = [pad(layer.bias + w[:, g0 + k]) for k in range(g)]
            entry["gear_bias_text"] = [", ".join(lit(v) for v in row) for row in gear_bias]
        else:
            cols = w
            if w.shape[1] != hidden[-1]["n_pad"]:  # previous layer padded: zero input columns
                cols = np.concatenate([w, np.zeros((w.shape[0], hidden[-1]["n_pad"] - w.shape[1]),
                                                   np.float32)], axis=1)
            entry["b_text"] = lits(pad(layer.bias))
        bw = blocked(cols)
        entry.update(n_in=cols.shape[1], w_size=bw.size, w_text=lits(bw))
        hidden.append(entry)
    full = ir.layers[-1]
    last = Dense(full.weight[:rows], full.bias[:rows], full.activation)
    last_in = hidden[-1]["n_pad"]
    w_out = np.zeros((last.weight.shape[0], last_in), np.float32)
    w_out[:, : last.weight.shape[1]] = last.weight
    return {
        "hidden": hidden, "last_in": last_in, "out_rows": len(w_out),
        "layers_desc": "x".join(str(h["n_out"]) for h in hidden) + f" {hidden[0]['act']}",
        "w_out_text": [", ".join(lit(x) for x in row) for row in w_out],
        "b_out_text": lits(last.bias),
        "tol_logit": format(TOL_LOGIT, "g"), "tol_hidden": format(TOL_HIDDEN, "g"),
        "tol_rows": ", ".join(lit(TOL_LOGIT + TOL_HIDDEN * float(np.abs(row).sum()))
                              for row in last.weight),
    }


def _context(ir: GraphIR, manifest: dict, cfg: Config, vehicle: Vehicle, model_dir: Path,
             command: str) -> dict:
    n, g = ir.horizon, ir.num_gears
    use_grade = bool(manifest["network"]["use_grade"])
    want = (3 if use_grade else 2) * n + g
    if ir.num_inputs != want:
        raise EcogearError(f"{model_dir}/model.onnx: input size {ir.num_inputs}, the manifest's "
                           f"network needs {want} ({'3' if use_grade else '2'}N+G)")
    spec = NetSpec(n, g, (), 1.0, use_grade)
    layers = layers_context(ir, spec.input_layout(), f"{model_dir}/model.onnx")
    last = ir.layers[-1]
    margin = float(manifest["controller"]["shift_margin"])
    ctx = physics_context(cfg, vehicle, manifest["preview"], n, g, manifest["weights_sha256"],
                          manifest["config_sha256"], command)
    ctx.update(layers)
    ctx.update({
        "controller": "nn", "use_grade": use_grade,
        "margin": margin, "margin_lit": lit(margin), "num_inputs": ir.num_inputs,
        "has_b_first": True,
        "b_first_text": [", ".join(lit(v) for v in with_margin(last.bias[:g], cur, margin))
                         for cur in range(g)],
        "tol_margin": format(TOL_MARGIN, "g"),
    })
    ctx.update(integrity_context(ctx))
    return ctx


def _reference_logits(model: onnx.ModelProto, x: np.ndarray) -> np.ndarray:
    """The golden logits: ONNX Runtime on model.onnx itself (one thread), so rendering reads
    nothing but model.onnx and manifest.json. C against PyTorch is tested separately."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(model.SerializeToString(), opts,
                                providers=["CPUExecutionProvider"])
    return sess.run(["logits"], {"x": x})[0]


def _golden(model: onnx.ModelProto, spec: NetSpec, vehicle: Vehicle, problems: list, n: int,
            g: int, margin: float) -> dict:
    """Golden vectors from ONNX Runtime for the self-test."""
    sp, ac, now, last = sample_windows(problems, GOLDEN_WINDOWS, 1)
    grade = golden_grades(len(sp), n)
    # Every window with every current gear, in one batch.
    gears = np.tile(np.arange(g), len(sp))
    x = window_features(np.repeat(sp, g, 0), np.repeat(ac, g, 0), gears, spec,
                        np.repeat(grade, g, 0))
    z = _reference_logits(model, x)
    allowed = vehicle.step_table(sp[:, 0].astype(np.float64), ac[:, 0].astype(np.float64),
                                 grade[:, 0].astype(np.float64)).allowed
    z0 = with_margin(z[:, 0], gears, margin)
    cases = []
    for i, gear in enumerate(gears):
        k = i // g
        top = np.sort(z0[i])
        chosen = shielded_argmax(z0[i], allowed[k])
        cases.append({
            "speed": ", ".join(lit(v) for v in sp[k]),
            "accel": ", ".join(lit(v) for v in ac[k]),
            "grade": ", ".join(lit(v) for v in grade[k]), "flat": not grade[k].any(),
            "now": lit(now[k]), "last": lit(last[k]),
            "gear": int(gear), "expect_gear": chosen,
            "expect_status": 0 if chosen == int(np.argmax(z0[i])) else 2,
            "margin": lit(top[-1] - top[-2]), "logits": ", ".join(lit(v) for v in z[i].ravel()),
        })
    return {
        "cases": cases,
        **guard_rows(n),
    }


def load_network(model_dir: Path, prefix: str | None
                 ) -> tuple[onnx.ModelProto, dict, Config, GraphIR]:
    """model.onnx, the manifest (its file hashes verified), the config it records (with
    --prefix) and the graph's IR, whose weights must match the manifest's hash."""
    model, manifest = load_onnx(model_dir)
    cfg = model_config(model_dir, manifest, prefix)
    ir = read_graph(model, f"{model_dir}/model.onnx")
    digest = weights_digest([(layer.weight, layer.bias) for layer in ir.layers],
                            ir.softargmax_k)
    if digest != manifest["weights_sha256"]:
        raise EcogearError(f"{model_dir}/manifest.json: weights_sha256 does not match the "
                           f"weights in model.onnx ({digest[:12]})")
    return model, manifest, cfg, ir


def model_config(model_dir: Path, manifest: dict, prefix: str | None) -> Config:
    """The config a model folder's manifest records, with --prefix."""
    return with_prefix(config_from_dict(manifest["config"], f"{model_dir}/manifest.json: config",
                                        model_dir), prefix)


def _key(manifest: dict, cfg: Config, bench_cycles: Sequence[str] | None) -> dict:
    p = cfg.codegen.prefix
    cycles = list(bench_cycles or [cfg.cycle_path(c) for c in cfg.codegen.windows])
    return {"prefix": p, "controller": "nn", "inputs_sha256": inputs_digest(manifest, p, cycles)}


def render_key(model_dir: Path, prefix: str | None,
               bench_cycles: Sequence[str] | None = None) -> dict:
    """The stamp's inputs part of render's generation, from the manifest alone (its files'
    hashes verified, as load_network does)."""
    manifest = read_manifest(model_dir, only=("model.onnx", MOTOR_MAP))
    return _key(manifest, model_config(model_dir, manifest, prefix), bench_cycles)


def render(model_dir: Path, prefix: str | None, command: str,
           bench_cycles: Sequence[str] | None = None, formats: Sequence[str] = (),
           calibration: bool = False) -> tuple[dict[str, str], dict]:
    """The generated files and the reuse stamp's derived part (render_key: its inputs part).
    bench_cycles: where the benchmark's windows come from (default: the bundled cycles);
    calibration: the margin and the guard's limits read at run time from PREFIX_calibration."""
    model, manifest, cfg, ir = load_network(model_dir, prefix)
    vehicle = Vehicle(cfg)
    ctx = _context(ir, manifest, cfg, vehicle, model_dir, command)
    ctx["calibration"] = calibration
    bench_cycles = list(bench_cycles or [cfg.cycle_path(c) for c in cfg.codegen.windows])
    problems, bench_problems = golden_problems(cfg, vehicle, bench_cycles)
    net = manifest["network"]
    spec = NetSpec(net["horizon"], net["num_gears"], tuple(net["hidden"]),
                   net["softargmax_k"], net["use_grade"])
    ctx.update(_golden(model, spec, vehicle, problems, ctx["N"], ctx["G"], ctx["margin"]))
    ctx.update(bench_context(bench_problems, problems))
    stamp = {"weights_sha256": ctx["weights_hash"]}
    stamp |= cal_stamp(ctx)  # the A2L's limits: narrowed, never widened
    return render_files(ctx, formats), stamp


