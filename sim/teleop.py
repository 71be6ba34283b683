"""Teleoperation: drive the chair yourself and record a demonstration.

Inputs (all produce latched ``(v, omega)`` requests, limited by the chair like autonomous runs):

``TerminalInput``  keys from a terminal in cbreak mode, read with ``select`` (works over ssh and
                   headless). Terminals send no key releases, so commands latch: up/``w`` and
                   down/``s`` step the speed, left/``a`` and right/``d`` the turn rate, space
                   stops, ``q`` ends.
``GuiInput``       the same keys from the PyBullet GUI window (needs a display).
``ScriptInput``    a file of timed commands, for reproducible demonstrations and tests::

                       # t_s  command
                       0.0    set 0.6 0.0     # v_mps omega_radps
                       3.5    key a           # a key, as the terminal would send it
                       9.0    stop
                       12.0   quit

``GamepadInput``   a joystick through pygame (optional extra ``gamepad``): left stick forward
                   for speed, sideways for turn rate, any button ends.
"""

from __future__ import annotations

import math
import os
import select
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hfnav.planner.files import parse_number, read_text

__all__ = [
    "GamepadInput",
    "GuiInput",
    "KeyLatch",
    "ScriptError",
    "ScriptInput",
    "TeleopResult",
    "TerminalInput",
    "parse_script",
    "teleop",
]


class ScriptError(ValueError):
    """A teleop script is malformed; the message names the file and line."""


@dataclass
class KeyLatch:
    """Latched speed and turn-rate requests changed in steps by keys."""

    v_step_mps: float = 0.1
    omega_step_radps: float = 0.15
    v_mps: float = 0.0
    omega_radps: float = 0.0
    quit: bool = False

    def press(self, key: str) -> None:
        if key in ("w", "up"):
            self.v_mps += self.v_step_mps
        elif key in ("s", "down"):
            self.v_mps -= self.v_step_mps
        elif key in ("a", "left"):
            self.omega_radps += self.omega_step_radps
        elif key in ("d", "right"):
            self.omega_radps -= self.omega_step_radps
        elif key in (" ", "space"):
            self.v_mps = self.omega_radps = 0.0
        elif key == "q":
            self.quit = True
        self.v_mps = round(self.v_mps, 6)
        self.omega_radps = round(self.omega_radps, 6)


def parse_script(path: str | os.PathLike) -> list[tuple[float, str, tuple]]:
    """Read a script file into ``(t_s, command, args)`` sorted by time."""
    path = Path(path)
    text = read_text(path, "script file", ScriptError, max_bytes=16_000_000)
    out = []
    last = -math.inf
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        try:
            t = parse_number(parts[0])
        except ValueError:
            raise ScriptError(f"{path}:{n}: expected a time in seconds first, got '{parts[0]}'") from None
        if not math.isfinite(t) or t < 0 or t < last:
            raise ScriptError(f"{path}:{n}: times must be finite, >= 0 and non-decreasing")
        last = t
        cmd = parts[1] if len(parts) > 1 else ""
        if cmd == "set" and len(parts) == 4:
            try:
                args = (parse_number(parts[2]), parse_number(parts[3]))
            except ValueError:
                raise ScriptError(f"{path}:{n}: 'set' takes two numbers: v_mps omega_radps") from None
            if not all(math.isfinite(a) for a in args):
                raise ScriptError(f"{path}:{n}: 'set' values must be finite")
        elif cmd == "key" and len(parts) == 3:
            args = (parts[2],)
        elif cmd in ("stop", "quit") and len(parts) == 2:
            args = ()
        else:
            raise ScriptError(f"{path}:{n}: expected 'set V OMEGA', 'key K', 'stop' or 'quit', got '{line}'")
        out.append((t, cmd, args))
    if not out:
        raise ScriptError(f"{path}: no commands")
    return out


class ScriptInput:
    """Timed commands from a script; runs as fast as the simulation allows."""

    realtime = False

    def __init__(self, path):
        self.path = Path(path)
        self.commands = parse_script(path)
        self.latch = KeyLatch()
        self.next = 0

    def poll(self, t_s: float, state=None) -> KeyLatch:
        while self.next < len(self.commands) and self.commands[self.next][0] <= t_s + 1e-9:
            _, cmd, args = self.commands[self.next]
            if cmd == "set":
                self.latch.v_mps, self.latch.omega_radps = args
            elif cmd == "key":
                self.latch.press(args[0])
            elif cmd == "stop":
                self.latch.press(" ")
            elif cmd == "quit":
                self.latch.quit = True
            self.next += 1
        if self.next >= len(self.commands) and self.commands[-1][1] != "quit":
            self.latch.quit = True
        return self.latch

    def close(self) -> None:
        pass

    def describe(self) -> str:
        return f"script:{self.path}"


