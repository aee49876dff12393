"""The package's import graph has no circle: no module imports back, at module level, one that
imports it, and no import inside a function closes such a circle (the old
config -> cycles -> route -> config worked only by a function-level import)."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "python"


def _modules() -> dict[str, tuple[Path, bool]]:
    out = {}
    for path in (PKG / "ecogear").rglob("*.py"):
        parts = list(path.relative_to(PKG).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return out


def _targets(module: str, is_pkg: bool, node: ast.Import | ast.ImportFrom,
             known: dict) -> set[str]:
    """The package's modules one import statement loads (`from .x import y` loads x, and y
    when y is a submodule)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            base = module.split(".") if is_pkg else module.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            prefix = ".".join(base + ([node.module] if node.module else []))
        else:
            prefix = node.module or ""
        names = [prefix] + [f"{prefix}.{a.name}" for a in node.names]
    return {n for n in names if n in known}


def _graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    known = _modules()
    top: dict[str, set[str]] = {}
    inner: dict[str, set[str]] = {}
    for module, (path, is_pkg) in known.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        top[module], inner[module] = set(), set()
        for stmt in tree.body:
            into = inner[module] if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                       ast.ClassDef)) else top[module]
            for node in ast.walk(stmt):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    into |= _targets(module, is_pkg, node, known)
    return top, inner


def _reach(top: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for nxt in top[todo.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def test_no_module_imports_back_at_module_level():
    top, _ = _graph()
    assert len(top) > 50  # the walk found the package
    circles = sorted(m for m in top if m in _reach(top, m))
    assert not circles, f"modules on an import circle: {circles}"


def test_no_function_level_import_closes_a_circle():
    top, inner = _graph()
    closing = sorted(f"{m} -> {t}" for m, ts in inner.items() for t in ts
                     if t == m or m in _reach(top, t))
    assert not closing, f"function-level imports of a module that imports back: {closing}"
