"""The one loop that steps the chair: spawn, settle, then control ticks over 240 Hz physics.

Autonomous episodes (:mod:`hfnav.sim.episode`) and teleoperation (:mod:`hfnav.sim.teleop`) both
drive the chair through a :class:`ChairLoop`, so they share the physics, the command limits and
the control rate. Each :meth:`ChairLoop.tick` applies one ``(v, omega)`` request for one control
period: the request is rate-limited and clipped by the chair before every physics step, and
odometry is integrated after it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hfnav.sim.chair import Chair, ChairParams, ChairState
from hfnav.sim.world import PHYSICS_DT_S

__all__ = ["ChairLoop", "LoopSettings"]


@dataclass(frozen=True)
class LoopSettings:
    """Settings of the chair loop.

    Attributes
    ----------
    control_rate_hz : float
        Control ticks per second; each lasts a whole number of physics steps.
    settle_steps : int
        Physics steps after spawning with the motors holding still, so the chair rests on its
        wheels before the first command (0.2 s at 240 Hz).
    tipped_rad : float
        Tilt beyond which the chair counts as tipped over.
    """

    control_rate_hz: float = 30.0
    settle_steps: int = 48
    tipped_rad: float = 0.35

    @property
    def steps_per_tick(self) -> int:
        return max(1, int(round(1.0 / (self.control_rate_hz * PHYSICS_DT_S))))

    @property
    def dt_s(self) -> float:
        """Length of one control tick, seconds."""
        return self.steps_per_tick * PHYSICS_DT_S


class ChairLoop:
    """A chair spawned in an open world, stepped one control tick at a time.

    Parameters
    ----------
    world : sim.world.World
    params : ChairParams
    start_xy_m : (2,)
    start_yaw_rad : float
    settings : LoopSettings
    """

    def __init__(self, world, params: ChairParams, start_xy_m, start_yaw_rad: float, settings: LoopSettings):
        self.world, self.settings = world, settings
        self.chair = Chair(world.client, params, np.asarray(start_xy_m, float), float(start_yaw_rad))
        for _ in range(settings.settle_steps):
            self.chair.apply(PHYSICS_DT_S)
            world.step()
        self.ticks = 0

    @property
    def t_s(self) -> float:
        """Simulated time since the first tick, seconds."""
        return self.ticks * self.settings.dt_s

    @property
    def dt_s(self) -> float:
        return self.settings.dt_s

    @property
    def command(self) -> tuple[float, float]:
        """The rate-limited ``(v_mps, omega_radps)`` being applied now."""
        return float(self.chair.command[0]), float(self.chair.command[1])

    @property
    def wheel_command_radps(self) -> np.ndarray:
        return self.chair.wheel_command_radps

    def state(self) -> ChairState:
        return self.chair.state()

    def touching(self) -> list[int]:
        """Static bodies in contact with the chair."""
        return self.world.contacts(self.chair.body)

    def tipped(self, state: ChairState) -> bool:
        return state.tilt_rad > self.settings.tipped_rad

    def tick(self, v_mps: float, omega_radps: float) -> None:
        """Apply the request ``(v, omega)`` for one control period."""
        for _ in range(self.settings.steps_per_tick):
            self.chair.limit(v_mps, omega_radps, PHYSICS_DT_S)
            self.chair.apply(PHYSICS_DT_S)
            self.world.step()
            self.chair.update_odometry(PHYSICS_DT_S)
        self.ticks += 1
