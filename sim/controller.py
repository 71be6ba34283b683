"""Path tracking for the chair: a look-ahead point on the field's extracted path.

Pure logic (no PyBullet): poses in, ``(v, omega)`` out.

* Heading: toward a look-ahead point ``lookahead_m`` ahead of the path point closest to the
  chair (searched forward from the last one, so a path that doubles back is not cut short).
* Speed: reduced with the heading error, near obstacles (by clearance), and when approaching
  the goal (``v <= sqrt(2 a d)``), so the chair arrives without overshoot.
* Footprint check: the 2D field plans for a disc of the chair's half width, but the chair is
  a rectangle whose corners swing out when it turns in a doorway. Each tick, a small set of
  commands around the tracking command is rolled out over ``check_horizon_s`` and the one
  closest to it whose footprint keeps ``footprint_margin_m`` from every obstacle is taken (the
  obstacle-footprint critic of DWB-style controllers). Driving on (at 0.1 m/s or more) it prefers
  commands that keep ``comfort_margin_m`` (0.10 m) and falls back to the hard
  ``footprint_margin_m`` only where no command can, as in a tight doorway; turning in place keeps
  the hard margin. ``footprint_check = false`` turns it off.
* Stopping: inside ``goal_radius_m`` the controller latches a stop and never restarts. Regulated
  Pure Pursuit oscillates at the goal because the look-ahead point collapses onto a goal the
  robot has overshot and it turns back; here the look-ahead never extends past the goal, the
  approach speed vanishes at it, and the latch removes any chance of turning back.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from hfnav.planner.raster import ObstacleGeometry, rectangle_clearance

__all__ = [
    "ControllerSettings",
    "PathTracker",
    "check_clearance",
    "checked_command",
    "rollout_clearance",
    "footprint_offsets_m",
    "footprint_points_m",
    "obstacle_clearance",
]


@dataclass(frozen=True)
class ControllerSettings:
    """Tuning of the tracker (SI units)."""

    control_rate_hz: float = 30.0
    lookahead_m: float = 0.45
    heading_gain: float = 2.5
    full_speed_heading_rad: float = 0.15
    stop_heading_rad: float = 1.1
    slow_clearance_m: float = 0.25
    min_speed_fraction: float = 0.3
    approach_decel_mps2: float = 0.5
    replan_deviation_m: float = 0.25
    # The plan's last metres: within this of the goal, with a straight free line to it, the
    # plan runs straight in instead of following the field's streamline (which, on a learned
    # field, can swing past the goal and back: README, Known limitations). 0: the streamline.
    final_approach_m: float = 0.75
    stuck_time_s: float = 10.0
    footprint_check: bool = True
    check_horizon_s: float = 1.2
    footprint_margin_m: float = 0.04
    comfort_margin_m: float = 0.10
    # Footprint samples per rollout (24: 0.05 s apart, so a corner turning on the spot at 1.2
    # rad/s moves about 0.03 m between them), and the comfort margin first whenever asked to drive on.
    rollout_samples: int = 24
    comfort_first: bool = True

    def __post_init__(self) -> None:
        if not 20.0 <= self.control_rate_hz <= 50.0:
            raise ValueError(f"control_rate_hz must be in [20, 50], got {self.control_rate_hz}")
        for name in ("lookahead_m", "heading_gain", "stop_heading_rad", "approach_decel_mps2", "stuck_time_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if not 0 <= self.full_speed_heading_rad < self.stop_heading_rad:
            raise ValueError("need 0 <= full_speed_heading_rad < stop_heading_rad")
        if not 0 <= self.min_speed_fraction <= 1:
            raise ValueError("min_speed_fraction must be in [0, 1]")
        if not 0.0 <= self.final_approach_m <= 20.0:
            raise ValueError(f"final_approach_m must be in [0, 20] m, got {self.final_approach_m}")
        if not 2 <= self.rollout_samples <= 100:
            raise ValueError(f"rollout_samples must be in [2, 100], got {self.rollout_samples}")


GEOMETRY_FAR_M = 2.0


def obstacle_clearance(
    grid, *, border: bool, saturate_m: float | None = None, geometry: ObstacleGeometry | None = None
) -> Callable[[np.ndarray], np.ndarray]:
    """A function: world points (n, 2) -> exact distance (n,) to the nearest obstacle.

    With ``geometry`` (a :class:`~hfnav.planner.raster.ObstacleGeometry`, a planning problem's
    ``obstacles``), the obstacles are its rectangles, measured exactly
    (:func:`~hfnav.planner.raster.rectangle_clearance`), and the squares of its other cells, so
    a wall's face counts where it is, not where the grid's cells put it; beyond
    ``GEOMETRY_FAR_M`` (2 m) from every obstacle the distance reads 2 m unless ``saturate_m``
    is given. Without it the obstacles are ``grid``'s occupied cells' squares: the four nearest
    occupied cell centres are looked up in a k-d tree and the distance to each one's square is
    computed exactly (the nearest square is always among them on a grid). With ``saturate_m``
    the function returns ``min(distance, saturate_m)``, still exactly: the search then stops at
    the centres that could be nearer than ``saturate_m``, several times faster away from
    obstacles, and points with no occupied cell near enough are not searched at all
    (:func:`_skip_far`).
    """
    if geometry is not None:
        cap = GEOMETRY_FAR_M if saturate_m is None else float(saturate_m)
        parts = [rectangle_clearance(geometry.center_xy_m, geometry.half_size_xy_m, geometry.yaw_rad, saturate_m=cap)]
        parts += [obstacle_clearance(g, border=False, saturate_m=cap) for g in geometry.others if g.occupied.any()]
        if border:
            parts.append(
                obstacle_clearance(grid.with_occupied(np.zeros(grid.shape, bool)), border=True, saturate_m=cap)
            )
        if len(parts) == 1:
            return parts[0]
        return lambda pts: np.min([f(pts) for f in parts], axis=0)
    occ = np.pad(grid.occupied, 1, constant_values=True) if border else grid.occupied
    cells = np.argwhere(occ) - (1 if border else 0)
    if len(cells) == 0:
        cap = np.inf if saturate_m is None else float(saturate_m)
        return lambda pts: np.full(len(np.asarray(pts).reshape(-1, 2)), cap)
    centres = grid.ij_to_xy_m(cells)
    tree = cKDTree(centres)
    half = 0.5 * grid.resolution_m
    k = min(4, len(centres))
    # A square nearer than saturate_m has its centre within saturate_m + half a diagonal.
    bound = np.inf if saturate_m is None else float(saturate_m) + math.sqrt(2.0) * half + 1e-9
    # Neighbours beyond the bound come back as index len(centres): a centre infinitely far.
    padded = np.vstack([centres, [np.inf, np.inf]])

    def clearance(points_xy_m: np.ndarray) -> np.ndarray:
        pts = np.asarray(points_xy_m, float).reshape(-1, 2)
        _, idx = tree.query(pts, k=k, distance_upper_bound=bound)
        idx = idx.reshape(len(pts), k)
        d = np.abs(padded[idx] - pts[:, None, :]) - half
        box = np.hypot(np.maximum(d[..., 0], 0), np.maximum(d[..., 1], 0)).min(axis=1)
        return box if saturate_m is None else np.minimum(box, saturate_m)

    # The skip pays off at the check's margins, a few cells; a cap of many cells would only
    # make its dilated copy of the grid large.
    if saturate_m is None or not float(saturate_m) <= _SKIP_MAX_CELLS * grid.resolution_m:
        return clearance
    return _skip_far(grid, occ, 1 if border else 0, float(saturate_m), clearance)


_SKIP_MAX_CELLS = 16


def _skip_far(grid, occ: np.ndarray, shift: int, cap: float, exact: Callable) -> Callable[[np.ndarray], np.ndarray]:
    """``exact`` (saturated at ``cap``) asked only for the points whose cell has an occupied cell
    of ``occ`` (the grid padded by ``shift`` cells) near enough to matter; the rest are at ``cap``.

    A square nearer than ``cap`` to a point in cell c lies within ``ceil(cap / h)`` cells of c,
    so a dilation of the occupancy by that many cells marks every cell that can be nearer; one
    cell more guards against floating-point error in placing a point and in the distances. Points
    that are not finite go to ``exact``, which refuses them as it always did.
    """
    reach = math.ceil(cap / grid.resolution_m) + 1
    near = ndimage.maximum_filter(np.pad(occ, reach).view(np.uint8), size=2 * reach + 1, mode="constant") > 0
    offset = reach + shift  # index of grid cell (0, 0) in `near`
    rows, cols = near.shape

    def clearance(points_xy_m: np.ndarray) -> np.ndarray:
        pts = np.asarray(points_xy_m, float).reshape(-1, 2)
        ij = grid.xy_m_to_ij(pts) + offset
        on = (ij[:, 0] >= 0) & (ij[:, 0] < rows) & (ij[:, 1] >= 0) & (ij[:, 1] < cols)
        ask = ~np.isfinite(pts).all(axis=1)
        ask[on] |= near[ij[on, 0], ij[on, 1]]
        out = np.full(len(pts), cap)
        if ask.any():
            out[ask] = exact(pts[ask])
        return out

    return clearance


def check_clearance(
    grid, settings: ControllerSettings, *, border: bool, geometry: ObstacleGeometry | None = None
) -> Callable[[np.ndarray], np.ndarray]:
    """The footprint check's clearance function: :func:`obstacle_clearance` (on ``geometry``
    where given) saturated at the larger of the check's two margins, which is all the check
    compares with, so it decides exactly as with the full distance."""
    return obstacle_clearance(
        grid,
        border=border,
        saturate_m=max(settings.comfort_margin_m, settings.footprint_margin_m),
        geometry=geometry,
    )


def footprint_offsets_m(length_m: float, width_m: float, n: int = 5) -> np.ndarray:
    """Points (k, 2) on the outline of a ``length_m`` x ``width_m`` rectangle centred on the
    chair's axle midpoint, in the chair frame (x forward, y left), ``n`` per side."""
    xs = np.linspace(-length_m / 2, length_m / 2, n)
    ys = np.linspace(-width_m / 2, width_m / 2, n)
    pts = [(x, y) for x in xs for y in (ys[0], ys[-1])] + [(x, y) for x in (xs[0], xs[-1]) for y in ys[1:-1]]
    return np.array(pts)


