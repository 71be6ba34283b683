import json
import os
import pty
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hfnav.sim.demo_csv import DemoCsvError, read_demo_csv
from hfnav.sim.teleop import KeyLatch, ScriptError, parse_script
from tests.conftest import ROOT, SCENARIOS


def _env():
    return dict(os.environ)


def teleop_argv(out, source: str, *extra: str) -> list[str]:
    """The command line of a recording of the gallery scenario into ``out``."""
    cmd = ["teleop", str(SCENARIOS / "gallery.toml"), "--out", str(out), "--input", source, *extra]
    return [sys.executable, "-m", "hfnav.tools.cli", *cmd]


def test_key_latch_steps_and_stops():
    latch = KeyLatch()
    for k in ("w", "up", "w", "a", "left", "d"):
        latch.press(k)
    assert latch.v_mps == pytest.approx(0.3) and latch.omega_radps == pytest.approx(0.15)
    latch.press(" ")
    assert latch.v_mps == 0 and latch.omega_radps == 0
    latch.press("q")
    assert latch.quit


def test_script_errors_name_file_and_line(tmp_path):
    p = tmp_path / "s.script"
    p.write_text("0.0 set 0.5 0.0\n1.0 fly\n")
    with pytest.raises(ScriptError, match=r"s\.script:2"):
        parse_script(p)
    p.write_text("1.0 set 0.5 0.0\n0.5 stop\n")
    with pytest.raises(ScriptError, match="non-decreasing"):
        parse_script(p)


@pytest.mark.slow
# Under pytest-xdist the worker has threads, and Python 3.12+ warns at fork(); the child only
# changes directory and execs, so nothing a thread holds is used in it.
@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded, use of fork:DeprecationWarning")
@pytest.mark.parametrize("assist", ["off", "blend"])
def test_terminal_teleop_through_a_pty(tmp_path, assist):
    out = tmp_path / "demo.csv"
    pid, fd = pty.fork()
    if pid == 0:  # the child: hfnav teleop on the pty's terminal
        os.chdir(ROOT)
        os.execve(sys.executable, teleop_argv(out, "terminal", "--assist", assist), _env())
    try:
        deadline = time.time() + 60
        buf = b""
        while b"keys:" not in buf and time.time() < deadline:  # wait until it reads keys
            if select.select([fd], [], [], 0.5)[0]:
                buf += os.read(fd, 4096)
        for key in (b"w", b"w", b"w", b"w", b"w"):  # latched speed 0.5 m/s, straight on
            os.write(fd, key)
            time.sleep(0.05)
        time.sleep(2.5)
        os.write(fd, b" ")
        time.sleep(1.0)
        os.write(fd, b"q")
        while time.time() < deadline:
            try:
                if select.select([fd], [], [], 0.5)[0] and not os.read(fd, 4096):
                    break
            except OSError:
                break
    finally:
        _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    rec = read_demo_csv(out)
    assert rec.header["input"] == "terminal" and rec.assist == assist
    assert abs(rec.columns["v_mps"][-1]) < 0.02
    if assist == "blend":
        user, executed = rec.columns["v_user_mps"], rec.columns["v_executed_mps"]
        assert user.max() == pytest.approx(0.5, abs=1e-6)
        assert executed.max() <= 0.5 + 1e-6  # never faster than asked
        assert rec.columns["assist_weight"].max() > 0.3  # it helped
        assert rec.header["assist_max_lag_s"] == "1.2" and rec.header["assist_release_s"] == "0.4"
        stop = int(np.flatnonzero((user == 0) & (np.arange(len(user)) > np.argmax(user)))[0])
        assert executed[stop] == 0.0 and rec.columns["omega_executed_radps"][stop] == 0.0  # a stop at once
        return
    v_cmd = rec.columns["v_cmd_mps"]
    assert v_cmd.max() == pytest.approx(0.5, abs=1e-6)
    # The gallery start faces -y: five presses of w drive straight down the left wall, then stop.
    dx, dy = rec.xy_m[-1] - rec.xy_m[0]
    assert abs(dx) < 0.05 and -2.0 < dy < -0.8
    assert abs(rec.yaw_rad[-1] - rec.yaw_rad[0]) < 0.05
    assert abs(rec.columns["v_mps"][-1]) < 0.02


