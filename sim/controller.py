"""Path tracking for the chair: a look-ahead point on the field's extracted path.

Pure logic (no PyBullet): poses in, ``(v, omega)`` out.

* Heading: toward a look-ahead point ``lookahead_m`` ahead of the path point closest to the
  chair (searched forward from the last one, so a path that doubles back is not cut short).
* Speed: reduced with the heading error, near obstacles (by clearance), and when approaching
  the goal (``v <= sqrt(2 a d)``), so the chair arrives without overshoot.
* Stopping: inside ``goal_radius_m`` the controller latches a stop and never restarts. Regulated
  Pure Pursuit oscillates at the goal because the look-ahead point collapses onto a goal the
  robot has overshot and it turns back; here the look-ahead never extends past the goal, the
  approach speed vanishes at it, and the latch removes any chance of turning back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ControllerSettings", "PathTracker"]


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
    stuck_time_s: float = 10.0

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
    """

    def __init__(
        self, path_xy_m: np.ndarray, settings: ControllerSettings, *, max_speed_mps: float, goal_radius_m: float
    ):
        self.settings = settings
        self.max_speed_mps = max_speed_mps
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

    def deviation_m(self, xy_m: np.ndarray) -> float:
        """Distance from ``xy_m`` to the path near the current progress point."""
        lo = self.index
        hi = min(len(self.path), lo + 200)
        return float(np.hypot(*(self.path[lo:hi] - xy_m).T).min())

    def _advance(self, xy_m: np.ndarray) -> None:
        lo = self.index
        hi = min(len(self.path), lo + 200)
        d = np.hypot(*(self.path[lo:hi] - xy_m).T)
        self.index = lo + int(np.argmin(d))

    def lookahead_point(self, xy_m: np.ndarray) -> np.ndarray:
        self._advance(xy_m)
        target_s = self.arclength[self.index] + self.settings.lookahead_m
        k = int(np.searchsorted(self.arclength, target_s))
        if k >= len(self.path):
            return self.path[-1]
        s0, s1 = self.arclength[k - 1], self.arclength[k]
        f = (target_s - s0) / (s1 - s0) if s1 > s0 else 0.0
        return self.path[k - 1] + f * (self.path[k] - self.path[k - 1])

    def command(self, xy_m: np.ndarray, yaw_rad: float, clearance_m: float) -> tuple[float, float]:
        """``(v_mps, omega_radps)`` for the chair at ``xy_m``, ``yaw_rad``.

        ``clearance_m`` is the distance from the chair's footprint to the nearest obstacle.
        """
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
