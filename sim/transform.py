"""Rotating a scenario with its demonstrations, for honest tests of direction-aware preferences.

A rotation about a point keeps handedness (unlike a mirror image), so a rotated keep-right
demonstration is still keep-right. :func:`rotate_scenario` rotates everything that has a place
or a heading: walls (their end points), boxes and models (centre and yaw), the task's start,
start heading and goals, ``[grid] bounds_xy_m`` (to the bounding box of the rotated corners),
the ROS map a scene extrudes and every demonstration (poses and headings; speeds and turn
rates are in the chair's frame and stay). Teleop scripts are in the chair's frame too, so a
shipped ``.script`` re-records the rotated demonstration in the rotated scene.

A ROS map turns exactly by multiples of 90 degrees; at other angles it is resampled
conservatively: a cell of the rotated map is occupied if any of 4 x 4 points spread over it
falls in an occupied cell of the original (else unknown, if any falls in an unknown one), so no
obstacle is lost. Grid-only scenarios (``[grid] cells``) turn by multiples of 90 degrees only.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hfnav.planner.grid import read_ros_map
from hfnav.sim.demo_csv import COLUMNS, DemoWriter, read_demo_csv
from hfnav.sim.scenario import Scenario, read_toml

__all__ = ["Rotation", "TransformError", "dump_toml", "rotate_map", "rotate_scenario", "write_rotated"]


class TransformError(ValueError):
    """The scenario cannot be transformed as asked; the message names the file and why."""


@dataclass(frozen=True)
class Rotation:
    """A rotation by ``angle_rad`` (counter-clockwise) about ``about_xy_m``."""

    angle_rad: float
    about_xy_m: tuple[float, float] = (0.0, 0.0)

    @property
    def quarter_turns(self) -> int | None:
        """The rotation as a number of quarter turns (0 to 3), or None if it is not one."""
        q = self.angle_rad / (math.pi / 2)
        return int(round(q)) % 4 if abs(q - round(q)) < 1e-9 else None

    def xy(self, xy) -> np.ndarray:
        """Rotate points (..., 2)."""
        p = np.asarray(xy, float) - self.about_xy_m
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        return np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], axis=-1) + self.about_xy_m

    def yaw(self, yaw_rad):
        """Rotate headings, wrapped to (-pi, pi]."""
        y = np.asarray(yaw_rad, float) + self.angle_rad
        return np.arctan2(np.sin(y), np.cos(y))


def _pair(v) -> list[float]:
    return [round(float(a), 9) for a in v]


def _touched(cells_ij: np.ndarray, origin, res: float, rot: Rotation, lo, shape) -> np.ndarray:
    """Flat indices of the cells of the rotated grid (``shape``, corner ``lo``) that each rotated
    square of ``cells_ij`` (k, 2) overlaps, by the separating-axis test (touching is not overlap)."""
    c, s = math.cos(rot.angle_rad), math.sin(rot.angle_rad)
    centres = rot.xy(
        np.column_stack([origin[0] + (cells_ij[:, 1] + 0.5) * res, origin[1] + (cells_ij[:, 0] + 0.5) * res])
    )
    reach = 0.5 * res * (abs(c) + abs(s))  # half the rotated square's extent along x and y
    eps = 1e-9 * res
    out = []
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            col = np.floor((centres[:, 0] - lo[0]) / res).astype(np.int64) + dj
            row = np.floor((centres[:, 1] - lo[1]) / res).astype(np.int64) + di
            q = np.column_stack([lo[0] + (col + 0.5) * res, lo[1] + (row + 0.5) * res])
            gap = centres - q
            apart = (np.abs(gap[:, 0]) >= reach + 0.5 * res - eps) | (np.abs(gap[:, 1]) >= reach + 0.5 * res - eps)
            apart |= np.abs(gap[:, 0] * c + gap[:, 1] * s) >= 0.5 * res + reach - eps
            apart |= np.abs(-gap[:, 0] * s + gap[:, 1] * c) >= 0.5 * res + reach - eps
            ok = ~apart & (row >= 0) & (row < shape[0]) & (col >= 0) & (col < shape[1])
            out.append(row[ok] * shape[1] + col[ok])
    return np.concatenate(out)


def rotate_map(classes: np.ndarray, origin_xy_m, resolution_m: float, rot: Rotation) -> tuple[np.ndarray, tuple]:
    """Rotate a map's cell classes (rows, cols; row 0 at the bottom; 0 free, 1 unknown, 2 occupied).

    Conservative: a cell of the rotated grid takes the highest class of the original cells its
    square overlaps (exactly, by a separating-axis test), so no obstacle is lost; cells whose
    centre falls off the original map are unknown. Quarter turns permute the cells. Returns the
    classes and the new origin.
    """
    rows, cols = classes.shape
    ox, oy = origin_xy_m
    res = resolution_m
    turned = rot.xy(
        np.array([[ox, oy], [ox + cols * res, oy], [ox, oy + rows * res], [ox + cols * res, oy + rows * res]])
    )
    lo, hi = turned.min(axis=0), turned.max(axis=0)
    shape = (int(math.ceil((hi[1] - lo[1]) / res - 1e-6)), int(math.ceil((hi[0] - lo[0]) / res - 1e-6)))
    ii, jj = np.indices(shape)
    back = Rotation(-rot.angle_rad, rot.about_xy_m).xy(
        np.stack([lo[0] + (jj + 0.5) * res, lo[1] + (ii + 0.5) * res], -1)
    )
    inside = (
        (back[..., 0] >= ox)
        & (back[..., 0] < ox + cols * res)
        & (back[..., 1] >= oy)
        & (back[..., 1] < oy + rows * res)
    )
    out = np.where(inside, 0, 1).astype(np.int8).ravel()
    for value in (1, 2):
        out[_touched(np.argwhere(classes == value), (ox, oy), res, rot, lo, shape)] = value
    return out.reshape(shape), (float(lo[0]), float(lo[1]))


def rotate_scenario(raw: dict, rot: Rotation, *, name: str, source: Path) -> tuple[dict, list[tuple[str, str]]]:
    """The TOML data of ``raw`` (a loaded scenario file) rotated by ``rot``.

    Returns the new data and the list of files to rewrite as ``(kind, original path)`` with kind
    ``"demo"`` or ``"map"``; the caller writes them and puts their new paths into the data (the
    values under ``[[demos]] file`` and ``[scene] map`` are left as the original paths).
    """
    new = copy.deepcopy(raw)
    new["name"] = name
    degrees = math.degrees(rot.angle_rad)
    new["description"] = f"{raw.get('description', raw.get('name', ''))} (rotated by {degrees:g} degrees)"
    files: list[tuple[str, str]] = []
    scene = new.get("scene", {})
    for wall in scene.get("walls", []):
        wall["from_xy_m"], wall["to_xy_m"] = _pair(rot.xy(wall["from_xy_m"])), _pair(rot.xy(wall["to_xy_m"]))
    for box in scene.get("boxes", []):
        box["center_xy_m"] = _pair(rot.xy(box["center_xy_m"]))
        box["yaw_rad"] = round(float(rot.yaw(box.get("yaw_rad", 0.0))), 9)
    for model in scene.get("models", []):
        pos = model.get("position_m", [0.0, 0.0, 0.0])
        model["position_m"] = [*_pair(rot.xy(pos[:2])), float(pos[2])]
        model["yaw_rad"] = round(float(rot.yaw(model.get("yaw_rad", 0.0))), 9)
    if "map" in scene:
        files.append(("map", scene["map"]))
    grid = new.get("grid", {})
    if "cells" in grid:
        if rot.quarter_turns is None:
            raise TransformError(f"{source}: a grid-only scenario turns by multiples of 90 degrees only")
        raise TransformError(f"{source}: grid-only scenarios are not rotated by this command yet")
    if "bounds_xy_m" in grid:
        (x0, y0), (x1, y1) = grid["bounds_xy_m"]
        turned = rot.xy([[x0, y0], [x1, y0], [x0, y1], [x1, y1]])
        grid["bounds_xy_m"] = [_pair(turned.min(axis=0)), _pair(turned.max(axis=0))]
    task = new.get("task", {})
    if "start_xy_m" in task:
        task["start_xy_m"] = _pair(rot.xy(task["start_xy_m"]))
    if "start_yaw_rad" in task or "start_xy_m" in task:
        task["start_yaw_rad"] = round(float(rot.yaw(task.get("start_yaw_rad", 0.0))), 9)
    goal = task.get("goal_xy_m")
    if goal is not None:
        many = bool(goal) and isinstance(goal[0], list)
        task["goal_xy_m"] = [_pair(g) for g in rot.xy(goal)] if many else _pair(rot.xy(goal))
    for demo in new.get("demos", []):
        if "cells_rc" in demo:
            raise TransformError(f"{source}: demonstrations given as grid cells are not rotated")
        files.append(("demo", demo["file"]))
    return new, files


def _inline_scene(raw: dict, path: Path) -> dict:
    """``raw`` with ``[scene] from`` replaced by that file's scene (and grid), paths made absolute."""
    raw = dict(raw)
    source = raw.get("scene", {}).get("from")
    if source is None:
        return _absolute_paths(raw, path.parent)
    base_path = (path.parent / source).resolve()
    base = _inline_scene(read_toml(base_path), base_path)
    raw["scene"] = base.get("scene", {})
    if "grid" not in raw and "grid" in base:
        raw["grid"] = base["grid"]
    return _absolute_paths(raw, path.parent)