_ESCAPES = {"\x1b[A": "up", "\x1b[B": "down", "\x1b[C": "right", "\x1b[D": "left"}


class TerminalInput:
    """Keys from the controlling terminal (cbreak mode, restored on close)."""

    realtime = True

    def __init__(self, stream=None):
        import termios
        import tty

        self.stream = stream or sys.stdin
        if not self.stream.isatty():
            raise OSError("standard input is not a terminal")
        self.fd = self.stream.fileno()
        self.saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        self.latch = KeyLatch()
        self.buffer = ""

    def poll(self, t_s: float, state=None) -> KeyLatch:
        while select.select([self.fd], [], [], 0)[0]:
            data = os.read(self.fd, 64).decode(errors="ignore")
            if not data:
                self.latch.quit = True
                break
            self.buffer += data
        while self.buffer:
            if self.buffer.startswith("\x1b"):
                if len(self.buffer) < 3:
                    break
                key = _ESCAPES.get(self.buffer[:3], "")
                self.buffer = self.buffer[3:]
            else:
                key, self.buffer = self.buffer[0].lower(), self.buffer[1:]
            if key:
                self.latch.press(key)
        return self.latch

    def close(self) -> None:
        import termios

        termios.tcsetattr(self.fd, termios.TCSADRAIN, self.saved)

    def describe(self) -> str:
        return "terminal"


class GuiInput:
    """Keys from the PyBullet GUI (the world must be connected with ``gui=True``)."""

    realtime = True

    def __init__(self, pb, client: int):
        self.pb, self.client = pb, client
        self.latch = KeyLatch()
        self.keys = {
            ord("w"): "w", ord("s"): "s", ord("a"): "a", ord("d"): "d", ord(" "): " ", ord("q"): "q",
            pb.B3G_UP_ARROW: "up", pb.B3G_DOWN_ARROW: "down", pb.B3G_LEFT_ARROW: "left", pb.B3G_RIGHT_ARROW: "right",
        }  # fmt: skip

    def poll(self, t_s: float, state=None) -> KeyLatch:
        events = self.pb.getKeyboardEvents(physicsClientId=self.client)
        for code, state in events.items():
            if state & self.pb.KEY_WAS_TRIGGERED and code in self.keys:
                self.latch.press(self.keys[code])
        return self.latch

    def close(self) -> None:
        pass

    def describe(self) -> str:
        return "gui"


class GamepadInput:
    """A joystick through pygame: axis 1 (forward is negative) for speed, axis 0 for turning."""

    realtime = True

    def __init__(self, max_speed_mps: float, max_yaw_rate_radps: float):
        try:
            import pygame
        except ImportError:
            raise OSError("gamepad input needs pygame: pip install 'hfnav[gamepad]'") from None
        pygame.init()
        pygame.joystick.init()
        if pygame.joystick.get_count() == 0:
            raise OSError("no gamepad or joystick found")
        self.pygame = pygame
        self.stick = pygame.joystick.Joystick(0)
        self.stick.init()
        self.max_v, self.max_w = max_speed_mps, max_yaw_rate_radps
        self.latch = KeyLatch()

    def poll(self, t_s: float, state=None) -> KeyLatch:
        for event in self.pygame.event.get():
            if event.type == self.pygame.JOYBUTTONDOWN:
                self.latch.quit = True
        dead = 0.08

        def axis(k):
            a = self.stick.get_axis(k)
            return 0.0 if abs(a) < dead else a

        self.latch.v_mps = -axis(1) * self.max_v
        self.latch.omega_radps = -axis(0) * self.max_w
        return self.latch

    def close(self) -> None:
        self.pygame.quit()

    def describe(self) -> str:
        return f"gamepad:{self.stick.get_name()}"


@dataclass
class TeleopResult:
    """``refused_s``: time the footprint check stopped the chair while the user asked it to
    move (:attr:`hfnav.sim.assist.AssistStep.refused`)."""

    ticks: int
    time_s: float
    collisions: int
    reached_goal: bool
    end_reason: str
    refused_s: float = 0.0


