"""The tracker's clearance lookups (exact against brute force, saturation that decides alike) and
the footprint check's opt-in settings: the comfort margin first, more rollout samples."""

from __future__ import annotations

import numpy as np
import pytest

from hfnav.planner.grid import OccupancyGrid
from hfnav.sim.controller import (
    ControllerSettings,
    PathTracker,
    check_clearance,
    checked_command,
    footprint_offsets_m,
    footprint_points_m,
    obstacle_clearance,
)


def _random_grid(rng: np.random.Generator) -> OccupancyGrid:
    occ = rng.random((30, 40)) < rng.uniform(0.01, 0.08)
    return OccupancyGrid(occ, float(rng.uniform(0.03, 0.12)), tuple(rng.uniform(-2, 2, 2)))


def _brute_force(grid: OccupancyGrid, pts: np.ndarray, *, border: bool) -> np.ndarray:
    occ = np.pad(grid.occupied, 1, constant_values=True) if border else grid.occupied
    centres = grid.ij_to_xy_m(np.argwhere(occ) - (1 if border else 0))
    d = np.abs(pts[:, None, :] - centres[None]) - 0.5 * grid.resolution_m
    return np.hypot(np.maximum(d[..., 0], 0), np.maximum(d[..., 1], 0)).min(axis=1)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("border", [False, True])
def test_clearance_is_the_exact_distance_to_the_occupied_squares(seed, border):
    rng = np.random.default_rng(seed)
    grid = _random_grid(rng)
    (x0, y0), (w, h) = grid.origin_xy_m, grid.size_xy_m
    pts = np.column_stack([rng.uniform(x0 - 0.3, x0 + w + 0.3, 500), rng.uniform(y0 - 0.3, y0 + h + 0.3, 500)])
    # Points far off the grid, and on the cell boundaries, where the lookups' windows end.
    far = np.array([[x0 - 50.0, y0], [x0 + w + 1e6, y0 + h / 2], [x0 + w / 2, y0 - 1e9]])
    edges = grid.origin_xy_m + grid.resolution_m * rng.integers(-3, 45, (100, 2)).astype(float)
    pts = np.vstack([pts, far, edges])
    res = grid.resolution_m
    for cap in (res, 2 * res):  # and a cap away from the boundaries by exactly the cap
        pts = np.vstack([pts, edges + [cap, 0.0], edges - [0.0, cap], edges + [1e-12, -1e-12]])
    exact = _brute_force(grid, pts, border=border)
    np.testing.assert_allclose(obstacle_clearance(grid, border=border)(pts), exact, rtol=0, atol=1e-12)
    for cap in (0.02, 0.1, 0.37, 5.0, res, 2 * res, 3 * res, np.inf):
        saturated = obstacle_clearance(grid, border=border, saturate_m=cap)(pts)
        # The same formula as the brute force, over the squares that can be nearer: equal bits.
        np.testing.assert_array_equal(saturated, np.minimum(exact, cap))
    with pytest.raises(ValueError):  # a point that is not finite is refused, not passed as clear
        obstacle_clearance(grid, border=border, saturate_m=0.1)(np.array([[np.nan, y0], [x0, y0]]))


def test_clearance_of_an_empty_grid():
    grid = OccupancyGrid(np.zeros((5, 5), bool), 0.1, (0.0, 0.0))
    pts = np.zeros((3, 2))
    assert np.all(np.isinf(obstacle_clearance(grid, border=False)(pts)))
    assert np.all(obstacle_clearance(grid, border=False, saturate_m=0.1)(pts) == 0.1)


@pytest.mark.parametrize("seed", range(4))
def test_the_saturated_check_decides_as_the_exact_one(seed):
    """Random poses near walls: the footprint check commands the same with either lookup."""
    rng = np.random.default_rng(seed)
    res = 0.05
    occ = np.zeros((60, 80), bool)
    occ[:2], occ[-2:], occ[:, :2], occ[:, -2:] = True, True, True, True
    for _ in range(12):
        i, j = rng.integers(4, 56), rng.integers(4, 76)
        occ[i : i + rng.integers(1, 6), j : j + rng.integers(1, 6)] = True
    grid = OccupancyGrid(occ, res, (0.0, 0.0))
    settings = ControllerSettings()
    exact = obstacle_clearance(grid, border=False)
    saturated = check_clearance(grid, settings, border=False)
    fp = footprint_offsets_m(1.0, 0.6)
    free = grid.ij_to_xy_m(np.argwhere(~occ))
    decided = 0
    for _ in range(150):
        xy = free[rng.integers(len(free))]
        yaw = float(rng.uniform(-np.pi, np.pi))
        path = xy + np.outer(np.linspace(0, 2, 30), [np.cos(rng.uniform(-np.pi, np.pi)), 1.0])
        c, s = np.cos(yaw), np.sin(yaw)
        now = float(exact(xy + fp @ np.array([[c, s], [-s, c]])).min())
        current = (float(rng.uniform(-0.2, 1.0)), float(rng.uniform(-1, 1)))
        commands = []
        for fn in (exact, saturated):
            tracker = PathTracker(path, settings, max_speed_mps=1.0, goal_radius_m=0.2, accel_limits=(0.8, 2.0))
            commands.append(tracker.command(xy, yaw, now, fn, fp, current=current))
        assert commands[0] == commands[1]
        decided += commands[0] != (0.0, 0.0)
    assert decided > 30  # the poses exercise the check, not only standing still


