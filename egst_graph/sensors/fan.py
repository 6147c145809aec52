"""Ray casting of fans: many rays that leave (nearly) one point at evenly spaced angles.

Every sensor here casts fans: a LiDAR revolution (720 beams), a label scan (720 beams from the
robot centre), one ultrasonic ping (the rays across its cone). A ray can only hit a segment that
lies inside the angular interval the segment covers as seen from the fan's centre, so instead of
testing every ray against every segment (``raycast.cast``), this module lists, per fan and
segment, the run of beam indices whose direction falls inside that interval and intersects only
those pairs (a small compiled loop, float64, the arithmetic of ``raycast.cast``). In a room a
beam then meets 1 to 3 candidate segments instead of all of them.

A fan may be imperfect: its rays' origins may lie up to ``spread`` from the centre (the LiDAR
moves during a revolution) and their angles may deviate up to ``slack`` from the nominal
``start + i * step`` (the robot turns during a revolution). Both widen the intervals by a margin
that keeps the result exact: the answer equals ``raycast.cast`` ray by ray.
"""

from __future__ import annotations

import math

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
    # Fresh writable copies: the kernel is compiled for one array type (read-only views would be another).
    centres = np.array(origins[:, 0] if centres is None else centres, dtype=float)
    spread, slack, start = (np.array(np.broadcast_to(np.asarray(a, float), (n_fans,))) for a in (spread, slack, start))
    segments = np.asarray(segments, float).reshape(-1, 4)
    keep = _near_segments(centres, float(spread.max(initial=0.0)) + max_range, segments)
    dx, dy = np.cos(angles).reshape(-1), np.sin(angles).reshape(-1)
    px, py = np.ascontiguousarray(origins[..., 0]).reshape(-1), np.ascontiguousarray(origins[..., 1]).reshape(-1)
    dist = np.full(n_fans * n_rays, np.inf)
    seg_of = np.full(n_fans * n_rays, -1, dtype=np.int64)
    near = segments[keep]
    _fans_kernel(centres, spread, slack, start, float(step), n_rays, n_rays * step >= _TWO_PI - 1e-9, near,
                 float(max_range), px, py, dx, dy, dist, seg_of)
    return _hits(dist, seg_of, dx, dy, near, np.flatnonzero(keep), max_range, (n_fans, n_rays))


def cast_rays(origins: np.ndarray, angles: np.ndarray, segments: np.ndarray, max_range: float) -> Hits:
    """Rays without a common origin (``origins (N, 2)``, ``angles (N,)``): each against every segment
    within reach of their bounding box, in the same compiled arithmetic."""
    origins = np.asarray(origins, float).reshape(-1, 2)
    angles = np.asarray(angles, float).reshape(-1)
    segments = np.asarray(segments, float).reshape(-1, 4)
    keep = _near_segments(origins, max_range, segments)
    dx, dy = np.cos(angles), np.sin(angles)
    dist = np.full(len(angles), np.inf)
    seg_of = np.full(len(angles), -1, dtype=np.int64)
    near = segments[keep]
    _rays_kernel(origins[:, 0].copy(), origins[:, 1].copy(), dx, dy, near, dist, seg_of)
    return _hits(dist, seg_of, dx, dy, near, np.flatnonzero(keep), max_range, (len(angles),))


def _hits(dist, seg_of, dx, dy, near, seg_ids, max_range, shape) -> Hits:
    """Range-limit the kernel's answer, add the incidence of every hit, map back to world segment ids."""
    seg_of[dist > max_range] = -1
    dist[dist > max_range] = np.inf
    hit = np.flatnonzero(seg_of >= 0)
    e = near[seg_of[hit], 2:] - near[seg_of[hit], :2]
    cos_inc = np.zeros(len(dx))
    cos_inc[hit] = np.abs(dx[hit] * e[:, 1] - dy[hit] * e[:, 0]) / np.hypot(e[:, 0], e[:, 1])
    seg_of[hit] = seg_ids[seg_of[hit]]
    return Hits(dist.reshape(shape), seg_of.reshape(shape), cos_inc.reshape(shape))


def _near_segments(centres: np.ndarray, reach: float, segments: np.ndarray) -> np.ndarray:
    """Segments whose bounding box comes within ``reach`` of the centres' bounding box."""
    if len(centres) == 0:
        return np.zeros(len(segments), bool)
    lo, hi = centres.min(0) - reach, centres.max(0) + reach
    smin = np.minimum(segments[:, :2], segments[:, 2:])
    smax = np.maximum(segments[:, :2], segments[:, 2:])
    return np.all((smax >= lo) & (smin <= hi), axis=1)


