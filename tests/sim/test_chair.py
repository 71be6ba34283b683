import math

import numpy as np

from hfnav.sim.chair import Chair, ChairParams, chair_urdf
from hfnav.sim.controller import ControllerSettings, PathTracker
from hfnav.sim.scenario import load_scenario
from hfnav.sim.world import PHYSICS_DT_S, World
from tests.conftest import SCENARIOS


def _open_world():
    sc = load_scenario(SCENARIOS / "gallery.toml")
    return sc, World(sc)


def test_urdf_masses_and_geometry():
    p = ChairParams()
    text = chair_urdf(p)
    assert text.count("<joint") == 6 and 'type="continuous"' in text
    assert abs(p.total_mass_kg - 135.0) < 1e-9
    assert 0.16 <= p.wheel_radius_m <= 0.18 and 0.5 <= p.track_m <= 0.6


def test_pose_is_the_axle_midpoint_not_the_centre_of_mass():
    sc, world = _open_world()
    with world:
        chair = Chair(world.client, sc.chair, (3.0, 2.0), 0.7)
        for _ in range(240):
            chair.apply(PHYSICS_DT_S)
            world.step()
        st = chair.state()
        com, _ = world.pb.getBasePositionAndOrientation(chair.body, physicsClientId=world.client)
        axle, _ = chair.world_from_base()
    np.testing.assert_allclose(st.xy_m, [3.0, 2.0], atol=0.005)
    assert abs(st.yaw_rad - 0.7) < 0.01
    assert abs(axle[2]) < 0.005  # the axle midpoint frame sits on the floor
    offset = np.linalg.norm(np.subtract(com, axle))
    assert abs(offset - np.hypot(sc.chair.com_ahead_m, sc.chair.com_height_m)) < 0.002
    assert np.hypot(com[0] - st.xy_m[0], com[1] - st.xy_m[1]) > 0.02  # the centre of mass is elsewhere


def test_limits_hold_and_the_chair_neither_tips_nor_skids():
    sc, world = _open_world()
    p = sc.chair
    with world:
        chair = Chair(world.client, p, (2.5, 2.5), 0.0)
        speeds, tilts, slips = [], [], []
        for k in range(int(6 / PHYSICS_DT_S)):
            t = k * PHYSICS_DT_S
            # A step request far beyond the limits, then a hard stop: the ramp must absorb both.
            v_req, w_req = (5.0, 3.0) if t < 3.0 else (0.0, 0.0)
            chair.limit(v_req, w_req, PHYSICS_DT_S)
            chair.apply(PHYSICS_DT_S)
            world.step()
            if k % 24 == 0:
                st = chair.state()
                speeds.append(st.v_mps)
                tilts.append(st.tilt_rad)
                lin = world.pb.getBaseVelocity(chair.body, physicsClientId=world.client)[0]
                slips.append(abs(math.hypot(lin[0], lin[1]) - abs(st.v_mps)))
        speeds = np.array(speeds)
    accel = np.abs(np.diff(speeds)) / (24 * PHYSICS_DT_S)
    assert speeds.max() <= p.max_speed_mps + 0.02
    assert accel.max() <= p.max_accel_mps2 * 1.15
    assert max(tilts) < 0.05
    assert max(slips) < 0.1


def test_odometry_tracks_ground_truth():
    sc, world = _open_world()
    with world:
        chair = Chair(world.client, sc.chair, (1.0, 1.0), 0.3)
        for k in range(int(10 / PHYSICS_DT_S)):
            t = k * PHYSICS_DT_S
            chair.limit(0.6, 0.25 if t < 5 else -0.2, PHYSICS_DT_S)
            chair.apply(PHYSICS_DT_S)
            world.step()
            chair.update_odometry(PHYSICS_DT_S)
        st = chair.state()
    travelled = 5.0
    assert np.hypot(*(st.odom_xy_m - st.xy_m)) < 0.03 * travelled
    assert abs(st.odom_yaw_rad - st.yaw_rad) < 0.1  # measured 0.06 rad: the casters and tyres slip a little


def test_tracker_stops_inside_the_goal_radius_without_oscillating():
    settings = ControllerSettings()
    path = np.array([[0.0, 0.0], [2.0, 0.0], [3.0, 1.0]])
    tracker = PathTracker(path, settings, max_speed_mps=1.0, goal_radius_m=0.2)
    xy, yaw, v = np.array([0.0, 0.0]), 0.0, 0.0
    dt = 1 / 30
    history = []
    for _ in range(30 * 20):
        v_cmd, w_cmd = tracker.command(xy, yaw, clearance_m=1.0)
        v += float(np.clip(v_cmd - v, -0.8 * dt, 0.8 * dt))
        yaw += w_cmd * dt
        xy = xy + v * dt * np.array([np.cos(yaw), np.sin(yaw)])
        history.append((v_cmd, np.hypot(*(xy - path[-1]))))
    cmds = np.array(history)
    stopped_at = int(np.argmax(cmds[:, 0] == 0.0))
    assert tracker.stopped and stopped_at > 0
    assert (cmds[stopped_at:, 0] == 0.0).all()  # latched: never restarts
    assert cmds[-1, 1] <= 0.2
    assert (cmds[:, 0] >= 0).all()  # never reverses at the goal
