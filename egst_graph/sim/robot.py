"""Robot motion: collision-free random trajectories of an omnidirectional (Mecanum) base.

A trajectory is a chain of *moves*. In one move the base slides in a straight line from one point
to another while its heading turns from one yaw to another; position and yaw each follow a
trapezoidal velocity profile (accelerate at the limit, cruise, brake), and the quicker of the two
is stretched to the slower one's duration, which only lowers its speed and acceleration. So a
move with a fixed heading is a strafe (the base slides in any direction), one without
translation is a rotation in place, one with neither is a pause, and the limits hold everywhere.

Where to go comes from a coarse grid planner over the free space (so the robot also finds its way
through doors and along corridors of big floor plans); its path is cut into straight legs, and
every leg is checked exactly against the world's segments with the robot's radius + clearance.
"""

from __future__ import annotations

import numpy as np

from egst_graph import se2
from egst_graph.config import RobotConfig
from egst_graph.frames import PoseStream
from egst_graph.sim.world import World, point_segment_distance

_MAX_CELLS = 250_000  # planner grid size cap: a 40 x 18 m floor plan gets 5.6 cm cells
_SLACK = 1.0  # cells of extra margin in the planner; the exact leg check has the last word
_SAMPLES_PER_PASS = 1 << 18  # poses evaluated at once: a day at 100 Hz stays in bounded temporaries
_MODES = ("forward", "strafe", "turn")  # how the heading behaves on a leg
_MODE_PROB = (0.4, 0.35, 0.25)


def random_trajectory(
    world: World,
    cfg: RobotConfig,
    duration: float,
    rng: np.random.Generator,
    rate_hz: float = 100.0,
) -> PoseStream:
    """A random collision-free trajectory from ``world.free_point``, sampled at ``rate_hz`` over ``[0, duration]``."""
    margin = cfg.radius + cfg.clearance
    start = np.asarray(world.free_point, float)
    room = _clearance(start[None], world.segments)[0]
    if room < margin:
        raise ValueError(
            f"world {world.name!r}: the start point {np.round(start, 3).tolist()} is {room:.2f} m from "
            f"a wall, the robot needs {margin:.2f} m (radius + clearance)"
        )
    planner = _Planner(world.segments, margin)
    moves = _Moves(start, float(rng.uniform(-np.pi, np.pi)), cfg)
    moves.pause(cfg.startup_still_s)
    failures = 0
    while moves.t < duration:
        path = planner.path_to_random_goal(moves.xy, rng)
        legs = _legs(path, world.segments, margin, rng) if path is not None else []
        if (
            not legs
        ):  # nowhere to go from here (a closet, or the grid disagrees): look around, try again
            failures += 1
            moves.spin(rng.uniform(-np.pi, np.pi), rng)
            moves.pause(rng.uniform(0.5, 1.0) * failures)
            continue
        failures = 0
        for goal in legs:
            moves.leg(goal, rng)
            if moves.t >= duration:
                break
    stamps = np.arange(int(np.floor(duration * rate_hz + 1e-9)) + 1) / rate_hz
    return PoseStream(stamps, moves.sample(stamps))


def trajectory_from_poses(
    times: np.ndarray, poses: np.ndarray, rate_hz: float = 100.0
) -> PoseStream:
    """A given pose list (e.g. a real robot's) resampled at ``rate_hz``; yaw along the shortest arc."""
    times, poses = np.asarray(times, float), np.asarray(poses, float)
    if times.ndim != 1 or len(times) < 2:
        raise ValueError(
            f"trajectory needs a 1-D list of at least 2 times, got shape {times.shape}"
        )
    if poses.shape != (len(times), 3):
        raise ValueError(
            f"trajectory poses must have shape ({len(times)}, 3) to match the times, got {poses.shape}"
        )
    bad = ~np.isfinite(times) | ~np.all(np.isfinite(poses), axis=1)
    if bad.any():
        raise ValueError(f"trajectory has NaN/inf at pose {int(np.argmax(bad))}")
    step = np.diff(times)
    if np.any(step <= 0):
        k = int(np.argmax(step <= 0))
        raise ValueError(
            f"trajectory times must increase: t[{k + 1}] = {times[k + 1]} after t[{k}] = {times[k]}"
        )
    n = int(np.floor((times[-1] - times[0]) * rate_hz + 1e-9)) + 1
    stamps = times[0] + np.arange(n) / rate_hz
    return PoseStream(stamps, se2.interpolate(times, poses, stamps))


