"""Scenario files: declarative TOML, loaded with ``tomllib`` into frozen dataclasses.

Every table rejects unknown keys, naming them, and every value is type- and range-checked
(a bool is not a number, a string is not a path list), so a typo fails loudly with the file and
the key instead of being ignored. Defaults live once, in the dataclasses below; the loader reads
each table into its dataclass by the field types. Paths inside a scenario are relative to the
scenario file. A scenario's ``name`` names its output files, so it is a plain name
(``[A-Za-z0-9_.-]``, at most 100 characters), never a path. See the README's "Scenario files".
"""

from __future__ import annotations

import math
import os
import re
import tomllib
import types
import typing
from dataclasses import MISSING, dataclass, field, fields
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

NAME_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")
MAX_SCENARIO_BYTES = 4_000_000


class ScenarioError(ValueError):
    """A scenario file is missing or invalid. The message names the file and the problem."""


class _FieldError(ValueError):
    def __init__(self, name: str, problem: str):
        super().__init__(f"{name} {problem}")
        self.name, self.problem = name, problem


_POSITIVE = {"check": (lambda v: v > 0, "must be > 0")}
_NON_NEGATIVE = {"check": (lambda v: v >= 0, "must be >= 0")}


def _validate(obj) -> None:
    """Range checks declared in field metadata, for the scenario's own dataclasses."""
    for f in fields(obj):
        check = f.metadata.get("check")
        value = getattr(obj, f.name)
        if check is None or value is None:
            continue
        ok, problem = check
        for v in value if isinstance(value, tuple) else (value,):
            if not ok(v):
                raise _FieldError(f.name, f"{problem}, got {value!r}")


@dataclass(frozen=True)
class Wall:
    from_xy_m: tuple[float, float]
    to_xy_m: tuple[float, float]
    thickness_m: float = field(default=0.1, metadata=_POSITIVE)
    height_m: float = field(default=1.0, metadata=_POSITIVE)
    __post_init__ = _validate


@dataclass(frozen=True)
class Box:
    center_xy_m: tuple[float, float]
    size_m: tuple[float, float, float] = field(metadata=_POSITIVE)
    yaw_rad: float = 0.0
    __post_init__ = _validate


@dataclass(frozen=True)
class Model:
    urdf: str
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    scale: float = field(default=1.0, metadata=_POSITIVE)
    __post_init__ = _validate


@dataclass(frozen=True)
class Scene:
    map: Path | None = None
    wall_height_m: float = field(default=1.0, metadata=_POSITIVE)
    walls: tuple[Wall, ...] = ()
    boxes: tuple[Box, ...] = ()
    models: tuple[Model, ...] = ()
    __post_init__ = _validate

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

    resolution_m: float = field(default=0.1, metadata=_POSITIVE)
    cells: str | None = None
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    bounds_xy_m: tuple[tuple[float, float], tuple[float, float]] | None = None
    floor_threshold_m: float = field(default=0.03, metadata=_NON_NEGATIVE)
    inflate_m: float | None = field(default=None, metadata=_NON_NEGATIVE)

    def __post_init__(self) -> None:
        _validate(self)
        if self.bounds_xy_m is not None:
            (x0, y0), (x1, y1) = self.bounds_xy_m
            if not (x1 > x0 and y1 > y0):
                raise _FieldError("bounds_xy_m", "must have xmax > xmin and ymax > ymin")


@dataclass(frozen=True)
class Task:
    start_xy_m: tuple[float, float] | None = None
    start_yaw_rad: float = 0.0
    goal_xy_m: tuple[tuple[float, float], ...] = ()
    goal_radius_m: float = field(default=0.2, metadata=_POSITIVE)
    timeout_s: float = field(default=120.0, metadata=_POSITIVE)
    __post_init__ = _validate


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


