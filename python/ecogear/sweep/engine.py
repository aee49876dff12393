"""The sweep on Ray: every unit (ecogear.sweep.units) one Ray task, a network's evaluation
and build depending on its training's result. Local by default (a Ray instance on this
machine's cores); `address` joins a running cluster (`ray start --head`). Units whose result
is stored are not submitted again, so a second run of the same sweep does no work and never
starts Ray. A task whose worker dies is retried by Ray (max_retries); its result file is
written once, under its digest, so nothing is lost or counted twice. Every digest includes
ecogear's source (ecogear.provenance): results of other code are not reused, and a worker
whose source is not the driver's (edited during the sweep, another version on a node) does
not run its unit."""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import provenance
from ..errors import EcogearError
from . import units
from .spec import SweepSpec, unit_digest

RETRIES = 3  # attempts after a worker or node dies (Ray's own retry); user errors are results


@dataclass
class Unit:
    """One unit of work: what it is for (the cell, seed, preview), how to run it, where its
    result is stored, and the unit it needs first (a network's training)."""

    kind: str  # "train", "baselines", "network", "build"
    cell: int
    seed: int | None
    preview: str | None
    record: Path
    fn: Callable[..., dict]
    args: tuple
    needs: Unit | None = None
    result: dict | None = field(default=None, repr=False)
    source: dict[str, str] = field(default_factory=dict, repr=False)  # the driver's

    @property
    def done(self) -> bool:
        return self.record.is_file()


TRAINED = object()  # in a unit's arguments: where its training's result goes
EXACT_MPC = "dp"  # what the networks' gap is to, in either problem


def plan(spec: SweepSpec, out: Path, source: dict[str, str] | None = None) -> list[Unit]:
    """Every unit of the sweep, the trainings first; source: ecogear's source files
    (provenance.source_files(), the code now by default), in every unit's digest."""
    source = provenance.source_files() if source is None else source
    code = provenance.source_digest(source)
    todo: list[Unit] = []
    # the networks' gap is to the exact MPC, which does not depend on the seed: it runs once
    # per cell, beside the baselines (the table shows the baselines)
    against = [*spec.baselines, *([] if EXACT_MPC in spec.baselines else [EXACT_MPC])]
    for cell in spec.cells:
        for preview in spec.previews:
            c = cell.cfg if preview is None else _with_preview(cell.cfg, preview)
            key = unit_digest("baselines", config=c.digest(), cycles=spec.cycles,
                              controllers=against, source=code)
            rec = out / "evals" / f"{key}.json"
            todo.append(Unit("baselines", cell.index, None, preview, rec, units.eval_unit,
                             (c.to_dict(), c.base_dir, spec.cycles, against, preview,
                              None, str(rec))))
            for seed in spec.seeds:
                s = _with_seed(c, seed)
                sd = s.to_dict()
                mkey = unit_digest("train", config=s.digest(), source=code)
                rec = out / "models" / f"{mkey}.json"
                train = Unit("train", cell.index, seed, preview, rec, units.train_unit,
                             (sd, s.base_dir, str(out / "models" / mkey)))
                todo.append(train)
                key = unit_digest("network", model=mkey, cycles=spec.cycles)
                rec = out / "evals" / f"{key}.json"
                todo.append(Unit("network", cell.index, seed, preview, rec, units.eval_unit,
                                 (sd, s.base_dir, spec.cycles, ["nn"], preview, TRAINED,
                                  str(rec)), needs=train))
                if spec.target:
                    key = unit_digest("build", model=mkey, target=spec.target)
                    rec = out / "builds" / f"{key}.json"
                    todo.append(Unit("build", cell.index, seed, preview, rec, units.build_unit,
                                     (sd, s.base_dir, TRAINED, spec.target,
                                      str(out / "builds" / key), str(rec)), needs=train))
    order = {"train": 0, "baselines": 1, "network": 2, "build": 3}
    for u in todo:
        u.source = source
    return sorted(todo, key=lambda u: order[u.kind])


def _with_seed(cfg: Any, seed: int) -> Any:
    return dataclasses.replace(cfg, training=dataclasses.replace(cfg.training, seed=seed))


def _with_preview(cfg: Any, preview: str) -> Any:
    return dataclasses.replace(cfg, preview=dataclasses.replace(cfg.preview, model=preview))


WORKER_NICENESS = "RAY_worker_niceness"  # Ray's own name (lower case: its config key)


