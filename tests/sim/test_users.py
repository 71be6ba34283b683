"""Simulated drivers: each impairment as documented, and severity 0 as the ideal driver."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hfnav.planner.field import solve_field
from hfnav.sim.chair import ChairState
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import load_scenario
from hfnav.sim.users import SimulatedUser, UserSettings, make_user
from tests.conftest import SCENARIOS


@pytest.fixture(scope="module")
def gallery():
    problem = build_problem(load_scenario(SCENARIOS / "gallery.toml"))
    return problem, solve_field(problem.cspace.occupied, problem.goal)


SWITCH = {(0.0, 0.0), (0.6, 0.0), (0.3, 0.6), (0.3, -0.6), (0.0, 0.8), (0.0, -0.8)}
# For measuring an impairment with the chair held still: a driver who never backs off.
PATIENT = UserSettings(stuck_s=math.inf)


def _state(xy, yaw):
    return ChairState(np.asarray(xy, float), yaw, np.asarray(xy, float), yaw, 0.0, 0.0, np.zeros(2), 0.0)


def _commands(user, poses, dt=1 / 30):
    return np.array([(lambda c: (c.v_mps, c.omega_radps))(user.poll(k * dt, _state(*p))) for k, p in enumerate(poses)])


def _poses(problem, n):
    """A straight drive from the start, toward the first leg of the path."""
    x0, y0 = problem.start_xy_m
    return [((x0, y0 - 0.01 * k), problem.start_yaw_rad) for k in range(n)]


@pytest.mark.parametrize("model", ["tremor", "delay", "switch", "drift"])
def test_severity_zero_is_the_ideal_driver(gallery, model):
    problem, field = gallery
    poses = _poses(problem, 120)
    ideal = _commands(make_user(problem, field, "ideal", 1.0, np.random.default_rng(0)), poses)
    zero = _commands(SimulatedUser(problem, field, model, 0.0, np.random.default_rng(0)), poses)
    if model == "switch":  # still coarse: the ideal command quantised, at once
        assert set(map(tuple, zero.round(6))) <= SWITCH
    else:
        np.testing.assert_allclose(zero, ideal, atol=1e-12)


def test_tremor_is_band_limited_noise_of_the_stated_size(gallery):
    problem, field = gallery
    n, dt = 30 * 40, 1 / 30
    poses = _poses(problem, 1) * n  # standing still: the ideal command is constant
    for severity in (0.5, 1.0):
        tremor = _commands(
            SimulatedUser(problem, field, "tremor", severity, np.random.default_rng(1), PATIENT), poses, dt
        )
        ideal = _commands(SimulatedUser(problem, field, "ideal", 0.0, np.random.default_rng(1), PATIENT), poses, dt)
        noise = tremor[:, 1] - ideal[:, 1]
        assert np.sqrt(np.mean(noise**2)) == pytest.approx(1.5 * severity, rel=0.15)
        power = np.abs(np.fft.rfft(noise)) ** 2
        freq = np.fft.rfftfreq(len(noise), dt)
        assert power[(freq >= 2.8) & (freq <= 6.2)].sum() > 0.95 * power.sum()
        np.testing.assert_array_equal(tremor[:, 0], ideal[:, 0])  # the speed is untouched


def test_delay_acts_on_what_was_seen_a_reaction_time_ago(gallery):
    problem, field = gallery
    poses = _poses(problem, 90)
    user = SimulatedUser(problem, field, "delay", 0.5, np.random.default_rng(0))
    lag_s = 0.3 + 0.7 * 0.5
    for k, pose in enumerate(poses):
        user.poll(k / 30, _state(*pose))
        seen_t = user.seen[0][0]
        assert k / 30 - lag_s - 1 / 30 - 1e-9 <= seen_t <= max(k / 30 - lag_s, 0.0) + 1e-9


def test_switch_input_holds_each_of_six_commands(gallery):
    problem, field = gallery
    rng = np.random.default_rng(2)
    poses = [
        ((problem.start_xy_m[0] + rng.normal(0, 0.05), problem.start_xy_m[1]), rng.uniform(-3, 3)) for _ in range(300)
    ]
    user = SimulatedUser(problem, field, "switch", 1.0, np.random.default_rng(0))
    cmds = _commands(user, poses)
    assert set(map(tuple, cmds.round(6))) <= SWITCH
    changes = np.flatnonzero(np.any(np.diff(cmds, axis=0) != 0, axis=1)) + 1
    assert len(changes) > 3
    assert np.diff(changes).min() / 30 >= 0.2 + 0.3 * 1.0 - 1e-9


@pytest.mark.parametrize("model", ["ideal", "tremor", "delay", "switch", "drift"])
def test_the_input_range_the_assist_is_told_is_the_fastest_turn_the_input_gives(gallery, model):
    """The switch's range is its fastest command (the assist compares within it); the others' is
    unlimited, so the assist compares them as before."""
    problem, field = gallery
    user = SimulatedUser(problem, field, model, 1.0, np.random.default_rng(0))
    if model != "switch":
        assert user.turn_range_radps == math.inf
        return
    assert user.turn_range_radps == max(abs(w) for _, w in SWITCH)
    rng = np.random.default_rng(5)
    poses = [((problem.start_xy_m[0], problem.start_xy_m[1]), rng.uniform(-3, 3)) for _ in range(200)]
    assert np.abs(_commands(user, poses)[:, 1]).max() == pytest.approx(user.turn_range_radps)


def test_drift_builds_a_bias_and_loses_gain(gallery):
    problem, field = gallery
    poses = _poses(problem, 1) * (30 * 20)
    drift = _commands(SimulatedUser(problem, field, "drift", 1.0, np.random.default_rng(4), PATIENT), poses)
    ideal = _commands(SimulatedUser(problem, field, "ideal", 0.0, np.random.default_rng(4), PATIENT), poses)
    t = np.arange(len(poses)) / 30
    gain = 1.0 - 0.6 * np.minimum(1.0, t / 15.0)
    bias = drift[:, 1] - gain * ideal[:, 1]
    np.testing.assert_allclose(np.abs(bias), 0.35 * np.minimum(1.0, t / 10.0), atol=1e-9)
    assert len(set(np.sign(bias[t > 0]))) == 1 and math.isclose(abs(bias[-1]), 0.35)


@pytest.mark.parametrize("model", ["ideal", "switch", "delay"])
def test_a_driver_whose_chair_will_not_move_backs_off_after_looking_behind(gallery, model):
    """Held still while asking to move, the driver backs off for a second after 2 s (held from
    the start, their reaction delay changes nothing), at 0.2 m/s, straight or turning, then drives
    on; with obstacles all round, they never back off."""
    problem, field = gallery
    dt, pose = 1 / 30, _poses(problem, 1)[0]
    user = SimulatedUser(problem, field, model, 1.0, np.random.default_rng(3))
    cmds = _commands(user, [pose] * (30 * 6), dt)
    back = np.flatnonzero(cmds[:, 0] < 0)
    assert len(back), "never backed off"
    assert back[0] * dt == pytest.approx(2.0, abs=0.05)
    first = back[back < back[0] + 40]  # the first back-off: one second of one command
    assert len(first) == 30 and np.all(cmds[first, 0] == -0.2)
    assert set(cmds[first, 1]) <= {0.0, 0.6, -0.6} and len(set(cmds[first, 1])) == 1
    assert (cmds[: back[0], 0] >= 0).all() and (cmds[first[-1] + 1 : first[-1] + 20, 0] >= 0).all()
    boxed = SimulatedUser(problem, field, model, 1.0, np.random.default_rng(3))
    boxed.clearance = lambda pts: np.zeros(len(np.asarray(pts).reshape(-1, 2)))  # walls all round
    assert (_commands(boxed, [pose] * (30 * 6), dt)[:, 0] >= 0).all()
