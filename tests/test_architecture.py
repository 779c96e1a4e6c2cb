"""The package's layers, read from its source: no import circle, no import against the layer
order of docs/architecture.md, heavy libraries only where they belong, nothing that
``import usd_somigliana`` does not need loaded.

The graph is built from every ``import`` and ``from ... import`` of the source (at module
level and inside functions), resolved to the package's modules. A function-level import of a
module of the package is allowed only where it defers a heavy library (the target loads
numba, scipy, pxr or dask when imported): an import moved into a function to dodge a circle
is a failure.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "usd_somigliana"

#: The layers, lowest first: a module may import from its own layer's folder (or, for the
#: public modules at the package root, from another of them) and from any layer below.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("util",),
    ("geometry",),
    ("parameters",),
    ("kernels",),
    ("binding", "deformation"),
    ("kinds",),
    ("compression",),
    ("coordinates", "coordinates2d", "deform", "reference", "reference2d", "estimate",
     "autocage", "__init__"),
    ("usd",),
    ("farm", "demo"),
    ("cli", "usdview"),
)

#: Heavy libraries and the layers that may import them at all.
HEAVY = {
    "numba": ("kernels",),
    "pxr": ("usd", "demo", "cli", "usdview"),
    "dask": ("farm",),
}

#: What counts as heavy for a deferred (function-level) import of the package's own modules.
DEFERRED = ("numba", "scipy", "pxr", "dask")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _top(module: str) -> str:
    """The layer name of a package module: its first part below the package."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _rank(module: str) -> int:
    top = _top(module)
    for rank, layer in enumerate(LAYERS):
        if top in layer:
            return rank
    raise AssertionError(f"{module} is in no layer of LAYERS: add it to docs/architecture.md "
                         f"and to this test")


def _imports():
    """{module: [(target, names, at module level, line)]} of every import in the package;
    a target is a package module or an outside library's top name."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    found = {}
    for module, path in modules.items():
        is_package = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), filename=str(path))
        top_level = {id(node) for node in tree.body}
        rows = []
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    rows.append((alias.name, (), id(node) in top_level, node.lineno))
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = module.split(".") if is_package else module.split(".")[:-1]
                    base = base[: len(base) - node.level + 1]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module
                names = tuple(a.name for a in node.names)
                # ``from package import module`` imports the module
                subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in modules]
                if subs:
                    rows += [(s, (), id(node) in top_level, node.lineno) for s in subs]
                    names = tuple(n for n in names if f"{target}.{n}" not in modules)
                    if not names:
                        continue
                rows.append((target, names, id(node) in top_level, node.lineno))
        found[module] = rows
    return modules, found


MODULES, IMPORTS = _imports()


def _internal(target: str) -> str | None:
    """The package module a target names (a name inside a module counts as the module)."""
    while target and target not in MODULES:
        target = target.rpartition(".")[0]
    return target or None


def _edges(top_level_only: bool = False) -> dict[str, set[str]]:
    graph = {m: set() for m in MODULES}
    for module, rows in IMPORTS.items():
        for target, _, top, _ in rows:
            inner = _internal(target) if target.startswith("usd_somigliana") else None
            if inner and inner != module and (top or not top_level_only):
                graph[module].add(inner)
    return graph


def _loads(module: str, graph: dict) -> set[str]:
    """Outside libraries a module loads when imported (its module-level imports, and theirs,
    with every package a module sits in)."""
    seen, todo, libraries = set(), [module], set()
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]   # its packages
        for target, _, top, _ in IMPORTS[m]:
            if top and not target.startswith("usd_somigliana"):
                libraries.add(target.split(".")[0] if not target.startswith("scipy")
                              else "scipy")
        todo += graph[m]
    return libraries


def test_every_module_is_in_a_layer():
    for module in MODULES:
        _rank(module)


def test_the_import_graph_has_no_circle():
    graph = _edges()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = stack[stack.index(n):] + [n]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_imports_follow_the_layer_order():
    wrong = []
    for module, targets in _edges().items():
        for target in targets:
            same_folder = _top(module) == _top(target)
            if _rank(target) > _rank(module) or (
                    _rank(target) == _rank(module) and not same_folder
                    and _top(module) not in LAYERS[7]):
                wrong.append(f"{module} imports {target}")
    assert not wrong, "; ".join(sorted(wrong))


def test_no_module_imports_another_modules_private_names():
    wrong = []
    for module, rows in IMPORTS.items():
        for target, names, _, line in rows:
            inner = _internal(target) if target.startswith("usd_somigliana") else None
            if inner and inner != module:
                wrong += [f"{module}:{line} imports {n} of {inner}" for n in names
                          if n.startswith("_") and n != "__version__"]
    assert not wrong, "; ".join(wrong)


def test_heavy_libraries_are_imported_only_where_they_belong():
    wrong = []
    for module, rows in IMPORTS.items():
        for target, _, _, line in rows:
            library = target.split(".")[0]
            if library in HEAVY and _top(module) not in HEAVY[library]:
                wrong.append(f"{module}:{line} imports {target}")
    assert not wrong, "; ".join(wrong)


def test_function_level_imports_of_the_package_only_defer_heavy_libraries():
    graph = _edges(top_level_only=True)
    wrong = []
    for module, rows in IMPORTS.items():
        for target, _, top, line in rows:
            inner = _internal(target) if target.startswith("usd_somigliana") else None
            if inner and not top and not (_loads(inner, graph) & set(DEFERRED)):
                wrong.append(f"{module}:{line} imports {inner} inside a function, which "
                             f"loads nothing heavy: import it at the top")
    assert not wrong, "; ".join(wrong)


@pytest.mark.parametrize("module", ["usd_somigliana", "usd_somigliana.compression",
                                    "usd_somigliana.kinds", "usd_somigliana.estimate"])
def test_importing_the_core_loads_no_heavy_library(module):
    # A fresh interpreter: this one has loaded everything already.
    code = (f"import sys, importlib; importlib.import_module({module!r}); "
            "print(' '.join(m for m in ('numba', 'scipy.linalg', 'pxr', 'dask') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == [], f"import {module} loaded {', '.join(out)}"


#: Lines of code (not blank, comment or docstring) a function may have, outside the compiled
#: kernels: about one screen.
MAX_FUNCTION_LINES = 80


def _code_lines(source: list[str], node) -> int:
    body = node.body
    doc = set()
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        doc = set(range(body[0].lineno, body[0].end_lineno + 1))
    return sum(1 for n in range(node.lineno, node.end_lineno + 1)
               if n not in doc and source[n - 1].strip()
               and not source[n - 1].strip().startswith("#"))


def test_functions_read_in_one_screen():
    long = []
    for module, path in MODULES.items():
        if _top(module) == "kernels":
            continue
        source = path.read_text().splitlines()
        for node in ast.walk(ast.parse("\n".join(source))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                count = _code_lines(source, node)
                if count > MAX_FUNCTION_LINES:
                    long.append(f"{module}.{node.name}: {count} lines of code")
    assert not long, "; ".join(long)


def test_docs_architecture_lists_every_module():
    text = (PACKAGE.parent / "docs" / "architecture.md").read_text()
    missing = [str(path.relative_to(PACKAGE)) for path in MODULES.values()
               if f"`{path.relative_to(PACKAGE).as_posix()}`" not in text]
    assert not missing, f"docs/architecture.md does not list {', '.join(missing)}"