def checked_command(
    settings: ControllerSettings,
    xy_m: np.ndarray,
    yaw_rad: float,
    v: float,
    omega: float,
    *,
    now_m: float,
    clearance_fn: Callable[[np.ndarray], np.ndarray],
    offsets_m: np.ndarray,
    current: tuple[float, float],
    accel_limits: tuple[float, float],
    comfort_margin_m: float | None = None,
    reverse: bool = True,
    creep: bool = False,
) -> tuple[float, float]:
    """The footprint check: of a small set of commands around ``(v, omega)``, the cheapest whose
    footprint, rolled out over ``check_horizon_s`` from the ``current`` command under the
    acceleration limits, keeps the margins; ``(0, 0)`` if none does.

    ``now_m`` is the footprint's clearance at this pose. ``comfort_margin_m`` (default: the
    settings') is kept where some command can, else ``footprint_margin_m``; a slow command (under
    0.1 m/s: a turn in place) needs only the hard margin. With ``settings.comfort_first`` (the
    default), where the requested ``v`` is 0.1 m/s or more, the cheapest command keeping the
    comfort margin (a reverse not asked for excluded) wins over any slow one keeping only the hard
    margin, so every candidate is rolled out before that fallback; without it the cheapest
    command of either kind wins, and a slow turn can be taken at speed where driving on could have
    kept the comfort margin. ``reverse`` allows backing off slowly out of a tight corner.
    ``creep`` allows, where the check would otherwise stand the chair still, creeping forward
    slowly on a tight arc, as a driver turns a long chair where it cannot turn on the spot; it is
    for a chair driving itself, since it moves the chair where a turn in place was asked. (A
    back-off that keeps only the hard margin costs more than standing still, so the check stands
    the chair still rather than take it, creep or not.) A
    candidate too small to move the footprint (``|v| + r |omega|`` under 1 cm/s, ``r`` the
    footprint's reach from the axle) stands still: it is returned only as an exact stop, so a
    refusal reads as ``(0, 0)``. A request that small is returned as it is, or as a stop where
    even it would break the hard rule, never as a larger command.
    """
    s = settings
    comfort_margin_m = s.comfort_margin_m if comfort_margin_m is None else comfort_margin_m
    reach_m = float(np.hypot(offsets_m[:, 0], offsets_m[:, 1]).max())
    if abs(v) + reach_m * abs(omega) < _STILL_MPS:
        # Too small to move the footprint (a braked turn on the spot, say): the request itself,
        # or a stop where even it would come closer than the hard rule allows; never a larger
        # command, which the candidates around it all are.
        kept = rollout_clearance(
            s, xy_m, yaw_rad, np.array([[v, omega]]), clearance_fn, offsets_m, current=current,
            accel_limits=accel_limits,
        )[0]  # fmt: skip
        return (float(v), float(omega)) if kept >= min(s.footprint_margin_m, now_m) else (0.0, 0.0)
    cands = [(v * fv, omega + dw) for fv in (1.0, 0.7, 0.4, 0.15, 0.0) for dw in (0.0, -0.4, 0.4, -0.8, 0.8)]
    if reverse:
        # Backing off a little is how a driver gets a long chair out of a tight corner (no
        # faster than a reverse asked for).
        back = -0.15 if v >= 0 else max(v, -0.15)
        cands += [(back, dw) for dw in (0.0, omega, -0.4, 0.4)]
    cands = np.array([c for c in cands if not (c[0] == 0.0 and c[1] == 0.0)] + [(0.0, 0.0)])
    # Keep the comfort margin where some command can, else the hard margin; inside a margin
    # already, get no closer.
    comfort, hard = min(comfort_margin_m, now_m), min(s.footprint_margin_m, now_m)
    # Try the candidates cheapest first, a few at a time: most ticks the requested command
    # itself keeps the comfort margin, and the first in cost order that does is the answer.
    # Reversing costs extra only where it was not asked for.
    cost = (cands[:, 0] - v) ** 2 + 0.3 * (cands[:, 1] - omega) ** 2 + 0.5 * ((cands[:, 0] < 0) & (v >= 0))
    order = np.argsort(cost, kind="stable")
    worst = np.full(len(order), -np.inf)
    # Standing still is the hard pass's last resort, and so is a command too small to move the
    # footprint (a turn in place at a few mrad/s): taken for a move, it would win over a turn
    # that keeps the margin, and hold the chair without saying so.
    moving = np.abs(cands[order, 0]) + reach_m * np.abs(cands[order, 1]) >= _STILL_MPS
    slow = np.abs(cands[order, 0]) < 0.1
    # The comfort margin is for driving along things; turning in place keeps the hard one.
    hard_ok = moving & slow
    comfort_ok = moving.copy()
    if s.comfort_first and abs(v) >= 0.1:
        # Asked to drive on: only a command keeping the comfort margin, a reverse not asked for
        # left out, is taken before every candidate has been tried.
        comfort_ok &= ~((cands[order, 0] < 0) & (v >= 0))
        hard_ok = np.zeros_like(moving)
    for lo, hi in ((0, 1), (1, 7), (7, len(order))):
        batch = order[lo:hi]
        worst[lo:hi] = rollout_clearance(
            s, xy_m, yaw_rad, cands[batch], clearance_fn, offsets_m, current=current, accel_limits=accel_limits
        )
        keeps = (comfort_ok[:hi] & (worst[:hi] >= comfort)) | (hard_ok[:hi] & (worst[:hi] >= hard))
        if keeps.any():
            k = order[int(np.argmax(keeps))]
            return float(cands[k, 0]), float(cands[k, 1])
    keeps = moving & ((worst >= comfort) | (slow & (worst >= hard)))
    if keeps.any():
        k = order[int(np.argmax(keeps))]
        return float(cands[k, 0]), float(cands[k, 1])
    if (worst >= hard).any():
        i = int(np.argmax(worst >= hard))
        if moving[i]:
            return float(cands[order[i], 0]), float(cands[order[i], 1])
    if creep and v >= 0.0:
        # The chair would stand still: nothing ranked before standing still keeps the margins.
        # Creeping forward on a tight arc, the way asked first, moves it to where it can turn.
        turn = 1.0 if omega >= 0.0 else -1.0
        ahead = np.array([(_CREEP_MPS, turn * w) for w in (0.6, 0.3, 0.0, -0.3, -0.6)])
        kept = rollout_clearance(
            s, xy_m, yaw_rad, ahead, clearance_fn, offsets_m, current=current, accel_limits=accel_limits
        )
        if (kept >= hard).any():
            k = int(np.argmax(kept >= hard))
            return float(ahead[k, 0]), float(ahead[k, 1])
    return 0.0, 0.0


