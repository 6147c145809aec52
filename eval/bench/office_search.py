"""Search for a furnished office whose simulated ring reads like the real one (UCI wall following).

    .venv/bin/python -m eval.bench.office_search ../shared/data/ultrasonic/uci-wall-following-24.csv \\
        --out runs/office.yaml --trials 200 --seed 0

A random search over offices, then a local refinement (hill climbing) of the best one. Each
candidate runs the bench (``sim_calibration``: its wall follower, sensors, defaults and noise seed)
and is ranked (``rank``) on the 12 statistics the target names, relative to the real ring's: the
no-echo rate and the flicker rate both within 20 % first (candidates missing either rank below any
that keep both), then the count of the 10 range-histogram bins within 20 %, then the worst relative
error of the 12 (``score``). With ``--settle N``, N more refinement steps scored as the bench
scores, at 600 s on three noise seeds (``settled``), so that the office kept does not owe its
rank to one draw of the sensors' noise.

Constrained by what the real ring measures (computed from the CSV at run time):

- the room's width: the real robot's 90 deg sensor (across the room, away from the followed wall)
  holds a steady far reading on one leg (``across``: the modal 0.1 m bin of its echoes beyond
  2.5 m); that plus the ring radius and the centre-to-wall distance, +-``ACROSS_TOLERANCE``;
- the room's length: the lap. The bench drives its set path at ``--speed`` (by default the real
  ring's speed at a wall ahead, ``approach_speed``), so a real lap of ``followed_wall``'s lap_s
  gives the path's length, +-``LAP_TOLERANCE``, and the length follows;
- the lane: the wall follower's path plus its weave (the bench's: 0.05 m by default; the real
  robot's, about 0.21 m, with ``--real-weave``), the ring radius and
  ``sim_calibration.LANE_MARGIN`` stays free of furniture.

Room shapes (``--shapes``, ``SHAPES``): ``closed`` (four walls); ``doorway`` (one or two openings
0.8-2 m wide, each onto a corridor whose far wall stands ``BEYOND`` m out, or onto a larger
space whose walls are beyond the ring's range, so nothing echoes there; a reactive follower holds
its line across a doorway, so each lies on a straight leg of its lane); ``open-side`` (a whole side open onto an open-plan floor, the lap's fourth side a row of
units, desks or cabinets, standing along it with gaps of at most ``MAX_GAP``, which the follower
follows there). Any stretch without wall or unit is at most ``MAX_GAP`` long and off the lane's
corner turns. With ``--l-room`` every office is an L (``Notch``: a corner cut away, closed or with
doorways): the real robot turns left once a lap, where its followed-wall sensor loses the wall.

Fitted (a plausible office; none of the sensor model is touched): the room's width and length
within those bands, its openings (or open side's row of units), and 3-8 pieces of furniture, each a box (0.3-1.6 m a side, any rotation), a
round piece (0.3-1.6 m across) or a unit against a wall (0.3-1.6 m long, as deep as the lane
allows), of plaster, foam brick, wood or metal, not overlapping, clear of the lane.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from egst_graph.atomic import atomic_write_text
from egst_graph.sim.world import point_segment_distance, points_in_polygon
from eval.bench.sim_calibration import (
    BINS,
    CIRCLE_SIDES,
    CORNERS,
    LANE_CORNER,
    OFFICE_MATERIALS,
    SIDES,
    WITHIN,
    Notch,
    Office,
    Opening,
    Piece,
    followed_wall,
    lane,
    lane_half_width,
    load_uci,
    outline,
    relative_errors,
    scored,
    signed_errors,
    simulate,
    speed_from,
    statistics,
    weave_from,
    weave_label,
    within,
)
from eval.bench.sim_calibration import (
    parser as bench_parser,
)

ACROSS_SENSOR = 3  # faces 90 deg: across the room, away from the followed wall
ACROSS_FROM = 2.5  # m: its echoes beyond this are the far side of the room
ACROSS_TOLERANCE = 0.3  # m either side of the measured width
LAP_TOLERANCE = 0.1  # relative, on the path length
SIZE = (0.3, 1.6)  # m: a piece's extent
N_PIECES = (3, 8)  # free-standing pieces and units against a wall, besides an open side's row
SHAPES = ("closed", "doorway", "open-side")
DOORWAY = (0.8, 2.0)  # m: a single door to a wide double doorway
BEYOND = (0.5, 4.0)  # m: a doorway's corridor, to its far wall
OPEN_BEYOND = 1 / 3  # chance that a doorway opens onto a space with nothing in range
MAX_GAP = DOORWAY[1]  # m: the longest stretch without wall a reactive follower crosses straight
GAP = 0.05  # m between two pieces
PROGRESS = (
    TextColumn("{task.description}"),
    BarColumn(),
    MofNCompleteColumn(),
    TimeElapsedColumn(),
)
STATS = ["no echo", "flicker"] + [f"{a:.1f}-{b:.1f} m" for a, b in zip(BINS[:-1], BINS[1:])]


def score(sim: np.ndarray, real: np.ndarray) -> float:
    """Worst relative error of ``sim`` against ``real`` (``scored``): 0 when they are equal."""
    return float(np.max(relative_errors(sim, real)))


def rank(sim: np.ndarray, real: np.ndarray, limit: float = WITHIN) -> tuple[int, int, float]:
    """Sort key, lower is better: no echo and flicker both within ``limit`` (relative) first,
    then more range bins within it, then the worst relative error (``score``)."""
    ok = relative_errors(sim, real) <= limit
    return (int(not ok[:2].all()), -int(ok[2:].sum()), score(sim, real))


@dataclass(frozen=True)
class Bounds:
    width: tuple[float, float]
    path_length: tuple[float, float]
    clearance: float  # robot centre to the walls
    half_width: float  # of the lane kept free: weave + ring radius + margin

    def length(self, width: float, path_length: float, corners: int = 4) -> float:
        """Room length whose lane (``sim_calibration.lane``) is ``path_length`` long; an L's
        (six corners) as its bounding rectangle's, less two more rounded turns."""
        c, r = self.clearance, LANE_CORNER
        return path_length / 2 - width + 4 * c + corners * (r - np.pi * r / 4)


