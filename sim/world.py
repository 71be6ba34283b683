"""PyBullet scenes from scenarios, and their occupancy grids measured by ray casting.

One :class:`World` owns one physics client, always passed explicitly. It is a context
manager: leaving it disconnects the client, so no state leaks between episodes.

Occupancy is measured, not copied from the scenario: a vertical ray per cell centre is cast
from above everything down to ``floor_threshold_m`` with ``rayTestBatch``, in chunks of at
most 16383 rays (the batch returns one result fewer than it is given at 16384), and the
chair's collision group is masked out so it never shows up in the grid.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from hfnav.planner.grid import OccupancyGrid, load_ros_map
from hfnav.sim.chair import FLOOR_GROUP, SCENE_GROUP
from hfnav.sim.scenario import GridSpec, Scenario, ScenarioError

__all__ = ["RAY_BATCH", "SceneBox", "World", "merge_rectangles"]

RAY_BATCH = 16383
PHYSICS_DT_S = 1.0 / 240.0


@dataclass(frozen=True)
class SceneBox:
    """A static box for logging: centre (3,), half sizes (3,), yaw about z, and a label."""

    center_m: tuple[float, float, float]
    half_size_m: tuple[float, float, float]
    yaw_rad: float
    label: str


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
    """

    def __init__(self, scenario: Scenario, *, gui: bool = False):
        from hfnav.sim import import_pybullet

        pb = import_pybullet()
        import pybullet_data

        self.pb = pb
        self.scenario = scenario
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
    def add_box(self, center_xy_m, size_m, yaw_rad: float = 0.0, *, label: str = "box", z0_m: float = 0.0) -> int:
        """A static box standing on the floor (or from ``z0_m``)."""
        pb = self.pb
        sx, sy, sz = (float(v) for v in size_m)
        half = (sx / 2, sy / 2, sz / 2)
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        vis = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.75, 0.72, 0.68, 1], physicsClientId=self.client
        )
        centre = (float(center_xy_m[0]), float(center_xy_m[1]), z0_m + sz / 2)
        body = pb.createMultiBody(
            0.0, col, vis, centre, pb.getQuaternionFromEuler([0, 0, yaw_rad]), physicsClientId=self.client
        )
        pb.setCollisionFilterGroupMask(body, -1, SCENE_GROUP, -1, physicsClientId=self.client)
        self.static_bodies.append(body)
        self.boxes.append(SceneBox(centre, half, float(yaw_rad), label))
        return body

    def add_wall(self, from_xy_m, to_xy_m, thickness_m: float, height_m: float) -> int:
        (x0, y0), (x1, y1) = from_xy_m, to_xy_m
        length = math.hypot(x1 - x0, y1 - y0) + thickness_m  # square ends that close corners
        yaw = math.atan2(y1 - y0, x1 - x0)
        return self.add_box(((x0 + x1) / 2, (y0 + y1) / 2), (length, thickness_m, height_m), yaw, label="wall")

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
            pb.setCollisionFilterGroupMask(body, link, SCENE_GROUP, -1, physicsClientId=self.client)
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
            self.extrude(load_ros_map(scene.map), scene.wall_height_m)
        for w in scene.walls:
            self.add_wall(w.from_xy_m, w.to_xy_m, w.thickness_m, w.height_m)
        for b in scene.boxes:
            self.add_box(b.center_xy_m, b.size_m, b.yaw_rad, label="furniture")
        for m in scene.models:
            self.add_model(m.urdf, m.position_m, m.yaw_rad, m.scale)

    # -- measuring ----------------------------------------------------------------------------
    def static_aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """World-axis bounds (3,), (3,) of everything but the floor."""
        pb = self.pb
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for body in self.static_bodies:
            for link in range(-1, pb.getNumJoints(body, physicsClientId=self.client)):
                a, b = pb.getAABB(body, link, physicsClientId=self.client)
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
            m = load_ros_map(sc.scene.map)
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

    def ray_cast_occupancy(self, spec: GridSpec | None = None) -> OccupancyGrid:
        """Measure the occupancy grid of ``spec`` (default: the scenario's ``[grid]``): one
        vertical ray per cell centre, chair masked out."""
        pb = self.pb
        spec = spec or self.scenario.grid
        origin, (rows, cols), res = self.grid_frame(spec)
        template = OccupancyGrid(np.zeros((rows, cols), bool), res, origin)
        ij = np.stack(np.indices((rows, cols)), axis=-1).reshape(-1, 2)
        xy = template.ij_to_xy_m(ij)
        try:
            top = float(self.static_aabb()[1][2]) + 1.0
        except ValueError:
            top = 2.0
        floor = spec.floor_threshold_m
        src = np.column_stack([xy, np.full(len(xy), top)])
        dst = np.column_stack([xy, np.full(len(xy), floor)])
        hit = np.zeros(len(xy), bool)
        for a in range(0, len(xy), RAY_BATCH):
            res_batch = pb.rayTestBatch(
                src[a : a + RAY_BATCH].tolist(), dst[a : a + RAY_BATCH].tolist(),
                numThreads=0, collisionFilterMask=SCENE_GROUP, physicsClientId=self.client,
            )  # fmt: skip
            hit[a : a + len(res_batch)] = [r[0] >= 0 and r[0] != self.plane for r in res_batch]
        return template.with_occupied(hit.reshape(rows, cols))

    def step(self) -> None:
        self.pb.stepSimulation(physicsClientId=self.client)

    def contacts(self, body: int) -> list[int]:
        """Static bodies (not the floor) in contact with ``body``."""
        pts = self.pb.getContactPoints(bodyA=body, physicsClientId=self.client)
        statics = set(self.static_bodies)
        # Bullet also reports points within its contact margin; only touching counts.
        return sorted({p[2] for p in pts if p[2] in statics and p[8] <= 0.0})
