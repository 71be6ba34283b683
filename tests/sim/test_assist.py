"""Shared control: the user's authority, the intent filter, the safety filter and the blend."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hfnav.sim.assist import AssistSettings, build_assistant
from hfnav.sim.controller import check_clearance, footprint_offsets_m, rollout_clearance
from hfnav.sim.planning import build_problem
from hfnav.sim.scenario import load_scenario

ROOM = """name = "room"
[scene]
wall_height_m = 1.0
[[scene.walls]]
from_xy_m = [0, 0]
to_xy_m = [10, 0]
thickness_m = 0.15
[[scene.walls]]
from_xy_m = [10, 0]
to_xy_m = [10, 6]
thickness_m = 0.15
[[scene.walls]]
from_xy_m = [10, 6]
to_xy_m = [0, 6]
thickness_m = 0.15
[[scene.walls]]
from_xy_m = [0, 6]
to_xy_m = [0, 0]
thickness_m = 0.15
[grid]
resolution_m = 0.1
[task]
start_xy_m = [1.5, 3.0]
start_yaw_rad = 0.0
goal_xy_m = GOALS
"""


@pytest.fixture(scope="module")
def two_goals(tmp_path_factory):
    path = tmp_path_factory.mktemp("room") / "room.toml"
    path.write_text(ROOM.replace("GOALS", "[[9.0, 1.2], [9.0, 4.8]]"))
    return build_problem(load_scenario(path))


@pytest.fixture(scope="module")
def one_goal(tmp_path_factory):
    path = tmp_path_factory.mktemp("room1") / "room.toml"
    path.write_text(ROOM.replace("GOALS", "[9.0, 3.0]"))
    return build_problem(load_scenario(path))


def _drive(assistant, xy, yaw, user_fn, seconds, dt=1 / 30):
    """Kinematic unicycle driven by the executed command; the steps, one per tick."""
    xy, steps, current = np.array(xy, float), [], (0.0, 0.0)
    for k in range(int(round(seconds / dt))):
        user = user_fn(k * dt, xy, yaw)
        now = assistant.footprint_clearance_m(xy, yaw)
        step = assistant.step(xy, yaw, user, now_m=now, current=current, dt_s=dt)
        v, w = step.executed
        xy = xy + v * dt * np.array([math.cos(yaw + 0.5 * w * dt), math.sin(yaw + 0.5 * w * dt)])
        yaw = yaw + w * dt
        current = step.executed
        steps.append((step, xy.copy(), yaw))
    return steps


def _toward(goal_xy, speed=0.6):
    def user(t, xy, yaw):
        want = math.atan2(goal_xy[1] - xy[1], goal_xy[0] - xy[0])
        return speed, 2.0 * math.atan2(math.sin(want - yaw), math.cos(want - yaw))

    return user


@pytest.mark.parametrize("mode", ["off", "safety", "blend"])
def test_a_stop_is_obeyed_at_once_and_nothing_moves_without_a_command(two_goals, mode):
    assistant = build_assistant(two_goals, AssistSettings(mode=mode))
    rng = np.random.default_rng(3)
    free = two_goals.cspace.ij_to_xy_m(np.argwhere(~two_goals.cspace.occupied))
    for k in range(40):
        xy, yaw = free[rng.integers(len(free))], float(rng.uniform(-np.pi, np.pi))
        now = assistant.footprint_clearance_m(xy, yaw)
        if k % 2:  # drive a little first, so the filter has a history
            assistant.step(xy, yaw, (0.6, 0.3), now_m=now, current=(0.6, 0.3), dt_s=1 / 30)
        step = assistant.step(xy, yaw, (0.0, 0.0), now_m=now, current=(0.5, 0.2), dt_s=1 / 30)
        assert step.executed == (0.0, 0.0) and step.weight == 0.0
        assert np.isclose(step.belief.sum(), 1.0) and (step.belief > 0).all()


def test_the_belief_finds_the_goal_headed_for_and_follows_a_change_of_mind(two_goals):
    assistant = build_assistant(two_goals, AssistSettings(mode="off"))
    north, south = (
        two_goals.goal_xy_m[np.argmax(two_goals.goal_xy_m[:, 1])],
        two_goals.goal_xy_m[np.argmin(two_goals.goal_xy_m[:, 1])],
    )
    k_north = int(np.argmax(two_goals.goal_xy_m[:, 1]))
    steps = _drive(assistant, (1.5, 3.0), 0.0, _toward(north), 3.0)
    assert steps[-1][0].belief[k_north] > 0.9
    _, xy, yaw = steps[-1]
    steps = _drive(assistant, xy, yaw, _toward(south), 3.0)
    flipped = [k for k, (s, _, _) in enumerate(steps) if s.belief[1 - k_north] > 0.5]
    assert flipped and flipped[0] / 30 < 2.5  # seconds to change its mind


def _shaky(goal_xy, amplitude_radps=1.5, hz=4.0):
    """Toward the goal with a tremor on the turn rate: zero-mean errors the assist should take."""
    steady = _toward(goal_xy)

    def user(t, xy, yaw):
        v, w = steady(t, xy, yaw)
        return v, w + amplitude_radps * math.sin(2 * math.pi * hz * t)

    return user


def test_a_sustained_turn_elsewhere_is_followed_within_a_second(one_goal):
    assistant = build_assistant(one_goal, AssistSettings(mode="blend"))
    steps = _drive(assistant, (1.5, 3.0), 0.0, _shaky(one_goal.goal_xy_m[0]), 2.0)
    assert np.mean([s.weight for s, _, _ in steps[-15:]]) > 0.5  # a shaky command toward it: it assists
    _, xy, yaw = steps[-1]
    turn = _drive(assistant, xy, yaw, lambda t, xy, yaw: (0.5, 0.8), 1.5)
    after = [s.executed[1] for s, _, _ in turn[30:]]  # from 1 s on
    assert min(after) > 0.85 * 0.8


def test_a_driver_who_needs_no_help_gets_none(one_goal):
    """Assist as needed: a command that does what the assist would do is executed as given."""
    settings = AssistSettings(mode="blend")
    assert settings.need_rad > 0
    assistant = build_assistant(one_goal, settings)
    last = [None]

    def like_the_assist(t, xy, yaw):  # the assist's own command of the tick before
        return (0.6, last[0][1]) if last[0] is not None else _toward(one_goal.goal_xy_m[0])(t, xy, yaw)

    xy, yaw, current = np.array([1.5, 3.0]), 0.0, (0.0, 0.0)
    weights, same = [], []
    for _ in range(90):
        user = like_the_assist(0.0, xy, yaw)
        step = assistant.step(xy, yaw, user, now_m=assistant.footprint_clearance_m(xy, yaw), current=current,
                              dt_s=1 / 30)  # fmt: skip
        last[0] = step.assist
        v, w = current = step.executed
        xy = xy + v / 30 * np.array([math.cos(yaw), math.sin(yaw)])
        yaw += w / 30
        weights.append(step.weight)
        same.append(abs(v - user[0]) <= 0.05 and abs(w - user[1]) <= 0.1)
    assert np.mean(weights[30:]) < 0.1 and np.mean(same[30:]) > 0.95
    # The same drive with the help given regardless of need: the assist takes the command.
    always = build_assistant(one_goal, AssistSettings(mode="blend", need_rad=0.0))
    step = always.step(xy, yaw, (0.6, 0.0), now_m=always.footprint_clearance_m(xy, yaw), current=(0.6, 0.0),
                       dt_s=1 / 30)  # fmt: skip
    assert step.weight > 0.5


def test_the_blend_keeps_the_comfort_margin_for_its_own_share_only(tmp_path):
    """With no weight the blend is the safety filter (the hard margin); with weight, the check
    keeps the hard margin plus the assist's share of the way to the comfort margin, and where
    that refuses the blend, the user's own command is filtered as safety filters it."""
    from hfnav.sim.controller import checked_command

    (tmp_path / "room.toml").write_text(ROOM.replace("GOALS", "[9.0, 0.7]"))  # along the south wall
    one_goal = build_problem(load_scenario(tmp_path / "room.toml"))
    ctl, chair = one_goal.scenario.controller, one_goal.scenario.chair
    offsets = footprint_offsets_m(chair.length_m, chair.width_m)
    check = check_clearance(one_goal.grid, ctl, border=False, geometry=one_goal.obstacles)
    accel = (chair.max_accel_mps2, chair.max_yaw_accel_radps2)
    rng = np.random.default_rng(5)
    differs = refused_blends = 0
    for _ in range(60):  # poses along the south wall, heading roughly along it
        xy = np.array([rng.uniform(2.0, 7.0), rng.uniform(0.5, 0.65)])
        yaw = float(rng.uniform(-0.3, 0.0))
        user = (float(rng.uniform(0.3, 0.8)), float(rng.uniform(-0.9, -0.3)))  # toward the wall
        kw = dict(current=(user[0], 0.0), dt_s=1 / 30)
        safety = build_assistant(one_goal, AssistSettings(mode="safety"))
        no_weight = build_assistant(one_goal, AssistSettings(mode="blend", max_weight=0.0))
        now = safety.footprint_clearance_m(xy, yaw)
        passed = safety.step(xy, yaw, user, now_m=now, **kw).executed
        assert no_weight.step(xy, yaw, user, now_m=now, **kw).executed == passed
        full = build_assistant(one_goal, AssistSettings(mode="blend", max_weight=0.5, need_rad=0.0))
        step = full.step(xy, yaw, user, now_m=now, **kw)
        w = step.weight
        blended = (w * step.assist[0] + (1 - w) * user[0], w * step.assist[1] + (1 - w) * user[1])
        margin = ctl.footprint_margin_m + w / 0.5 * (ctl.comfort_margin_m - ctl.footprint_margin_m)
        expected = checked_command(
            ctl, xy, yaw, *blended, now_m=now, clearance_fn=check, offsets_m=offsets, current=kw["current"],
            accel_limits=accel, comfort_margin_m=margin, reverse=False,
        )  # fmt: skip
        if expected == (0.0, 0.0) and w > 0:
            refused_blends += 1
            expected = passed  # the blend refused: the user's own command, as safety filters it
        assert step.executed == expected
        hard = checked_command(
            ctl, xy, yaw, *blended, now_m=now, clearance_fn=check, offsets_m=offsets, current=kw["current"],
            accel_limits=accel, comfort_margin_m=ctl.footprint_margin_m, reverse=False,
        )  # fmt: skip
        differs += hard != expected
    assert differs >= 5  # the poses are near enough the wall for the margin to matter
    assert refused_blends >= 5  # and so are they for the fallback to the user's own command


