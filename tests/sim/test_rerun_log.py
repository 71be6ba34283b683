"""Read back every .rrd the commands write: verify it, count entity rows, find the blueprint."""

import json
import os
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from hfnav.sim.chair import ChairParams
from hfnav.sim.episode import TRACE_KEYS, EpisodeResult
from hfnav.sim.rerun_log import RunLog
from tests.conftest import ROOT, SCENARIOS

RERUN = Path(sys.executable).parent / "rerun"
ENV = {**os.environ, "RERUN_ANALYTICS": "false"}


def verify(path: Path) -> None:
    proc = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, env=ENV)
    assert proc.returncode == 0, proc.stderr


def contents(path: Path) -> tuple[Counter, str]:
    """Rows per entity path (summed over chunks) and the raw listing."""
    proc = subprocess.run([str(RERUN), "rrd", "print", str(path)], capture_output=True, text=True, env=ENV)
    assert proc.returncode == 0, proc.stderr
    rows = Counter()
    for m in re.finditer(r"with (\d+) rows .*? - (/\S+) - data columns", proc.stdout):
        rows[m.group(2)] += int(m.group(1))
    return rows, proc.stdout


def has_blueprint(listing: str) -> bool:
    return "BlueprintActivationCommand" in listing and "/container/" in listing


def hfnav(*args):
    proc = subprocess.run(
        [sys.executable, "-m", "hfnav.tools.cli", *map(str, args)], cwd=ROOT, env=ENV, capture_output=True, text=True,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


@pytest.mark.slow
def test_run_recording_has_map_fields_paths_world_control_and_learning(tmp_path):
    hfnav("run", SCENARIOS / "lounge.toml", "--out", tmp_path)
    rrd = tmp_path / "lounge.rrd"
    verify(rrd)
    rows, listing = contents(rrd)
    report = json.loads((tmp_path / "lounge.json").read_text())
    for name in ("/world/map/occupancy", "/world/map/cspace", "/world/scene/boxes", "/world/demos/0"):
        assert rows[name] == 1, name
    for ep in report["episodes"]:
        label, ticks = ep["field"], ep["control_ticks"]
        assert rows[f"/world/fields/{label}/potential"] == 1
        assert rows[f"/world/arrows/{label}"] == 1
        assert rows[f"/world/plans/{label}"] >= 1
        assert rows[f"/world/chair/{label}"] == ticks  # one pose per control tick
        for signal in (
            "v_cmd_mps",
            "v_mps",
            "omega_cmd_radps",
            "omega_radps",
            "wheel_left_radps",
            "wheel_cmd_right_radps",
            "clearance_m",
        ):
            assert rows[f"/control/{label}/{signal}"] == ticks
        assert rows[f"/world/chair/{label}/body"] == 1 and rows[f"/world/chair/{label}/wheels"] == 1
    evaluations = report["learn"]["evaluations"]
    for key in ("error", "mean_angle_rad", "max_angle_rad"):
        assert rows[f"/learning/lounge/{key}"] == evaluations
    assert rows["/world/learning/lounge/angle_error_rad"] == 1
    assert has_blueprint(listing)
    assert "TimePanel" in listing or "time_panel" in listing.lower()


@pytest.mark.slow
def test_learn_and_teleop_recordings(tmp_path):
    hfnav(
        "learn",
        SCENARIOS / "paper_circle.toml",
        "--out",
        tmp_path / "p.npz",
        "--rrd",
        tmp_path / "learn.rrd",
        "--supervision",
        "nodes",
    )
    verify(tmp_path / "learn.rrd")
    rows, listing = contents(tmp_path / "learn.rrd")
    assert rows["/learning/paper_circle/error"] >= 10 and has_blueprint(listing)

    script = tmp_path / "s.script"
    script.write_text("0.0 set 0.5 0.0\n2.0 stop\n3.0 quit\n")
    hfnav("teleop", SCENARIOS / "gallery.toml", "--out", tmp_path / "d.csv", "--input", f"script:{script}")
    verify(tmp_path / "d.rrd")
    rows, listing = contents(tmp_path / "d.rrd")
    ticks = sum(1 for ln in (tmp_path / "d.csv").read_text().splitlines() if ln and ln[0].isdigit())
    assert rows["/world/chair/teleop"] == ticks
    assert rows["/control/teleop/v_mps"] == ticks
    assert has_blueprint(listing)
    assert not any(k.startswith("/control/teleop/assist/") for k in rows)

    hfnav(
        "teleop", SCENARIOS / "gallery.toml", "--out", tmp_path / "a.csv", "--input", f"script:{script}",
        "--assist", "blend",
    )  # fmt: skip
    verify(tmp_path / "a.rrd")
    rows, listing = contents(tmp_path / "a.rrd")
    signals = ("v_user_mps", "v_assist_mps", "v_executed_mps", "omega_user_radps", "assist_weight", "reaction_lag_s",
               "refused")  # fmt: skip
    for signal in signals:
        assert rows[f"/control/teleop/assist/{signal}"] == ticks, signal
    assert rows["/control/teleop/belief/goal_1"] == ticks
    proc = subprocess.run([str(RERUN), "rrd", "print", "-vvv", str(tmp_path / "a.rrd")], capture_output=True, text=True,
                          env=ENV)  # fmt: skip
    tabs = ("assist: teleop", "weight, reaction lag, refusals and goal belief")  # the blueprint's
    assert all(tab in proc.stdout for tab in tabs)


def test_a_sixty_second_episode_logs_well_under_ten_megabytes(tmp_path):
    n = 60 * 30
    t = np.arange(n) / 30
    trace = {k: np.zeros(n) for k in TRACE_KEYS}
    trace.update(t_s=t, x_m=np.cos(t / 10) * 3, y_m=np.sin(t / 10) * 3, yaw_rad=t / 10 + np.pi / 2)
    ep = EpisodeResult("learned", True, 0, 60.0, 18.0, 0.3, "goal", trace=trace, plans=[(0, np.zeros((500, 2)))] * 20)
    log = RunLog(tmp_path / "e.rrd")
    log.log_episode("learned", ep, ChairParams())
    log.send_blueprint(["learned"])
    log.close()
    verify(tmp_path / "e.rrd")
    assert (tmp_path / "e.rrd").stat().st_size < 3_000_000
    rows, _ = contents(tmp_path / "e.rrd")
    assert rows["/world/chair/learned"] == n


def test_aborted_log_leaves_nothing(tmp_path):
    log = RunLog(tmp_path / "x.rrd")
    log.abort()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FileNotFoundError):
        (tmp_path / "x.rrd").stat()