def bounds(ring: np.ndarray, args: argparse.Namespace) -> Bounds:
    """The room's measured bands (module docstring); ``args``: the bench's, weave set."""
    trace = followed_wall(ring, args.cycle_hz, args.ring_radius)
    far = ring[:, ACROSS_SENSOR]
    far = far[np.isfinite(far) & (far > ACROSS_FROM)]
    counts, edges = np.histogram(far, np.arange(ACROSS_FROM, 5.0 + 1e-9, 0.1))
    across = edges[np.argmax(counts)] + 0.05 + args.ring_radius + trace["wall_distance"]
    path = args.speed * trace["lap_s"]
    return Bounds(
        width=(across - ACROSS_TOLERANCE, across + ACROSS_TOLERANCE),
        path_length=((1 - LAP_TOLERANCE) * path, (1 + LAP_TOLERANCE) * path),
        clearance=args.wall_distance,
        half_width=lane_half_width(args),
    )


# --- candidates: a room and its pieces in the search's own terms --------------------------------


@dataclass(frozen=True)
class Spec:
    """One piece: ``box`` (x, y, a, b, angle), ``round`` (x, y, radius) or ``wall``
    (side 0-3: bottom, right, top, left; offset along it, length, depth)."""

    kind: str
    material: str
    p: tuple[float, ...]


