"""The import rule of the house, checked on the source with `ast` (no import is executed).

cli → viz → {route, validate} → {stats, measure, sim} → model → bottom (errors, jsonsafe, resources):
a module may import its own package and any package below it, never one above or beside it. Imports
inside function bodies are allowed only for heavy optional dependencies, and no module imports a
private name (`_x`) from another module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "calib"

# layer of each package: a module may import from layers strictly below its own, and from its own package
LAYER = {"bottom": 0, "model": 1, "stats": 2, "measure": 2, "sim": 2, "route": 3, "validate": 3, "viz": 4,
         "cli": 5, "top": 6}
BOTTOM = {"errors", "jsonsafe", "resources"}
HEAVY = {"dask", "distributed", "dask_jobqueue", "cv2", "matplotlib", "pyvista", "meshio"}


def package_of(module: str) -> str:
    """'calib.sim.deck' -> 'sim'; 'calib.errors' -> 'bottom'; 'calib' / 'calib.__main__' -> 'top'."""
    parts = module.split(".")
    if len(parts) == 1 or parts[1] in ("__init__", "__main__"):
        return "top"
    if parts[1] in BOTTOM:
        return "bottom"
    return parts[1]


def modules():
    for p in sorted(ROOT.rglob("*.py")):
        rel = p.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        yield ".".join(parts), p, is_pkg


def resolve(node: ast.ImportFrom, module: str, is_pkg: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(tree: ast.AST, module: str, is_pkg: bool):
    """(imported module, names, line, inside a function) for every import statement."""
    funcs = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    inner = {id(n) for f in funcs for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            for a in n.names:
                yield a.name, [], n.lineno, id(n) in inner
        elif isinstance(n, ast.ImportFrom):
            yield resolve(n, module, is_pkg), [a.name for a in n.names], n.lineno, id(n) in inner


def violations():
    out = []
    for module, path, is_pkg in modules():
        tree = ast.parse(path.read_text(), str(path))
        here = package_of(module)
        for target, names, line, inside in imports(tree, module, is_pkg):
            where = f"{path.relative_to(ROOT.parent)}:{line}"
            top = target.split(".")[0]
            if inside and top != "calib" and top not in HEAVY:
                out.append(f"{where}: import of {target} inside a function (only for {sorted(HEAVY)})")
            if top != "calib":
                continue
            if inside:
                out.append(f"{where}: import of {target} inside a function (calib modules import at the top)")
            there = package_of(target) if target != "calib" else "top"
            if there != here and LAYER[there] >= LAYER[here]:
                out.append(f"{where}: {here} imports {target} ({there} is not below {here})")
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private:
                out.append(f"{where}: imports private name(s) {', '.join(private)} from {target}")
    return out


def test_every_module_is_in_a_known_layer():
    unknown = sorted({package_of(m) for m, _, _ in modules()} - set(LAYER))
    assert not unknown, f"packages with no layer in the import rule: {unknown}"


def test_import_rule_holds():
    bad = violations()
    assert not bad, "\n".join(bad)


def test_the_checker_sees_a_violation(tmp_path):
    """The checker itself: an upward import, a private import and a function-level import are all caught."""
    src = ("from calib.cli.common import fmt\nfrom calib.sim.runner import _load\n"
           "def f():\n    import numpy\n")
    tree = ast.parse(src)
    found = list(imports(tree, "calib.model.study", False))
    assert ("calib.cli.common", ["fmt"], 1, False) in found
    assert ("calib.sim.runner", ["_load"], 2, False) in found
    assert ("numpy", [], 4, True) in found
    assert LAYER[package_of("calib.cli.common")] > LAYER[package_of("calib.model.study")]
    assert resolve(ast.parse("from ..errors import UserError").body[0], "calib.model.study", False) == "calib.errors"


@pytest.mark.parametrize("module", ["calib.sim.deck", "calib.errors", "calib", "calib.model.effects.clumps"])
def test_package_of(module):
    assert package_of(module) in LAYER
