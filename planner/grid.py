"""Occupancy grids: the one place where cell indices and world coordinates meet.

Convention (stated once, converted only here)
---------------------------------------------
An :class:`OccupancyGrid` holds a boolean array ``occupied`` of shape ``(rows, cols)``.
Cell indices are ``ij = (row, col)``. Row ``i`` grows with world ``y``, column ``j`` grows
with world ``x``; this is the ROS ``nav_msgs/OccupancyGrid`` layout. The centre of cell
``(i, j)`` is at

    x_m = origin_xy_m[0] + (j + 0.5) * resolution_m
    y_m = origin_xy_m[1] + (i + 0.5) * resolution_m

so ``origin_xy_m`` is the world position of the outer corner of cell ``(0, 0)``. Image files
store their top row first; loaders flip them so that grid row 0 is the bottom of the map.

Continuous cell coordinates ``xy_cell`` (used by path extraction and learning) put the centre
of cell ``(i, j)`` at ``(x, y) = (j, i)``; :func:`xy_cell_to_ij` rounds them to cells and
:func:`in_bounds` checks cells against a grid's shape. Every other module converts through these.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

from hfnav.planner.files import check_input_file, is_finite_number, read_text, shown

__all__ = [
    "MapFormatError",
    "OccupancyGrid",
    "RosMap",
    "in_bounds",
    "load_epic_png",
    "load_ros_map",
    "read_ros_map",
    "ros_map_image_path",
    "save_ros_map",
    "segment_cells",
    "xy_cell_to_ij",
]


_FAR_CELL = float(2**62)


def xy_cell_to_ij(xy_cell) -> np.ndarray:
    """Continuous cell coordinates (..., 2), ``(x, y)`` with cell centres at integers, to the
    cells (..., 2) ``(row, col)`` that contain them (half-integers round up)."""
    xy = np.asarray(xy_cell, dtype=float)
    # Far, infinite or NaN points become indices far off any grid instead of an undefined cast.
    cells = np.clip(np.floor(xy[..., ::-1] + 0.5), -_FAR_CELL, _FAR_CELL)
    cells[np.isnan(cells)] = -_FAR_CELL
    return cells.astype(np.int64)


def in_bounds(ij, shape: tuple[int, int]) -> np.ndarray:
    """Boolean (...): True where cells ``ij`` (..., 2) ``(row, col)`` lie on a grid of ``shape``."""
    ij = np.asarray(ij)
    rows, cols = shape
    return (ij[..., 0] >= 0) & (ij[..., 0] < rows) & (ij[..., 1] >= 0) & (ij[..., 1] < cols)


def segment_cells(p, q) -> np.ndarray:
    """Cells ``(row, col)`` that the segment from ``p`` to ``q`` passes through, in order.

    ``p`` and ``q`` are (2,) points in continuous cell coordinates; cell boundaries lie at
    half-integers. Returns shape (k, 2).
    """
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    d = q - p
    ts = [0.0, 1.0]
    for axis in (0, 1):
        if d[axis] != 0:
            lo, hi = sorted((p[axis], q[axis]))
            for k in np.arange(np.ceil(lo - 0.5), np.floor(hi - 0.5) + 1):
                t = (k + 0.5 - p[axis]) / d[axis]
                if 0.0 < t < 1.0:
                    ts.append(t)
    ts = np.unique(ts)
    ij = xy_cell_to_ij(p + np.outer((ts[:-1] + ts[1:]) / 2, d))
    keep = np.ones(len(ij), bool)
    keep[1:] = np.any(ij[1:] != ij[:-1], axis=1)
    return ij[keep]


class MapFormatError(ValueError):
    """A map file is missing, malformed, or inconsistent. The message names the file."""


@dataclass(frozen=True)
class OccupancyGrid:
    """A 2D occupancy grid with metric placement.

    Parameters
    ----------
    occupied : ndarray of bool, shape (rows, cols)
        True where a cell is an obstacle. Axis 0 is the row (world y), axis 1 the column (world x).
    resolution_m : float
        Edge length of one square cell, in metres.
    origin_xy_m : tuple of float
        World position of the outer corner of cell (0, 0), in metres.
    """

    occupied: np.ndarray
    resolution_m: float = 1.0
    origin_xy_m: tuple[float, float] = (0.0, 0.0)
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        occ = np.asarray(self.occupied)
        if occ.ndim != 2 or occ.shape[0] < 1 or occ.shape[1] < 1:
            raise ValueError(f"occupied must be a non-empty 2D array, got shape {occ.shape}")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"resolution_m must be a positive finite number, got {self.resolution_m}")
        ox, oy = (float(v) for v in self.origin_xy_m)
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise ValueError(f"origin_xy_m must be finite, got {self.origin_xy_m}")
        occ = np.ascontiguousarray(occ, dtype=bool)
        occ.setflags(write=False)
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "resolution_m", float(self.resolution_m))
        object.__setattr__(self, "origin_xy_m", (ox, oy))

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return self.occupied.shape

    @property
    def free(self) -> np.ndarray:
        """Boolean (rows, cols): True where the cell is free."""
        return ~self.occupied

    @property
    def size_xy_m(self) -> tuple[float, float]:
        """World extent ``(width along x, height along y)`` in metres."""
        rows, cols = self.shape
        return cols * self.resolution_m, rows * self.resolution_m

    # -- the single conversion between ij and xy_m -------------------------------------------
    def xy_m_to_xy_cell(self, xy_m: np.ndarray) -> np.ndarray:
        """World metres (..., 2) -> continuous cell coordinates (..., 2), cell centres at integers."""
        xy = np.asarray(xy_m, dtype=float)
        return (xy - np.asarray(self.origin_xy_m)) / self.resolution_m - 0.5

    def xy_cell_to_xy_m(self, xy_cell: np.ndarray) -> np.ndarray:
        """Continuous cell coordinates (..., 2) -> world metres (..., 2)."""
        xy = np.asarray(xy_cell, dtype=float)
        return (xy + 0.5) * self.resolution_m + np.asarray(self.origin_xy_m)

    def xy_m_to_ij(self, xy_m: np.ndarray) -> np.ndarray:
        """World metres (..., 2) -> integer cell indices (..., 2) as ``(row, col)``.

        Points off the map give indices outside ``[0, rows) x [0, cols)``; see :meth:`contains_ij`.
        """
        return xy_cell_to_ij(self.xy_m_to_xy_cell(xy_m))

    def ij_to_xy_m(self, ij: np.ndarray) -> np.ndarray:
        """Cell indices (..., 2) as ``(row, col)`` -> world metres (..., 2) of the cell centres."""
        ij = np.asarray(ij, dtype=float)
        return self.xy_cell_to_xy_m(ij[..., ::-1])

    def contains_ij(self, ij: np.ndarray) -> np.ndarray:
        """Boolean (...): True where ``ij`` (..., 2) lies on the grid."""
        return in_bounds(ij, self.shape)

    # -- derived grids --------------------------------------------------------------------------
    def with_occupied(self, occupied: np.ndarray) -> OccupancyGrid:
        """The same placement with another occupancy array of the same shape."""
        occupied = np.asarray(occupied, dtype=bool)
        if occupied.shape != self.shape:
            raise ValueError(f"shape {occupied.shape} differs from the grid's {self.shape}")
        return OccupancyGrid(occupied, self.resolution_m, self.origin_xy_m, dict(self.meta))

    def inflate(
        self, radius_m: float, *, border_is_obstacle: bool = True, distance_m: np.ndarray | None = None
    ) -> OccupancyGrid:
        """C-space inflation: mark every cell whose centre lies within ``radius_m`` of an obstacle.

        Distances are Euclidean, from a distance transform, measured between cell centres and
        the nearest obstacle cell's boundary (centre distance minus half a cell), so that a
        radius below half a cell leaves the grid unchanged.

        Parameters
        ----------
        radius_m : float
            Inflation radius in metres, >= 0.
        border_is_obstacle : bool
            Treat everything off the grid as an obstacle (the planner does).
        distance_m : (rows, cols) float array, optional
            Metres from each cell centre to the obstacles, measured from their geometry (see
            ``hfnav.sim.world.World.obstacle_distance_m``), instead of from the occupied cells'
            squares. The occupied cells stay occupied either way.
        """
        if not (math.isfinite(radius_m) and radius_m >= 0):
            raise ValueError(f"radius_m must be finite and >= 0, got {radius_m}")
        if radius_m == 0:
            return self
        if distance_m is None:
            distance_m = self.obstacle_distance_m(border_is_obstacle=border_is_obstacle)
        elif np.shape(distance_m) != self.shape:
            raise ValueError(f"distance_m has shape {np.shape(distance_m)}, the grid {self.shape}")
        return self.with_occupied(self.occupied | (distance_m <= radius_m))

    def obstacle_distance_m(self, *, border_is_obstacle: bool = True) -> np.ndarray:
        """Float (rows, cols): metres from each cell centre to the nearest obstacle cell's edge.

        Obstacle cells get 0. With no obstacle at all (and no border), every cell gets ``inf``.
        """
        occ = self.occupied
        if border_is_obstacle:
            occ = np.pad(occ, 1, constant_values=True)
        if not occ.any():
            return np.full(self.shape, np.inf)
        centre_dist = ndimage.distance_transform_edt(~occ)
        if border_is_obstacle:
            centre_dist = centre_dist[1:-1, 1:-1]
        return np.where(self.occupied, 0.0, np.maximum(centre_dist - 0.5, 0.0) * self.resolution_m)


MAX_MAP_PIXELS = 100_000_000  # 10,000 x 10,000: a 500 m x 500 m floor at 5 cm


def _read_grey_image(path: Path, *, max_pixels: int = MAX_MAP_PIXELS) -> np.ndarray:
    """An image as 8-bit grey (rows, cols), top row first.

    8-bit grey, palette, RGB(A) and 1-bit images convert to grey; 16- and 32-bit integer grey
    images are scaled so that their full range maps to 0-255 (0 stays 0, the maximum becomes
    255); floating-point images are refused, as is any image over ``max_pixels``.
    """
    from PIL import Image

    check_input_file(path, "map image", MapFormatError, max_bytes=2_000_000_000)
    try:
        with Image.open(path) as img:
            width, height = img.size
            if width * height > max_pixels:
                raise MapFormatError(f"{path}: {width}x{height} pixels, more than the {max_pixels:,} a map may have")
            if img.mode in ("I;16", "I;16B", "I;16L", "I;16N", "I"):
                raw = np.asarray(img).astype(np.int64)
                top = 65535 if img.mode.startswith("I;16") or raw.max(initial=0) <= 65535 else 2**31 - 1
                if raw.min(initial=0) < 0:
                    raise MapFormatError(f"{path}: a {img.mode} image with negative values is not a map")
                return np.round(raw * (255 / top)).astype(np.uint8)
            if img.mode == "F":
                raise MapFormatError(f"{path}: a floating-point image is not a map image (use 8- or 16-bit grey)")
            return np.asarray(img.convert("L"), dtype=np.uint8)
    except MapFormatError:
        raise
    except Image.DecompressionBombError:
        raise MapFormatError(f"{path}: more pixels than the {max_pixels:,} a map may have") from None
    except Exception as exc:
        # Pillow's decoders report corrupt data as many types (SyntaxError for a broken PNG
        # chunk, struct.error, zlib.error, EOFError, ...): all mean this file is not a map image.
        reason = str(exc).splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise MapFormatError(f"{path}: cannot read the map image ({reason})") from None


def load_epic_png(path: str | os.PathLike, *, resolution_m: float = 1.0) -> tuple[OccupancyGrid, np.ndarray]:
    """Read a map in the epic project's encoding: 0 obstacle, 255 goal, anything else free.

    Returns
    -------
    grid : OccupancyGrid
        Origin at (0, 0); image row 0 (the top) becomes the last grid row.
    goal : ndarray of bool, shape (rows, cols)
        True at goal pixels (which are free cells).
    """
    path = Path(path)
    img = _read_grey_image(path)[::-1]
    grid = OccupancyGrid(img == 0, resolution_m, (0.0, 0.0), {"source": str(path)})
    return grid, np.ascontiguousarray(img == 255)


@dataclass(frozen=True)
class RosMap:
    """A ROS map_server map as read, before any choice about its unknown cells.

    Attributes
    ----------
    occupancy : ndarray of float, shape (rows, cols)
        map_server's ``p`` per cell (0 free to 1 occupied), row 0 at the bottom.
    resolution_m, origin_xy_m, occupied_thresh, free_thresh, negate
        As in the YAML.
    path : Path
        The YAML file.
    """

    occupancy: np.ndarray
    resolution_m: float
    origin_xy_m: tuple[float, float]
    occupied_thresh: float
    free_thresh: float
    negate: int
    path: Path

    @property
    def occupied(self) -> np.ndarray:
        return self.occupancy > self.occupied_thresh

    @property
    def free(self) -> np.ndarray:
        return self.occupancy < self.free_thresh

    @property
    def unknown(self) -> np.ndarray:
        """Cells map_server's trinary mode calls unknown: neither free nor occupied."""
        return ~self.occupied & ~self.free

    def grid(self, *, unknown_is_obstacle: bool = True) -> OccupancyGrid:
        """The occupancy grid; ``meta["unknown"]`` holds the unknown cells."""
        blocked = ~self.free if unknown_is_obstacle else self.occupied
        meta = {"source": str(self.path), "unknown": self.unknown, "unknown_is_obstacle": unknown_is_obstacle}
        return OccupancyGrid(blocked, self.resolution_m, self.origin_xy_m, meta)


