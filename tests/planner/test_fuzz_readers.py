"""Property-based fuzzing of the map readers and the profile loader.

Any input must give either a valid object or the one-line input error the CLI prints, never
another exception. Inputs are generated images in every mode Pillow writes, shipped or freshly
written files after random byte edits, and documents (a map's YAML, a profile's members) with
values replaced, removed or added.
"""

from __future__ import annotations

import copy
import io
import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import event, given, reject, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as npst
from PIL import Image

from hfnav.planner.grid import OccupancyGrid, load_epic_png, read_ros_map
from hfnav.planner.profile import KINDS, GridFingerprint, Profile, ProfileError, load_profile, save_profile
from hfnav.planner.transfer import FeatureModel
from hfnav.planner.travel import TravelCells, TravelModel, TravelSpec
from tests.conftest import SCENARIOS, mutated_bytes, one_line_error_naming_a_file

# About 8 s each: in `make test` (and CI), not in the quick developer loop of `make test-fast`.
pytestmark = pytest.mark.slow

# -- map images and ROS maps ---------------------------------------------------------------------

SHAPES = st.tuples(st.integers(1, 24), st.integers(1, 24))
MODES = {
    "L": np.uint8, "1": bool, "I;16": np.uint16, "I": np.int32, "F": np.float32,
    "RGB": np.uint8, "RGBA": np.uint8, "LA": np.uint8, "P": np.uint8,
}  # fmt: skip
FORMATS = ("PNG", "PPM", "BMP", "TIFF", "GIF")


@st.composite
def encoded_image(draw) -> bytes:
    """An image of any mode in any format Pillow can write it in, as file bytes."""
    mode = draw(st.sampled_from(sorted(MODES)))
    h, w = draw(SHAPES)
    shape = (h, w, {"RGB": 3, "RGBA": 4, "LA": 2}.get(mode, 1))
    pixels = draw(npst.arrays(MODES[mode], shape, elements={"allow_nan": True} if mode == "F" else None))
    pixels = pixels[..., 0] if shape[2] == 1 else pixels
    img = Image.fromarray(pixels.astype(np.uint8) if mode == "P" else pixels)
    img = img.convert("P") if mode == "P" else img
    buf = io.BytesIO()
    try:
        img.save(buf, format=draw(st.sampled_from(FORMATS)))
    except (OSError, ValueError, KeyError, TypeError):
        reject()  # a mode this format cannot hold
    return buf.getvalue()


def _small_pgm() -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.array([[0, 254, 255, 205], [254, 254, 0, 100], [255, 0, 254, 254]], np.uint8)).save(
        buf, format="PPM"
    )
    return buf.getvalue()


IMAGE_BASES = {
    "shipped.pgm": (SCENARIOS / "maps" / "nav2" / "tb3_sandbox.pgm").read_bytes(),
    "small.pgm": _small_pgm(),
    "epic.png": (SCENARIOS / "maps" / "epic" / "umass.png").read_bytes(),
}
ROS_YAML = {
    "image": "map.pgm", "resolution": 0.05, "origin": [-1.0, -2.5, 0.0], "negate": 0,
    "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary",
}  # fmt: skip
YAML_VALUES = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(2**70), 2**70),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=10),
        st.sampled_from(
            [10**400, -(10**400), "", ".", "/", "map.pgm", "../map.pgm", "missing.png", "x" * 300, "a\x00b", "0.1"]
        ),
    ),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(sorted(ROS_YAML)), inner, max_size=3),
    max_leaves=6,
)


def _check_map(check):
    try:
        check()
        event("read")
    except Exception as exc:  # the property is which exceptions escape
        if not one_line_error_naming_a_file(exc):
            raise
        event(f"refused: {type(exc).__name__}")


def _check_images(tmp_path: Path, data: bytes) -> None:
    """``data`` as an epic map and as the image of a ROS map: both read it alike or refuse it."""
    (tmp_path / "map.pgm").write_bytes(data)
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(ROS_YAML))

    def epic():
        grid, goal = load_epic_png(tmp_path / "map.pgm", resolution_m=0.5)
        assert grid.occupied.dtype == bool and goal.shape == grid.shape and not (goal & grid.occupied).any()

    def ros():
        ros = read_ros_map(tmp_path / "map.yaml")
        assert ((ros.occupancy >= 0) & (ros.occupancy <= 1)).all()
        assert (ros.occupied | ros.free | ros.unknown).all() and ros.grid().shape == ros.occupancy.shape

    _check_map(epic)
    _check_map(ros)


