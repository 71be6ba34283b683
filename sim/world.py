"""PyBullet scenes from scenarios, and their occupancy grids.

One :class:`World` owns one physics client, always passed explicitly. It is a context
manager: leaving it disconnects the client, so no state leaks between episodes.

Static geometry. Every wall, box and extruded map rectangle is a box. A scene of at most
``join_above`` (64) boxes gets a box body per box, for exact box contacts. A larger one, such as
a SLAM map of thousands of wall pieces, is joined into static triangle-mesh bodies of up to
``pieces_per_body`` boxes (4096: PyBullet refuses a mesh of much more than 32k vertices, a
compound shape keeps only 16 children and a multibody 128 links), so the broadphase sees one
body, with Bullet's BVH over its triangles, instead of thousands. The scene collides with the
chair and with rays, never with the floor or itself, so pieces resting on the floor cost nothing
per step. The meshes are loaded from OBJ files in a temporary folder of the process, removed at
exit (and by the next process, if this one was killed): PyBullet never frees a mesh handed to it
as vertices, but reuses a file it has read (in single precision: vertices move by up to about
5e-6 m). URDF models stay bodies of their own.

Occupancy. ``[grid] occupancy = "conservative"`` (the default for scenes with a map) marks a
cell if any obstacle touches it: the boxes are rasterised exactly (:mod:`hfnav.planner.raster`),
and URDF models, whose geometry is not boxes, are sampled by vertical rays on a lattice of at
most ``model_sample_m`` spacing over their bounding boxes; :meth:`World.obstacle_distance_m`
gives the distances to the geometry that its C-space is inflated by. :meth:`World.obstacle_geometry`
gives that geometry itself (the boxes, and the cells of the rest), which the footprint check and
the clearance figures measure against, whatever the grid's method. ``"centre"`` (the default
for hand-built scenes, on which the transfer hyperparameters were chosen) is one vertical ray
per cell centre, which loses obstacles that cover no centre. Rays are cast from above everything
down to ``floor_threshold_m`` with ``rayTestBatch``, in chunks of at most 16383 rays (the batch
returns one result fewer than it is given at 16384), and the chair's collision group is masked
out so it never shows up in the grid. A ROS map's unknown cells are carried into the grid as
``meta["unknown"]`` (any cell that overlaps an unknown pixel), and blocked for planning unless
``[scene] unknown = "free"``; they are not walls in the simulation.
"""

from __future__ import annotations

import atexit
import hashlib
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hfnav.planner.grid import OccupancyGrid, RosMap, read_ros_map
from hfnav.planner.raster import ObstacleGeometry, downsample_any, rasterize_rectangles
from hfnav.sim.chair import FLOOR_GROUP, SCENE_GROUP, SCENE_MASK
from hfnav.sim.scenario import GridSpec, Scenario, ScenarioError

__all__ = ["RAY_BATCH", "SceneBox", "World", "merge_rectangles"]

RAY_BATCH = 16383
PHYSICS_DT_S = 1.0 / 240.0
PIECES_PER_BODY = 4096
JOIN_ABOVE = 64


