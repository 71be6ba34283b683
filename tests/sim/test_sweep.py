import json
import os
import subprocess
import sys

import pytest

from hfnav.sim.sweep import aggregate, plan_tasks, run_sweep
from tests.conftest import ROOT, SCENARIOS

pytestmark = pytest.mark.slow  # simulation-heavy: `make test-fast` leaves these out

SCEN = [str(SCENARIOS / "gallery.toml"), str(SCENARIOS / "lounge.toml")]


def test_process_pool_matches_serial_and_the_plan_is_seeded():
    tasks = plan_tasks(SCEN, 3, seed=11)
    assert tasks == plan_tasks(SCEN, 3, seed=11)
    assert tasks != plan_tasks(SCEN, 3, seed=12)
    serial = run_sweep(tasks, workers=1)
    pooled = run_sweep(tasks, workers=2)
    assert serial == pooled
    agg = aggregate(pooled)
    assert {a["scenario"] for a in agg} == {"gallery", "lounge"}
    assert all(a["episodes"] == 3 and a["reach_rate"] == 1.0 and a["collisions"] == 0 for a in agg)


def test_ray_sweep_is_identical_to_the_process_pool(tmp_path):
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}

    def sweep(*extra, out):
        proc = subprocess.run(
            [sys.executable, "-m", "hfnav.tools.cli", "sweep", *SCEN, "--starts", "3", "--seed", "5", "--out", str(out), *extra],
            cwd=ROOT, env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=600,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return json.loads(out.read_text())

    pool = sweep("--workers", "2", out=tmp_path / "pool.json")
    ray = sweep("--ray", "local", "--workers", "2", out=tmp_path / "ray.json")
    assert ray["backend"] == "ray:local" and pool["backend"] == "processes:2"
    assert ray["episodes"] == pool["episodes"]
    assert ray["aggregates"] == pool["aggregates"]
    assert len(pool["episodes"]) == 6