# -- reading tables ------------------------------------------------------------------------------


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class _Table:
    """Typed access to one TOML table that remembers which keys were read."""

    def __init__(self, data: Any, where: str, path: Path):
        if not isinstance(data, dict):
            raise ScenarioError(f"{path}: [{where}] must be a table")
        self.data, self.where, self.path, self.used = data, where, path, set()

    def fail(self, key: str, problem: str) -> ScenarioError:
        name = f"{self.where}.{key}" if self.where else key
        return ScenarioError(f"{self.path}: '{name}' {problem}")

    def get(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.data.get(key, default)

    def number(self, key: str, *, integer: bool = False) -> float | int | None:
        value = self.get(key)
        if value is None:
            return None
        if not _is_number(value):
            raise self.fail(key, f"must be a number, got {type(value).__name__}")
        if not math.isfinite(value):
            raise self.fail(key, "must be finite")
        if integer:
            if not float(value).is_integer():
                raise self.fail(key, f"must be a whole number, got {value}")
            return int(value)
        return float(value)

    def vector(self, key: str, n: int, value: Any = MISSING) -> tuple[float, ...] | None:
        value = self.get(key) if value is MISSING else value
        if value is None:
            return None
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(key, f"must be a list of {n} numbers, got {value!r}")
        if not all(_is_number(v) and math.isfinite(v) for v in value):
            raise self.fail(key, f"must hold {n} finite numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def vectors(self, key: str, n: int, *, min_count: int = 1) -> tuple[tuple[float, ...], ...] | None:
        value = self.get(key)
        if value is None:
            return None
        if not isinstance(value, list) or len(value) < min_count:
            raise self.fail(key, f"must be a list of at least {min_count} [{', '.join('x' * n)}] lists")
        return tuple(self.vector(key, n, v) for v in value)

    def string(self, key: str, *, choices=None) -> str | None:
        value = self.get(key)
        if value is None:
            return None
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {type(value).__name__}")
        if "\x00" in value:
            raise self.fail(key, "must not contain a NUL character")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got '{value}'")
        return value

    def boolean(self, key: str) -> bool | None:
        value = self.get(key)
        if value is not None and not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def table(self, key: str) -> _Table:
        return _Table(self.get(key, {}), f"{self.where}.{key}" if self.where else key, self.path)

    def tables(self, key: str) -> list[_Table]:
        value = self.get(key, [])
        if not isinstance(value, list):
            raise self.fail(key, "must be an array of tables ([[...]])")
        name = f"{self.where}.{key}" if self.where else key
        return [_Table(v, f"{name}[{i}]", self.path) for i, v in enumerate(value)]

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            prefix = f"{self.where}." if self.where else ""
            raise ScenarioError(f"{self.path}: unknown key '{prefix}{unknown[0]}'")


def _value(table: _Table, name: str, kind) -> Any:
    """Read one key by the field's type; ``MISSING`` for types the caller handles itself."""
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if typing.get_origin(kind) in (typing.Union, types.UnionType) and len(args) == 1:
        kind = args[0]  # an optional value: X | None
    if kind is bool:
        return table.boolean(name)
    if kind is int:
        return table.number(name, integer=True)
    if kind is float:
        return table.number(name)
    if kind is str:
        return table.string(name)
    if typing.get_origin(kind) is tuple and all(a is float for a in typing.get_args(kind)):
        return table.vector(name, len(typing.get_args(kind)))
    return MISSING


def read_table(cls, table: _Table, *, given: dict | None = None):
    """Fill the frozen dataclass ``cls`` from ``table``: each field read by its type, its default
    (from the dataclass) where the key is absent, ``given`` for fields read by the caller."""
    kwargs = dict(given or {})
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        if f.name in kwargs:
            continue
        value = _value(table, f.name, hints[f.name])
        if value is MISSING:
            continue
        if value is None:
            if f.default is MISSING and f.default_factory is MISSING:
                raise ScenarioError(f"{table.path}: '{table.where}' needs {f.name}")
            continue
        kwargs[f.name] = value
    table.done()
    try:
        return cls(**kwargs)
    except _FieldError as exc:
        raise table.fail(exc.name, exc.problem) from None
    except (TypeError, ValueError) as exc:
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


# -- the file ----------------------------------------------------------------------------------


def _read_toml(path: Path) -> dict:
    try:
        if not path.is_file():
            if not path.exists():
                raise ScenarioError(f"{path}: scenario file not found")
            raise ScenarioError(f"{path}: not a regular file")
        if path.stat().st_size > MAX_SCENARIO_BYTES:
            raise ScenarioError(f"{path}: larger than {MAX_SCENARIO_BYTES // 1_000_000} MB; not a scenario file")
        return tomllib.loads(path.read_text())
    except UnicodeDecodeError:
        raise ScenarioError(f"{path}: not a text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: TOML syntax error: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror or exc})") from None


def _scene(s: _Table, base: Path) -> Scene:
    walls = tuple(read_table(Wall, t) for t in s.tables("walls"))
    boxes = tuple(read_table(Box, t) for t in s.tables("boxes"))
    models = []
    for t in s.tables("models"):
        urdf = t.string("urdf")
        if not urdf:
            raise ScenarioError(f"{s.path}: '{t.where}' needs urdf")
        local = base / urdf
        models.append(read_table(Model, t, given={"urdf": str(local) if local.is_file() else urdf}))
    map_name = s.string("map")
    given = {"map": base / map_name if map_name else None, "walls": walls, "boxes": boxes, "models": tuple(models)}
    scene = read_table(Scene, s, given=given)
    if scene.map is not None and not scene.map.is_file():
        raise ScenarioError(f"{s.path}: 'scene.map' file not found: {scene.map}")
    return scene


def _task(t: _Table) -> Task:
    goal = t.get("goal_xy_m")
    if goal is not None and isinstance(goal, list) and goal and isinstance(goal[0], list):
        goals = t.vectors("goal_xy_m", 2)
    else:
        goals = (t.vector("goal_xy_m", 2),) if goal is not None else ()
    return read_table(Task, t, given={"goal_xy_m": goals})


def _demos(top: _Table, base: Path) -> tuple[Demo, ...]:
    demos = []
    for d in top.tables("demos"):
        file = d.string("file")
        cells = d.vectors("cells_rc", 2, min_count=2)
        if (file is None) == (cells is None):
            raise ScenarioError(f"{d.path}: '{d.where}' needs exactly one of file or cells_rc")
        role = d.string("role", choices=("train", "heldout")) or "train"
        d.done()
        demos.append(Demo((base / file) if file else None, cells, role))
    return tuple(demos)


def _load(path: Path) -> Scenario:
    top = _Table(_read_toml(path), "", path)
    base = path.parent
    name = top.string("name")
    if not name:
        raise ScenarioError(f"{path}: missing 'name'")
    if not NAME_PATTERN.fullmatch(name):
        raise ScenarioError(
            f"{path}: 'name' must be a plain name of letters, digits, '_', '.' and '-' (at most 100, "
            f"not starting with '.' or '-'); it names the output files, got {name[:120]!r}"
        )
    scene = _scene(top.table("scene"), base)
    g = top.table("grid")
    bounds = g.vectors("bounds_xy_m", 2, min_count=2)
    if bounds is not None and len(bounds) != 2:
        raise g.fail("bounds_xy_m", "must be [[xmin, ymin], [xmax, ymax]]")
    grid = read_table(GridSpec, g, given={"bounds_xy_m": bounds})
    if grid.cells is None and scene.empty:
        raise ScenarioError(f"{path}: give either [grid] cells or a [scene] with a map, walls, boxes or models")
    lt = top.table("learn")
    learn = LearnSpec(
        lt.string("method", choices=("adjoint", "paper")) or "adjoint",
        read_table(SupervisionSettings, lt.table("supervision")),
        read_table(LearnSettings, lt.table("optimizer")),
    )
    lt.done()
    scenario = Scenario(
        name=name,
        path=path,
        description=top.string("description") or "",
        scene=scene,
        grid=grid,
        chair=read_table(ChairParams, top.table("chair")),
        controller=read_table(ControllerSettings, top.table("controller")),
        task=_task(top.table("task")),
        demos=_demos(top, base),
        learn=learn,
    )
    top.done()
    return scenario


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Load and validate a scenario file.

    Raises
    ------
    ScenarioError
        With one line naming the file and the problem.
    """
    return _load(Path(path))