def _ray_env() -> None:
    """What a Ray head on this kind of machine needs, for the driver too (README): bind to
    loopback, token authentication; and for the local Ray, workers at the driver's priority
    (Ray starts them at nice 15, so beside any other work a sweep's units got a sliver of
    the CPU: the suite's Ray test took 401 s instead of 32 s beside two busy processes)."""
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    os.environ.setdefault("RAY_AUTH_MODE", "token")
    os.environ.setdefault(WORKER_NICENESS, "0")


def check_address(address: str) -> None:
    """A clear line at once if nothing listens at HOST:PORT (Ray itself retries for minutes)."""
    import socket

    if "://" in address:  # ray:// (Ray Client) and the like: Ray's own checks
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise EcogearError(f"--address {address}: expected HOST:PORT (a Ray head's GCS port)")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as e:
        raise EcogearError(f"--address {address}: no Ray cluster there ({e.strerror or e})") \
            from None


def run(todo: list[Unit], address: str | None, num_cpus: int | None,
        progress: Callable[[Unit], None]) -> None:
    """Runs the units not yet done on Ray, calling progress(unit) as each finishes; every
    unit's result is in unit.result afterwards."""
    for u in todo:
        if u.done:
            u.result = units.stored(u.record)
    pending = [u for u in todo if u.result is None]
    if not pending:
        return
    _ray_env()
    import ray

    try:
        if address:  # checked with check_address before any work (ecogear-sweep)
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                     logging_level="ERROR")
    except ConnectionError as e:
        raise EcogearError(f"--address {address}: no Ray cluster there ({e})") from None
    try:
        task = ray.remote(num_cpus=1, max_retries=RETRIES, retry_exceptions=False)(_call)
        refs: dict[int, Any] = {}
        by_ref: dict[Any, Unit] = {}
        for u in pending:
            # a training's result: its Ray reference (Ray runs the unit once it is there),
            # or the stored result of a training done before
            dep = None if u.needs is None else refs.get(id(u.needs), u.needs.result)
            # named so a cluster's tools show what runs (the worker's title: ray::ecogear-train)
            ref = task.options(name=f"ecogear-{u.kind}").remote(
                u.source, u.fn, *(dep if a is TRAINED else a for a in u.args))
            refs[id(u)] = ref
            by_ref[ref] = u
        waiting = list(by_ref)
        while waiting:
            ready, waiting = ray.wait(waiting, num_returns=1)
            for ref in ready:
                u = by_ref[ref]
                try:
                    u.result = ray.get(ref)
                except ray.exceptions.RayError as e:  # retries exhausted, or a bug in a unit
                    u.result = {"ok": False, "error": _one_line(e)}
                progress(u)
    finally:
        ray.shutdown()


def _call(source: dict[str, str], fn: Callable[..., dict], *args: Any) -> dict:
    """fn(*args) if this worker's ecogear source is the driver's; else a failed result that
    is not stored, and neither is that of a unit needing it (a later sweep runs them)."""
    for a in args:  # a training not run
        if isinstance(a, dict) and a.get("transient"):
            return a
    if diff := provenance.changed(source, provenance.source_files()):
        more = f" and {len(diff) - 1} more" if len(diff) > 1 else ""
        return {"ok": False, "transient": True,
                "error": f"ecogear's source here is not the sweep's ({diff[0]}{more} "
                         "differ): not run; run the sweep again once the code is final (on "
                         "a cluster: the same ecogear on every node)"}
    return fn(*args)


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    last = [ln for ln in text if ln.strip()][-1] if text else type(e).__name__
    return f"{type(e).__name__}: {last}"[:300]


def stderr_progress(total: int, show: bool) -> Callable[[Unit], None]:
    """A progress bar (tqdm) on a terminal, one line per finished unit otherwise."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc="sweep", unit="unit") if show else None
    count = [0]

    def report(u: Unit) -> None:
        count[0] += 1
        status = "ok" if u.result and u.result.get("ok") else "FAILED"
        what = f"{u.kind} cell {u.cell}" + (f" seed {u.seed}" if u.seed is not None else "")
        if bar is not None:
            bar.set_postfix_str(f"{what} {status}")
            bar.update(1)
        else:
            print(f"ecogear-sweep: [{count[0]}/{total}] {what}: {status}", file=sys.stderr,
                  flush=True)

    return report
