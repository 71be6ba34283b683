"""The one module that talks to Rerun. Everything else returns data; this logs it.

A :class:`RunLog` wraps one explicit ``rerun.RecordingStream`` saved to an ``.rrd`` file. It is
a context manager: leaving the block normally flushes and closes the file, leaving it by an
exception drops the file. (The commands give it a temporary path of their output set, so a
recording appears only together with the rest of a command's outputs.) Entity paths:

``world/map/occupancy``, ``world/map/cspace``       static images at metric scale (a map's
                                                     unknown cells blue-grey)
``world/fields/<label>/potential``                   colour-mapped ``log10 u`` image
``world/arrows/<label>``                             subsampled descent arrows
``world/demos/<k>``                                  demonstration line strips
``world/plans/<label>``                              paths extracted from the fields
``world/scene/boxes``                                walls and furniture (3D boxes)
``world/chair/<label>``                              chair pose on ``sim_time``
``world/chair/<label>/{body,wheels}``                the chair's shape (static, in its frame)
``world/trajectory/<label>``                         driven path so far
``world/learning/<name>/angle_error_rad``            per-cell final angle errors (2D points)
``control/<label>/<signal>``                         time series on ``sim_time``
``control/<label>/assist/<signal>``                  shared control: user, assist and executed
                                                     commands, the arbitration weight, the
                                                     estimated reaction lag (``reaction_lag_s``)
                                                     and ``refused`` (1 while the check stops the
                                                     chair against the user's command)
``control/<label>/belief/goal_<k>``                  the intent filter's belief in goal k
``events/<label>/collision``                         collision events
``events/<label>/refused``                           the footprint check stopping the chair against
                                                     the user's command (shared control)
``learning/<name>/{error,mean_angle_rad,max_angle_rad}``  learning curve on ``iteration``

Images are placed so that one pixel is one cell and world metres are the 2D views' units:
the 2D scene is in metres (x right, y up) with the image transformed by its origin and
resolution (rows flipped so grid row 0 is at the bottom).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

__all__ = ["RunLog"]

# A map's unknown cells, in the map image and the figures alike.
UNKNOWN_RGB = (150, 170, 205)
_FIELD_COLOURS = {"generic": (90, 160, 255), "learned": (255, 120, 60), "transfer": (80, 200, 120)}


def _colour(label: str) -> tuple[int, int, int]:
    return _FIELD_COLOURS.get(label, (200, 200, 200))


def _viridis(x: np.ndarray) -> np.ndarray:
    from matplotlib import colormaps

    return (colormaps["viridis"](np.clip(x, 0, 1))[..., :3] * 255).astype(np.uint8)


class RunLog:
    """Logs one run, learning session or teleop recording to ``path``.

    Parameters
    ----------
    path : path of the ``.rrd`` to write
    application_id : str
    recording_name : str
    live_url : str, optional
        Also stream to a Rerun viewer at this address (``rerun+http://127.0.0.1:9876/proxy``).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        application_id: str = "hfnav",
        recording_name: str = "run",
        live_url: str | None = None,
    ):
        self.path = Path(path)
        self.rec = rr.RecordingStream(application_id, recording_id=recording_name)
        if live_url:
            # Stream to a running viewer (``rerun``) while also writing the file.
            self.rec.set_sinks(rr.FileSink(str(self.path)), rr.GrpcSink(live_url))
        else:
            self.rec.save(str(self.path))
        self.rec.send_recording_name(recording_name)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.closed = False

    # -- static data --------------------------------------------------------------------------
    def _image_transform(self, entity: str, grid) -> None:
        ox, oy = grid.origin_xy_m
        res = grid.resolution_m
        rows = grid.shape[0]
        # Image pixel (u, v) -> world: x = ox + u * res, y = oy + (rows - v) * res.
        self.rec.log(
            entity,
            rr.Transform3D(translation=[ox, oy + rows * res, 0.0], mat3x3=[[res, 0, 0], [0, -res, 0], [0, 0, 1]]),
            static=True,
        )

    def log_map(self, grid, cspace=None) -> None:
        """The occupancy grid (and its C-space), static, at metric scale: free cells light,
        obstacles dark, a map's unknown cells (``grid.meta["unknown"]``) blue-grey."""
        img = np.where(grid.occupied[..., None], (40, 40, 40), (235, 235, 235))
        unknown = grid.meta.get("unknown")
        if unknown is not None:
            img[unknown] = UNKNOWN_RGB
        img = img[::-1].astype(np.uint8)
        self._image_transform("world/map", grid)
        self.rec.log("world/map/occupancy", rr.Image(img, draw_order=-10.0), static=True)
        if cspace is not None:
            rgba = np.zeros((*cspace.shape, 4), np.uint8)
            extra = (cspace.occupied & ~grid.occupied)[::-1]
            rgba[extra] = (200, 80, 80, 110)
            self.rec.log("world/map/cspace", rr.Image(rgba, draw_order=-9.0), static=True)

    def log_field(self, label: str, grid, hfield, directions: np.ndarray, *, arrow_stride: int | None = None) -> None:
        """A potential, colour-mapped on a log scale, with subsampled descent arrows."""
        log10u = np.where(hfield.reachable, hfield.log_u / np.log(10), np.nan)
        finite = np.isfinite(log10u)
        lo = np.nanmin(log10u) if finite.any() else -1.0
        span = max(-lo, 1e-12)
        norm = np.where(finite, 1.0 + log10u / span, 0.0)
        rgb = _viridis(norm)
        rgb[~finite] = (30, 30, 30)
        self._image_transform(f"world/fields/{label}", grid)
        self.rec.log(f"world/fields/{label}/potential", rr.Image(rgb[::-1].copy(), draw_order=-5.0), static=True)
        rows, cols = grid.shape
        stride = arrow_stride or max(1, int(np.ceil(max(rows, cols) / 40)))
        ii, jj = np.mgrid[stride // 2 : rows : stride, stride // 2 : cols : stride]
        ii, jj = ii.ravel(), jj.ravel()
        keep = hfield.reachable[ii, jj] & ~hfield.goal[ii, jj]
        ii, jj = ii[keep], jj[keep]
        origins = grid.ij_to_xy_m(np.stack([ii, jj], axis=1))
        vec = directions[:, ii, jj].T * (0.8 * stride * grid.resolution_m)
        self.rec.log(
            f"world/arrows/{label}",
            rr.Arrows2D(vectors=vec, origins=origins, colors=[_colour(label)], radii=0.01 * stride * grid.resolution_m),
            static=True,
        )

    def log_demos(self, demos_xy_m: list[np.ndarray], *, prefix: str = "world/demos") -> None:
        for k, xy in enumerate(demos_xy_m):
            self.rec.log(f"{prefix}/{k}", rr.LineStrips2D([xy], colors=[(250, 250, 250)], radii=0.03), static=True)

    def log_plan(self, label: str, path_xy_m: np.ndarray, *, t_s: float | None = None) -> None:
        if t_s is None:
            self.rec.log(
                f"world/plans/{label}", rr.LineStrips2D([path_xy_m], colors=[_colour(label)], radii=0.02), static=True
            )
        else:
            self.rec.set_time("sim_time", duration=t_s)
            self.rec.log(f"world/plans/{label}", rr.LineStrips2D([path_xy_m], colors=[_colour(label)], radii=0.02))

    def log_scene(self, boxes) -> None:
        """Walls and furniture as 3D boxes (``sim.world.SceneBox``)."""
        if not boxes:
            return
        centers = [b.center_m for b in boxes]
        half = [b.half_size_m for b in boxes]
        quats = [rr.Quaternion(xyzw=[0, 0, np.sin(b.yaw_rad / 2), np.cos(b.yaw_rad / 2)]) for b in boxes]
        colours = [(150, 140, 130) if b.label in ("wall", "map", "cell") else (170, 120, 70) for b in boxes]
        self.rec.log(
            "world/scene/boxes",
            rr.Boxes3D(centers=centers, half_sizes=half, quaternions=quats, colors=colours, fill_mode="solid"),
            static=True,
        )

    def log_chair_shape(self, label: str, params) -> None:
        """The chair's body and wheels in its own frame (static; its pose moves it)."""
        r = params.wheel_radius_m
        base = f"world/chair/{label}"
        self.rec.log(
            f"{base}/body",
            rr.Boxes3D(
                centers=[[0, 0, r + 0.2], [-0.22, 0, r + 0.6]],
                half_sizes=[[params.length_m / 2, params.width_m / 2, 0.2], [0.04, params.width_m / 2 - 0.05, 0.27]],
                colors=[_colour(label), (40, 60, 120)],
                fill_mode="solid",
            ),
            static=True,
        )
        self.rec.log(
            f"{base}/wheels",
            rr.Boxes3D(
                centers=[[0, params.track_m / 2, r], [0, -params.track_m / 2, r]],
                half_sizes=[[r, 0.03, r], [r, 0.03, r]],
                colors=[(20, 20, 20)],
                fill_mode="solid",
            ),
            static=True,
        )

    # -- episodes -----------------------------------------------------------------------------
    def log_episode(self, label: str, episode, params) -> None:
        """Pose, trajectory, control signals and collisions of one episode, on ``sim_time``."""
        tr = episode.trace
        t = tr["t_s"]
        if len(t) == 0:
            return
        self.log_chair_shape(label, params)
        times = rr.TimeColumn("sim_time", duration=t)
        yaw = tr["yaw_rad"]
        quats = np.column_stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)])
        trans = np.column_stack([tr["x_m"], tr["y_m"], np.zeros_like(yaw)])
        self.rec.send_columns(
            f"world/chair/{label}",
            indexes=[times],
            columns=rr.Transform3D.columns(translation=trans, quaternion=quats),
        )
        xy = np.column_stack([tr["x_m"], tr["y_m"]])
        stride = max(1, len(t) // 60)  # about 60 snapshots: the strip grows, so this bounds the size
        for k in range(stride, len(t) + stride, stride):
            k = min(k, len(t))
            self.rec.set_time("sim_time", duration=float(t[k - 1]))
            self.rec.log(f"world/trajectory/{label}", rr.LineStrips2D([xy[:k]], colors=[_colour(label)], radii=0.025))
        for name in (
            "v_cmd_mps", "v_mps", "omega_cmd_radps", "omega_radps", "wheel_cmd_left_radps",
            "wheel_left_radps", "wheel_cmd_right_radps", "wheel_right_radps", "clearance_m",
        ):  # fmt: skip
            self.rec.send_columns(
                f"control/{label}/{name}", indexes=[times], columns=rr.Scalars.columns(scalars=tr[name])
            )
        for t_s, body in episode.collision_events:
            self.rec.set_time("sim_time", duration=float(t_s))
            self.rec.log(f"events/{label}/collision", rr.TextLog(f"collision with body {body}", level="WARN"))
        for tick, path in episode.plans[1:]:
            self.log_plan(label, path, t_s=float(t[min(tick, len(t) - 1)]))

    # -- learning -----------------------------------------------------------------------------
    def log_learning(self, name: str, result, grid=None) -> None:
        curve = result.curve
        if len(curve.get("evaluation", ())) == 0:
            return
        it = rr.TimeColumn("iteration", sequence=curve["evaluation"].astype(np.int64))
        for key in ("error", "mean_angle_rad", "max_angle_rad"):
            self.rec.send_columns(
                f"learning/{name}/{key}", indexes=[it], columns=rr.Scalars.columns(scalars=curve[key])
            )
        if grid is not None and result.angle_error_rad is not None and len(result.angle_error_rad):
            rows, cols = grid.shape
            ij = np.stack(np.divmod(result.supervised_cells, cols), axis=1)
            xy = grid.ij_to_xy_m(ij)
            err = np.asarray(result.angle_error_rad)
            colours = _viridis(err / max(float(err.max()), 1e-9))
            labels = [f"{e:.3f} rad" for e in err]
            self.rec.log(
                f"world/learning/{name}/angle_error_rad",
                rr.Points2D(xy, colors=colours, radii=0.15 * grid.resolution_m, labels=labels, show_labels=False),
                static=True,
            )

    # -- teleop -------------------------------------------------------------------------------
    def log_pose(self, label: str, t_s: float, xy_m, yaw_rad: float, signals: dict) -> None:
        """One live tick (teleop): pose and signals at ``sim_time``."""
        self.rec.set_time("sim_time", duration=float(t_s))
        self.rec.log(
            f"world/chair/{label}",
            rr.Transform3D(
                translation=[float(xy_m[0]), float(xy_m[1]), 0.0],
                quaternion=[0.0, 0.0, float(np.sin(yaw_rad / 2)), float(np.cos(yaw_rad / 2))],
            ),
        )
        for name, value in signals.items():
            self.rec.log(f"control/{label}/{name}", rr.Scalars(float(value)))

    def log_event(self, label: str, t_s: float, text: str, *, kind: str = "collision", level: str = "WARN") -> None:
        """A text event at ``events/<label>/<kind>`` on ``sim_time``."""
        self.rec.set_time("sim_time", duration=float(t_s))
        self.rec.log(f"events/{label}/{kind}", rr.TextLog(text, level=level))

    # -- layout -------------------------------------------------------------------------------
    def send_blueprint(
        self, labels: list[str], *, learning: list[str] = (), follow: str | None = None, assist: bool = False
    ) -> None:
        """The default layout: 2D map with fields and paths, a 3D view following the chair,
        and time series of control and learning."""
        map_contents = ["world/map/**", "world/demos/**", "world/plans/**", "world/trajectory/**", "world/learning/**"]
        field_tabs = [
            rrb.Spatial2DView(
                name=f"field: {lab}",
                origin="world",
                contents=map_contents + [f"world/fields/{lab}/**", f"world/arrows/{lab}/**"],
            )
            for lab in labels
            if lab in ("generic", "learned", "transfer")
        ] or [rrb.Spatial2DView(name="map", origin="world", contents=map_contents)]
        follow = follow or (labels[-1] if labels else None)
        eye = None
        if follow:
            eye = rrb.EyeControls3D(
                position=(-3.0, -3.0, 3.0), look_target=(0.0, 0.0, 0.3), tracking_entity=f"world/chair/{follow}"
            )
        view3d = rrb.Spatial3DView(
            name="3D world",
            origin="world",
            contents=["world/scene/**", "world/chair/**"],
            **({"eye_controls": eye} if eye is not None else {}),
        )
        speed = ("v_cmd_mps", "v_mps", "omega_cmd_radps", "omega_radps")
        wheels = ("wheel_cmd_left_radps", "wheel_left_radps", "wheel_cmd_right_radps", "wheel_right_radps")
        series = [
            rrb.TimeSeriesView(
                name=f"speed: {lab}", origin=f"control/{lab}", contents=[f"control/{lab}/{k}" for k in speed]
            )
            for lab in labels
        ]
        series += [
            rrb.TimeSeriesView(
                name=f"wheels: {lab}", origin=f"control/{lab}", contents=[f"control/{lab}/{k}" for k in wheels]
            )
            for lab in labels[:1]
        ]
        series += [
            rrb.TimeSeriesView(
                name=f"clearance: {lab}", origin=f"control/{lab}", contents=[f"control/{lab}/clearance_m"]
            )
            for lab in labels[:1]
        ]
        if assist:
            # Shared control: the user's, the assist's and the executed command, the weight, the belief.
            commands = ("v_user_mps", "v_assist_mps", "v_executed_mps", "omega_user_radps", "omega_assist_radps",
                        "omega_executed_radps")  # fmt: skip
            series = (
                [
                    rrb.TimeSeriesView(
                        name=f"assist: {lab}",
                        origin=f"control/{lab}",
                        contents=[f"control/{lab}/assist/{k}" for k in commands],
                    )  # fmt: skip
                    for lab in labels[:1]
                ]
                + [
                    rrb.TimeSeriesView(
                        name=f"weight, reaction lag, refusals and goal belief: {lab}",
                        origin=f"control/{lab}",
                        contents=[
                            f"control/{lab}/assist/assist_weight",
                            f"control/{lab}/assist/reaction_lag_s",
                            f"control/{lab}/assist/refused",
                            f"control/{lab}/belief/**",
                        ],
                    )  # fmt: skip
                    for lab in labels[:1]
                ]
                + series
            )
        learn_views = [rrb.TimeSeriesView(name=f"learning: {n}", origin=f"learning/{n}") for n in learning]
        bp = rrb.Blueprint(
            rrb.Horizontal(
                rrb.Tabs(*field_tabs),
                rrb.Vertical(
                    view3d,
                    rrb.Tabs(*(series + learn_views)) if (series or learn_views) else rrb.TextLogView(origin="events"),
                ),
                column_shares=[3, 2],
            ),
            rrb.TimePanel(timeline="sim_time"),
            collapse_panels=True,
        )
        self.rec.send_blueprint(bp)

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        (self.close if exc_type is None else self.abort)()

    def close(self) -> Path:
        """Flush and close the file."""
        if not self.closed:
            self.rec.flush()
            self.rec.disconnect()
            self.closed = True
        return self.path

    def abort(self) -> None:
        """Drop the recording (on error): nothing half-written stays behind."""
        if not self.closed:
            try:
                self.rec.disconnect()
            finally:
                self.path.unlink(missing_ok=True)
                self.closed = True
