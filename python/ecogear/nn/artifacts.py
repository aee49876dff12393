"""The artifact folder of a trained model: model.pt (state dict + spec + config),
model.onnx, manifest.json. Every file is written atomically and the manifest, written last,
holds the SHA-256 of the others, so a folder from an interrupted run is never accepted."""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path
from typing import Any

import torch

from .. import __version__
from ..atomic import atomic_path, write_json
from ..config import Config
from ..errors import EcogearError
from ..provenance import source_digest
from .export import OPSET, folded_layers, to_onnx
from .manifest import MANIFEST_FORMAT, MOTOR_MAP, read_manifest, sha256_file, weights_digest
from .model import GearNet
from .spec import NetSpec


def save_artifacts(out: Path, net: GearNet, cfg: Config, metrics: dict[str, Any],
                   section: dict[str, Any]) -> dict:
    """The model folder; `section`: the problem's own manifest entries (what the controller
    around the network needs, and what each output means)."""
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
        "source_sha256": source_digest(),  # the code that trained it (ecogear.provenance)
        "config": cfg.to_dict(),
        "config_sha256": cfg.digest(),
        "weights_sha256": weights_digest(folded_layers(net), spec.softargmax_k),
        "files": {name: sha256_file(out / name) for name in files},
        "onnx_opset": OPSET,
        "network": dataclasses.asdict(spec),
        "input": {"name": "x", "dtype": "float32", "size": spec.num_inputs,
                  "layout": spec.input_layout()},
        **section,
        "training": metrics,
    }
    write_json(out / "manifest.json", manifest)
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
        net = GearNet(NetSpec.from_dict(blob["spec"]))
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


