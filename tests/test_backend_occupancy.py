"""Occupancy grid: known geometry in, known cells out; the map_server files read back."""

import numpy as np
import pytest
import yaml

from backend.occupancy import GridConfig, OccupancyGrid, read_pgm


def _wall_scan(distance: float, n: int = 181):
    """A scanner at the origin facing a wall x = distance, beams from -60 to 60 deg."""
    angles = np.radians(np.linspace(-60, 60, n))
    return distance / np.cos(angles), angles


def test_wall_cells_occupied_and_space_before_free():
    grid = OccupancyGrid(0.05)
    ranges, angles = _wall_scan(2.0)
    for _ in range(5):  # 5 x l_free = -2: p = 0.12
        grid.integrate(np.zeros(3), ranges, angles, max_range=5.0)
    occ = grid.occupied_points()
    assert len(occ) > 50
    assert np.all(np.abs(occ[:, 0] - 2.0) < 0.05)  # every occupied cell is on the wall
    p = grid.probabilities()
    r, c = grid.cells(np.array([[1.0, 0.0]]))[0]
    assert p[r, c] < 0.2  # free in front of the wall
    r, c = grid.cells(np.array([[2.5, 0.0]]))[0]
    assert p[r, c] == pytest.approx(0.5)  # behind the wall: unknown


def test_pose_and_weights():
    a, b = OccupancyGrid(0.05), OccupancyGrid(0.05)
    ranges, angles = _wall_scan(2.0)
    pose = np.array([1.0, -1.0, np.pi / 2])  # facing +y: the wall becomes y = 1
    a.integrate(pose, ranges, angles, max_range=5.0)
    b.integrate(pose, ranges, angles, weights=np.full_like(ranges, 0.5), max_range=5.0)
    occ = a.occupied_points(0.6)
    assert np.all(np.abs(occ[:, 1] - 1.0) < 0.05)
    assert b.logodds.max() == pytest.approx(0.5 * a.logodds.max(), rel=1e-5)


def test_inf_beams_clear_only_when_asked():
    angles = np.zeros(1)
    a, b = OccupancyGrid(0.05), OccupancyGrid(0.05)
    a.integrate(np.zeros(3), np.array([np.inf]), angles, max_range=3.0)
    b.integrate(np.zeros(3), np.array([np.inf]), angles, max_range=3.0, inf_is_free=True)
    assert not a.logodds.any()
    assert b.logodds.min() < 0 and b.logodds.max() == 0
    xs = b.cell_centres(np.argwhere(b.logodds < 0))[:, 0]
    assert xs.max() == pytest.approx(3.0, abs=0.06)
    b.integrate(
        np.zeros(3), np.array([-np.inf, np.nan]), np.zeros(2), max_range=3.0
    )  # too close / invalid: nothing


def test_fixed_bounds_do_not_grow():
    grid = OccupancyGrid(0.1, bounds=(-1.0, -1.0, 1.0, 1.0))
    grid.integrate(np.zeros(3), np.array([3.0]), np.zeros(1), max_range=5.0)
    assert grid.shape == (20, 20)
    assert grid.logodds[10, 19] < 0  # the ray clears up to the border


def test_grid_grows_to_fit():
    grid = OccupancyGrid(0.05, grow_margin=1.0)
    grid.integrate(np.array([10.0, -7.0, 0.0]), np.array([2.0]), np.zeros(1), max_range=5.0)
    assert len(grid.occupied_points(0.6)) == 1
    assert grid.occupied_points(0.6)[0] == pytest.approx([12.025, -6.975], abs=0.026)