# A command with |v| + reach |omega| under this (m/s), a bound on its footprint's speed, stands still.
_STILL_MPS = 0.01
# How fast a wedged chair creeps forward to where it can turn (m/s): as slowly as it backs off.
_CREEP_MPS = 0.15


def rollout_clearance(
    settings: ControllerSettings, xy_m, yaw_rad, cands, clearance_fn, offsets, *, current, accel_limits
) -> np.ndarray:
    """Smallest footprint clearance (per candidate command (n, 2)) over the check's horizon, with
    the chair's acceleration limits applied from its ``current`` command, at
    ``settings.rollout_samples`` poses ``check_horizon_s / rollout_samples`` apart.

    Six leave 0.2 s between them: turning in place at 1.2 rad/s, a corner 0.55 m from the axle
    (the shipped chair's) then bulges up to about 0.04 m (the whole hard margin) outside both
    sampled footprints, unseen; the default 24 leave 0.05 s, and a bulge of about 0.01 m.
    """
    steps = settings.rollout_samples
    dt = settings.check_horizon_s / steps
    n = len(cands)
    # The poses do not depend on the clearance, so integrate every step first and look the
    # footprints up in one query (the lookup's fixed cost dominates at these sizes).
    av, aw = accel_limits
    cur_v = np.full(n, current[0])
    cur_w = np.full(n, current[1])
    x, y, th = np.full(n, float(xy_m[0])), np.full(n, float(xy_m[1])), np.full(n, float(yaw_rad))
    poses = np.empty((3, steps, n))
    dv, dw = av * dt, aw * dt
    for k in range(steps):
        # np.clip's dispatch costs more than the arithmetic on these few candidates.
        cur_v = cur_v + np.minimum(np.maximum(cands[:, 0] - cur_v, -dv), dv)
        cur_w = cur_w + np.minimum(np.maximum(cands[:, 1] - cur_w, -dw), dw)
        th_mid = th + 0.5 * cur_w * dt
        x = x + cur_v * dt * np.cos(th_mid)
        y = y + cur_v * dt * np.sin(th_mid)
        th = th + cur_w * dt
        poses[:, k] = x, y, th
    c, sn = np.cos(poses[2])[..., None], np.sin(poses[2])[..., None]
    px = poses[0][..., None] + c * offsets[:, 0] - sn * offsets[:, 1]
    py = poses[1][..., None] + sn * offsets[:, 0] + c * offsets[:, 1]
    d = clearance_fn(np.stack([px.ravel(), py.ravel()], axis=1)).reshape(steps, n, -1)
    return d.min(axis=(0, 2))


