"""Distances between paths."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["hausdorff", "mean_deviation", "polyline_samples"]


def polyline_samples(xy: np.ndarray, spacing: float) -> np.ndarray:
    """Points along a polyline (n, 2), at most ``spacing`` apart, ends included."""
    xy = np.asarray(xy, dtype=float)
    if len(xy) < 2:
        return xy.reshape(-1, 2)
    out = [xy[:1]]
    for a, b in zip(xy[:-1], xy[1:], strict=True):
        n = max(int(np.ceil(np.hypot(*(b - a)) / spacing)), 1)
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.concatenate(out)


def _directed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return cKDTree(b).query(a)[0]


def hausdorff(a: np.ndarray, b: np.ndarray, *, spacing: float) -> float:
    """Symmetric Hausdorff distance between two polylines (n, 2) and (m, 2).

    Both are resampled every ``spacing`` (same unit as the points), so the result is exact
    to within ``spacing / 2``.
    """
    pa, pb = polyline_samples(a, spacing), polyline_samples(b, spacing)
    return float(max(_directed(pa, pb).max(), _directed(pb, pa).max()))


def mean_deviation(path: np.ndarray, reference: np.ndarray, *, spacing: float) -> float:
    """Mean distance from points along ``path`` to the polyline ``reference``."""
    return float(_directed(polyline_samples(path, spacing), polyline_samples(reference, spacing)).mean())