def test_safety_passes_a_clear_command_and_stops_short_of_a_wall(one_goal):
    assistant = build_assistant(one_goal, AssistSettings(mode="safety"))
    xy, yaw = np.array([4.0, 3.0]), 0.0
    step = assistant.step(xy, yaw, (0.6, 0.2), now_m=assistant.footprint_clearance_m(xy, yaw), current=(0.6, 0.2),
                          dt_s=1 / 30)  # fmt: skip
    assert step.executed == (0.6, 0.2)  # minimal intervention: nothing to do here
    sc, ctl = one_goal.scenario, one_goal.scenario.controller
    offsets = footprint_offsets_m(sc.chair.length_m, sc.chair.width_m)
    check = check_clearance(one_goal.grid, ctl, border=False, geometry=one_goal.obstacles)
    accel = (sc.chair.max_accel_mps2, sc.chair.max_yaw_accel_radps2)
    for x in (8.8, 9.0, 9.2):  # facing the east wall, close
        xy = np.array([x, 3.0])
        now = assistant.footprint_clearance_m(xy, 0.0)
        step = assistant.step(xy, 0.0, (0.8, 0.0), now_m=now, current=(0.3, 0.0), dt_s=1 / 30)
        assert step.executed != (0.8, 0.0)
        kept = rollout_clearance(
            ctl, xy, 0.0, np.array([step.executed]), check, offsets, current=(0.3, 0.0), accel_limits=accel
        )[0]
        assert kept >= min(ctl.footprint_margin_m, now) - 1e-9
        assert step.executed[0] >= 0.0  # the assist never reverses for a user who does not


