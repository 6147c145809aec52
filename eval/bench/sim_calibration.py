"""Simulated ultrasonic ring against real ring data (UCI wall-following, SCITOS G5, 24 sonars).

    .venv/bin/python -m eval.bench.sim_calibration ../shared/data/ultrasonic/uci-wall-following-24.csv

Takes every second real sensor (a 12 x 30 deg ring like ours), simulates a comparable scene (an
office: a rectangular or L-shaped room, its openings and its furniture from a YAML file,
``--office``, by default configs/uci_office.yaml; the robot following the walls clockwise with the
wall on its left, at the real one's speed at a wall ahead unless ``--speed`` says, weaving 0.05 m
either side every 4-6 s (drawn from the seed's stream), as the bench always did, or as the real one
does with ``--real-weave``; the ring read at the data's rate) and prints, side by
side, the statistics a robotics engineer would compare: no-echo rate overall and per sensor direction,
the range distribution of the echoes (deciles and a binned histogram), frame-to-frame jitter
(median |difference| of consecutive readings of a sensor, both echoes) and the flicker rate
(an echo followed by none), where the echoes come from (the range bins by quarter of the ring:
front, open side, back, wall side), and how each wall follower moved, read off its followed-wall
sensor (distance to the wall, weave, lap: ``followed_wall``) and its front one (the speed at a wall
ahead: ``approach_speed``). Every real number is computed from the CSV at run time.
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from egst_graph.config import ConfigError, RingConfig, UltrasonicConfig, _Section, build, load_yaml
from egst_graph.frames import PoseStream, assemble_frames
from egst_graph.sim.sensors.ultrasonic import simulate_ultrasonic
from egst_graph.sim.world import World, material_id, point_segment_distance, polygon_segments

UCI_SENSORS = 24
UCI_NO_ECHO = 5.0  # the data set's "no echo" reading (its README)
BINS = np.arange(0.0, 5.01, 0.5)
FOLLOWED_SENSOR = 9  # faces 270 deg clockwise: the left, where the followed wall is
RING_SECTORS = {  # the 12 sensors (30 deg apart, clockwise from the front) in four quarters
    "front": (11, 0, 1),
    "open side": (2, 3, 4),
    "back": (5, 6, 7),
    "wall side": (8, 9, 10),
}
FRONT_SENSOR = 0
STRAIGHT_ROWS = 20  # a front-sensor stretch this long, every step one way, is a straight approach
STRAIGHT_STEP = 0.06  # m: the most its echo may move in one reading there
NEAR_WALL = 1.0  # m: echoes of the followed-wall sensor nearer than this are the wall itself
OFFICE_FILE = Path(__file__).resolve().parents[2] / "configs" / "uci_office.yaml"
OFFICE_MATERIALS = ("plaster", "foam_brick", "wood", "metal")  # an office's (world.MATERIALS)
CIRCLE_SIDES = 16
SIDES = ("bottom", "right", "top", "left")
CORNERS = ("top-left", "top-right", "bottom-right", "bottom-left")  # clockwise, as the lane runs
BENCH_WEAVE = 0.05  # m: the bench's own weave, the default (period drawn uniform 4-6 s)
BENCH_WEAVE_PERIOD = (4.0, 6.0)
LANE_MARGIN = 0.1  # m kept between the robot's ring, at the far end of its weave, and furniture
LANE_CORNER = 0.5  # m: the radius of the lane's corner turns
WITHIN = 0.2  # relative: the calibration's target for each scored statistic (issue 14)


def load_uci(path: Path) -> np.ndarray:
    """(T, 12) readings of sensors S1, S3, ..., S23 (facing 0, 30, ..., 330 deg clockwise); ``inf`` = no echo."""
    if not path.is_file():
        sys.exit(f"{path}: no such file")
    try:
        data = np.genfromtxt(path, delimiter=",", skip_header=1, usecols=range(UCI_SENSORS))
    except ValueError as err:
        sys.exit(f"{path}: not the UCI wall-following CSV (S1..S24, class): {err}")
    if data.ndim != 2 or data.shape[1] != UCI_SENSORS or not np.all(np.isfinite(data)):
        sys.exit(
            f"{path}: expected {UCI_SENSORS} numeric sensor columns per row, got shape {data.shape}"
        )
    ring = data[:, ::2]
    return np.where(ring >= UCI_NO_ECHO, np.inf, ring)


class Piece(_Section):
    """One piece of furniture (or a door, a cupboard against a wall): a polygon or a circle."""

    name: str
    material: Literal[OFFICE_MATERIALS]
    polygon: list[tuple[float, float]] | None = Field(
        None, min_length=2, description="vertices, m (two: a flat panel such as a door)"
    )
    circle: tuple[float, float, float] | None = Field(None, description="x, y, radius, m")
    sides: int = Field(CIRCLE_SIDES, ge=3, description="of the polygon a circle is drawn as")

    @model_validator(mode="after")
    def _one_shape(self) -> "Piece":
        if (self.polygon is None) == (self.circle is None):
            raise ValueError(f"piece {self.name!r}: give either polygon or circle")
        if self.circle is not None and self.circle[2] <= 0:
            raise ValueError(f"piece {self.name!r}: circle radius must be positive")
        return self

    def points(self) -> np.ndarray:
        if self.circle is not None:
            x, y, radius = self.circle
            ang = np.linspace(0.0, 2 * np.pi, self.sides, endpoint=False)
            return np.stack([x + radius * np.cos(ang), y + radius * np.sin(ang)], axis=1)
        return np.asarray(self.polygon, float)

    def segments(self) -> np.ndarray:
        return polygon_segments(self.points(), closed=len(self.polygon or ()) != 2)


class Opening(_Section):
    """A gap in one of the room's walls: a doorway, or a whole side open onto an open-plan floor.
    Beyond it lies a corridor whose far wall runs parallel to the side, ``beyond`` m out, or, with
    none, a larger space whose walls are past the ring's range (nothing there to echo)."""

    side: Literal[SIDES]
    span: tuple[float, float] = Field(
        description="from, to, m along the side (bottom / top: x; right / left: y)"
    )
    beyond: float | None = Field(
        None, gt=0.0, description="m from the opening to the far wall of the space behind it"
    )


