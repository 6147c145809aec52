"""The numbers of SPEC section 4, on plain numpy arrays.

Trajectory errors go through ``evo`` (the tool others use to check us); evo's alignment is a 3-D
Umeyama fit, which for planar data can return a roll of pi, so the rigid SE(2) alignment is solved
here in closed form and applied to an evo copy. Map, scan and covariance metrics are direct
implementations of the SPEC definitions with ``scipy.spatial.cKDTree`` nearest neighbours.
:func:`score_run` scores one run (trajectory, and the map moved by the trajectory's alignment),
as ``egst map``, ``egst eval`` and the ablation report it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
from evo.core import filters
from evo.core import metrics as evo_metrics
from evo.core import trajectory as evo_trajectory
from scipy.spatial import cKDTree

from backend.pose_graph import chi2_ppf
from egst_graph import se2
from egst_graph.frames import has_return, polar_points, scan_angles
from egst_graph.sim.raycast import cast

ARRAY_RANGE = 5.0  # m: the ultrasonic array's range, which bounds every "observable" metric
OCCUPIED_P = 0.65  # map_server occupied_thresh (SPEC section 3)
MAP_TOLERANCE = 0.10  # m: F1@0.10
RPE_DELTA = 1.0  # m of travel


# --------------------------------------------------------------------------------------------
# Trajectories: ATE and RPE


@dataclass(frozen=True)
class TrajectoryErrors:
    """ATE/RPE of one estimate against ground truth (SPEC section 4)."""

    stamps: np.ndarray  # (T,) estimate stamps that lie inside the truth's time span
    aligned: np.ndarray  # (T, 3) estimate after the rigid SE(2) alignment
    truth: np.ndarray  # (T, 3) truth interpolated to those stamps
    position_error: np.ndarray  # (T,) m, after alignment
    alignment: np.ndarray  # (3,) the SE(2) transform applied to the estimate
    ate_rmse: float  # m
    ate_percent: float  # ATE as % of the truth's path length
    path_length: float  # m, truth
    rpe_trans_percent: float  # mean translational error per 1 m of travel, % (nan: path < 1 m)
    rpe_rot_deg_per_m: float  # mean rotational error per 1 m of travel, deg/m
    rpe_pairs: int

    def summary(self) -> dict[str, float]:
        return {
            "ate_m": self.ate_rmse,
            "ate_percent": self.ate_percent,
            "path_length_m": self.path_length,
            "rpe_trans_percent": self.rpe_trans_percent,
            "rpe_rot_deg_per_m": self.rpe_rot_deg_per_m,
            "rpe_pairs": self.rpe_pairs,
            "poses": int(len(self.stamps)),
        }


def align_se2(source_xy: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """The rigid SE(2) transform (x, y, yaw), no scale, minimising ``|T * source - target|^2``."""
    source_xy, target_xy = np.asarray(source_xy, float), np.asarray(target_xy, float)
    mu_s, mu_t = source_xy.mean(0), target_xy.mean(0)
    a, b = source_xy - mu_s, target_xy - mu_t
    # Planar Kabsch: the optimal angle has a closed form (no SVD, no reflection case).
    yaw = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))
    c, s = np.cos(yaw), np.sin(yaw)
    t = mu_t - np.array([c * mu_s[0] - s * mu_s[1], s * mu_s[0] + c * mu_s[1]])
    return np.array([t[0], t[1], yaw])


def to_evo(stamps: np.ndarray, poses: np.ndarray) -> evo_trajectory.PoseTrajectory3D:
    """A planar trajectory as evo's ``PoseTrajectory3D`` (z = 0, yaw-only quaternion)."""
    poses = np.asarray(poses, float)
    xyz = np.column_stack([poses[:, :2], np.zeros(len(poses))])
    q = se2.yaw_to_quaternion(poses[:, 2])  # x, y, z, w
    return evo_trajectory.PoseTrajectory3D(xyz, q[:, [3, 0, 1, 2]], np.asarray(stamps, float))