def _absolute_paths(raw: dict, base: Path) -> dict:
    scene = raw.get("scene", {})
    if "map" in scene:
        scene["map"] = str((base / scene["map"]).resolve())
    for model in scene.get("models", []):
        if (base / model["urdf"]).is_file():
            model["urdf"] = str((base / model["urdf"]).resolve())
    for demo in raw.get("demos", []):
        if "file" in demo:
            demo["file"] = str((base / demo["file"]).resolve())
    return raw


_TOML_CONTROL = re.compile("[\x00-\x08\x0b-\x1f\x7f]")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        if "\n" in v and "'''" not in v and not _TOML_CONTROL.search(v.replace("\n", "")):
            return f"'''\n{v}'''"  # cell drawings stay readable
        # TOML takes any Unicode but control characters; json.dumps escapes all of those but DEL.
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def dump_toml(data: dict, prefix: str = "") -> str:
    """TOML text of nested tables of numbers, strings, bools and lists (what a scenario holds)."""
    lines, tables = [], []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value, False))
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            tables.append((key, value, True))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for key, value, many in tables:
        name = f"{prefix}{key}"
        for item in value if many else [value]:
            body = dump_toml(item, f"{name}.")
            out += f"\n[[{name}]]\n" if many else f"\n[{name}]\n"
            out += body
    return out