class Notch(_Section):
    """A corner of the room cut away, ``size`` m along x and y: an L-shaped room, whose wall
    follower turns left once a lap, around the cut's inner corner."""

    corner: Literal[CORNERS]
    size: tuple[float, float]


class Office(_Section):
    """A rectangular office, ``room`` = width x height m with its corner at the origin, or an
    L-shaped one (``notch``: a corner cut away), walls of ``walls`` except where ``openings`` are,
    and its furniture."""

    room: tuple[float, float]
    walls: Literal[OFFICE_MATERIALS] = "plaster"
    openings: list[Opening] = []
    pieces: list[Piece] = []
    notch: Notch | None = None

    @model_validator(mode="after")
    def _inside(self) -> "Office":
        width, height = self.room
        if width <= 0 or height <= 0:
            raise ValueError(f"room must be positive, got {list(self.room)}")
        for k, piece in enumerate(self.pieces):
            pts = piece.points()
            if np.any(pts < -1e-9) or np.any(pts > np.array(self.room) + 1e-9):
                raise ValueError(f"pieces.{k} ({piece.name!r}) reaches outside the room")
        if self.notch is not None:
            a, b = self.notch.size
            if not (0 < a < width and 0 < b < height):
                raise ValueError(f"notch: size {list(self.notch.size)} is not within the room")
            box = np.array([self.notch_point(), self.outline_corner()])
            lo, hi = box.min(axis=0) + 1e-9, box.max(axis=0) - 1e-9
            for k, piece in enumerate(self.pieces):
                pts = piece.points()
                if np.any(np.all((pts > lo) & (pts < hi), axis=1)):
                    raise ValueError(f"pieces.{k} ({piece.name!r}) stands in the notch")
        for side in SIDES:
            spans = sorted(o.span for o in self.openings if o.side == side)
            if (cut := self.cut(side)) is not None and any(
                a < cut[1] and b > cut[0] for a, b in spans
            ):
                raise ValueError(f"openings: a {side} span lies in the notch ({list(cut)} m)")
            for a, b in spans:
                if not 0 <= a < b <= self.side_length(side) + 1e-9:
                    raise ValueError(
                        f"openings: {side} span {[a, b]} is not within 0-{self.side_length(side):g} m"
                    )
            if any(b0 > a1 for (_, b0), (a1, _) in zip(spans, spans[1:])):
                raise ValueError(f"openings: {side} spans overlap")
        return self

    def side_length(self, side: str) -> float:
        return self.room[0] if side in ("bottom", "top") else self.room[1]

    def outline_corner(self) -> np.ndarray:
        """The room's corner the notch cuts away."""
        width, height = self.room
        return np.array(_corner_points(width, height)[CORNERS.index(self.notch.corner)])

    def notch_point(self) -> np.ndarray:
        """The notch's inner corner, inside the room: where its follower turns left."""
        width, height = self.room
        corner = self.outline_corner()
        inward = np.sign(np.array([width, height]) / 2 - corner)
        return corner + inward * np.array(self.notch.size)

    def cut(self, side: str) -> tuple[float, float] | None:
        """The part of ``side`` (m along it, as ``Opening.span``) that the notch cuts away."""
        if self.notch is None:
            return None
        corner, inner = self.outline_corner(), self.notch_point()
        along = 0 if side in ("bottom", "top") else 1
        sides = ("bottom" if corner[1] == 0 else "top", "left" if corner[0] == 0 else "right")
        if side not in sides:  # the two sides that meet at the cut corner
            return None
        a, b = sorted((corner[along], inner[along]))
        return (float(a), float(b))

    def outline(self) -> np.ndarray:
        """``(V, 2)`` the room's corners clockwise from the top-left (an L: six)."""
        return outline(*self.room, self.notch)

    def lane(self, clearance: float) -> np.ndarray:
        """The wall follower's set path, ``clearance`` inside the walls (``lane``)."""
        return lane(self.outline(), clearance)

    def wall_segments(self) -> np.ndarray:
        """``(S, 4)`` the room's walls, each side split around its openings (and the notch's cut,
        whose two inner faces stand in its place)."""
        width, height = self.room
        ends = {  # a point along each side at distance u from its start
            "bottom": lambda u: (u, 0.0),
            "right": lambda u: (width, u),
            "top": lambda u: (u, height),
            "left": lambda u: (0.0, u),
        }
        segs = []
        for side in SIDES:
            start = 0.0
            cut = [] if (c := self.cut(side)) is None else [c]
            spans = sorted([o.span for o in self.openings if o.side == side] + cut)
            for a, b in [*spans, (self.side_length(side), None)]:
                if a > start:
                    segs.append([*ends[side](start), *ends[side](a)])
                start = b
        if self.notch is not None:
            (cx, cy), (mx, my) = self.outline_corner(), self.notch_point()
            segs += [[mx, cy, mx, my], [mx, my, cx, my]]
        return np.array(segs, float).reshape(-1, 4)

    def far_walls(self) -> np.ndarray:
        """``(S, 4)`` the far walls behind the openings that have one (``Opening.beyond``), each
        as long as its side plus ``beyond`` at both ends; the room's walls hide all but what the
        opening shows."""
        width, height = self.room
        segs = []
        for o in self.openings:
            if o.beyond is None:
                continue
            d, end = o.beyond, self.side_length(o.side) + o.beyond
            segs.append(
                {
                    "bottom": [-d, -d, end, -d],
                    "right": [width + d, -d, width + d, end],
                    "top": [-d, height + d, end, height + d],
                    "left": [-d, -d, -d, end],
                }[o.side]
            )
        return np.array(segs, float).reshape(-1, 4)

    def world(self) -> World:
        parts = [(self.wall_segments(), self.walls), (self.far_walls(), self.walls)] + [
            (p.segments(), p.material) for p in self.pieces
        ]
        segs = np.concatenate([seg for seg, _ in parts])
        mats = np.concatenate([np.full(len(seg), material_id(m)) for seg, m in parts])
        return World("office", segs, mats)


