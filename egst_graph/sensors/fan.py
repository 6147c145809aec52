"""Ray casting of fans: many rays that leave (nearly) one point at evenly spaced angles.

Every sensor here casts fans: a LiDAR revolution (720 beams), a label scan (720 beams from the
robot centre), one ultrasonic ping (the rays across its cone). A ray can only hit a segment that
lies inside the angular interval the segment covers as seen from the fan's centre, so instead of
testing every ray against every segment (``raycast.cast``), this module lists, per fan and
segment, the run of beam indices whose direction falls inside that interval (numpy, over all
fans and segments at once), and a small compiled loop intersects only those pairs, in float64
with the arithmetic of ``raycast.cast``. In a room a beam then meets 1 to 3 candidate segments
instead of all of them.

A fan may be imperfect: its rays' origins may lie up to ``spread`` from the centre (the LiDAR
moves during a revolution) and their angles may deviate up to ``slack`` from the nominal
``start + i * step`` (the robot turns during a revolution). Both widen the intervals by a margin
that keeps the result exact: the answer equals ``raycast.cast`` ray by ray.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from egst_graph.raycast import Hits

_TWO_PI = 2.0 * np.pi


def cast_fans(
    origins: np.ndarray,
    angles: np.ndarray,
    start: np.ndarray,
    step: float,
    segments: np.ndarray,
    max_range: float,
    centres: np.ndarray | None = None,
    spread: np.ndarray | float = 0.0,
    slack: np.ndarray | float = 0.0,
) -> Hits:
    """Nearest hit of every ray of ``F`` fans of ``R`` rays each; arrays come back as ``(F, R)``.

    ``origins (F, R, 2)`` and ``angles (F, R)`` are each ray's true origin and world angle;
    ``start (F,)`` and ``step`` the nominal layout (ray i at ``start + i * step``, ``step > 0``);
    ``centres (F, 2)`` (default: the first ray's origin), ``spread`` and ``slack`` bound how far
    the true rays stray from the nominal fan (see the module docstring).
    """
    angles = np.asarray(angles, float)
    n_fans, n_rays = angles.shape
    origins = np.broadcast_to(np.asarray(origins, float), (n_fans, n_rays, 2))
    centres = origins[:, 0] if centres is None else np.asarray(centres, float)
    spread = np.broadcast_to(np.asarray(spread, float), (n_fans,))
    slack = np.broadcast_to(np.asarray(slack, float), (n_fans,))
    start = np.broadcast_to(np.asarray(start, float), (n_fans,))
    shape = (n_fans, n_rays)
    segments = np.asarray(segments, float).reshape(-1, 4)
    keep = _near_segments(centres, float(spread.max(initial=0.0)) + max_range, segments)
    if n_fans == 0 or n_rays == 0 or not keep.any():
        return Hits(np.full(shape, np.inf), np.full(shape, -1, dtype=np.int64), np.zeros(shape))
    seg_ids = np.flatnonzero(keep)
    near = segments[keep]
    fan, seg, first, count = _candidate_intervals(centres, spread, slack, start, step, n_rays, near, max_range)
    dx, dy = np.cos(angles).reshape(-1), np.sin(angles).reshape(-1)
    px, py = np.ascontiguousarray(origins[..., 0]).reshape(-1), np.ascontiguousarray(origins[..., 1]).reshape(-1)
    dist = np.full(n_fans * n_rays, np.inf)
    seg_of = np.full(n_fans * n_rays, -1, dtype=np.int64)
    _nearest_in_runs(fan * n_rays + first, count, seg, px, py, dx, dy, near, dist, seg_of)
    seg_of[dist > max_range] = -1
    dist[dist > max_range] = np.inf
    hit = np.flatnonzero(seg_of >= 0)
    e = near[seg_of[hit], 2:] - near[seg_of[hit], :2]
    cos_inc = np.zeros(n_fans * n_rays)
    cos_inc[hit] = np.abs(dx[hit] * e[:, 1] - dy[hit] * e[:, 0]) / np.hypot(e[:, 0], e[:, 1])
    seg_of[hit] = seg_ids[seg_of[hit]]
    return Hits(dist.reshape(shape), seg_of.reshape(shape), cos_inc.reshape(shape))


@njit(cache=True, nogil=True)
def _nearest_in_runs(first_ray, count, seg, px, py, dx, dy, segments, dist, seg_of):
    """For each run of rays ``first_ray[i] .. + count[i] - 1`` and its segment ``seg[i]``: keep every
    ray's nearest hit in ``dist`` / ``seg_of`` (the same arithmetic as ``raycast.cast``)."""
    for i in range(first_ray.shape[0]):
        s = seg[i]
        ax, ay = segments[s, 0], segments[s, 1]
        ex, ey = segments[s, 2] - ax, segments[s, 3] - ay
        for r in range(first_ray[i], first_ray[i] + count[i]):
            denom = dx[r] * ey - dy[r] * ex
            if denom == 0.0:
                continue
            qx, qy = ax - px[r], ay - py[r]
            t = (qx * ey - qy * ex) / denom
            if t <= 1e-9 or t >= dist[r]:
                continue
            u = (qx * dy[r] - qy * dx[r]) / denom
            if 0.0 <= u <= 1.0:
                dist[r] = t
                seg_of[r] = s


def _near_segments(centres: np.ndarray, reach: float, segments: np.ndarray) -> np.ndarray:
    """Segments whose bounding box comes within ``reach`` of the centres' bounding box."""
    if len(centres) == 0:
        return np.zeros(len(segments), bool)
    lo, hi = centres.min(0) - reach, centres.max(0) + reach
    smin = np.minimum(segments[:, :2], segments[:, 2:])
    smax = np.maximum(segments[:, :2], segments[:, 2:])
    return np.all((smax >= lo) & (smin <= hi), axis=1)


def _candidate_intervals(centres, spread, slack, start, step, n_rays, segments, max_range):
    """Runs of ray indices ``first .. first + count - 1`` of ``fan`` that may hit ``seg``.

    A run never wraps past the fan's last ray: a circular fan's run that would is split in two.
    """
    p0x = segments[None, :, 0] - centres[:, 0:1]  # (F, S) endpoints seen from the centre
    p0y = segments[None, :, 1] - centres[:, 1:2]
    p1x = segments[None, :, 2] - centres[:, 0:1]
    p1y = segments[None, :, 3] - centres[:, 1:2]
    a0 = np.arctan2(p0y, p0x)
    width = (np.arctan2(p1y, p1x) - a0 + np.pi) % _TWO_PI - np.pi
    lo = np.where(width >= 0, a0, a0 + width)  # counter-clockwise start of the covered interval
    width = np.abs(width)
    margin = slack[:, None] + 1e-9
    everywhere = np.zeros(width.shape, bool)
    reachable = True
    if np.any(spread > 0):
        # Rays leave from within `spread` of the centre: directions shift by at most asin(spread / near).
        near = _centre_segment_distance(p0x, p0y, p1x, p1y)
        margin = margin + np.arcsin(np.clip(spread[:, None] / np.maximum(near, 1e-12), 0.0, 1.0))
        everywhere = near <= spread[:, None]  # the centre may be on the segment: any direction can hit
        reachable = near <= max_range + spread[:, None]
    rel = (lo - margin - start[:, None]) % _TWO_PI
    span = width + 2.0 * margin
    first = np.ceil(rel / step - 1e-9).astype(np.int64)
    last = np.floor((rel + span) / step + 1e-9).astype(np.int64)
    if n_rays * step >= _TWO_PI - 1e-9:  # a full circle: a run past the last ray goes on at ray 0
        count = np.minimum(np.maximum(last - first + 1, 0), n_rays)
        full = everywhere | (count == n_rays)
        first = np.where(full, 0, first % n_rays)
        count = np.where(full, n_rays, count)
        wrapped = np.maximum(first + count - n_rays, 0)
        pieces = [(first, count - wrapped), (np.zeros_like(first), wrapped)]
    else:
        # A partial fan covers [0, (R-1) step]; the interval may also reach it after wrapping 2 pi.
        count_a = np.maximum(np.minimum(last, n_rays - 1) - first + 1, 0)
        last_b = np.floor((rel + span - _TWO_PI) / step + 1e-9).astype(np.int64)
        count_b = np.minimum(np.maximum(np.minimum(last_b, n_rays - 1) + 1, 0), first)  # no double counting
        pieces = [(np.where(everywhere, 0, first), np.where(everywhere, n_rays, count_a)),
                  (np.zeros_like(first), np.where(everywhere, 0, count_b))]
    fans, segs, firsts, counts = [], [], [], []
    for f0, c0 in pieces:
        fi, si = np.nonzero(c0 * reachable)
        fans.append(fi)
        segs.append(si)
        firsts.append(f0[fi, si])
        counts.append(c0[fi, si])
    return np.concatenate(fans), np.concatenate(segs), np.concatenate(firsts), np.concatenate(counts)


def _centre_segment_distance(p0x, p0y, p1x, p1y) -> np.ndarray:
    """Distance from the origin to segments given by endpoints relative to it."""
    ex, ey = p1x - p0x, p1y - p0y
    u = np.clip(-(p0x * ex + p0y * ey) / np.maximum(ex * ex + ey * ey, 1e-18), 0.0, 1.0)
    return np.hypot(p0x + u * ex, p0y + u * ey)
