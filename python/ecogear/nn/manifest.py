"""A trained model folder's manifest: reading it with every file's SHA-256 verified, the
weights' digest it records, model.onnx, and whether a config is the one the model was
trained for. No torch: the code generator and evaluation of other controllers read model
folders without it."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import onnx

from ..config import Config
from ..errors import EcogearError

MANIFEST_FORMAT = 2  # 2: preview and controller (shift margin)
MOTOR_MAP = "motor_map.csv"


def sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def weights_digest(layers: list[tuple[np.ndarray, np.ndarray]], k: float) -> str:
    """The manifest's weights_sha256: the folded float32 layers (W, b) and K."""
    h = hashlib.sha256()
    for w, b in layers:
        h.update(np.ascontiguousarray(w, dtype="<f4").tobytes())
        h.update(np.ascontiguousarray(b, dtype="<f4").tobytes())
    h.update(np.float32(k).tobytes())
    return h.hexdigest()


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
        if sha256_file(f) != digest:
            raise EcogearError(f"{f}: SHA-256 does not match manifest.json (files.{name})")
    return manifest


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
                elif a and manifest["files"].get(MOTOR_MAP) != sha256_file(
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