@dataclass(frozen=True)
class Candidate:
    """A room; ``openings``: (side 0-3, from, to, beyond) gaps in its walls (``Opening``; ``to``
    inf: to the side's end; ``beyond`` None: nothing in range behind it); ``row``: the
    units (``wall`` specs) standing along an open side, which the follower follows there."""

    width: float
    path_length: float
    specs: tuple[Spec, ...]
    openings: tuple[tuple[int, float, float, float | None], ...] = ()
    row: tuple[Spec, ...] = ()
    notch: tuple[int, float, float] | None = None  # corner (``CORNERS``), size along x and y

    @property
    def corners(self) -> int:
        return 4 if self.notch is None else 6

    def room_notch(self) -> Notch | None:
        if self.notch is None:
            return None
        k, a, b = self.notch
        return Notch(corner=CORNERS[k], size=(round(a, 3), round(b, 3)))


def piece(spec: Spec, name: str, width: float, height: float) -> Piece:
    if spec.kind == "round":
        return Piece(name=name, material=spec.material, circle=spec.p)
    if spec.kind == "box":
        x, y, a, b, angle = spec.p
        corners = np.array([[-a, -b], [a, -b], [a, b], [-a, b]]) / 2
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        pts = corners @ rot.T + (x, y)
    else:
        side, offset, length, depth = spec.p
        u, v = offset, offset + length
        pts = [
            np.array([[u, 0], [v, 0], [v, depth], [u, depth]]),
            np.array([[width - depth, u], [width, u], [width, v], [width - depth, v]]),
            np.array([[u, height - depth], [v, height - depth], [v, height], [u, height]]),
            np.array([[0, u], [depth, u], [depth, v], [0, v]]),
        ][int(side)]
    return Piece(name=name, material=spec.material, polygon=[tuple(q) for q in np.round(pts, 3)])


def uncovered(c: Candidate, height: float) -> list[tuple[int, float, float]]:
    """(side, from, to): the stretches of the openings with no unit against that side."""
    out, sides = [], (c.width, height, c.width, height)
    for side, a, b, _ in c.openings:
        b = min(b, sides[side])
        cover = sorted(
            (s.p[1], s.p[1] + s.p[2])
            for s in c.specs + c.row
            if s.kind == "wall" and s.p[0] == side
        )
        start = a
        for u, v in cover + [(b, b)]:
            if u > start:
                out.append((side, start, min(u, b)))
            start = max(start, v)
            if start >= b:
                break
    return [(side, u, v) for side, u, v in out if v - u > 1e-9]


def shape(c: Candidate) -> str:
    """Which of ``SHAPES`` the candidate is."""
    return "closed" if not c.openings else "open-side" if c.row else "doorway"


def fits(spec: Spec) -> bool:
    """A piece's size within ``SIZE`` (each side of a box, a round piece across, a unit's length;
    a unit some depth): random pieces start so, and a mutation must not take them out."""
    if spec.kind == "box":
        return all(SIZE[0] <= v <= SIZE[1] for v in spec.p[2:4])
    if spec.kind == "round":
        return SIZE[0] <= 2 * spec.p[2] <= SIZE[1]
    return SIZE[0] <= spec.p[2] <= SIZE[1] and spec.p[3] > 0


