"""The import rule of the house, checked on the source with `ast` (no import is executed).

cli → report → {route, validate} → viz → datasets → sim → measure → stats → model → bottom
(errors, fmt, jsonsafe, resources, result, templating): a module imports its own package and packages below
it, never one above. Within the middle layer the order follows the data (a run is measured, measurements are
analysed): sim may import measure and stats, measure may import stats. The figures (viz) sit under the
stages, since a stage's figures are part of its output; the report, which assembles finished stages, sits
above them. The synthetic worlds and generators (datasets) sit under everything that uses them.
Imports inside function bodies only for heavy optional dependencies (or a calib
module that imports one at its top, e.g. calib.measure.repose for cv2), and no module imports a private
name (`_x`) from another module.
"""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "calib"

LAYER = {
    "bottom": 0,
    "model": 1,
    "stats": 2.0,
    "measure": 2.1,
    "sim": 2.2,
    "datasets": 2.3,
    "viz": 2.5,
    "route": 3,
    "validate": 3,
    "report": 4,
    "cli": 5,
    "top": 6,
}
BOTTOM = {"errors", "fmt", "jsonsafe", "resources", "result", "templating"}
HEAVY = {"dask", "distributed", "dask_jobqueue", "cv2", "matplotlib", "pyvista", "meshio"}


def package_of(module: str) -> str:
    """'calib.sim.deck' -> 'sim'; 'calib.errors' -> 'bottom'."""
    parts = module.split(".")
    if len(parts) == 1 or parts[1] in ("__init__", "__main__"):
        return "top"
    if parts[1] in BOTTOM:
        return "bottom"
    return parts[1]