def test_map_server_files(tmp_path):
    grid = OccupancyGrid(0.05)
    ranges, angles = _wall_scan(1.5)
    for _ in range(3):
        grid.integrate(np.array([0.0, 0.3, 0.0]), ranges, angles, max_range=5.0)
    grid.save(tmp_path)
    meta = yaml.safe_load((tmp_path / "map.yaml").read_text())
    assert meta == {
        "image": "map.pgm",
        "resolution": 0.05,
        "origin": [*grid.origin.tolist(), 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        "mode": "trinary",
    }
    img = read_pgm(tmp_path / "map.pgm")
    assert img.shape == grid.shape and set(np.unique(img)) <= {0, 205, 254}
    # map_server convention: pixel (row, col) is at x = origin + col*res, y = origin + (H-1-row)*res
    rows, cols = np.nonzero(img == 0)
    x = meta["origin"][0] + (cols + 0.5) * 0.05
    y = meta["origin"][1] + (img.shape[0] - 1 - rows + 0.5) * 0.05
    assert np.all(np.abs(x - 1.5) < 0.05)
    assert y.max() > 1.5 and y.min() < -0.9  # the wall spans y = 0.3 +- 1.5 tan 60
    back = OccupancyGrid.load(tmp_path / "map.yaml")
    assert np.array_equal(back.trinary(), grid.trinary())
    assert np.allclose(back.origin, grid.origin)


def test_png_with_trajectory(tmp_path):
    from PIL import Image

    grid = OccupancyGrid(0.05)
    grid.integrate(np.zeros(3), *_wall_scan(2.0), max_range=5.0)
    path = grid.save_png(tmp_path / "map.png", {"estimate": np.array([[0, 0, 0], [1, 0.5, 0]])})
    img = np.asarray(Image.open(path))
    assert img.ndim == 3 and (img[..., 0] > 200).any() & (img[..., 1] < 60).any()


def test_free_margin_stops_clearing_short_of_the_hit():
    plain, kept = OccupancyGrid(0.05), OccupancyGrid(0.05)
    plain.integrate(np.zeros(3), np.array([2.0]), np.zeros(1), max_range=5.0)
    kept.integrate(np.zeros(3), np.array([2.0]), np.zeros(1), max_range=5.0, free_margin=0.3)
    x = np.arange(0.025, 2.0, 0.05)
    rc = kept.cells(np.stack([x, np.full_like(x, 0.001)], 1))
    cleared_plain = plain.logodds[rc[:, 0], rc[:, 1]] < 0
    cleared_kept = kept.logodds[rc[:, 0], rc[:, 1]] < 0
    assert cleared_plain.all()  # up to the cell before the hit
    assert cleared_kept[x < 1.7].all() and not cleared_kept[x > 1.7].any()  # 0.3 m short of it
    assert np.allclose(kept.occupied_points(0.6), [[2.025, 0.025]])


def test_the_mappers_grid_needs_two_hits_and_outweighs_overshooting_beams():
    """GridConfig's log-odds (0.5 / -0.1): one hit leaves the cell below occupied, two make it
    occupied; three hits and five beams through it (a blurred wall) keep it occupied, where the
    classical 0.85 / -0.4 clears it (0.85 x 3 - 0.4 x 5 = 0.55: p 0.63 < 0.65)."""
    wall = np.array([[2.025, 0.025]])
    one_beam = (np.array([2.0]), np.zeros(1))
    through = (np.array([3.0]), np.zeros(1))  # overshoots the wall cell at 2.0-2.05 m

    def occupied(grid, hits, crossings):
        for _ in range(hits):
            grid.integrate(np.zeros(3), *one_beam, max_range=5.0)
        for _ in range(crossings):
            grid.integrate(np.zeros(3), *through, max_range=5.0)
        cell = grid.cells(wall)[0]
        return grid.probabilities()[cell[0], cell[1]] >= 0.65

    cfg = GridConfig()
    assert not occupied(cfg.new_grid(), 1, 0)
    assert occupied(cfg.new_grid(), 2, 0)
    assert occupied(cfg.new_grid(), 3, 5)
    assert not occupied(OccupancyGrid(0.05, l_occ=0.85, l_free=-0.4), 3, 5)
