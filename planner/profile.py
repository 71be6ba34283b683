"""Preference profiles: what was learned, the grid it was learned on, and its provenance, in one ``.npz``.

Four kinds (``kind``):

``cells``          a feature model plus a per-cell residual drift (2, rows, cols) in the frame
                   of travel, and for a preference declared not handed a per-cell place vector
                   (2, rows, cols) (:class:`hfnav.planner.travel.TravelCells`): one map, any goal on it.
``features``       a direction-aware model on local features (:class:`hfnav.planner.travel.TravelModel`):
                   any map, any heading.
``cells-axis``     eq. 2's parameters t (3, rows, cols) per cell, as the paper learns them: one
                   map and the goal it was learned for.
``features-axis``  the axis-bound feature model (:class:`hfnav.planner.transfer.FeatureModel`),
                   kept as the baseline.

Layout (all arrays; text is a 0-d unicode array): ``format`` ("hfnav-profile"), ``version`` (2),
``kind``, ``grid_shape`` (2,), ``grid_resolution_m``, ``grid_origin_xy_m`` (2,),
``grid_occupancy_sha256`` (the C-space grid it was learned on), ``provenance`` (JSON), and the
kind's arrays under ``data_*``. A per-cell profile applied to another grid is refused, naming
the difference. Every member is checked from its ``.npy`` header (dtype, shape, size) before it
is decompressed, so a malformed or oversized file costs a message, not the machine's memory.
Version 1 files (kinds ``cells`` and ``features`` meant the axis-bound ones) still load.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hfnav.planner.files import check_input_file
from hfnav.planner.grid import OccupancyGrid

__all__ = ["KINDS", "GridFingerprint", "Profile", "ProfileError", "load_profile", "save_profile"]

FORMAT = "hfnav-profile"
VERSION = 2
KINDS = ("cells", "features", "cells-axis", "features-axis")
MAX_PROFILE_BYTES = 2_000_000_000
MAX_ELEMENTS = 60_000_000  # 20 M cells of three parameters: larger than any building floor at 5 cm
MAX_TEXT_CHARS = 10_000_000  # a text member (the provenance): far more than any profile's


class ProfileError(ValueError):
    """A profile file is missing, malformed, or made for another grid."""


@dataclass(frozen=True)
class GridFingerprint:
    """The grid a profile was learned on: shape, cell size, placement and a hash of its occupancy."""

    shape: tuple[int, int]
    resolution_m: float
    origin_xy_m: tuple[float, float]
    occupancy_sha256: str = ""

    @classmethod
    def of(cls, grid: OccupancyGrid) -> GridFingerprint:
        packed = np.packbits(np.ascontiguousarray(grid.occupied)).tobytes()
        digest = hashlib.sha256(repr(grid.shape).encode() + packed).hexdigest()
        return cls(tuple(grid.shape), float(grid.resolution_m), tuple(map(float, grid.origin_xy_m)), digest)

    def difference(self, other: GridFingerprint) -> str | None:
        """What differs between two grids, in words, or None."""
        if tuple(self.shape) != tuple(other.shape):
            return f"a {self.shape[0]}x{self.shape[1]} grid, this grid is {other.shape[0]}x{other.shape[1]}"
        if abs(self.resolution_m - other.resolution_m) > 1e-9:
            return f"{self.resolution_m:g} m cells, this grid has {other.resolution_m:g} m cells"
        if np.hypot(*np.subtract(self.origin_xy_m, other.origin_xy_m)) > 1e-6:
            return f"a grid with origin {self.origin_xy_m}, this grid's origin is {other.origin_xy_m}"
        if self.occupancy_sha256 and other.occupancy_sha256 and self.occupancy_sha256 != other.occupancy_sha256:
            return "another occupancy (another map, or other obstacles) of the same size and placement"
        return None


@dataclass(frozen=True)
class Profile:
    """A preference profile.

    Attributes
    ----------
    kind : one of :data:`KINDS`
    grid : GridFingerprint
        The C-space grid it was learned on.
    data : dict of str -> ndarray
        The kind's arrays: ``residual``, ``model_*`` and optionally ``place_xy`` (cells), ``params`` (cells-axis), the
        model's (features kinds).
    provenance : dict
    """

    kind: str
    grid: GridFingerprint
    data: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    def check_grid(self, grid: OccupancyGrid, source: str) -> None:
        """Refuse a per-cell profile on a grid other than its own."""
        diff = self.grid.difference(GridFingerprint.of(grid))
        if diff is not None:
            raise ProfileError(f"{source}: this per-cell profile was learned on {diff}")

    def params_for(
        self, grid: OccupancyGrid, goal: np.ndarray, *, source: str = "profile", direction: np.ndarray | None = None
    ) -> np.ndarray:
        """Eq. 2's parameters (3, rows, cols) this profile gives a C-space ``grid`` with its goals.

        ``direction`` is the travel frame toward ``goal`` (:func:`hfnav.planner.travel.travel_frame`),
        computed here when omitted.
        """
        from hfnav.planner.transfer import FeatureModel
        from hfnav.planner.travel import TravelCells, TravelModel

        occ = grid.occupied
        try:
            if self.kind == "features":
                return TravelModel.from_arrays(self.data).params(occ, grid.resolution_m, goal, direction)
            if self.kind == "features-axis":
                return FeatureModel.from_arrays(self.data).params(occ, grid.resolution_m, goal)
        except (KeyError, ValueError) as exc:
            raise ProfileError(f"{source}: bad feature model ({exc})") from None
        self.check_grid(grid, source)
        if self.kind == "cells":
            try:
                cells = TravelCells.from_arrays(self.data)
            except (KeyError, ValueError) as exc:
                raise ProfileError(f"{source}: bad per-cell profile ({exc})") from None
            return cells.params(occ, grid.resolution_m, goal, direction)
        return self.data["params"]


def save_profile(path: str | os.PathLike, profile: Profile) -> Path:
    """Write ``profile`` to ``path`` (the commands pass a temporary path of their output set)."""
    path = Path(path)
    g = profile.grid
    arrays = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION),
        "kind": np.array(profile.kind),
        "grid_shape": np.array(g.shape, dtype=np.int64),
        "grid_resolution_m": np.array(float(g.resolution_m)),
        "grid_origin_xy_m": np.array(g.origin_xy_m, dtype=float),
        "grid_occupancy_sha256": np.array(g.occupancy_sha256),
        "provenance": np.array(json.dumps(profile.provenance, default=_json_default)),
        **{f"data_{k}": np.asarray(v) for k, v in profile.data.items()},
    }
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return path


# -- loading, checked member by member ----------------------------------------------------------


def _headers(zf: zipfile.ZipFile, path: Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    out = {}
    for info in zf.infolist():
        name = info.filename.removesuffix(".npy")
        with zf.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
            else:
                raise ProfileError(f"{path}: member '{name}' is in .npy format {version}, not one numpy writes")
        if dtype.hasobject:
            raise ProfileError(f"{path}: member '{name}' holds Python objects; a profile holds numbers and text")
        if dtype.kind not in "biufU":
            raise ProfileError(f"{path}: member '{name}' is of type {dtype.str}; a profile holds numbers and text")
        if int(np.prod(shape, dtype=np.int64)) > MAX_ELEMENTS:
            raise ProfileError(f"{path}: member '{name}' has shape {shape}, larger than any profile")
        if dtype.kind == "U" and (shape != () or dtype.itemsize // 4 > MAX_TEXT_CHARS):
            raise ProfileError(f"{path}: member '{name}' is text of type {dtype.str} {shape}, larger than any profile")
        out[name] = (tuple(shape), dtype)
    return out


def _text(data, key: str, path: Path) -> str:
    value = data[key]
    if value.shape != () or value.dtype.kind != "U":
        raise ProfileError(f"{path}: '{key}' must be text")
    return str(value)


def _numbers(data, key: str, path: Path, shape: tuple | None = None) -> np.ndarray:
    value = np.asarray(data[key])
    if value.dtype.kind not in "iuf" or (shape is not None and value.shape != shape):
        want = f" of shape {shape}" if shape is not None else ""
        raise ProfileError(f"{path}: '{key}' must be numbers{want}, got {value.dtype} {value.shape}")
    if not np.isfinite(value).all():
        raise ProfileError(f"{path}: '{key}' holds NaN or infinite values")
    return value


def _whole(data, key: str, path: Path, shape: tuple) -> np.ndarray:
    """Whole numbers of ``shape`` (stored as integers, or as floats without a fraction)."""
    value = _numbers(data, key, path, shape)
    if value.dtype.kind == "f" and (np.any(value != np.round(value)) or np.abs(value).max(initial=0) > 2**53):
        raise ProfileError(f"{path}: '{key}' must be whole numbers, got {np.array2string(value, precision=6)}")
    return value.astype(np.int64)


# What zipfile, zlib and numpy raise on a damaged archive: a bad CRC or deflate stream, a
# compression method or encryption it does not support, a truncated or inconsistent member.
ZIP_ERRORS = (
    OSError, ValueError, KeyError, EOFError, RuntimeError, NotImplementedError, OverflowError,
    zipfile.BadZipFile, zlib.error, struct.error,
)  # fmt: skip


def load_profile(path: str | os.PathLike) -> Profile:
    """Read and check a profile written by :func:`save_profile` (or a version 1 file)."""
    path = check_input_file(path, "profile", ProfileError, max_bytes=MAX_PROFILE_BYTES)
    try:
        with zipfile.ZipFile(path) as zf:
            headers = _headers(zf, path)
        with np.load(path, allow_pickle=False) as data:
            return _profile_from(data, headers, path)
    except ProfileError:
        raise
    except ZIP_ERRORS as exc:
        raise ProfileError(f"{path}: not a readable profile ({type(exc).__name__}: {exc})") from None


def _profile_from(data, headers: dict, path: Path) -> Profile:
    for key in ("format", "kind", "provenance"):
        if key not in headers:
            raise ProfileError(f"{path}: not an hfnav profile (no '{key}')")
    if _text(data, "format", path) != FORMAT:
        raise ProfileError(f"{path}: not an hfnav profile")
    version = _whole(data, "version", path, ())[()] if "version" in headers else 1
    kind = _text(data, "kind", path)
    if version == 1:
        kind = {"cells": "cells-axis", "features": "features-axis"}.get(kind, kind)
        grid_keys, data_prefix = ("shape", "resolution_m", "origin_xy_m", None), "model_"
    elif version == VERSION:
        grid_keys, data_prefix = (
            ("grid_shape", "grid_resolution_m", "grid_origin_xy_m", "grid_occupancy_sha256"),
            "data_",
        )
    else:
        raise ProfileError(f"{path}: profile version {version:.6g}; this hfnav reads versions 1 and {VERSION}")
    if kind not in KINDS:
        raise ProfileError(f"{path}: unknown profile kind '{kind}'")
    shape = tuple(int(v) for v in _whole(data, grid_keys[0], path, (2,)))
    if min(shape) < 1:
        raise ProfileError(f"{path}: grid shape must be positive, got {shape}")
    resolution = float(_numbers(data, grid_keys[1], path, ()))
    if resolution <= 0:
        raise ProfileError(f"{path}: the grid's resolution must be > 0, got {resolution}")
    origin = tuple(float(v) for v in _numbers(data, grid_keys[2], path, (2,)))
    digest = _text(data, grid_keys[3], path) if grid_keys[3] else ""
    arrays = {k[len(data_prefix) :]: k for k in headers if k.startswith(data_prefix)}
    if version == 1 and "params" in headers:
        arrays["params"] = "params"
    want = {"cells": ("residual", (2, *shape)), "cells-axis": ("params", (3, *shape))}.get(kind)
    grid_sized = {want[0]: want[1]} if want is not None else {}
    if kind == "cells":
        grid_sized["place_xy"] = (2, *shape)  # optional: a preference declared not handed
    payload = {}
    for name, key in arrays.items():
        expect = grid_sized.get(name)
        got = headers[key][0]
        if (expect is not None and got != expect) or (expect is None and int(np.prod(got)) > 100_000):
            raise ProfileError(f"{path}: '{key}' has shape {got}" + (f", expected {expect}" if expect else ""))
        payload[name] = _numbers(data, key, path, expect)
    if want is not None and want[0] not in payload:
        raise ProfileError(f"{path}: a '{kind}' profile needs '{want[0]}' of shape {want[1]}")
    for name in grid_sized:
        if name in payload and np.abs(payload[name].astype(float)).max(initial=0.0) > 1e6:
            raise ProfileError(f"{path}: '{arrays[name]}' holds values beyond 1e6; not a learned profile")
    try:
        provenance = json.loads(_text(data, "provenance", path))
    except json.JSONDecodeError as exc:
        raise ProfileError(f"{path}: provenance is not JSON ({exc.msg})") from None
    except RecursionError:
        raise ProfileError(f"{path}: provenance is nested too deeply") from None
    if not isinstance(provenance, dict):
        raise ProfileError(f"{path}: provenance must be a JSON object, got {type(provenance).__name__}")
    return Profile(kind, GridFingerprint(shape, resolution, origin, digest), payload, provenance)


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")
