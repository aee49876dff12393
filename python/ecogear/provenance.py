"""Which code a result came from: digests of ecogear's own source (the Python package, the
Jinja2 templates and the C runtime), root by root, so that the same code has the same digest
in a source checkout and in a wheel (where the templates and runtime sit inside the package).
A sweep keys its stored results by it and refuses a unit run on other code; a model's
manifest records it."""

from __future__ import annotations

import hashlib
from pathlib import Path

from .resources import runtime_dir, templates_dir

_PACKAGE = Path(__file__).resolve().parent
_SKIP = {"__pycache__", "_templates", "_runtime"}  # caches; the wheel's copies, hashed below


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file() and p.suffix != ".pyc"
                  and not _SKIP.intersection(p.relative_to(root).parts))


def source_files() -> dict[str, str]:
    """SHA-256 of every source file, by a name that does not depend on the install's layout
    (package/..., templates/..., runtime/...)."""
    out: dict[str, str] = {}
    for label, root in (("package", _PACKAGE), ("templates", templates_dir()),
                        ("runtime", runtime_dir())):
        for p in _files(root):
            out[f"{label}/{p.relative_to(root).as_posix()}"] = hashlib.sha256(
                p.read_bytes()).hexdigest()
    return out


def source_digest(files: dict[str, str] | None = None) -> str:
    """One digest of source_files()."""
    files = source_files() if files is None else files
    blob = "\n".join(f"{name} {sha}" for name, sha in sorted(files.items()))
    return hashlib.sha256(blob.encode()).hexdigest()


def changed(before: dict[str, str], now: dict[str, str]) -> list[str]:
    """The files that differ between two source_files() (added, removed or edited)."""
    return sorted(n for n in before.keys() | now.keys() if before.get(n) != now.get(n))