def footprint_points_m(xy_m, yaw_rad: float, offsets_m: np.ndarray) -> np.ndarray:
    """World points (k, 2) of the footprint ``offsets_m`` (k, 2, chair frame) at a pose."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.asarray(xy_m, float) + offsets_m @ np.array([[c, s], [-s, c]])


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


class PathTracker:
    """Follows one path (n, 2) in world metres to its last point.

    Parameters
    ----------
    path_xy_m : ndarray, shape (n, 2)
    settings : ControllerSettings
    max_speed_mps : float
    goal_radius_m : float
    creep : bool
        Where the footprint check refuses every command around the one asked, creep forward
        while turning (:func:`checked_command`): for a chair driving itself, not for a user's
        command.
    """

    def __init__(
        self,
        path_xy_m: np.ndarray,
        settings: ControllerSettings,
        *,
        max_speed_mps: float,
        goal_radius_m: float,
        accel_limits: tuple[float, float] = (np.inf, np.inf),
        creep: bool = False,
    ):
        self.settings = settings
        self.creep = creep
        self.max_speed_mps = max_speed_mps
        self.accel_limits = accel_limits
        self.current = (0.0, 0.0)
        self.goal_radius_m = goal_radius_m
        self.stopped = False
        self.set_path(path_xy_m)

    def set_path(self, path_xy_m: np.ndarray) -> None:
        path = np.asarray(path_xy_m, dtype=float)
        keep = np.ones(len(path), bool)
        keep[1:] = np.hypot(*np.diff(path, axis=0).T) > 1e-9
        self.path = path[keep]
        seg = np.hypot(*np.diff(self.path, axis=0).T) if len(self.path) > 1 else np.zeros(0)
        self.arclength = np.concatenate([[0.0], np.cumsum(seg)])
        self.index = 0

    @property
    def goal_xy_m(self) -> np.ndarray:
        return self.path[-1]

    def _project(self, xy_m: np.ndarray) -> tuple[float, float, int]:
        """Closest point on the path's segments near the current progress: (arclength, distance, segment)."""
        lo = self.index
        hi = min(len(self.path), lo + 200)
        if hi - lo < 2:
            d = float(np.hypot(*(self.path[-1] - xy_m)))
            return float(self.arclength[-1]), d, len(self.path) - 1
        a, b = self.path[lo : hi - 1], self.path[lo + 1 : hi]
        ab = b - a
        denom = np.maximum((ab * ab).sum(axis=1), 1e-18)
        f = np.clip(((xy_m - a) * ab).sum(axis=1) / denom, 0.0, 1.0)
        closest = a + f[:, None] * ab
        dist = np.hypot(*(closest - xy_m).T)
        k = int(np.argmin(dist))
        s = self.arclength[lo + k] + f[k] * (self.arclength[lo + k + 1] - self.arclength[lo + k])
        return float(s), float(dist[k]), lo + k

    @property
    def progress_fraction(self) -> float:
        """Share (0 to 1) of the path's length up to the present progress point."""
        total = float(self.arclength[-1])
        return float(self.arclength[self.index]) / total if total > 0 else 1.0

    def deviation_m(self, xy_m: np.ndarray) -> float:
        """Distance from ``xy_m`` to the path near the current progress point."""
        return self._project(xy_m)[1]

    def lookahead_point(self, xy_m: np.ndarray) -> np.ndarray:
        s, _, self.index = self._project(xy_m)
        target_s = s + self.settings.lookahead_m
        k = int(np.searchsorted(self.arclength, target_s))
        if k >= len(self.path):
            return self.path[-1]
        s0, s1 = self.arclength[k - 1], self.arclength[k]
        f = (target_s - s0) / (s1 - s0) if s1 > s0 else 0.0
        return self.path[k - 1] + f * (self.path[k] - self.path[k - 1])

    def command(
        self,
        xy_m: np.ndarray,
        yaw_rad: float,
        clearance_m: float,
        footprint_clearance: Callable[[np.ndarray], np.ndarray] | None = None,
        footprint_offsets_m: np.ndarray | None = None,
        current: tuple[float, float] | None = None,
    ) -> tuple[float, float]:
        """``(v_mps, omega_radps)`` for the chair at ``xy_m``, ``yaw_rad``.

        ``clearance_m`` is the distance from the chair's footprint (the points
        ``footprint_offsets_m`` at this pose) to the nearest obstacle. ``footprint_clearance``
        maps world points (n, 2) to their distance to the nearest obstacle (saturated at the
        margins, see :func:`check_clearance`); with ``footprint_offsets_m`` (k, 2), the
        footprint's points in the chair frame, it enables the footprint check. ``current`` is
        the (v, omega) being applied now.
        """
        if current is not None:
            self.current = current
        v, omega = self._track(xy_m, yaw_rad, clearance_m)
        if footprint_clearance is None or footprint_offsets_m is None or (v == 0.0 and omega == 0.0):
            return v, omega
        return self._safe(xy_m, yaw_rad, v, omega, clearance_m, footprint_clearance, footprint_offsets_m)

    def _safe(self, xy_m, yaw_rad, v, omega, now, clearance_fn, offsets):
        return checked_command(
            self.settings, xy_m, yaw_rad, v, omega, now_m=now, clearance_fn=clearance_fn, offsets_m=offsets,
            current=self.current, accel_limits=self.accel_limits, creep=self.creep,
        )  # fmt: skip

    def _track(self, xy_m: np.ndarray, yaw_rad: float, clearance_m: float) -> tuple[float, float]:
        s = self.settings
        to_goal = float(np.hypot(*(self.goal_xy_m - xy_m)))
        if self.stopped or to_goal <= self.goal_radius_m:
            self.stopped = True
            return 0.0, 0.0
        target = self.lookahead_point(xy_m)
        dx, dy = target - xy_m
        err = _wrap(math.atan2(dy, dx) - yaw_rad)
        omega = s.heading_gain * err
        a = abs(err)
        if a <= s.full_speed_heading_rad:
            heading_factor = 1.0
        elif a >= s.stop_heading_rad:
            heading_factor = 0.0
        else:
            heading_factor = 0.5 * (
                1 + math.cos(math.pi * (a - s.full_speed_heading_rad) / (s.stop_heading_rad - s.full_speed_heading_rad))
            )
        clearance_factor = min(1.0, max(s.min_speed_fraction, clearance_m / s.slow_clearance_m))
        approach = math.sqrt(2 * s.approach_decel_mps2 * max(to_goal - 0.5 * self.goal_radius_m, 0.0))
        v = min(self.max_speed_mps * heading_factor * clearance_factor, approach)
        return v, omega
