"""Scan-to-map registration: where does this scan sit in the map built so far, and how sure is it?

The map is kiss-icp's voxel hash map of scan end points (planar points, z = 0), bounded to
``radius`` around the robot so the per-frame cost stays flat. kiss-icp's robust point-to-point
ICP finds the pose (or, with ``method: open3d-gicp`` and open3d installed, open3d's generalized
ICP with 2-D covariances computed here: open3d's own, from 3-D neighbourhoods, are degenerate
for z = 0 points); a few confidence-weighted point-to-line Gauss-Newton steps (lines from the
map points' PCA normals) then polish it and give its covariance, ``sigma^2 (J^T W J)^-1``, from the point-to-line Hessian and the
residual spread: a wall constrains the pose across itself, not along itself, and the covariance
says so (a point-to-point Hessian would claim both).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from kiss_icp.mapping import VoxelHashMap
from kiss_icp.registration import Registration
from pydantic import Field
from scipy.spatial import cKDTree

from backend.point_grid import PointGrid
from egst_graph import se2
from egst_graph.config import _Section

# buckets of the nearest-neighbour grid, in voxels: at the default 0.1 m voxels and 0.5 m
# correspondence distance a match reads the 3 x 3 buckets around it
GRID_VOXELS = 5


class ScanToMapConfig(_Section):
    """The mapper's ``scan_to_map`` section: the local map, the matcher and how a match is used."""

    enabled: bool = True
    beside_wheels: bool = Field(
        False,
        description="register a frame that has wheel odometry too: the generated scans' matches "
        "fall short of the forward motion, and beside a real robot's odometry they cost ATE "
        "(validation: Freiburg 101 and Seattle with their ODOM, learned + wheel + gyro 0.282 -> "
        "0.187 m mean without; wheels alone 0.439 -> 0.167), while beside the simulator's harsher "
        "wheels they pay a little (five rooms 0.068 -> 0.074 m); README 'Scan-to-map beside the wheels'",
    )
    method: Literal["kiss-icp", "open3d-gicp"] = Field(
        "kiss-icp",
        description="the alignment before the "
        "point-to-line polish; open3d-gicp needs the open3d extra",
    )
    min_confidence: float = Field(
        0.5, ge=0.0, le=1.0, description="beams below this are not registered"
    )
    voxel_size: float = Field(0.10, ge=0.01, le=2.0, description="m, kiss-icp voxel map")
    points_per_voxel: int = Field(4, ge=1, le=100)
    radius: float = Field(7.0, gt=0.0, le=100.0, description="m: local map kept around the robot")
    max_correspondence: float = Field(0.5, gt=0.0, le=5.0, description="m")
    kernel: float = Field(0.05, gt=0.0, le=10.0, description="kiss-icp Geman-McClure scale, m^2")
    max_iterations: int = Field(10, ge=1, le=500, description="ICP iterations of the alignment")
    min_points: int = Field(30, ge=3, le=10000)
    polish_iterations: int = Field(
        4,
        ge=0,
        le=20,
        description="point-to-line Gauss-Newton steps after the "
        "alignment (10 min paper room: 4 give ATE 0.054 m against 0.083 m with 1)",
    )
    min_sigma: float = Field(
        0.03,
        gt=0.0,
        le=1.0,
        description="m: floor on the registration residual "
        "spread, so a perfect fit is not certainty",
    )
    cov_scale: float = Field(
        4.0,
        gt=0.0,
        le=1e4,
        description="inflation of the registration covariance "
        "(scan points of one frame are not independent)",
    )
    gate: float = Field(
        0.99, gt=0.0, lt=1.0, description="chi-square acceptance probability, 3 dof"
    )
    warmup_frames: int = Field(3, ge=1, le=1000, description="frames in the map before registering")
    skip_recent: int = Field(
        2,
        ge=0,
        le=100,
        description="the newest scans kept out of the local map a frame registers against: "
        "consecutive generated scans share K - 1 of their windows' readings (K = 3 shipped), so "
        "their errors are the frame's own. Validation recordings, wheel + gyro + learned, mean "
        "ATE simulated / real: 0.070 / 0.408 m with 0, 0.068 / 0.282 m with 2 (README)",
    )