def _walled_grid(rng: np.random.Generator) -> OccupancyGrid:
    occ = np.zeros((100, 120), bool)
    occ[:2], occ[-2:], occ[:, :2], occ[:, -2:] = True, True, True, True
    for _ in range(14):
        i, j = rng.integers(4, 96), rng.integers(4, 116)
        occ[i : i + rng.integers(1, 6), j : j + rng.integers(1, 6)] = True
    return OccupancyGrid(occ, 0.05, (0.0, 0.0))


def _poses_clear_of(grid, fn, fp, rng, n, margin_m):
    """Of ``n`` seeded random poses on ``grid``'s free cells, those whose footprint ``fp`` keeps
    ``margin_m`` by the clearance ``fn``: ``(xy, yaw, clearance)``."""
    free = grid.ij_to_xy_m(np.argwhere(~grid.occupied))
    for _ in range(n):
        xy = free[rng.integers(len(free))]
        yaw = float(rng.uniform(-np.pi, np.pi))
        c, s = np.cos(yaw), np.sin(yaw)
        now = float(fn(xy + fp @ np.array([[c, s], [-s, c]])).min())
        if now >= margin_m:
            yield xy, yaw, now


@pytest.mark.parametrize("seed", range(3))
def test_comfort_first_keeps_the_comfort_margin_wherever_a_command_can(seed):
    """Random poses near walls, asked to drive on (0.1 m/s or more), with ``comfort_first``: where
    some forward command keeps the 0.10 m comfort margin over the rollout, the check's command
    keeps it too, and is the cheapest that does; a slow turn that keeps only the 4 cm hard margin
    never wins over it, however much cheaper (the default order lets it: the poses include such
    cases, and there the default's command differs)."""
    from hfnav.sim.controller import rollout_clearance

    rng = np.random.default_rng(seed)
    grid = _walled_grid(rng)
    settings = ControllerSettings(comfort_first=True)
    fn = check_clearance(grid, settings, border=False)
    fp = footprint_offsets_m(1.0, 0.6)
    limits = (0.8, 2.0)
    kept, contested = 0, 0
    for xy, yaw, now in _poses_clear_of(grid, fn, fp, rng, 600, settings.footprint_margin_m):
        v, omega = float(rng.uniform(0.1, 1.0)), float(rng.uniform(-1.5, 1.5))
        current = (float(rng.uniform(0.0, 1.0)), float(rng.uniform(-1, 1)))
        got = checked_command(
            settings, xy, yaw, v, omega, now_m=now, clearance_fn=fn, offsets_m=fp, current=current, accel_limits=limits
        )
        # Every forward candidate the check considers, each rolled out on its own.
        cands = np.array(
            [(v * fv, omega + dw) for fv in (1.0, 0.7, 0.4, 0.15, 0.0) for dw in (0, -0.4, 0.4, -0.8, 0.8)]
        )
        # A command too small to move the footprint (1 cm/s) is no candidate.
        cands = cands[np.abs(cands[:, 0]) + np.hypot(*fp.T).max() * np.abs(cands[:, 1]) >= 0.01]
        worst = rollout_clearance(settings, xy, yaw, cands, fn, fp, current=current, accel_limits=limits)
        comfort = min(settings.comfort_margin_m, now)
        cost = (cands[:, 0] - v) ** 2 + 0.3 * (cands[:, 1] - omega) ** 2
        ok = worst >= comfort
        if not ok.any():
            continue
        best = cands[np.flatnonzero(ok)[np.argmin(cost[ok])]]
        assert got == pytest.approx(tuple(best), abs=1e-12)
        kept += 1
        # A slow command keeping only the hard margin was cheaper than every comfortable one: the
        # default order takes it instead.
        hard_only = (np.abs(cands[:, 0]) < 0.1) & (worst >= min(settings.footprint_margin_m, now)) & ~ok
        if hard_only.any() and cost[hard_only].min() < cost[ok].min():
            contested += 1
            default = checked_command(
                ControllerSettings(comfort_first=False), xy, yaw, v, omega, now_m=now, clearance_fn=fn, offsets_m=fp, current=current,
                accel_limits=limits,
            )  # fmt: skip
            assert default != got
    assert kept > 100 and contested >= 1  # the poses reach the contested case, not only open floor