def trajectory_errors(
    est_stamps: np.ndarray, est_poses: np.ndarray, truth_stamps: np.ndarray, truth_poses: np.ndarray
) -> TrajectoryErrors:
    """ATE (after rigid SE(2) alignment) and RPE per 1 m of travel, computed with evo.

    Ground truth is interpolated to the estimate's stamps; estimate poses outside the truth's time
    span are left out (never extrapolated). A non-finite pose or stamp is a ``ValueError``.
    """
    est_stamps, est_poses = np.asarray(est_stamps, float), np.asarray(est_poses, float)
    truth_stamps, truth_poses = np.asarray(truth_stamps, float), np.asarray(truth_poses, float)
    if len(est_stamps) != len(est_poses) or len(truth_stamps) != len(truth_poses):
        raise ValueError("stamps and poses differ in length")
    if len(truth_stamps) < 2 or np.any(np.diff(truth_stamps) <= 0):
        raise ValueError("ground truth needs at least 2 poses with increasing stamps")
    for name, stamps, poses in (
        ("estimate", est_stamps, est_poses),
        ("ground truth", truth_stamps, truth_poses),
    ):
        bad = np.flatnonzero(~np.isfinite(np.column_stack([stamps, poses])).all(axis=1))
        if len(bad):
            raise ValueError(
                f"the {name} has {len(bad)} non-finite pose(s) of {len(stamps)}, the first "
                f"(number {bad[0]}) at t={stamps[bad[0]]:.3f} s: {poses[bad[0]].tolist()}"
            )
    inside = (est_stamps >= truth_stamps[0]) & (est_stamps <= truth_stamps[-1])
    if inside.sum() < 3:
        raise ValueError(
            f"only {int(inside.sum())} estimate poses lie inside the ground truth's time span "
            f"[{truth_stamps[0]:.3f}, {truth_stamps[-1]:.3f}] s; need 3"
        )
    stamps, est = est_stamps[inside], est_poses[inside]
    truth = se2.interpolate(truth_stamps, truth_poses, stamps)

    alignment = align_se2(est[:, :2], truth[:, :2])
    traj_ref, traj_est = to_evo(stamps, truth), to_evo(stamps, est)
    aligned_evo = copy.deepcopy(traj_est)  # evo transforms in place
    aligned_evo.transform(se2.to_matrix(alignment))
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((copy.deepcopy(traj_ref), aligned_evo))
    err = np.asarray(ape.error, float)
    ate = float(np.sqrt(np.mean(err**2)))
    path = float(traj_ref.path_length)

    rpe_t, rpe_r, pairs = _rpe_per_metre(traj_ref, traj_est)
    return TrajectoryErrors(
        stamps=stamps,
        aligned=se2.compose(alignment, est),
        truth=truth,
        position_error=err,
        alignment=alignment,
        ate_rmse=ate,
        ate_percent=100.0 * ate / path if path > 0 else float("nan"),
        path_length=path,
        rpe_trans_percent=rpe_t,
        rpe_rot_deg_per_m=rpe_r,
        rpe_pairs=pairs,
    )


def _rpe_per_metre(
    traj_ref: evo_trajectory.PoseTrajectory3D, traj_est: evo_trajectory.PoseTrajectory3D
) -> tuple[float, float, int]:
    """Mean translational (%) and rotational (deg/m) error over all pose pairs 1 m apart (truth path)."""
    tol = 0.1
    try:
        pairs = filters.filter_pairs_by_path(
            traj_ref.poses_se3, RPE_DELTA, RPE_DELTA * tol, all_pairs=True
        )
    except filters.FilterException:
        pairs = []
    if not pairs:
        return float("nan"), float("nan"), 0
    dist = traj_ref.distances
    travel = np.array([dist[j] - dist[i] for i, j in pairs])  # the exact travel of each ~1 m pair
    errors = []
    for relation in (
        evo_metrics.PoseRelation.translation_part,
        evo_metrics.PoseRelation.rotation_angle_deg,
    ):
        rpe = evo_metrics.RPE(
            relation,
            delta=RPE_DELTA,
            delta_unit=evo_metrics.Unit.meters,
            rel_delta_tol=tol,
            all_pairs=True,
            pairs_from_reference=True,
        )
        rpe.process_data((copy.deepcopy(traj_ref), copy.deepcopy(traj_est)))
        errors.append(np.asarray(rpe.error, float))
    return (
        float(np.mean(100.0 * errors[0] / travel)),
        float(np.mean(errors[1] / travel)),
        len(pairs),
    )


