"""An eco-drive model folder (the shared artifact format, ecogear.nn.artifacts): its network,
checked against the config it is evaluated with."""

from __future__ import annotations

from pathlib import Path

from ..config import Config
from ..errors import EcogearError
from ..nn.artifacts import load_model
from ..nn.manifest import check_matches
from ..nn.model import GearNet
from .features import SPEED_OUTPUT


def check_speed_output(model_dir: str | Path, manifest: dict) -> None:
    """A model whose end-speed output is read otherwise than end_speeds reads it is refused
    (its speeds would be wrong, not off by a rounding)."""
    got = manifest.get("problem", {}).get("speed_output")
    if got != SPEED_OUTPUT:
        raise EcogearError(f"{model_dir}: manifest.json: problem.speed_output is {got!r}, this "
                           f"ecogear reads {SPEED_OUTPUT!r} (a model of an earlier ecogear): "
                           "train it again")


def load_eco_net(model_dir: str | Path, cfg: Config) -> GearNet:
    net, manifest = load_model(model_dir)
    kind = manifest["config"].get("problem", {}).get("kind", "gearshift")
    if kind != "ecodrive":
        raise EcogearError(f"{model_dir}: a {kind} model, not an eco-drive one (train it with "
                           "--problem ecodrive)")
    check_speed_output(model_dir, manifest)
    check_matches(model_dir, manifest, cfg)
    mine = manifest["config"]["ecodrive"]
    for key in ("step_m", "horizon_m"):
        if float(mine[key]) != float(getattr(cfg.ecodrive, key)):
            raise EcogearError(f"{model_dir}: trained for ecodrive.{key} = {mine[key]}, the "
                               f"config has {getattr(cfg.ecodrive, key)}")
    return net
