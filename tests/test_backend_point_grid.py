"""The bucket grid's nearest neighbours are the KD-tree's: the same indices, nearest first."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from backend.point_grid import PointGrid


@pytest.mark.parametrize("cell", [0.05, 0.5, 3.0])
def test_nearest_and_knn_are_the_kd_trees(cell):
    rng = np.random.default_rng(3)
    walls = np.r_[  # two walls and clutter, as a local map looks
        np.c_[rng.uniform(-6, 6, 800), rng.normal(2.0, 0.02, 800)],
        np.c_[rng.normal(-3.0, 0.02, 500), rng.uniform(-4, 4, 500)],
        rng.uniform(-7, 7, (200, 2)),
    ]
    queries = rng.uniform(-8, 8, (400, 2))  # some beyond the points' extent
    grid, tree = PointGrid(walls, cell), cKDTree(walls)
    dist, idx = tree.query(queries, k=1, distance_upper_bound=0.5)
    near = grid.nearest(queries, 0.5)
    assert np.array_equal(near, np.where(np.isfinite(dist), idx, -1))
    assert (near == -1).any() and (near >= 0).any()
    for k in (1, 6, 40):
        for q in (walls[:300], queries):
            assert np.array_equal(grid.knn(q, k), tree.query(q, k=k)[1].reshape(len(q), k))


def test_small_and_empty_sets():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0]])
    grid = PointGrid(pts, 0.5)
    assert grid.knn(np.array([[0.9, 0.1]]), 3).tolist() == [[1, 0, 2]]
    assert grid.nearest(np.array([[0.9, 0.1], [5.0, 5.0]]), 0.5).tolist() == [1, -1]
    assert PointGrid(np.zeros((0, 2)), 0.5).nearest(np.zeros((2, 2)), 1.0).tolist() == [-1, -1]
    with pytest.raises(ValueError, match="k must be in 1..3"):
        grid.knn(pts, 4)
    with pytest.raises(ValueError, match="cell must be positive"):
        PointGrid(pts, 0.0)


def test_nearest_ties_go_to_the_first_point_in_bucket_order():
    """Points on a 0.25 m lattice (each twice; exact binary fractions), queries on the edges of
    0.375 m buckets halfway between two lattice columns or rows: points at exactly the same
    distance in two buckets. The answer is the one a scan of the buckets in order finds first
    (bucket ix * ny + iy, then the points' own order), whichever bucket the search reads first;
    none at the bound."""
    nodes = np.stack(np.meshgrid(np.arange(25), np.arange(17)), -1).reshape(-1, 2) * 0.25
    points = np.tile(nodes, (2, 1))[np.random.default_rng(4).permutation(2 * len(nodes))]
    cell, bound = 0.375, 0.2
    across, up = np.arange(8) * 0.75 + 0.375, np.arange(5) * 0.75 + 0.375  # bucket edges
    queries = np.r_[
        np.stack(np.meshgrid(across, np.arange(0, 17, 3) * 0.25), -1).reshape(
            -1, 2
        ),  # between columns
        np.stack(np.meshgrid(np.arange(0, 25, 2) * 0.25, up), -1).reshape(-1, 2),  # between rows
        np.stack(np.meshgrid(across, up), -1).reshape(-1, 2),  # between both
        [[9.0, 9.0]],  # beyond the lattice
    ]
    cx = np.floor(points[:, 0] / cell).astype(int)  # the lattice starts at (0, 0)
    cy = np.floor(points[:, 1] / cell).astype(int)
    bucket = cx * (cy.max() + 1) + cy
    position = np.empty(len(points), int)
    position[np.lexsort((np.arange(len(points)), bucket))] = np.arange(len(points))
    d = ((queries[:, None] - points[None]) ** 2).sum(-1)
    expected, split = [], 0
    for row in d:
        near = np.flatnonzero((row == row.min()) & (row < bound**2))
        expected.append(near[np.argmin(position[near])] if len(near) else -1)
        split += len(set(bucket[near])) > 1
    assert np.array_equal(PointGrid(points, cell).nearest(queries, bound), expected)
    assert expected.count(-1) == 1 and split > 50  # ties across buckets, one query out