# --------------------------------------------------------------------------------------------
# Maps: F1@0.10 and IoU with observability


@dataclass(frozen=True)
class MapGrid:
    """Occupancy probabilities on a grid: ``prob[i, j]`` is the cell whose lower-left corner is
    ``origin + (j, i) * resolution`` (row 0 = lowest y, as in ``nav_msgs/OccupancyGrid``).

    Unknown cells may hold any value below ``OCCUPIED_P`` (e.g. 0.5); only occupied cells count.
    """

    prob: np.ndarray  # (H, W) in [0, 1]
    origin: np.ndarray  # (2,) x, y of the lower-left corner, m
    resolution: float  # m per cell

    def occupied_points(self, threshold: float = OCCUPIED_P) -> np.ndarray:
        """Centres ``(P, 2)`` of the cells with p >= threshold."""
        i, j = np.nonzero(np.asarray(self.prob) >= threshold)
        return np.asarray(self.origin, float) + (np.column_stack([j, i]) + 0.5) * self.resolution


def rasterise_segments(segments: np.ndarray, resolution: float = 0.05) -> np.ndarray:
    """Centres ``(C, 2)`` of the cells of a global lattice (multiples of ``resolution``) that the
    segments pass through: the ground-truth map's occupied cells."""
    segments = np.asarray(segments, float).reshape(-1, 4)
    if len(segments) == 0:
        return np.zeros((0, 2))
    length = np.linalg.norm(segments[:, 2:] - segments[:, :2], axis=1)
    n = np.maximum(2, np.ceil(length / (0.25 * resolution)).astype(int) + 1)  # 4 samples per cell
    seg_of = np.repeat(np.arange(len(segments)), n)
    t = np.concatenate([np.linspace(0.0, 1.0, k) for k in n])
    pts = segments[seg_of, :2] + t[:, None] * (segments[seg_of, 2:] - segments[seg_of, :2])
    cells = np.unique(np.floor(pts / resolution).astype(np.int64), axis=0)
    return (cells + 0.5) * resolution


def observable_mask(
    cells: np.ndarray,
    segments: np.ndarray,
    poses: np.ndarray,
    max_range: float = ARRAY_RANGE,
    spacing: float = 0.10,
) -> np.ndarray:
    """Truth cells within ``max_range`` of the trajectory with a clear line of sight from it.

    Poses are thinned to one every ``spacing`` m of travel (or 10 deg of turn): closer ones see
    the same cells. A cell is seen when the ray towards its centre first hits a wall within one
    cell diagonal of that centre (the cell lies on the wall it belongs to).
    """
    cells, poses = np.asarray(cells, float), np.asarray(poses, float)
    seen = np.zeros(len(cells), bool)
    if len(cells) == 0 or len(poses) == 0:
        return seen
    tree = cKDTree(cells)
    res = _lattice_step(cells)
    for p in poses[_thin(poses, spacing)]:
        idx = np.asarray(tree.query_ball_point(p[:2], max_range), dtype=np.int64)
        idx = idx[~seen[idx]]
        if len(idx) == 0:
            continue
        d = cells[idx] - p[:2]
        dist = np.hypot(d[:, 0], d[:, 1])
        hits = cast(
            np.broadcast_to(p[:2], d.shape), np.arctan2(d[:, 1], d[:, 0]), segments, max_range + res
        )
        seen[idx[hits.distance >= dist - 1.5 * res]] = True
    return seen


def _lattice_step(cells: np.ndarray) -> float:
    if len(cells) < 2:
        return 0.05
    d, _ = cKDTree(cells).query(cells, k=2)
    return float(np.median(d[:, 1]))