@pytest.mark.parametrize("mode", ["safety", "blend"])
def test_a_users_clear_reverse_is_executed_as_given(one_goal, mode):
    """Minimal intervention holds for reversing too: a reverse that keeps the margins is not
    traded for a turn on the spot (the check's cost of reversing is for reverses not asked for)."""
    assistant = build_assistant(one_goal, AssistSettings(mode=mode))
    rng = np.random.default_rng(11)
    for _ in range(20):
        xy, yaw = np.array([rng.uniform(3.0, 7.0), rng.uniform(2.0, 4.0)]), float(rng.uniform(-math.pi, math.pi))
        user = (-float(rng.uniform(0.05, 0.3)), float(rng.uniform(-0.3, 0.3)))
        now = assistant.footprint_clearance_m(xy, yaw)
        step = assistant.step(xy, yaw, user, now_m=now, current=user, dt_s=1 / 30)
        assert step.executed == user


@pytest.mark.parametrize("mode", ["safety", "blend"])
def test_a_slow_reverse_near_a_wall_is_never_made_faster(one_goal, mode):
    assistant = build_assistant(one_goal, AssistSettings(mode=mode))
    rng = np.random.default_rng(12)
    for _ in range(300):  # within a metre of the walls, facing anywhere
        xy = np.array([rng.choice([rng.uniform(0.6, 1.6), rng.uniform(8.4, 9.4)]), rng.uniform(0.6, 5.4)])
        yaw = float(rng.uniform(-math.pi, math.pi))
        user = (-float(rng.uniform(0.021, 0.14)), float(rng.uniform(-0.5, 0.5)))
        now = assistant.footprint_clearance_m(xy, yaw)
        step = assistant.step(xy, yaw, user, now_m=now, current=(0.0, 0.0), dt_s=1 / 30)
        assert user[0] - 1e-12 <= step.executed[0] <= 0.0


def test_blend_never_drives_faster_than_asked(two_goals):
    assistant = build_assistant(two_goals, AssistSettings(mode="blend"))
    rng = np.random.default_rng(5)
    xy, yaw = np.array([1.5, 3.0]), 0.0
    for _ in range(200):
        user = (float(rng.uniform(0.0, 0.8)), float(rng.uniform(-1.0, 1.0)))
        now = assistant.footprint_clearance_m(xy, yaw)
        step = assistant.step(xy, yaw, user, now_m=now, current=user, dt_s=1 / 30)
        assert 0.0 <= step.executed[0] <= user[0] + 1e-12
        v, w = step.executed
        xy, yaw = xy + v / 30 * np.array([math.cos(yaw), math.sin(yaw)]), yaw + w / 30


