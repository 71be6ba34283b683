"""The install is namespaced: only hfnav.* is importable, and the command reports its version."""

import subprocess
import sys
from importlib.metadata import version

import pytest


@pytest.mark.parametrize("name", ["planner", "sim", "tools"])
def test_bare_folder_names_do_not_import_from_outside_the_repository(tmp_path, name):
    proc = subprocess.run([sys.executable, "-c", f"import {name}"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode != 0 and "ModuleNotFoundError" in proc.stderr


def test_namespaced_packages_import_from_anywhere(tmp_path):
    code = "import hfnav.planner.field, hfnav.sim.scenario, hfnav.tools.cli; print('ok')"
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_version(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "hfnav.tools.cli", "--version"], cwd=tmp_path, capture_output=True, text=True
    )
    assert proc.returncode == 0 and proc.stdout.strip() == f"hfnav {version('hfnav')}"