def office(c: Candidate, bounds: Bounds) -> Office | None:
    """The candidate's office, or None where it is not one (outside the room, in the lane,
    overlapping, or with a stretch without wall the follower could not cross straight: longer than
    ``MAX_GAP`` or reaching into a corner's turn)."""
    # the room as the office writes it (mm): every check here, and the bench's, sees the same one
    height = round(bounds.length(c.width, c.path_length, c.corners), 3)
    c = replace(c, width=round(c.width, 3))
    if not all(fits(s) for s in c.specs + c.row):
        return None
    if c.notch is not None and not notch_fits(c, height, bounds):
        return None
    gaps = uncovered(c, height)
    if not c.row and (  # doorways: each 0.8-2 m wide, no unit standing in one
        any(not DOORWAY[0] <= b - a <= DOORWAY[1] for _, a, b, _ in c.openings)
        or sum(v - u for _, u, v in gaps) < sum(b - a for _, a, b, _ in c.openings) - 1e-9
    ):
        return None
    for side, u, v in gaps:
        along = c.width if side in (0, 2) else height
        if (
            v - u > MAX_GAP
            or u < bounds.clearance + LANE_CORNER
            or v > along - bounds.clearance - LANE_CORNER
        ):
            return None
    specs = c.specs + c.row
    pieces = [piece(s, f"{s.kind}-{k + 1}", c.width, height) for k, s in enumerate(specs)]
    pts = [p.points() for p in pieces]
    if any(np.any(q < 0) or np.any(q > (c.width + 1e-9, height + 1e-9)) for q in pts):
        return None
    path = lane(outline(c.width, height, c.room_notch()), bounds.clearance)
    segs = [p.segments() for p in pieces]
    if any(point_segment_distance(path, s).min() < bounds.half_width for s in segs):
        return None
    for i in range(len(pieces)):
        for j in range(i):
            if (
                point_segment_distance(pts[i], segs[j]).min() < GAP
                or points_in_polygon(pts[i][:1], pts[j])[0]
                or points_in_polygon(pts[j][:1], pts[i])[0]
            ):
                return None
    sides = (c.width, height, c.width, height)
    openings = [
        Opening(
            side=SIDES[k],
            span=(round(a, 3), round(min(b, sides[k]), 3)),
            beyond=None if d is None else round(d, 3),
        )
        for k, a, b, d in c.openings
    ]
    try:
        return Office(
            room=(c.width, height), openings=openings, pieces=pieces, notch=c.room_notch()
        )
    except ValueError:  # an opening off its side or in the notch, a piece in the notch
        return None


def notch_fits(c: Candidate, height: float, bounds: Bounds) -> bool:
    """An L's cut leaves the lane its turns: each of the cut's two faces holds two of them, each
    arm of the room two more and the lane between; a doorway on a cut side stays on a straight
    leg, one turn's room off the cut."""
    k, a, b = c.notch
    turn = bounds.clearance + LANE_CORNER
    if min(a, b) < 2 * LANE_CORNER or c.width - a < 2 * turn or height - b < 2 * turn:
        return False
    room = Office(room=(c.width, height), notch=c.room_notch())
    for side, u, v, _ in c.openings:
        cut = room.cut(SIDES[side])
        if cut is not None and not (v <= cut[0] - turn or u >= cut[1] + turn):
            return False
    return True


def random_spec(rng: np.random.Generator, width: float, height: float, bounds: Bounds) -> Spec:
    material = str(rng.choice(OFFICE_MATERIALS))
    kind = str(rng.choice(["box", "round", "wall"]))
    inner = bounds.clearance + bounds.half_width  # the lane's inner edge, from the walls
    x, y = rng.uniform(inner, width - inner), rng.uniform(inner, height - inner)
    if kind == "box":
        a, b = rng.uniform(*SIZE, 2)
        return Spec(kind, material, (x, y, a, b, rng.uniform(0, np.pi / 2)))
    if kind == "round":
        return Spec(kind, material, (x, y, rng.uniform(*SIZE) / 2))
    side = int(rng.integers(4))
    along = width if side in (0, 2) else height
    length = rng.uniform(*SIZE)
    depth = rng.uniform(0.1, bounds.clearance - bounds.half_width)
    return Spec(kind, material, (side, rng.uniform(0, along - length), length, depth))


