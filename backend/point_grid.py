"""Exact nearest neighbours in a planar point set, by a uniform grid of buckets (compiled).

Scan-to-map asks, every frame, for the nearest map point of a few hundred scan points (within
the correspondence distance) and the 6 nearest of a few hundred map points (their normals), on
a map that changed since the last frame. A KD-tree had to be rebuilt for that every frame; the
buckets are built in one counting sort and each query reads the few buckets around it. The
answer is the KD-tree's (the same squared distances, nearest first), up to the order of points
at exactly equal distances.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


class PointGrid:
    """``points (N, 2)`` in square buckets of side ``cell`` (m)."""

    def __init__(self, points: np.ndarray, cell: float) -> None:
        if cell <= 0:
            raise ValueError(f"cell must be positive, got {cell}")
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.cell = float(cell)
        if len(self.points):
            self._grid = _build(self.points, self.cell)
        else:
            self._grid = (0.0, 0.0, 0, 0, np.zeros(1, np.int64), np.zeros(0, np.int64))

    def nearest(self, queries: np.ndarray, bound: float) -> np.ndarray:
        """(P,) index of each query's nearest point closer than ``bound`` (m), -1 where none is."""
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 2)
        if not len(self.points):
            return np.full(len(q), -1, np.int64)
        return _nearest(self.points, *self._grid, self.cell, q, float(bound))

    def knn(self, queries: np.ndarray, k: int) -> np.ndarray:
        """(P, k) indices of each query's ``k`` nearest points, nearest first."""
        if not 1 <= k <= len(self.points):
            raise ValueError(f"k must be in 1..{len(self.points)} (the points), got {k}")
        q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 2)
        return _knn(self.points, *self._grid, self.cell, q, int(k))


@njit(cache=True)
def _build(points, cell):  # pragma: no cover - compiled
    """Bucket (ix, iy) of each point from the lower-left corner, and the points of bucket
    ``ix * ny + iy`` as ``order[start[b]:start[b + 1]]`` (a counting sort)."""
    n = len(points)
    x0, y0 = points[:, 0].min(), points[:, 1].min()
    bucket = np.empty(n, np.int64)
    nx = ny = 0
    ix = np.empty(n, np.int64)
    iy = np.empty(n, np.int64)
    for i in range(n):
        ix[i] = int(math.floor((points[i, 0] - x0) / cell))
        iy[i] = int(math.floor((points[i, 1] - y0) / cell))
        nx, ny = max(nx, ix[i] + 1), max(ny, iy[i] + 1)
    start = np.zeros(nx * ny + 1, np.int64)
    for i in range(n):
        bucket[i] = ix[i] * ny + iy[i]
        start[bucket[i] + 1] += 1
    for b in range(nx * ny):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        order[fill[bucket[i]]] = i
        fill[bucket[i]] += 1
    return x0, y0, nx, ny, start, order


@njit(cache=True)
def _nearest(points, x0, y0, nx, ny, start, order, cell, queries, bound):  # pragma: no cover
    """The nearest point within ``bound`` of each query, -1 where none is. Ties at exactly the
    same distance go to the point first in bucket order (bucket ``ix * ny + iy``, then the
    points' own order), as a scan of the buckets in that order finds it. The query's own
    bucket is read first, and a bucket farther than the best distance so far is skipped."""
    out = np.full(len(queries), -1, np.int64)
    reach = int(math.ceil(bound / cell))
    margin = 1e-6 * cell  # a bucket's points lie inside its square up to rounding
    for j in range(len(queries)):
        qx, qy = queries[j, 0], queries[j, 1]
        cx = int(math.floor((qx - x0) / cell))
        cy = int(math.floor((qy - y0) / cell))
        best, best_s = bound * bound, -1
        lo_x, hi_x = max(cx - reach, 0), min(cx + reach, nx - 1)
        lo_y, hi_y = max(cy - reach, 0), min(cy + reach, ny - 1)
        if lo_x > hi_x or lo_y > hi_y:  # farther than bound from every bucket
            continue
        own = lo_x <= cx <= hi_x and lo_y <= cy <= hi_y
        for n in range(-1 if own else 0, (hi_x - lo_x + 1) * (hi_y - lo_y + 1)):
            if n < 0:
                gx, gy = cx, cy
            else:
                gx, gy = lo_x + n // (hi_y - lo_y + 1), lo_y + n % (hi_y - lo_y + 1)
                if own and gx == cx and gy == cy:
                    continue
                ex = max(x0 + gx * cell - qx, qx - x0 - (gx + 1) * cell, 0.0)
                ey = max(y0 + gy * cell - qy, qy - y0 - (gy + 1) * cell, 0.0)
                ex, ey = max(ex - margin, 0.0), max(ey - margin, 0.0)
                if ex * ex + ey * ey > best:
                    continue
            b = gx * ny + gy
            for s in range(start[b], start[b + 1]):
                i = order[s]
                dx, dy = points[i, 0] - qx, points[i, 1] - qy
                d = dx * dx + dy * dy
                if d < best or (d == best and 0 <= best_s and s < best_s):
                    best, best_s, out[j] = d, s, i
    return out


@njit(cache=True)
def _knn(points, x0, y0, nx, ny, start, order, cell, queries, k):  # pragma: no cover
    out = np.empty((len(queries), k), np.int64)
    best = np.empty(k)
    for j in range(len(queries)):
        qx, qy = queries[j, 0], queries[j, 1]
        cx = int(math.floor((qx - x0) / cell))
        cy = int(math.floor((qy - y0) / cell))
        found = 0
        r = 0
        while True:  # ring r: the buckets r steps (Chebyshev) from the query's
            for gx in range(max(cx - r, 0), min(cx + r, nx - 1) + 1):
                for gy in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
                    if max(abs(gx - cx), abs(gy - cy)) != r:
                        continue
                    b = gx * ny + gy
                    for s in range(start[b], start[b + 1]):
                        i = order[s]
                        dx, dy = points[i, 0] - qx, points[i, 1] - qy
                        d = dx * dx + dy * dy
                        if found == k and d >= best[k - 1]:
                            continue
                        p = min(found, k - 1)  # insertion, after any equal distance
                        while p > 0 and best[p - 1] > d:
                            best[p], out[j, p] = best[p - 1], out[j, p - 1]
                            p -= 1
                        best[p], out[j, p] = d, i
                        found = min(found + 1, k)
            # every point not seen yet is at least r cells away
            everything = cx - r <= 0 and cy - r <= 0 and cx + r >= nx - 1 and cy + r >= ny - 1
            if everything or (found == k and best[k - 1] <= (r * cell) ** 2):
                break
            r += 1
    return out
