"""Shared control: the chair assists the person driving it, steered by a harmonic field.

Pure logic (no PyBullet): the user's command and the chair's pose in, the command to execute out.

Modes (``AssistSettings.mode``)
-------------------------------
``off``     the user's command, unchanged (a non-finite one is a stop, as in every mode).
``safety``  a minimal-intervention filter: the autonomous tracker's footprint check
            (:func:`hfnav.sim.controller.checked_command`) applied to the user's command with
            only the hard ``footprint_margin_m``. A command whose footprint, rolled out over
            ``check_horizon_s``, keeps that margin passes unchanged (a reverse of the user's
            included: reversing costs the check extra only where it was not asked for, and it
            never reverses faster than asked); otherwise the nearest command that does
            (slower, or turned) is executed, or a stop.
``blend``   linear policy blending (Dragan & Srinivasa, "A policy-blending formalism for shared
            control", IJRR 2013), given as needed (as in Teodorescu & Carlson's "AssistMe",
            2022), then the footprint check::

                executed = alpha * assist + (1 - alpha) * user
                alpha    = max_weight * confidence * agreement * need

            ``assist`` is the field-tracking controller (the autonomous
            :class:`~hfnav.sim.controller.PathTracker`) toward the most probable goal, on the
            generic field or on the user's learned profile, capped at the user's own speed.
            ``confidence`` is the intent filter's certainty (0 for a uniform belief, 1 for one
            goal). ``agreement`` is ``exp(-(dpsi_lp / agreement_rad)^2)``, where ``dpsi`` is the
            difference between the headings the two commands reach in ``agreement_horizon_s``
            (clipped to +-pi; +-pi while the user drives on where the assist would turn on the
            spot) and ``dpsi_lp``
            its low-pass filter with time constant ``agreement_time_s``. Zero-mean errors (tremor, overshoot) average
            out and keep the assist; a user who steers persistently elsewhere (another door,
            another goal) takes the command back within about a second.

            Reaction time: a user who reacts late answers the chair as it was, so their command
            is compared with the assist's command one reaction time ``tau`` ago
            (:class:`ReactionLag`, estimated online, 0 to ``lag_max_s``). With a lag believed,
            that comparison explains their late corrections, and the tolerance tightens toward
            ``lag_agreement_share * agreement_rad``, since what the lag does not explain is the
            user's own wish; it tightens with the estimate's ``evidence`` (0 to 1: the belief,
            low-passed with ``agreement_time_s``), so that it does not jump where a lag starts or
            stops being believed. A user who reacts at once keeps ``tau = 0``. Against the past
            command the +-pi rule above is off: a late user answers an on-the-spot turn with its
            turn rate, already moving off.

            A turn on the spot (the user's speed within ``still_mps``) is braked, never helped:
            a user who reacts late overshoots the heading they turn to, back and forth without
            end (the heading loop's gain times the lag exceeds pi/2). On the spot the assist's
            turn rate is clipped to lie between 0 and the user's, so the chair never turns the
            other way, faster, or off the spot, and the weight is
            ``max_weight * confidence * explained * need``, where ``explained`` is the share of
            the user's turn rate that the assist asked for one believed lag ago (clipped to
            0..1; 0 with no lag believed). Braked where the chair already points along the way,
            a late answer settles; a turn of the user's own, which the assist did not ask for,
            is executed as given (at most the longest lag of its start is taken for a late answer).

            An input with a few discrete commands (a switch, a sip-and-puff or head-array
            interface) turns at most at its fastest command, ``turn_range_radps``. Where the
            user turns the assist's way, the assist's turn rate is compared clipped to that
            range (:func:`givable_turn`; for agreement, need and the reaction lag alike, each
            past command against the user's present turn). Where the user turns the other way,
            or drives straight on, it is compared as it is, so a switch user who drives on
            against a fast turn still takes the command back. The assist's own command is
            executed as it is. Compared unclipped, a switch user who turned the assist's way as
            fast as the switch allows looked like disagreement whenever the assist asked for
            more, so the lag that explains their late answers was believed less often (every
            lag differed from them by more than the cost's cap; on 44% of the blend's ticks in
            the 30 validation drives of the severity-1 switch driver, against 79% compared
            within the range) and the help fell away as they overshot: they weaved. A joystick
            or the keys reach the chair's own limit, so for them nothing is clipped.

            A non-finite command is a stop, in every mode.

            ``need`` is ``1 - exp(-(dpsi / need_rad)^2)`` of the present, unfiltered ``dpsi``
            (1 when ``need_rad`` is 0): a command that already does what the assist would do is
            executed as given (need compares turn rates; the assist's speed is capped at the
            user's), and the help grows as the command strays. The footprint check
            keeps the tracker's comfort margin for the assist's share of the command
            (``alpha / max_weight``) and the safety filter's hard margin for the user's own.

Authority, in every mode: a stop (the user's command within ``still_mps`` and ``still_radps``)
is executed at once and the assist never moves the chair while the user commands nothing; the
assist never reverses unless the user does; it never drives faster than the user asks.

The defaults were chosen on the validation scenes only (``scenarios/validation``: gallery_v,
lounge_v and office_v, three starts each, every simulated driver at severity 1), by a stated
rule: of the settings that follow a sustained 0.8 rad/s turn elsewhere within 1 s (the user's
authority), the one whose blend on the learned profile reached the goal without collision most
often. ``agreement_time_s`` 0.4 with ``agreement_rad`` 0.8 releases in 0.93 s; 0.8 s with 1.0 rad
served slow-reacting drivers best (every delay episode) but took 2 s to let go, so it is left to
a clinician's choice (``--assist-release-s``, ``--assist-tolerance-rad``). ``need_rad`` was
chosen after them, on the same validation drives, with one more condition: the ideal driver's
command is changed on at most 5% of ticks. Without ``need`` it was changed on 24% (the assist
drives at its own speed and margin); ``need_rad`` 0.15, 0.3 and 0.5 all brought that to 2.4%,
with equal success at 0.15 and 0.3 (0.5 lost the delayed driver) and the lowest mean time
ratio to the ideal driver at 0.15 (1.11; 1.12 at 0.3). The reaction-time model came last, by
the first rule on the same validation drives, with the authority test run also for a user who
answers the assist's own command 1 s late: a tightened tolerance of 0.6 and 0.7 rad (and 0.8,
no tightening) let that user go after 1.7-1.8 s, 0.5 and 0.4 rad after 0.8 and 0.6 s; 0.5 rad
(``lag_agreement_share`` 0.625 of ``agreement_rad``) reached the goal in 5 of the 9 delayed
drives (0.4: 4; no lag model: 3) with every other driver unchanged. (That sweep ran before the
history was made to start again after a turn on the spot, which then had no assist command; re-run after, the chosen setting
reached the goal in 6 of the 9, the switch driver's median time ratio 1.21 against 1.24 with no
lag model, and the ideal driver's command was still changed on 1.5% of ticks.) The brake on the
spot came after, with no new setting: on the same validation drives the delayed driver then
reached the goal in 9 of 9 (6 of 9 before), at a median 1.14x the ideal driver's time, the
switch driver's median time ratio was 1.20, and the tremor, drift and ideal drivers were
unchanged (the ideal driver's command changed on 1.5% of ticks). The lag's ``evidence`` became
its belief low-passed (it had grown with the lag's fit, believed or not, and so tightened the
tolerance for switch drivers whose coarse commands fit a lag at times) after a larger validation
run, the same scenes with ten starts each (30 drives a driver; times the median over the drives):
the switch driver then reached the goal in 30 of 30 (before, 28 of 30; the other 2 collided and
never arrived), at a median 1.41x the ideal time (1.80x before; 1.47x with no lag model), and
the delayed driver in 30 of 30 at 1.14x, as before; on the three-start drives every driver was
within 0.005x of before (switch 1.20x; the ideal driver's command changed on 1.5% of ticks).
``lag_max_s`` (1.2 s, above the slowest simulated reaction), ``lag_time_s`` (5 s),
``lag_gain`` (0.5) and ``lag_cap_radps`` (0.5) were set by reasoning, not swept.
``turn_range_radps`` is the input's own (the simulated switch's fastest command, 0.8 rad/s),
not swept. Comparing within it was checked last, on the validation scenes with ten fresh starts
each (the blend on the learned profile; ``default_rng([7, 25])`` for the starts): the switch
driver's median time ratio per scene went from 1.26, 1.47 and 1.32 (office_v, lounge_v,
gallery_v) to 1.22, 1.35 and 1.25 at severity 1, and from 1.20, 1.30 and 1.21 to 1.20, 1.30
and 1.24 at severity 0.5, all 60 drives reaching the goal without a collision either way (the
other drivers' input has no range, so the comparison is theirs as before).

Intent (:class:`GoalBelief`): a Bayesian filter over candidate goals ``g_1 .. g_N`` (a hidden
Markov model whose goal may switch). Each tick the belief ``b`` first mixes toward uniform,
``b <- (1 - e) b + e / N`` with ``e = switch_per_s * dt_s`` (a user may change their mind), then
is multiplied by the likelihood of the user's command. That is the maximum-entropy goal
predictor of Ziebart et al. (2009) and Dragan & Srinivasa (2013), ``p(u | g) ~ exp(-beta dV_g)``
with ``V_g`` the route length to ``g``, for the step the user's command asks for::

    p(u | g) ~ exp(beta * v_u * dt_s * cos(psi_u - theta_g(x)))

``psi_u = yaw + omega_u * intent_horizon_s`` is the heading the user is turning to,
``theta_g(x)`` the heading of the shortest route to ``g`` at the chair's cell
(:func:`hfnav.planner.places.route_directions`), and ``beta = intent_per_m``: evidence grows
with the distance the user asks to cover, not with the tick rate. Goals that share a route
(a doorway and the room behind it) stay equally likely until the routes part. While the user
stands still or reverses the likelihood is flat. Candidates are the scenario's goals or, for a
scenario that names none, its rooms and doorways (:func:`hfnav.planner.places.find_places`);
with one goal the belief is certain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hfnav.planner.places import route_directions
from hfnav.planner.policy import UnreachableError, descent_directions
from hfnav.sim.controller import (
    PathTracker,
    check_clearance,
    checked_command,
    footprint_offsets_m,
    footprint_points_m,
    obstacle_clearance,
)

__all__ = [
    "ASSIST_MODES",
    "AssistSettings",
    "AssistStep",
    "Assistant",
    "GoalBelief",
    "build_assistant",
    "candidate_fields",
    "givable_turn",
]

ASSIST_MODES = ("off", "safety", "blend")


@dataclass(frozen=True)
class AssistSettings:
    """Tuning of the shared controller (SI units, radians). See the module docstring."""

    mode: str = "off"
    max_weight: float = 0.85
    agreement_rad: float = 0.8
    agreement_time_s: float = 0.4
    agreement_horizon_s: float = 1.0
    need_rad: float = 0.15
    intent_horizon_s: float = 0.5
    intent_per_m: float = 8.0
    intent_lookahead_m: float = 0.8
    switch_per_s: float = 0.3
    still_mps: float = 0.02
    still_radps: float = 0.05
    # The reaction-time model (ReactionLag); lag_max_s = 0 turns it off.
    lag_max_s: float = 1.2
    lag_time_s: float = 5.0
    lag_gain: float = 0.5
    lag_cap_radps: float = 0.5
    lag_agreement_share: float = 0.625
    # The fastest turn the user's input gives (a switch's fastest command); inf: no limit.
    turn_range_radps: float = math.inf

    def __post_init__(self) -> None:
        if self.mode not in ASSIST_MODES:
            raise ValueError(f"assist mode must be one of {', '.join(ASSIST_MODES)}, got {self.mode!r}")
        if not 0.0 <= self.max_weight <= 1.0:
            raise ValueError("max_weight must be in [0, 1]")
        for name in (
            "agreement_rad",
            "agreement_time_s",
            "agreement_horizon_s",
            "intent_horizon_s",
            "intent_per_m",
            "intent_lookahead_m",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if not self.switch_per_s >= 0:
            raise ValueError("switch_per_s must be >= 0")
        if not self.need_rad >= 0:
            raise ValueError("need_rad must be >= 0")
        if not (self.still_mps >= 0 and self.still_radps >= 0):
            raise ValueError("still_mps and still_radps must be >= 0")
        if not 0.0 <= self.lag_max_s <= 5.0:
            raise ValueError("lag_max_s must be in [0, 5]")
        if not 0 < self.lag_time_s <= 600:
            raise ValueError("lag_time_s must be in (0, 600]")
        if not 0.0 <= self.lag_gain <= 1.0:
            raise ValueError("lag_gain must be in [0, 1]")
        if not self.lag_cap_radps > 0:
            raise ValueError("lag_cap_radps must be > 0")
        if not 0 < self.lag_agreement_share <= 1:
            raise ValueError("lag_agreement_share must be in (0, 1]")
        if not self.turn_range_radps > 0:
            raise ValueError("turn_range_radps must be > 0")


@dataclass(frozen=True)
class AssistStep:
    """One tick of shared control: commands ``(v_mps, omega_radps)``, the arbitration weight
    (0: all user, 1: all assist), the belief over the candidate goals (N,) and the goal assisted.

    ``refused``: the command handed to the footprint check moved the chair, and the check
    returned a stop: no command near it keeps the margins (or, inside one already, gets no
    closer), as for a turn on the spot that would swing a corner into a wall alongside. The user
    is told (``hfnav teleop``), since only another command of theirs (backing up, say) gets the
    chair out: the assist never reverses unasked nor drives faster than asked.
    """

    user: tuple[float, float]
    assist: tuple[float, float]
    executed: tuple[float, float]
    weight: float
    belief: np.ndarray
    goal_index: int
    lag_s: float = 0.0
    refused: bool = False


class GoalBelief:
    """The intent filter of the module docstring over the candidate goals of ``frames``.

    Parameters
    ----------
    grid : OccupancyGrid
        The C-space the frames live on.
    frames : list of ndarray (2, rows, cols)
        Unit headings of the route toward each candidate goal (:func:`route_directions`).
    settings : AssistSettings
    """

    def __init__(self, grid, frames: list[np.ndarray], settings: AssistSettings):
        self.grid, self.frames, self.settings = grid, frames, settings
        self.belief = np.full(len(frames), 1.0 / len(frames))

    def update(self, xy_m: np.ndarray, yaw_rad: float, user: tuple[float, float], dt_s: float) -> np.ndarray:
        """Advance the belief by one tick of ``dt_s`` seconds; returns it (N,)."""
        s, n = self.settings, len(self.frames)
        eps = min(1.0, s.switch_per_s * dt_s)
        b = (1.0 - eps) * self.belief + eps / n
        i, j = (int(v) for v in self.grid.xy_m_to_ij(np.asarray(xy_m, float)))
        if user[0] > s.still_mps and self.grid.contains_ij((i, j)):
            psi = yaw_rad + user[1] * s.intent_horizon_s
            d = np.array([f[:, i, j] for f in self.frames])  # (N, 2)
            moving = np.hypot(d[:, 0], d[:, 1]) > 0.5  # zero at obstacles and unconnected cells
            if moving.all():
                theta = np.arctan2(d[:, 1], d[:, 0])
                log_lik = s.intent_per_m * user[0] * dt_s * np.cos(psi - theta)
                b = b * np.exp(log_lik - log_lik.max())
        self.belief = b / b.sum()
        return self.belief

    @property
    def confidence(self) -> float:
        """0 for a uniform belief, 1 when one goal holds it all."""
        n = len(self.belief)
        return 1.0 if n == 1 else float((self.belief.max() - 1.0 / n) / (1.0 - 1.0 / n))


class Assistant:
    """Shared control for one drive on a planning problem.

    Parameters
    ----------
    problem : sim.planning.PlanningProblem
    fields : list of HarmonicField
        The field toward each candidate goal (generic, or from the user's profile); their
        goals are ``goals_xy_m``.
    goals_xy_m : ndarray (N, 2)
    settings : AssistSettings
    """

    def __init__(self, problem, fields, goals_xy_m, settings: AssistSettings):
        sc = problem.scenario
        self.problem, self.fields, self.settings = problem, list(fields), settings
        self.goals_xy_m = np.asarray(goals_xy_m, float).reshape(-1, 2)
        if len(self.fields) != len(self.goals_xy_m):
            raise ValueError("one field per candidate goal")
        self.ctl, self.params = sc.controller, sc.chair
        self.offsets = footprint_offsets_m(self.params.length_m, self.params.width_m)
        self.clearance = obstacle_clearance(problem.grid, border=sc.grid_only, geometry=problem.obstacles)
        self.check = check_clearance(problem.grid, self.ctl, border=sc.grid_only, geometry=problem.obstacles)
        self.accel = (self.params.max_accel_mps2, self.params.max_yaw_accel_radps2)
        lookahead = max(1, round(settings.intent_lookahead_m / problem.cspace.resolution_m))
        self.belief = GoalBelief(
            problem.cspace,
            [route_directions(problem.cspace.occupied, f.goal, lookahead_cells=lookahead) for f in self.fields],
            settings,
        )
        self.directions = [descent_directions(f) for f in self.fields]
        self.dpsi_lp = 0.0
        self.tracker: PathTracker | None = None
        self.tracked = -1
        self.lag = ReactionLag(settings)

    def footprint_clearance_m(self, xy_m, yaw_rad: float) -> float:
        """The chair footprint's distance to the nearest obstacle at a pose, metres."""
        return float(self.clearance(footprint_points_m(xy_m, yaw_rad, self.offsets)).min())

    def _plan(self, k: int, xy_m: np.ndarray) -> None:
        from hfnav.sim.episode import plan_path_xy_m

        try:
            path = plan_path_xy_m(self.problem, self.fields[k], xy_m, self.directions[k])
        except (UnreachableError, ValueError):
            return  # off the reachable set for a moment: keep the old path
        if self.tracker is None:
            self.tracker = PathTracker(
                path, self.ctl, max_speed_mps=self.params.max_speed_mps,
                goal_radius_m=0.5 * self.problem.scenario.task.goal_radius_m, accel_limits=self.accel,
            )  # fmt: skip
        else:
            self.tracker.set_path(path)
            self.tracker.stopped = False
        self.tracked = k

    def _assist_command(self, xy_m, yaw_rad, now_m, user, current) -> tuple[float, float]:
        k = int(np.argmax(self.belief.belief))
        # It aims at half the goal radius, so the drive ends inside it; stopped short of the goal
        # (the user drove on), it takes up the way again.
        stale = self.tracker is not None and (
            self.tracker.deviation_m(xy_m) > self.ctl.replan_deviation_m
            or (
                self.tracker.stopped
                and self.problem.distance_to_goal_m(xy_m) > self.problem.scenario.task.goal_radius_m
            )
        )
        if k != self.tracked or self.tracker is None or stale:
            self._plan(k, xy_m)
        if self.tracker is None:
            return user
        self.tracker.max_speed_mps = max(abs(user[0]), 0.0)
        return self.tracker.command(xy_m, yaw_rad, now_m, current=current)

    def step(
        self, xy_m, yaw_rad: float, user: tuple[float, float], *, now_m: float, current, dt_s: float
    ) -> AssistStep:
        """One control tick. ``now_m`` is the footprint's clearance at this pose, ``current`` the
        command being applied, ``user`` the user's ``(v_mps, omega_radps)``."""
        s = self.settings
        xy_m = np.asarray(xy_m, float)
        user = (float(user[0]), float(user[1]))
        if not (math.isfinite(user[0]) and math.isfinite(user[1])):  # in every mode, a stop
            self.lag.interrupt()
            belief = self.belief.belief
            return AssistStep(user, (0.0, 0.0), (0.0, 0.0), 0.0, belief.copy(), int(np.argmax(belief)), self.lag.lag_s)
        belief = self.belief.update(xy_m, yaw_rad, user, dt_s)
        goal = int(np.argmax(belief))
        if s.mode == "off":
            return AssistStep(user, user, user, 0.0, belief.copy(), goal)
        if abs(user[0]) <= s.still_mps and abs(user[1]) <= s.still_radps:
            self.lag.interrupt()
            return AssistStep(user, (0.0, 0.0), (0.0, 0.0), 0.0, belief.copy(), goal, self.lag.lag_s)
        spot = abs(user[0]) <= s.still_mps  # a turn on the spot
        assisted = s.mode == "blend" and (user[0] > s.still_mps or spot)
        if not assisted:
            # No assist command this tick (a stop, reversing): the history the lag compares
            # with would go stale across it, so it starts again after.
            self.lag.interrupt()
        assist, weight, comfort = user, 0.0, self.ctl.footprint_margin_m
        blended = user
        if assisted:
            assist = self._assist_command(xy_m, yaw_rad, now_m, user, current)
            blended = assist
            if spot:
                # On the spot the assist only brakes the user's turn (never turns the other way or
                # faster, never moves the chair).
                assist = (user[0], assist[1])
                lo, hi = sorted((0.0, user[1]))
                blended = (user[0], min(max(assist[1], lo), hi))
            # Agreement compares the user with the assist as it was one reaction time ago (what
            # the user is answering now); need, with the assist now.
            then = self.lag.update(user, assist, dt_s)
            dpsi_then = self._dpsi(then, user, spot_rule=not self.lag.ticks)
            dpsi = self._dpsi((assist[0], float(givable_turn(assist[1], user[1], s.turn_range_radps))), user)
            self.dpsi_lp += min(1.0, dt_s / s.agreement_time_s) * (dpsi_then - self.dpsi_lp)
            # A believed lag is a model of the user: a command it does not explain is their own.
            tolerance = s.agreement_rad * (1.0 - (1.0 - s.lag_agreement_share) * self.lag.evidence)
            agreement = _gauss(self.dpsi_lp, tolerance)
            need = 1.0 if s.need_rad == 0 else 1.0 - _gauss(dpsi, s.need_rad)
            if spot:
                # Only a late answer is braked: the share of the user's turn that the assist asked
                # for one believed lag ago. A turn of the user's own, or with no lag, is theirs.
                explained = min(max(then[1] / user[1], 0.0), 1.0) if self.lag.ticks else 0.0
                weight = s.max_weight * self.belief.confidence * explained * need
            else:
                weight = s.max_weight * self.belief.confidence * agreement * need
            # The assist's comfort margin, as far as it has the command: the user's own share
            # gets the safety filter's hard margin.
            share = weight / s.max_weight if s.max_weight > 0 else 0.0
            comfort += share * (self.ctl.comfort_margin_m - self.ctl.footprint_margin_m)
        v = weight * blended[0] + (1.0 - weight) * user[0]
        omega = weight * blended[1] + (1.0 - weight) * user[1]
        asked = (v, omega)
        if self.ctl.footprint_check:
            v, omega = checked_command(
                self.ctl, xy_m, yaw_rad, v, omega, now_m=now_m, clearance_fn=self.check, offsets_m=self.offsets,
                current=current, accel_limits=self.accel, comfort_margin_m=comfort, reverse=user[0] < 0,
            )  # fmt: skip
            if (v, omega) == (0.0, 0.0) and asked != (0.0, 0.0) and weight > 0:
                # The assist's share made the command unsafe: the user's own, as `safety` filters
                # it, so the blend never holds the chair where the safety filter would let it go.
                v, omega = checked_command(
                    self.ctl, xy_m, yaw_rad, *user, now_m=now_m, clearance_fn=self.check, offsets_m=self.offsets,
                    current=current, accel_limits=self.accel, comfort_margin_m=self.ctl.footprint_margin_m,
                    reverse=user[0] < 0,
                )  # fmt: skip
        refused = (v, omega) == (0.0, 0.0) and asked != (0.0, 0.0)
        # The assist command logged is the one blended (on the spot, the brake).
        return AssistStep(user, blended, (v, omega), weight, belief.copy(), goal, self.lag.lag_s, refused)

    def _dpsi(self, assist: tuple[float, float], user: tuple[float, float], *, spot_rule: bool = True) -> float:
        """The heading difference the two commands reach in ``agreement_horizon_s``, radians.
        ``spot_rule``: a user driving on where the assist would turn on the spot is as far from
        it as it gets (off for a past command, whose turn on the spot a late user answers with
        its turn rate while already moving off)."""
        s = self.settings
        # Clipped, not wrapped: turning a full circle apart is as far apart as it gets.
        dpsi = min(max((assist[1] - user[1]) * s.agreement_horizon_s, -math.pi), math.pi)
        if spot_rule and assist[0] <= 0 < user[0] - s.still_mps:  # on the side it was
            dpsi = math.copysign(math.pi, self.dpsi_lp if self.dpsi_lp != 0 else dpsi)
        return dpsi


class ReactionLag:
    """An estimate of the user's reaction time: the lag ``tau`` (0 to ``lag_max_s``, in ticks of
    assisted driving) at which the assist's past turn rate best explains the user's present one.

    Each assisted tick (the history starts again after any tick without an assist command: a
    stop, reversing), for every lag, ``min((omega_user(t) - omega_assist(t - tau))^2, c^2)``
    with ``c = lag_cap_radps`` enters an exponential mean with time constant ``lag_time_s``. The
    cap keeps a user who turns elsewhere, far from every lag alike, from pointing at any lag. The
    lag of least mean is believed only if that mean is below ``lag_gain`` times the zero lag's:
    a lag must explain a clear share of what the present comparison leaves unexplained, so a user
    who reacts at once, or drives straight (where every lag fits alike), keeps a lag of 0. A
    steady turn of the user's own can still point at a lag while the assist's rate drifts toward
    it; what the blend does with a lag (compare with the past command, brake a turn on the spot
    only where that command asked for it) is built to be harmless then.

    ``evidence`` (0 to 1) is whether a lag is believed, low-passed over assisted ticks with the
    agreement's own time constant ``agreement_time_s``: after ``b`` seconds of belief it is
    about ``1 - exp(-b / agreement_time_s)``, and it eases at that rate after. For a time
    constant well above a tick it moves smoothly, so the agreement tolerance, which tightens
    with it, does not jump where a lag starts or stops being believed (a jump re-engaged the
    assist for a tick while a late user turned elsewhere). It is 0 until a lag is believed,
    however well one fits short of belief: a switch user's coarse commands fit a lag fairly
    well, and when the evidence grew with the fit alone, the tolerance tightened while their
    present command was compared and the help was taken away where they needed it. Brief
    beliefs still tighten it for a moment, and across a stop it is kept, as the estimate is,
    while the comparison starts again from the present command.
    """

    def __init__(self, settings: AssistSettings):
        self.settings = settings
        self.history: list[tuple[float, float]] = []  # the assist's commands, newest last
        self.cost = np.zeros(0)
        self.mass = np.zeros(0)
        self.samples = 0
        self.ticks = 0
        self.evidence = 0.0
        self.dt_s = 0.0

    @property
    def lag_s(self) -> float:
        """The believed lag, seconds."""
        return self.ticks * self.dt_s

    def interrupt(self) -> None:
        """A tick without an assist command: the next comparisons start from the next command
        (the estimate so far is kept)."""
        self.history.clear()

    def update(self, user: tuple[float, float], assist: tuple[float, float], dt_s: float) -> tuple[float, float]:
        """Record this tick's assist command; return the assist's command one believed lag ago
        (or the oldest recorded since the last interruption, if that is more recent), its turn
        rate as the user's input could give it (:func:`givable_turn`)."""
        s = self.settings
        n = int(round(s.lag_max_s / dt_s)) + 1 if dt_s > 0 else 1
        if n != len(self.cost) or dt_s != self.dt_s:  # a new tick length: start again
            self.history, self.cost, self.mass, self.samples, self.ticks = [], np.zeros(n), np.zeros(n), 0, 0
            self.evidence = 0.0
            self.dt_s = dt_s
        if not (math.isfinite(user[1]) and math.isfinite(assist[1])):  # nothing to learn from
            self.interrupt()
            return assist
        self.history.append((float(assist[0]), float(assist[1])))
        del self.history[:-n]
        if n == 1:
            return assist[0], float(givable_turn(assist[1], user[1], s.turn_range_radps))
        # Lag 0, 1, ... ticks, each as the user's input could give it now.
        past = givable_turn(np.array([w for _, w in reversed(self.history)]), user[1], s.turn_range_radps)
        rate = min(1.0, dt_s / s.lag_time_s)
        # Exponential sums of the differences and of their weights: their ratio is a mean that
        # does not favour the lags seen for the fewest ticks.
        self.cost *= 1.0 - rate
        self.mass *= 1.0 - rate
        self.cost[: len(past)] += rate * np.minimum((user[1] - past) ** 2, s.lag_cap_radps**2)
        self.mass[: len(past)] += rate
        self.samples += 1
        # A lag is judged once its weight is half the zero lag's (seen for about half as long).
        judged = self.mass >= 0.5 * (1.0 - (1.0 - rate) ** self.samples)
        mean = np.where(judged, self.cost / np.maximum(self.mass, 1e-300), np.inf)
        best = int(np.argmin(mean))
        ratio = mean[best] / mean[0] if mean[0] > 0 else 1.0
        self.ticks = best if ratio < s.lag_gain else 0
        self.evidence += min(1.0, dt_s / s.agreement_time_s) * (float(self.ticks > 0) - self.evidence)
        k = min(self.ticks, len(self.history) - 1)
        return self.history[-1 - k][0], float(past[k])


def givable_turn(assist_radps, user_radps: float, reach_radps: float):
    """The assist's turn rate (a number or an array) as the user's input could give it: clipped to
    ``+-reach_radps`` where the user turns the same way, unchanged where they turn the other way
    or not at all (driving straight on is as far from a fast turn as it is)."""
    clipped = np.clip(assist_radps, -reach_radps, reach_radps)
    return np.where(np.multiply(assist_radps, user_radps) > 0, clipped, assist_radps)


def _gauss(x: float, scale: float) -> float:
    """``exp(-(x / scale)^2)``; ``q * q`` goes to inf for a tiny ``scale`` where ``q ** 2`` raises."""
    q = x / scale
    return math.exp(-q * q)


def candidate_fields(problem, profile=None, *, source: str = "profile") -> tuple[np.ndarray, list]:
    """The candidate goals (N, 2) of a problem (its goal cells) and the field toward each one:
    generic, or with the ``profile``'s parameters for that goal."""
    from hfnav.planner.field import solve_field

    goals = np.asarray(problem.goal_xy_m, float).reshape(-1, 2)
    fields = []
    for xy in goals:
        goal = problem.with_goal(xy).goal
        params = None
        if profile is not None:
            params = problem.profile_params(profile, goal, source=source)
        fields.append(solve_field(problem.cspace.occupied, goal, params))
    return goals, fields


def build_assistant(problem, settings: AssistSettings, profile=None, *, source: str = "profile") -> Assistant:
    """An :class:`Assistant` on ``problem``, over its goals, on the generic field or ``profile``'s."""
    goals, fields = candidate_fields(problem, profile, source=source)
    return Assistant(problem, fields, goals, settings)