@given(data=encoded_image())
@settings(max_examples=400)
def test_any_image_reads_as_a_map_or_is_refused_in_one_line(tmp_path, data):
    _check_images(tmp_path, data)


@given(data=st.data())
@settings(max_examples=400)
def test_a_map_image_with_byte_edits_reads_or_is_refused_in_one_line(tmp_path, data):
    base = data.draw(st.sampled_from(sorted(IMAGE_BASES)))
    _check_images(tmp_path, data.draw(mutated_bytes(IMAGE_BASES[base])))


@pytest.mark.parametrize("edit", ["values", "bytes"])
@given(data=st.data())
@settings(max_examples=400)
def test_any_ros_map_yaml_reads_or_is_refused_in_one_line(tmp_path, edit, data):
    (tmp_path / "map.pgm").write_bytes(IMAGE_BASES["small.pgm"])
    doc = copy.deepcopy(ROS_YAML)
    if edit == "values":
        for _ in range(data.draw(st.integers(1, 3))):
            key = data.draw(st.sampled_from([*sorted(ROS_YAML), "extra"]))
            if data.draw(st.booleans()):
                doc[key] = data.draw(YAML_VALUES)
            else:
                doc.pop(key, None)
        text = yaml.safe_dump(doc).encode()
    else:
        text = data.draw(mutated_bytes(yaml.safe_dump(doc).encode()))
    (tmp_path / "map.yaml").write_bytes(text)

    def ros():
        ros = read_ros_map(tmp_path / "map.yaml")
        assert ros.resolution_m > 0 and math.isfinite(ros.resolution_m) and np.isfinite(ros.origin_xy_m).all()
        assert 0 <= ros.free_thresh <= ros.occupied_thresh <= 1 and ros.occupancy.shape == (3, 4)

    _check_map(ros)


# -- profiles ------------------------------------------------------------------------------------


def _grid() -> tuple[OccupancyGrid, np.ndarray]:
    occ = np.zeros((10, 12), bool)
    occ[0], occ[-1], occ[:, 0], occ[:, -1] = True, True, True, True
    occ[4:7, 5] = True
    goal = np.zeros_like(occ)
    goal[5, 9] = True
    return OccupancyGrid(occ, 0.2, (1.0, -2.0)), goal


GRID, GOAL = _grid()


def _base_profiles() -> dict[str, dict[str, np.ndarray]]:
    """Each kind's profile on GRID, and a version 1 file, as the arrays ``save_profile`` writes."""
    rng = np.random.default_rng(7)
    spec = TravelSpec()
    model = TravelModel(rng.normal(size=spec.n_even), rng.normal(size=spec.n_odd), rng.normal(size=spec.n_even))
    data = {
        "features": model.to_arrays(),
        "cells": TravelCells(model, rng.normal(size=(2, *GRID.shape))).to_arrays(),
        "cells-axis": {"params": rng.normal(size=(3, *GRID.shape))},
        "features-axis": FeatureModel(rng.normal(size=(3, 39))).to_arrays(),
    }
    out = {}
    with tempfile.TemporaryDirectory() as folder:
        for kind in KINDS:
            path = save_profile(
                Path(folder) / "p.npz", Profile(kind, GridFingerprint.of(GRID), data[kind], {"seed": 7})
            )
            with np.load(path) as z:
                out[kind] = {k: z[k] for k in z.files}
    out["v1"] = {
        "format": np.array("hfnav-profile"), "kind": np.array("cells"), "shape": np.array(GRID.shape),
        "resolution_m": np.array(0.2), "origin_xy_m": np.array([1.0, -2.0]), "provenance": np.array("{}"),
        "params": rng.normal(size=(3, *GRID.shape)),
    }  # fmt: skip
    return out


