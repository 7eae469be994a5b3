"""The envs.real package layout: its sub-packages export their names, the package-level names
resolve, the console scripts point at functions, and the loopback EPick server is a test
double (not library API)."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
REAL = ROOT / "csar_torchrl" / "envs" / "real"


@pytest.mark.parametrize("package", ["csar_torchrl.envs.real", "csar_torchrl.envs.real.drivers",
                                     "csar_torchrl.envs.real.safety", "csar_torchrl.envs.real.cell",
                                     "csar_torchrl.envs.real.simulated",
                                     "csar_torchrl.envs.real.tools", "csar_torchrl.envs.sim"])
def test_every_exported_name_resolves(package):
    mod = importlib.import_module(package)
    missing = [name for name in mod.__all__ if not hasattr(mod, name)]
    assert not missing and len(set(mod.__all__)) == len(mod.__all__)


def test_envs_real_keeps_a_small_top_level():
    files = [p for p in REAL.iterdir() if p.is_file() and p.suffix == ".py"]
    assert len(files) <= 12, sorted(p.name for p in files)
    assert not (REAL / "epick_server.py").exists()
    import csar_torchrl.envs.real as real

    assert "EPickLoopbackServer" not in real.__all__


def test_console_scripts_point_at_functions():
    # (tomllib is Python >= 3.11; the section is plain `name = "module:function"` lines)
    text = (ROOT / "pyproject.toml").read_text()
    section = text.split("[project.scripts]", 1)[1].split("\n[", 1)[0]
    scripts = dict(re.findall(r'^([\w-]+) = "([\w.:]+)"$', section, flags=re.M))
    for name in ("csar-calibrate", "csar-bringup"):
        module, func = scripts[name].split(":")
        assert callable(getattr(importlib.import_module(module), func)), name
