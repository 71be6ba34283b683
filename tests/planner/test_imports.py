"""The planner is pure numpy/scipy: it imports where pybullet and rerun cannot be imported."""

import subprocess
import sys

PROBE = r"""
import importlib, pkgutil, sys

class Blocked:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("pybullet", "pybullet_data", "rerun", "rerun_bindings"):
            raise ImportError(f"blocked: {name}")

sys.meta_path.insert(0, Blocked())
import hfnav.planner
names = [m.name for m in pkgutil.iter_modules(hfnav.planner.__path__, "hfnav.planner.")]
for name in names:
    importlib.import_module(name)
assert not any(k.split(".")[0] in ("pybullet", "rerun") for k in sys.modules), "a blocked module was imported"
print(len(names))
"""


def test_planner_imports_without_pybullet_or_rerun(tmp_path):
    proc = subprocess.run([sys.executable, "-c", PROBE], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout) >= 10  # every planner module was imported


def test_the_blocker_really_blocks(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-c", PROBE.replace("import hfnav.planner\n", "import hfnav.planner, hfnav.sim.world\n")],
        cwd=tmp_path, capture_output=True, text=True,
    )  # fmt: skip
    # hfnav.sim.world imports pybullet only when a World is built, so it must import too ...
    assert proc.returncode == 0, proc.stderr
    proc = subprocess.run(
        [sys.executable, "-c", PROBE.replace("import hfnav.planner\n", "import hfnav.planner, hfnav.sim.rerun_log\n")],
        cwd=tmp_path, capture_output=True, text=True,
    )  # fmt: skip
    # ... while the module that owns every rerun call cannot.
    assert proc.returncode != 0 and "blocked: rerun" in proc.stderr