def test_with_no_goal_the_assist_infers_among_the_rooms_and_doorways():
    from hfnav.sim.planning import TaskError
    from tests.conftest import SCENARIOS

    sc = load_scenario(SCENARIOS / "apartment_free.toml")
    with pytest.raises(TaskError, match="no goal"):
        build_problem(sc)
    problem = build_problem(sc, places_as_goals=True)
    kinds = problem.place_kinds
    assert kinds.count("room") == 3 and kinds.count("door") == 3 and len(kinds) == len(problem.goal_xy_m)
    # Drive from the living room toward the kitchen's doorway (x 5, y 0.9-2.1): the belief goes to
    # the places that way (the doorway, the kitchen behind it and the kitchen's far doorway share
    # the route until it parts), then, driving on toward the kitchen, to the kitchen.
    goals, kind = problem.goal_xy_m, np.array(kinds)
    doors, rooms = np.flatnonzero(kind == "door"), np.flatnonzero(kind == "room")
    door = doors[np.argmin(np.hypot(*(goals[doors] - (5.0, 1.5)).T))]
    kitchen = rooms[np.argmin(np.hypot(*(goals[rooms] - (7.5, 1.8)).T))]
    far_door = doors[np.argmin(np.hypot(*(goals[doors] - (7.8, 3.5)).T))]
    assert abs(goals[door, 0] - 5.0) < 0.5 and 0.9 < goals[door, 1] < 2.1
    assert goals[kitchen, 0] > 5.0 and goals[kitchen, 1] < 3.5 and goals[far_door, 1] > 3.0
    assistant = build_assistant(problem, AssistSettings(mode="blend"))
    steps = _drive(assistant, (1.0, 1.2), 0.0, _toward(goals[door]), 4.0)
    last = steps[-1][0].belief
    assert last[door] + last[kitchen] + last[far_door] > 0.8
    _, xy, yaw = steps[-1]
    steps = _drive(assistant, xy, yaw, _shaky(goals[kitchen]), 6.0)
    assert steps[-1][0].belief.argmax() == kitchen and steps[-1][0].belief[kitchen] > 0.6
    assert max(s.weight for s, _, _ in steps) > 0.3  # and it helps a shaky command once it is sure


def test_tiny_tolerances_do_not_overflow(one_goal):
    """A tolerance of 1e-300 rad (a clinician's extreme setting) releases the help; no overflow."""
    assistant = build_assistant(one_goal, AssistSettings(mode="blend", agreement_rad=1e-300, need_rad=1e-300))
    xy, yaw = np.array([3.0, 3.0]), 0.0
    for _ in range(5):
        step = assistant.step(xy, yaw, (0.5, 0.3), now_m=assistant.footprint_clearance_m(xy, yaw), current=(0.5, 0.3),
                              dt_s=1 / 30)  # fmt: skip
    assert step.weight == 0.0 and all(math.isfinite(c) for c in step.executed)


def _smooth_turn_rates(rng, seconds, dt=1 / 30):
    """A seeded smooth turn-rate signal (n,): six sinusoids of 0.1-0.8 Hz, about 0.6 rad/s RMS."""
    t = np.arange(int(round(seconds / dt))) * dt
    f, phase, amp = rng.uniform(0.1, 0.8, 6), rng.uniform(0, 2 * np.pi, 6), rng.uniform(0.2, 0.5, 6)
    return (amp[:, None] * np.sin(2 * np.pi * f[:, None] * t + phase[:, None])).sum(axis=0)


def test_the_reaction_lag_is_the_delay_of_a_late_user_and_zero_for_others():
    from hfnav.sim.assist import ReactionLag

    rng = np.random.default_rng(11)
    for _ in range(12):
        delay = int(rng.integers(0, 34))  # ticks, up to 1.1 s
        assist = _smooth_turn_rates(rng, 14.0)
        user = np.concatenate([np.zeros(delay), assist[: len(assist) - delay]]) + rng.normal(0, 0.05, len(assist))
        lag = ReactionLag(AssistSettings())
        for a, u in zip(assist, user, strict=True):
            then = lag.update((0.6, u), (0.6, a), 1 / 30)
        assert abs(lag.ticks - delay) <= 1, (lag.ticks, delay)
        assert then == (0.6, float(assist[-1 - lag.ticks]))
        # A user who drives their own way (unrelated to the assist) has no lag.
        other = _smooth_turn_rates(rng, 14.0)
        lag = ReactionLag(AssistSettings())
        for a, u in zip(assist, other, strict=True):
            lag.update((0.6, u), (0.6, a), 1 / 30)
        assert lag.ticks == 0
    # Turned off, it returns the assist's present command.
    lag = ReactionLag(AssistSettings(lag_max_s=0.0))
    for a, u in zip(assist, user, strict=True):
        assert lag.update((0.6, u), (0.6, a), 1 / 30) == (0.6, float(a))
    assert lag.lag_s == 0.0