def load_office(path: Path) -> Office:
    """The office in a YAML file; ``ConfigError`` naming the bad key or piece."""
    return build(Office, load_yaml(path), source=str(path))


def lane_half_width(args: argparse.Namespace) -> float:
    """m either side of the wall follower's path kept free of furniture: its weave, its ring's
    radius and ``LANE_MARGIN``."""
    return args.weave + args.ring_radius + LANE_MARGIN


def lane_intrusions(office: Office, path: np.ndarray, half_width: float) -> list[str]:
    """Pieces nearer than ``half_width`` to the wall follower's ``(P, 2)`` path."""
    gaps = [(p.name, point_segment_distance(path, p.segments()).min()) for p in office.pieces]
    return [f"{name} ({gap:.2f} m)" for name, gap in gaps if gap < half_width]


def _corner_points(width: float, height: float) -> list[tuple[float, float]]:
    """A width x height room's corners in ``CORNERS`` order."""
    return [(0.0, height), (width, height), (width, 0.0), (0.0, 0.0)]


def outline(width: float, height: float, notch: Notch | None = None) -> np.ndarray:
    """``(V, 2)`` a room's corners clockwise from the top-left; with a ``notch``, its corner
    replaced by the three of the cut (along the wall before it, the inner corner, along the wall
    after it)."""
    v = np.array(_corner_points(width, height))
    if notch is None:
        return v
    k = CORNERS.index(notch.corner)
    before, corner, after = v[k - 1], v[k], v[(k + 1) % 4]
    d_in = (corner - before) / np.linalg.norm(corner - before)
    d_out = (after - corner) / np.linalg.norm(after - corner)
    size = np.array(notch.size)
    back, on = np.abs(d_in) @ size, np.abs(d_out) @ size  # the cut's extent along each wall
    cut = [corner - back * d_in, corner - back * d_in + on * d_out, corner + on * d_out]
    return np.concatenate([v[:k], cut, v[k + 1 :]])


