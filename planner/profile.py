"""Preference profiles: learned parameters with their grid and provenance, in one ``.npz``.

Layout of the file (all arrays; text fields are 0-d unicode arrays):

``format``         ``"hfnav-profile"``; ``version`` 1
``kind``           ``"cells"`` (per-cell parameters) or ``"features"`` (a transferable model)
``params``         float64 (3, rows, cols): ``t0, t1, t2`` per cell (``kind == "cells"``)
``shape``          int64 (2,): ``rows, cols`` of the grid the profile was learned on
``resolution_m``   float64 ()
``origin_xy_m``    float64 (2,)
``provenance``     JSON text: scenario, demonstrations, settings, final error, ...
plus, for ``kind == "features"``, the model's arrays under ``model_*`` keys.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Profile", "ProfileError", "load_profile", "save_profile"]

FORMAT = "hfnav-profile"
VERSION = 1


class ProfileError(ValueError):
    """A profile file is missing, malformed, or made for another grid."""


@dataclass(frozen=True)
class Profile:
    """A preference profile.

    Attributes
    ----------
    kind : {"cells", "features"}
    shape : tuple of int
        ``(rows, cols)`` of the grid it was learned on.
    resolution_m : float
    origin_xy_m : tuple of float
    params : ndarray, shape (3, rows, cols), or None for feature models
    model : dict of str -> ndarray
        Arrays of a feature model (empty for ``cells``).
    provenance : dict
    """

    kind: str
    shape: tuple[int, int]
    resolution_m: float
    origin_xy_m: tuple[float, float]
    params: np.ndarray | None = None
    model: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    def params_for(
        self, occupied: np.ndarray, goal: np.ndarray, resolution_m: float, source: str = "profile"
    ) -> np.ndarray:
        """The field parameters (3, rows, cols) this profile gives a C-space grid with its goals.

        A ``cells`` profile is checked against the grid it was made for; a ``features`` profile
        evaluates its model on any grid.
        """
        if self.kind == "features":
            from hfnav.planner.transfer import FeatureModel

            try:
                model = FeatureModel.from_arrays(self.model)
            except (KeyError, ValueError) as exc:
                raise ProfileError(f"{source}: bad feature model ({exc})") from None
            return model.params(occupied, resolution_m, goal)
        shape = occupied.shape
        if tuple(shape) != tuple(self.shape):
            raise ProfileError(
                f"{source}: profile was made for a {self.shape[0]}x{self.shape[1]} grid, "
                f"this grid is {shape[0]}x{shape[1]}"
            )
        return self.params


def save_profile(path: str | os.PathLike, profile: Profile) -> Path:
    """Write ``profile`` to ``path`` (a ``.npz``; the commands pass a temporary path of their
    output set, renamed into place when all their outputs are complete)."""
    path = Path(path)
    arrays = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION),
        "kind": np.array(profile.kind),
        "shape": np.array(profile.shape, dtype=np.int64),
        "resolution_m": np.array(float(profile.resolution_m)),
        "origin_xy_m": np.array(profile.origin_xy_m, dtype=float),
        "provenance": np.array(json.dumps(profile.provenance, default=_json_default)),
    }
    if profile.params is not None:
        arrays["params"] = np.asarray(profile.params, dtype=float)
    for key, value in profile.model.items():
        arrays[f"model_{key}"] = np.asarray(value)
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return path


def load_profile(path: str | os.PathLike) -> Profile:
    """Read a profile written by :func:`save_profile`."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data.get("format", "")) != FORMAT:
                raise ProfileError(f"{path}: not an hfnav profile")
            kind = str(data["kind"])
            shape = tuple(int(v) for v in data["shape"])
            params = np.array(data["params"]) if "params" in data else None
            model = {k[len("model_") :]: np.array(data[k]) for k in data.files if k.startswith("model_")}
            prof = Profile(
                kind=kind,
                shape=shape,
                resolution_m=float(data["resolution_m"]),
                origin_xy_m=tuple(float(v) for v in data["origin_xy_m"]),
                params=params,
                model=model,
                provenance=json.loads(str(data["provenance"])),
            )
    except FileNotFoundError:
        raise ProfileError(f"{path}: profile not found") from None
    except (OSError, ValueError, KeyError) as exc:
        if isinstance(exc, ProfileError):
            raise
        raise ProfileError(f"{path}: cannot read profile ({exc})") from None
    if prof.kind == "cells":
        if params is None or params.shape != (3, *shape) or not np.isfinite(params).all():
            raise ProfileError(f"{path}: params must be finite with shape (3, {shape[0]}, {shape[1]})")
    elif prof.kind != "features":
        raise ProfileError(f"{path}: unknown profile kind '{kind}'")
    return prof


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")
