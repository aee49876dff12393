"""Where the Jinja2 templates and the hand-written C runtime are: packaged as
ecogear._templates / ecogear._runtime in a wheel, at codegen/templates and c_runtime in a
source checkout (editable install)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

_REPO = Path(__file__).resolve().parents[2]


def _find(package: str, repo_rel: str) -> Path:
    spec = importlib.util.find_spec(package)
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    return _REPO / repo_rel


def templates_dir() -> Path:
    return _find("ecogear._templates", "codegen/templates")


def runtime_dir() -> Path:
    return _find("ecogear._runtime", "c_runtime")