def lane(corners: np.ndarray, clearance: float) -> np.ndarray:
    """``(P, 2)`` points, 1 cm apart, of the wall follower's set path in a room whose walls run
    through ``corners`` (``outline``: clockwise, so the wall is on the follower's left), from the
    top-left: each wall's line ``clearance`` inside, its corners rounded on ``LANE_CORNER`` arcs
    (right turns, and left ones around an L's inner corner)."""
    r = LANE_CORNER
    ahead = np.roll(corners, -1, axis=0) - corners
    ahead /= np.linalg.norm(ahead, axis=1, keepdims=True)  # wall k: corner k -> k + 1
    right = np.stack([ahead[:, 1], -ahead[:, 0]], axis=1)  # into the room
    ends, arcs = [], []
    for k in range(len(corners)):
        d_in, d_out = ahead[k - 1], ahead[k]
        at = corners[k] + clearance * (right[k - 1] + right[k])  # the two walls' lines meet here
        turns_right = d_in[0] * d_out[1] - d_in[1] * d_out[0] < 0
        enter, leave = at - r * d_in, at + r * d_out
        centre = enter + r * (right[k - 1] if turns_right else -right[k - 1])
        start = np.arctan2(*(enter - centre)[::-1])
        sweep = np.linspace(0.0, np.pi / 2, 80, endpoint=False)  # a quarter turn
        angle = start - sweep if turns_right else start + sweep
        ends.append((enter, leave))
        arcs.append(centre + r * np.stack([np.cos(angle), np.sin(angle)], axis=1))
    pts = []
    for k in range(len(corners)):  # leg along wall k, then the turn at its end
        a, b = ends[k][1], ends[(k + 1) % len(corners)][0]
        pts.append(np.linspace(a, b, max(2, int(np.hypot(*(b - a)) / 0.01)), endpoint=False))
        pts.append(arcs[(k + 1) % len(corners)])
    return np.concatenate(pts)


