"""Ray casting of fans: many rays that leave (nearly) one point at evenly spaced angles.

Every sensor here casts fans: a LiDAR revolution (720 beams), a label scan (720 beams from the
robot centre), one ultrasonic ping (the rays across its cone). A ray can only hit a segment that
lies inside the angular interval the segment covers as seen from the fan's centre, so instead of
testing every ray against every segment (``raycast.cast``), this module lists, per fan and
segment, the few beam indices whose direction falls inside that interval and intersects only
those pairs. In a room a beam then meets 1 to 3 candidate segments instead of all of them.

A fan may be imperfect: its rays' origins may lie up to ``spread`` from the centre (the LiDAR
moves during a revolution) and their angles may deviate up to ``slack`` from the nominal
``start + i * step`` (the robot turns during a revolution). Both widen the intervals by a margin
that keeps the result exact: the answer equals ``raycast.cast`` ray by ray.
"""

from __future__ import annotations

import numpy as np

from egst_graph.raycast import Hits, cast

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
    ray, seg = _expand(fan, seg, first, count, n_rays)
    dx, dy = np.cos(angles).reshape(-1), np.sin(angles).reshape(-1)
    px, py = origins[..., 0].reshape(-1), origins[..., 1].reshape(-1)
    ax, ay = near[:, 0], near[:, 1]
    ex, ey = near[:, 2] - ax, near[:, 3] - ay
    # The pairs in float32 (half the memory traffic), with a little tolerance at segment ends so a
    # ray through a shared vertex cannot slip between two segments; the winners are redone in float64.
    rays32 = np.stack([px, py, dx, dy], axis=1).astype(np.float32)
    segs32 = np.stack([ax, ay, ex, ey], axis=1).astype(np.float32)
    t = _intersect(np.take(rays32, ray, axis=0), np.take(segs32, seg, axis=0), tol=1e-5)
    # Nearest pair per ray in one pass: positive float32 bits order like integers, so pack the
    # distance above the segment index and take the integer minimum.
    key = np.full(n_fans * n_rays, np.int64(np.float32(np.inf).view(np.int32)) << 32)
    np.minimum.at(key, ray, (t.view(np.int32).astype(np.int64) << 32) | seg)
    hit = np.flatnonzero(np.isfinite((key >> 32).astype(np.int32).view(np.float32)))
    s = (key[hit] & 0xFFFFFFFF).astype(np.int64)
    exact = _intersect(np.stack([px[hit], py[hit], dx[hit], dy[hit]], axis=1), np.stack([ax, ay, ex, ey], axis=1)[s])
    dist = np.full(n_fans * n_rays, np.inf)
    seg_of = np.full(n_fans * n_rays, -1, dtype=np.int64)
    dist[hit], seg_of[hit] = exact, seg_ids[s]
    # A winner that float64 rejects (a ray grazing past a lone segment end, within the tolerance):
    # recast those few rays exactly.
    redo = hit[~np.isfinite(exact)]
    if len(redo):
        again = cast(np.stack([px[redo], py[redo]], axis=1), angles.reshape(-1)[redo], near, max_range)
        dist[redo], seg_of[redo] = again.distance, np.where(again.segment >= 0, seg_ids[again.segment], -1)
    seg_of[dist > max_range] = -1
    dist[dist > max_range] = np.inf
    hit = np.flatnonzero(seg_of >= 0)
    e = segments[seg_of[hit], 2:] - segments[seg_of[hit], :2]
    cos_inc = np.zeros(n_fans * n_rays)
    cos_inc[hit] = np.abs(dx[hit] * e[:, 1] - dy[hit] * e[:, 0]) / np.hypot(e[:, 0], e[:, 1])
    return Hits(dist.reshape(shape), seg_of.reshape(shape), cos_inc.reshape(shape))


def _near_segments(centres: np.ndarray, reach: float, segments: np.ndarray) -> np.ndarray:
    """Segments whose bounding box comes within ``reach`` of the centres' bounding box."""
    if len(centres) == 0:
        return np.zeros(len(segments), bool)
    lo, hi = centres.min(0) - reach, centres.max(0) + reach
    smin = np.minimum(segments[:, :2], segments[:, 2:])
    smax = np.maximum(segments[:, :2], segments[:, 2:])
    return np.all((smax >= lo) & (smin <= hi), axis=1)


def _candidate_intervals(centres, spread, slack, start, step, n_rays, segments, max_range):
    """Per (fan, segment): the run of ray indices ``first .. first + count - 1`` (mod R) that may hit it."""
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


def _expand(fan, seg, first, count, n_rays):
    """Flat ray index and segment index of every candidate pair (runs do not wrap)."""
    offsets = np.cumsum(count) - count
    ray = np.repeat(fan * n_rays + first - offsets, count) + np.arange(int(count.sum()))
    return ray, np.repeat(seg, count)


def _intersect(rays: np.ndarray, segs: np.ndarray, tol: float = 0.0) -> np.ndarray:
    """Distance along each ray ``p + t d`` (rows px, py, dx, dy) to its paired segment ``a + u e``
    (rows ax, ay, ex, ey), ``inf`` where it misses."""
    px, py, dx, dy = rays.T
    ax, ay, ex, ey = segs.T
    ax, ay = ax - px, ay - py
    denom = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey - ay * ex) / denom
        u = (ax * dy - ay * dx) / denom
    valid = (t > (0.0 if tol else 1e-9)) & (u >= -tol) & (u <= 1.0 + tol)
    return np.where(valid, t, np.inf)


def _centre_segment_distance(p0x, p0y, p1x, p1y) -> np.ndarray:
    """Distance from the origin to segments given by endpoints relative to it."""
    ex, ey = p1x - p0x, p1y - p0y
    u = np.clip(-(p0x * ex + p0y * ey) / np.maximum(ex * ex + ey * ey, 1e-18), 0.0, 1.0)
    return np.hypot(p0x + u * ex, p0y + u * ey)
