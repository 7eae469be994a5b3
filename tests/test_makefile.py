"""The Makefile's VENV handling, read with ``make -n`` (a dry run: nothing is installed or run)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _venv(tmp_path: Path, stamp: str | None) -> Path:
    venv = tmp_path / "shared-venv"
    (venv / "bin").mkdir(parents=True)
    python = venv / "bin" / "python"
    python.write_text("#!/bin/sh\nexit 0\n")
    python.chmod(0o755)
    if stamp is not None:
        (venv / ".csar_torchrl-installed").write_text(stamp + "\n")
    return venv


def _dry_run(target: str, venv: Path) -> str:
    env = {k: v for k, v in os.environ.items()
           if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL", "VENV")}
    proc = subprocess.run(["make", "-n", "-s", "-C", str(ROOT), target, f"VENV={venv}"],
                          capture_output=True, text=True, env=env, timeout=60, check=True)
    return proc.stdout


@pytest.mark.parametrize("stamp", ["/elsewhere/another-clone", None], ids=["other", "none"])
@pytest.mark.parametrize("target", ["docs", "lint", "demo", "bench", "clean"])
def test_a_shared_venv_of_another_clone_is_never_reinstalled(tmp_path, target, stamp):
    venv = _venv(tmp_path, stamp)
    commands = _dry_run(target, venv)
    assert "pip install --quiet" not in commands and '-e ".' not in commands  # nothing installed
    assert f"rm -rf {venv}" not in commands
    if target == "docs":
        assert f'PYTHONPATH="{ROOT}' in commands and "-m sphinx" in commands
        assert "lacks sphinx" in commands  # refuses (names the fix) rather than install


def test_test_still_installs_this_clone_into_a_shared_venv(tmp_path):
    """CI (.ci/run) runs every fresh clone against one shared VENV with `make test`."""
    venv = _venv(tmp_path, "/elsewhere/another-clone")
    commands = _dry_run("test", venv)
    assert 'pip install --quiet -e ".[dev]"' in commands
    assert "reinstalling" in commands and "/elsewhere/another-clone" in commands
    assert f"{ROOT}" in commands.split("pip install --quiet -e")[1]  # the new stamp


def test_this_clones_own_venv_installs_the_docs_extra(tmp_path):
    venv = _venv(tmp_path, str(ROOT))
    commands = _dry_run("docs", venv)
    assert 'pip install --quiet -e ".[docs]"' in commands
    assert "PYTHONPATH" not in commands
    missing = _dry_run("docs", tmp_path / "missing-venv")
    assert "-m venv" in missing and 'pip install --quiet -e ".[dev]"' in missing
