"""Scenario files: declarative TOML, loaded with ``tomllib`` into frozen dataclasses.

Every table rejects unknown keys, naming them, and every value is type- and range-checked,
so a typo fails loudly with the file and the key instead of being ignored. Paths inside a
scenario are relative to the scenario file. See the README's "Scenario files" section for
the reference.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from hfnav.planner.demos import SupervisionSettings
from hfnav.planner.grid import OccupancyGrid
from hfnav.planner.learn import LearnSettings
from hfnav.sim.chair import ChairParams
from hfnav.sim.controller import ControllerSettings

__all__ = [
    "Box",
    "Demo",
    "GridSpec",
    "LearnSpec",
    "Model",
    "Scenario",
    "ScenarioError",
    "Scene",
    "Task",
    "Wall",
    "load_scenario",
]


class ScenarioError(ValueError):
    """A scenario file is missing or invalid. The message names the file and the problem."""


@dataclass(frozen=True)
class Wall:
    from_xy_m: tuple[float, float]
    to_xy_m: tuple[float, float]
    thickness_m: float = 0.1
    height_m: float = 1.0


@dataclass(frozen=True)
class Box:
    center_xy_m: tuple[float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class Model:
    urdf: str
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    scale: float = 1.0


@dataclass(frozen=True)
class Scene:
    map: Path | None = None
    wall_height_m: float = 1.0
    walls: tuple[Wall, ...] = ()
    boxes: tuple[Box, ...] = ()
    models: tuple[Model, ...] = ()

    @property
    def empty(self) -> bool:
        return self.map is None and not (self.walls or self.boxes or self.models)


@dataclass(frozen=True)
class GridSpec:
    """How the planning grid is obtained.

    ``cells`` (grid-only scenarios) gives the occupancy directly as text rows, top row first:
    ``#`` obstacle, ``.`` free, ``G`` goal. Otherwise the grid is ray-cast from the scene
    over ``bounds_xy_m`` (default: the scene's extent plus one cell).
    """

    resolution_m: float = 0.1
    cells: str | None = None
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    bounds_xy_m: tuple[tuple[float, float], tuple[float, float]] | None = None
    floor_threshold_m: float = 0.03
    inflate_m: float | None = None


@dataclass(frozen=True)
class Task:
    start_xy_m: tuple[float, float] | None = None
    start_yaw_rad: float = 0.0
    goal_xy_m: tuple[tuple[float, float], ...] = ()
    goal_radius_m: float = 0.2
    timeout_s: float = 120.0


@dataclass(frozen=True)
class Demo:
    """A demonstration: a teleop CSV (``file``) or, for grid-only scenarios, cells ``[row, col]``."""

    file: Path | None = None
    cells_rc: tuple[tuple[float, float], ...] | None = None
    role: str = "train"


@dataclass(frozen=True)
class LearnSpec:
    method: str = "adjoint"
    supervision: SupervisionSettings = field(default_factory=SupervisionSettings)
    settings: LearnSettings = field(default_factory=LearnSettings)


@dataclass(frozen=True)
class Scenario:
    name: str
    path: Path
    description: str = ""
    scene: Scene = field(default_factory=Scene)
    grid: GridSpec = field(default_factory=GridSpec)
    chair: ChairParams = field(default_factory=ChairParams)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    task: Task = field(default_factory=Task)
    demos: tuple[Demo, ...] = ()
    learn: LearnSpec = field(default_factory=LearnSpec)

    @property
    def grid_only(self) -> bool:
        return self.grid.cells is not None

    @property
    def train_demos(self) -> tuple[Demo, ...]:
        return tuple(d for d in self.demos if d.role == "train")

    @property
    def heldout_demos(self) -> tuple[Demo, ...]:
        return tuple(d for d in self.demos if d.role == "heldout")

    def cell_grid(self) -> tuple[OccupancyGrid, np.ndarray]:
        """For grid-only scenarios: the grid and its goal mask from ``[grid] cells``."""
        if self.grid.cells is None:
            raise ScenarioError(f"{self.path}: not a grid-only scenario")
        return parse_cells(self.grid.cells, self.grid, self.path)


# -- validation helpers --------------------------------------------------------------------


class _Table:
    """Typed access to one TOML table that remembers which keys were read."""

    def __init__(self, data: Any, where: str, path: Path):
        if not isinstance(data, dict):
            raise ScenarioError(f"{path}: [{where}] must be a table")
        self.data, self.where, self.path, self.used = data, where, path, set()

    def _fail(self, key: str, problem: str) -> ScenarioError:
        name = f"{self.where}.{key}" if self.where else key
        return ScenarioError(f"{self.path}: '{name}' {problem}")

    def get(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.data.get(key, default)

    def number(self, key, default=None, *, lo=None, hi=None, positive=False, integer=False):
        value = self.get(key, default)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self._fail(key, f"must be a number, got {type(value).__name__}")
        if integer and not float(value).is_integer():
            raise self._fail(key, f"must be a whole number, got {value}")
        if not math.isfinite(value):
            raise self._fail(key, "must be finite")
        if positive and value <= 0:
            raise self._fail(key, f"must be > 0, got {value}")
        if lo is not None and value < lo:
            raise self._fail(key, f"must be >= {lo}, got {value}")
        if hi is not None and value > hi:
            raise self._fail(key, f"must be <= {hi}, got {value}")
        return int(value) if integer else float(value)

    def vector(self, key, n, default=None):
        value = self.get(key, default)
        if value is None:
            return None
        if not isinstance(value, (list, tuple)) or len(value) != n:
            raise self._fail(key, f"must be a list of {n} numbers, got {value!r}")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self._fail(key, f"must hold {n} finite numbers, got {value!r}")
            out.append(float(v))
        return tuple(out)

    def string(self, key, default=None, *, choices=None):
        value = self.get(key, default)
        if value is None:
            return None
        if not isinstance(value, str):
            raise self._fail(key, f"must be a string, got {type(value).__name__}")
        if choices is not None and value not in choices:
            raise self._fail(key, f"must be one of {', '.join(choices)}, got '{value}'")
        return value

    def table(self, key) -> _Table:
        return _Table(self.get(key, {}), f"{self.where}.{key}" if self.where else key, self.path)

    def tables(self, key) -> list[_Table]:
        value = self.get(key, [])
        if not isinstance(value, list):
            raise self._fail(key, "must be an array of tables ([[...]])")
        name = f"{self.where}.{key}" if self.where else key
        return [_Table(v, f"{name}[{i}]", self.path) for i, v in enumerate(value)]

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            prefix = f"{self.where}." if self.where else ""
            raise ScenarioError(f"{self.path}: unknown key '{prefix}{unknown[0]}'")


def _dataclass_from_table(cls, table: _Table, *, skip=()):
    """Fill a frozen dataclass of numbers/strings/bools from a table, checking each type."""
    kwargs = {}
    defaults = cls()
    for f in fields(cls):
        if f.name in skip or f.name not in table.data:
            continue
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            value = table.get(f.name)
            if not isinstance(value, bool):
                raise table._fail(f.name, f"must be true or false, got {value!r}")
        elif isinstance(default, int):
            value = table.number(f.name, integer=True)
        elif isinstance(default, float):
            value = table.number(f.name)
        elif isinstance(default, str):
            value = table.string(f.name)
        else:
            continue
        kwargs[f.name] = value
    table.done()
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ScenarioError(f"{table.path}: [{table.where}] {exc}") from None


def parse_cells(text: str, spec: GridSpec, path: Path) -> tuple[OccupancyGrid, np.ndarray]:
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    if not lines:
        raise ScenarioError(f"{path}: 'grid.cells' is empty")
    width = len(lines[0])
    for k, ln in enumerate(lines):
        if len(ln) != width:
            raise ScenarioError(f"{path}: 'grid.cells' row {k + 1} has {len(ln)} cells, expected {width}")
        bad = set(ln) - set("#.G")
        if bad:
            raise ScenarioError(f"{path}: 'grid.cells' row {k + 1} has unknown symbol '{sorted(bad)[0]}'")
    chars = np.array([list(ln) for ln in lines])[::-1]
    grid = OccupancyGrid(chars == "#", spec.resolution_m, spec.origin_xy_m, {"source": str(path)})
    return grid, chars == "G"


def _load(path: Path) -> Scenario:
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{path}: scenario file not found") from None
    except IsADirectoryError:
        raise ScenarioError(f"{path}: is a directory, not a scenario file") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: TOML syntax error: {exc}") from None
    base = path.parent
    top = _Table(raw, "", path)
    name = top.string("name")
    if not name:
        raise ScenarioError(f"{path}: missing 'name'")
    description = top.string("description", "")

    s = top.table("scene")
    map_path = s.string("map")
    walls = []
    for t in s.tables("walls"):
        walls.append(
            Wall(
                t.vector("from_xy_m", 2),
                t.vector("to_xy_m", 2),
                t.number("thickness_m", 0.1, positive=True),
                t.number("height_m", 1.0, positive=True),
            )
        )
        if walls[-1].from_xy_m is None or walls[-1].to_xy_m is None:
            raise ScenarioError(f"{path}: '{t.where}' needs from_xy_m and to_xy_m")
        t.done()
    boxes = []
    for t in s.tables("boxes"):
        box = Box(t.vector("center_xy_m", 2), t.vector("size_m", 3), t.number("yaw_rad", 0.0))
        if box.center_xy_m is None or box.size_m is None:
            raise ScenarioError(f"{path}: '{t.where}' needs center_xy_m and size_m")
        if min(box.size_m) <= 0:
            raise ScenarioError(f"{path}: '{t.where}.size_m' must be positive, got {list(box.size_m)}")
        boxes.append(box)
        t.done()
    models = []
    for t in s.tables("models"):
        urdf = t.string("urdf")
        if not urdf:
            raise ScenarioError(f"{path}: '{t.where}' needs urdf")
        local = base / urdf
        models.append(
            Model(
                str(local) if local.exists() else urdf,
                t.vector("position_m", 3, (0.0, 0.0, 0.0)),
                t.number("yaw_rad", 0.0),
                t.number("scale", 1.0, positive=True),
            )
        )
        t.done()
    scene = Scene(
        map=(base / map_path) if map_path else None,
        wall_height_m=s.number("wall_height_m", 1.0, positive=True),
        walls=tuple(walls),
        boxes=tuple(boxes),
        models=tuple(models),
    )
    s.done()
    if scene.map is not None and not scene.map.exists():
        raise ScenarioError(f"{path}: 'scene.map' file not found: {scene.map}")

    g = top.table("grid")
    bounds = g.get("bounds_xy_m")
    if bounds is not None:
        try:
            (x0, y0), (x1, y1) = bounds
            bounds = ((float(x0), float(y0)), (float(x1), float(y1)))
        except (TypeError, ValueError):
            raise ScenarioError(f"{path}: 'grid.bounds_xy_m' must be [[xmin, ymin], [xmax, ymax]]") from None
        if not (x1 > x0 and y1 > y0):
            raise ScenarioError(f"{path}: 'grid.bounds_xy_m' must have xmax > xmin and ymax > ymin")
    grid = GridSpec(
        resolution_m=g.number("resolution_m", 0.1, positive=True),
        cells=g.string("cells"),
        origin_xy_m=g.vector("origin_xy_m", 2, (0.0, 0.0)),
        bounds_xy_m=bounds,
        floor_threshold_m=g.number("floor_threshold_m", 0.03, lo=0.0),
        inflate_m=g.number("inflate_m", None, lo=0.0),
    )
    g.done()
    if grid.cells is None and scene.empty:
        raise ScenarioError(f"{path}: give either [grid] cells or a [scene] with a map, walls, boxes or models")

    chair = _dataclass_from_table(ChairParams, top.table("chair"))
    controller = _dataclass_from_table(ControllerSettings, top.table("controller"))

    t = top.table("task")
    goal = t.get("goal_xy_m")
    goals: tuple = ()
    if goal is not None:
        if isinstance(goal, list) and goal and isinstance(goal[0], list):
            goals = tuple(_Table({"goal_xy_m": gg}, "task", path).vector("goal_xy_m", 2) for gg in goal)
        else:
            goals = (t.vector("goal_xy_m", 2),)
    task = Task(
        start_xy_m=t.vector("start_xy_m", 2),
        start_yaw_rad=t.number("start_yaw_rad", 0.0),
        goal_xy_m=goals,
        goal_radius_m=t.number("goal_radius_m", 0.2, positive=True),
        timeout_s=t.number("timeout_s", 120.0, positive=True),
    )
    t.done()

    demos = []
    for d in top.tables("demos"):
        file = d.string("file")
        cells = d.get("cells_rc")
        role = d.string("role", "train", choices=("train", "heldout"))
        if (file is None) == (cells is None):
            raise ScenarioError(f"{path}: '{d.where}' needs exactly one of file or cells_rc")
        if cells is not None:
            try:
                cells = tuple((float(r), float(c)) for r, c in cells)
            except (TypeError, ValueError):
                raise ScenarioError(f"{path}: '{d.where}.cells_rc' must be a list of [row, col]") from None
            if len(cells) < 2 or not np.isfinite(cells).all():
                raise ScenarioError(f"{path}: '{d.where}.cells_rc' needs at least two finite cells")
        demos.append(Demo((base / file) if file else None, cells, role))
        d.done()

    lt = top.table("learn")
    method = lt.string("method", "adjoint", choices=("adjoint", "paper"))
    sup = _dataclass_from_table(SupervisionSettings, lt.table("supervision"))
    settings = _dataclass_from_table(LearnSettings, lt.table("optimizer"))
    lt.done()
    top.done()
    return Scenario(
        name=name,
        path=path,
        description=description,
        scene=scene,
        grid=grid,
        chair=chair,
        controller=controller,
        task=task,
        demos=tuple(demos),
        learn=LearnSpec(method, sup, settings),
    )


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Load and validate a scenario file.

    Raises
    ------
    ScenarioError
        With one line naming the file and the problem.
    """
    return _load(Path(path))
