"""A Cartographer-style 2-D LiDAR SLAM baseline: scans in, trajectory and occupancy map out.

One scan's path through the code:

1. **Local SLAM** (:class:`ScanToMapOdometry`): the scan (planar points, z = 0) is matched against
   kiss-icp's voxel-hash local map. As in Cartographer, a correlative scan matcher (an exhaustive
   search over a window of poses, scored on a likelihood field of the local map, with a small cost
   for leaving the constant-velocity prediction) finds the pose, so large jumps between scans (the
   public CARMEN logs keep one scan per 0.5 m / 30 deg, with no odometry) do not trap ICP;
   kiss-icp's point-to-point ICP then polishes it, and the scan joins the local map.
2. **Submaps** (:class:`Submap`): every ``submap_scans`` scans form a submap, the scans' points in
   the frame of its first scan (its anchor), fixed once finished.
3. **Loop closure**: every ``loop_every`` scans, the finished submaps near the current estimate
   (not the latest two) are candidates; the scan is matched against each with a wider correlative
   search plus ICP, and accepted when enough of its points land on the submap (registration
   fitness) and it agrees with the graph within the two poses' uncertainty. An accepted match is
   a robust (Cauchy) loop factor between the submap's anchor scan and this scan.
4. **Pose graph** (``backend.pose_graph.PoseGraph``, GTSAM ``Pose2``, iSAM2, a batch solve at the
   end): one pose per scan, odometry factors between consecutive scans, loop factors.
5. **Map** (``backend.occupancy.OccupancyGrid``): every scan integrated at its optimised pose.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from kiss_icp.config import KISSConfig
from kiss_icp.mapping import get_voxel_hash_map
from kiss_icp.registration import get_registration
from kiss_icp.voxelization import voxel_down_sample
from pydantic import Field
from scipy import ndimage
from scipy.spatial import cKDTree

from backend.loop_closure import Loop
from backend.occupancy import OccupancyGrid
from backend.pose_graph import PoseGraph, chi2_ppf
from backend.scan_to_map import planar_xyz
from egst_graph import se2
from egst_graph.config import _Section
from egst_graph.frames import OdomStream
from egst_graph.io.outputs import (
    FINISHED,
    INTERRUPTED,
    RUNNING,
    Outputs,
    require_outputs,
    run_metadata,
    write_after_failure,
    write_tum,
)
from egst_graph.signals import Stop
from eval.data.carmen import OdometryNoise
from frontend.baselines import kiss_icp_config


class BaselineConfig(_Section):
    """Parameters of the LiDAR baseline (defaults fit indoor 2-D LiDARs, 0.5-30 m)."""

    min_range: float = Field(0.10, ge=0.0, le=5.0, description="closer returns are dropped, m")
    max_range: float = Field(30.0, gt=1.0, le=100.0, description="farther returns are dropped, m")
    match_range: float = Field(
        15.0, gt=1.0, le=100.0, description="the correlative search uses points within, m"
    )
    voxel_size: float = Field(0.10, gt=0.01, le=2.0, description="kiss-icp local map voxel, m")
    icp_sigma: float = Field(
        0.10, gt=0.0, le=2.0, description="ICP kernel; correspondences up to 3 sigma, m"
    )
    icp_max_move: tuple[float, float] = Field(
        (0.10, 1.0), description="ICP may move the correlative match by m, deg"
    )
    search_xy: float = Field(
        0.5, gt=0.0, le=5.0, description="correlative search half-window around the prediction, m"
    )
    search_yaw_deg: float = Field(
        40.0, gt=0.0, le=180.0, description="correlative search half-window, deg"
    )
    coarse_candidates: int = Field(
        8, ge=1, le=200, description="distinct coarse poses refined per search"
    )
    prior_weights: tuple[float, float] = Field(
        (0.10, 0.10),
        description="score paid per metre / radian away from the constant-velocity prediction",
    )
    odometry_prior_weights: tuple[float, float] = Field(
        (1.0, 1.0),
        description="score paid per metre / radian away from the odometry's prediction: a "
        "measurement, trusted where the scans cannot tell (a corridor's length; tests: a "
        "featureless corridor needs 1.0 per m, 0.1 keeps 0 of 6.8 m). The yaw too, as "
        "Cartographer's matcher weighs its rotation prior: along a long corridor the scans "
        "alone turn the heading by a bias of about -0.05 deg per scan (Infinite Corridor, every "
        "2nd scan: -36 deg over the log at 0.1 per rad, the odometry -3.4 deg; ATE 7.63 -> 1.62 m "
        "with the loop candidates by nearest scan). Fixed, it costs Intel, whose odometry errs by "
        "2.6 deg per scan (median): 0.081 m at 0.1 per rad, 0.130 m at 1.0 (with the 5 m loop "
        "window); yaw_agreement_deg scales it by how well the odometry's heading agrees",
    )
    yaw_agreement_deg: float | None = Field(
        0.5,
        gt=0.0,
        le=45.0,
        description="the yaw pull towards the odometry (odometry_prior_weights[1]) is scaled by "
        "min(1, this / the median disagreement of the odometry's heading step with the matched "
        "scans' over the last yaw_agreement_scans): a heading the scans confirm is held, one "
        "that errs is let go (Infinite Corridor: odometry heading 0.46 deg per 2 m step; Intel "
        "2.6 deg per scan, where the full pull costs 0.081 -> 0.130 m). null: the fixed pull",
    )
    yaw_agreement_scans: int = Field(
        50, ge=5, le=10000, description="good matches the heading agreement is taken over"
    )
    wide_xy: float = Field(
        1.5,
        gt=0.0,
        le=10.0,
        description="retry window when the first match is poor, m; with odometry, tried only for "
        "motions up to this (ScanToMapOdometry._retry)",
    )
    wide_yaw_deg: float = Field(60.0, gt=0.0, le=180.0)
    wide_margin: float = Field(
        0.15,
        ge=0.0,
        le=1.0,
        description="score the wide window must add to be taken",
    )
    min_score: float = Field(
        0.35, ge=0.0, le=1.0, description="likelihood score below which the wide window is tried"
    )
    odometry_min_score: float = Field(
        0.70,
        ge=0.0,
        le=1.0,
        description="the same, for a match around the odometry's prediction. Where the ODOM says "
        "forward and the robot reverses, the 1.0 per m prior holds the match at the odometry, "
        "scoring 0.53-0.69 (Freiburg 079, whole log, every 4th scan, at 0.50: all 7 matches in "
        "0.50-0.60 were 0.2-0.86 m off, 3 of 18 in 0.60-0.70, 6 of 93 in 0.70-0.80; ATE 0.168 m, "
        "0.099 m at 0.70)",
    )
    submap_scans: int = Field(20, ge=2, le=1000, description="scans per submap")
    loop_every: int = Field(5, ge=1, le=1000, description="try loop closure every N scans")
    loop_radius: float = Field(
        5.0,
        gt=0.0,
        le=100.0,
        description="candidate submaps: those with a scan within this distance, m",
    )
    loop_candidates: int = Field(
        2, ge=1, le=20, description="nearest candidate submaps tried per attempt"
    )
    loop_xy: float = Field(
        5.0,
        gt=0.0,
        le=20.0,
        description="loop search half-window, m: it must hold the drift since the submap "
        "(Cartographer's constraint builder: 7 m). Infinite Corridor, every 2nd scan: at 2.0, 15 "
        "of 61 loops were 1.1-5.7 m off along the corridor, a period of its doors back; a 5 m "
        "window around them held the true pose for 12 of the 15",
    )
    loop_yaw_deg: float = Field(25.0, gt=0.0, le=180.0)
    loop_ambiguity: float = Field(
        0.95,
        gt=0.0,
        le=1.0,
        description="a loop is refused when a pose over loop_alias_xy from its match scores "
        "this fraction of the match's score: a corridor's periodic features (Olson 2009's "
        "uniqueness test). Infinite Corridor, every 2nd scan, 5 m window: the 4 matches still "
        "1-9 m off scored 0.95-0.98 of the best, 6 of the 57 good ones did",
    )
    loop_alias_xy: float = Field(
        1.0, gt=0.0, le=20.0, description="distance beyond which a peak is another place, m"
    )
    loop_fitness: float = Field(
        0.70, gt=0.0, le=1.0, description="fraction of points within 0.10 m of the submap"
    )
    loop_gate: float = Field(
        0.99,
        gt=0.0,
        lt=1.0,
        description="chi-square acceptance probability (3 dof) of a loop's disagreement with the "
        "graph, against its covariance plus both poses' marginals (their correlation left out, "
        "so the gate errs towards taking a loop). On the five CARMEN logs the 11 loops over 1 m "
        "off the corrected poses scored 190-498, the 358 within 1 m at most 7.0 (the first ones "
        "after 4-5 m of drift among them)",
    )
    odom_sigmas: tuple[float, float] = Field(
        (0.02, 0.008),
        description="scan-to-map's between factors, per scan, where the scan is not degenerate "
        "(match_covariance): x and y (m), yaw (rad); the robust spread (1.48 "
        "MAD) of its step errors against the corrected poses, first 300 scans of Intel (x, y, yaw "
        "0.022, 0.019 m, 0.0079 rad) and of Freiburg 079 every 4th (0.020, 0.022, 0.0078)",
    )
    odom_degenerate_information: float = Field(
        0.10,
        gt=0.0,
        le=0.5,
        description="a direction with a smaller share of the scan's surface normals "
        "(scan_information) is degenerate: scan-to-map's variance along it grows by (this share / "
        "its share)^2, at most 50x (7x the sigma), and the odometry carries the motion. Below the "
        "5th percentile of Intel's scans (0.089; Freiburg 079: 0.20), above a featureless "
        "corridor's 0.015",
    )
    loop_sigmas: tuple[float, float, float] = Field(
        (0.10, 0.10, 0.02), description="x, y (m), yaw (rad)"
    )
    map_resolution: float = Field(0.05, gt=0.005, le=1.0, description="occupancy grid cell, m")
    map_max_range: float = Field(12.0, gt=0.5, le=100.0, description="beams integrated up to, m")
    odometry: Literal["auto", "none"] = Field(
        "auto",
        description="auto: the robot's odometry, where the input has it, predicts each scan and "
        "ties consecutive poses (as Cartographer and slam_toolbox); none: scans only",
    )
    odometry_noise: OdometryNoise = OdometryNoise()  # the odometry factors' covariance
    odometry_cauchy: float = Field(
        3.0,
        gt=0.0,
        le=100.0,
        description="the odometry factors' Cauchy width, standard deviations: Intel's errors under "
        "odometry_noise have NEES 1, so 3 leaves normal ones nearly Gaussian, while a gross one "
        "(Freiburg 079's forward-for-reverse, 0.6-0.8 m, 20 sigma) loses 98 % of its weight",
    )


# --------------------------------------------------------------------------------------------
# Correlative scan matching on a likelihood field


class LikelihoodField:
    """``exp(-d^2 / 2 sigma^2)`` of the distance ``d`` to the nearest target point, on a grid."""

    def __init__(
        self, points: np.ndarray, resolution: float, sigma: float, margin: float = 1.0
    ) -> None:
        self.resolution = resolution
        self.origin = points.min(0) - margin
        shape = np.ceil((points.max(0) + margin - self.origin) / resolution).astype(int) + 1
        occupied = np.ones((shape[1], shape[0]), bool)  # rows = y
        ij = np.floor((points - self.origin) / resolution).astype(int)
        occupied[ij[:, 1], ij[:, 0]] = False
        d = ndimage.distance_transform_edt(occupied) * resolution
        self.values = np.exp(-0.5 * (d / sigma) ** 2).astype(np.float32)

    def score(self, points: np.ndarray) -> np.ndarray:
        """Mean likelihood of point sets ``(..., P, 2)``; outside the grid counts as 0."""
        ij = np.floor((points - self.origin) / self.resolution).astype(np.int64)
        h, w = self.values.shape
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < w) & (ij[..., 1] >= 0) & (ij[..., 1] < h)
        v = self.values[np.clip(ij[..., 1], 0, h - 1), np.clip(ij[..., 0], 0, w - 1)]
        return np.where(inside, v, 0.0).mean(axis=-1)


def correlative_search(
    field: LikelihoodField,
    points: np.ndarray,
    centre: np.ndarray,
    half_xy: float,
    step_xy: float,
    half_yaw: float,
    step_yaw: float,
    prior: np.ndarray | None = None,
    prior_weights: tuple[float, float] = (0.0, 0.0),
    keep: int = 1,
) -> list[tuple[float, float, np.ndarray]]:
    """The ``keep`` best poses of ``points`` (sensor frame) in the field, exhaustively over a window.

    As in Cartographer's matcher, a candidate pays for its distance from a ``prior`` pose (per
    metre, per radian), so that in a corridor, where many poses fit equally well, the predicted
    one wins. Returns ``(value, score, pose)`` best first: value = score - penalty, score = mean
    likelihood.
    """
    offsets = np.arange(-half_xy, half_xy + 1e-9, step_xy)
    txy = np.stack(np.meshgrid(offsets, offsets), -1).reshape(-1, 2)
    prior = np.asarray(centre if prior is None else prior, float)
    cost_xy = prior_weights[0] * np.hypot(
        centre[0] + txy[:, 0] - prior[0], centre[1] + txy[:, 1] - prior[1]
    )
    found = []
    for dyaw in np.arange(-half_yaw, half_yaw + 1e-12, step_yaw):
        yaw = centre[2] + dyaw
        rotated = se2.transform_points(np.array([centre[0], centre[1], yaw]), points)
        scores = field.score(rotated[None] + txy[:, None, :])
        value = scores - cost_xy - prior_weights[1] * abs(se2.wrap(yaw - prior[2]))
        for k in np.argsort(-value)[: 3 * keep]:
            found.append(
                (
                    float(value[k]),
                    float(scores[k]),
                    np.array([centre[0] + txy[k, 0], centre[1] + txy[k, 1], se2.wrap(yaw)]),
                )
            )
    found.sort(key=lambda f: -f[0])
    return _distinct(found, keep, 2 * step_xy, 3 * step_yaw)


def _distinct(found: list, keep: int, min_xy: float, min_yaw: float) -> list:
    """The best ``keep`` candidates no two of which are within ``min_xy`` and ``min_yaw`` (the
    neighbours of one peak are not separate hypotheses)."""
    picked: list = []
    for cand in found:
        p = cand[2]
        if all(
            np.hypot(*(p[:2] - q[2][:2])) > min_xy or abs(se2.wrap(p[2] - q[2][2])) > min_yaw
            for q in picked
        ):
            picked.append(cand)
            if len(picked) == keep:
                break
    return picked


class Matcher:
    """Coarse-to-fine correlative search on a target point set (Cartographer's real-time CSM).

    A pyramid of likelihood fields, 0.2 / 0.1 / 0.05 m cells, blurred in proportion (wide basins
    at the top, sharp at the bottom). The coarsest level keeps several distinct candidates (one
    greedy choice there can pick the wrong basin); each is refined through the finer levels.
    A max-pooled bound (exact branch and bound) was tried and did worse: with a 180 deg laser it
    reaches poses that fit the local map better than the true one.
    """

    LEVELS = (
        (0.20, 0.30, np.radians(2.0)),
        (0.10, 0.15, np.radians(1.0)),
        (0.05, 0.07, np.radians(0.25)),
    )

    def __init__(self, target: np.ndarray) -> None:
        self.fields = [LikelihoodField(target, res, sigma) for res, sigma, _ in self.LEVELS]

    def match(
        self,
        points: np.ndarray,
        centre: np.ndarray,
        half_xy: float,
        half_yaw: float,
        prior: np.ndarray | None = None,
        prior_weights: tuple[float, float] = (0.0, 0.0),
        candidates: int = 8,
    ) -> tuple[np.ndarray, float]:
        """Best pose in the window around ``centre`` and its fine likelihood score in [0, 1]."""
        found = self.match_all(points, centre, half_xy, half_yaw, prior, prior_weights, candidates)
        return (found[0][2], found[0][1]) if found else (np.asarray(centre, float), 0.0)

    def match_all(
        self,
        points: np.ndarray,
        centre: np.ndarray,
        half_xy: float,
        half_yaw: float,
        prior: np.ndarray | None = None,
        prior_weights: tuple[float, float] = (0.0, 0.0),
        candidates: int = 8,
    ) -> list[tuple[float, float, np.ndarray]]:
        """Every coarse candidate refined: ``(value, score, pose)``, best value first."""
        found = []
        for _, _, pose in self._search(
            0, points, centre, half_xy, half_yaw, prior, prior_weights, candidates
        ):
            for level in range(1, len(self.LEVELS)):
                prev_res, _, prev_yaw = self.LEVELS[level - 1]
                value, score, pose = self._search(
                    level, points, pose, prev_res, prev_yaw, prior, prior_weights, 1
                )[0]
            found.append((value, score, pose))
        return sorted(found, key=lambda f: -f[0])

    def _search(
        self,
        level: int,
        points: np.ndarray,
        centre: np.ndarray,
        half_xy: float,
        half_yaw: float,
        prior: np.ndarray | None,
        prior_weights: tuple[float, float],
        keep: int,
    ) -> list:
        res, _, step_yaw = self.LEVELS[level]
        step_xy = res / 2 if level == len(self.LEVELS) - 1 else res
        return correlative_search(
            self.fields[level],
            points,
            centre,
            half_xy,
            step_xy,
            half_yaw,
            step_yaw,
            prior,
            prior_weights,
            keep,
        )


# --------------------------------------------------------------------------------------------
# kiss-icp pieces on planar points


def _kiss_config(cfg: BaselineConfig) -> KISSConfig:
    """kiss-icp's config for the local map, the submaps and ICP: this baseline's voxel and range window."""
    return kiss_icp_config(cfg.voxel_size, cfg.min_range, cfg.max_range)


def downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """kiss-icp's voxel filter on planar points."""
    if len(points) == 0:
        return points
    return voxel_down_sample(planar_xyz(points), voxel)[:, :2]


class ScanToMapOdometry:
    """kiss-icp scan-to-map odometry with a correlative start: poses of the laser in the odom frame."""

    def __init__(self, cfg: BaselineConfig) -> None:
        self.cfg = cfg
        kc = _kiss_config(cfg)
        self.local_map = get_voxel_hash_map(kc)
        self.registration = get_registration(kc)
        self.poses: list[np.ndarray] = []
        self.scores: list[float] = []
        self.yaw_disagreement: deque[float] = deque(maxlen=cfg.yaw_agreement_scans)  # rad

    def register(self, points: np.ndarray, motion: np.ndarray | None = None) -> np.ndarray:
        """Pose of a scan (points ``(P, 2)`` in the laser frame) in the odometry frame.

        ``motion``: the laser's motion since the previous scan by the robot's odometry, if known:
        the prediction, instead of the last motion again.
        """
        cfg = self.cfg
        frame = downsample(points, 0.5 * cfg.voxel_size)
        guess = self._predict(motion)
        if not self.poses or self.local_map.empty() or len(frame) < 10:
            pose = guess
            self.scores.append(float("nan"))
        else:
            source = downsample(frame, 1.5 * cfg.voxel_size)
            target = self.local_map.point_cloud()[:, :2]
            near = np.hypot(*(target - guess[:2]).T) <= cfg.match_range
            pose, score = guess, float("nan")
            if near.sum() >= 10:
                matcher = Matcher(target[near])
                probe = match_points(source, cfg.match_range)
                last = self.poses[-1]
                if motion is None:
                    # One window spanning "the last motion again" and "standing still": logs that
                    # keep one scan per 0.5 m or 30 deg stop and turn between scans.
                    step = se2.between(last, guess)
                    centre = se2.compose(last, 0.5 * step)
                    half_xy = cfg.search_xy + 0.5 * float(np.hypot(step[0], step[1]))
                    half_yaw = np.radians(cfg.search_yaw_deg) + 0.5 * abs(float(step[2]))
                else:  # the odometry measured the motion: search around it
                    centre, half_xy, half_yaw = guess, cfg.search_xy, np.radians(cfg.search_yaw_deg)
                weights = cfg.prior_weights if motion is None else self._odometry_weights()
                pose, score = matcher.match(
                    probe,
                    centre,
                    half_xy,
                    half_yaw,
                    guess,
                    weights,
                    cfg.coarse_candidates,
                )
                if score < (cfg.min_score if motion is None else cfg.odometry_min_score):
                    pose, score = self._retry(matcher, probe, last, motion, pose, score, points)
                pose = polish(self.registration, source, self.local_map, pose, cfg)
                if motion is not None and score >= cfg.odometry_min_score:
                    # the polished (prior-free) heading step against the odometry's
                    turn = se2.wrap(pose[2] - last[2])
                    self.yaw_disagreement.append(abs(float(se2.wrap(turn - motion[2]))))
            self.scores.append(score)
        self.local_map.update(planar_xyz(frame), se2.to_matrix(pose))
        self.poses.append(pose)
        return pose

    def _odometry_weights(self) -> tuple[float, float]:
        """The prior weights around the odometry's prediction, the yaw's scaled by how well the
        odometry's heading has agreed with the matched scans (``yaw_agreement_deg``)."""
        xy, yaw = self.cfg.odometry_prior_weights
        agree = self.cfg.yaw_agreement_deg
        if agree is None or len(self.yaw_disagreement) < 5:
            return xy, yaw
        spread = float(np.median(self.yaw_disagreement))
        return xy, yaw * min(1.0, np.radians(agree) / max(spread, 1e-9))

    def _retry(
        self,
        matcher: Matcher,
        probe: np.ndarray,
        last: np.ndarray,
        motion: np.ndarray | None,
        pose: np.ndarray,
        score: float,
        points: np.ndarray,
    ) -> tuple[np.ndarray, float]:
        """A poor match: the wide window around the last pose, without the prediction, taken if it
        scores ``wide_margin`` more. A scan that mostly sees new space scores low at its true pose
        too; a far-away pose must fit clearly better before it is believed. Around the odometry's
        prediction a poor score is how its gross errors show (Freiburg 079's reports driving
        forward while the robot reverses); there the retry is tried only where its window
        holds the prediction (a motion up to ``wide_xy``): beyond, the odometry's pose lies outside
        it, and in a corridor with periodic features it can only find the aliases a period back
        (Infinite Corridor, every 2nd scan, 2.07 m per scan median: 25 of 28 retries taken 2.8-4.5 m off,
        ATE 48.7 m). The other logs' odometry moves at most 0.64 m (Freiburg 079, every 4th scan),
        1.19 (Intel), 0.99 (Seattle), 1.12 m (Freiburg 101) per scan. Nor is it tried where the
        scan (``points``, in scan order) is degenerate (``odom_degenerate_information``): along a
        featureless corridor the scan cannot overrule the odometry, and a scan seeing past the
        map's end fits better further back (test: a featureless corridor, 1.04 m off at the
        retry threshold 0.70)."""
        cfg = self.cfg
        if motion is not None and (
            np.hypot(motion[0], motion[1]) > cfg.wide_xy
            or np.linalg.eigvalsh(scan_information(points))[0] < cfg.odom_degenerate_information
        ):
            return pose, score
        wide, wide_score = matcher.match(
            probe, last, cfg.wide_xy, np.radians(cfg.wide_yaw_deg), candidates=cfg.coarse_candidates
        )
        return (wide, wide_score) if wide_score > score + cfg.wide_margin else (pose, score)

    def _predict(self, motion: np.ndarray | None) -> np.ndarray:
        """The odometry's motion from the last pose, else constant velocity: the last motion again."""
        if not self.poses:
            return np.zeros(3)
        if motion is not None:
            return se2.compose(self.poses[-1], motion)
        if len(self.poses) == 1:
            return self.poses[-1]
        return se2.compose(self.poses[-1], se2.between(self.poses[-2], self.poses[-1]))


def match_points(points: np.ndarray, reach: float, count: int = 200) -> np.ndarray:
    """At most ``count`` points within ``reach``, evenly along the scan: the correlative search's probe."""
    points = points[np.hypot(*points.T) <= reach] if len(points) else points
    return points[:: max(1, int(np.ceil(len(points) / count)))]


def icp(registration, source: np.ndarray, voxel_map, guess: np.ndarray, sigma: float) -> np.ndarray:
    """kiss-icp point-to-point ICP of planar ``source`` points against a voxel map, from ``guess``."""
    m = registration.align_points_to_map(
        planar_xyz(source), voxel_map, se2.to_matrix(guess), 3 * sigma, sigma
    )
    return se2.from_matrix(m)


def polish(
    registration, source: np.ndarray, voxel_map, pose: np.ndarray, cfg: BaselineConfig
) -> np.ndarray:
    """ICP from the correlative match, kept only if it stays near it.

    kiss-icp solves in 3-D: on planar points that are nearly collinear (a corridor) roll about the
    line is free and the planar part of its answer can swing by degrees; the correlative match is
    already good to its 0.025 m / 0.25 deg grid, so ICP may only polish it.
    """
    refined = icp(registration, source, voxel_map, pose, cfg.icp_sigma)
    move = se2.between(pose, refined)
    if np.hypot(move[0], move[1]) <= cfg.icp_max_move[0] and abs(move[2]) <= np.radians(
        cfg.icp_max_move[1]
    ):
        return refined
    return pose


# --------------------------------------------------------------------------------------------
# Submaps and loop closure


@dataclass
class Submap:
    """Consecutive scans' points in the frame of the first (the anchor scan)."""

    anchor: int  # scan index
    last: int  # last scan index in it
    points: np.ndarray  # (P, 2) in the anchor frame
    _matcher: Matcher | None = field(default=None, init=False, repr=False)
    _tree: cKDTree | None = field(default=None, init=False, repr=False)
    _voxels: object = field(default=None, init=False, repr=False)

    def matcher(self) -> Matcher:
        if self._matcher is None:
            self._matcher = Matcher(self.points)
        return self._matcher

    def tree(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def voxels(self, cfg: BaselineConfig):
        if self._voxels is None:
            self._voxels = get_voxel_hash_map(_kiss_config(cfg))
            self._voxels.add_points(planar_xyz(self.points))
        return self._voxels


def build_submap(
    anchor: int, last: int, scans: list[np.ndarray], odom: list[np.ndarray], voxel: float
) -> Submap:
    pts = [
        se2.transform_points(se2.between(odom[anchor], odom[k]), scans[k])
        for k in range(anchor, last + 1)
    ]
    return Submap(anchor, last, downsample(np.concatenate(pts), voxel))


def fitness(
    points: np.ndarray, pose: np.ndarray, submap: Submap, tolerance: float = 0.10
) -> tuple[float, float]:
    """Fraction of the scan's points within ``tolerance`` of the submap at ``pose`` (anchor frame),
    and the rms distance of those points (m; nan if none)."""
    d, _ = submap.tree().query(se2.transform_points(pose, points), distance_upper_bound=tolerance)
    near = np.isfinite(d)
    return float(np.mean(near)), float(np.sqrt(np.mean(d[near] ** 2))) if near.any() else float(
        "nan"
    )


# --------------------------------------------------------------------------------------------
# The whole system


@dataclass
class BaselineResult:
    stamps: np.ndarray  # (N,)
    poses: np.ndarray  # (N, 3) base_link in the map frame (optimised)
    odometry: np.ndarray  # (N, 3) base_link from scan-to-map odometry alone
    loops: list[
        Loop
    ]  # i: the submap's anchor scan, j: the scan that saw it again (rel in the anchor frame)
    grid: OccupancyGrid
    frame_ms: np.ndarray  # (N,) compute per scan (odometry + loop closure)
    mount: np.ndarray  # (3,) base_link -> laser
    started: float  # time.time() when the run began

    def summary(self) -> dict:
        return {
            "scans": int(len(self.stamps)),
            "loops": len(self.loops),
            "ms_median": float(np.median(self.frame_ms)),
            "ms_p95": float(np.percentile(self.frame_ms, 95)),
            "ms_max": float(self.frame_ms.max()),
            "total_s": float(self.frame_ms.sum() / 1000.0),
        }


def scan_to_points(ranges: np.ndarray, angles: np.ndarray, cfg: BaselineConfig) -> np.ndarray:
    """Finite returns within [min_range, max_range] as points ``(P, 2)`` in the laser frame."""
    ok = np.isfinite(ranges) & (ranges >= cfg.min_range) & (ranges <= cfg.max_range)
    return np.column_stack([ranges[ok] * np.cos(angles[ok]), ranges[ok] * np.sin(angles[ok])])


def scan_information(points: np.ndarray, gap: float = 0.3) -> np.ndarray:
    """``(2, 2)`` mean of ``n n^T`` over the scan's surface normals (each from its two neighbours
    along the scan, if within ``2 * gap``); trace 1 if any. A direction the normals do not span
    (along a corridor's walls) has an eigenvalue near 0: the scan cannot fix the pose along it."""
    d = points[2:] - points[:-2]
    length = np.hypot(d[:, 0], d[:, 1])
    ok = (length > 1e-9) & (length < 2 * gap)
    if not ok.any():
        return np.zeros((2, 2))
    n = np.column_stack([-d[ok, 1], d[ok, 0]]) / length[ok, None]
    return n.T @ n / len(n)


def match_covariance(points: np.ndarray, cfg: BaselineConfig) -> np.ndarray:
    """Covariance of scan-to-map's step to this scan (its frame): ``odom_sigmas``, larger along a
    direction the scan's normals hardly span (``odom_degenerate_information``)."""
    w, v = np.linalg.eigh(scan_information(points))
    t = cfg.odom_degenerate_information
    grow = np.maximum(1.0, (t / np.maximum(w, t / np.sqrt(50))) ** 2)  # steep: real scans keep it
    cov = np.zeros((3, 3))
    cov[:2, :2] = (v * (cfg.odom_sigmas[0] ** 2 * grow)) @ v.T
    cov[2, 2] = cfg.odom_sigmas[1] ** 2
    return cov


def odometry_at(odom: OdomStream, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A recording's odometry at the scan stamps: base_link poses ``(N, 3)`` in ``odom``
    (interpolated) and which intervals between scans it spans ``(N - 1,)``."""
    stamps = np.asarray(stamps, float)
    poses = se2.interpolate(odom.stamps, odom.poses, stamps)
    inside = (stamps >= odom.stamps[0]) & (stamps <= odom.stamps[-1])
    return poses, inside[:-1] & inside[1:]


def run_baseline(
    stamps: np.ndarray,
    ranges: np.ndarray,
    angles: np.ndarray,
    cfg: BaselineConfig | None = None,
    mount: np.ndarray | None = None,
    progress: Callable[[int, int], None] | None = None,
    stop: Stop | None = None,
    odometry: tuple[np.ndarray, np.ndarray] | None = None,
) -> BaselineResult:
    """SLAM on scans ``ranges (N, B)`` along ``angles (B,)`` in the laser frame (+inf = no return).

    ``mount`` is base_link -> laser; the returned poses are base_link's, starting at the origin.
    ``odometry``: the robot's odometry at the scans, base_link poses ``(N, 3)`` in its own frame
    and which intervals it measured ``(N - 1,)`` (:func:`odometry_at`,
    ``CarmenOdometry.at_scans``); unless ``cfg.odometry`` is "none", each measured motion predicts
    the scan and is a between factor with ``cfg.odometry_noise``.
    Once ``stop`` is set, the scans taken so far (at least one) are optimised and mapped.
    """
    started = time.time()
    cfg = cfg or BaselineConfig()
    mount = np.zeros(3) if mount is None else np.asarray(mount, float)
    stamps, ranges, angles = (
        np.asarray(stamps, float),
        np.asarray(ranges, float),
        np.asarray(angles, float),
    )
    if (
        ranges.ndim != 2
        or angles.ndim != 1
        or ranges.shape[1] != len(angles)
        or len(ranges) != len(stamps)
    ):
        raise ValueError(
            f"scans {ranges.shape}, angles {angles.shape}, stamps {stamps.shape} do not fit"
        )
    motions = _laser_motions(odometry, mount, len(stamps)) if cfg.odometry == "auto" else None
    odometry = ScanToMapOdometry(cfg)
    graph = PoseGraph(incremental=True)
    loop_cov = np.diag(np.square(cfg.loop_sigmas))
    scans: list[np.ndarray] = []
    submaps: list[Submap] = []
    loops: list[Loop] = []
    frame_ms = np.zeros(len(stamps))
    for k in range(len(stamps)):
        t0 = time.perf_counter()
        points = scan_to_points(ranges[k], angles, cfg)
        scans.append(points)
        motion = None if motions is None or k == 0 else motions[k - 1]
        pose = odometry.register(points, motion)
        if k == 0:
            graph.add_pose(0, pose)
            graph.add_prior(0, pose, np.diag([1e-6, 1e-6, 1e-8]))
        else:
            rel = se2.between(odometry.poses[k - 1], pose)
            graph.add_pose(k, se2.compose(graph.pose(k - 1), rel))
            graph.add_between(k - 1, k, rel, match_covariance(points, cfg))
            if motion is not None:
                cov = cfg.odometry_noise.covariance(motion)
                graph.add_between(k - 1, k, motion, cov, "cauchy", cfg.odometry_cauchy)
        if (k + 1) % cfg.submap_scans == 0:
            submaps.append(
                build_submap(k + 1 - cfg.submap_scans, k, scans, odometry.poses, cfg.voxel_size)
            )
        graph.update()
        if k % cfg.loop_every == 0 and len(points) >= 20:
            found = _close_loops(k, points, graph, submaps, cfg, loop_cov)
            for loop in found:
                graph.add_loop(loop.i, loop.j, loop.rel, loop.cov)
            if found:
                graph.update()
                loops.extend(found)
        frame_ms[k] = 1000.0 * (time.perf_counter() - t0)
        if progress is not None:
            progress(k + 1, len(stamps))
        if stop is not None and stop.is_set():
            break
    n = len(scans)
    if loops:
        graph.optimize()
    laser_poses = graph.estimate()
    unmount = se2.inverse(mount)
    poses = se2.compose(laser_poses, unmount)
    grid = OccupancyGrid(cfg.map_resolution)
    for k in range(n):
        grid.integrate(laser_poses[k], ranges[k], angles, max_range=cfg.map_max_range)
    odom = se2.compose(np.array(odometry.poses), unmount)
    return BaselineResult(stamps[:n], poses, odom, loops, grid, frame_ms[:n], mount, started)


def _laser_motions(
    odometry: tuple[np.ndarray, np.ndarray] | None, mount: np.ndarray, n: int
) -> list[np.ndarray | None] | None:
    """The laser's motion between consecutive scans by the robot's odometry (None where the
    odometry did not measure it); None without odometry."""
    if odometry is None:
        return None
    poses, covered = (np.asarray(a) for a in odometry)
    if poses.shape != (n, 3) or covered.shape != (n - 1,):
        raise ValueError(
            f"odometry poses {poses.shape} and covered {covered.shape} do not fit {n} scans"
        )
    laser = se2.compose(poses, mount)
    rel = se2.between(laser[:-1], laser[1:])
    return [r if ok else None for r, ok in zip(rel, covered.astype(bool))]


def submap_distance(nodes: np.ndarray, submap: Submap, xy: np.ndarray) -> float:
    """m from ``xy`` to the submap's nearest scan (``nodes``: every scan's pose). Not to its
    points' centre: a submap of a long corridor spans 40 m (20 scans of 2 m), and its centre lies
    far from most of them."""
    return float(np.hypot(*(nodes[submap.anchor : submap.last + 1, :2] - xy).T).min())


def _close_loops(
    k: int,
    points: np.ndarray,
    graph: PoseGraph,
    submaps: list[Submap],
    cfg: BaselineConfig,
    cov: np.ndarray,
) -> list[Loop]:
    """Match scan ``k`` against the nearest older submaps; the accepted matches."""
    nodes = graph.estimate()
    current = nodes[k]
    recent = k - 2 * cfg.submap_scans  # the latest submaps are already tied in by odometry
    candidates = []
    for s in submaps:
        if s.last > recent:
            continue
        d = submap_distance(nodes, s, current[:2])
        if d <= cfg.loop_radius:
            candidates.append((d, s))
    candidates.sort(key=lambda c: c[0])
    source = downsample(points, 1.5 * cfg.voxel_size)
    probe = match_points(source, cfg.match_range)
    gate = chi2_ppf(cfg.loop_gate, 3)
    found = []
    registration = get_registration(_kiss_config(cfg))
    for _, s in candidates[: cfg.loop_candidates]:
        guess = se2.between(nodes[s.anchor], current)
        peaks = s.matcher().match_all(
            probe,
            guess,
            cfg.loop_xy,
            np.radians(cfg.loop_yaw_deg),
            candidates=cfg.coarse_candidates,
        )
        if not peaks or _ambiguous(peaks, cfg):
            continue
        pose = peaks[0][2]
        pose = polish(registration, source, s.voxels(cfg), pose, cfg)
        fit, rms = fitness(source, pose, s)
        if fit >= cfg.loop_fitness and loop_disagreement(graph, s.anchor, k, pose, cov) <= gate:
            found.append(Loop(s.anchor, k, pose, cov, fit, rms, None))
    return found


def loop_disagreement(graph: PoseGraph, i: int, j: int, rel: np.ndarray, cov: np.ndarray) -> float:
    """Squared Mahalanobis distance of the loop ``rel`` (pose j in pose i's frame, covariance
    ``cov``) from the graph's estimate, with both poses' marginals: pose i's carried into j's
    frame, their correlation left out (it would shrink the sum)."""
    pred = se2.between(graph.pose(i), graph.pose(j))
    s = se2.propagate(graph.marginal_covariance(i), pred, graph.marginal_covariance(j) + cov)
    return float(se2.nees(pred[None], s[None], np.asarray(rel)[None])[0])


def _ambiguous(peaks: list[tuple[float, float, np.ndarray]], cfg: BaselineConfig) -> bool:
    """Whether another place (over ``loop_alias_xy`` from the best peak) scores nearly as well."""
    best = peaks[0]
    return any(
        np.hypot(*(p[2][:2] - best[2][:2])) > cfg.loop_alias_xy
        and p[1] >= cfg.loop_ambiguity * best[1]
        for p in peaks[1:]
    )


def save_result(
    result: BaselineResult,
    out_dir: str | Path,
    extra: dict | None = None,
    status: str = FINISHED,
    reason: str | None = None,
) -> dict[str, Any]:
    """SPEC section 3 outputs of a baseline run: trajectory.tum, map.pgm/yaml, map.png, run.json
    (with ``status``); returns run.json's content. Each output is written even if another fails;
    then an ``OutputError``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    outputs = Outputs(out)
    outputs.write(
        "trajectory.tum", lambda: write_tum(out / "trajectory.tum", result.stamps, result.poses)
    )
    outputs.write(("map.pgm", "map.yaml"), lambda: result.grid.save(out))
    outputs.write(
        "map.png",
        lambda: result.grid.save_png(
            out / "map.png", {"lidar baseline": se2.compose(result.poses, result.mount)}
        ),
    )
    s = result.summary()
    timings = {
        "scan": {
            "frames": s["scans"],
            "median_ms": s["ms_median"],
            "p95_ms": s["ms_p95"],
            "max_ms": s["ms_max"],
        }
    }
    run = run_metadata(
        "lidar",
        result.started,
        timings,
        status,
        reason,
        method="lidar-baseline",
        **s,
        loops_detail=[[lp.i, lp.j, round(lp.fitness, 3)] for lp in result.loops],
        **(extra or {}),
    )
    return require_outputs(outputs.finish(run), out)


def run_into(
    out_dir: str | Path,
    stamps: np.ndarray,
    ranges: np.ndarray,
    angles: np.ndarray,
    cfg: BaselineConfig,
    mount: np.ndarray | None,
    extra: dict,
    progress: Callable[[int, int], None] | None = None,
    stop: Stop | None = None,
    odometry: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[BaselineResult, dict[str, Any]]:
    """:func:`run_baseline` into the run folder ``out_dir``: run.json says ``running`` before the
    first scan and ``failed`` (and why) if the run fails; then :func:`save_result`, ``finished``
    or, stopped early, ``interrupted`` with the scans taken so far. Returns the result and
    run.json's content."""
    out, start = Path(out_dir), time.time()
    out.mkdir(parents=True, exist_ok=True)

    def write_status(status: str, reason: str | None = None) -> None:
        meta = run_metadata("lidar", start, {}, status, reason, method="lidar-baseline", **extra)
        Outputs(out).finish(meta)

    write_status(RUNNING)
    try:
        result = run_baseline(stamps, ranges, angles, cfg, mount, progress, stop, odometry)
    except BaseException as err:
        write_after_failure(err, write_status)
        raise
    if len(result.stamps) < len(stamps):
        return result, save_result(result, out, extra, INTERRUPTED, stop.reason)
    return result, save_result(result, out, extra)