def wall_following(
    loop: np.ndarray,
    speed: float,
    duration: float,
    heading_swing: float,
    weave: float,
    weave_period: float,
    rate_hz: float = 100.0,
) -> PoseStream:
    """Laps of the closed path ``loop`` (``lane``) at ``speed``.

    A wall follower's controller weaves around its set distance (``weave`` m either side, every
    ``weave_period`` s), and its heading swings ``heading_swing`` rad either side of the path (a
    reactive controller turns in most steps).
    """
    s = np.concatenate(
        [[0.0], np.cumsum(np.linalg.norm(np.diff(loop, axis=0, append=loop[:1]), axis=1))]
    )
    t = np.arange(0.0, duration + 1.0, 1.0 / rate_hz)
    along = (speed * t) % s[-1]
    closed = np.concatenate([loop, loop[:1]])
    xy = np.stack([np.interp(along, s, closed[:, 0]), np.interp(along, s, closed[:, 1])], axis=1)
    heading = np.unwrap(np.arctan2(*np.gradient(xy, axis=0)[:, ::-1].T))
    offset = weave * np.sin(2 * np.pi * t / weave_period)  # metres, to the left of the path
    xy += offset[:, None] * np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    heading = heading + heading_swing * np.cos(2 * np.pi * t / 5.0)
    return PoseStream(t, np.concatenate([xy, heading[:, None]], axis=1))