@pytest.mark.parametrize("omega", [-1.2, 0.6, 1.2])
def test_more_rollout_samples_see_a_corner_sweep_past_an_obstacle_between_six(omega):
    """Turning in place, a footprint corner sweeps an arc; an obstacle point on that arc, placed
    midway between where the default six samples over the horizon put the corner, is missed by
    them (about 0.07 m at 1.2 rad/s) and seen by 24."""
    from hfnav.sim.controller import rollout_clearance

    settings = ControllerSettings()
    fp = footprint_offsets_m(1.0, 0.6)
    corner = fp[np.argmax(np.hypot(*fp.T) + 1e-9 * fp[:, 0] + 1e-6 * np.sign(omega) * fp[:, 1])]
    radius, start = float(np.hypot(*corner)), float(np.arctan2(corner[1], corner[0]))
    coarse = abs(omega) * settings.check_horizon_s / 6
    angle = start + np.sign(omega) * 2.5 * coarse  # midway between the coarse samples 2 and 3
    obstacle = radius * np.array([np.cos(angle), np.sin(angle)])

    def clearance_fn(pts):
        return np.hypot(*(np.asarray(pts) - obstacle).T)

    def worst(s):
        return rollout_clearance(
            s, np.zeros(2), 0.0, np.array([[0.0, omega]]), clearance_fn, fp, current=(0.0, omega),
            accel_limits=(np.inf, np.inf),
        )[0]  # fmt: skip

    # Six samples leave the corner 2 r sin(coarse / 4) from the point (0.07 m at 1.2 rad/s; other
    # outline points may come a little nearer).
    six = 2 * radius * np.sin(coarse / 4)
    assert worst(ControllerSettings(rollout_samples=6)) > 0.6 * six >= worst(settings)


@pytest.mark.parametrize("seed", range(3))
def test_the_check_never_returns_a_command_too_small_to_move_but_a_stop(seed):
    """Over seeded random poses and requests near walls (speeds and turn rates near zero
    included), the check's command either moves the footprint at 1 cm/s or more, or is exactly a
    stop: a turn in place at a few mrad/s holds the chair as a stop does, and must be told apart.
    A request that small itself comes back as it is or as a stop, never as a turn (the other way,
    at 0.4 rad/s, was the first version's answer)."""
    rng = np.random.default_rng(seed)
    grid = _walled_grid(rng)
    settings = ControllerSettings()
    fn = check_clearance(grid, settings, border=False)
    fp = footprint_offsets_m(0.9, 0.64)
    reach = float(np.hypot(*fp.T).max())
    stops = small = 0
    for xy, yaw, now in _poses_clear_of(grid, fn, fp, rng, 300, settings.footprint_margin_m):
        v = float(rng.choice([rng.uniform(-0.005, 0.005), rng.uniform(0.05, 1.0)]))
        omega = float(rng.choice([rng.uniform(-0.01, 0.01), rng.uniform(-1.5, 1.5)]))
        got = checked_command(
            settings, xy, yaw, v, omega, now_m=now, clearance_fn=fn, offsets_m=fp, current=(v, omega),
            accel_limits=(0.8, 2.0), comfort_margin_m=float(rng.uniform(0.04, 0.1)), reverse=bool(rng.random() < 0.5),
        )  # fmt: skip
        if abs(v) + reach * abs(omega) < 0.01:
            assert got in ((v, omega), (0.0, 0.0))  # a request too small to move: never a larger command
            small += 1
        elif got == (0.0, 0.0):
            stops += 1
        else:
            assert abs(got[0]) + reach * abs(got[1]) >= 0.01, got
    assert stops >= 1 and small >= 10  # the poses reach the check's last resort, and tiny requests