def _thin(poses: np.ndarray, spacing: float) -> np.ndarray:
    keep, last = [0], poses[0]
    for k in range(1, len(poses)):
        p = poses[k]
        if np.hypot(*(p[:2] - last[:2])) >= spacing or abs(se2.wrap(p[2] - last[2])) >= np.radians(
            10
        ):
            keep.append(k)
            last = p
    return np.asarray(keep)


@dataclass(frozen=True)
class MapScore:
    precision: float
    recall: float
    f1: float
    iou: float
    produced_cells: int
    observable_cells: int

    def summary(self) -> dict[str, float]:
        return dict(self.__dict__)


def map_score(
    produced: np.ndarray,
    truth_cells: np.ndarray,
    observable: np.ndarray | None = None,
    tolerance: float = MAP_TOLERANCE,
) -> MapScore:
    """F1@tolerance and IoU of produced occupied points against truth cells (SPEC section 4).

    precision = produced cells within ``tolerance`` of any truth cell; recall = observable truth
    cells within ``tolerance`` of a produced cell. IoU uses the same matching:
    matched truth / (observable truth + unmatched produced), i.e. TP / (TP + FN + FP).
    """
    produced, truth_cells = (
        np.asarray(produced, float).reshape(-1, 2),
        np.asarray(truth_cells, float).reshape(-1, 2),
    )
    observable = (
        np.ones(len(truth_cells), bool) if observable is None else np.asarray(observable, bool)
    )
    target = truth_cells[observable]
    if len(produced) == 0 or len(target) == 0:
        return MapScore(0.0, 0.0, 0.0, 0.0, len(produced), len(target))
    d_pt, _ = cKDTree(truth_cells).query(produced, distance_upper_bound=tolerance + 1e-9)
    d_tp, _ = cKDTree(produced).query(target, distance_upper_bound=tolerance + 1e-9)
    tp_produced, tp_truth = int(np.sum(d_pt <= tolerance)), int(np.sum(d_tp <= tolerance))
    precision, recall = tp_produced / len(produced), tp_truth / len(target)
    f1 = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    iou = tp_truth / (len(target) + len(produced) - tp_produced)
    return MapScore(precision, recall, f1, iou, len(produced), len(target))


@dataclass(frozen=True)
class TruthMap:
    """What a produced map is scored against: the cells the true walls pass through, and which of
    them the true path could observe."""

    cells: np.ndarray  # (C, 2) cell centres
    seen: np.ndarray  # (C,) observable from the true path

    def observed(self) -> np.ndarray:
        """Centres ``(S, 2)`` of the observable cells."""
        return self.cells[self.seen]


def truth_map(
    segments: np.ndarray,
    poses: np.ndarray,
    resolution: float = 0.05,
    max_range: float = ARRAY_RANGE,
) -> TruthMap:
    """The world's segments rasterised at ``resolution``, seen from the true path ``poses``."""
    cells = rasterise_segments(segments, resolution)
    return TruthMap(cells, observable_mask(cells, segments, poses, max_range))


# --------------------------------------------------------------------------------------------
# One run against the truth: trajectory, and the map moved by the trajectory's alignment


@dataclass(frozen=True)
class RunScore:
    trajectory: TrajectoryErrors
    map: MapScore | None  # None: no map given, or no truth map to score it against
    occupied: (
        np.ndarray | None
    )  # (P, 2) the map's occupied points moved by the trajectory's alignment

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {"trajectory": self.trajectory.summary()}
        if self.map is not None:
            out["map"] = self.map.summary()
        return out