def test_the_lags_evidence_is_its_belief_smoothed_not_its_fit():
    """``evidence`` (which tightens the tolerance) follows whether a lag is believed, low-passed
    with ``agreement_time_s``, however well a lag fits short of belief (a user half-late,
    half-prompt, like a switch user's coarse commands): each tick it is at most what that many
    believed ticks can build up. A lag believed throughout gives 0.9 within a second, and once it
    is given up the evidence is under 0.1 within a second, never jumping."""
    from hfnav.sim.assist import ReactionLag

    rng = np.random.default_rng(5)
    dt = 1 / 30
    rate = dt / AssistSettings().agreement_time_s
    for _ in range(8):
        assist = _smooth_turn_rates(rng, 12.0)
        delay = int(rng.integers(10, 34))
        late = np.concatenate([np.zeros(delay), assist[: len(assist) - delay]])
        mix = float(rng.uniform(0.3, 0.6))  # the share of the command that is late
        user = mix * late + (1 - mix) * assist + rng.normal(0, 0.05, len(assist))
        lag, believed = ReactionLag(AssistSettings()), 0
        for a, u in zip(assist, user, strict=True):
            lag.update((0.6, u), (0.6, a), dt)
            believed += lag.ticks > 0
            assert 0.0 <= lag.evidence <= 1.0 - (1.0 - rate) ** believed + 1e-12
    assist = _smooth_turn_rates(rng, 16.0)
    user = np.concatenate([np.zeros(30), assist[:-30]])  # 1 s late, then their own way
    user[300:] = _smooth_turn_rates(rng, 16.0)[300:]
    lag, trace, ticks = ReactionLag(AssistSettings()), [], []
    for a, u in zip(assist, user, strict=True):
        lag.update((0.6, u), (0.6, a), dt)
        trace.append(lag.evidence)
        ticks.append(lag.ticks > 0)
    ticks = np.array(ticks)
    on = int(np.nonzero(~ticks[:300])[0][-1]) + 1  # the belief that lasts to the change
    off = 300 + int(np.argmin(ticks[300:]))
    assert on < 100 and ticks[on:off].all() and not ticks[off:].any()
    assert trace[on + 30] >= 0.9 and trace[off + 30] <= 0.1
    assert np.abs(np.diff(trace)).max() <= rate + 1e-12
    # No lag model, or none believed: no evidence; a new tick length starts again.
    for settings in (AssistSettings(lag_max_s=0.0), AssistSettings(lag_gain=0.0)):
        lag = ReactionLag(settings)
        for a, u in zip(assist[:300], user[:300], strict=True):
            lag.update((0.6, u), (0.6, a), dt)
        assert lag.evidence == 0.0
    lag = ReactionLag(AssistSettings())
    for a, u in zip(assist[:300], user[:300], strict=True):
        lag.update((0.6, u), (0.6, a), dt)
    assert lag.evidence > 0.9
    lag.update((0.6, 0.1), (0.6, 0.1), 1 / 20)
    assert lag.evidence == 0.0


def _late_copy(assistant, lag_s=1.0, dt=1 / 30):
    """A user who answers the assist's own turn rate ``lag_s`` late, at 0.6 m/s."""
    seen = []
    step = assistant.step

    def recording_step(*args, **kwargs):
        out = step(*args, **kwargs)
        seen.append(out.assist[1])
        return out

    assistant.step = recording_step

    def user(t, xy, yaw):
        k = len(seen) - int(round(lag_s / dt))
        return 0.6, seen[k] if k >= 0 else 0.0

    return user


def test_a_late_user_is_helped_and_still_released_within_a_second(one_goal):
    """A user 1 s late is recognised (their late answers are not taken for disagreement) and still
    takes the command back within a second when they turn elsewhere."""
    assistant = build_assistant(one_goal, AssistSettings(mode="blend"))
    steps = _drive(assistant, (1.5, 3.0), 1.0, _late_copy(assistant), 4.0)
    assert abs(assistant.lag.lag_s - 1.0) <= 0.1
    assert np.mean([s.weight for s, _, _ in steps[-15:]]) > 0.5
    _, xy, yaw = steps[-1]
    turn = _drive(assistant, xy, yaw, lambda t, xy, yaw: (0.5, 0.8), 1.5)
    after = [s.executed[1] for s, _, _ in turn[30:]]  # from 1 s on
    assert min(after) > 0.85 * 0.8


@pytest.mark.parametrize("manoeuvre", [(0.0, 1.0), (0.0, -1.0), (-0.3, 0.8)])
def test_a_late_user_who_turns_on_the_spot_or_reverses_then_drives_on_keeps_authority(one_goal, manoeuvre):
    """After a turn on the spot (whose ticks enter the lag's history) or a reverse (after which
    the history starts again), the assist's command from before it does not pass for agreement."""
    assistant = build_assistant(one_goal, AssistSettings(mode="blend"))
    steps = _drive(assistant, (1.5, 3.0), 1.0, _late_copy(assistant), 4.0)
    assert assistant.lag.lag_s > 0.5
    _, xy, yaw = steps[-1]
    steps = _drive(assistant, xy, yaw, lambda t, xy, yaw: manoeuvre, 2.0)
    _, xy, yaw = steps[-1]
    on = _drive(assistant, xy, yaw, lambda t, xy, yaw: (0.5, 0.0), 3.0)
    assert np.mean([s.weight for s, _, _ in on[:30]]) < 0.3
    turned = abs(math.remainder(on[-1][2] - yaw, 2 * math.pi))
    assert turned < math.radians(30)


def _simulated(problem, model="switch", severity=1.0):
    """A simulated driver of sim/users.py toward ``problem``'s goal, as a ``user(t, xy, yaw)``."""
    from types import SimpleNamespace

    from hfnav.planner.field import solve_field
    from hfnav.sim.users import make_user

    driver = make_user(problem, solve_field(problem.cspace.occupied, problem.goal), model, severity,
                       np.random.default_rng(0))  # fmt: skip

    def user(t, xy, yaw):
        latch = driver.poll(t, SimpleNamespace(xy_m=xy, yaw_rad=yaw))
        return latch.v_mps, latch.omega_radps

    return user, driver