def _recording(tmp_path, out):
    script = tmp_path / "long.script"
    script.write_text("0.0 set 0.4 0.0\n200.0 quit\n")
    proc = subprocess.Popen(
        teleop_argv(out, f"script:{script}"),
        cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    deadline = time.time() + 60
    while time.time() < deadline:
        temps = list(out.parent.glob(f".{out.name}.*.tmp"))
        # 60 recorded ticks: count the data rows, not the header's lines.
        if temps and sum(ln[:1].isdigit() for ln in temps[0].read_text().splitlines()) >= 60:
            return proc, temps[0]
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("the recording did not start")


@pytest.mark.slow
def test_interrupted_recording_is_kept_and_a_killed_one_still_loads(tmp_path):
    # SIGTERM ends the recording like q: both files move into place, no temporary file stays.
    out = tmp_path / "term" / "demo.csv"
    out.parent.mkdir()
    proc, _ = _recording(tmp_path, out)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    rec = read_demo_csv(out)
    assert len(rec.t_s) >= 50 and out.with_suffix(".rrd").exists()
    assert sorted(p.name for p in out.parent.iterdir()) == ["demo.csv", "demo.rrd"]
    # SIGKILL leaves no chance to clean up: the temporary CSV, flushed every tick, still loads.
    out = tmp_path / "kill" / "demo.csv"
    out.parent.mkdir()
    proc, temp = _recording(tmp_path, out)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    assert not out.exists()
    rec = read_demo_csv(temp)
    assert len(rec.t_s) >= 50
    np.testing.assert_allclose(np.diff(rec.t_s), 1 / 30, atol=1e-5)


def test_existing_recording_is_not_overwritten(tmp_path):
    out = tmp_path / "demo.csv"
    out.write_text("keep me")
    script = tmp_path / "s.script"
    script.write_text("0.0 set 0.0 0.0\n0.5 quit\n")
    args = teleop_argv(out, f"script:{script}")
    proc = subprocess.run(args, cwd=ROOT, env=_env(), capture_output=True, text=True, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2 and "--force" in proc.stderr
    assert out.read_text() == "keep me"
    assert (
        subprocess.run(
            [*args, "--force"], cwd=ROOT, env=_env(), capture_output=True, stdin=subprocess.DEVNULL
        ).returncode
        == 0
    )
    assert read_demo_csv(out).t_s[0] == 0.0


@pytest.mark.slow
def test_script_demo_feeds_learn_and_run(tmp_path):
    """Script input -> recorded CSV -> ``hfnav run`` learns from it -> the learned chair, from the
    recording's start, reproduces it within 0.25 m without a collision."""
    script = tmp_path / "s.script"
    # Wall-following as a user would script it (the shipped gallery demo's commands).
    script.write_text((SCENARIOS / "demos" / "gallery_wall_follow.script").read_text())
    csv = tmp_path / "demo.csv"
    proc = subprocess.run(
        teleop_argv(csv, f"script:{script}"),
        cwd=ROOT, env=_env(), capture_output=True, text=True, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert csv.with_suffix(".rrd").exists()
    text = (SCENARIOS / "gallery.toml").read_text().replace('file = "demos/gallery_wall_follow.csv"', f'file = "{csv}"')
    scen = tmp_path / "g.toml"
    scen.write_text(text)
    out = tmp_path / "runs"
    proc = subprocess.run(
        [sys.executable, "-m", "hfnav.tools.cli", "run", str(scen), "--out", str(out)],
        cwd=ROOT, env=_env(), capture_output=True, text=True, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads((out / "gallery.json").read_text())
    assert report["learn"] and report["scenario_file"] == str(scen)
    learned = {e["field"]: e for e in report["episodes"]}["learned"]
    assert learned["reached_goal"] and learned["collisions"] == 0
    assert learned["hausdorff_to_demo_m"] <= 0.25


def test_demo_csv_validation(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text("# a: b\nt_s,x_m,y_m,yaw_rad\n0,0,0,0\n")
    with pytest.raises(DemoCsvError, match="at least two"):
        read_demo_csv(p)
    p.write_text("t_s,x_m,y_m,yaw_rad\n0,0,0,0\n1,0,x,0\n")
    with pytest.raises(DemoCsvError, match="non-numeric"):
        read_demo_csv(p)


def test_assisted_teleop_in_a_scene_without_a_goal_names_its_places(tmp_path):
    """No goal: with --assist the rooms and doorways are the candidates, recorded in the header;
    without it the missing goal is one clear line."""
    script = tmp_path / "s.script"
    script.write_text("0.0 set 0.5 0.0\n3.0 quit\n")
    out = tmp_path / "free.csv"
    base = [sys.executable, "-m", "hfnav.tools.cli", "teleop", str(SCENARIOS / "apartment_free.toml")]
    run = dict(cwd=ROOT, env=_env(), capture_output=True, text=True, stdin=subprocess.DEVNULL)
    proc = subprocess.run([*base, "--out", str(out), "--input", f"script:{script}", "--assist", "blend"], **run)
    assert proc.returncode == 0, proc.stderr
    rec = read_demo_csv(out)
    places = rec.header["assist_goals"].split("; ")
    assert sum(p.startswith("room") for p in places) == 3 and sum(p.startswith("door") for p in places) == 3
    assert rec.xy_m[-1][0] > rec.xy_m[0][0] + 0.5  # it drove
    # Unassisted, a scene without a goal is simply driven; the header lists no places.
    other = tmp_path / "plain.csv"
    proc = subprocess.run([*base, "--out", str(other), "--input", f"script:{script}"], **run)
    assert proc.returncode == 0, proc.stderr
    assert "assist_goals" not in read_demo_csv(other).header


DEMOS = sorted(p for p in SCENARIOS.rglob("demos/*.csv"))


def _header(path) -> dict:
    out = {}
    for line in path.read_text().splitlines():
        if not line.startswith("# "):
            break
        key, _, value = line[2:].partition(": ")
        out[key] = value
    return out


def test_every_shipped_demonstration_names_its_scenario_and_its_script():
    """A shipped demonstration is recorded by driving, from a script kept beside it."""
    assert len(DEMOS) >= 27
    for csv in DEMOS:
        head = _header(csv)
        assert (ROOT / head["scenario_file"]).is_file(), csv
        source = head["input"]
        assert source.startswith("script:"), csv
        script = ROOT / source.removeprefix("script:")
        assert script.is_file() and script.parent == csv.parent, csv


@pytest.mark.slow
@pytest.mark.parametrize("csv", DEMOS, ids=lambda p: p.stem)
def test_a_shipped_demonstration_is_reproduced_by_its_script(csv, tmp_path):
    """Replaying the script in the same scenario drives the recorded path again (to 1 cm), over
    its first 4 s (the whole drive costs the suite a minute more, for the same provenance)."""
    head = _header(csv)
    out = tmp_path / "again.csv"
    cmd = ["teleop", head["scenario_file"], "--out", str(out), "--input", head["input"], "--max-duration-s", "4"]
    proc = subprocess.run(
        [sys.executable, "-m", "hfnav.tools.cli", *cmd],
        cwd=ROOT, env=_env(), capture_output=True, text=True, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    then, now = read_demo_csv(csv), read_demo_csv(out)
    n = len(now.t_s)
    assert n >= 4 * 30 and len(then.t_s) > n  # 4 s at 30 Hz, of a longer drive
    assert np.abs(then.t_s[:n] - now.t_s).max() < 1e-6
    assert np.abs(then.xy_m[:n] - now.xy_m).max() <= 0.01 and np.ptp(now.xy_m, axis=0).max() > 0.3  # it moved
