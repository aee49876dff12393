"""A sweep file (TOML) -> the cells of its grid, every one a validated Config, before any work
starts. A mistake is one line naming the file, the key, and for a bad override the cell.

    preset = "truck4"              # the base (default: default); config = "my.toml" on top
    seeds = [0, 1, 2]              # training.seed of each network (default: [0])
    cycles = ["regional", "epa65"] # evaluated on (default: the problem's validation cycle
                                   # or routes)
    baselines = ["dp", "eco-map"]  # beside the network (default: the problem's)
    previews = ["perfect"]         # the gear-only problem's previews (default: the config's)
    epochs = 30                    # override the problem's epochs
    target = "arm"                 # also generate and build the C, count its instructions

    [grid]                         # every combination is a cell
    "vehicle.mass_kg" = [18000, 40000]
    "problem.shift_cost_j" = [1000.0, 4000.0]
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import PREVIEW_MODELS, Config, load_config, read_toml, with_overrides
from ..errors import EcogearError

KEYS = ("preset", "config", "seeds", "cycles", "baselines", "previews", "epochs", "target",
        "grid")


@dataclass(frozen=True)
class Cell:
    """One point of the grid: its overrides and the config they give."""

    index: int
    overrides: dict[str, Any]
    cfg: Config

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.overrides.items()) or "base"

    @property
    def digest(self) -> str:
        return self.cfg.digest()


@dataclass(frozen=True)
class SweepSpec:
    path: Path
    cells: list[Cell]
    seeds: list[int]
    cycles: list[str]
    baselines: list[str]
    previews: list[str | None]  # None: the problem takes no preview (eco-drive)
    target: str | None


def _ints(raw: Any, where: str) -> list[int]:
    if not isinstance(raw, list) or not raw or not all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in raw):
        raise EcogearError(f"{where}: expected a non-empty list of integers >= 0, got {raw!r}")
    if len(set(raw)) != len(raw):
        raise EcogearError(f"{where}: repeated values {raw!r}")
    return list(raw)


def _names(raw: Any, where: str, known: tuple[str, ...] | None = None) -> list[str]:
    if not isinstance(raw, list) or not raw or not all(isinstance(v, str) for v in raw):
        raise EcogearError(f"{where}: expected a non-empty list of names, got {raw!r}")
    if len(set(raw)) != len(raw):
        raise EcogearError(f"{where}: repeated names {raw!r}")
    if known is not None:
        for v in raw:
            if v not in known:
                raise EcogearError(f"{where}: unknown {v!r} (known: {', '.join(known)})")
    return list(raw)


def _controllers(kind: str) -> tuple[str, ...]:
    if kind == "ecodrive":
        from ..ecodrive.names import CONTROLLERS
    else:
        from ..controllers import KNOWN as CONTROLLERS
    return tuple(c for c in CONTROLLERS if c not in ("nn", "c"))  # the sweep adds the network


def _cycles(raw: Any, where: str, folder: Path) -> list[str]:
    from ..cycles import BUNDLED

    out = []
    for i, c in enumerate(_names(raw, where)):
        path = c if c in BUNDLED else str(folder / c)
        if c not in BUNDLED and not Path(path).is_file():
            raise EcogearError(f"{where}[{i}]: {c!r} is neither a bundled cycle or route "
                               f"({', '.join(BUNDLED)}) nor a file (relative to the sweep file)")
        out.append(path)
    return out


def _grid(raw: Any, src: str) -> dict[str, list[Any]]:
    if not isinstance(raw, dict):
        raise EcogearError(f"{src}: [grid] must be a table of field = [values]")
    for key, values in raw.items():
        if key.count(".") != 1:
            raise EcogearError(f"{src}: grid.{key}: expected a field as section.name "
                               "(e.g. vehicle.mass_kg)")
        if not isinstance(values, list) or not values:
            raise EcogearError(f"{src}: grid.{key}: expected a non-empty list of values")
    return raw


def load_sweep(path: str | Path) -> SweepSpec:
    """The sweep file's cells, every override applied and validated as --config is."""
    from ..problems import of_config, with_epochs

    p = Path(path)
    src = str(p)
    raw = read_toml(p, "sweep file")
    for key in raw:
        if key not in KEYS:
            raise EcogearError(f"{src}: unknown key {key!r} (known: {', '.join(KEYS)})")
    preset = raw.get("preset", "default")
    if not isinstance(preset, str):
        raise EcogearError(f"{src}: preset: expected a name, got {preset!r}")
    config = raw.get("config")
    if config is not None and not isinstance(config, str):
        raise EcogearError(f"{src}: config: expected a path, got {config!r}")
    try:
        base = load_config(p.resolve().parent / config if config else None, preset)
    except EcogearError as e:
        raise EcogearError(f"{src}: {e}") from None
    folder = p.resolve().parent
    if config is None:  # a preset's own paths: relative to the sweep file
        base = dataclasses.replace(base, base_dir=str(folder))
    problem = of_config(base)
    if "epochs" in raw:
        epochs = raw["epochs"]
        if not isinstance(epochs, int) or isinstance(epochs, bool) or epochs <= 0:
            raise EcogearError(f"{src}: epochs: expected an integer > 0, got {epochs!r}")
        base = with_epochs(base, epochs)
    seeds = _ints(raw.get("seeds", [0]), f"{src}: seeds")
    default_cycles = (list(base.ecodrive.routes) if problem.entries_key == "routes"
                      else [base.training.validation_cycle])
    cycles = _cycles(raw.get("cycles", default_cycles), f"{src}: cycles", folder)
    baselines = _names(raw.get("baselines", list(problem.sweep_baselines)),
                       f"{src}: baselines", _controllers(problem.kind))
    if "previews" in raw and not problem.has_preview:
        raise EcogearError(f"{src}: previews: the {problem.kind} problem takes no speed "
                           "preview")
    previews: list[str | None] = (
        _names(raw.get("previews", [base.preview.model]), f"{src}: previews", PREVIEW_MODELS)
        if problem.has_preview else [None])
    target = raw.get("target")
    if target is not None:
        from ..codegen.targets import CROSS

        if target not in CROSS:
            raise EcogearError(f"{src}: target: unknown {target!r} (known: {', '.join(CROSS)})")
    grid = _grid(raw.get("grid", {}), src)
    cells = []
    for i, values in enumerate(itertools.product(*grid.values())):
        overrides = dict(zip(grid, values, strict=True))
        label = ", ".join(f"{k}={v!r}" for k, v in overrides.items())
        where = f"{src}: cell {i} ({label})"
        table: dict[str, dict[str, Any]] = {}
        for key, value in overrides.items():
            section, _, field = key.partition(".")
            table.setdefault(section, {})[field] = value
        cfg = with_overrides(base, table, where)
        if of_config(cfg).kind != problem.kind:
            raise EcogearError(f"{where}: problem.kind: every cell solves the base's problem "
                               f"({problem.kind})")
        cells.append(Cell(i, overrides, cfg))
    digests = [c.digest for c in cells]
    if len(set(digests)) != len(digests):
        raise EcogearError(f"{src}: [grid]: two cells give the same config")
    return SweepSpec(p, cells, seeds, cycles, baselines, previews, target)


def unit_digest(kind: str, **parts: Any) -> str:
    """The name a unit of work is stored under: what it computes from, hashed."""
    blob = json.dumps({"unit": kind, **parts}, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:20]
