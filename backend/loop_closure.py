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

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from backend.scan_to_map import LocalMap, Match, ScanMatcher, one_per_voxel
from egst_graph import se2


@dataclass(frozen=True)
class Loop:
    """Pose ``j`` seen from pose ``i`` is ``rel``, found by place recognition and verified."""

    i: int
    j: int
    rel: np.ndarray
    cov: np.ndarray
    descriptor_distance: float
    match: Match


def polar_descriptor(points: np.ndarray, rings: int, sectors: int, max_range: float) -> np.ndarray:
    """(rings, sectors) occupancy of points given in the keyframe's own frame."""
    d = np.zeros((rings, sectors))
    if len(points) == 0:
        return d
    r = np.linalg.norm(points, axis=1)
    ok = r < max_range
    ring = (r[ok] / max_range * rings).astype(int)
    sector = ((np.arctan2(points[ok, 1], points[ok, 0]) + np.pi) / (2 * np.pi) * sectors).astype(int) % sectors
    d[ring, sector] = 1.0
    return d


def descriptor_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """Smallest mean column cosine distance over sector shifts of ``b``, and that shift."""
    sectors = b.shape[1]
    roll = (np.arange(sectors)[None, :] - np.arange(sectors)[:, None]) % sectors  # [s, j]: np.roll by s
    shifts = b[:, roll].transpose(1, 0, 2)  # (S, R, S): every sector shift of b at once
    dot = np.einsum("rs,krs->ks", a, shifts)
    norm = np.linalg.norm(a, axis=0)[None] * np.linalg.norm(shifts, axis=1)
    both = norm > 0
    cos = np.where(both, dot / np.where(both, norm, 1.0), 0.0)
    # columns empty in both count as agreeing; empty in one only, as disagreeing
    empty_both = (np.linalg.norm(a, axis=0)[None] == 0) & (np.linalg.norm(shifts, axis=1) == 0)
    score = 1.0 - (cos.sum(1) + empty_both.sum(1)) / a.shape[1]
    k = int(np.argmin(score))
    return float(score[k]), k