def test_a_late_drivers_turn_on_the_spot_is_steadied(one_goal):
    """The simulated driver who reacts 1 s late (sim/users.py, severity 1), starting faced away
    from the way, turns on the spot back and forth without end (the heading loop's gain times
    the lag exceeds pi/2) and never leaves the start. The blend, braking the turn once it has
    learnt the lag, steadies it, and the chair drives off toward the goal."""
    for yaw0 in (2.5, -2.0, 3.0):
        reached_x = {}
        for max_weight in (0.0, 0.85):
            assistant = build_assistant(one_goal, AssistSettings(mode="blend", max_weight=max_weight))
            user, _ = _simulated(one_goal, "delay")
            steps = _drive(assistant, (1.5, 3.0), yaw0, user, 12.0)
            reached_x[max_weight] = steps[-1][1][0]
        assert reached_x[0.0] < 2.0, yaw0  # still at the start (x = 1.5 m)
        assert reached_x[0.85] > 4.5, yaw0


def test_on_the_spot_the_assist_only_brakes_the_users_turn(one_goal):
    """Over seeded random turns on the spot, from fresh and from a believed 1 s lag: the executed
    turn rate has the user's sign and at most their size, and the chair does not move off."""
    rng = np.random.default_rng(7)
    for late in (False, True):
        assistant = build_assistant(one_goal, AssistSettings(mode="blend"))
        xy, yaw = (1.5, 3.0), float(rng.uniform(-np.pi, np.pi))
        if late:
            steps = _drive(assistant, xy, 1.0, _late_copy(assistant), 4.0)
            assert assistant.lag.lag_s > 0.5
            _, xy, yaw = steps[-1]
        for _ in range(6):
            w = float(rng.choice([-1, 1]) * rng.uniform(0.06, 1.5))
            v = float(rng.uniform(-0.02, 0.02))
            steps = _drive(assistant, xy, yaw, lambda t, xy, yaw, c=(v, w): c, 1.0)
            for step, _, _ in steps:
                ve, we = step.executed
                assert we * w >= 0 and abs(we) <= abs(w) + 1e-12
                assert ve * v >= 0 and abs(ve) <= abs(v) + 1e-12
                # What is logged as the assist's command is the brake that was blended.
                assert step.assist[1] * w >= 0 and abs(step.assist[1]) <= abs(w) + 1e-12
            _, xy, yaw = steps[-1]


@pytest.mark.parametrize("rate_radps", [0.1, 0.2, 0.3, 0.5, -0.3])
@pytest.mark.parametrize("before", ["fresh", "driven", "late"])
def test_a_gentle_turn_on_the_spot_of_the_users_own_is_executed_as_given(one_goal, rate_radps, before):
    """A gentle sustained turn on the spot that the assist did not ask for is the user's, fresh,
    after driving toward the goal (and a stop), or after a drive whose 1 s lag the blend believes:
    only a late answer to the assist's own turn is braked, so from 1.3 s on it is followed."""
    assistant = build_assistant(one_goal, AssistSettings(mode="blend"))
    xy, yaw = (1.5, 3.0), 0.0
    if before != "fresh":
        user = _toward((9.0, 3.0)) if before == "driven" else _late_copy(assistant)
        steps = _drive(assistant, xy, 0.3, user, 2.0 if before == "driven" else 4.0)
        _, xy, yaw = steps[-1]
        if before == "late":
            assert assistant.lag.lag_s > 0.5
        _, xy, yaw = _drive(assistant, xy, yaw, lambda t, xy, yaw: (0.0, 0.0), 0.2)[-1]
    steps = _drive(assistant, xy, yaw, lambda t, xy, yaw: (0.0, rate_radps), 5.0)
    # A late answer is what the assist asked for a lag ago: at most the longest lag (1.2 s) of
    # the turn's start is braked.
    assert all(s.executed[1] / rate_radps >= 0.95 for s, _, _ in steps[39:])
    assert (steps[-1][2] - yaw) / (5.0 * rate_radps) >= (0.95 if before != "late" else 0.9)


def test_a_late_answer_to_a_turn_on_the_spot_while_moving_off_is_agreement(one_goal):
    """The +-pi of "the user drives on where the assist would turn on the spot" holds for the
    present assist command, not for the past one a late user is answering: they answer its turn
    rate, already moving off."""
    assistant = build_assistant(one_goal, AssistSettings(mode="blend"))
    assert abs(assistant._dpsi((0.0, 1.0), (0.3, 1.0))) == pytest.approx(math.pi)
    assert assistant._dpsi((0.0, 1.0), (0.3, 1.0), spot_rule=False) == 0.0
    assert assistant._dpsi((0.2, 1.0), (0.3, 0.4)) == pytest.approx(0.6)


def test_a_turn_on_the_spot_elsewhere_is_followed_within_a_second(one_goal):
    """A sustained turn on the spot away from the way is the user's: within about a second the
    chair turns at their rate, for a prompt user and for one whose 1 s lag the blend believes."""
    for late in (False, True):
        assistant = build_assistant(one_goal, AssistSettings(mode="blend"))
        xy, yaw = (1.5, 3.0), 0.0
        if late:
            steps = _drive(assistant, xy, 1.0, _late_copy(assistant), 4.0)
            assert assistant.lag.lag_s > 0.5
            _, xy, yaw = steps[-1]
        turn = _drive(assistant, xy, yaw, lambda t, xy, yaw: (0.0, 0.8), 2.0)
        after = [s.executed[1] for s, _, _ in turn[30:]]  # from 1 s on (measured: 0 s prompt, 0.8 s late)
        assert min(after) > 0.85 * 0.8, late