def test_a_chair_wedged_in_a_doorway_turns_out_rather_than_standing_still():
    """Traced from a shared-control drive (the apartment's kitchen door, a drifting driver blended
    with the assist): driving on came closer to the door's jamb at the chair's rear corner, and the
    cheapest candidate keeping the margins was a turn in place at 3 mrad/s, which held the chair for
    46 s without a refusal. Turning right at the asked speed keeps the margin, and is taken."""
    from hfnav.sim.controller import rollout_clearance
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario
    from tests.conftest import SCENARIOS

    problem = build_problem(load_scenario(SCENARIOS / "apartment.toml"))
    sc = problem.scenario
    ctl = sc.controller
    fn = check_clearance(problem.grid, ctl, border=False)
    fp = footprint_offsets_m(sc.chair.length_m, sc.chair.width_m)
    accel = (sc.chair.max_accel_mps2, sc.chair.max_yaw_accel_radps2)
    xy, yaw, asked, current, comfort = np.array([5.4115, 5.3111]), -0.0492, (0.1229, 0.0028), (0.0, 0.0028), 0.0863
    now = float(fn(footprint_points_m(xy, yaw, fp)).min())
    assert 0.085 < now < 0.09
    got = checked_command(
        ctl, xy, yaw, *asked, now_m=now, clearance_fn=fn, offsets_m=fp, current=current, accel_limits=accel,
        comfort_margin_m=comfort, reverse=False,
    )  # fmt: skip
    assert got[0] == pytest.approx(asked[0]) and got[1] < -0.3
    kept = rollout_clearance(ctl, xy, yaw, np.array([got]), fn, fp, current=current, accel_limits=accel)[0]
    assert kept >= min(comfort, now)


def test_a_chair_driving_itself_creeps_out_of_a_corner_where_it_cannot_turn():
    """Traced from a validation drive (gallery_v2 driven back, on a wall-following profile): the
    plan led back past the chair's rear, it backed off towards the north wall, and there, 0.52 m
    from the east wall, it could not turn on the spot, and the check stood it still (backing off
    further ranks after standing still) for 10 s. With ``creep`` it creeps forward on a tight arc
    the way it was asked to turn, keeping the hard margin; without it (a user's command) the check
    still stands it still."""
    from hfnav.sim.controller import rollout_clearance
    from hfnav.sim.planning import build_problem
    from hfnav.sim.scenario import load_scenario
    from tests.conftest import SCENARIOS

    problem = build_problem(load_scenario(SCENARIOS / "validation" / "gallery_v2_return.toml"))
    sc = problem.scenario
    ctl = sc.controller
    fn = check_clearance(problem.grid, ctl, border=False, geometry=problem.obstacles)
    fp = footprint_offsets_m(sc.chair.length_m, sc.chair.width_m)
    accel = (sc.chair.max_accel_mps2, sc.chair.max_yaw_accel_radps2)
    xy, yaw, asked = np.array([8.4, 8.21]), -np.pi / 2, (0.0, -4.87)
    now = float(fn(footprint_points_m(xy, yaw, fp)).min())
    common = dict(now_m=now, clearance_fn=fn, offsets_m=fp, current=(0.0, 0.0), accel_limits=accel)
    assert checked_command(ctl, xy, yaw, *asked, **common) == (0.0, 0.0)
    got = checked_command(ctl, xy, yaw, *asked, **common, creep=True)
    assert got[0] == pytest.approx(0.15) and got[1] < 0.0  # forward, turning right as asked
    kept = rollout_clearance(ctl, xy, yaw, np.array([got]), fn, fp, current=(0.0, 0.0), accel_limits=accel)[0]
    assert kept >= min(ctl.footprint_margin_m, now)


@pytest.mark.parametrize("seed", range(2))
def test_creeping_changes_only_a_refusal_and_keeps_the_hard_margin(seed):
    """Random poses near walls and random requests: with ``creep`` the check answers as without it,
    except where it refused (0, 0); there it either still refuses or creeps forward slowly, and
    that command keeps the hard margin over the rollout."""
    from hfnav.sim.controller import rollout_clearance

    rng = np.random.default_rng(seed)
    grid = _walled_grid(rng)
    settings = ControllerSettings()
    fn = check_clearance(grid, settings, border=False)
    fp = footprint_offsets_m(1.0, 0.6)
    limits = (0.8, 2.0)
    crept = 0
    for xy, yaw, now in _poses_clear_of(grid, fn, fp, rng, 400, 0.0):
        v, omega = float(rng.choice([0.0, rng.uniform(0.0, 1.0)])), float(rng.uniform(-3, 3))
        kw = dict(now_m=now, clearance_fn=fn, offsets_m=fp, current=(0.0, 0.0), accel_limits=limits)
        plain = checked_command(settings, xy, yaw, v, omega, **kw)
        got = checked_command(settings, xy, yaw, v, omega, **kw, creep=True)
        if plain != (0.0, 0.0) or got == (0.0, 0.0):
            assert got == plain
            continue
        crept += 1
        assert got[0] == pytest.approx(0.15) and abs(got[1]) <= 0.6
        kept = rollout_clearance(settings, xy, yaw, np.array([got]), fn, fp, current=(0.0, 0.0), accel_limits=limits)
        assert kept[0] >= min(settings.footprint_margin_m, now)
    assert crept >= 1  # the poses reach a refusal that creeping resolves