def modules():
    for p in sorted(ROOT.rglob("*.py")):
        parts = list(p.relative_to(ROOT.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        yield ".".join(parts[:-1] if is_pkg else parts), p, is_pkg


def resolve(node: ast.ImportFrom, module: str, is_pkg: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(tree: ast.AST, module: str, is_pkg: bool):
    """(imported module, names, line, inside a function) for every import statement."""
    stack = [(tree, False)]
    while stack:
        node, inside = stack.pop()
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], node.lineno, inside
        elif isinstance(node, ast.ImportFrom):
            yield resolve(node, module, is_pkg), [a.name for a in node.names], node.lineno, inside
        in_func = inside or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        stack.extend((c, in_func) for c in ast.iter_child_nodes(node))


@functools.cache
def parsed(path: Path) -> ast.AST:
    return ast.parse(path.read_text(), str(path))


def heavy_modules() -> set[str]:
    """calib modules that import a heavy optional dependency at their top (they may be imported lazily)."""
    out = set()
    for module, path, is_pkg in modules():
        tree = parsed(path)
        if any(not inside and t.split(".")[0] in HEAVY for t, _, _, inside in imports(tree, module, is_pkg)):
            out.add(module)
    return out


def private_attributes(tree: ast.AST, known: set[str]):
    """(line, module alias, name) for every `mod._x` where `mod` is an imported calib module."""
    aliases = {}
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            aliases.update({a.asname: a.name for a in n.names if a.name.startswith("calib") and a.asname})
        elif isinstance(n, ast.ImportFrom) and (n.module or "").startswith("calib"):
            aliases.update(
                {
                    a.asname or a.name: f"{n.module}.{a.name}"
                    for a in n.names
                    if f"{n.module}.{a.name}" in known
                }
            )
    for n in ast.walk(tree):
        if (
            isinstance(n, ast.Attribute)
            and isinstance(n.value, ast.Name)
            and n.value.id in aliases
            and n.attr.startswith("_")
            and not n.attr.startswith("__")
        ):
            yield n.lineno, aliases[n.value.id], n.attr


@functools.lru_cache(maxsize=1)
def violations() -> tuple[tuple[str, str, str], ...]:
    """(file, imported module, what is wrong) for every breach of the rule."""
    out = []
    heavy = heavy_modules()
    known = {m for m, _, _ in modules()}
    for module, path, is_pkg in modules():
        tree = parsed(path)
        here = package_of(module)
        rel = str(path.relative_to(ROOT.parent))
        for target, names, line, inside in imports(tree, module, is_pkg):
            top = target.split(".")[0]
            lazy_ok = top in HEAVY or target in heavy or any(f"{target}.{n}" in heavy for n in names)
            if inside and not lazy_ok:
                out.append((rel, target, f"line {line}: import of {target} inside a function"))
            if top != "calib":
                continue
            subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in known]
            there = package_of(subs[0]) if subs and len(subs) == len(names) else package_of(target)
            if there != here and LAYER[there] >= LAYER[here]:
                out.append(
                    (rel, target, f"line {line}: {here} imports {target} ({there} is not below {here})")
                )
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private:
                out.append((rel, target, f"line {line}: imports private name(s) {', '.join(private)}"))
        for line, alias, attr in private_attributes(tree, known):
            out.append((rel, alias, f"line {line}: uses private name {alias}.{attr} of another module"))
    return tuple(out)


def test_every_module_is_in_a_known_layer():
    unknown = sorted({package_of(m) for m, _, _ in modules()} - set(LAYER))
    assert not unknown, f"packages with no layer in the import rule: {unknown}"


def test_import_rule_holds():
    bad = [f"{f}: {what}" for f, _, what in violations()]
    assert not bad, "\n".join(bad)


def test_no_private_names_imported():
    bad = [f"{f}: {what}" for f, _, what in violations() if "private" in what]
    assert not bad, "\n".join(bad)


def test_tests_use_public_names_only():
    """Tests, bench/ and tools/ reach calib by public names: no `from calib.x import _y`, no `mod._y`."""
    known = {m for m, _, _ in modules()}
    bad = []
    paths = sorted(p for d in ("tests", "bench", "tools") for p in (ROOT.parent / d).rglob("*.py"))
    # tests mirror the packages (tests/model/, tests/sim/, …): the scan must reach into every folder
    folders = {p.parent for p in paths if p.name.startswith("test_")}
    assert len(folders) > 1 and ROOT.parent / "tests" / "helpers" / "fixtures.py" in paths, folders
    for path in paths:
        tree = parsed(path)
        rel = path.relative_to(ROOT.parent)
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("calib"):
                private = [a.name for a in n.names if a.name.startswith("_") and not a.name.startswith("__")]
                if private:
                    bad.append(f"{rel}: line {n.lineno}: imports private {n.module}.{', '.join(private)}")
        for line, alias, attr in private_attributes(tree, known):
            bad.append(f"{rel}: line {line}: uses private name {alias}.{attr}")
    assert not bad, "\n".join(bad)


def test_the_checker_sees_a_violation():
    """The checker itself: an upward import, a private import and a function-level import are all caught."""
    src = "from calib.cli.common import fmt\nfrom calib.sim.runner import _load\ndef f():\n    import numpy\n"
    found = list(imports(ast.parse(src), "calib.model.study", False))
    assert ("calib.cli.common", ["fmt"], 1, False) in found
    assert ("calib.sim.runner", ["_load"], 2, False) in found
    assert ("numpy", [], 4, True) in found
    assert LAYER[package_of("calib.cli.common")] > LAYER[package_of("calib.model.study")]
    assert LAYER[package_of("calib.report.page")] > LAYER[package_of("calib.route.ccd")]
    assert LAYER[package_of("calib.viz.plots_stats")] < LAYER[package_of("calib.route.ccd")]
    node = ast.parse("from ..errors import UserError").body[0]
    assert resolve(node, "calib.model.study", False) == "calib.errors"
    assert package_of("calib.templating") == "bottom" and package_of("calib") == "top"
    tree = ast.parse("from calib.validate import compare as C\nC._rmse([1.0])\n")
    assert list(private_attributes(tree, {"calib.validate.compare"})) == [
        (2, "calib.validate.compare", "_rmse")
    ]


def test_public_api_resolves():
    """Every name in calib.__all__ is importable and is what it says (the route stages are the route's)."""
    import calib
    from calib import route

    for name in calib.__all__:
        assert getattr(calib, name) is not None, name
    assert calib.run_pb is route.run_pb and calib.run_route is route.run_route
    assert callable(calib.load_study) and callable(calib.diagnose) and callable(calib.extend)


HISTORY = re.compile(r"(?<![\w&])#\d{1,3}\b|\b20\d\d-\d\d-\d\d\b|\bissue \d+\b")
LONG_ALLOWED: set[str] = set()  # modules whose long functions are still to be split: none


def history_lines(text: str) -> list[tuple[int, str]]:
    """(line, text) of every line naming an issue number ("#13", "issue 11") or a date ("2026-12-18")."""
    return [(i, line.strip()) for i, line in enumerate(text.splitlines(), 1) if HISTORY.search(line)]


def test_no_history_in_the_code():
    """Dated figures and issue numbers go in docs/*.md or bench/*.md (docs/history.md), not in calib/."""
    bad = []
    for _, path, _ in modules():
        rel = str(path.relative_to(ROOT.parent))
        bad += [f"{rel}:{i}: {line}" for i, line in history_lines(path.read_text())]
    assert not bad, "\n".join(bad)


def test_the_history_check_sees_history():
    assert [i for i, _ in history_lines("a\n# fix of #13\nb = 1  # 2026-12-18\nissue 11 here\n")] == [2, 3, 4]
    assert not history_lines("colour = '#ffffff'\nx = a[#]\nn = 2026\nformat(f'{x:#10x}')\n")


MAX_FUNCTION_LINES = 100


def long_functions(tree: ast.AST) -> list[tuple[int, str, int]]:
    """(line, name, length in lines) of every function longer than MAX_FUNCTION_LINES."""
    return [
        (n.lineno, n.name, n.end_lineno - n.lineno + 1)
        for n in ast.walk(tree)
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
        and n.end_lineno - n.lineno >= MAX_FUNCTION_LINES
    ]


def test_no_function_over_100_lines():
    """A function a reader can see whole; longer ones are split (ruff's C901 bounds their paths)."""
    bad = []
    for _, path, _ in modules():
        rel = str(path.relative_to(ROOT.parent))
        if rel not in LONG_ALLOWED:
            bad += [f"{rel}:{line}: {name} has {n} lines" for line, name, n in long_functions(parsed(path))]
    assert not bad, "\n".join(bad)
    src = "def f():\n" + "    x = 1\n" * MAX_FUNCTION_LINES + "def g():\n    pass\n"
    assert long_functions(ast.parse(src)) == [(1, "f", MAX_FUNCTION_LINES + 1)]