@pytest.mark.parametrize("mode", ["off", "safety", "blend"])
def test_a_non_finite_command_is_a_stop_and_leaves_the_belief_untouched(two_goals, mode):
    assistant = build_assistant(two_goals, AssistSettings(mode=mode))
    xy, yaw = np.array([2.0, 3.0]), 0.0
    now = assistant.footprint_clearance_m(xy, yaw)
    for bad in ((0.0, math.nan), (0.0, math.inf), (0.5, math.nan), (math.inf, 0.0), (-math.inf, 0.3)):
        step = assistant.step(xy, yaw, bad, now_m=now, current=(0.0, 0.0), dt_s=1 / 30)
        assert step.executed == (0.0, 0.0) and step.weight == 0.0
        assert np.isfinite(step.belief).all()
    step = assistant.step(xy, yaw, (0.5, 0.0), now_m=now, current=(0.0, 0.0), dt_s=1 / 30)
    assert all(math.isfinite(c) for c in step.executed) and step.executed[0] > 0
    assert np.isfinite(step.belief).all() and step.belief.sum() == pytest.approx(1.0)


@pytest.mark.parametrize(("rate_radps", "within_ticks"), [(0.8, 30), (0.6, 60)])
def test_a_late_user_once_released_stays_released(one_goal, rate_radps, within_ticks):
    """While a late user turns elsewhere the lag stops being believed; the tolerance eases with
    the evidence instead of jumping back, so the help does not re-engage (with a jump it pulled
    a 0.6 rad/s turn back to 0.65 of its rate after the release). A gentler turn is let go later."""
    assistant = build_assistant(one_goal, AssistSettings(mode="blend"))
    steps = _drive(assistant, (1.5, 3.0), 1.0, _late_copy(assistant), 4.0)
    assert assistant.lag.lag_s > 0.5
    _, xy, yaw = steps[-1]
    turn = _drive(assistant, xy, yaw, lambda t, xy, yaw: (0.5, rate_radps), 5.0)
    assert turn[-1][0].lag_s == 0.0  # the lag was given up on the way
    rates = np.array([s.executed[1] for s, _, _ in turn])
    released = int(np.argmax(rates >= 0.85 * rate_radps))
    assert 0 < released <= within_ticks and rates[released:].min() >= 0.85 * rate_radps


@pytest.mark.parametrize("yaw0", [2.5, -2.0, 1.0])
def test_a_switch_drivers_lag_is_believed_once_compared_within_the_switchs_range(one_goal, yaw0):
    """The severity-1 switch driver answers 0.8 s late, turning at most 0.8 rad/s. Compared with
    the assist's turn rate as the switch can give it, that lag is believed on most ticks and the
    chair arrives no later (measured: 79-87% of ticks, 0.2 s sooner); compared unclipped, every
    lag differs from the switch's commands by more than the cost's cap and none is believed."""
    arrived, believed = {}, {}
    for reach in (math.inf, None):
        user, driver = _simulated(one_goal)
        reach = driver.turn_range_radps if reach is None else reach
        assistant = build_assistant(one_goal, AssistSettings(mode="blend", turn_range_radps=reach))
        steps = _drive(assistant, (1.5, 3.0), yaw0, user, 16.0)
        lags = np.array([s.lag_s for s, _, _ in steps])
        believed[reach] = (np.mean(lags > 0), np.median(lags[lags > 0]) if (lags > 0).any() else 0.0)
        arrived[reach] = next(k for k, (_, xy, _) in enumerate(steps) if np.hypot(*(xy - one_goal.goal_xy_m[0])) < 0.2)
    assert driver.turn_range_radps == 0.8
    assert believed[math.inf][0] == 0.0
    assert believed[0.8][0] > 0.7 and abs(believed[0.8][1] - 0.8) <= 0.1
    assert arrived[0.8] <= arrived[math.inf]


@pytest.mark.parametrize(
    ("command", "within_s"), [((0.5, 0.8), 1.0), ((0.3, 0.6), 1.5), ((0.3, -0.6), 1.5), ((0.0, 0.8), 1.0),
                              ((0.0, -0.8), 1.0), ((0.6, 0.0), 1.0)],
)  # fmt: skip
def test_a_switch_driver_compared_within_its_range_still_takes_the_command_back(one_goal, command, within_s):
    """After 5 s of the switch driver, with their lag believed, a command elsewhere, held, is
    executed within 15% of its turn rate for good: within a second, or 1.5 s for a forward-turn
    at 0.6 rad/s, which the tolerance holds longer. Measured: at most 0.8 s for (0.5, 0.8), 1.43 s
    for the forward-turns, 0.27 s straight on, at once on the spot; compared unclipped, where no
    lag is believed, 1.0, 1.8 and 2.03 s, and at once."""
    for yaw0 in (1.0, -1.2, 2.5):
        user, driver = _simulated(one_goal)
        assistant = build_assistant(one_goal, AssistSettings(mode="blend", turn_range_radps=driver.turn_range_radps))
        steps = _drive(assistant, (1.5, 3.0), yaw0, user, 5.0)
        assert assistant.lag.lag_s > 0.5
        _, xy, yaw = steps[-1]
        turn = _drive(assistant, xy, yaw, lambda t, xy, yaw: command, 3.0)
        rates = np.array([s.executed[1] for s, _, _ in turn])
        close = np.abs(rates - command[1]) <= 0.15 * max(abs(command[1]), 0.1)
        released = next((k for k in range(len(close)) if close[k:].all()), len(close))
        assert released / 30 <= within_s, (yaw0, released / 30)