def random_openings(
    rng: np.random.Generator, shape: str, width: float, height: float, bounds: Bounds
) -> tuple[tuple[tuple[int, float, float], ...], tuple[Spec, ...]]:
    """Openings and an open side's row of units for a ``shape`` (``SHAPES``)."""
    if shape == "closed":
        return (), ()
    inner = bounds.clearance + LANE_CORNER  # the lane's straight legs start this far along a side
    if shape == "doorway":
        doors = []
        for _ in range(int(rng.integers(1, 3))):
            side = int(rng.integers(4))
            along = width if side in (0, 2) else height
            w = rng.uniform(*DOORWAY)
            if along - 2 * inner > w:
                a = rng.uniform(inner, along - inner - w)
                doors.append((side, float(a), float(a + w), random_beyond(rng)))
        return tuple(doors), ()
    side = int(rng.integers(4))  # open-side: the whole side open, a row of units along it
    along = width if side in (0, 2) else height

    def unit(u: float, length: float) -> Spec:
        depth = rng.uniform(0.1, bounds.clearance - bounds.half_width)
        return Spec("wall", str(rng.choice(OFFICE_MATERIALS)), (side, u, length, depth))

    # units at both ends reach past the lane's corner turns; gaps only along its straight leg
    first, last = rng.uniform(min(inner, SIZE[1]), SIZE[1], 2)
    row, u, end = [unit(0.0, first)], first, along - last
    while end - u > MAX_GAP:
        gap, length = rng.uniform(0.3, MAX_GAP), rng.uniform(*SIZE)
        if u + gap + length > end - 0.3:
            break
        row.append(unit(u + gap, length))
        u += gap + length
    row.append(unit(end, last))
    return ((side, 0.0, np.inf, None),), tuple(row)  # to the side's end, whatever the room's size


def random_beyond(rng: np.random.Generator) -> float | None:
    """A doorway's corridor depth (``BEYOND``), or None: nothing in range behind it."""
    return None if rng.random() < OPEN_BEYOND else float(rng.uniform(*BEYOND))


def random_candidate(
    rng: np.random.Generator, bounds: Bounds, shapes: tuple[str, ...] = SHAPES, l_room: bool = False
) -> tuple[Candidate, Office]:
    """A random office of one of ``shapes``; with ``l_room``, an L (a corner cut away: not with
    an open side, whose row of units runs the side's whole length)."""
    while True:
        width, path_length = (
            float(rng.uniform(*bounds.width)),
            float(rng.uniform(*bounds.path_length)),
        )
        height = bounds.length(width, path_length, 6 if l_room else 4)
        notch = random_notch(rng, width, height, bounds) if l_room else None
        shape = str(rng.choice(shapes))
        if l_room and shape == "open-side":
            raise ValueError("an L-shaped office has no open side: --shapes closed doorway")
        openings, row = random_openings(rng, shape, width, height, bounds)
        c = Candidate(width, path_length, (), openings, row, notch)
        if (notch is None and shape != "closed" and not openings) or office(c, bounds) is None:
            continue  # (an L whose doorways found no room is a closed L)
        n = int(rng.integers(N_PIECES[0], N_PIECES[1] + 1))
        for _ in range(200):  # place one at a time, each where it fits
            if len(c.specs) == n:
                return c, office(c, bounds)
            grown = replace(c, specs=c.specs + (random_spec(rng, c.width, height, bounds),))
            if office(grown, bounds) is not None:
                c = grown


def random_notch(
    rng: np.random.Generator, width: float, height: float, bounds: Bounds
) -> tuple[int, float, float]:
    """A corner and a cut of it that leaves each arm of the room its lane (``notch_fits``)."""
    least, turn = 2 * LANE_CORNER, bounds.clearance + LANE_CORNER
    corner = int(rng.integers(len(CORNERS)))
    a = rng.uniform(least, max(least, width - 2 * turn))
    b = rng.uniform(least, max(least, height - 2 * turn))
    return corner, float(a), float(b)


