"""What happens to the rendered files: the reuse stamp (a hash of every input, checked before
anything is rendered), the atomic swap into OUT (the previous OUT comes back if anything
fails), the CMake build for a target and the output formats written over the build (the
FMU)."""

from __future__ import annotations

import hashlib
import json
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from .. import __version__
from ..atomic import umask
from ..cycles import BUNDLED
from ..errors import EcogearError
from ..resources import runtime_dir, templates_dir
from .targets import TARGETS

STAMP = ".ecogear-codegen.json"  # OUT's reuse stamp


def inputs_digest(manifest: dict, prefix: str, bench_cycles: Sequence[str] = BUNDLED) -> str:
    """SHA-256 of everything the generated files depend on: the manifest (weights, config,
    preview, margin, file hashes), the prefix, the ecogear version, the generator's own code
    (the whole package: the golden vectors come from its physics and controllers), the
    templates, C runtime and bundled cycles (golden and benchmark windows) as shipped, and
    any user cycle the benchmark windows come from."""
    from importlib import resources

    h = hashlib.sha256()
    package = Path(str(resources.files("ecogear")))
    for f in sorted(package.rglob("*.py")):
        h.update(f.relative_to(package).as_posix().encode() + b"\0" + f.read_bytes())
    for c in bench_cycles:
        h.update(c.encode() + b"\0")
        if c not in BUNDLED:
            h.update(Path(c).read_bytes())
    h.update(json.dumps({"manifest": manifest, "prefix": prefix, "version": __version__},
                        sort_keys=True).encode())
    data = Path(str(resources.files("ecogear") / "data"))
    for folder in (templates_dir(), runtime_dir(), data):
        for f in sorted(folder.rglob("*")):
            if f.is_file() and not f.name.endswith((".py", ".pyc")):
                h.update(f.relative_to(folder).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def _run(cmd: list[str]) -> None:
    try:
        r = subprocess.run(cmd, capture_output=True, text=True)
    except FileNotFoundError:
        raise EcogearError(f"{cmd[0]}: not installed (see README set-up)") from None
    if r.returncode != 0:
        tail = (r.stdout + r.stderr).strip().splitlines()[-15:]
        sys.stderr.write("\n".join(tail) + "\n")
        raise EcogearError(f"build failed: {shlex.join(cmd)}")


def build(out: Path, target: str, configured: bool = False) -> None:
    """CMake's build of OUT for `target`; configured: OUT/build was configured for it before
    (its CMakeCache.txt is there), so the build step alone."""
    bdir = out / "build"
    if not (configured and (bdir / "CMakeCache.txt").is_file()):
        cmd = ["cmake", "-S", str(out), "-B", str(bdir), "-DCMAKE_BUILD_TYPE=Release"]
        t = TARGETS[target]
        if t.cross:
            cmd.append(f"-DCMAKE_TOOLCHAIN_FILE={(out / 'cmake' / t.toolchain).resolve()}")
        _run(cmd)
    _run(["cmake", "--build", str(bdir), "-j", "2"])


def previous_stamp(out: Path) -> dict | None:
    """OUT's reuse stamp, if it has a readable one."""
    try:
        stamp = json.loads((out / STAMP).read_text())
    except (json.JSONDecodeError, OSError, UnicodeDecodeError):
        return None
    return stamp if isinstance(stamp, dict) else None


def same_request(previous: dict | None, key: dict) -> bool:
    """Whether a stamp answers this request: the key's fields (the inputs' digest, the
    prefix, the target, the output formats and the calibration) all equal. A stamp leaves
    out formats and calibration when there are none."""
    if previous is None:
        return False
    have = {"formats": [], "calibration": False, **previous}
    return all(have.get(k) == v for k, v in key.items())


def reuse(out: Path, stamp: dict, target: str, do_build: bool,
          formats: Sequence[str] = ()) -> None:
    """OUT as it is (its stamp answers the request): only built again (CMake's incremental
    build, which configures again by itself if a CMakeLists.txt changed) and each output
    format written over it."""
    if do_build:
        build(out, target, configured=True)
        package(out, formats, stamp["prefix"], True)


def write(out: Path, files: dict[str, str], stamp: dict, target: str, do_build: bool,
          formats: Sequence[str] = ()) -> None:
    """The rendered files into OUT, atomically, built for `target` if asked, and each output
    format written over them (`fmu`)."""
    parent = out.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    except OSError as e:
        raise EcogearError(f"{out}: cannot write: {e.strerror}") from None
    tmp.chmod(0o777 & ~umask())  # mkdtemp makes 0700; OUT gets the usual mode
    backup = None
    swapped = False
    try:
        try:
            for rel, text in files.items():
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                (tmp / rel).write_text(text, encoding="utf-8")
            (tmp / STAMP).write_text(json.dumps(stamp), encoding="utf-8")
        except OSError as e:
            raise EcogearError(f"{out}: cannot write the generated files: {e.strerror}") from None
        if out.exists():
            backup = parent / f".{out.name}.old"
            shutil.rmtree(backup, ignore_errors=True)
            out.rename(backup)
        tmp.rename(out)
        swapped = True
        if do_build:
            build(out, target)
        package(out, formats, stamp["prefix"], do_build)
    except BaseException:
        if swapped:
            shutil.rmtree(out, ignore_errors=True)
        if backup is not None and backup.exists():
            backup.rename(out)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if backup is not None:
        shutil.rmtree(backup, ignore_errors=True)


def package(out: Path, formats: Sequence[str], prefix: str, with_binary: bool) -> None:
    """Each output format over the generated files (and the build, if there is one)."""
    for fmt in formats:
        if fmt == "autosar":  # rendered with the sources: checked before OUT is kept
            from .autosar import check_arxml

            check_arxml(out, prefix)
            continue
        if fmt == "a2l":
            from .a2l import write_a2l

            write_a2l(out, prefix)
            continue
        from .fmu import package_fmu

        assert fmt == "fmu", fmt
        package_fmu(out, prefix, with_binary)
