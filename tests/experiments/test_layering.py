"""The package layering: the library never imports the application, consensus stays generic.

Read from the source with ``ast`` (every ``import`` and ``from ... import``, function-level lazy
imports and relative imports included), so nothing is imported to check it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "csar_torchrl"
LIBRARY = ("training", "consensus", "envs", "modules", "data", "objectives")
# what each library package must never import (besides csar_torchrl.experiments)
FORBIDDEN = {"consensus": ("csar_torchrl.envs", "csar_torchrl.modules", "csar_torchrl.training")}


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