def mutate(rng: np.random.Generator, c: Candidate, bounds: Bounds) -> tuple[Candidate, Office]:
    """A small change (room, one piece's place, size, angle or material; a piece added,
    removed or replaced) that is still an office."""
    if c.notch is not None and rng.random() < 0.25:  # the cut larger or smaller
        while True:
            corner, a, b = c.notch
            new = replace(c, notch=(corner, a + rng.normal(0, 0.1), b + rng.normal(0, 0.1)))
            if (o := office(new, bounds)) is not None:
                return new, o
    while True:
        move = rng.integers(7 if c.openings else 6)
        specs = list(c.specs)
        k = int(rng.integers(len(specs)))
        new = c
        if move == 0:
            new = replace(
                c,
                width=float(np.clip(c.width + rng.normal(0, 0.05), *bounds.width)),
                path_length=float(np.clip(c.path_length + rng.normal(0, 0.2), *bounds.path_length)),
            )
        elif move in (1, 2):  # move or resize
            p = np.array(specs[k].p)
            scale = {
                "box": [0.1, 0.1, 0.1, 0.1, 0.2],
                "round": [0.1, 0.1, 0.05],
                "wall": [0, 0.1, 0.1, 0.03],
            }
            p = p + rng.normal(0, 1, len(p)) * scale[specs[k].kind]
            specs[k] = replace(specs[k], p=tuple(float(v) for v in p))
        elif move == 3:
            specs[k] = replace(specs[k], material=str(rng.choice(OFFICE_MATERIALS)))
        elif move == 6 and c.openings:  # an opening moved or resized, or a row unit changed
            i = int(rng.integers(len(c.openings)))
            side, a, b, beyond = c.openings[i]
            if c.row:
                row = list(c.row)
                j = int(rng.integers(len(row)))
                p = np.array(row[j].p) + rng.normal(0, 1, 4) * [0, 0.1, 0.1, 0.03]
                if rng.random() < 0.3:
                    row[j] = replace(row[j], material=str(rng.choice(OFFICE_MATERIALS)))
                row[j] = replace(row[j], p=tuple(float(v) for v in p))
                new = replace(c, row=tuple(row))
            else:
                shift, grow = rng.normal(0, 0.1, 2)
                if rng.random() < 0.3:  # its corridor deeper or shallower, opened or closed
                    beyond = (
                        random_beyond(rng)
                        if beyond is None or rng.random() < 0.2
                        else float(np.clip(beyond + rng.normal(0, 0.3), *BEYOND))
                    )
                others = c.openings[:i] + c.openings[i + 1 :]
                new = replace(c, openings=(*others, (side, a + shift, b + shift + grow, beyond)))
        elif move == 4 and len(specs) > N_PIECES[0]:
            del specs[k]
        else:
            height = bounds.length(c.width, c.path_length, c.corners)
            spec = random_spec(rng, c.width, height, bounds)
            if len(specs) < N_PIECES[1] and rng.random() < 0.5:
                specs.append(spec)
            else:
                specs[k] = spec
        new = replace(new, specs=tuple(specs))
        if (
            new != c
            and N_PIECES[0] <= len(new.specs) <= N_PIECES[1]
            and (o := office(new, bounds)) is not None
        ):
            return new, o


def evaluate(o: Office, args: argparse.Namespace) -> np.ndarray:
    return scored(statistics(simulate(o, args)))


def dump(o: Office, path: Path, header: str) -> None:
    data = {
        "room": list(o.room),
        "walls": o.walls,
        "openings": [
            {"side": q.side, "span": list(q.span)}
            | ({"beyond": q.beyond} if q.beyond is not None else {})
            for q in o.openings
        ],
        "pieces": [
            {"name": p.name, "material": p.material}
            | ({"circle": [round(v, 3) for v in p.circle]} if p.circle else {})
            | ({"sides": p.sides} if p.circle and p.sides != CIRCLE_SIDES else {})
            | ({"polygon": [[round(x, 3), round(y, 3)] for x, y in p.polygon]} if p.polygon else {})
            for p in o.pieces
        ],
    } | ({"notch": {"corner": o.notch.corner, "size": list(o.notch.size)}} if o.notch else {})
    body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)
    atomic_write_text(
        path, "".join(f"# {line}\n".replace("# \n", "#\n") for line in header.splitlines()) + body
    )