def _yaml_number(doc: dict, key: str, path: Path, default=None) -> float:
    value = doc.get(key, default)
    if not is_finite_number(value):
        raise MapFormatError(f"{path}: '{key}' must be a finite number, got {value!r}")
    return float(value)


def _image_beside(name: str, yaml_path: Path) -> Path:
    """The image a map YAML names: an absolute path, or one relative to the YAML's folder."""
    image = Path(name)
    return image if image.is_absolute() else yaml_path.parent / image


def ros_map_image_path(yaml_path: str | os.PathLike) -> Path | None:
    """The image file the ROS map YAML ``yaml_path`` names, or None if it cannot be read or names none
    (:func:`read_ros_map` says why)."""
    import yaml

    yaml_path = Path(yaml_path)
    try:
        doc = yaml.safe_load(read_text(yaml_path, "map file", MapFormatError, max_bytes=1_000_000))
    except (MapFormatError, yaml.YAMLError, ValueError, RecursionError):
        return None
    name = doc.get("image") if isinstance(doc, dict) else None
    return _image_beside(name, yaml_path) if isinstance(name, str) and name and "\x00" not in name else None


def read_ros_map(yaml_path: str | os.PathLike) -> RosMap:
    """Read a ROS map_server map: a YAML file and the PGM or PNG image it names.

    Follows map_server: with ``negate: 0`` a pixel's occupancy is ``p = (255 - value) / 255``
    (``value / 255`` with ``negate: 1``); ``p > occupied_thresh`` is occupied, ``p < free_thresh``
    free, and the band between unknown. Values are type-checked strictly (a quoted number is
    refused). The origin's yaw must be 0.
    """
    import yaml

    yaml_path = Path(yaml_path)
    text = read_text(yaml_path, "map file", MapFormatError, max_bytes=1_000_000)
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MapFormatError(f"{shown(yaml_path)}: not valid YAML ({str(exc).splitlines()[0]})") from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise MapFormatError(f"{shown(yaml_path)}: not a usable map file ({exc})") from None
    except RecursionError:
        raise MapFormatError(f"{shown(yaml_path)}: values nested too deeply to be a map file") from None
    if not isinstance(doc, dict):
        raise MapFormatError(f"{yaml_path}: expected a YAML mapping with image, resolution, origin")
    for key in ("image", "resolution", "origin"):
        if key not in doc:
            raise MapFormatError(f"{yaml_path}: missing key '{key}'")
    resolution_m = _yaml_number(doc, "resolution", yaml_path)
    occupied_thresh = _yaml_number(doc, "occupied_thresh", yaml_path, 0.65)
    free_thresh = _yaml_number(doc, "free_thresh", yaml_path, 0.196)
    negate = doc.get("negate", 0)
    origin = doc["origin"]
    if resolution_m <= 0:
        raise MapFormatError(f"{yaml_path}: resolution must be positive, got {doc['resolution']}")
    if not (isinstance(origin, list) and len(origin) == 3 and all(is_finite_number(v) for v in origin)):
        raise MapFormatError(f"{yaml_path}: origin must be [x, y, yaw] numbers, got {origin!r}")
    if abs(origin[2]) > 1e-9:
        raise MapFormatError(f"{yaml_path}: a rotated origin (yaw {origin[2]}) is not supported")
    if isinstance(negate, bool) or negate not in (0, 1):
        raise MapFormatError(f"{yaml_path}: negate must be 0 or 1, got {negate!r}")
    if not (0.0 <= free_thresh <= occupied_thresh <= 1.0):
        raise MapFormatError(f"{yaml_path}: need 0 <= free_thresh <= occupied_thresh <= 1")
    if not isinstance(doc["image"], str) or not doc["image"] or "\x00" in doc["image"]:
        raise MapFormatError(f"{yaml_path}: 'image' must name the map's image file, got {doc['image']!r}")
    image_path = _image_beside(doc["image"], yaml_path)
    if not image_path.exists():
        raise MapFormatError(f"{shown(yaml_path)}: image {doc['image']!r} not found at {shown(image_path)}")
    value = _read_grey_image(image_path)[::-1].astype(float)
    p = value / 255.0 if negate else (255.0 - value) / 255.0
    origin_xy = (float(origin[0]), float(origin[1]))
    return RosMap(p, resolution_m, origin_xy, occupied_thresh, free_thresh, int(negate), yaml_path)


