"""A problem is a plug-in, the pipeline is one. Each MPC the network can learn supplies the
same few things -- its trainer (on its own relaxed MPC cost), its manifest section (what the
controller around the network needs), its generated C routine, and its closed-loop
evaluation -- and training, export, code generation and evaluation call them through this
registry, never testing which problem they have. The gear-only problem of the paper
(gearshift) is the first such plug-in, predictive cruise with predictive shifting
(ecodrive) the second."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import import_module
from typing import Any

from ..config import Config
from ..errors import EcogearError


@dataclass(frozen=True)
class Problem:
    kind: str
    description: str
    # the config field its trainer counts epochs by (ecogear-train --epochs overrides it)
    epochs_field: tuple[str, str]
    # (cfg, show_progress, checkpoint, resume) -> a result with .net and .metrics
    train: Callable[..., Any]
    # the training metrics -> the manifest's problem-specific entries
    manifest_section: Callable[[Config, dict], dict]
    # (model_dir, prefix, command, bench_cycles, formats, calibration) -> (files, the reuse
    # stamp's part derived from the inputs: the weights' hash, the calibration's limits)
    render: Callable[..., tuple[dict[str, str], dict]]
    # (model_dir, prefix, bench_cycles) -> the stamp's inputs part (prefix, controller,
    # inputs_sha256), cheap: an unchanged generation is known before anything is rendered
    render_key: Callable[..., dict]
    # a line on what training achieved, for ecogear-train's output
    summary: Callable[[dict], str]
    # ecogear-eval: (cfg, args) -> results, and results -> Markdown / terminal text
    evaluate: Callable[..., dict]
    markdown: Callable[[dict], str]
    text: Callable[[dict], str]
    # ecogear-bench: (model_dir, work, log, options) -> results, and (results, markdown) ->
    # its table
    bench: Callable[..., dict]
    bench_table: Callable[..., str]
    # ecogear-sweep: the baselines it evaluates beside the network by default, the one whose
    # saving is its headline, the entries' field a network's gap to the exact MPC compares
    # (the eco-drive's objective at cruise control's trip time), the results' key of the
    # cycles or routes, and whether the problem takes a speed preview (training and
    # evaluation)
    sweep_baselines: tuple[str, ...] = ()
    headline: str = ""
    gap_field: str = "objective_kwh"
    entries_key: str = "cycles"
    has_preview: bool = True


_MODULES = {"gearshift": "ecogear.problems.gearshift", "ecodrive": "ecogear.problems.ecodrive"}


def problem(kind: str) -> Problem:
    if kind not in _MODULES:
        raise EcogearError(f"problem.kind: unknown problem {kind!r} (known: "
                           f"{', '.join(_MODULES)})")
    return import_module(_MODULES[kind]).PROBLEM


def of_config(cfg: Config) -> Problem:
    return problem(cfg.problem.kind)


def of_manifest(manifest: dict) -> Problem:
    """A model folder's problem (folders from before eco-drive are gear-only)."""
    return problem(manifest.get("config", {}).get("problem", {}).get("kind", "gearshift"))


def with_epochs(cfg: Config, epochs: int) -> Config:
    """cfg with its problem's epoch count replaced."""
    import dataclasses

    section, name = of_config(cfg).epochs_field
    return dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section),
                                                                    **{name: epochs})})