def table(real: np.ndarray, sims: dict[str, np.ndarray]) -> Table:
    t = Table(title="scored statistics, % (relative error)")
    t.add_column("statistic")
    t.add_column("real", justify="right")
    for name in sims:
        t.add_column(name, justify="right")
    errors = {name: signed_errors(s, real) for name, s in sims.items()}
    for i, label in enumerate(STATS):
        t.add_row(
            label,
            f"{100 * real[i]:.1f}",
            *(f"{100 * s[i]:.1f} ({100 * errors[name][i]:+.0f} %)" for name, s in sims.items()),
        )
    t.add_row("score (worst)", "", *(f"{100 * score(s, real):.0f} %" for s in sims.values()))
    return t


SETTLE_SEEDS = (0, 1, 2)
SETTLE_DURATION = 600.0  # s: the bench's


def as_bench(args: argparse.Namespace, seed: int) -> argparse.Namespace:
    """The search's bench options at the bench's own duration and noise ``seed``."""
    return argparse.Namespace(**{**vars(args), "duration": SETTLE_DURATION, "seed": seed})


def settled(o: Office, real: np.ndarray, args: argparse.Namespace) -> tuple[tuple, list[int]]:
    """Sort key over ``SETTLE_SEEDS`` at ``SETTLE_DURATION`` (fewest statistics within 20 %, then
    the worst relative error), and the count within on each seed."""
    counts, worst = [], 0.0
    for seed in SETTLE_SEEDS:
        sim = evaluate(o, as_bench(args, seed))
        counts.append(within(sim, real))
        worst = max(worst, score(sim, real))
    return (-min(counts), worst), counts


