import numpy as np
import pytest
from scipy import ndimage

from hfnav.planner.grid import MapFormatError, OccupancyGrid, load_epic_png, load_ros_map, save_ros_map
from tests.conftest import EPIC


def test_ij_xy_round_trip_and_convention():
    grid = OccupancyGrid(np.zeros((4, 6), bool), 0.5, (-1.0, 2.0))
    # Cell (row 0, col 0) is centred half a cell from the origin corner; rows grow with y.
    np.testing.assert_allclose(grid.ij_to_xy_m(np.array([0, 0])), [-0.75, 2.25])
    np.testing.assert_allclose(grid.ij_to_xy_m(np.array([3, 5])), [1.75, 3.75])
    ij = np.stack(np.indices((4, 6)), axis=-1).reshape(-1, 2)
    np.testing.assert_array_equal(grid.xy_m_to_ij(grid.ij_to_xy_m(ij)), ij)
    assert not grid.contains_ij(grid.xy_m_to_ij(np.array([-1.01, 2.1])))


def test_inflation_is_euclidean_not_square(rng):
    occ = np.zeros((41, 41), bool)
    occ[20, 20] = True
    grid = OccupancyGrid(occ, 0.1)
    inflated = grid.inflate(0.5, border_is_obstacle=False).occupied
    ii, jj = np.indices(occ.shape)
    # Distance from a cell centre to the obstacle cell's edge: centre distance minus half a cell.
    expected = (np.hypot(ii - 20, jj - 20) - 0.5) * 0.1 <= 0.5 + 1e-12
    np.testing.assert_array_equal(inflated, expected)
    assert not inflated[20 + 4, 20 + 4]  # a square kernel would block this diagonal cell


def test_inflation_matches_brute_force_on_random_maps(rng):
    for _ in range(10):
        occ = rng.random((25, 30)) < 0.05
        grid = OccupancyGrid(occ, 0.2)
        r = float(rng.uniform(0.1, 1.0))
        got = grid.inflate(r, border_is_obstacle=False).occupied
        dist = ndimage.distance_transform_edt(~occ)
        np.testing.assert_array_equal(got, occ | ((dist - 0.5) * 0.2 <= r))


def test_ros_map_round_trip_is_lossless(tmp_path, rng):
    for fmt in ("pgm", "png"):
        occ = rng.random((37, 53)) < 0.3
        grid = OccupancyGrid(occ, 0.05, (-1.25, 3.5))
        save_ros_map(grid, tmp_path / f"m_{fmt}.yaml", tmp_path / f"m_{fmt}.{fmt}")
        back = load_ros_map(tmp_path / f"m_{fmt}.yaml")
        np.testing.assert_array_equal(back.occupied, occ)
        assert back.resolution_m == 0.05
        assert back.origin_xy_m == (-1.25, 3.5)
        save_ros_map(back, tmp_path / f"again_{fmt}.yaml", tmp_path / f"again_{fmt}.{fmt}")
        assert (tmp_path / f"again_{fmt}.yaml").read_text().replace("again", "m") == (
            tmp_path / f"m_{fmt}.yaml"
        ).read_text()
    # Written under temporary names, the YAML still names the final image.
    save_ros_map(grid, tmp_path / ".t.yaml.tmp", tmp_path / ".t.pgm.tmp", image_name="t.pgm")
    assert "image: t.pgm\n" in (tmp_path / ".t.yaml.tmp").read_text()


def test_ros_map_flips_image_rows(tmp_path):
    from PIL import Image

    img = np.full((3, 4), 254, np.uint8)
    img[0, 0] = 0  # top-left pixel: the last grid row
    Image.fromarray(img).save(tmp_path / "m.pgm")
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: 1.0\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    grid = load_ros_map(tmp_path / "m.yaml")
    assert grid.occupied[2, 0] and grid.occupied.sum() == 1


def test_ros_map_errors_name_the_file(tmp_path):
    (tmp_path / "m.yaml").write_text("image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapFormatError, match=r"m\.yaml.*missing\.pgm"):
        load_ros_map(tmp_path / "m.yaml")
    (tmp_path / "bad.yaml").write_text("image: m.pgm\nresolution: -1\norigin: [0, 0, 0]\n")
    with pytest.raises(MapFormatError, match="resolution"):
        load_ros_map(tmp_path / "bad.yaml")
    with pytest.raises(MapFormatError, match="not found"):
        load_ros_map(tmp_path / "nope.yaml")


def test_epic_png_encoding():
    grid, goal = load_epic_png(EPIC / "umass.png")
    assert grid.shape == (700, 218)
    assert goal.any() and not (goal & grid.occupied).any()
    from PIL import Image

    raw = np.asarray(Image.open(EPIC / "umass.png").convert("L"))[::-1]
    np.testing.assert_array_equal(grid.occupied, raw == 0)
    np.testing.assert_array_equal(goal, raw == 255)