PROFILES = _base_profiles()
MEMBER_NAMES = sorted({k for p in PROFILES.values() for k in p} | {"data_extra", "version"})
MEMBER_ARRAYS = st.one_of(
    npst.arrays(
        st.sampled_from([np.float64, np.float32, np.int64, np.int8, np.uint8, np.bool_, np.complex128]),
        npst.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5),
        elements=None,
    ),
    npst.arrays(np.dtype("U6"), npst.array_shapes(min_dims=0, max_dims=1, max_side=3)),
    st.sampled_from(
        [
            np.array("hfnav-profile"), np.array("cells"), np.array("features"), np.array(2), np.array(99),
            np.array([1e300, -1e300]), np.array([np.nan]), np.array([10**6, 10**6]), np.array(b"bytes"),
            np.array("{not json"), np.array(np.datetime64("2026-01-01")), np.zeros((3, 10, 12)),
            np.zeros((2, 10, 12)), np.array([0, 5]), np.array([2.0, 3.0, 4.0]),
        ]
    ),
)  # fmt: skip


def _check_profile(path: Path) -> None:
    try:
        profile = load_profile(path)
    except Exception as exc:  # the property is which exceptions escape
        if not one_line_error_naming_a_file(exc):
            raise
        event(f"refused: {type(exc).__name__}")
        return
    assert profile.kind in KINDS
    try:
        params = profile.params_for(GRID, GOAL, source=str(path))
    except ProfileError as exc:
        assert one_line_error_naming_a_file(exc), exc
        event("loaded, refused for this grid")
        return
    assert params.shape == (3, *GRID.shape) and np.isfinite(params).all()
    event("loaded and applied")


@given(data=st.data())
@settings(max_examples=400)
def test_a_profile_with_edited_members_loads_or_is_refused_in_one_line(tmp_path, data):
    members = copy.deepcopy(PROFILES[data.draw(st.sampled_from(sorted(PROFILES)))])
    for _ in range(data.draw(st.integers(1, 3))):
        name = data.draw(st.sampled_from(MEMBER_NAMES))
        op = data.draw(st.sampled_from(("replace", "remove", "scale")))
        if op == "replace":
            members[name] = data.draw(MEMBER_ARRAYS)
        elif op == "remove":
            members.pop(name, None)
        elif name in members and members[name].dtype.kind in "if":
            members[name] = members[name] * data.draw(st.sampled_from((-1.0, 0.0, 1e-300, 1e6, 1e300, math.nan)))
    path = tmp_path / "p.npz"
    with open(path, "wb") as fh:
        (np.savez_compressed if data.draw(st.booleans()) else np.savez)(fh, **members)
    _check_profile(path)


@given(data=st.data())
@settings(max_examples=400)
def test_a_profile_with_byte_edits_loads_or_is_refused_in_one_line(tmp_path, data):
    members = PROFILES[data.draw(st.sampled_from(sorted(PROFILES)))]
    buf = io.BytesIO()
    (np.savez_compressed if data.draw(st.booleans()) else np.savez)(buf, **members)
    path = tmp_path / "p.npz"
    path.write_bytes(data.draw(mutated_bytes(buf.getvalue(), max_edits=3)))
    _check_profile(path)


def test_every_base_profile_gives_finite_parameters(tmp_path):
    """The fuzzers start from valid files: each base loads and drives the grid."""
    for name, members in PROFILES.items():
        path = tmp_path / f"{name}.npz"
        np.savez(path, **members)
        params = load_profile(path).params_for(GRID, GOAL)
        assert params.shape == (3, *GRID.shape) and np.isfinite(params).all() and np.abs(params).max() > 0, name


def test_numbers_are_read_as_people_write_them_and_nothing_else():
    from hfnav.planner.files import parse_number

    for text, value in (("1", 1.0), ("-2.5", -2.5), (".5", 0.5), ("1.", 1.0), ("1e-3", 1e-3), (" 3 ", 3.0)):
        assert parse_number(text) == value
    assert math.isinf(parse_number("-inf")) and math.isnan(parse_number("NaN"))
    for text in ("2_5", "1_000", "\uff12", "0x10", "", "1e", "--1", "1 2", "\u0661"):  # float() takes the first three
        with pytest.raises(ValueError):
            parse_number(text)
