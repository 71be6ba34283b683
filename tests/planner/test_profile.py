"""Profiles: every kind round-trips, per-cell ones refuse other grids, malformed files are refused early."""

import io
import json
import zipfile

import numpy as np
import pytest

from hfnav.planner.features import FeatureSpec
from hfnav.planner.grid import OccupancyGrid
from hfnav.planner.profile import GridFingerprint, Profile, ProfileError, load_profile, save_profile
from hfnav.planner.transfer import FeatureModel
from hfnav.planner.travel import TravelCells, TravelModel, TravelSpec


def _grid(rng, shape=(12, 17), res=0.1, origin=(1.0, -2.0)):
    occ = rng.random(shape) < 0.2
    occ[6, 3] = False
    return OccupancyGrid(occ, res, origin)


def _profiles(rng, grid):
    spec, fs = TravelSpec(), FeatureSpec()
    model = TravelModel(rng.normal(size=spec.n_even), rng.normal(size=spec.n_odd), rng.normal(size=spec.n_even), spec)
    fp = GridFingerprint.of(grid)
    return [
        Profile("cells", fp, TravelCells(model, rng.normal(size=(2, *grid.shape))).to_arrays(), {"note": "c"}),
        Profile(
            "cells",
            fp,
            TravelCells(model, rng.normal(size=(2, *grid.shape)), rng.normal(size=(2, *grid.shape))).to_arrays(),
            {"note": "not handed"},
        ),
        Profile("features", fp, model.to_arrays(), {"note": "f"}),
        Profile("cells-axis", fp, {"params": rng.normal(size=(3, *grid.shape))}, {"note": "a"}),
        Profile("features-axis", fp, FeatureModel(rng.normal(size=(3, fs.n_features)), fs).to_arrays(), {}),
    ]


def test_every_kind_round_trips_and_gives_the_same_field_parameters(tmp_path, rng):
    grid = _grid(rng)
    goal = np.zeros(grid.shape, bool)
    goal[6, 3] = True
    for prof in _profiles(rng, grid):
        save_profile(tmp_path / "p.npz", prof)
        back = load_profile(tmp_path / "p.npz")
        assert back.kind == prof.kind and back.grid == prof.grid and back.provenance == prof.provenance
        np.testing.assert_array_equal(back.params_for(grid, goal), prof.params_for(grid, goal))


def test_a_per_cell_profile_refuses_another_grid_naming_the_difference(tmp_path, rng):
    grid = _grid(rng)
    goal = np.zeros(grid.shape, bool)
    goal[6, 3] = True
    for prof in (p for p in _profiles(rng, grid) if p.kind.startswith("cells")):  # the per-cell kinds
        other = [
            (OccupancyGrid(np.zeros((13, 17), bool), 0.1, (1.0, -2.0)), "13x17"),
            (OccupancyGrid(grid.occupied, 0.2, (1.0, -2.0)), "0.2 m cells"),
            (OccupancyGrid(grid.occupied, 0.1, (0.0, -2.0)), "origin"),
            (
                grid.with_occupied(~grid.occupied | (np.arange(grid.occupied.size).reshape(grid.shape) == 102)),
                "another occupancy",
            ),
        ]
        for g, needle in other:
            g_goal = np.zeros(g.shape, bool)
            g_goal[6, 3] = True
            g = g.with_occupied(g.occupied & ~g_goal)
            with pytest.raises(ProfileError, match=needle):
                prof.params_for(g, g_goal, source="p.npz")


def _npz(tmp_path, **arrays):
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path = tmp_path / "x.npz"
    path.write_bytes(buf.getvalue())
    return path


HEADER = {
    "format": np.array("hfnav-profile"), "version": np.array(2), "kind": np.array("cells-axis"),
    "grid_shape": np.array([4, 5]), "grid_resolution_m": np.array(0.1), "grid_origin_xy_m": np.array([0.0, 0.0]),
    "grid_occupancy_sha256": np.array(""), "provenance": np.array(json.dumps({})),
}  # fmt: skip


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        ({"data_params": np.zeros((3, 4, 5))}, None),  # the valid file
        ({}, "needs 'params'"),
        ({"data_params": np.zeros((3, 4, 6))}, "shape (3, 4, 6)"),
        ({"data_params": np.full((3, 4, 5), np.nan)}, "NaN"),
        ({"data_params": np.full((3, 4, 5), 1e300)}, "beyond 1e6"),
        ({"data_params": np.zeros((3, 4, 5)), "grid_shape": np.array(5)}, "grid_shape"),
        ({"data_params": np.zeros((3, 4, 5)), "grid_resolution_m": np.array(-1.0)}, "resolution"),
        ({"data_params": np.zeros((3, 4, 5)), "kind": np.array("bogus")}, "unknown profile kind"),
        ({"data_params": np.zeros((3, 4, 5)), "version": np.array(9)}, "version 9"),
        ({"data_params": np.zeros((3, 4, 5)), "provenance": np.array("{not json")}, "not JSON"),
    ],
)
def test_malformed_profiles_are_refused_with_one_message(tmp_path, change, needle):
    path = _npz(tmp_path, **{**HEADER, **change})
    if needle is None:
        assert load_profile(path).kind == "cells-axis"
        return
    with pytest.raises(ProfileError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        load_profile(path)


@pytest.mark.parametrize(
    ("place", "needle"),
    [
        (np.zeros((2, 4, 5)), None),
        (np.zeros((2, 4, 6)), "'data_place_xy' has shape (2, 4, 6), expected (2, 4, 5)"),
        (np.full((2, 4, 5), 1e7), "'data_place_xy' holds values beyond 1e6"),
    ],
)
def test_a_per_cell_place_vector_is_checked_against_the_grid(tmp_path, place, needle):
    path = _npz(tmp_path, **{**HEADER, "kind": np.array("cells"), "data_residual": np.zeros((2, 4, 5)),
                             "data_place_xy": place})  # fmt: skip
    if needle is None:
        assert load_profile(path).data["place_xy"].shape == (2, 4, 5)
        return
    with pytest.raises(ProfileError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        load_profile(path)


@pytest.mark.slow
def test_a_huge_member_is_refused_from_its_header_before_it_is_read(tmp_path):
    # 9000 x 9000 x 3 zeros compress to a few MB; reading them would take 1.9 GB.
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key, value in {**HEADER, "grid_shape": np.array([9000, 9000])}.items():
            zf.writestr(f"{key}.npy", _npy_bytes(value))
        with zf.open("data_params.npy", "w", force_zip64=True) as fh:
            fh.write(_npy_header((3, 9000, 9000)))
            chunk = bytes(8 * 9000 * 100)
            for _ in range(3 * 90):
                fh.write(chunk)
    assert path.stat().st_size < 5_000_000
    with pytest.raises(ProfileError, match="larger than any profile"):
        load_profile(path)


def _npy_bytes(value) -> bytes:
    buf = io.BytesIO()
    np.save(buf, value)
    return buf.getvalue()


def _npy_header(shape) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buf.getvalue()


@pytest.mark.parametrize("content", [b"", b"not a zip at all", b"PK\x03\x04broken"])
def test_files_that_are_not_profiles(tmp_path, content):
    path = tmp_path / "junk.npz"
    path.write_bytes(content)
    with pytest.raises(ProfileError, match="junk.npz"):
        load_profile(path)


def test_object_arrays_are_refused(tmp_path):
    path = _npz(tmp_path, **{**HEADER, "data_params": np.array([None, 1], dtype=object)})
    with pytest.raises(ProfileError, match="Python objects"):
        load_profile(path)
