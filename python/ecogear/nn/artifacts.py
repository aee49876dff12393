"""The artifact folder of a trained model: model.pt (state dict + spec + config),
model.onnx, manifest.json. Every file is written atomically and the manifest, written last,
holds the SHA-256 of the others, so a folder from an interrupted run is never accepted."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from pathlib import Path
from typing import Any

import onnx
import torch

from .. import __version__
from ..atomic import atomic_path, write_json
from ..config import Config
from ..errors import EcogearError
from .export import OPSET, folded_layers, to_onnx, weights_digest
from .model import GearNet, NetSpec

MANIFEST_FORMAT = 2  # 2: preview and controller (shift margin)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


MOTOR_MAP = "motor_map.csv"


def save_artifacts(out: Path, net: GearNet, cfg: Config, metrics: dict[str, Any]) -> dict:
    if out.exists() and not out.is_dir():
        raise EcogearError(f"--out: {out} exists and is not a folder")
    if cfg.motor.map_csv:
        # The folder carries its own copy of a user motor map, so a later stage (codegen,
        # bench) rebuilds the same vehicle from anywhere; the stored config points at it.
        src = Path(cfg.base_dir) / cfg.motor.map_csv
        with atomic_path(out / MOTOR_MAP) as tmp:
            tmp.write_bytes(src.read_bytes())
        cfg = dataclasses.replace(cfg, motor=dataclasses.replace(cfg.motor, map_csv=MOTOR_MAP),
                                  base_dir=str(out.resolve()))
    buf = io.BytesIO()
    torch.save({"state_dict": net.state_dict(), "spec": dataclasses.asdict(net.spec),
                "config": cfg.to_dict()}, buf)
    with atomic_path(out / "model.pt") as tmp:
        tmp.write_bytes(buf.getvalue())
    model = to_onnx(net)
    with atomic_path(out / "model.onnx") as tmp:
        tmp.write_bytes(model.SerializeToString())
    spec = net.spec
    files = ["model.pt", "model.onnx"] + ([MOTOR_MAP] if cfg.motor.map_csv else [])
    manifest = {
        "format": MANIFEST_FORMAT,
        "ecogear_version": __version__,
        "config": cfg.to_dict(),
        "config_sha256": cfg.digest(),
        "weights_sha256": weights_digest(folded_layers(net), spec.softargmax_k),
        "files": {name: _sha256(out / name) for name in files},
        "onnx_opset": OPSET,
        "network": dataclasses.asdict(spec),
        "input": {"name": "x", "dtype": "float32", "size": spec.num_inputs,
                  "layout": spec.input_layout()},
        # What the controller is fed, and the decision rule around the network.
        "preview": metrics["preview"],
        "controller": {"shift_margin": metrics["shift_margin"]},
        "outputs": [
            {"name": "logits", "shape": [spec.horizon, spec.num_gears],
             "meaning": "z per horizon step and gear"},
            {"name": "b", "shape": [spec.horizon, spec.num_gears],
             "meaning": "softmax(K z): relaxed binary controls"},
        ],
        "training": metrics,
    }
    write_json(out / "manifest.json", manifest)
    return manifest


def read_manifest(model_dir: str | Path, only: tuple[str, ...] | None = None) -> dict:
    """manifest.json, with the SHA-256 of every file it lists verified (of `only` those,
    when given: the code generator needs just model.onnx and a user map's copy)."""
    d = Path(model_dir)
    path = d / "manifest.json"
    if not d.is_dir():
        raise EcogearError(f"{d}: model folder not found")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise EcogearError(f"{path}: missing (incomplete or interrupted training?)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise EcogearError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        raise EcogearError(f"{path}: format: expected {MANIFEST_FORMAT}")
    for name, digest in manifest.get("files", {}).items():
        if only is not None and name not in only:
            continue
        f = d / name
        if not f.is_file():
            raise EcogearError(f"{f}: missing (listed in manifest.json)")
        if _sha256(f) != digest:
            raise EcogearError(f"{f}: SHA-256 does not match manifest.json (files.{name})")
    return manifest


def load_model(model_dir: str | Path) -> tuple[GearNet, dict]:
    manifest = read_manifest(model_dir)
    return load_net(model_dir), manifest


def load_net(model_dir: str | Path) -> GearNet:
    """model.pt of a folder whose file hashes the caller has verified (read_manifest); the
    weights must also match the manifest's weights_sha256."""
    d = Path(model_dir)
    path = d / "model.pt"
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        spec = dict(blob["spec"])
        spec["hidden"] = tuple(spec["hidden"])
        net = GearNet(NetSpec(**spec))
        net.load_state_dict(blob["state_dict"])
    except Exception as e:  # noqa: BLE001 - torch raises many types for a damaged file
        raise EcogearError(f"{path}: not a readable ecogear model "
                           f"({type(e).__name__}: {str(e).splitlines()[0][:120]})") from None
    manifest = json.loads((d / "manifest.json").read_text(encoding="utf-8"))
    digest = weights_digest(folded_layers(net), net.spec.softargmax_k)
    if digest != manifest.get("weights_sha256"):
        raise EcogearError(f"{d / 'manifest.json'}: weights_sha256 does not match the weights "
                           f"in model.pt ({digest[:12]})")
    return net.eval()


def load_onnx(model_dir: str | Path) -> tuple[onnx.ModelProto, dict]:
    """model.onnx and the manifest; model.pt is neither needed nor read."""
    manifest = read_manifest(model_dir, only=("model.onnx", MOTOR_MAP))
    path = Path(model_dir) / "model.onnx"
    try:
        model = onnx.load(str(path))
        onnx.checker.check_model(model)
    except Exception as e:  # noqa: BLE001 - onnx raises several types for a damaged file
        raise EcogearError(f"{path}: not a valid ONNX model: {str(e).splitlines()[0]}") from None
    return model, manifest


# The fields that make a model's problem: a model only runs on a config that agrees on them.
_MATCHED = {"vehicle": None, "motor": None, "problem": ("horizon", "dt_s")}


def config_mismatches(manifest: dict, cfg: Config) -> list[str]:
    """`section.field (model X, config Y)` for every field of the vehicle, the motor and the
    problem's horizon and step on which the model's config and `cfg` differ. A user motor map
    is compared by content (the model folder keeps its own copy)."""
    model_cfg, now = manifest["config"], cfg.to_dict()
    out = []
    for section, keys in _MATCHED.items():
        for key in keys or model_cfg[section]:
            a, b = model_cfg[section].get(key), now[section].get(key)
            if section == "motor" and key == "map_csv":
                if bool(a) != bool(b):
                    out.append(f"motor.map_csv (model {'a map' if a else 'none'}, config "
                               f"{b or 'none'})")
                elif a and manifest["files"].get(MOTOR_MAP) != _sha256(
                        Path(cfg.base_dir) / b):
                    out.append(f"motor.map_csv (model's copy differs from {b})")
                continue
            a, b = (list(v) if isinstance(v, list | tuple) else v for v in (a, b))
            if a != b:
                out.append(f"{section}.{key} (model {a!r}, config {b!r})")
    return out


def check_matches(model_dir: str | Path, manifest: dict, cfg: Config) -> None:
    diff = config_mismatches(manifest, cfg)
    if diff:
        raise EcogearError(f"{model_dir}: trained for another vehicle or problem than the "
                           f"config: {'; '.join(diff)}")
