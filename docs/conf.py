"""Sphinx configuration: guides in Markdown (MyST), the API reference from the docstrings.

Build with ``make docs`` (warnings are errors). The API pages (``docs/api/``) use the
``public-api`` directive of ``docs/_ext/public_api.py``: each package's ``__all__`` at its public
import path.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.abspath(".."))
sys.path.insert(0, os.path.abspath("_ext"))

project = "csar_torchrl"
author = "csar_torchrl developers"
copyright = "2026, csar_torchrl developers"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.intersphinx",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "public_api",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build", "_autosummary"]

# The API reference, by topic (docs/api/*.md); a name exported by several of these packages is
# documented at the deepest one.
public_api_packages = [
    "csar_torchrl.envs", "csar_torchrl.envs.sim", "csar_torchrl.envs.real",
    "csar_torchrl.modules", "csar_torchrl.objectives", "csar_torchrl.data",
    "csar_torchrl.json_files", "csar_torchrl.atomic_io", "csar_torchrl.consensus",
    "csar_torchrl.training", "csar_torchrl.experiments",
]

# Links to the upstream docs. Each project's inventory is fetched from its site; without a
# network (this build runs offline too) the empty local inventory is the working alternative,
# so the -W build passes and those names are plain text instead of links.
_OFFLINE_INVENTORY = "_intersphinx/empty.inv"
intersphinx_mapping = {
    name: (url, (None, _OFFLINE_INVENTORY))
    for name, url in {
        "python": "https://docs.python.org/3/",
        "torch": "https://pytorch.org/docs/stable/",
        "torchrl": "https://pytorch.org/rl/stable/",
        "tensordict": "https://pytorch.org/tensordict/stable/",
    }.items()
}
intersphinx_timeout = 5
# fetch again on every build: an offline build's empty inventory is never kept as the cache
intersphinx_cache_limit = 0

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
# Hardware SDKs are optional extras; the docs build without them.
autodoc_mock_imports = ["rtde_control", "rtde_receive", "dashboard_client", "pyk4a",
                        "pyrealsense2", "wandb"]
napoleon_google_docstring = True
napoleon_numpy_docstring = False
myst_heading_anchors = 3
suppress_warnings = ["myst.xref_missing"]

html_theme = "alabaster"
html_title = "csar_torchrl"
