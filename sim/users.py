"""Simulated drivers, to evaluate shared control without a person.

Every model is an ideal driver toward the goal with one impairment. The ideal driver follows
the generic field's path (replanned when it strays ``replan_deviation_m``) like the autonomous
tracker but without its footprint check, at a cruise speed of ``cruise_mps``, slowing near
obstacles and for turns as a careful driver does, and lets go (ends the drive) once it has
stopped within half the goal radius of where it was heading. Severity ``S`` in (0, 1] scales the
impairment; at 0 every model is the ideal driver (``switch`` still quantised, at once):

``tremor``  band-limited noise on the turn rate: 12 sinusoids at frequencies drawn uniformly
            from 3-6 Hz with random phases, scaled to an RMS of ``1.5 S`` rad/s (essential and
            parkinsonian tremor lie in 3-12 Hz; the wheelchair joystick passes the low end).
``delay``   a slow reaction: the driver acts on what they saw ``0.3 + 0.7 S`` seconds ago.
``switch``  coarse switch input, as with sip-and-puff or a head array: six commands (forward at
            ``cruise_mps``; forward-left and forward-right at half speed and 0.6 rad/s; left and
            right on the spot at 0.8 rad/s; stop), chosen from what the driver saw
            ``0.2 + 0.6 S`` s ago and held for at least ``0.2 + 0.3 S`` s. Its fastest turn,
            0.8 rad/s, is the input's ``turn_range_radps``, which the assist is told (as a
            chair is configured for its switch interface); the other models' is unlimited.
``drift``   fatigue: the turn-rate gain falls to ``1 - 0.6 S`` over 15 s while a bias of
            ``0.35 S`` rad/s (a random side) builds up over 10 s.

Every driver, as a person would, backs off when the chair will not move: after
``stuck_s`` (2 s) of asking for motion, as they see it (through their reaction delay), with the
chair not moving, they look behind and back off at ``backoff_mps`` for ``backoff_s`` (1 s),
straight or turning either way, whichever keeps the footprint farthest from the obstacles (and
not at all where none keeps the check's hard margin), then drive on. A chair held by the footprint
check (whose status line reads "back up") and one pressed against a wall both look like this.

Each model is a teleop input source (``poll(t_s, state)`` returns a latch with ``v_mps``,
``omega_radps`` and ``quit``); every random choice comes from the ``numpy.random.Generator`` it
is given.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from hfnav.sim.controller import PathTracker, footprint_offsets_m, footprint_points_m, obstacle_clearance
from hfnav.sim.teleop import KeyLatch

__all__ = ["USER_MODELS", "SimulatedUser", "make_user"]

USER_MODELS = ("ideal", "tremor", "delay", "switch", "drift")
SWITCH_TURN_RADPS = 0.6  # the switch's forward-left and forward-right
SWITCH_SPOT_RADPS = 0.8  # its turns on the spot, its fastest


@dataclass(frozen=True)
class UserSettings:
    """The ideal driver underneath every model."""

    cruise_mps: float = 0.6
    stuck_s: float = 2.0
    backoff_s: float = 1.0
    backoff_mps: float = 0.2
    backoff_turn_radps: float = 0.6


class SimulatedUser:
    """An ideal driver toward ``problem``'s goal on ``field``, with the impairment ``model``.

    Parameters
    ----------
    problem : sim.planning.PlanningProblem
    field : HarmonicField
        The generic field the driver knows the way by.
    model : str
        One of :data:`USER_MODELS`.
    severity : float
        In [0, 1].
    rng : numpy.random.Generator
    """

    realtime = False

    def __init__(self, problem, field, model: str, severity: float, rng: np.random.Generator, settings=UserSettings()):
        from hfnav.planner.policy import descent_directions

        if model not in USER_MODELS:
            raise ValueError(f"user model must be one of {', '.join(USER_MODELS)}, got {model!r}")
        if not 0.0 <= severity <= 1.0:
            raise ValueError(f"severity must be in [0, 1], got {severity}")
        self.problem, self.field, self.model, self.severity = problem, field, model, float(severity)
        self.settings = settings
        sc = problem.scenario
        self.ctl, self.params = sc.controller, sc.chair
        self.directions = descent_directions(field)
        self.clearance = obstacle_clearance(problem.grid, border=sc.grid_only, geometry=problem.obstacles)
        self.footprint = footprint_offsets_m(self.params.length_m, self.params.width_m)
        self.tracker: PathTracker | None = None
        self.latch = KeyLatch()
        self.seen: deque = deque()
        s = self.severity
        self.lag_s = {"delay": 0.3 + 0.7 * s, "switch": 0.2 + 0.6 * s}.get(model, 0.0) if s > 0 else 0.0
        self.hold_s = 0.2 + 0.3 * s
        self.held = (0.0, 0.0, -math.inf)  # switch: command and when it was chosen
        self.turn_range_radps = SWITCH_SPOT_RADPS if model == "switch" else math.inf
        self.freq_hz = rng.uniform(3.0, 6.0, 12)
        self.phase = rng.uniform(0.0, 2 * math.pi, 12)
        self.bias_sign = float(rng.choice([-1.0, 1.0]))
        self.still_since = (-math.inf, None, 0.0)  # since when the chair has seen no motion, and where
        self.backoff = (-math.inf, 0.0)  # until when the driver backs off, and at what turn rate

    def describe(self) -> str:
        return f"simulated:{self.model}:{self.severity:g}"

    def close(self) -> None:
        pass

    def _ideal(self, xy_m: np.ndarray, yaw_rad: float) -> tuple[float, float]:
        from hfnav.sim.episode import plan_path_xy_m

        if self.tracker is None or self.tracker.deviation_m(xy_m) > self.ctl.replan_deviation_m:
            try:
                path = plan_path_xy_m(self.problem, self.field, xy_m, self.directions)
            except ValueError:
                path = None  # off the reachable set for a moment: keep the old path
            if path is not None and self.tracker is None:
                self.tracker = PathTracker(
                    path, self.ctl, max_speed_mps=self.settings.cruise_mps,
                    goal_radius_m=0.5 * self.problem.scenario.task.goal_radius_m,
                    accel_limits=(self.params.max_accel_mps2, self.params.max_yaw_accel_radps2),
                )  # fmt: skip
            elif path is not None:
                self.tracker.set_path(path)
        if self.tracker is None:
            return 0.0, 0.0
        clearance = float(self.clearance(footprint_points_m(xy_m, yaw_rad, self.footprint)).min())
        return self.tracker.command(xy_m, yaw_rad, clearance)

    def poll(self, t_s: float, state=None) -> KeyLatch:
        """The driver's command at ``t_s`` seeing the chair in ``state`` (a ChairState)."""
        self.seen.append((t_s, np.array(state.xy_m, float), float(state.yaw_rad)))
        while len(self.seen) > 1 and self.seen[1][0] <= t_s - self.lag_s + 1e-9:
            self.seen.popleft()
        _, xy, yaw = self.seen[0]
        if t_s < self.backoff[0]:
            self.latch.v_mps, self.latch.omega_radps, self.latch.quit = (
                -self.settings.backoff_mps,
                self.backoff[1],
                False,
            )
            return self.latch
        v, omega = self._ideal(xy, yaw)
        if self._stuck(t_s, xy, yaw):
            turn = self._backoff_turn(xy, yaw)
            if turn is not None:
                self.backoff = (t_s + self.settings.backoff_s, turn)
                self.held = (0.0, 0.0, -math.inf)
                self.still_since = (-math.inf, None, 0.0)
                self.latch.v_mps, self.latch.omega_radps, self.latch.quit = -self.settings.backoff_mps, turn, False
                return self.latch
        s = self.severity
        if self.model == "tremor":
            noise = np.sin(2 * math.pi * self.freq_hz * t_s + self.phase).sum() / math.sqrt(len(self.freq_hz) / 2)
            omega += 1.5 * s * float(noise)
        elif self.model == "drift":
            gain = 1.0 - 0.6 * s * min(1.0, t_s / 15.0)
            omega = gain * omega + self.bias_sign * 0.35 * s * min(1.0, t_s / 10.0)
        elif self.model == "switch":
            v, omega = self._switch(t_s, v, omega)
        self.latch.v_mps, self.latch.omega_radps = float(v), float(omega)
        # Arrived (aiming at half the goal radius, to be inside it): the driver lets go.
        self.latch.quit = self.tracker is not None and self.tracker.stopped
        return self.latch

    def _stuck(self, t_s: float, xy: np.ndarray, yaw: float) -> bool:
        """Whether the chair, as the driver sees it, has not moved for ``stuck_s`` while they
        asked it to (their last command was not a stop)."""
        since, at, at_yaw = self.still_since
        asked = abs(self.latch.v_mps) > 0.02 or abs(self.latch.omega_radps) > 0.05
        moved = at is None or np.hypot(*(xy - at)) > 0.02 or abs(_wrap(yaw - at_yaw)) > 0.05
        if moved or not asked:
            self.still_since = (t_s, xy.copy(), yaw)
            return False
        return t_s - since >= self.settings.stuck_s

    def _backoff_turn(self, xy: np.ndarray, yaw: float) -> float | None:
        """The turn rate to back off at: of straight back and back turning either way, the one
        whose footprint keeps farthest from the obstacles over the back-off, if it keeps the
        check's hard margin; None if none does."""
        u = self.settings
        dt = u.backoff_s / 10
        best, best_clear = None, self.ctl.footprint_margin_m
        for turn in (0.0, u.backoff_turn_radps, -u.backoff_turn_radps):
            p, a, clear = xy.astype(float), float(yaw), math.inf
            for _ in range(10):
                a += turn * dt
                p = p - u.backoff_mps * dt * np.array([math.cos(a), math.sin(a)])
                clear = min(clear, float(self.clearance(footprint_points_m(p, a, self.footprint)).min()))
            if clear > best_clear:
                best, best_clear = turn, clear
        return best

    def _switch(self, t_s: float, v: float, omega: float) -> tuple[float, float]:
        cruise = self.settings.cruise_mps
        if v <= 0.02 and abs(omega) <= 0.05:
            wanted = (0.0, 0.0)
        elif abs(omega) < 0.3:
            wanted = (cruise, 0.0)
        elif v >= 0.5 * cruise:
            wanted = (0.5 * cruise, math.copysign(SWITCH_TURN_RADPS, omega))
        else:
            wanted = (0.0, math.copysign(SWITCH_SPOT_RADPS, omega))
        if wanted != self.held[:2] and t_s - self.held[2] >= self.hold_s:
            self.held = (*wanted, t_s)
        return self.held[0], self.held[1]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def make_user(problem, field, model: str, severity: float, rng: np.random.Generator) -> SimulatedUser:
    """A :class:`SimulatedUser` (severity 0 and model "ideal" are the ideal driver)."""
    return SimulatedUser(problem, field, model, 0.0 if model == "ideal" else severity, rng)
