"""Loop closure: recognise a place seen before, verify it by registration, hand the graph a loop.

Place recognition is a scan-context-like polar descriptor of the local submap around a keyframe
(rings x sectors, 1 where a sector of a ring holds a map point): its ring occupancy is rotation
invariant and picks candidates cheaply; the full descriptor compared under every sector shift
scores them and gives a yaw guess. A candidate becomes a loop only if registering the current
submap against the old one (kiss-icp + point-to-line, :mod:`backend.scan_to_map`) puts most
points on the old map with small residuals, and the new submap covers most of the old one (a
view that sees less than the old one would fit anywhere inside it). The graph then gets a robust (Cauchy) factor, so a
closure that still slips through is down-weighted instead of bending the whole map.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from pydantic import Field

from backend.point_grid import PointGrid
from backend.scan_to_map import LocalMap, ScanMatcher, one_per_voxel
from egst_graph import se2
from egst_graph.config import _Section

# Registration targets kept built (kiss-icp map, KD-tree, normals): a keyframe's submap never
# changes, and consecutive keyframes verify against the same few old ones
TARGETS_KEPT = 32


class LoopConfig(_Section):
    """The mapper's ``loops`` section: keyframes, place recognition, verification, the loop factor."""

    enabled: bool = True
    every: int = Field(3, ge=1, le=1000, description="a keyframe every this many frames")
    rings: int = Field(10, ge=1, le=100, description="descriptor rings over the sensor range")
    sectors: int = Field(
        60, ge=4, le=720, description="descriptor sectors over 360 deg (6 deg each)"
    )
    voxel_size: float = Field(
        0.10,
        ge=0.01,
        le=2.0,
        description="m: submaps are kept one point per square of "
        "this side, so inlier and coverage fractions measure wall length, not beam density",
    )
    min_separation: int = Field(
        90, ge=1, description="frames between a keyframe and its loop candidates"
    )
    search_radius: float | None = Field(
        4.0, gt=0.0, description="m around the estimate; null = anywhere"
    )
    candidates: int = Field(
        3, ge=1, le=100, description="keyframes nearest in ring occupancy, scored by the descriptor"
    )
    verify: int = Field(
        1, ge=1, le=100, description="best-scored candidates verified by registration per keyframe"
    )
    max_descriptor_distance: float = Field(0.4, gt=0.0, le=1.0)
    min_inlier_fraction: float = Field(0.7, gt=0.0, le=1.0)
    max_rms: float = Field(0.08, gt=0.0, le=1.0, description="m")
    min_coverage: float = Field(
        0.85, gt=0.0, le=1.0, description="share of the old submap the new one must also show"
    )
    # With the calibrated covariance below, 2 sigmas: the two 10-minute validation recordings
    # 0.257 / 0.290 -> 0.231 / 0.259 m ATE (their loops' errors have a long tail: p90 9-12 deg).
    kernel_width: float = Field(2.0, gt=0.0, le=100.0, description="Cauchy threshold, sigmas")
    # Submap registration claims ~5 mm. With the learned front end's scans, loops kept on two
    # 10-minute validation recordings (seeds 100021-22) are off by 0.22 / 0.14 m and 4.2 / 3.4 deg
    # (median) against the truth: x 3000 (sigma x 55, about 0.23 m / 4.5 deg) makes their median
    # NEES 2.1 / 1.0 (3 dof: 2.37 is consistent); x 100 read 98 / 65 and let them bend the graph.
    cov_scale: float = Field(
        3000.0, gt=0.0, le=1e5, description="inflation of the submap registration covariance"
    )
    rebuild_frames: int = Field(
        30, ge=1, description="recent frames re-inserted into the local map after a loop"
    )
    frozen_spacing: float = Field(
        0.5,
        gt=0.0,
        le=100.0,
        description="m: keyframes that leave a live window are "
        "kept one per square of this side (bounded by the area mapped)",
    )
    frozen_keyframes: int = Field(
        2000, ge=1, description="at most this many frozen keyframes (the newest), about 3 KB each"
    )
    cooldown: int = Field(
        30, ge=0, description="frames after an accepted loop before looking for the next"
    )


@dataclass(frozen=True)
class Loop:
    """A verified loop closure: pose ``j`` seen from the older pose ``i`` is ``rel``.

    ``fitness`` is the share of j's points that registration put on i's map, ``rms`` (m) their
    residual. The mapper's loops come from place recognition (``descriptor_distance``); the LiDAR
    baseline's (``eval.baselines.lidar``) from the position estimate alone (None).
    """

    i: int  # a keyframe, or the anchor scan of a submap
    j: int
    rel: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3) of rel, Pose2 tangent
    fitness: float
    rms: float
    descriptor_distance: float | None