@dataclass(frozen=True)
class Match:
    """One registration: the pose of the scan in the map frame and what it rests on."""

    pose: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3) right-perturbation (Pose2 tangent) covariance
    inliers: int  # points with a map line within the correspondence distance
    inlier_fraction: float
    rms: float  # m, weighted point-to-line residual


def planar_xyz(points: np.ndarray) -> np.ndarray:
    """``(P, 2)`` planar points as the ``(P, 3)`` float64 array (z = 0) kiss-icp takes."""
    return np.ascontiguousarray(np.column_stack((points, np.zeros(len(points)))), dtype=np.float64)


def one_per_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point (the first) in each occupied ``voxel`` square of ``points (P, 2)``,
    in voxel order."""
    cell = np.floor(points / voxel).astype(np.int64)
    return np.unique(cell[:, 0] * 1_000_003 + cell[:, 1], return_index=True)[1]


def line_covariances(normals: np.ndarray, eps: float = 1e-3) -> np.ndarray:
    """(P, 3, 3) generalized-ICP covariances of planar points lying on lines with unit ``normals
    (P, 2)``: spread 1 along the line, ``eps`` across it and out of the plane (z = 0 is known)."""
    along = np.c_[-normals[:, 1], normals[:, 0], np.zeros(len(normals))]
    across = np.c_[normals, np.zeros(len(normals))]
    up = np.broadcast_to([0.0, 0.0, 1.0], across.shape)
    outer = lambda v: v[:, :, None] * v[:, None, :]  # noqa: E731
    return outer(along) + eps * (outer(across) + outer(up))


NEIGHBOURS = 6  # points in each normal's PCA


def point_normals(points: np.ndarray, cloud: np.ndarray, tree: cKDTree) -> np.ndarray:
    """(P, 2) unit normals at ``points`` of the 2-D point set ``cloud`` (with its ``tree``), by PCA
    of each point's neighbours in the cloud (closed form)."""
    if len(cloud) < 2:
        return np.tile([1.0, 0.0], (len(points), 1))
    return pca_normals(cloud, tree.query(points, k=min(NEIGHBOURS, len(cloud)))[1])


