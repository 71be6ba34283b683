"""Local features of a C-space grid, for preferences that transfer to new places.

Each free cell gets a vector of features that describe its surroundings the same way in
any map: how far the nearest obstacle is in each of the four axis directions, how far the
nearest obstacle is at all, and a bias. Distances are in metres and expanded in Gaussian
radial basis functions, so that a linear model on them can express "about 0.3 m from the
wall on my right" or "more than a metre from anything".

The features are expressed in the grid's axes (x east, y north), like the field's weights.
A preference therefore carries over to places where the layout runs the same way (a corridor
along x keeps to its south side); the features are not rotation-invariant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

__all__ = ["FeatureSpec", "axis_distances_m", "cell_features", "check_spec", "stored_numbers"]

MAX_CENTRES = 32  # radial bases per distance; the defaults use 6 and 4
MAX_LOOK_M = 20.0  # the farthest any feature looks


def check_spec(centres_m, goal_centres_m, width_m: float, *lengths_m: float) -> None:
    """Refuse a feature spec no learner writes: non-finite or out-of-range centres, widths and
    look-ahead lengths (``lengths_m``, each in (0, MAX_LOOK_M]); ``ValueError`` naming the value."""
    values = (*centres_m, *goal_centres_m, width_m, *lengths_m)
    if not np.isfinite(values).all():
        raise ValueError("feature centres, widths and lengths must be finite")
    if not 0 < len(centres_m) <= MAX_CENTRES or len(goal_centres_m) > MAX_CENTRES:
        raise ValueError(f"between 1 and {MAX_CENTRES} distance centres and at most {MAX_CENTRES} goal centres")
    if not 1e-3 <= width_m <= MAX_LOOK_M:
        raise ValueError(f"width_m must be in [0.001, {MAX_LOOK_M:g}] m, got {width_m:g}")
    if not all(0.01 <= g <= 1000.0 for g in goal_centres_m) or min(centres_m) < 0 or max(centres_m) > MAX_LOOK_M:
        raise ValueError(f"goal centres must be in [0.01, 1000] m and distance centres in [0, {MAX_LOOK_M:g}] m")
    for length in lengths_m:
        if not 0 < length <= MAX_LOOK_M:
            raise ValueError(f"look-ahead lengths must be in (0, {MAX_LOOK_M:g}] m, got {length:g}")


def stored_numbers(arrays: dict, key: str, *, scalar: bool = False):
    """A spec value read back from a profile: a float (``scalar``) or a tuple of floats from a
    1-d array; ``KeyError`` if absent, ``ValueError`` if it is not numbers of that shape."""
    value = np.asarray(arrays[key])
    if value.dtype.kind not in "iuf" or value.ndim != (0 if scalar else 1):
        raise ValueError(f"'{key}' must be {'a number' if scalar else 'a list of numbers'}")
    return float(value) if scalar else tuple(float(v) for v in value)


@dataclass(frozen=True)
class FeatureSpec:
    """Which features, and their radial-basis centres (metres)."""

    centres_m: tuple[float, ...] = (0.0, 0.2, 0.45, 0.8, 1.3, 2.0)
    width_m: float = 0.25
    max_distance_m: float = 3.0
    goal_centres_m: tuple[float, ...] = (0.5, 1.5, 3.0, 5.0)

    def __post_init__(self) -> None:
        check_spec(self.centres_m, self.goal_centres_m, self.width_m, self.max_distance_m)

    @property
    def n_features(self) -> int:
        return 1 + 5 * len(self.centres_m) + 2 * len(self.goal_centres_m)

    def names(self) -> list[str]:
        out = ["bias"]
        for what in ("west", "east", "south", "north", "nearest"):
            out += [f"{what}@{c:g}m" for c in self.centres_m]
        for axis in ("goal_x", "goal_y"):
            out += [f"{axis}@{c:g}m" for c in self.goal_centres_m]
        return out


def axis_distances_m(occupied: np.ndarray, resolution_m: float, max_distance_m: float) -> np.ndarray:
    """Distance (4, rows, cols) from each cell centre to the first obstacle cell's edge toward
    west, east, south and north (the border counts as an obstacle), clipped at ``max_distance_m``."""
    rows, cols = occupied.shape
    out = np.empty((4, rows, cols))
    j = np.arange(cols)
    i = np.arange(rows)
    # Index of the last obstacle at or before each cell, scanning in each direction.
    west = np.where(occupied, j[None, :], -1)
    west = np.maximum.accumulate(west, axis=1)
    out[0] = j[None, :] - west - 0.5
    east = np.where(occupied, j[None, :], cols)
    east = np.minimum.accumulate(east[:, ::-1], axis=1)[:, ::-1]
    out[1] = east - j[None, :] - 0.5
    south = np.where(occupied, i[:, None], -1)
    south = np.maximum.accumulate(south, axis=0)
    out[2] = i[:, None] - south - 0.5
    north = np.where(occupied, i[:, None], rows)
    north = np.minimum.accumulate(north[::-1], axis=0)[::-1]
    out[3] = north - i[:, None] - 0.5
    return np.clip(out * resolution_m, 0.0, max_distance_m)


def cell_features(
    occupied: np.ndarray, resolution_m: float, spec: FeatureSpec | None = None, goal: np.ndarray | None = None
) -> np.ndarray:
    """Feature array (F, rows, cols) of a C-space grid; zero at obstacle cells.

    Parameters
    ----------
    occupied : ndarray of bool, shape (rows, cols)
    resolution_m : float
    spec : FeatureSpec, optional
    goal : ndarray of bool, shape (rows, cols), optional
        Goal cells: adds the straight-line direction to the nearest goal (its x and y
        components), weighted by radial bases of the distance to it. Without goals these are 0.
    """
    spec = spec or FeatureSpec()
    dist4 = axis_distances_m(occupied, resolution_m, spec.max_distance_m)
    padded = np.pad(occupied, 1, constant_values=True)
    nearest = (ndimage.distance_transform_edt(~padded)[1:-1, 1:-1] - 0.5) * resolution_m
    nearest = np.clip(nearest, 0.0, spec.max_distance_m)
    c = np.asarray(spec.centres_m)[:, None, None]
    feats = [np.ones(occupied.shape)[None]]
    for d in (*dist4, nearest):
        feats.append(np.exp(-0.5 * ((d[None] - c) / spec.width_m) ** 2))
    g = np.asarray(spec.goal_centres_m)[:, None, None]
    if goal is not None and np.any(goal):
        dist, (gi, gj) = ndimage.distance_transform_edt(~goal, return_indices=True)
        ii, jj = np.indices(goal.shape)
        dx, dy = gj - jj, gi - ii
        norm = np.maximum(np.hypot(dx, dy), 1e-9)
        rbf = np.exp(-0.5 * ((dist[None] * resolution_m - g) / (0.5 * g)) ** 2)
        feats += [rbf * (dx / norm)[None], rbf * (dy / norm)[None]]
    else:
        feats += [np.zeros((2 * len(spec.goal_centres_m), *occupied.shape))]
    phi = np.concatenate(feats, axis=0)
    phi[:, occupied] = 0.0
    return phi