def settle(
    c: Candidate,
    o: Office,
    real: np.ndarray,
    b: Bounds,
    args: argparse.Namespace,
    steps: int,
    rng: np.random.Generator,
) -> tuple[Candidate, Office, np.ndarray]:
    """``steps`` hill-climbing steps from ``c`` scored by ``settled``; the best, its office and
    its statistics at the bench's seed 0."""
    key, counts = settled(o, real, args)
    with Progress(*PROGRESS, console=Console()) as progress:
        task = progress.add_task("settle", total=steps)
        for _ in range(steps):
            c2, o2 = mutate(rng, c, b)
            key2, counts2 = settled(o2, real, args)
            if key2 < key:
                c, o, key, counts = c2, o2, key2, counts2
            progress.update(
                task, advance=1, description=f"settle, best: {counts} within on seeds 0-2"
            )
    return c, o, evaluate(o, as_bench(args, 0))


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("csv", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="YAML file for the best office")
    ap.add_argument("--trials", type=int, default=200, help="random offices")
    ap.add_argument("--refine", type=int, help="local refinement steps (default: trials / 2)")
    ap.add_argument("--seed", type=int, default=0, help="the search's random stream")
    ap.add_argument(
        "--shapes",
        nargs="+",
        choices=SHAPES,
        default=list(SHAPES),
        help="room shapes the random offices are drawn from (default: all)",
    )
    ap.add_argument(
        "--duration", type=float, default=300.0, help="simulated s per candidate (3 real laps)"
    )
    ap.add_argument(
        "--real-weave",
        action="store_true",
        help="the wall follower weaves as the real one does (the bench's --real-weave; its "
        "wider lane keeps furniture farther from the path)",
    )
    ap.add_argument(
        "--l-room",
        action="store_true",
        help="every office an L, one corner cut away (the real robot turns left once a lap, where "
        "its followed-wall sensor loses the wall)",
    )
    ap.add_argument(
        "--speed", type=float, help="the bench's --speed, m/s (default: the real ring's)"
    )
    ap.add_argument(
        "--settle",
        type=int,
        default=0,
        metavar="N",
        help="then N more refinement steps, each scored as the bench scores (600 s) on the "
        "noise seeds 0, 1 and 2: a change is kept when the fewest statistics within 20 %% over "
        "the three rises, or holds with a smaller worst error (a 300 s winner is partly luck)",
    )
    ap.add_argument("--settle-seed", type=int, default=1, help="the settling steps' random stream")
    opts = ap.parse_args()
    bench = ["--real-weave"] if opts.real_weave else []
    bench += ["--speed", str(opts.speed)] if opts.speed is not None else []
    args = bench_parser().parse_args([str(opts.csv), "--duration", str(opts.duration), *bench])
    ring = load_uci(opts.csv)
    weave_from(ring, args)
    speed_from(ring, args)
    real = scored(statistics(ring))
    b = bounds(ring, args)
    rng = np.random.default_rng(opts.seed)
    refine = opts.trials // 2 if opts.refine is None else opts.refine
    console = Console()
    console.print(
        f"room width {b.width[0]:.2f}-{b.width[1]:.2f} m, lane {b.path_length[0]:.1f}-"
        f"{b.path_length[1]:.1f} m long, lane half-width {b.half_width:.2f} m"
    )
    best, best_office, best_sim, best_rank = None, None, None, (2, 0, np.inf)
    per_shape: dict[str, tuple[int, int, float]] = {}
    with Progress(*PROGRESS, console=console) as progress:
        task = progress.add_task("random", total=opts.trials + refine)
        for step in range(opts.trials + refine):
            if step < opts.trials or best is None:
                c, o = random_candidate(rng, b, tuple(opts.shapes), opts.l_room)
            else:
                c, o = mutate(rng, best, b)
            sim = evaluate(o, args)
            r = rank(sim, real)
            per_shape[shape(c)] = min(per_shape.get(shape(c), r), r)
            if r < best_rank:
                best, best_office, best_sim, best_rank = c, o, sim, r
            stage = "random" if step < opts.trials else "refine"
            progress.update(
                task,
                advance=1,
                description=f"{stage}, best: no echo + flicker {'missed' if best_rank[0] else 'met'}"
                f", {-best_rank[1]} bins, worst {100 * best_rank[2]:.0f} %",
            )
    scored_at = f"{opts.duration:g} s"
    if opts.settle:
        best, best_office, best_sim = settle(
            best, best_office, real, b, args, opts.settle, np.random.default_rng(opts.settle_seed)
        )
        best_rank, scored_at = rank(best_sim, real), f"{SETTLE_DURATION:g} s, seed 0"
    for name, (miss, bins, worst) in sorted(per_shape.items()):
        console.print(
            f"best {name}: no echo + flicker {'missed' if miss else 'met'}, {-bins} bins within"
            f" {100 * WITHIN:.0f} %, worst {100 * worst:.0f} %"
        )
    console.print(table(real, {f"best ({scored_at})": best_sim}))
    worst = STATS[int(np.argmax(relative_errors(best_sim, real)))]
    dump(
        best_office,
        opts.out,
        f"An office for eval.bench.sim_calibration, found by\n"
        f"  python -m eval.bench.office_search {opts.csv} --out {opts.out} --trials {opts.trials}"
        f" --refine {refine} --seed {opts.seed} --duration {opts.duration:g}"
        f" --shapes {' '.join(opts.shapes)}{' --real-weave' if opts.real_weave else ''}"
        f"{' --l-room' if opts.l_room else ''}"
        f"{f' --speed {opts.speed:g}' if opts.speed is not None else ''}"
        f"{f' --settle {opts.settle} --settle-seed {opts.settle_seed}' if opts.settle else ''}\n"
        f"Bench: {weave_label(args)}, {args.speed:.3f} m/s, {scored_at}. Within {100 * WITHIN:.0f} %: {within(best_sim, real)} of 12"
        f" (no echo + flicker {'missed' if best_rank[0] else 'met'}, {-best_rank[1]} bins);"
        f" worst {100 * best_rank[2]:.0f} %, at {worst}.\n",
    )
    console.print(f"wrote {opts.out}")


if __name__ == "__main__":
    sys.exit(main())