def pca_normals(cloud: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(P, 2) unit normals across the lines through the points ``cloud[idx] (P, K, 2)``."""
    nb = cloud[idx]
    nb = nb - nb.mean(1, keepdims=True)
    sxx, syy, sxy = (
        (nb[..., 0] ** 2).sum(1),
        (nb[..., 1] ** 2).sum(1),
        (nb[..., 0] * nb[..., 1]).sum(1),
    )
    along = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # direction of largest spread
    return np.stack([-np.sin(along), np.cos(along)], axis=1)


class LocalMap:
    """World-frame end points near the robot in a kiss-icp voxel hash map."""

    def __init__(self, voxel_size: float, radius: float, points_per_voxel: int) -> None:
        self.voxel_size = voxel_size
        self._map = VoxelHashMap(
            voxel_size=voxel_size, max_distance=radius, max_points_per_voxel=points_per_voxel
        )
        self._clear_cache()

    def _clear_cache(self) -> None:
        """The map changed: its points, their tree and their normals are computed again on use."""
        self._points: np.ndarray | None = None
        self._tree: cKDTree | None = None
        self._grid: PointGrid | None = None
        self._normals: np.ndarray | None = None

    def add(self, pose: np.ndarray, local_points: np.ndarray) -> None:
        """Add points seen from ``pose`` and forget those farther than ``radius`` from it."""
        if len(local_points):
            self._map.update(planar_xyz(local_points), se2.to_matrix(pose))
            self._clear_cache()

    def rebuild(self, scans: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Start over from (pose, local points) pairs, e.g. after the graph moved the poses."""
        self._map.clear()
        for pose, pts in scans:
            self.add(pose, pts)
        self._clear_cache()

    def __len__(self) -> int:
        return len(self.points())

    def points(self) -> np.ndarray:
        """(N, 2) the map's points (no tree: the loop keyframe's submap needs only these)."""
        if self._points is None:
            empty = self._map.empty()
            self._points = np.zeros((0, 2)) if empty else self._map.point_cloud()[:, :2].copy()
        return self._points

    def normals(self, idx: np.ndarray) -> np.ndarray:
        """Unit normals of map points ``idx`` (PCA of each point's neighbours), computed on first
        use: a frame needs those near the robot, not the whole map's."""
        pts = self.points()
        if self._normals is None:
            self._normals = np.full((len(pts), 2), np.nan)
        idx = np.asarray(idx)
        missing = np.isnan(self._normals[idx, 0])
        if missing.any():  # later polish steps mostly ask for normals they already have
            todo = np.unique(idx[missing])
            if len(pts) < 2:
                self._normals[todo] = [1.0, 0.0]
            else:
                near = self.grid().knn(pts[todo], min(NEIGHBOURS, len(pts)))
                self._normals[todo] = pca_normals(pts, near)
        return self._normals[idx]

    def nearest(self, xy: np.ndarray, bound: float) -> np.ndarray:
        """(P,) index of the map point nearest each of ``xy (P, 2)`` closer than ``bound``, or -1."""
        return self.grid().nearest(xy, bound)

    def near(self, xy: np.ndarray, radius: float) -> np.ndarray:
        """Indices of the map points within ``radius`` of ``xy``."""
        pts, tree = self.tree()
        return np.asarray(tree.query_ball_point(np.asarray(xy, float), radius), dtype=np.int64)

    def tree(self) -> tuple[np.ndarray, cKDTree]:
        """The points and their KD-tree (radius queries: :meth:`near`), built once per map change.
        Unbalanced and not compacted: built in about half the time, and a query is exact whatever
        the tree's shape. Registration reads :meth:`grid` instead."""
        if self._tree is None:
            self._tree = cKDTree(self.points(), balanced_tree=False, compact_nodes=False)
        return self.points(), self._tree

    def grid(self) -> PointGrid:
        """The points in buckets of ``GRID_VOXELS`` voxels, built once per map change."""
        if self._grid is None:
            self._grid = PointGrid(self.points(), GRID_VOXELS * self.voxel_size)
        return self._grid

    @property
    def voxel_map(self) -> VoxelHashMap:
        return self._map


class ScanMatcher:
    """kiss-icp alignment followed by a weighted point-to-line polish with covariance."""

    def __init__(self, cfg: ScanToMapConfig) -> None:
        if cfg.method == "open3d-gicp":
            try:
                import open3d  # noqa: F401
            except ImportError as err:
                raise ImportError(
                    f"scan_to_map.method open3d-gicp needs open3d ({err}): pip install "
                    f"'egst-graph[open3d]', and the system library libusb-1.0-0"
                ) from None
        self.cfg = cfg
        self._icp = Registration(
            max_num_iterations=cfg.max_iterations, convergence_criterion=1e-4, max_num_threads=1
        )

    def register(
        self, local_points: np.ndarray, weights: np.ndarray, local_map: LocalMap, guess: np.ndarray
    ) -> Match | None:
        """Pose of the scan ``local_points (P, 2)`` in ``local_map``, from ``guess``; None if it cannot tell."""
        if len(local_points) < self.cfg.min_points or len(local_map) < self.cfg.min_points:
            return None
        pose = se2.from_matrix(self._align(local_points, local_map, guess))
        for _ in range(self.cfg.polish_iterations):
            system = self._point_to_line(local_points, weights, local_map, pose)
            if system is None:
                return None
            h, g, *_ = system
            damping = 1e-6 * np.trace(h) * np.eye(3)  # a direction the scan cannot see stays put
            step = np.linalg.solve(h + damping, -g)
            pose = se2.compose(pose, step)
            if np.abs(step).max() < 1e-5:
                break
        system = self._point_to_line(local_points, weights, local_map, pose)
        if system is None:
            return None
        h, _, sigma2, n_in = system
        cov = sigma2 * np.linalg.inv(h + 1e-9 * np.trace(h) * np.eye(3))
        return Match(
            pose, 0.5 * (cov + cov.T), n_in, n_in / len(local_points), float(np.sqrt(sigma2))
        )

    def _align(
        self, local_points: np.ndarray, local_map: LocalMap, guess: np.ndarray
    ) -> np.ndarray:
        """4x4 pose of the scan in the map: kiss-icp on the voxel map, or open3d's generalized ICP."""
        cfg = self.cfg
        if cfg.method == "kiss-icp":
            return self._icp.align_points_to_map(
                planar_xyz(local_points),
                local_map.voxel_map,
                se2.to_matrix(guess),
                cfg.max_correspondence,
                cfg.kernel,
            )
        import open3d as o3d

        reg = o3d.pipelines.registration

        def cloud(points: np.ndarray, normals: np.ndarray):
            c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(planar_xyz(points)))
            c.covariances = o3d.utility.Matrix3dVector(line_covariances(normals))
            return c

        map_points, _ = local_map.tree()
        source = cloud(
            local_points, point_normals(local_points, local_points, cKDTree(local_points))
        )
        target = cloud(map_points, local_map.normals(np.arange(len(map_points))))
        result = reg.registration_generalized_icp(
            source,
            target,
            cfg.max_correspondence,
            se2.to_matrix(guess),
            reg.TransformationEstimationForGeneralizedICP(),
            reg.ICPConvergenceCriteria(max_iteration=cfg.max_iterations),
        )
        return np.asarray(result.transformation)

    def _point_to_line(self, pts: np.ndarray, w: np.ndarray, local_map: LocalMap, pose: np.ndarray):
        """Weighted normal equations of the point-to-line residuals at ``pose``.

        Each scan point is matched to its nearest map point and the line through it (the map
        point's normal); returns (H, g, sigma^2, inliers) or None when too few points match.
        """
        cfg = self.cfg
        map_pts = local_map.points()
        world = se2.transform_points(pose, pts)
        idx = local_map.nearest(world, cfg.max_correspondence)
        ok = idx >= 0
        if ok.sum() < cfg.min_points:
            return None
        p, normal = pts[ok], local_map.normals(idx[ok])
        r = np.sum(normal * (world[ok] - map_pts[idx[ok]]), axis=1)
        # Relative information of each point: its confidence times kiss-icp's Geman-McClure weight
        # (1 at r = 0), so an outlier cannot dominate; sigma^2 / wt is then its variance.
        wt = w[ok] * cfg.kernel**2 / (cfg.kernel + r**2) ** 2
        c, s = np.cos(pose[2]), np.sin(pose[2])
        rot = np.array([[c, -s], [s, c]])
        dt = normal @ rot  # d r / d (dx, dy), body-frame (right) perturbation
        dth = np.sum(normal * (np.stack([-p[:, 1], p[:, 0]], axis=1) @ rot.T), axis=1)
        jac = np.column_stack((dt, dth))
        h = (jac * wt[:, None]).T @ jac
        g = (jac * wt[:, None]).T @ r
        n_eff = wt.sum() ** 2 / max(np.sum(wt**2), 1e-12)
        sigma2 = np.sum(wt * r**2) / max(wt.sum(), 1e-12) * n_eff / max(n_eff - 3.0, 1.0)
        return h, g, max(float(sigma2), cfg.min_sigma**2), int(ok.sum())