def polar_descriptor(points: np.ndarray, rings: int, sectors: int, max_range: float) -> np.ndarray:
    """(rings, sectors) occupancy of points given in the keyframe's own frame."""
    d = np.zeros((rings, sectors))
    if len(points) == 0:
        return d
    r = np.linalg.norm(points, axis=1)
    ok = r < max_range
    ring = (r[ok] / max_range * rings).astype(int)
    sector = ((np.arctan2(points[ok, 1], points[ok, 0]) + np.pi) / (2 * np.pi) * sectors).astype(
        int
    ) % sectors
    d[ring, sector] = 1.0
    return d


def descriptor_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """Smallest mean column cosine distance over sector shifts of ``b``, and that shift.

    Shift k puts b's column (s - k) mod S under a's column s: their dot product is entry
    (s, (s - k) mod S) of ``a.T @ b``, their norms a's and b's column norms, so no shifted copy
    of b is made (descriptors are 0/1: every dot product and norm is exact, the same numbers as
    the shifted copies' einsum).
    """
    sectors = b.shape[1]
    cols = np.arange(sectors)
    roll = (cols[None, :] - cols[:, None]) % sectors  # [k, s]: b's column under a's s at shift k
    dot = (a.T @ b)[cols[None, :], roll]
    norm_a, norm_b = np.linalg.norm(a, axis=0), np.linalg.norm(b, axis=0)
    norm = norm_a[None] * norm_b[roll]
    both = norm > 0
    cos = np.where(both, dot / np.where(both, norm, 1.0), 0.0)
    # columns empty in both count as agreeing; empty in one only, as disagreeing
    empty_both = (norm_a[None] == 0) & (norm_b[roll] == 0)
    score = 1.0 - (cos.sum(1) + empty_both.sum(1)) / a.shape[1]
    k = int(np.argmin(score))
    return float(score[k]), k


@dataclass(frozen=True)
class Keyframe:
    """A keyframe's submap as the loop closer compares it: one point per voxel, and their polar
    descriptor (made once: the mapper detects from a keyframe, then adds it)."""

    points: np.ndarray  # (N, 2), in the keyframe's own frame
    descriptor: np.ndarray  # (rings, sectors) occupancy


