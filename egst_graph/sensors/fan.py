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
    origins = np.asarray(origins, float)
    angles = np.asarray(angles, float)
    n_fans, n_rays = angles.shape
    centres = origins[:, 0] if centres is None else np.asarray(centres, float)
    spread = np.broadcast_to(np.asarray(spread, float), (n_fans,))
    slack = np.broadcast_to(np.asarray(slack, float), (n_fans,))
    dist = np.full(n_fans * n_rays, np.inf)
    seg_of = np.full(n_fans * n_rays, -1, dtype=np.int64)
    cos_inc = np.zeros(n_fans * n_rays)
    if n_fans and n_rays and len(segments):
        fan, seg, first, count = _candidate_intervals(centres, spread, slack, start, step, n_rays,
                                                      segments, max_range)
        ray, seg = _expand(fan, seg, first, count, n_rays)
        d = np.stack([np.cos(angles), np.sin(angles)], axis=-1).reshape(-1, 2)
        t = _intersect(origins.reshape(-1, 2)[ray], d[ray], segments[seg])
        np.minimum.at(dist, ray, t)
        best = np.isfinite(t) & (t == dist[ray])
        seg_of[ray[best]] = seg[best]
        dist = np.where(dist <= max_range, dist, np.inf)
        seg_of[~np.isfinite(dist)] = -1
        hit = seg_of >= 0
        e = segments[seg_of[hit], 2:] - segments[seg_of[hit], :2]
        cos_inc[hit] = np.abs(d[hit, 0] * e[:, 1] - d[hit, 1] * e[:, 0]) / np.hypot(e[:, 0], e[:, 1])
    shape = (n_fans, n_rays)
    return Hits(dist.reshape(shape), seg_of.reshape(shape), cos_inc.reshape(shape))


def _candidate_intervals(centres, spread, slack, start, step, n_rays, segments, max_range):
    """Per (fan, segment): the run of ray indices ``first .. first + count - 1`` (mod R) that may hit it."""
    p0 = segments[None, :, :2] - centres[:, None, :]  # (F, S, 2) endpoints seen from the centre
    p1 = segments[None, :, 2:] - centres[:, None, :]
    a0 = np.arctan2(p0[..., 1], p0[..., 0])
    width = np.arctan2(p0[..., 0] * p1[..., 1] - p0[..., 1] * p1[..., 0], np.sum(p0 * p1, axis=-1))
    lo = np.where(width >= 0, a0, a0 + width)  # counter-clockwise start of the covered interval
    width = np.abs(width)
    near = _centre_segment_distance(p0, p1)
    # Rays leave from within `spread` of the centre: directions shift by at most asin(spread / near).
    margin = np.arcsin(np.clip(spread[:, None] / np.maximum(near, 1e-12), 0.0, 1.0)) + slack[:, None] + 1e-9
    everywhere = near <= spread[:, None]  # the centre may be on the segment: any direction can hit
    rel = (lo - margin - np.asarray(start, float)[:, None]) % _TWO_PI
    span = width + 2.0 * margin
    circular = n_rays * step >= _TWO_PI - 1e-9
    first = np.ceil(rel / step - 1e-9).astype(np.int64)
    last = np.floor((rel + span) / step + 1e-9).astype(np.int64)
    reachable = near <= max_range + spread[:, None]
    if circular:
        count = np.clip(last - first + 1, 0, n_rays)
        count = np.where(everywhere | (span >= _TWO_PI), n_rays, count)
        first = np.where(count == n_rays, 0, first % n_rays)
        pieces = [(first, np.where(reachable, count, 0))]
    else:
        # A partial fan covers [0, (R-1) step]; the interval may also reach it after wrapping 2 pi.
        count_a = np.clip(np.minimum(last, n_rays - 1) - first + 1, 0, None)
        last_b = np.floor((rel + span - _TWO_PI) / step + 1e-9).astype(np.int64)
        count_b = np.clip(np.minimum(last_b, n_rays - 1) + 1, 0, None)
        count_b = np.where(first <= 0, 0, np.minimum(count_b, first))  # no double counting
        count_a = np.where(everywhere, n_rays, count_a)
        first = np.where(everywhere, 0, first)
        count_b = np.where(everywhere, 0, count_b)
        pieces = [(first, np.where(reachable, count_a, 0)), (np.zeros_like(first), np.where(reachable, count_b, 0))]
    fans, segs, firsts, counts = [], [], [], []
    for f0, c0 in pieces:
        fi, si = np.nonzero(c0)
        fans.append(fi)
        segs.append(si)
        firsts.append(f0[fi, si])
        counts.append(c0[fi, si])
    return np.concatenate(fans), np.concatenate(segs), np.concatenate(firsts), np.concatenate(counts)


def _expand(fan, seg, first, count, n_rays):
    """Flat ray index and segment index of every candidate pair."""
    total = int(count.sum())
    offsets = np.cumsum(count) - count
    k = np.arange(total) - np.repeat(offsets, count)
    ray = np.repeat(fan * n_rays, count) + (np.repeat(first, count) + k) % n_rays
    return ray, np.repeat(seg, count)


def _intersect(p: np.ndarray, d: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distance along each ray ``p + t d`` to its paired segment, ``inf`` where it misses."""
    ax, ay = seg[:, 0] - p[:, 0], seg[:, 1] - p[:, 1]
    ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    denom = d[:, 0] * ey - d[:, 1] * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey - ay * ex) / denom
        u = (ax * d[:, 1] - ay * d[:, 0]) / denom
    valid = (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
    return np.where(valid, t, np.inf)


def _centre_segment_distance(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Distance from the origin to segments given by endpoints relative to it."""
    e = p1 - p0
    u = np.clip(-np.sum(p0 * e, axis=-1) / np.maximum(np.sum(e * e, axis=-1), 1e-18), 0.0, 1.0)
    return np.hypot(p0[..., 0] + u * e[..., 0], p0[..., 1] + u * e[..., 1])