# --- moves: straight slides with turning heading, trapezoidal profiles ---------------------------------


def _min_time(distance: float, v_max: float, a_max: float) -> tuple[float, float]:
    """Shortest duration of a rest-to-rest trapezoid over ``distance`` and its accelerating fraction."""
    if distance <= 0.0:
        return 0.0, 0.5
    if distance <= v_max * v_max / a_max:  # never reaches v_max: triangle
        return 2.0 * np.sqrt(distance / a_max), 0.5
    total = distance / v_max + v_max / a_max
    return total, (v_max / a_max) / total


def _profile(u: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Progress 0..1 of a trapezoid at normalised time ``u``, accelerating over the first ``alpha``."""
    peak = 1.0 / (1.0 - alpha)  # normalised cruise speed: the area under the trapezoid is 1
    rise = peak * u * u / (2.0 * alpha)
    cruise = peak * (u - 0.5 * alpha)
    fall = 1.0 - peak * (1.0 - u) ** 2 / (2.0 * alpha)
    return np.where(u < alpha, rise, np.where(u > 1.0 - alpha, fall, cruise))


class _Moves:
    """The chain of moves so far; each starts where and when the previous one ended, at rest.

    One row per move: start time, duration, x0, y0, x1, y1, yaw0, yaw1 (unwrapped: a spin may pass pi),
    the accelerating fraction of the position profile and that of the yaw profile.
    """

    def __init__(self, xy: np.ndarray, yaw: float, cfg: RobotConfig) -> None:
        self.xy, self.yaw, self.t, self.cfg = xy.copy(), yaw, 0.0, cfg
        self.rows: list[tuple[float, ...]] = []

    def add(
        self, xy: np.ndarray, yaw: float, speed: float, yaw_rate: float, hold: float = 0.0
    ) -> None:
        t_xy, a_xy = _min_time(float(np.linalg.norm(xy - self.xy)), speed, self.cfg.max_accel)
        t_yaw, a_yaw = _min_time(abs(yaw - self.yaw), yaw_rate, self.cfg.max_yaw_accel)
        duration = max(t_xy, t_yaw, hold)
        if duration <= 1e-9:
            return
        # stretching a profile in time keeps its shape (alpha): speed and acceleration only drop
        self.rows.append((self.t, duration, *self.xy, *xy, self.yaw, yaw, a_xy, a_yaw))
        self.xy, self.yaw, self.t = np.array(xy, float), yaw, self.t + duration

    def leg(self, goal: np.ndarray, rng: np.random.Generator) -> None:
        """Drive to ``goal``, the heading doing one of: face the way (or back up), keep still, turn."""
        speed = self.cfg.max_speed * rng.uniform(0.4, 1.0)
        mode = rng.choice(_MODES, p=_MODE_PROB)
        if mode == "forward":
            d = goal - self.xy
            face = np.arctan2(d[1], d[0]) + (np.pi if rng.random() < 0.2 else 0.0)
            self.spin(float(se2.wrap(face - self.yaw)), rng)
            self.add(goal, self.yaw, speed, self.cfg.max_yaw_rate)
        elif mode == "strafe":
            self.add(goal, self.yaw, speed, self.cfg.max_yaw_rate)
        else:
            yaw_rate = self.cfg.max_yaw_rate * rng.uniform(0.3, 1.0)
            self.add(goal, self.yaw + rng.uniform(-np.pi, np.pi), speed, yaw_rate)
        if rng.random() < 0.15:
            self.spin(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, np.pi), rng)
        if rng.random() < 0.1:
            self.pause(rng.uniform(0.3, 1.5))

    def spin(self, angle: float, rng: np.random.Generator) -> None:
        self.add(self.xy, self.yaw + angle, 0.0, self.cfg.max_yaw_rate * rng.uniform(0.4, 1.0))

    def pause(self, seconds: float) -> None:
        self.add(self.xy, self.yaw, 0.0, 0.0, hold=seconds)

    def sample(self, stamps: np.ndarray) -> np.ndarray:
        """Poses ``(T, 3)`` at ``stamps``; after the last move the robot stands still."""
        if not self.rows:
            return np.tile(np.r_[self.xy, se2.wrap(self.yaw)], (len(stamps), 1))
        m = np.array(self.rows)
        out = np.empty((len(stamps), 3))
        for lo in range(0, len(stamps), _SAMPLES_PER_PASS):
            t = stamps[lo : lo + _SAMPLES_PER_PASS]
            k = np.clip(np.searchsorted(m[:, 0], t, side="right") - 1, 0, len(m) - 1)
            u = np.clip((t - m[k, 0]) / m[k, 1], 0.0, 1.0)
            xy = m[k, 2:4] + _profile(u, m[k, 8])[:, None] * (m[k, 4:6] - m[k, 2:4])
            yaw = m[k, 6] + _profile(u, m[k, 9]) * (m[k, 7] - m[k, 6])
            out[lo : lo + len(t)] = np.concatenate([xy, se2.wrap(yaw)[:, None]], axis=1)
        return out


# --- where to go: a grid planner, then straight legs checked exactly ---------------------------------------


class _Planner:
    """8-connected grid over the world; a cell is free when its centre keeps the margin from all walls."""

    def __init__(self, segments: np.ndarray, margin: float) -> None:
        from scipy import ndimage, sparse

        pts = segments.reshape(-1, 2)
        lo, hi = pts.min(0) - margin, pts.max(0) + margin
        self.res = max(0.05, float(np.sqrt(np.prod(hi - lo) / _MAX_CELLS)))
        self.lo = lo
        self.shape = tuple(
            np.ceil((hi - lo) / self.res).astype(int)[::-1] + 1
        )  # (rows = y, cols = x)
        walls = np.zeros(self.shape, bool)
        ix, iy = self._cell(_sample_segments(segments, 0.5 * self.res))
        walls[iy, ix] = True
        # a wall point lies within res/sqrt(2) of its cell's centre: the slack covers that, so a path of
        # free centres nearly always passes the exact check (where it does not, the leg stops short)
        self.free = ndimage.distance_transform_edt(~walls) * self.res >= margin + _SLACK * self.res
        self.component, _ = ndimage.label(self.free, structure=np.ones((3, 3)))
        index = np.full(self.shape, -1)
        index[self.free] = np.arange(np.count_nonzero(self.free))
        self.index, self.cells = index, np.argwhere(self.free)  # cells[k] = (row, col) of node k
        r, c = self.cells.T
        edges, weights = [], []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):  # each undirected neighbour pair once
            rr, cc = r + dr, c + dc
            inside = (rr < self.shape[0]) & (cc >= 0) & (cc < self.shape[1])
            other = np.full(len(r), -1)
            other[inside] = index[rr[inside], cc[inside]]
            ok = other >= 0
            edges.append(np.stack([np.flatnonzero(ok), other[ok]]))
            weights.append(np.full(ok.sum(), np.hypot(dr, dc) * self.res))
        n, (i, j) = len(self.cells), np.concatenate(edges, axis=1)
        self.graph = sparse.csr_matrix((np.concatenate(weights), (i, j)), shape=(n, n))

    def _cell(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = np.round((xy - self.lo) / self.res).astype(int)
        return np.clip(c[..., 0], 0, self.shape[1] - 1), np.clip(c[..., 1], 0, self.shape[0] - 1)

    def _centre(self, nodes: np.ndarray) -> np.ndarray:
        return self.lo + self.cells[nodes][:, ::-1] * self.res

    def path_to_random_goal(self, xy: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
        """Points from ``xy`` along grid cell centres to a random reachable free cell; None if none."""
        from scipy.sparse.csgraph import dijkstra

        start = self._nearest_free_node(xy)
        if start is None:
            return None
        r, c = self.cells[start]
        same = np.flatnonzero(
            self.component[self.cells[:, 0], self.cells[:, 1]] == self.component[r, c]
        )
        if len(same) < 2:
            return None
        goal = int(rng.choice(same))
        _, pred = dijkstra(self.graph, directed=False, indices=start, return_predecessors=True)
        nodes = [goal]
        while nodes[-1] != start:
            nodes.append(int(pred[nodes[-1]]))
        return np.vstack([xy[None], self._centre(np.array(nodes[::-1]))])

    def _nearest_free_node(self, xy: np.ndarray) -> int | None:
        ix, iy = self._cell(xy)
        if self.index[iy, ix] >= 0:
            return int(self.index[iy, ix])
        # off the grid's free cells (a start near a wall): the nearest one, if the exact leg check agrees
        if len(self.cells) == 0:  # no cell keeps the margin anywhere (a closet)
            return None
        d = np.hypot(self.cells[:, 0] - iy, self.cells[:, 1] - ix)
        return int(np.argmin(d))


def _sample_segments(segments: np.ndarray, spacing: float) -> np.ndarray:
    """Points along every segment, no farther apart than ``spacing``."""
    length = np.linalg.norm(segments[:, 2:] - segments[:, :2], axis=1)
    n = np.ceil(length / spacing).astype(int) + 1
    seg = np.repeat(np.arange(len(segments)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(np.maximum(n - 1, 1), n)
    return segments[seg, :2] + t[:, None] * (segments[seg, 2:] - segments[seg, :2])


def _legs(
    path: np.ndarray, segments: np.ndarray, margin: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """Cut a point path into straight legs (the farthest point still reachable in a line), checked exactly.

    Legs are at most a random 1.5..5 m, so the heading behaviour changes now and then on long trips.
    Stops early where even the next point is blocked.
    """
    goals, i, last = [], 0, len(path) - 1
    while i < last:
        max_leg = rng.uniform(1.5, 5.0)

        def ok(j: int) -> bool:
            return bool(
                np.linalg.norm(path[j] - path[i]) <= max_leg
                and _leg_clearance(path[i], path[j], segments) >= margin
            )

        if not ok(i + 1):
            break
        j, step = i + 1, 1
        while j + step <= last and ok(j + step):  # gallop outwards, then bisect back
            j += step
            step *= 2
        while step > 1:
            step //= 2
            if j + step <= last and ok(j + step):
                j += step
        goals.append(path[j])
        i = j
    return goals


def _clearance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    return (
        point_segment_distance(points, segments).min(axis=1)
        if len(segments)
        else np.full(len(points), np.inf)
    )


def _leg_clearance(p: np.ndarray, q: np.ndarray, segments: np.ndarray) -> float:
    """Exact smallest distance between the straight leg p-q and any segment (0 if it crosses one)."""
    lo, hi = np.minimum(p, q), np.maximum(p, q)
    smin, smax = (
        np.minimum(segments[:, :2], segments[:, 2:]),
        np.maximum(segments[:, :2], segments[:, 2:]),
    )
    near = np.all((smax >= lo - 5.0) & (smin <= hi + 5.0), axis=1)  # margins are far below 5 m
    seg = segments[near]
    if len(seg) == 0:
        return np.inf
    a, b = seg[:, :2], seg[:, 2:]
    crosses = (_turn(p, q, a) * _turn(p, q, b) < 0) & (_turn(a, b, p) * _turn(a, b, q) < 0)
    if crosses.any():
        return 0.0
    # without a crossing, the closest pair of points has an endpoint of one of the two segments
    ends = point_segment_distance(np.stack([p, q]), seg).min()
    theirs = point_segment_distance(seg.reshape(-1, 2), np.r_[p, q][None]).min()
    return float(min(ends, theirs))


def _turn(o: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of (u - o) x (v - o): which side of the line o-u the point v lies on."""
    return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (
        v[..., 0] - o[..., 0]
    )