def load_ros_map(yaml_path: str | os.PathLike, *, unknown_is_obstacle: bool = True) -> OccupancyGrid:
    """The occupancy grid of a ROS map (:func:`read_ros_map`). Unknown cells are obstacles by
    default, the safe choice for a planner; ``meta["unknown"]`` marks them either way."""
    return read_ros_map(yaml_path).grid(unknown_is_obstacle=unknown_is_obstacle)


def save_ros_map(
    grid: OccupancyGrid,
    yaml_path: str | os.PathLike,
    image_path: str | os.PathLike | None = None,
    *,
    image_name: str | None = None,
) -> Path:
    """Write ``grid`` as a ROS map_server YAML and its image (PGM, or PNG by the suffix).

    Obstacles are written as 0, free cells as 254 and the cells ``meta["unknown"]`` marks (if
    any) as 205, map_server's own trinary convention, with ``negate: 0``,
    ``occupied_thresh: 0.65`` and ``free_thresh: 0.196``, so that :func:`load_ros_map` reads the
    same grid (and unknown cells) back.

    Parameters
    ----------
    yaml_path : path
    image_path : path, optional
        Default: ``yaml_path`` with the suffix ``.pgm``.
    image_name : str, optional
        The image's name as the YAML refers to it (default: ``image_path``'s name), for writing
        both files under temporary names that are renamed later.

    Returns
    -------
    Path of the image file.
    """
    from PIL import Image

    yaml_path = Path(yaml_path)
    image_path = Path(image_path) if image_path is not None else yaml_path.with_suffix(".pgm")
    image_format = "PNG" if image_path.suffix.lower() == ".png" else "PPM"
    unknown = grid.meta.get("unknown")
    classes = np.where(grid.occupied, 0, 254)
    if unknown is not None and np.shape(unknown) == grid.shape:
        classes = np.where(unknown, 205, classes)
    pixels = classes[::-1].astype(np.uint8)
    ox, oy = grid.origin_xy_m
    text = (
        f"image: {image_name or image_path.name}\n"
        f"resolution: {grid.resolution_m!r}\n"
        f"origin: [{ox!r}, {oy!r}, 0.0]\n"
        "negate: 0\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
    )
    Image.fromarray(pixels, mode="L").save(image_path, format=image_format)
    yaml_path.write_text(text)
    return image_path
