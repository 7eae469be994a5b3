"""The package layering of docs/layout.md, every rule of it, read from the source.

* no library package imports ``csar_torchrl.experiments`` (the application);
* ``consensus/`` imports nothing from ``envs``, ``modules`` or ``training``;
* ``envs/`` knows nothing of ``training``;
* ``training/`` does not import hydra (the runner takes ops already built);
* no import circle between the modules of ``csar_torchrl``.

Read with ``ast`` (every ``import`` and ``from ... import``, function-level lazy imports and
relative imports included), so nothing is imported to check it.
"""

from __future__ import annotations

import ast
from collections.abc import Mapping
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "csar_torchrl"
LIBRARY = ("training", "consensus", "envs", "modules", "data", "objectives")
# what each library package must never import (besides csar_torchrl.experiments)
FORBIDDEN = {"consensus": ("csar_torchrl.envs", "csar_torchrl.modules", "csar_torchrl.training"),
             "envs": ("csar_torchrl.training",),
             "training": ("hydra",)}


def imported_modules(source: str, module: str) -> set[str]:
    """Absolute names of every module imported by ``source`` (the code of module ``module``).

    ``from a import b`` yields ``a`` and ``a.b`` (``b`` may be a sub-module); relative imports are
    resolved against ``module``.
    """
    found: set[str] = set()
    package = module.split(".")
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package[:len(package) - node.level])
                name = f"{base}.{node.module}" if node.module else base
            else:
                name = node.module or ""
            found.add(name)
            found.update(f"{name}.{alias.name}" for alias in node.names)
    return found


def _hits(names: set[str], prefixes: tuple[str, ...]) -> list[str]:
    return sorted(n for n in names if any(n == p or n.startswith(p + ".") for p in prefixes))


def _library_files() -> list[Path]:
    return [f for sub in LIBRARY for f in sorted((PKG / sub).rglob("*.py"))]


def _module_of(path: Path) -> str:
    # a package's __init__ keeps its last part, so ``from . import x`` resolves to the package
    return ".".join(path.relative_to(PKG.parent).with_suffix("").parts)


def test_the_check_sees_lazy_relative_and_from_package_imports():
    src = ("import os\n"
           "def f():\n    from csar_torchrl.experiments.run_dir import write_json\n"
           "from .. import experiments\n"
           "from csar_torchrl import envs\n")
    names = imported_modules(src, "csar_torchrl.training.x")
    assert _hits(names, ("csar_torchrl.experiments",)) == [
        "csar_torchrl.experiments", "csar_torchrl.experiments.run_dir",
        "csar_torchrl.experiments.run_dir.write_json"]
    assert "csar_torchrl.envs" in names and "os" in names
    # in a package's __init__, ``from . import`` is the package itself
    init = imported_modules("from . import run_dir\n", "csar_torchrl.experiments.__init__")
    assert _hits(init, ("csar_torchrl.experiments",)) == ["csar_torchrl.experiments",
                                                           "csar_torchrl.experiments.run_dir"]
    assert not _hits(imported_modules("import csar_torchrl.experimentsX\n", "m"),
                     ("csar_torchrl.experiments",))


def test_every_library_package_is_checked():
    files = _library_files()
    assert {f.relative_to(PKG).parts[0] for f in files} >= set(LIBRARY)
    assert len(files) > 30


@pytest.mark.parametrize("sub", LIBRARY)
def test_library_never_imports_the_application(sub):
    bad = {}
    for path in sorted((PKG / sub).rglob("*.py")):
        names = imported_modules(path.read_text(), _module_of(path))
        forbidden = ("csar_torchrl.experiments", *FORBIDDEN.get(sub, ()))
        hits = _hits(names, forbidden)
        if hits:
            bad[str(path.relative_to(PKG.parent))] = hits
    assert not bad, f"upward imports (move the piece down instead): {bad}"


def test_the_package_root_never_imports_the_application():
    for path in (PKG / "__init__.py", PKG / "atomic_io.py"):
        names = imported_modules(path.read_text(), _module_of(path))
        assert not _hits(names, ("csar_torchrl.experiments",)), path


# ----------------------------------------------------------------------------- no circle
def _modules() -> dict[str, Path]:
    """Every module of the package by its import name (a package by its own name)."""
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        parts = path.relative_to(PKG.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def import_edges(source: str, module: str, modules: Mapping[str, object], *,
                 is_package: bool = False) -> set[str]:
    """The modules of ``modules`` that ``source`` (module ``module``) imports, anywhere in it.

    ``from a import b`` is an edge to ``a.b`` when that is a module, else to ``a`` (``b`` is a
    name of ``a``: ``a`` must have run first); ``import a.b`` is an edge to ``a.b``. A package's
    own parents are imported before it in any case, so they are edges only through names.
    """
    package = module.split(".") if is_package else module.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            targets = [f"{name}.{a.name}" if f"{name}.{a.name}" in modules else name
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in modules:  # a name inside a module
                target = target.rpartition(".")[0]
            if target and target != module:
                found.add(target)
    return found


def find_cycle(graph: Mapping[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (``[a, b, ..., a]``), or ``None`` when it has none."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_cycle_check_sees_function_level_imports_and_names_the_circle():
    modules = {"p": 0, "p.a": 0, "p.b": 0, "p.c": 0}
    graph = {
        "p.a": import_edges("from p.b import f\n", "p.a", modules),
        "p.b": import_edges("def g():\n    from . import c\n", "p.b", modules),
        "p.c": import_edges("def h():\n    import p.a\n", "p.c", modules),
    }
    assert graph == {"p.a": {"p.b"}, "p.b": {"p.c"}, "p.c": {"p.a"}}
    assert find_cycle(graph) == ["p.a", "p.b", "p.c", "p.a"]
    graph["p.c"] = set()
    assert find_cycle(graph) is None
    # a package's __init__ importing its modules, which import each other's modules: no circle
    assert import_edges("from . import a\n", "p", modules, is_package=True) == {"p.a"}
    assert import_edges("from p import f\n", "p.a", modules) == {"p"}  # a name of p: an edge


def test_no_import_circle_between_library_modules():
    modules = _modules()
    graph = {m: import_edges(path.read_text(), m, modules, is_package=path.name == "__init__.py")
             for m, path in modules.items()}
    assert len(graph) > 80
    cycle = find_cycle(graph)
    assert cycle is None, ("import circle (function-level imports count; move what both need "
                           "down a layer): " + " -> ".join(cycle or []))
