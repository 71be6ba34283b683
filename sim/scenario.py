"""Scenario files: declarative TOML, loaded with ``tomllib`` into frozen dataclasses.

Every table rejects unknown keys, naming them, and every value is type- and range-checked
(a bool is not a number, a string is not a path list), so a typo fails loudly with the file and
the key instead of being ignored. Defaults live once, in the dataclasses below; the loader reads
each table into its dataclass by the field types. Paths inside a scenario are relative to the
scenario file. A scenario's ``name`` names its output files, so it is a plain name
(``[A-Za-z0-9_.-]``, at most 100 characters), never a path. See the README's "Scenario files".
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hfnav.planner.demos import SupervisionSettings
from hfnav.planner.files import read_text, shown
from hfnav.planner.grid import OccupancyGrid
from hfnav.planner.learn import LearnSettings
from hfnav.sim.chair import ChairParams
from hfnav.sim.controller import ControllerSettings
from hfnav.sim.tables import NON_NEGATIVE, POSITIVE, FieldError, Table, TableError, one_of, read_table, validate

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
    "scenario_files",
    "read_toml",
]

NAME_PATTERN = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")
MAX_SCENARIO_BYTES = 4_000_000


class ScenarioError(TableError):
    """A scenario file is missing or invalid. The message names the file and the problem."""


@dataclass(frozen=True)
class Wall:
    from_xy_m: tuple[float, float]
    to_xy_m: tuple[float, float]
    thickness_m: float = field(default=0.1, metadata=POSITIVE)
    height_m: float = field(default=1.0, metadata=POSITIVE)
    __post_init__ = validate


@dataclass(frozen=True)
class Box:
    center_xy_m: tuple[float, float]
    size_m: tuple[float, float, float] = field(metadata=POSITIVE)
    yaw_rad: float = 0.0
    __post_init__ = validate


@dataclass(frozen=True)
class Model:
    urdf: str
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    scale: float = field(default=1.0, metadata=POSITIVE)
    __post_init__ = validate


@dataclass(frozen=True)
class Scene:
    """``unknown``: what a map's unknown cells are for planning, ``"obstacle"`` (the default, as
    a careful planner treats space it has not seen) or ``"free"``."""

    map: Path | None = None
    wall_height_m: float = field(default=1.0, metadata=POSITIVE)
    unknown: str = field(default="obstacle", metadata=one_of("obstacle", "free"))
    walls: tuple[Wall, ...] = ()
    boxes: tuple[Box, ...] = ()
    models: tuple[Model, ...] = ()
    __post_init__ = validate

    @property
    def empty(self) -> bool:
        return self.map is None and not (self.walls or self.boxes or self.models)


@dataclass(frozen=True)
class GridSpec:
    """How the planning grid is obtained.

    ``cells`` (grid-only scenarios) gives the occupancy directly as text rows, top row first:
    ``#`` obstacle, ``.`` free, ``G`` goal. Otherwise the grid is measured from the scene
    over ``bounds_xy_m`` (default: the scene's extent plus one cell): ``occupancy``
    ``"conservative"`` marks every cell an obstacle touches, ``"centre"`` only the cells whose
    centre an obstacle covers (see :mod:`hfnav.sim.world`); the default is conservative for
    scenes with a map and centre otherwise. URDF models are sampled by rays at most
    ``model_sample_m`` apart.
    """

    resolution_m: float = field(default=0.1, metadata=POSITIVE)
    cells: str | None = None
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    bounds_xy_m: tuple[tuple[float, float], tuple[float, float]] | None = None
    floor_threshold_m: float = field(default=0.03, metadata=NON_NEGATIVE)
    inflate_m: float | None = field(default=None, metadata=NON_NEGATIVE)
    occupancy: str | None = field(default=None, metadata=one_of("conservative", "centre"))
    model_sample_m: float = field(default=0.02, metadata=POSITIVE)

    def __post_init__(self) -> None:
        validate(self)
        if self.bounds_xy_m is not None:
            (x0, y0), (x1, y1) = self.bounds_xy_m
            if not (x1 > x0 and y1 > y0):
                raise FieldError("bounds_xy_m", "must have xmax > xmin and ymax > ymin")


@dataclass(frozen=True)
class Task:
    start_xy_m: tuple[float, float] | None = None
    start_yaw_rad: float = 0.0
    goal_xy_m: tuple[tuple[float, float], ...] = ()
    goal_radius_m: float = field(default=0.2, metadata=POSITIVE)
    timeout_s: float = field(default=120.0, metadata=POSITIVE)
    __post_init__ = validate


@dataclass(frozen=True)
class Demo:
    """A demonstration: a teleop CSV (``file``) or, for grid-only scenarios, cells ``[row, col]``."""

    file: Path | None = None
    cells_rc: tuple[tuple[float, float], ...] | None = None
    role: str = "train"


@dataclass(frozen=True)
class LearnSpec:
    """``[learn]``: how to learn from the scenario's demonstrations.

    ``handed`` is what the user or clinician says of the preference the demonstrations show:
    ``true`` if it keeps a hand whichever way the chair travels ("keep right": on the way back,
    the other side of the corridor), ``false`` if it keeps a side of the place ("a wide berth
    of the table", "follow the wall I am beside": on the way back, the same obstacles and walls,
    on the other hand), absent if not said (the fit decides; one drive cannot tell the two).
    """

    method: str = "adjoint"
    supervision: SupervisionSettings = field(default_factory=SupervisionSettings)
    settings: LearnSettings = field(default_factory=LearnSettings)
    handed: bool | None = None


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
    sources: tuple[Path, ...] = ()  # the TOML files read: this one, then those of [scene] from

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


def read_toml(path: Path) -> dict:
    """The parsed TOML of a scenario file, or ScenarioError naming the file and the problem."""
    text = read_text(path, "scenario file", ScenarioError, max_bytes=MAX_SCENARIO_BYTES)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{shown(path)}: TOML syntax error: {exc}") from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise ScenarioError(f"{shown(path)}: not a usable scenario file ({exc})") from None
    except RecursionError:
        raise ScenarioError(f"{shown(path)}: values nested too deeply to be a scenario") from None


def _scene(s: Table, base: Path) -> Scene:
    walls = tuple(read_table(Wall, t) for t in s.tables("walls"))
    boxes = tuple(read_table(Box, t) for t in s.tables("boxes"))
    models = []
    for t in s.tables("models"):
        urdf = t.string("urdf")
        if not urdf:
            raise ScenarioError(f"{s.path}: '{t.where}' needs urdf")
        models.append(read_table(Model, t, given={"urdf": _model_file(urdf, base, t)}))
    map_name = s.string("map")
    given = {"map": base / map_name if map_name else None, "walls": walls, "boxes": boxes, "models": tuple(models)}
    scene = read_table(Scene, s, given=given)
    if scene.map is not None and not scene.map.is_file():
        raise ScenarioError(f"{s.path}: 'scene.map' file not found: {scene.map}")
    return scene


def _model_file(urdf: str, base: Path, t: Table) -> str:
    """A model's URDF: a file beside the scenario, or one inside pybullet_data, checked now so
    that a wrong path is an input error, not a crash in PyBullet's C++."""
    from hfnav.sim import pybullet_data_path

    for candidate in (base / urdf, Path(pybullet_data_path()) / urdf):
        if candidate.is_file() and candidate.suffix.lower() == ".urdf":
            return str(candidate)
    raise t.fail("urdf", f"must name a .urdf file beside the scenario or inside pybullet_data, got {urdf!r}")


def _task(t: Table) -> Task:
    goal = t.get("goal_xy_m")
    if goal is not None and isinstance(goal, list) and goal and isinstance(goal[0], list):
        goals = t.vectors("goal_xy_m", 2)
    else:
        goals = (t.vector("goal_xy_m", 2),) if goal is not None else ()
    return read_table(Task, t, given={"goal_xy_m": goals})


def _demos(top: Table, base: Path) -> tuple[Demo, ...]:
    demos = []
    for d in top.tables("demos"):
        file = d.string("file")
        cells = d.vectors("cells_rc", 2, min_count=2)
        if (file is None) == (cells is None):
            raise ScenarioError(f"{d.path}: '{d.where}' needs exactly one of file or cells_rc")
        if file is not None and not file.strip():
            raise ScenarioError(f"{d.path}: '{d.where}.file' is empty; give the demonstration's CSV")
        role = d.string("role", choices=("train", "heldout")) or "train"
        d.done()
        demos.append(Demo((base / file) if file else None, cells, role))
    return tuple(demos)


def _scene_from(s: Table, base: Path, seen: tuple[Path, ...]) -> Scenario | None:
    """The scenario whose scene ``[scene] from = "other.toml"`` names (same building, another task)."""
    source = s.string("from")
    if source is None:
        return None
    if set(s.data) != {"from"}:
        raise s.fail("from", "takes the whole scene from another scenario file; give no other [scene] keys")
    other = (base / source).resolve()
    if other in seen or len(seen) > 8:
        raise s.fail("from", f"forms a loop of scenario files through {other}")
    return _load(other, seen)


def _load(path: Path, seen: tuple[Path, ...] = ()) -> Scenario:
    top = Table(read_toml(path), "", path, ScenarioError)  # read first: it refuses links that loop
    seen = (*seen, path.resolve())
    base = path.parent
    name = top.string("name")
    if not name:
        raise ScenarioError(f"{path}: missing 'name'")
    if not NAME_PATTERN.fullmatch(name):
        raise ScenarioError(
            f"{path}: 'name' must be a plain name of letters, digits, '_', '.' and '-' (at most 100, "
            f"not starting with '.' or '-'); it names the output files, got {name[:120]!r}"
        )
    s = top.table("scene")
    source = _scene_from(s, base, seen)
    scene = source.scene if source is not None else _scene(s, base)
    g = top.table("grid")
    bounds = g.vectors("bounds_xy_m", 2, min_count=2)
    if bounds is not None and len(bounds) != 2:
        raise g.fail("bounds_xy_m", "must be [[xmin, ymin], [xmax, ymax]]")
    if source is not None and "grid" not in top.data:
        grid = source.grid
        g.done()
    else:
        grid = read_table(GridSpec, g, given={"bounds_xy_m": bounds})
    if grid.cells is None and scene.empty:
        raise ScenarioError(f"{path}: give either [grid] cells or a [scene] with a map, walls, boxes or models")
    lt = top.table("learn")
    learn = LearnSpec(
        lt.string("method", choices=("adjoint", "paper")) or "adjoint",
        read_table(SupervisionSettings, lt.table("supervision")),
        read_table(LearnSettings, lt.table("optimizer")),
        lt.boolean("handed"),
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
        sources=(path, *(source.sources if source is not None else ())),
    )
    top.done()
    return scenario


def scenario_files(scenario: Scenario) -> list[Path]:
    """Every file ``scenario`` is read from: its TOML files (its own and those of ``[scene]
    from``), its map's YAML and image, its URDF models and the meshes they name, and its
    demonstrations' CSVs. A command must never write over one of them."""
    from hfnav.planner.grid import ros_map_image_path

    scene = scenario.scene
    files = [*(scenario.sources or (scenario.path,))]
    if scene.map is not None:
        files += [scene.map, ros_map_image_path(scene.map)]
    for model in scene.models:
        files += [Path(model.urdf), *_urdf_meshes(Path(model.urdf))]
    files += [d.file for d in scenario.demos if d.file is not None]
    return [f for f in files if f is not None]


def _urdf_meshes(urdf: Path) -> list[Path]:
    """The mesh files a URDF names by a path of its own (not ``package://``), beside it."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(read_text(urdf, "URDF", ScenarioError, max_bytes=4_000_000))
    except (ScenarioError, ET.ParseError):
        return []
    names = {m.get("filename", "") for m in root.iter("mesh")}
    return [
        urdf.parent / n.removeprefix("file://") for n in sorted(names) if n and "://" not in n.removeprefix("file://")
    ]


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Load and validate a scenario file.

    Raises
    ------
    ScenarioError
        With one line naming the file and the problem.
    """
    return _load(Path(path))