class LoopCloser:
    """Keeps keyframe descriptors and submaps; proposes verified loops for a new keyframe."""

    def __init__(self, matcher: ScanMatcher, rings: int = 10, sectors: int = 60, max_range: float = 5.0,
                 min_separation: int = 60, search_radius: float | None = 4.0, candidates: int = 3, verify: int = 1,
                 max_descriptor_distance: float = 0.4, min_inlier_fraction: float = 0.7,
                 max_rms: float = 0.08, min_coverage: float = 0.85, voxel_size: float = 0.1) -> None:
        self.matcher = matcher
        self.rings, self.sectors, self.max_range = rings, sectors, max_range
        self.min_separation = min_separation  # frames: recent keyframes are neighbours, not loops
        self.search_radius = search_radius  # m around the current estimate; None: anywhere
        self.candidates = candidates  # nearest by ring occupancy, scored by the full descriptor ...
        self.verify = verify  # ... of which this many best are registered: the costly step, bounded per keyframe
        self.max_descriptor_distance = max_descriptor_distance
        self.min_inlier_fraction = min_inlier_fraction
        self.max_rms = max_rms
        self.min_coverage = min_coverage
        self.voxel_size = voxel_size
        self._index: list[int] = []
        self._keys: list[np.ndarray] = []  # ring occupancy, rotation invariant
        self._descriptors: list[np.ndarray] = []  # bool: 600 bytes a keyframe, not 4.8 KB
        self._submaps: list[np.ndarray] = []
        self._positions: list[np.ndarray] = []  # keyframe estimates, for the search radius

    def __len__(self) -> int:
        return len(self._index)

    def _thin(self, points: np.ndarray, voxel: float | None = None) -> np.ndarray:
        """One point per voxel: the fractions below then measure wall length, not beam density."""
        return points[np.sort(one_per_voxel(points, voxel or self.voxel_size))]

    def add(self, index: int, submap: np.ndarray, pose: np.ndarray) -> None:
        """Remember keyframe ``index`` by its submap points (in its own frame) and its pose."""
        submap = self._thin(submap)
        d = polar_descriptor(submap, self.rings, self.sectors, self.max_range)
        self._index.append(index)
        self._descriptors.append(d.astype(bool))
        self._keys.append(d.mean(1))
        self._submaps.append(submap.astype(np.float32))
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
            gone = set(old[:len(old) - most])
            keep = [n for n in keep if n not in gone]
        for name in ("_index", "_keys", "_descriptors", "_submaps", "_positions"):
            values = getattr(self, name)
            setattr(self, name, [values[n] for n in keep])

    def detect(self, index: int, submap: np.ndarray, poses) -> Loop | None:
        """The best verified loop from keyframe ``index`` to an older one, or None.

        ``poses[i]`` is the current estimate of pose i; it is read for ``index`` and for the few
        candidates that get verified (the search radius uses the keyframes' stored positions).
        """
        submap = self._thin(submap)
        if not self._index or len(submap) < self.matcher.min_points:
            return None
        here = poses[index]
        ok = np.asarray(self._index) <= index - self.min_separation
        if self.search_radius is not None:
            ok &= np.linalg.norm(np.asarray(self._positions) - here[:2], axis=1) <= self.search_radius
        old = np.flatnonzero(ok)
        if len(old) == 0:
            return None
        desc = polar_descriptor(submap, self.rings, self.sectors, self.max_range)
        ring_gap = np.abs(np.asarray(self._keys)[old] - desc.mean(1)).sum(1)
        scored = sorted((*descriptor_distance(desc, self._descriptors[n].astype(float)), n)
                        for n in old[np.argsort(ring_gap)[: self.candidates]])
        best: Loop | None = None
        for dist, shift, n in scored[: self.verify]:
            if dist > self.max_descriptor_distance:
                break
            loop = self._verify(n, index, submap, poses, dist, shift)
            if loop is not None and (best is None or loop.match.rms < best.match.rms):
                best = loop
        return best

    def _verify(self, n: int, index: int, submap: np.ndarray, poses, dist: float, shift: int) -> Loop | None:
        """Register the current submap on the old one, from the estimate's guess, then (if that
        fails) from the descriptor's yaw; the first fit that passes every threshold is the loop."""
        i = self._index[n]
        target = LocalMap(voxel_size=self.voxel_size, radius=2 * self.max_range + 1.0)
        target.add(np.zeros(3), self._submaps[n].astype(float))
        from_estimate = se2.between(poses[i], poses[index])
        # roll(b, s) matches a: b's sector k sits at a's sector k + s, so a is rotated by -s sectors from b
        yaw = -shift * 2 * np.pi / self.sectors
        source = self._thin(submap, 2 * self.voxel_size)  # a quarter of the points: the costly ICP is 4x cheaper
        weights = np.ones(len(source))
        for guess in (from_estimate, np.array([from_estimate[0], from_estimate[1], se2.wrap(yaw)])):
            m = self.matcher.register(source, weights, target, guess)
            if (m is not None and m.inlier_fraction >= self.min_inlier_fraction and m.rms <= self.max_rms
                    and self._coverage(m.pose, submap, self._submaps[n]) >= self.min_coverage):
                return Loop(i, index, m.pose, m.cov, dist, m)
        return None

    def _coverage(self, rel: np.ndarray, submap: np.ndarray, old: np.ndarray) -> float:
        """Fraction of the old submap's points, within range of the new pose, that the new submap
        also has (within 2 voxels): the new view must explain the old one too, not just fit in it."""
        here = se2.transform_points(rel, submap)
        reach = np.linalg.norm(old - rel[:2], axis=1) <= self.max_range - 0.5
        if reach.sum() == 0:
            return 0.0
        d, _ = cKDTree(here).query(old[reach], distance_upper_bound=2 * self.voxel_size)
        return float(np.mean(np.isfinite(d)))