def _relative(path: Path, folder: Path) -> str:
    return os.path.relpath(path, folder)


def write_rotated(scenario: Scenario, rot: Rotation, out: Path, name: str, add: Callable[[Path], Path]) -> list[Path]:
    """Write ``scenario`` rotated by ``rot`` as the scenario file ``out`` named ``name``, with its
    rotated demonstrations (``NAME_<demo>.csv``) and map (``NAME_map.yaml``, ``.pgm``) beside it.

    ``add(final_path)`` returns the path to write each file to (an output set's temporary path,
    or the final path itself). Returns the final paths, the scenario file first.
    """
    from PIL import Image

    raw = _inline_scene(read_toml(scenario.path), scenario.path)
    new, files = rotate_scenario(raw, rot, name=name, source=scenario.path)
    folder = out.parent if str(out.parent) else Path(".")
    written = [out]
    toml_path = add(out)
    degrees = math.degrees(rot.angle_rad)
    for kind, original in files:
        if kind == "demo":
            final = folder / f"{name}_{Path(original).stem}.csv"
            rec = read_demo_csv(original)
            cols = dict(rec.columns)
            xy = rot.xy(rec.xy_m)
            cols["x_m"], cols["y_m"], cols["yaw_rad"] = xy[:, 0], xy[:, 1], rot.yaw(rec.yaw_rad)
            header = {**rec.header, "transform": f"rotated by {degrees:g} deg about {rot.about_xy_m} from {original}"}
            with DemoWriter(add(final), header) as writer:
                for row in range(len(rec.t_s)):
                    writer.write(**{c: cols[c][row] for c in COLUMNS if c in cols})
            for demo in new["demos"]:
                if demo.get("file") == original:
                    demo["file"] = _relative(final, folder)
            written.append(final)
        else:
            source_map = read_ros_map(original)
            classes = np.where(source_map.occupied, 2, np.where(source_map.free, 0, 1))
            turned, origin = rotate_map(classes, source_map.origin_xy_m, source_map.resolution_m, rot)
            yaml_final, pgm_final = folder / f"{name}_map.yaml", folder / f"{name}_map.pgm"
            pixels = np.choose(turned[::-1], [254, 205, 0]).astype(np.uint8)  # map_server's trinary values
            Image.fromarray(pixels, mode="L").save(add(pgm_final), format="PPM")
            add(yaml_final).write_text(
                f"image: {pgm_final.name}\nresolution: {source_map.resolution_m!r}\n"
                f"origin: [{origin[0]!r}, {origin[1]!r}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
            )
            new["scene"]["map"] = _relative(yaml_final, folder)
            written += [yaml_final, pgm_final]
    for model in new.get("scene", {}).get("models", []):
        if Path(model["urdf"]).is_absolute():
            model["urdf"] = _relative(Path(model["urdf"]), folder)
    title = f"# {scenario.name} rotated by {degrees:g} degrees about {rot.about_xy_m} (hfnav transform)\n"
    toml_path.write_text(title + dump_toml(new))
    return written
