"""The package's layers, read from the source: no module imports a higher layer, and no module is long.

Layers, lowest first (docs: /DESIGN.md, "Layout")::

    {npbrs.errors, npbrs.io, npbrs.plugins, npbrs._jaxsetup} -> npbrs.model -> npbrs.domains
        -> npbrs.inference -> npbrs.analysis -> {npbrs._app, npbrs.cli, npbrs.__main__, npbrs (top-level API)}

A module may import its own layer or lower ones only, at the top or inside a function (a lazy import is
still a dependency), and a module path written as a string (``"npbrs.domains.highway:HighwayDomain"`` in a
registry, for importlib) counts as an import. The walk is over the source with :mod:`ast`, so nothing is
imported and a module that is never exercised by the other tests is checked too.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "npbrs"
MAX_LINES = 450

#: module (or package) -> layer, lowest first; a module belongs to the longest entry prefixing its name
LAYERS = {
    "npbrs.errors": 0,
    "npbrs.io": 0,
    "npbrs.plugins": 0,
    "npbrs._jaxsetup": 0,
    "npbrs.model": 1,
    "npbrs.domains": 2,
    "npbrs.inference": 3,
    "npbrs.analysis": 4,
    "npbrs._app": 5,
    "npbrs.cli": 5,
    "npbrs.__main__": 5,
    "npbrs": 5,
}
LAYER_NAMES = ("errors/io/plugins/_jaxsetup", "model", "domains", "inference", "analysis", "command line/API")

# a string constant that is a module path of the package, optionally with ":attribute" (importlib registries)
_MODULE_STRING = re.compile(r"^(npbrs(?:\.[A-Za-z_]\w*)*)(?::[A-Za-z_][\w.]*)?$")


def module_name(path: Path) -> str:
    """The dotted name of a source file under the package (a package's ``__init__`` names the package)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(name: str) -> int | None:
    """The layer of a module of the package (None when the layer map does not cover it)."""
    best = max((prefix for prefix in LAYERS if name == prefix or name.startswith(prefix + ".")), key=len,
               default=None)
    return None if best is None else LAYERS[best]


def _docstrings(tree: ast.Module) -> set[int]:
    """ids of the docstring nodes of the module, its classes and functions (prose, not paths)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                out.add(id(first.value))
    return out


def _submodule(name: str) -> str:
    """``name`` when it is a module or package of the package's source, else its parent (an attribute)."""
    relative = Path(*name.split("."))
    if (PACKAGE.parent / relative).with_suffix(".py").is_file() or (PACKAGE.parent / relative).is_dir():
        return name
    return name.rpartition(".")[0]


def imports(path: Path) -> list[tuple[int, str, str]]:
    """Every dependency of a source file on the package: (line, imported module, how), from ``import``
    and ``from ... import`` statements anywhere in it and from module paths written as strings."""
    tree = ast.parse(path.read_text(), str(path))
    own = module_name(path)
    package = own if path.name == "__init__.py" else own.rpartition(".")[0]
    docstrings = _docstrings(tree)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name, "import") for alias in node.names if alias.name.split(".")[0] == "npbrs"]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            if base.split(".")[0] != "npbrs":
                continue
            for alias in node.names:
                # `from npbrs.inference import moves` depends on the module moves, `from npbrs.x import f` on x
                found.append((node.lineno, _submodule(f"{base}.{alias.name}"), "from-import"))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            match = _MODULE_STRING.match(node.value)
            if match and match.group(1) != "npbrs":
                found.append((node.lineno, _submodule(match.group(1)), "module path string"))
    return sorted(set(found))


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_the_walk_sees_every_kind_of_dependency():
    """The checker is not vacuous: it finds a top-level import, a lazy one inside a function and the module
    paths of the domain registry."""
    registry = {name for _, name, how in imports(PACKAGE / "domains" / "registry.py") if how == "module path string"}
    assert {"npbrs.domains.highway", "npbrs.domains.boat", "npbrs.domains.arm"} <= registry
    app = imports(PACKAGE / "_app.py")
    assert any(name == "npbrs.errors" for _, name, _ in app)  # at the top
    assert any(name == "npbrs.domains" for _, name, _ in app)  # inside a command
    assert layer("npbrs.model.emissions.base") == 1 and layer("npbrs") == 5 and layer("npbrs.io") == 0


def test_every_module_is_in_the_layer_map():
    unmapped = [module_name(path) for path in SOURCES if layer(module_name(path)) is None]
    assert not unmapped, f"modules outside the layer map of {__name__} (add them to LAYERS): {unmapped}"


def test_no_module_imports_a_higher_layer():
    violations = []
    for path in SOURCES:
        own = module_name(path)
        mine = layer(own)
        for line, name, how in imports(path):
            theirs = layer(name)
            if theirs is None:
                violations.append(f"{own}:{line} {how} of {name}, which is outside the layer map")
            elif mine is not None and theirs > mine:
                violations.append(f"{own}:{line} ({LAYER_NAMES[mine]}) {how} of {name} ({LAYER_NAMES[theirs]})")
    assert not violations, "imports of a higher layer:\n" + "\n".join(violations)


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: module_name(p))
def test_no_module_is_over_the_line_limit(path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_LINES, f"{module_name(path)} has {lines} lines, more than {MAX_LINES}: split it"