def teleop(
    scenario,
    source,
    writer,
    *,
    world,
    start_xy_m,
    start_yaw_rad: float,
    log=None,
    max_duration_s: float = 600.0,
    stop_at_goal: bool = False,
    status=None,
    assistant=None,
) -> TeleopResult:
    """Drive the chair from ``source`` and write every control tick to ``writer``.

    The physics, limits and control rate are those of autonomous episodes (one
    :class:`~hfnav.sim.drive.ChairLoop`). ``source.poll(t_s, state)`` gives the user's command;
    an ``assistant`` (:class:`hfnav.sim.assist.Assistant`) turns it into the executed one, and
    every tick then also records the user's and the assist's commands and the weight.
    ``status(t_s, state, latch, collisions, refused)`` is called every tick, ``refused`` true
    while the footprint check stops the chair against the user's command; each such spell is
    also an event in the ``log``.
    """
    from hfnav.sim.drive import ChairLoop, LoopSettings

    loop = ChairLoop(
        world, scenario.chair, start_xy_m, start_yaw_rad,
        LoopSettings(control_rate_hz=scenario.controller.control_rate_hz),
    )  # fmt: skip
    goals = np.array(scenario.task.goal_xy_m, float).reshape(-1, 2)
    collisions, touching_before = 0, False
    refused_ticks, refused_before = 0, False
    reason, tick = "duration", 0
    wall0 = time.perf_counter()
    n_ticks = int(math.ceil(max_duration_s / loop.dt_s))
    for tick in range(n_ticks + 1):
        t_s = loop.t_s
        st = loop.state()
        latch = source.poll(t_s, st)
        touching = bool(loop.touching())
        if touching and not touching_before:
            collisions += 1
            if log is not None:
                log.log_event("teleop", t_s, f"collision {collisions}")
        touching_before = touching
        v_cmd, omega_cmd = loop.command
        user = (latch.v_mps, latch.omega_radps)
        step = None
        if assistant is not None:
            now_m = assistant.footprint_clearance_m(st.xy_m, st.yaw_rad)
            step = assistant.step(st.xy_m, st.yaw_rad, user, now_m=now_m, current=loop.command, dt_s=loop.dt_s)
        request = step.executed if step is not None else user
        refused = step is not None and step.refused
        if refused and not refused_before and log is not None:
            log.log_event(
                "teleop", t_s, "stopped: no command near the user's keeps the footprint margin",
                kind="refused", level="INFO",
            )  # fmt: skip
        refused_before = refused
        extra = {}
        if step is not None:
            extra = {
                "v_user_mps": user[0], "omega_user_radps": user[1], "v_assist_mps": step.assist[0],
                "omega_assist_radps": step.assist[1], "v_executed_mps": request[0],
                "omega_executed_radps": request[1], "assist_weight": step.weight,
            }  # fmt: skip
        writer.write(
            t_s=t_s, x_m=st.xy_m[0], y_m=st.xy_m[1], yaw_rad=st.yaw_rad, v_mps=st.v_mps,
            omega_radps=st.omega_radps, v_cmd_mps=v_cmd, omega_cmd_radps=omega_cmd, collisions=collisions, **extra,
        )  # fmt: skip
        if log is not None:
            signals = {
                "v_mps": st.v_mps,
                "omega_radps": st.omega_radps,
                "v_cmd_mps": v_cmd,
                "omega_cmd_radps": omega_cmd,
            }
            if step is not None:
                signals |= {f"assist/{k}": v for k, v in extra.items()}
                signals |= {f"belief/goal_{k + 1}": float(b) for k, b in enumerate(step.belief)}
                signals["assist/reaction_lag_s"] = step.lag_s
                signals["assist/refused"] = float(step.refused)
            log.log_pose("teleop", t_s, st.xy_m, st.yaw_rad, signals)
        if status is not None:
            status(t_s, st, latch, collisions, refused)
        if latch.quit:
            reason = "quit"
            break
        if stop_at_goal and len(goals) and np.hypot(*(goals - st.xy_m).T).min() <= scenario.task.goal_radius_m:
            reason = "goal"
            break
        if tick == n_ticks:
            break
        refused_ticks += refused  # counted as executed: the last tick's command never is
        loop.tick(*request)
        if source.realtime:
            delay = wall0 + (tick + 1) * loop.dt_s - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    st = loop.state()
    reached = bool(len(goals) and np.hypot(*(goals - st.xy_m).T).min() <= scenario.task.goal_radius_m)
    return TeleopResult(tick + 1, tick * loop.dt_s, collisions, reached, reason, refused_ticks * loop.dt_s)