@dataclass(frozen=True)
class SceneBox:
    """A static box for logging: centre (3,), half sizes (3,), yaw about z, and a label."""

    center_m: tuple[float, float, float]
    half_size_m: tuple[float, float, float]
    yaw_rad: float
    label: str


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
# Twelve outward-facing triangles of the box whose corners are _CORNERS.
_FACES = np.array(
    [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
     (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
)  # fmt: skip


_MESH_DIR: list[Path] = []  # this process's mesh files, made on first use, removed at exit
_MESH_PREFIX = "hfnav-meshes-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's
        return True
    return True


def _mesh_dir() -> Path:
    """This process's mesh folder, ``hfnav-meshes-<pid>-*`` in the temporary directory. Made on
    first use, it first removes those of processes that have ended without removing their own (a
    worker ended by SIGTERM runs no exit handler)."""
    if not _MESH_DIR:
        for old in Path(tempfile.gettempdir()).glob(f"{_MESH_PREFIX}*-*"):
            pid = old.name[len(_MESH_PREFIX) :].split("-", 1)[0]
            if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
                shutil.rmtree(old, ignore_errors=True)
        _MESH_DIR.append(Path(tempfile.mkdtemp(prefix=f"{_MESH_PREFIX}{os.getpid()}-")))
        atexit.register(shutil.rmtree, _MESH_DIR[0], ignore_errors=True)
    return _MESH_DIR[0]


def _mesh_file(vertices: np.ndarray, indices: np.ndarray) -> str:
    """A Wavefront OBJ file of the mesh, named by its content, in this process's mesh folder.

    PyBullet keeps every mesh it is handed as vertices for the life of the process, even after
    its client disconnects (about 15 MB per 4096 boxes, for every World built), while a mesh file
    it has read once is reused from its cache. So each joined body is loaded from a file. PyBullet
    reads a file's vertices in single precision: they move by up to about 5e-6 m.
    """
    folder = _mesh_dir()
    key = hashlib.sha1(np.ascontiguousarray(vertices, "<f8").tobytes() + np.ascontiguousarray(indices, "<i8").tobytes())
    path = folder / f"{key.hexdigest()}.obj"
    if not path.exists():
        fd, part = tempfile.mkstemp(dir=folder, suffix=".part")
        with os.fdopen(fd, "w") as f:
            np.savetxt(f, vertices, fmt="v %.17g %.17g %.17g")
            np.savetxt(f, np.asarray(indices).reshape(-1, 3) + 1, fmt="f %d %d %d")
        os.replace(part, path)
    return str(path)


def _box_mesh(boxes: list[SceneBox]) -> tuple[np.ndarray, np.ndarray]:
    """One triangle mesh of many boxes: vertices (8N, 3) in metres and indices (36N,)."""
    half = np.array([b.half_size_m for b in boxes])
    centre = np.array([b.center_m for b in boxes])
    yaw = np.array([b.yaw_rad for b in boxes])
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    local = _CORNERS[None] * half[:, None]  # (N, 8, 3)
    world = np.stack([c * local[..., 0] - s * local[..., 1], s * local[..., 0] + c * local[..., 1], local[..., 2]], -1)
    vertices = (world + centre[:, None]).reshape(-1, 3)
    indices = (_FACES[None] + 8 * np.arange(len(boxes))[:, None, None]).reshape(-1)
    return vertices, indices


def merge_rectangles(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover a boolean (rows, cols) mask with disjoint axis-aligned rectangles.

    Greedy: runs along each row, extended upward while the rows below hold the same run.

    Returns
    -------
    list of (row0, col0, row1, col1)
        Half-open cell ranges ``[row0, row1) x [col0, col1)``.
    """
    mask = np.asarray(mask, bool)
    rows, cols = mask.shape
    open_runs: dict[tuple[int, int], int] = {}
    out = []
    for i in range(rows + 1):
        runs = set()
        if i < rows:
            line = np.concatenate([[False], mask[i], [False]])
            edges = np.flatnonzero(line[1:] != line[:-1])
            runs = {(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)}
        for run in list(open_runs):
            if run not in runs:
                out.append((open_runs.pop(run), run[0], i, run[1]))
        for run in runs:
            open_runs.setdefault(run, i)
    return out


class World:
    """A headless PyBullet world built from a scenario.

    Parameters
    ----------
    scenario : Scenario
    gui : bool
        Connect with the GUI instead of DIRECT (needs a display).
    join_above : int, keyword-only
        With more static boxes than this, they are joined into mesh bodies; with this many or
        fewer, each is a box body of its own (exact box contacts).
    pieces_per_body : int, keyword-only
        Boxes per joined mesh body.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        gui: bool = False,
        join_above: int = JOIN_ABOVE,
        pieces_per_body: int = PIECES_PER_BODY,
    ):
        if pieces_per_body < 1 or join_above < 0:
            raise ValueError("need pieces_per_body >= 1 and join_above >= 0")
        from hfnav.sim import import_pybullet

        pb = import_pybullet()
        import pybullet_data

        self.pb = pb
        self.scenario = scenario
        self.gui = gui
        self.join_above, self.pieces_per_body = int(join_above), int(pieces_per_body)
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        if self.client < 0:
            raise RuntimeError("could not connect to PyBullet")
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.client)
        pb.setTimeStep(PHYSICS_DT_S, physicsClientId=self.client)
        # Pairs collide only if each one's group is in the other's mask (PyBullet's default is OR).
        pb.setPhysicsEngineParameter(collisionFilterMode=0, physicsClientId=self.client)
        self.plane = pb.loadURDF("plane.urdf", physicsClientId=self.client)
        pb.setCollisionFilterGroupMask(self.plane, -1, FLOOR_GROUP, -1, physicsClientId=self.client)
        self.static_bodies: list[int] = []
        self.boxes: list[SceneBox] = []
        self.model_bodies: list[tuple[int, str]] = []
        self.ros_map: RosMap | None = None
        self._build()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None:
            self.pb.disconnect(physicsClientId=self.client)
            self.client = None

    # -- building -----------------------------------------------------------------------------
    def add_box(self, center_xy_m, size_m, yaw_rad: float = 0.0, *, label: str = "box", z0_m: float = 0.0) -> None:
        """A static box standing on the floor (or from ``z0_m``); it becomes part of the static
        body when the world is built."""
        sx, sy, sz = (float(v) for v in size_m)
        centre = (float(center_xy_m[0]), float(center_xy_m[1]), z0_m + sz / 2)
        self.boxes.append(SceneBox(centre, (sx / 2, sy / 2, sz / 2), float(yaw_rad), label))

    def _create_static_bodies(self) -> None:
        """A box body per box, or (more than ``join_above`` boxes) static triangle-mesh bodies
        of at most ``pieces_per_body`` boxes each."""
        pb = self.pb
        n = self.pieces_per_body if len(self.boxes) > self.join_above else 1
        colour = [0.75, 0.72, 0.68, 1]
        for a in range(0, len(self.boxes), n):
            chunk = self.boxes[a : a + n]
            if n == 1:
                (box,) = chunk
                shape = {"shapeType": pb.GEOM_BOX, "halfExtents": list(box.half_size_m)}
                pose = (list(box.center_m), pb.getQuaternionFromEuler([0, 0, box.yaw_rad]))
            else:
                shape = {"shapeType": pb.GEOM_MESH, "fileName": _mesh_file(*_box_mesh(chunk))}
                pose = ([0, 0, 0], [0, 0, 0, 1])
            col = pb.createCollisionShape(
                **shape, flags=pb.GEOM_FORCE_CONCAVE_TRIMESH if n > 1 else 0, physicsClientId=self.client
            )
            vis = pb.createVisualShape(**shape, rgbaColor=colour, physicsClientId=self.client) if self.gui else -1
            if col < 0:
                raise RuntimeError("PyBullet could not build the static scene")
            body = pb.createMultiBody(0.0, col, vis, *pose, physicsClientId=self.client)
            pb.setCollisionFilterGroupMask(body, -1, SCENE_GROUP, SCENE_MASK, physicsClientId=self.client)
            self.static_bodies.append(body)

    def add_wall(self, from_xy_m, to_xy_m, thickness_m: float, height_m: float) -> None:
        (x0, y0), (x1, y1) = from_xy_m, to_xy_m
        length = math.hypot(x1 - x0, y1 - y0) + thickness_m  # square ends that close corners
        yaw = math.atan2(y1 - y0, x1 - x0)
        self.add_box(((x0 + x1) / 2, (y0 + y1) / 2), (length, thickness_m, height_m), yaw, label="wall")

    def extrude(self, grid: OccupancyGrid, height_m: float, *, label: str = "map") -> None:
        """Turn a grid's occupied cells into static boxes (merged into rectangles)."""
        res = grid.resolution_m
        ox, oy = grid.origin_xy_m
        for r0, c0, r1, c1 in merge_rectangles(grid.occupied):
            centre = (ox + 0.5 * (c0 + c1) * res, oy + 0.5 * (r0 + r1) * res)
            self.add_box(centre, ((c1 - c0) * res, (r1 - r0) * res, height_m), label=label)

    def add_model(self, urdf: str, position_m, yaw_rad: float, scale: float) -> int:
        from hfnav.sim import quiet_c_output

        pb = self.pb
        try:
            with quiet_c_output():
                body = pb.loadURDF(
                    urdf, list(position_m), pb.getQuaternionFromEuler([0, 0, yaw_rad]),
                    useFixedBase=True, globalScaling=scale, physicsClientId=self.client,
                )  # fmt: skip
        except pb.error:
            raise ScenarioError(f"{self.scenario.path}: cannot load the model '{urdf}' (not a valid URDF)") from None
        for link in range(-1, pb.getNumJoints(body, physicsClientId=self.client)):
            pb.setCollisionFilterGroupMask(body, link, SCENE_GROUP, SCENE_MASK, physicsClientId=self.client)
        self.static_bodies.append(body)
        self.model_bodies.append((body, os.path.basename(urdf)))
        return body

    def _build(self) -> None:
        sc = self.scenario
        scene = sc.scene
        if sc.grid_only:
            grid, _ = sc.cell_grid()
            # The planner holds the border high, so the simulator walls it in too.
            ox, oy = grid.origin_xy_m
            res = grid.resolution_m
            ringed = OccupancyGrid(np.pad(grid.occupied, 1, constant_values=True), res, (ox - res, oy - res))
            self.extrude(ringed, scene.wall_height_m, label="cell")
        if scene.map is not None:
            self.ros_map = read_ros_map(scene.map)
            # Only the occupied cells are walls; unknown space is a planning choice, not a wall.
            self.extrude(self.ros_map.grid(unknown_is_obstacle=False), scene.wall_height_m)
        for w in scene.walls:
            self.add_wall(w.from_xy_m, w.to_xy_m, w.thickness_m, w.height_m)
        for b in scene.boxes:
            self.add_box(b.center_xy_m, b.size_m, b.yaw_rad, label="furniture")
        self._create_static_bodies()
        for m in scene.models:
            self.add_model(m.urdf, m.position_m, m.yaw_rad, m.scale)

    # -- measuring ----------------------------------------------------------------------------
    def _body_aabb(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """World-axis bounds (3,), (3,) of one body and all its links."""
        pb = self.pb
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for link in range(-1, pb.getNumJoints(body, physicsClientId=self.client)):
            a, b = pb.getAABB(body, link, physicsClientId=self.client)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        return lo, hi

    def static_aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """World-axis bounds (3,), (3,) of everything but the floor."""
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for body in self.static_bodies:
            a, b = self._body_aabb(body)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        if not np.isfinite(lo).all():
            raise ValueError("the scene has no obstacles to measure")
        return lo, hi

    def grid_frame(self, spec: GridSpec | None = None) -> tuple[tuple[float, float], tuple[int, int], float]:
        """Origin, (rows, cols) and resolution of the planning grid for ``spec`` (default: the
        scenario's ``[grid]``)."""
        sc = self.scenario
        spec = spec or sc.grid
        if sc.grid_only:
            grid, _ = sc.cell_grid()
            return grid.origin_xy_m, grid.shape, grid.resolution_m
        res = spec.resolution_m
        if spec.bounds_xy_m is not None:
            (x0, y0), (x1, y1) = spec.bounds_xy_m
        elif sc.scene.map is not None and not (sc.scene.walls or sc.scene.boxes or sc.scene.models):
            m = self.ros_map.grid()
            if abs(m.resolution_m - res) < 1e-12:
                return m.origin_xy_m, m.shape, res
            (x0, y0) = m.origin_xy_m
            x1, y1 = x0 + m.size_xy_m[0], y0 + m.size_xy_m[1]
        else:
            lo, hi = self.static_aabb()
            x0, y0, x1, y1 = lo[0] - res, lo[1] - res, hi[0] + res, hi[1] + res
        cols = int(math.ceil((x1 - x0) / res - 1e-9))
        rows = int(math.ceil((y1 - y0) / res - 1e-9))
        return (float(x0), float(y0)), (rows, cols), res

    def measure_occupancy(self, spec: GridSpec | None = None) -> OccupancyGrid:
        """The occupancy grid of ``spec`` (default: the scenario's ``[grid]``), by its
        ``occupancy`` method (see the module docstring), with a map's unknown cells in
        ``meta["unknown"]`` and blocked unless the scene says ``unknown = "free"``."""
        spec = spec or self.scenario.grid
        origin, shape, res = self.grid_frame(spec)
        template = OccupancyGrid(np.zeros(shape, bool), res, origin)
        method = spec.occupancy or ("conservative" if self.scenario.scene.map is not None else "centre")
        if method == "centre":
            occupied = self._ray_hits(template.ij_to_xy_m(np.argwhere(np.ones(shape, bool))), spec).reshape(shape)
        else:
            occupied = self._rasterize_boxes(template, spec) | self._sample_models(template, spec)
        meta: dict = {"occupancy": method}
        if self.ros_map is not None:
            m = self.ros_map
            unknown = downsample_any(m.unknown, m.grid(), template) & ~occupied
            blocked = self.scenario.scene.unknown == "obstacle"
            meta |= {"unknown": unknown, "unknown_is_obstacle": blocked}
            if blocked:
                occupied = occupied | unknown
        return OccupancyGrid(occupied, res, origin, meta)

    def obstacle_geometry(self, grid: OccupancyGrid, spec: GridSpec | None = None) -> ObstacleGeometry:
        """The obstacles of a grid measured here (:meth:`measure_occupancy`, either method), as
        geometry: the boxes reaching above the floor threshold, exactly; URDF models sampled on a
        lattice of ``model_sample_m`` cells over ``grid``'s extent, whatever the grid's own method
        and cell size; and a map's blocked unknown space in ``grid``'s cells."""
        spec = spec or self.scenario.grid
        others = []
        if self.model_bodies:
            res = spec.model_sample_m
            rows, cols = (math.ceil(n * grid.resolution_m / res - 1e-9) for n in grid.shape)
            fine = OccupancyGrid(np.zeros((rows, cols), bool), res, grid.origin_xy_m)
            others.append(fine.with_occupied(self._sample_models(fine, spec)))
        if grid.meta.get("unknown_is_obstacle") and np.any(grid.meta["unknown"]):
            others.append(grid.with_occupied(np.asarray(grid.meta["unknown"], bool)))
        return ObstacleGeometry(*self._tall_boxes(spec), others=tuple(others))

    def obstacle_distance_m(
        self,
        grid: OccupancyGrid,
        spec: GridSpec | None = None,
        *,
        max_distance_m: float,
        geometry: ObstacleGeometry | None = None,
    ):
        """Metres from each cell centre of ``grid`` (from :meth:`measure_occupancy`) to the
        obstacles, measured from their geometry (``geometry``, default :meth:`obstacle_geometry`,
        which ray casts the models again): exactly to the boxes, to the squares of the other
        obstacle cells, and to the grid's edge; 0 in occupied cells. Beyond ``max_distance_m``
        from all of them, a cell may get ``inf``. (rows, cols) float.
        """
        rows, cols = grid.shape
        i, j = np.indices(grid.shape)
        edge = (np.minimum(np.minimum(i, rows - 1 - i), np.minimum(j, cols - 1 - j)) + 0.5) * grid.resolution_m
        geometry = geometry or self.obstacle_geometry(grid, spec)
        distance = geometry.cell_distance_m(grid, max_distance_m=max_distance_m)
        return np.where(grid.occupied, 0.0, np.minimum(edge, distance))

    def _tall_boxes(self, spec: GridSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres (N, 2), half sizes (N, 2) and yaws (N,) of the boxes reaching above the floor
        threshold (the ones a vertical ray would hit)."""
        tall = [b for b in self.boxes if b.center_m[2] + b.half_size_m[2] > spec.floor_threshold_m]
        return (
            np.array([b.center_m[:2] for b in tall]).reshape(-1, 2),
            np.array([b.half_size_m[:2] for b in tall]).reshape(-1, 2),
            np.array([b.yaw_rad for b in tall]).reshape(-1),
        )

    def _rasterize_boxes(self, template: OccupancyGrid, spec: GridSpec) -> np.ndarray:
        return rasterize_rectangles(template, *self._tall_boxes(spec))

    def _sample_models(self, template: OccupancyGrid, spec: GridSpec) -> np.ndarray:
        """Cells of the URDF models: rays on a k x k lattice per cell (spacing <= model_sample_m,
        the lattice's outer rows on the cell's edges) over each model's bounding box."""
        out = np.zeros(template.shape, bool)
        res = template.resolution_m
        k = max(2, math.ceil(res / spec.model_sample_m) + 1)
        offsets = np.linspace(-0.5 * res, 0.5 * res, k)
        lattice = np.stack(np.meshgrid(offsets, offsets, indexing="ij"), axis=-1).reshape(-1, 2)
        for body, _ in self.model_bodies:
            lo, hi = self._body_aabb(body)
            cells = rasterize_rectangles(template, [(lo[:2] + hi[:2]) / 2], [(hi[:2] - lo[:2]) / 2 + 1e-6], [0.0])
            ij = np.argwhere(cells)
            if len(ij) == 0:
                continue
            points = (template.ij_to_xy_m(ij)[:, None, :] + lattice[None, :, :]).reshape(-1, 2)
            hit = self._ray_hits(points, spec).reshape(len(ij), len(lattice)).any(axis=1)
            out[ij[hit, 0], ij[hit, 1]] = True
        return out

    def _ray_hits(self, xy_m: np.ndarray, spec: GridSpec) -> np.ndarray:
        """Vertical rays at (N, 2) points, from above everything down to the floor threshold:
        (N,) bool, True where a scene body (not the floor, never the chair) is hit."""
        pb = self.pb
        try:
            top = float(self.static_aabb()[1][2]) + 1.0
        except ValueError:
            top = 2.0
        src = np.column_stack([xy_m, np.full(len(xy_m), top)])
        dst = np.column_stack([xy_m, np.full(len(xy_m), spec.floor_threshold_m)])
        hit = np.zeros(len(xy_m), bool)
        for a in range(0, len(xy_m), RAY_BATCH):
            res_batch = pb.rayTestBatch(
                src[a : a + RAY_BATCH].tolist(), dst[a : a + RAY_BATCH].tolist(),
                numThreads=0, collisionFilterMask=SCENE_GROUP, physicsClientId=self.client,
            )  # fmt: skip
            hit[a : a + len(res_batch)] = [r[0] >= 0 and r[0] != self.plane for r in res_batch]
        return hit

    def step(self) -> None:
        self.pb.stepSimulation(physicsClientId=self.client)

    def contacts(self, body: int) -> list[int]:
        """Static bodies (not the floor) in contact with ``body``."""
        pts = self.pb.getContactPoints(bodyA=body, physicsClientId=self.client)
        statics = set(self.static_bodies)
        # Bullet also reports points within its contact margin; only touching counts.
        return sorted({p[2] for p in pts if p[2] in statics and p[8] <= 0.0})
