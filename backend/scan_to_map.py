"""Scan-to-map registration: where does this scan sit in the map built so far, and how sure is it?

The map is kiss-icp's voxel hash map of scan end points (planar points, z = 0), bounded to
``radius`` around the robot so the per-frame cost stays flat. kiss-icp's robust point-to-point
ICP finds the pose; a few confidence-weighted point-to-line Gauss-Newton steps then polish it
and give its covariance, ``sigma^2 (J^T W J)^-1``, from the point-to-line Hessian and the
residual spread: a wall constrains the pose across itself, not along itself, and the covariance
says so (a point-to-point Hessian would claim both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from kiss_icp.mapping import VoxelHashMap
from kiss_icp.registration import Registration
from scipy.spatial import cKDTree

from egst_graph import se2


@dataclass(frozen=True)
class Match:
    """One registration: the pose of the scan in the map frame and what it rests on."""

    pose: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3) right-perturbation (Pose2 tangent) covariance
    inliers: int  # points with a map line within the correspondence distance
    inlier_fraction: float
    rms: float  # m, weighted point-to-line residual


def pose_matrix(pose: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform of a planar pose (kiss-icp's pose type)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:2, 3] = pose[:2]
    return t


def matrix_pose(t: np.ndarray) -> np.ndarray:
    return np.array([t[0, 3], t[1, 3], np.arctan2(t[1, 0], t[0, 0])])


def _xyz(points: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.c_[points, np.zeros(len(points))], dtype=np.float64)


class LocalMap:
    """World-frame end points near the robot in a kiss-icp voxel hash map."""

    def __init__(self, voxel_size: float = 0.1, radius: float = 8.0, points_per_voxel: int = 4) -> None:
        self._map = VoxelHashMap(voxel_size=voxel_size, max_distance=radius, max_points_per_voxel=points_per_voxel)
        self._cache: tuple[np.ndarray, cKDTree] | None = None

    def add(self, pose: np.ndarray, local_points: np.ndarray) -> None:
        """Add points seen from ``pose`` and forget those farther than ``radius`` from it."""
        if len(local_points):
            self._map.update(_xyz(local_points), pose_matrix(pose))
            self._cache = None

    def rebuild(self, scans: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Start over from (pose, local points) pairs, e.g. after the graph moved the poses."""
        self._map.clear()
        for pose, pts in scans:
            self.add(pose, pts)
        self._cache = None

    def __len__(self) -> int:
        return len(self.points())

    def points(self) -> np.ndarray:
        return self._tree()[0]

    def _tree(self) -> tuple[np.ndarray, cKDTree]:
        if self._cache is None:
            pts = self._map.point_cloud()[:, :2] if not self._map.empty() else np.zeros((0, 2))
            self._cache = (pts, cKDTree(pts))
        return self._cache

    @property
    def voxel_map(self) -> VoxelHashMap:
        return self._map


class ScanMatcher:
    """kiss-icp alignment followed by a weighted point-to-line polish with covariance."""

    def __init__(self, max_correspondence: float = 0.5, kernel: float = 0.2, neighbours: int = 6,
                 polish_iterations: int = 3, min_points: int = 20, min_sigma: float = 0.02,
                 max_iterations: int = 50) -> None:
        self.max_correspondence = max_correspondence
        self.kernel = kernel
        self.neighbours = neighbours
        self.polish_iterations = polish_iterations
        self.min_points = min_points
        self.min_sigma = min_sigma  # m: a floor on the residual spread, so a perfect fit is not certainty
        self._icp = Registration(max_num_iterations=max_iterations, convergence_criterion=1e-4, max_num_threads=1)

    def register(self, local_points: np.ndarray, weights: np.ndarray, local_map: LocalMap,
                 guess: np.ndarray) -> Match | None:
        """Pose of the scan ``local_points (P, 2)`` in ``local_map``, from ``guess``; None if it cannot tell."""
        map_pts, tree = local_map._tree()
        if len(local_points) < self.min_points or len(map_pts) < self.min_points:
            return None
        t = self._icp.align_points_to_map(_xyz(local_points), local_map.voxel_map, pose_matrix(guess),
                                          self.max_correspondence, self.kernel)
        pose = matrix_pose(t)
        for _ in range(self.polish_iterations):
            system = self._point_to_line(local_points, weights, map_pts, tree, pose)
            if system is None:
                return None
            h, g, *_ = system
            damping = 1e-6 * np.trace(h) * np.eye(3)  # a direction the scan cannot see stays put
            step = np.linalg.solve(h + damping, -g)
            pose = se2.compose(pose, step)
            if np.abs(step).max() < 1e-5:
                break
        system = self._point_to_line(local_points, weights, map_pts, tree, pose)
        if system is None:
            return None
        h, _, sigma2, n_in = system
        cov = sigma2 * np.linalg.inv(h + 1e-9 * np.trace(h) * np.eye(3))
        return Match(pose, 0.5 * (cov + cov.T), n_in, n_in / len(local_points), float(np.sqrt(sigma2)))

    def _point_to_line(self, pts: np.ndarray, w: np.ndarray, map_pts: np.ndarray, tree: cKDTree,
                       pose: np.ndarray):
        """Weighted normal equations of the point-to-line residuals at ``pose``.

        Each scan point is matched to the line fitted (PCA) through its ``neighbours`` nearest map
        points; returns (H, g, sigma^2, inliers) or None when too few points match.
        """
        world = se2.transform_points(pose, pts)
        k = min(self.neighbours, len(map_pts))
        dist, idx = tree.query(world, k=k)
        dist, idx = dist.reshape(len(pts), k), idx.reshape(len(pts), k)
        ok = dist[:, 0] < self.max_correspondence
        if ok.sum() < self.min_points:
            return None
        nb = map_pts[idx[ok]]  # (P, k, 2)
        centre = nb.mean(1)
        d = nb - centre[:, None]
        scatter = np.einsum("pki,pkj->pij", d, d)
        _, vecs = np.linalg.eigh(scatter)
        normal = vecs[:, :, 0]  # direction of least spread
        p = pts[ok]
        r = np.sum(normal * (world[ok] - centre), axis=1)
        # Relative information of each point: its confidence times kiss-icp's Geman-McClure weight
        # (1 at r = 0), so an outlier cannot dominate; sigma^2 / wt is then its variance.
        wt = w[ok] * self.kernel ** 2 / (self.kernel + r ** 2) ** 2
        c, s = np.cos(pose[2]), np.sin(pose[2])
        rot = np.array([[c, -s], [s, c]])
        dt = normal @ rot  # d r / d (dx, dy), body-frame (right) perturbation
        dth = np.sum(normal * (np.stack([-p[:, 1], p[:, 0]], axis=1) @ rot.T), axis=1)
        jac = np.c_[dt, dth]
        h = (jac * wt[:, None]).T @ jac
        g = (jac * wt[:, None]).T @ r
        n_eff = wt.sum() ** 2 / max(np.sum(wt ** 2), 1e-12)
        sigma2 = np.sum(wt * r ** 2) / max(wt.sum(), 1e-12) * n_eff / max(n_eff - 3.0, 1.0)
        return h, g, max(float(sigma2), self.min_sigma ** 2), int(ok.sum())