def _echoes(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which readings of ``r`` are echoes (``inf`` and ``nan`` are not), and the readings with too
    close (``-inf``) as 0 m, an echo in the lowest bin."""
    return ~np.isposinf(r) & ~np.isnan(r), np.where(np.isneginf(r), 0.0, r)


def _binned(ranges: np.ndarray) -> np.ndarray:
    """Counts of echo ``ranges`` in the ``BINS``, the last one holding everything from 4.5 m."""
    return np.histogram(np.clip(ranges, 0.0, BINS[-1] - 1e-9), BINS)[0]


def statistics(r: np.ndarray) -> dict[str, np.ndarray | float]:
    """(T, 12) readings, ``inf`` no echo (too close counts as an echo at the lowest bin)."""
    echo, near = _echoes(r)
    ranges = near[echo]
    both = echo[1:] & echo[:-1]
    diff = np.abs(np.diff(np.where(echo, near, 0.0), axis=0))
    return {
        "no_echo": 1.0 - echo.mean(),
        "no_echo_per_sensor": 1.0 - echo.mean(axis=0),
        "deciles": np.quantile(ranges, np.linspace(0.1, 0.9, 9)),
        "histogram": _binned(ranges) / max(1, ranges.size),
        "jitter": float(np.median(diff[both])),
        "jitter_per_sensor": np.array([np.median(diff[both[:, k], k]) for k in range(r.shape[1])]),
        "flicker": float((echo[:-1] & ~echo[1:]).sum() / max(1, echo[:-1].sum())),
    }


def sector_histograms(r: np.ndarray) -> np.ndarray:
    """(4, bins): the echoes of each quarter of a (T, 12) ring (``RING_SECTORS``) by range bin, over
    all the ring's echoes, so the four rows add up to ``statistics``' histogram."""
    echo, near = _echoes(r)
    total = max(1, int(echo.sum()))
    return np.stack(
        [_binned(near[:, k][echo[:, k]]) / total for k in map(list, RING_SECTORS.values())]
    )


def scored(st: dict) -> np.ndarray:
    """The 12 statistics the calibration target names (``statistics``'): no echo, flicker, the
    10 range bins."""
    return np.concatenate([[st["no_echo"], st["flicker"]], st["histogram"]])


def signed_errors(sim: np.ndarray, real: np.ndarray) -> np.ndarray:
    """(sim - real) / real of each statistic (``scored``)."""
    return (sim - real) / real


def relative_errors(sim: np.ndarray, real: np.ndarray) -> np.ndarray:
    """|sim - real| / real of each statistic (``scored``)."""
    return np.abs(signed_errors(sim, real))


def within(sim: np.ndarray, real: np.ndarray, limit: float = WITHIN) -> int:
    """How many of the 12 statistics are within ``limit`` relative of the real ones."""
    return int(np.count_nonzero(relative_errors(sim, real) <= limit))


def _first_peak(x: np.ndarray, valid: np.ndarray, lo: int, hi: int) -> int:
    """Lag in ``lo..hi`` frames of the first autocorrelation peak of ``x`` (``valid`` frames only)
    within 10 % of the highest there: a periodic signal peaks about as high at every multiple of
    its period, the first one is the period."""
    y = np.where(valid, x - x[valid].mean(), 0.0)
    lags = np.arange(lo, min(hi, len(x) - 1) + 1)
    if len(lags) == 0:
        raise ValueError(f"{len(x)} readings: too few for a period of {lo} or more")
    ac = np.array(
        [np.dot(y[:-k], y[k:]) / max(1, np.count_nonzero(valid[:-k] & valid[k:])) for k in lags]
    )
    i = int(np.argmax(ac >= 0.9 * ac.max()))
    while i + 1 < len(ac) and ac[i + 1] > ac[i]:  # climb to the top of that peak
        i += 1
    return int(lags[i])


def followed_wall(
    r: np.ndarray, rate_hz: float, ring_radius: float, sensor: int = FOLLOWED_SENSOR
) -> dict[str, float]:
    """How a ring's wall follower moved, read off the sensor facing the followed wall.

    Its echoes nearer than ``NEAR_WALL`` m are the wall itself (farther ones: doorways, corners).
    Centre-to-wall distance: their mean plus the ring radius; weave amplitude: sqrt(2) x their
    standard deviation (a sinusoid's); weave period: the autocorrelation's first peak at 5-60 s;
    lap: its first peak at 60-300 s (the walls repeat every lap).
    """
    x = r[:, sensor]
    near = np.isfinite(x) & (x < NEAR_WALL)
    if np.count_nonzero(near) < 10:
        raise ValueError(f"sensor {sensor}: fewer than 10 echoes nearer than {NEAR_WALL} m")
    lag = partial(_first_peak, x, near)
    return {
        "wall_distance": float(x[near].mean() + ring_radius),
        "weave_amplitude": float(np.sqrt(2.0) * x[near].std()),
        "weave_period_s": lag(round(5 * rate_hz), round(60 * rate_hz)) / rate_hz,
        "lap_s": lag(round(60 * rate_hz), round(300 * rate_hz)) / rate_hz,
    }


def approach_speed(r: np.ndarray, rate_hz: float, sensor: int = FRONT_SENSOR) -> float:
    """m/s: the median speed of the front sensor's straight stretches (``STRAIGHT_ROWS`` or more
    consecutive echoes, each moving less than ``STRAIGHT_STEP`` m and all the same way), where
    the robot drives at a wall ahead (or, with the rows in reverse, from one); nan if none."""
    with np.errstate(invalid="ignore"):  # inf - inf: two readings without an echo
        step = np.diff(r[:, sensor])
    speeds = []
    for sign in (-1.0, 1.0):
        steady = (sign * step > 0) & (sign * step < STRAIGHT_STEP)  # inf and nan steps are False
        edges = np.flatnonzero(np.diff(np.concatenate([[0], steady.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2]):  # steps a..b-1: readings a..b
            if b - a >= STRAIGHT_ROWS:
                speeds.append(abs(r[b, sensor] - r[a, sensor]) / (b - a) * rate_hz)
    return float(np.median(speeds)) if speeds else float("nan")


def simulate(office: Office, args: argparse.Namespace) -> np.ndarray:
    """(T, 12) simulated readings of the bench's wall follower in ``office`` (``parser``'s options)."""
    loop = office.lane(args.wall_distance)
    half_width = lane_half_width(args)
    if blocked := lane_intrusions(office, loop, half_width):
        raise ValueError(
            f"furniture within {half_width:.2f} m of the wall follower's path: {', '.join(blocked)}"
        )
    rng = np.random.default_rng(args.seed)
    # one period, or drawn from the seed's stream before the sensors' noise (as the old bench did)
    period = (
        args.weave_period[0] if len(args.weave_period) == 1 else rng.uniform(*args.weave_period)
    )
    truth = wall_following(loop, args.speed, args.duration, args.heading_swing, args.weave, period)
    ring = RingConfig(radius=args.ring_radius, min_range=args.min_range, fov_deg=args.fov)
    cfg = UltrasonicConfig(ring=ring, cycle_hz=args.cycle_hz)
    stream = simulate_ultrasonic(office.world(), truth, cfg, 0.0, args.duration, rng)
    return np.stack([f.ranges for f in assemble_frames(stream, cfg.ring.n_sensors)])


def fmt(values, digits: int = 2, pct: bool = False) -> str:
    return " ".join(f"{100 * v:5.1f}" if pct else f"{v:5.{digits}f}" for v in np.atleast_1d(values))


def parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("csv", type=Path)
    parser.add_argument(
        "--office", type=Path, default=OFFICE_FILE, help="office YAML (default: %(default)s)"
    )
    parser.add_argument("--duration", type=float, default=600.0, help="simulated seconds")
    parser.add_argument(
        "--cycle-hz", type=float, default=9.0, help="ring rate of the real data (about 9 Hz)"
    )
    parser.add_argument(
        "--wall-distance", type=float, default=0.9, help="robot centre to the followed wall, m"
    )
    parser.add_argument(
        "--speed",
        type=float,
        help="m/s (default: the real ring's speed at a wall ahead, approach_speed: about 0.137)",
    )
    parser.add_argument(
        "--heading-swing",
        type=float,
        default=0.25,
        help="rad either side of the path; the UCI rows label 60 %% of the real steps as turns",
    )
    parser.add_argument(
        "--weave",
        type=float,
        default=BENCH_WEAVE,
        help="m either side of the set wall distance (default: %(default)s)",
    )
    parser.add_argument(
        "--weave-period",
        type=float,
        nargs="+",
        default=list(BENCH_WEAVE_PERIOD),
        metavar="S",
        help="s; two values: drawn uniformly between them from the seed's stream "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--real-weave",
        action="store_true",
        help="weave as the real ring's wall follower does (followed_wall: about 0.21 m, 18.8 s)",
    )
    parser.add_argument("--ring-radius", type=float, default=0.27, help="SCITOS G5 sonar ring, m")
    parser.add_argument(
        "--min-range", type=float, default=0.2, help="the real sonars read down to ~0.3 m"
    )
    parser.add_argument(
        "--fov", type=float, default=RingConfig().fov_deg, help="cone angle, deg (ours: DYP-A21)"
    )
    parser.add_argument("--seed", type=int, default=0, help="the sensor noise's random stream")
    return parser


def weave_from(ring: np.ndarray, args: argparse.Namespace) -> None:
    """With ``--real-weave``: ``--weave`` / ``--weave-period`` the real ring's, read off its
    followed-wall sensor; else the options' (checked: one period or a range of two)."""
    if len(args.weave_period) not in (1, 2) or min(args.weave_period) <= 0:
        raise ValueError(f"--weave-period: one or two positive s, got {args.weave_period}")
    if args.real_weave:
        trace = followed_wall(ring, args.cycle_hz, args.ring_radius)
        args.weave = trace["weave_amplitude"]
        args.weave_period = [trace["weave_period_s"]]


def speed_from(ring: np.ndarray, args: argparse.Namespace) -> None:
    """Without ``--speed``: the real ring's speed at a wall ahead (``approach_speed``)."""
    if args.speed is None:
        args.speed = approach_speed(ring, args.cycle_hz)
        if not np.isfinite(args.speed):
            raise ValueError("no straight stretch of the real front sensor to read a speed off")
    elif args.speed <= 0:
        raise ValueError(f"--speed: positive m/s, got {args.speed}")


def weave_label(args: argparse.Namespace) -> str:
    period = args.weave_period
    when = f"{period[0]:g} s" if len(period) == 1 else f"{period[0]:g}-{period[1]:g} s (seeded)"
    return f"weave {args.weave:.3g} m, {when}" + (" (the real ring's)" if args.real_weave else "")


def main() -> None:
    args = parser().parse_args()
    try:
        office, ring = load_office(args.office), load_uci(args.csv)
        weave_from(ring, args)
        speed_from(ring, args)
        sim_ring = simulate(office, args)
    except (ConfigError, ValueError) as err:
        sys.exit(str(err))
    try:
        trace = [followed_wall(x, args.cycle_hz, args.ring_radius) for x in (ring, sim_ring)]
    except ValueError as err:
        sys.exit(f"--duration {args.duration:g}: {err}; the lap is looked for 60-300 s back")
    real, sim = statistics(ring), statistics(sim_ring)
    print("| wall follower, from the followed-wall sensor | real | simulated |")
    print("|---|---|---|")
    for key, label in (
        ("wall_distance", "centre to wall, m"),
        ("weave_amplitude", "weave amplitude, m"),
        ("weave_period_s", "weave period, s"),
        ("lap_s", "lap, s"),
    ):
        print(f"| {label} | {trace[0][key]:.2f} | {trace[1][key]:.2f} |")
    speeds = [approach_speed(x, args.cycle_hz) for x in (ring, sim_ring)]
    print(f"| speed at a wall ahead (front sensor), m/s | {speeds[0]:.3f} | {speeds[1]:.3f} |")
    print()
    print(
        f"| statistic | real (UCI, {args.csv.name}) | simulated ({args.office.name}, "
        f"{office.room[0]:g} x {office.room[1]:g} m, {weave_label(args)}, seed {args.seed}) |"
    )
    print("|---|---|---|")
    print(
        f"| no echo, all readings | {100 * real['no_echo']:.1f} % | {100 * sim['no_echo']:.1f} % |"
    )
    print(
        f"| flicker (echo, then none) | {100 * real['flicker']:.1f} % | {100 * sim['flicker']:.1f} % |"
    )
    print(
        f"| jitter, median abs diff | {1000 * real['jitter']:.1f} mm | {1000 * sim['jitter']:.1f} mm |"
    )
    print(f"| range deciles 10..90 %, m | {fmt(real['deciles'])} | {fmt(sim['deciles'])} |")
    print()
    print(
        "| sensor facing (deg, clockwise from front) | "
        + " | ".join(str(30 * k) for k in range(12))
        + " |"
    )
    print("|---" * 13 + "|")
    for name, key, scale in (
        ("no echo %", "no_echo_per_sensor", 100),
        ("jitter mm", "jitter_per_sensor", 1000),
    ):
        for label, st in (("real", real), ("sim", sim)):
            print(f"| {name}, {label} | " + " | ".join(f"{scale * v:.1f}" for v in st[key]) + " |")
    print()
    bins = " | ".join(f"{a:.1f}-{b:.1f}" for a, b in zip(BINS[:-1], BINS[1:]))
    print(f"| range bin, m | {bins} |")
    print("|---" * (len(BINS)) + "|")
    for label, st in (("real %", real), ("sim %", sim)):
        print(f"| {label} | " + " | ".join(f"{100 * v:.1f}" for v in st["histogram"]) + " |")
    sim_scored, real_scored = scored(sim), scored(real)
    errors = signed_errors(sim_scored, real_scored)
    print("| sim vs real | " + " | ".join(f"{100 * e:+.0f} %" for e in errors[2:]) + " |")
    print()
    print("Where the echoes come from (each quarter of the ring's share of all echoes, %):")
    print()
    sectors = [sector_histograms(x) for x in (ring, sim_ring)]
    print(f"| quarter of the ring | {bins} |")
    print("|---" * (len(BINS)) + "|")
    for k, (name, sensors) in enumerate(RING_SECTORS.items()):
        facing = ", ".join(str(30 * i) for i in sensors)
        for label, h in (("real", sectors[0]), ("sim", sectors[1])):
            row = " | ".join(f"{100 * v:.1f}" for v in h[k])
            print(f"| {name} ({facing} deg), {label} | {row} |")
    print(
        f"\nWithin {100 * WITHIN:.0f} % of the real ring: {within(sim_scored, real_scored)}"
        f" of the {len(errors)} scored statistics (no echo {100 * errors[0]:+.0f} %, flicker "
        f"{100 * errors[1]:+.0f} %, the {len(errors) - 2} range bins)"
    )


if __name__ == "__main__":
    main()