def score_run(
    stamps: np.ndarray,
    poses: np.ndarray,
    ref_stamps: np.ndarray,
    ref_poses: np.ndarray,
    occupied: np.ndarray | None = None,
    truth: TruthMap | None = None,
) -> RunScore:
    """SPEC section 4 numbers of one run: the trajectory against the reference poses
    (:func:`trajectory_errors`, a ``ValueError`` if they do not overlap) and, given the map's
    occupied points (in the estimate's frame) and ``truth``, the map moved by the trajectory's
    alignment against the observable true walls (:func:`map_score`)."""
    err = trajectory_errors(stamps, poses, ref_stamps, ref_poses)
    aligned = None if occupied is None else se2.transform_points(err.alignment, occupied)
    score = (
        None if aligned is None or truth is None else map_score(aligned, truth.cells, truth.seen)
    )
    return RunScore(err, score, aligned)


# --------------------------------------------------------------------------------------------
# Scans: Chamfer and modified Hausdorff (RadarHD)


def scan_points(
    ranges: np.ndarray, max_range: float = ARRAY_RANGE, angles: np.ndarray | None = None
) -> np.ndarray:
    """Points ``(P, 2)`` in ``base_link`` of the beams with a return within ``max_range``."""
    angles = scan_angles(len(ranges)) if angles is None else angles
    return polar_points(ranges, angles, has_return(ranges, max_range))


def chamfer_mhd(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Chamfer (0.5 mean A->B + 0.5 mean B->A) and MHD (max of the two medians); nan if a side is empty."""
    a, b = np.asarray(a, float).reshape(-1, 2), np.asarray(b, float).reshape(-1, 2)
    if len(a) == 0 or len(b) == 0:
        return float("nan"), float("nan")
    d_ab, _ = cKDTree(b).query(a)
    d_ba, _ = cKDTree(a).query(b)
    return (
        0.5 * float(d_ab.mean()) + 0.5 * float(d_ba.mean()),
        max(float(np.median(d_ab)), float(np.median(d_ba))),
    )


def scan_errors(
    pred: np.ndarray, truth: np.ndarray, max_range: float = ARRAY_RANGE
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame Chamfer and MHD of generated scans ``(F, B)`` against truth scans ``(F, B)``."""
    pred, truth = np.atleast_2d(pred), np.atleast_2d(truth)
    if pred.shape != truth.shape:
        raise ValueError(f"scan shapes differ: {pred.shape} vs {truth.shape}")
    out = np.array(
        [
            chamfer_mhd(scan_points(p, max_range), scan_points(t, max_range))
            for p, t in zip(pred, truth)
        ]
    )
    return out[:, 0], out[:, 1]


# --------------------------------------------------------------------------------------------
# Covariance consistency


@dataclass(frozen=True)
class Consistency:
    nees_mean: float  # ideal 3 (dimension of SE(2))
    inside_95: float  # fraction with NEES below the chi-square(3) 95 % bound; ideal 0.95
    count: int

    def summary(self) -> dict[str, float]:
        return dict(self.__dict__)


NEES_95 = chi2_ppf(0.95, 3)  # the bound that holds 95 % of a calibrated 3-dof NEES


def consistency(pred: np.ndarray, cov: np.ndarray, truth: np.ndarray) -> Consistency:
    """Average NEES of relative-pose predictions ``(F, 3)`` with covariances ``(F, 3, 3)``."""
    values = se2.nees(pred, cov, truth)
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return Consistency(float("nan"), float("nan"), 0)
    return Consistency(float(values.mean()), float(np.mean(values <= NEES_95)), int(len(values)))


# --------------------------------------------------------------------------------------------
# Rates


def rates(stamps: np.ndarray, frame_ms: np.ndarray | None = None) -> dict[str, float]:
    """Output rate achieved over the data's time (Hz) and compute time per frame (ms)."""
    stamps = np.asarray(stamps, float)
    span = float(stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
    out = {"hz": (len(stamps) - 1) / span if span > 0 else float("nan")}
    if frame_ms is not None and len(frame_ms):
        ms = np.asarray(frame_ms, float)
        out.update(
            ms_median=float(np.median(ms)),
            ms_p95=float(np.percentile(ms, 95)),
            ms_max=float(ms.max()),
            compute_hz=1000.0 / float(np.mean(ms)) if np.mean(ms) > 0 else float("inf"),
        )
    return out