@njit(cache=True, nogil=True)
def _fans_kernel(centres, spread, slack, start, step, n_rays, circular, segments, max_range,
                 px, py, dx, dy, dist, seg_of):
    """For every fan and segment: the run of rays whose direction falls in the segment's angular
    interval (widened by the fan's margins), then each of those rays against that segment."""
    for f in range(centres.shape[0]):
        cx, cy = centres[f, 0], centres[f, 1]
        base = f * n_rays
        # A narrow fan from one point (a sonar cone) is a wedge: a segment wholly clockwise of its
        # first edge, or wholly anticlockwise of its last, is rejected with four cross products.
        wedge = not circular and spread[f] == 0.0 and (n_rays - 1) * step + 2.0 * slack[f] < math.pi
        s0, s1 = start[f] - slack[f] - 1e-9, start[f] + (n_rays - 1) * step + slack[f] + 1e-9
        us_x, us_y, ue_x, ue_y = math.cos(s0), math.sin(s0), math.cos(s1), math.sin(s1)
        for s in range(segments.shape[0]):
            x0, y0 = segments[s, 0] - cx, segments[s, 1] - cy
            x1, y1 = segments[s, 2] - cx, segments[s, 3] - cy
            if wedge and ((us_x * y0 - us_y * x0 < 0.0 and us_x * y1 - us_y * x1 < 0.0)
                          or (ue_x * y0 - ue_y * x0 > 0.0 and ue_x * y1 - ue_y * x1 > 0.0)):
                continue
            near = _point_segment_distance(x0, y0, x1, y1)
            if near > max_range + spread[f]:
                continue
            a0 = math.atan2(y0, x0)
            width = (math.atan2(y1, x1) - a0 + math.pi) % _TWO_PI - math.pi
            lo = a0 if width >= 0.0 else a0 + width
            # Rays leave from within `spread` of the centre: directions shift by at most asin(spread / near).
            margin = slack[f] + 1e-9
            if spread[f] > 0.0:
                margin += math.asin(min(1.0, spread[f] / max(near, 1e-12)))
            span = abs(width) + 2.0 * margin
            if near <= spread[f] or span >= _TWO_PI:  # any direction may hit it
                for k in range(n_rays):
                    _hit(base + k, s, px, py, dx, dy, segments, dist, seg_of)
                continue
            rel = (lo - margin - start[f]) % _TWO_PI
            first = int(math.ceil(rel / step - 1e-9))
            last = int(math.floor((rel + span) / step + 1e-9))
            if circular:  # a run past the last ray goes on at ray 0
                for k in range(first, min(last, first + n_rays - 1) + 1):
                    _hit(base + k % n_rays, s, px, py, dx, dy, segments, dist, seg_of)
            else:  # a partial fan covers [0, (R - 1) step]; the interval may reach it after wrapping 2 pi
                for k in range(first, min(last, n_rays - 1) + 1):
                    _hit(base + k, s, px, py, dx, dy, segments, dist, seg_of)
                last = int(math.floor((rel + span - _TWO_PI) / step + 1e-9))
                for k in range(0, min(last, n_rays - 1, first - 1) + 1):
                    _hit(base + k, s, px, py, dx, dy, segments, dist, seg_of)


@njit(cache=True, nogil=True)
def _rays_kernel(px, py, dx, dy, segments, dist, seg_of):
    ax, ay = segments[:, 0].copy(), segments[:, 1].copy()
    ex, ey = segments[:, 2] - ax, segments[:, 3] - ay
    for r in range(px.shape[0]):
        for s in range(segments.shape[0]):
            denom = dx[r] * ey[s] - dy[r] * ex[s]
            qx, qy = ax[s] - px[r], ay[s] - py[r]
            t = (qx * ey[s] - qy * ex[s]) / denom if denom != 0.0 else -1.0
            if t > 1e-9 and t < dist[r]:
                u = (qx * dy[r] - qy * dx[r]) / denom
                if 0.0 <= u <= 1.0:
                    dist[r] = t
                    seg_of[r] = s


@njit(cache=True, nogil=True, inline="always")
def _hit(r, s, px, py, dx, dy, segments, dist, seg_of):
    """Ray ``r`` against segment ``s``: keep it in ``dist`` / ``seg_of`` if it is the nearest so far."""
    ax, ay = segments[s, 0], segments[s, 1]
    ex, ey = segments[s, 2] - ax, segments[s, 3] - ay
    denom = dx[r] * ey - dy[r] * ex
    if denom == 0.0:
        return
    qx, qy = ax - px[r], ay - py[r]
    t = (qx * ey - qy * ex) / denom
    if t <= 1e-9 or t >= dist[r]:
        return
    u = (qx * dy[r] - qy * dx[r]) / denom
    if 0.0 <= u <= 1.0:
        dist[r] = t
        seg_of[r] = s


@njit(cache=True, nogil=True, inline="always")
def _point_segment_distance(x0, y0, x1, y1):
    """Distance from the origin to the segment between (x0, y0) and (x1, y1)."""
    ex, ey = x1 - x0, y1 - y0
    u = min(1.0, max(0.0, -(x0 * ex + y0 * ey) / max(ex * ex + ey * ey, 1e-18)))
    return math.hypot(x0 + u * ex, y0 + u * ey)