class LoopCloser:
    """Keeps keyframe descriptors and submaps; proposes verified loops for a new keyframe."""

    def __init__(self, cfg: LoopConfig, matcher: ScanMatcher, max_range: float) -> None:
        self.cfg = cfg
        self.matcher = matcher  # registers the candidates, on target maps of its points_per_voxel
        self.max_range = max_range  # m: the submaps' reach, the sensor's range
        self._index: list[int] = []
        self._keys: list[np.ndarray] = []  # ring occupancy, rotation invariant
        self._descriptors: list[np.ndarray] = []  # bool: 600 bytes a keyframe, not 4.8 KB
        self._submaps: list[np.ndarray] = []
        self._positions: list[np.ndarray] = []  # keyframe estimates, for the search radius
        self._targets: OrderedDict[int, LocalMap] = OrderedDict()  # by keyframe, newest use last

    def __len__(self) -> int:
        return len(self._index)

    def _thin(self, points: np.ndarray, voxel: float | None = None) -> np.ndarray:
        """One point per voxel: the fractions below then measure wall length, not beam density."""
        return points[np.sort(one_per_voxel(points, voxel or self.cfg.voxel_size))]

    def keyframe(self, submap: np.ndarray) -> Keyframe:
        """``submap`` (points in the keyframe's frame) as :meth:`detect` and :meth:`add` read it."""
        points = self._thin(submap)
        descriptor = polar_descriptor(points, self.cfg.rings, self.cfg.sectors, self.max_range)
        return Keyframe(points, descriptor)

    def add(self, index: int, key: Keyframe, pose: np.ndarray) -> None:
        """Remember keyframe ``index`` by its submap and its pose."""
        self._index.append(index)
        self._descriptors.append(key.descriptor.astype(bool))
        self._keys.append(key.descriptor.mean(1))
        self._submaps.append(key.points.astype(np.float32))
        self._positions.append(np.asarray(pose[:2], float))

    def refresh(self, poses) -> None:
        """Move the keyframes to their current estimates ``poses[i]`` (after the graph changed)."""
        self._positions = [np.asarray(poses[i][:2], float) for i in self._index]

    def thin_before(self, index: int, spacing: float, most: int) -> None:
        """Of the keyframes before ``index``, keep the first in each ``spacing`` square of their
        positions (a live run revisiting the same rooms keeps as many as the area needs), and of
        those the newest ``most`` (a drifting estimate keeps finding new squares)."""
        seen: set[tuple[int, int]] = set()
        keep = []
        for n, i in enumerate(self._index):
            cell = tuple(np.floor(self._positions[n] / spacing).astype(int).tolist())
            if i >= index or cell not in seen:
                keep.append(n)
                seen.add(cell)
        old = [n for n in keep if self._index[n] < index]
        if len(old) > most:
            gone = set(old[: len(old) - most])
            keep = [n for n in keep if n not in gone]
        for name in ("_index", "_keys", "_descriptors", "_submaps", "_positions"):
            values = getattr(self, name)
            setattr(self, name, [values[n] for n in keep])

    def detect(self, index: int, key: Keyframe, poses) -> Loop | None:
        """The best verified loop from keyframe ``index`` to an older one, or None.

        ``poses[i]`` is the current estimate of pose i; it is read for ``index`` and for the few
        candidates that get verified (the search radius uses the keyframes' stored positions).
        """
        cfg, submap, desc = self.cfg, key.points, key.descriptor
        if not self._index or len(submap) < self.matcher.cfg.min_points:
            return None
        here = poses[index]
        ok = np.asarray(self._index) <= index - cfg.min_separation
        if cfg.search_radius is not None:
            ok &= (
                np.linalg.norm(np.asarray(self._positions) - here[:2], axis=1) <= cfg.search_radius
            )
        old = np.flatnonzero(ok)
        if len(old) == 0:
            return None
        ring_gap = np.abs(np.asarray(self._keys)[old] - desc.mean(1)).sum(1)
        scored = sorted(
            (*descriptor_distance(desc, self._descriptors[n].astype(float)), n)
            for n in old[np.argsort(ring_gap)[: cfg.candidates]]
        )
        best: Loop | None = None
        for dist, shift, n in scored[: cfg.verify]:
            if dist > cfg.max_descriptor_distance:
                break
            loop = self._verify(n, index, submap, poses, dist, shift)
            if loop is not None and (best is None or loop.rms < best.rms):
                best = loop
        return best

    def _verify(
        self, n: int, index: int, submap: np.ndarray, poses, dist: float, shift: int
    ) -> Loop | None:
        """Register the current submap on the old one, from the estimate's guess, then (if that
        fails and the two differ by more than a sector) from the descriptor's yaw; the first fit
        that passes every threshold is the loop."""
        cfg, i = self.cfg, self._index[n]
        target = self._target(n)
        from_estimate = se2.between(poses[i], poses[index])
        # roll(b, s) matches a: b's sector k sits at a's sector k + s, so a is rotated by -s sectors from b
        yaw = -shift * 2 * np.pi / cfg.sectors
        source = self._thin(
            submap, 2 * cfg.voxel_size
        )  # a quarter of the points: the costly ICP is 4x cheaper
        weights = np.ones(len(source))
        guesses = [from_estimate]
        if abs(se2.wrap(yaw - from_estimate[2])) > 2 * np.pi / cfg.sectors:
            guesses.append(np.array([from_estimate[0], from_estimate[1], se2.wrap(yaw)]))
        for guess in guesses:
            m = self.matcher.register(source, weights, target, guess)
            if (
                m is not None
                and m.inlier_fraction >= cfg.min_inlier_fraction
                and m.rms <= cfg.max_rms
                and self._coverage(m.pose, submap, self._submaps[n]) >= cfg.min_coverage
            ):
                return Loop(i, index, m.pose, m.cov, m.inlier_fraction, m.rms, dist)
        return None

    def _target(self, n: int) -> LocalMap:
        """Keyframe ``n``'s submap as a registration target, built on its first use."""
        i = self._index[n]
        target = self._targets.pop(i, None)
        if target is None:
            target = LocalMap(
                self.cfg.voxel_size, 2 * self.max_range + 1.0, self.matcher.cfg.points_per_voxel
            )
            target.add(np.zeros(3), self._submaps[n].astype(float))
        self._targets[i] = target
        if len(self._targets) > TARGETS_KEPT:
            self._targets.popitem(last=False)
        return target

    def _coverage(self, rel: np.ndarray, submap: np.ndarray, old: np.ndarray) -> float:
        """Fraction of the old submap's points, within range of the new pose, that the new submap
        also has (within 2 voxels): the new view must explain the old one too, not just fit in it."""
        here = se2.transform_points(rel, submap)
        reach = np.linalg.norm(old - rel[:2], axis=1) <= self.max_range - 0.5
        if reach.sum() == 0:
            return 0.0
        bound = 2 * self.cfg.voxel_size
        return float(np.mean(PointGrid(here, bound).nearest(old[reach], bound) >= 0))
