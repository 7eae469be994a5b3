"""``.. public-api:: PACKAGE``: a package's public names (its ``__all__``), each documented at
its public import path (``csar_torchrl.envs.real.SafetyLayer``, not the module it is defined in).

The names are grouped by the sub-module or sub-package that defines them (a rubric each, with
that module's first docstring paragraph), constants last. A class or function exported by
several packages of ``public_api_packages`` (conf.py) is documented once, at the deepest of
them; the others link to it. The list follows ``__all__``, so a name added, moved or removed
there needs no edit here.
"""

from __future__ import annotations

import importlib
import inspect
import sys

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.pycode import ModuleAnalyzer
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles


def _kind(obj) -> str:
    if inspect.isclass(obj):
        return "exception" if issubclass(obj, BaseException) else "class"
    if callable(obj):
        return "function"
    return "data"


def _first_paragraph(doc: str | None) -> list[str]:
    lines = inspect.cleandoc(doc or "").splitlines()
    out = []
    for line in lines:
        if not line.strip():
            break
        out.append(line)
    return out


def _constant_doc(package: str, name: str, obj) -> list[str]:
    """The ``#:`` comment of ``name`` in the (sub-)module of ``package`` that defines it."""
    for mod_name in sorted(m for m in sys.modules if m == package or m.startswith(package + ".")):
        if getattr(sys.modules[mod_name], name, None) is not obj:
            continue
        try:
            docs = ModuleAnalyzer.for_module(mod_name).find_attr_docs()
        except Exception:  # noqa: BLE001 - no source: no comment
            continue
        if ("", name) in docs:
            return [line for line in docs[("", name)] if line.strip()]
    return []


class PublicAPI(SphinxDirective):
    """Documents ``PACKAGE.__all__`` at ``PACKAGE.<name>``."""

    required_arguments = 1
    has_content = False

    def _canonical_package(self, obj, default: str) -> str:
        """The deepest package of ``public_api_packages`` that exports ``obj`` itself."""
        best = default
        for pkg in self.config.public_api_packages:
            mod = importlib.import_module(pkg)
            if any(getattr(mod, n, None) is obj for n in getattr(mod, "__all__", ())):
                if len(pkg) > len(best):
                    best = pkg
        return best

    def run(self) -> list[nodes.Node]:
        package = self.arguments[0]
        module = importlib.import_module(package)
        names = list(getattr(module, "__all__", ()))
        groups: dict[str, list[str]] = {}
        constants: list[str] = []
        for name in names:
            obj = getattr(module, name)
            if _kind(obj) == "data":
                constants.append(name)
                continue
            defined_in = getattr(obj, "__module__", package) or package
            rest = defined_in[len(package) + 1:] if defined_in.startswith(package + ".") else ""
            groups.setdefault(package + "." + rest.split(".")[0] if rest else package,
                              []).append(name)

        lines: list[str] = []
        for group, members in groups.items():
            if group != package:
                lines += [f".. rubric:: ``{group}``", ""]
                lines += _first_paragraph(importlib.import_module(group).__doc__) + [""]
            for name in members:
                obj = getattr(module, name)
                home = self._canonical_package(obj, package)
                if home != package:
                    lines += [f"``{name}``: see :py:obj:`{home}.{name}`.", ""]
                    continue
                lines += [f".. auto{_kind(obj)}:: {package}.{name}", ""]
        if constants:
            lines += [".. rubric:: Constants", ""]
            for name in constants:
                obj = getattr(module, name)
                lines += [f".. py:data:: {package}.{name}", f"   :value: {obj!r}", ""]
                lines += [f"   {line}" for line in _constant_doc(package, name, obj)] + [""]
        container = nodes.section()
        container.document = self.state.document
        nested_parse_with_titles(self.state, StringList(lines, source=f"<public-api {package}>"),
                                 container)
        return container.children


def setup(app):
    app.add_config_value("public_api_packages", [], "env")
    app.add_directive("public-api", PublicAPI)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