def test_driving_straight_on_against_a_fast_turn_is_compared_unclipped(one_goal):
    """Driving straight on is as far from the assist's fast turn as it is, whatever the input's
    range: from a fresh start the drive is the same with and without a range, tick for tick."""
    for yaw0 in (1.2, -0.9):
        executed = []
        for reach in (math.inf, 0.8):
            assistant = build_assistant(one_goal, AssistSettings(mode="blend", turn_range_radps=reach))
            steps = _drive(assistant, (1.5, 3.0), yaw0, lambda t, xy, yaw: (0.6, 0.0), 3.0)
            executed.append([s.executed for s, _, _ in steps])
        assert executed[0] == executed[1]


def test_the_givable_turn_is_clipped_only_the_users_way():
    from hfnav.sim.assist import givable_turn

    rng = np.random.default_rng(3)
    assist, user = rng.normal(0, 1.5, 200), rng.choice([-0.6, 0.0, 0.6], 200)
    out = givable_turn(assist, user, 0.8)
    same = assist * user > 0
    np.testing.assert_array_equal(out[~same], assist[~same])
    np.testing.assert_array_equal(out[same], np.clip(assist[same], -0.8, 0.8))
    np.testing.assert_array_equal(givable_turn(assist, user, math.inf), assist)


def test_the_tolerance_a_lag_tightens_is_the_clinicians_own(one_goal):
    """With a lag believed the tolerance is a share of ``agreement_rad``: a clinician's smaller
    tolerance stays smaller."""
    from hfnav.sim.assist import ReactionLag

    assert AssistSettings().agreement_rad * AssistSettings().lag_agreement_share == pytest.approx(0.5)
    assistant = build_assistant(one_goal, AssistSettings(mode="blend", agreement_rad=1e-3))
    steps = _drive(assistant, (1.5, 3.0), 1.0, _late_copy(assistant), 4.0)
    assert max(s.weight for s, _, _ in steps) < 0.05
    lag = ReactionLag(AssistSettings(lag_time_s=600.0))
    for k in range(40):  # the first ticks of a very slow estimate never index past the history
        lag.update((0.6, float(np.sin(k / 5))), (0.6, float(np.cos(k / 5))), 1 / 30)
    lag.interrupt()
    assert lag.update((0.6, 0.1), (0.6, 0.2), 1 / 30) == (0.6, 0.2)
    lag.update((0.6, float("nan")), (0.6, 0.3), 1 / 30)
    lag.update((0.6, 0.3), (0.6, float("inf")), 1 / 30)
    lag.update((0.6, 0.3), (0.6, 0.2), 1 / 30)
    assert np.isfinite(lag.cost).all()


@pytest.mark.parametrize("field", ["still_mps", "still_radps"])
def test_a_negative_stop_threshold_is_refused(field):
    with pytest.raises(ValueError, match="still_mps and still_radps"):
        AssistSettings(**{field: -0.01})


def _against_the_south_wall(assistant, clear_m=0.05):
    """A pose alongside the room's south wall (yaw 0), its footprint just ``clear_m`` from it."""
    for y in np.arange(0.2, 1.5, 0.005):
        xy = np.array([5.0, y])
        if assistant.footprint_clearance_m(xy, 0.0) >= clear_m:
            return xy
    raise AssertionError("no pose alongside the wall")


@pytest.mark.parametrize("mode", ["safety", "blend"])
def test_a_command_the_check_stops_is_flagged_refused_and_no_other(one_goal, mode):
    """A turn on the spot alongside a wall would swing a corner into the margin: the chair stops,
    and the step says it refused. Driving on along the wall, a stop, or the same turn in the open
    are not refusals."""
    assistant = build_assistant(one_goal, AssistSettings(mode=mode))
    xy = _against_the_south_wall(assistant)
    now = assistant.footprint_clearance_m(xy, 0.0)

    def step(at, user, current=(0.0, 0.0)):
        return assistant.step(at, 0.0, user, now_m=assistant.footprint_clearance_m(at, 0.0), current=current,
                              dt_s=1 / 30)  # fmt: skip

    for w in (0.8, -0.8, 0.3):
        turn = step(xy, (0.0, w))
        assert turn.executed == (0.0, 0.0) and turn.refused, (w, now)
    along = step(xy, (0.3, 0.0), current=(0.3, 0.0))
    assert along.executed[0] > 0 and not along.refused
    assert not step(xy, (0.0, 0.0)).refused
    open_turn = step(np.array([5.0, 3.0]), (0.0, 0.8))
    assert open_turn.executed[1] > 0 and not open_turn.refused
    off = build_assistant(one_goal, AssistSettings(mode="off"))
    assert not off.step(xy, 0.0, (0.0, 0.8), now_m=now, current=(0.0, 0.0), dt_s=1 / 30).refused
