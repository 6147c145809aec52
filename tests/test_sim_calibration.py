"""The sim-to-real bench's statistics, its UCI reader and its office files, and the office search,
on hand-made readings and rooms with known answers."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from egst_graph.config import ConfigError, build
from egst_graph.sim.sensors.fan import cast_rays
from egst_graph.sim.world import point_segment_distance
from eval.bench.office_search import (
    DOORWAY,
    MAX_GAP,
    N_PIECES,
    SHAPES,
    SIZE,
    Bounds,
    Candidate,
    Spec,
    dump,
    mutate,
    random_candidate,
    rank,
    score,
    shape,
    uncovered,
)
from eval.bench.office_search import office as search_office
from eval.bench.sim_calibration import (
    BENCH_WEAVE,
    BINS,
    FOLLOWED_SENSOR,
    OFFICE_FILE,
    Notch,
    Office,
    Opening,
    Piece,
    approach_speed,
    followed_wall,
    lane,
    lane_half_width,
    lane_intrusions,
    load_office,
    load_uci,
    outline,
    scored,
    sector_histograms,
    signed_errors,
    simulate,
    speed_from,
    statistics,
    weave_from,
    within,
)
from eval.bench.sim_calibration import parser as bench_parser

INF = np.inf
REAL_SPEED = 0.13720766129032264  # m/s: approach_speed of the real ring (the bench's default)


def test_statistics_on_known_readings():
    # Two sensors, four frames. Sensor 0: echo, none, echo, echo; sensor 1: too close, then echoes.
    r = np.array([[1.20, -INF], [INF, 0.70], [1.25, 0.72], [1.29, 4.90]])
    st = statistics(r)
    assert st["no_echo"] == pytest.approx(1 / 8)
    assert np.allclose(st["no_echo_per_sensor"], [0.25, 0.0])
    # flicker: echoes followed by none / echoes that have a next frame = 1 / 5
    assert st["flicker"] == pytest.approx(1 / 5)
    # jitter: |diff| where both frames echo: sensor 0: 0.04; sensor 1: 0.70 (from -inf as 0), 0.02, 4.18
    assert st["jitter"] == pytest.approx(np.median([0.04, 0.70, 0.02, 4.18]))
    assert np.allclose(st["jitter_per_sensor"], [0.04, 0.70])
    # histogram of the 7 echoes: -inf in the lowest bin, 0.70 / 0.72 in 0.5-1, three at 1-1.5, 4.90 last
    expected = np.zeros(len(BINS) - 1)
    expected[[0, 1, 2, 9]] = [1, 2, 3, 1]
    assert np.allclose(st["histogram"], expected / 7)


def test_sector_histograms_split_the_histogram_by_quarter_of_the_ring():
    # Three frames of a 12-sensor ring, every sensor at 2.2 m but: frame 0 hears the wall side
    # (270 deg) at 0.6 m and the front at 1.2 m; frame 1 the front too close, the back (180 deg)
    # at 4.9 m; frame 2 nothing at 90 deg. 35 echoes.
    r = np.full((3, 12), 2.2)
    r[0, 9], r[0, 0] = 0.6, 1.2
    r[1, 0], r[1, 6], r[2, 3] = -INF, 4.9, INF
    h = sector_histograms(r)
    expected = np.zeros((4, len(BINS) - 1))
    expected[0, [0, 2, 4]] = [1, 1, 7]  # front: too close (lowest bin), 1.2 m, seven at 2.2 m
    expected[1, 4] = 8  # open side: eight at 2.2 m, one silent
    expected[2, [4, 9]] = [8, 1]  # back
    expected[3, [1, 4]] = [1, 8]  # wall side
    assert np.allclose(h, expected / 35)
    assert np.allclose(h.sum(axis=0), statistics(r)["histogram"])


def test_load_uci_keeps_every_second_sensor_and_reads_5_m_as_no_echo(tmp_path):
    rows = [[0.5 + 0.01 * k for k in range(24)], [5.0] * 24]
    path = tmp_path / "uci.csv"
    path.write_text(
        ",".join(f"S{k + 1}" for k in range(24))
        + ",Class\n"
        + "\n".join(",".join(f"{v:.3f}" for v in row) + ",Move-Forward" for row in rows)
    )
    ring = load_uci(path)
    assert ring.shape == (2, 12)
    assert np.allclose(ring[0], 0.5 + 0.02 * np.arange(12)) and np.all(np.isposinf(ring[1]))


def _ring(wall_side: np.ndarray) -> np.ndarray:
    r = np.full((len(wall_side), 12), 2.0)
    r[:, FOLLOWED_SENSOR] = wall_side
    return r


def test_followed_wall_reads_distance_weave_and_lap_off_the_wall_side_sensor():
    rate = 10.0
    t = np.arange(0.0, 240.0, 1.0 / rate)  # whole weave periods
    weave = 0.6 + 0.2 * np.sin(2 * np.pi * t / 20.0)  # 20 s weave, 0.2 m either side
    # Once a 100 s lap: a cupboard 0.3 m into the lane for 20 s, a doorway (3 m: not the wall), a
    # corner with no echo.
    lap = weave - 0.3 * ((t % 100.0) >= 40.0) * ((t % 100.0) < 60.0)
    lap[(t % 100.0) < 8.0] = 3.0
    lap[(t % 100.0) > 95.0] = INF
    st = followed_wall(_ring(weave), rate, ring_radius=0.27)
    assert st["wall_distance"] == pytest.approx(0.87, abs=1e-3)
    assert st["weave_amplitude"] == pytest.approx(0.2, abs=1e-3)
    assert st["weave_period_s"] == pytest.approx(20.0)
    assert followed_wall(_ring(lap), rate, ring_radius=0.27)["lap_s"] == pytest.approx(100.0)


def test_approach_speed_is_the_median_of_the_front_sensors_straight_stretches():
    rate = 10.0
    front = np.full(200, 2.0)
    front[10:41] = 3.0 - 0.012 * np.arange(31)  # 30 steps of 1.2 cm: 0.12 m/s at a wall
    front[60:86] = 0.5 + 0.02 * np.arange(26)  # 25 steps of 2 cm the other way: 0.2 m/s
    front[100:151] = 1.0 + 0.015 * np.arange(51)  # 50 steps: 0.15 m/s
    front[160:175] = 1.0 + 0.015 * np.arange(15)  # 14 steps: too short to count
    front[120] = INF  # no echo splits it: 19 and 29 steps, of which only the second counts
    r = np.full((200, 12), 2.0)
    r[:, 0] = front
    assert approach_speed(r, rate) == pytest.approx(np.median([0.12, 0.2, 0.15]))
    assert np.isnan(approach_speed(np.full((50, 12), INF), rate))


def test_followed_wall_refuses_readings_too_short_for_a_lap():
    rate = 10.0
    with pytest.raises(ValueError, match="too few for a period"):
        followed_wall(_ring(0.6 + 0.05 * np.sin(np.arange(400) / 8.0)), rate, ring_radius=0.27)


def test_followed_wall_refuses_a_ring_that_never_sees_the_wall():
    with pytest.raises(ValueError, match="sensor 9: fewer than 10 echoes nearer than 1.0 m"):
        followed_wall(_ring(np.full(100, INF)), 10.0, ring_radius=0.27)


# --- the office: a YAML file of a room and its furniture -------------------------------------------

UCI_CSV = Path(__file__).resolve().parents[2] / "shared/data/ultrasonic/uci-wall-following-24.csv"
WEAVE = 0.21  # m: the real ring's weave amplitude (followed_wall on the UCI CSV: 0.211)


def _perimeter(loop: np.ndarray) -> float:
    """Length of a closed path, the last point back to the first."""
    return float(np.linalg.norm(np.diff(loop, axis=0, append=loop[:1]), axis=1).sum())


def _bench_args(**kw):
    argv = ["real.csv", "--weave", str(kw.pop("weave", WEAVE)), "--weave-period", "18.8"]
    argv += ["--speed", str(kw.pop("speed", REAL_SPEED))]
    for key, value in kw.items():
        argv += [f"--{key.replace('_', '-')}", str(value)]
    return bench_parser().parse_args(argv)


def test_the_shipped_office_loads_into_a_world_with_its_furniture_clear_of_the_lane():
    office = load_office(OFFICE_FILE)
    world = office.world()
    width, height = office.room
    # the room, and behind its doorways their far walls
    assert np.all(world.bounds[:2] <= 0) and np.all(world.bounds[2:] >= [width, height])
    walls = office.wall_segments()
    pieces = sum(len(p.segments()) for p in office.pieces)
    assert len(world.segments) == len(walls) + len(office.far_walls()) + pieces
    args = bench_parser().parse_args(["real.csv"])  # the bench's default weave
    assert args.weave == BENCH_WEAVE
    half_width = lane_half_width(args)
    assert lane_intrusions(office, office.lane(args.wall_distance), half_width) == []


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "pieces:\n  - {name: desk, material: wood, polygon: [[1, 1], [2, 1], [2, 2]]}\n"
            "  - {name: bin, material: glass, circle: [2, 2, 0.3]}\n",
            r"pieces\.1\.material: Input should be 'plaster'",
        ),
        (
            "pieces:\n  - {name: desk, material: wood}\n",
            "piece 'desk': give either polygon or circle",
        ),
        (
            "pieces:\n  - {name: table, material: wood, circle: [3.9, 2, 0.3]}\n",
            r"pieces\.0 \('table'\) reaches outside the room",
        ),
        ("doors: 2\n", "doors: unknown key"),
    ],
)
def test_an_office_file_with_a_bad_key_or_piece_is_refused_naming_it(tmp_path, text, message):
    path = tmp_path / "office.yaml"
    path.write_text("room: [4, 4]\n" + text)
    with pytest.raises(ConfigError, match=message):
        load_office(path)


def test_the_shipped_office_is_the_searched_l_shaped_room():
    office = load_office(OFFICE_FILE)
    assert office.room == (4.166, 7.087) and office.walls == "plaster" and office.openings == []
    assert office.notch == Notch(corner="top-right", size=(1.3, 1.425))
    assert [p.name for p in office.pieces] == [
        "wall-1", "round-2", "box-3", "round-4", "wall-5", "wall-6"
    ]  # fmt: skip
    # six walls: the top and right sides stop at the cut, whose two faces close the room
    walls = np.round(office.wall_segments(), 6).tolist()
    assert sorted(walls) == sorted(
        [
            [0.0, 0.0, 4.166, 0.0],  # bottom
            [4.166, 0.0, 4.166, 5.662],  # right, up to the cut
            [0.0, 7.087, 2.866, 7.087],  # top, up to the cut
            [0.0, 0.0, 0.0, 7.087],  # left
            [2.866, 7.087, 2.866, 5.662],  # the cut's two faces
            [2.866, 5.662, 4.166, 5.662],
        ]
    )


def test_an_l_shaped_rooms_lane_turns_left_once_and_keeps_its_clearance():
    office = Office(room=(4.4, 5.0), notch=Notch(corner="bottom-left", size=(1.2, 1.5)))
    corners = office.outline()
    assert corners.tolist() == [[0, 5], [4.4, 5], [4.4, 0], [1.2, 0], [1.2, 1.5], [0, 1.5]]
    loop = office.lane(0.9)
    step = np.diff(loop, axis=0, append=loop[:1])  # closed: the last point back to the first
    heading = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
    turns = np.diff(heading)
    assert heading[-1] - heading[0] == pytest.approx(-2 * np.pi, abs=0.05)  # one lap, clockwise
    assert turns[turns > 0].sum() == pytest.approx(np.pi / 2, abs=0.05)  # one left quarter turn
    # as long as its bounding rectangle's lane less two more rounded turns (2 - pi / 2) 0.5 m each
    rect = lane(outline(4.4, 5.0), 0.9)
    assert _perimeter(loop) == pytest.approx(_perimeter(rect) - 2 * (2 - np.pi / 2) * 0.5, abs=0.02)
    gap = point_segment_distance(loop, office.wall_segments())
    assert gap.min() == pytest.approx(0.9, abs=1e-6)  # the lane's legs along every wall


@pytest.mark.parametrize(
    "notch, pieces, openings, message",
    [
        ({"corner": "top-left", "size": [5.0, 1.0]}, [], [], "notch: size \\[5.0, 1.0\\]"),
        (
            {"corner": "top-left", "size": [1.0, 1.0]},
            [{"name": "desk", "material": "wood", "circle": [0.5, 4.5, 0.2]}],
            [],
            "pieces.0 \\('desk'\\) stands in the notch",
        ),
        (
            {"corner": "bottom-right", "size": [1.0, 1.0]},
            [],
            [{"side": "bottom", "span": [3.0, 3.8]}],
            "a bottom span lies in the notch",
        ),
    ],
)
def test_an_l_shaped_office_refuses_what_does_not_fit_its_cut(notch, pieces, openings, message):
    data = {"room": [4.4, 5.0], "notch": notch, "pieces": pieces, "openings": openings}
    with pytest.raises(ConfigError, match=message):
        build(Office, data)


def test_the_benchs_default_reproduces_the_readmes_table():
    # README "Against real ultrasonic data", session 16 (seed 0, 600 s, the bench's default weave
    # and the real ring's speed): no echo 12.6 %, flicker 2.7 %, bins 5.4 36.1 18.9 16.3 7.4 7.1
    # 4.7 2.0 1.4 0.8 %.
    args = bench_parser().parse_args(["real.csv", "--speed", repr(REAL_SPEED)])
    sim = scored(statistics(simulate(load_office(OFFICE_FILE), args)))
    table = [12.62, 2.69, 5.44, 36.11, 18.88, 16.33, 7.38, 7.06, 4.67, 1.98, 1.37, 0.77]
    assert 100 * sim == pytest.approx(table, abs=0.06)


@pytest.mark.skipif(not UCI_CSV.is_file(), reason=f"{UCI_CSV} (the real ring's data) is absent")
def test_the_benchs_default_speed_is_the_real_rings():
    args = bench_parser().parse_args([str(UCI_CSV)])
    assert args.speed is None
    speed_from(load_uci(UCI_CSV), args)
    assert args.speed == REAL_SPEED


def test_a_speed_that_cannot_be_read_or_is_not_one_is_refused():
    with pytest.raises(ValueError, match="no straight stretch of the real front sensor"):
        speed_from(np.full((50, 12), INF), bench_parser().parse_args(["x"]))
    with pytest.raises(ValueError, match="--speed: positive m/s, got -0.1"):
        speed_from(np.full((50, 12), INF), bench_parser().parse_args(["x", "--speed", "-0.1"]))


def test_an_opening_leaves_a_gap_in_its_wall_where_the_file_says(tmp_path):
    path = tmp_path / "office.yaml"
    path.write_text(
        "room: [4, 5]\n"
        "openings:\n"
        "  - {side: top, span: [1.5, 3.0]}\n"
        "  - {side: left, span: [0, 5]}\n"  # the whole side open
        "  - {side: right, span: [1, 2]}\n"
        "  - {side: right, span: [3, 4]}\n"
    )
    office = load_office(path)
    assert office.openings[0] == Opening(side="top", span=(1.5, 3.0))
    walls = {tuple(w) for w in office.wall_segments()}
    assert walls == {
        (0, 0, 4, 0),  # bottom
        (4, 0, 4, 1), (4, 2, 4, 3), (4, 4, 4, 5),  # right, around its two openings
        (0, 5, 1.5, 5), (3, 5, 4, 5),  # top, around the doorway
    }  # fmt: skip
    # a ray through the doorway's middle meets no wall; one beside it does
    world = office.world()
    assert len(world.segments) == len(walls)
    top = office.wall_segments()[office.wall_segments()[:, 1] == 5]
    assert not np.any((top[:, 0] < 2.25) & (top[:, 2] > 2.25))
    assert np.any((top[:, 0] < 1.0) & (top[:, 2] > 1.0))
    for bad, match in (
        ("[{side: top, span: [3, 4.5]}]", r"top span \[3\.0, 4\.5\] is not within 0-4 m"),
        ("[{side: left, span: [1, 3]}, {side: left, span: [2, 4]}]", "left spans overlap"),
        ("[{side: front, span: [1, 2]}]", r"openings\.0\.side: Input should be 'bottom'"),
    ):
        path.write_text(f"room: [4, 5]\nopenings: {bad}\n")
        with pytest.raises(ConfigError, match=match):
            load_office(path)


def test_the_bench_can_weave_as_the_real_ring_or_as_told():
    args = bench_parser().parse_args(["real.csv"])
    assert (args.weave, args.weave_period, args.real_weave) == (BENCH_WEAVE, [4.0, 6.0], False)
    weave_from(np.zeros((0, 12)), args)  # not --real-weave: the ring is not read
    assert (args.weave, args.weave_period) == (BENCH_WEAVE, [4.0, 6.0])
    rate = 10.0
    t = np.arange(0.0, 240.0, 1.0 / rate)  # whole weave periods
    ring = _ring(0.6 + 0.2 * np.sin(2 * np.pi * t / 20.0))
    args = bench_parser().parse_args(["real.csv", "--real-weave", "--cycle-hz", str(rate)])
    weave_from(ring, args)
    assert args.weave == pytest.approx(0.2, abs=2e-3) and args.weave_period == pytest.approx(
        [20.0], abs=0.15
    )
    with pytest.raises(ValueError, match="--weave-period: one or two positive s"):
        weave_from(ring, bench_parser().parse_args(["real.csv", "--weave-period", "1", "2", "3"]))


def test_a_drawn_weave_period_comes_from_the_seeds_stream():
    office = Office(room=(4.4, 4.6))
    drawn = _bench_args(weave=0.05, duration=20)
    drawn.weave_period = [4.0, 6.0]
    a, b = simulate(office, drawn), simulate(office, drawn)
    assert np.array_equal(a, b, equal_nan=True)
    fixed = _bench_args(weave=0.05, duration=20)
    fixed.weave_period = [float(np.random.default_rng(0).uniform(4.0, 6.0))]
    assert not np.array_equal(simulate(office, fixed), a, equal_nan=True)  # noise stream moved on


def test_the_bench_refuses_furniture_in_the_wall_followers_lane():
    chair = Piece(name="chair", material="wood", circle=(2.0, 1.2, 0.2))  # path at y = 0.9
    office = Office(room=(4.4, 4.6), pieces=[chair])
    with pytest.raises(
        ValueError, match=r"within 0\.58 m of the wall follower's path: chair \(0\.10 m\)"
    ):
        simulate(office, _bench_args())
    # the same chair clear of a narrower weave's lane: then it is the weave that decides
    assert lane_intrusions(office, office.lane(0.9), 0.05) == []


# --- the search ---------------------------------------------------------------------------------------


def test_the_search_ranks_no_echo_and_flicker_first_then_bins_within_20_percent_then_worst():
    real = np.array([0.15, 0.03, 0.05, 0.32, 0.2, 0.18, 0.09, 0.08, 0.04, 0.02, 0.02, 0.01])
    assert rank(real, real) == (0, -10, 0.0) and within(real, real) == 12
    all_bins_off = real * np.r_[1.0, 1.0, np.full(10, 1.3)]
    flicker_off = real * np.r_[1.0, 1.25, np.ones(10)]
    one_bin_far_off = real * np.r_[1.0, 1.0, 3.0, np.ones(9)]
    assert rank(one_bin_far_off, real) < rank(all_bins_off, real) < rank(flicker_off, real)
    assert rank(all_bins_off, real) == (0, 0, pytest.approx(0.3))
    assert within(flicker_off, real) == 11 and within(all_bins_off, real) == 2


def test_the_search_score_is_zero_for_identical_statistics_and_grows_with_a_mismatch():
    real = np.array([0.15, 0.03, 0.05, 0.32, 0.2, 0.18, 0.09, 0.08, 0.04, 0.02, 0.02, 0.01])
    assert score(real, real) == 0.0
    worse = real.copy()
    worse[-1] *= 1.5  # the smallest bin half again: 50 %
    assert score(worse, real) == pytest.approx(0.5)
    worse[3] *= 0.2  # a big bin 80 % short: now the worst
    assert score(worse, real) == pytest.approx(0.8)
    assert score(real * 1.1, real) == pytest.approx(0.1)


def _bounds():
    return Bounds(width=(4.2, 4.6), path_length=(9.0, 11.0), clearance=0.9, half_width=0.58)


def test_bounds_length_gives_the_lane_the_lap_asks_for():
    b = _bounds()
    for width, path_length in ((4.2, 9.0), (4.6, 11.0)):
        loop = lane(outline(width, b.length(width, path_length)), b.clearance)
        assert _perimeter(loop) == pytest.approx(path_length, abs=0.02)


def test_random_offices_are_plausible_and_clear_of_the_lane():
    b, rng = _bounds(), np.random.default_rng(3)
    for k in range(6):
        c, office = random_candidate(rng, b, (SHAPES[k % 3],))
        assert shape(c) == SHAPES[k % 3]
        for side, u, v in uncovered(c, office.room[1]):  # the follower crosses these straight
            assert v - u <= MAX_GAP and u >= b.clearance + 0.5
        width, height = office.room
        assert b.width[0] <= width <= b.width[1] and N_PIECES[0] <= len(c.specs) <= N_PIECES[1]
        assert lane_intrusions(office, office.lane(b.clearance), b.half_width) == []
        assert len(office.openings) == len(c.openings)
        assert len(office.pieces) == len(c.specs) + len(c.row)
        for p in office.pieces[len(c.specs) :]:  # an open side's row stands against that side
            assert np.isclose(p.points(), 0).any() or np.isclose(p.points(), office.room).any()
        for p in office.pieces:
            extent = np.ptp(p.points(), axis=0).max()
            assert SIZE[0] - 1e-6 <= extent <= np.hypot(SIZE[1], SIZE[1]) + 1e-6
        c2, mutated = mutate(rng, c, b)
        assert mutated is not None and c2 != c


def test_random_l_shaped_offices_keep_their_lane_and_the_laps_length():
    b, rng = _bounds(), np.random.default_rng(5)
    for shape_ in ("closed", "doorway"):
        c, office = random_candidate(rng, b, (shape_,), l_room=True)
        assert office.notch is not None and c.corners == 6
        loop = office.lane(b.clearance)
        assert _perimeter(loop) == pytest.approx(
            c.path_length, abs=0.02
        )  # Bounds.length, six corners
        assert lane_intrusions(office, loop, b.half_width) == []
        a, h = office.notch.size
        assert min(a, h) >= 1.0 and office.room[0] - a >= 2.8 and office.room[1] - h >= 2.8
        c2, mutated = mutate(rng, c, b)
        assert mutated is not None and mutated.notch is not None and c2 != c
    with pytest.raises(ValueError, match="an L-shaped office has no open side"):
        random_candidate(rng, b, ("open-side",), l_room=True)


def test_the_search_writes_an_l_shaped_office_the_bench_loads(tmp_path):
    b = _bounds()
    c = Candidate(4.4, 10.0, (), notch=(1, 1.2, 1.4))
    o = search_office(c, b)
    dump(o, tmp_path / "l.yaml", "an L")
    assert load_office(tmp_path / "l.yaml").notch == Notch(corner="top-right", size=(1.2, 1.4))
    assert search_office(replace(c, notch=(1, 0.8, 1.4)), b) is None  # a face too short to turn
    assert search_office(replace(c, notch=(1, 2.0, 1.4)), b) is None  # an arm too narrow


def test_settling_scores_an_office_on_three_noise_seeds_at_the_benchs_duration(monkeypatch):
    import eval.bench.office_search as search

    monkeypatch.setattr(search, "SETTLE_DURATION", 20.0)  # the bench's 600 s, shortened
    office, args = Office(room=(4.4, 4.6)), _bench_args(weave=0.05)
    sims = [search.evaluate(office, search.as_bench(args, s)) for s in (0, 1, 2)]
    assert not np.array_equal(sims[0], sims[1])  # three draws of the noise
    real = sims[0] + 0.01  # no empty statistic to divide by
    key, counts = search.settled(office, real, args)
    assert counts == [within(sim, real) for sim in sims] and key[0] == -min(counts)
    assert key[1] == pytest.approx(max(score(sim, real) for sim in sims))


def test_the_search_checks_the_lane_of_the_room_it_writes():
    # a 4.4004 m room is written as 4.400 m: its lane's right leg moves 0.4 mm towards a box whose
    # right edge stands at x = 2.920, 0.5804 m from the unrounded leg and 0.5800 m from the written
    b = replace(_bounds(), half_width=0.5802)
    box = Spec("box", "wood", (2.62, 2.1, 0.6, 0.6, 0.0))
    c = Candidate(4.4004, 10.0, (box,))
    assert search_office(c, b) is None  # the bench would refuse it, in the middle of a search
    o = search_office(replace(c, width=4.4), replace(b, half_width=0.5798))
    assert lane_intrusions(o, o.lane(b.clearance), 0.5798) == []


def test_the_search_refuses_overlapping_pieces_and_writes_a_file_the_bench_loads(tmp_path):
    b = _bounds()
    desk = Spec("box", "wood", (2.2, 2.3, 1.0, 0.6, 0.0))
    bin_ = Spec("round", "metal", (2.2, 2.3, 0.2))  # under the desk
    cupboard = Spec("wall", "wood", (0, 1.0, 1.2, 0.3))  # against the bottom wall
    assert search_office(Candidate(4.4, 10.0, (desk, bin_)), b) is None
    pole = Spec("round", "wood", (2.2, 2.95, 0.024))  # 5 cm across: below SIZE, refused
    assert search_office(Candidate(4.4, 10.0, (desk, pole)), b) is None
    assert search_office(Candidate(4.4, 10.0, (desk, replace(pole, p=(2.2, 2.95, 0.15)))), b)
    assert search_office(Candidate(4.4, 10.0, (desk, replace(bin_, p=(1.2, 2.3, 0.2)))), b) is None
    good = search_office(Candidate(4.4, 10.0, (desk, cupboard)), b)
    assert good is not None
    # a doorway the follower crosses; one too wide, or in a corner's turn, is refused
    height = good.room[1]
    door = Candidate(4.4, 11.0, (desk, cupboard), ((1, 1.5, 1.5 + MAX_GAP, None),))  # 5.13 m long
    assert search_office(door, b).openings == [Opening(side="right", span=(1.5, 1.5 + MAX_GAP))]
    assert search_office(replace(door, openings=((1, 1.5, 1.6 + MAX_GAP, None),)), b) is None
    assert search_office(replace(door, openings=((1, 0.5, 1.5, None),)), b) is None
    assert (
        search_office(replace(door, openings=((1, 1.5, 1.7, None),)), b) is None
    )  # a slit, no door
    in_door = Spec("wall", "wood", (1, 2.0, 0.8, 0.3))  # a cupboard standing in the doorway
    assert search_office(replace(door, specs=(desk, cupboard, in_door)), b) is None
    # the bottom side open: the cupboard covers 1.0-2.2 m, so 0-1 and 2.2-4.4 m are uncovered
    bottom_open = Candidate(4.4, 10.0, (desk, cupboard), ((0, 0.0, np.inf, None),))
    assert uncovered(bottom_open, height) == [(0, 0.0, 1.0), (0, 2.2, 4.4)]
    assert search_office(bottom_open, b) is None  # the follower would turn off at the ends
    row = (Spec("wall", "wood", (0, 0.0, 1.5, 0.3)), Spec("wall", "metal", (0, 2.9, 1.5, 0.3)))
    o = search_office(replace(bottom_open, specs=(desk,), row=row), b)  # 1.5-2.9 m uncovered
    assert o is not None and o.openings == [Opening(side="bottom", span=(0.0, 4.4))]
    assert [tuple(w) for w in o.wall_segments() if w[1] == w[3] == 0] == []
    path = tmp_path / "office.yaml"
    dump(good, path, "a test office\nsecond line")
    assert path.read_text().startswith("# a test office\n# second line\n")
    assert load_office(path) == good


def test_a_doorway_onto_a_corridor_has_its_far_wall_where_beyond_says():
    office = build(
        Office, {"room": [4, 5], "openings": [{"side": "right", "span": [2, 3], "beyond": 1.5}]}
    )
    assert np.allclose(office.far_walls(), [[5.5, -1.5, 5.5, 6.5]])  # the side's length, +1.5 m
    segments = office.world().segments
    # out through the doorway from the room's middle: the far wall, 2 + 1.5 m away; beside the
    # doorway: the room's own wall
    hits = cast_rays(np.array([[2.0, 2.5], [2.0, 1.0]]), np.zeros(2), segments, 10.0)
    assert hits.distance == pytest.approx([3.5, 2.0])
    assert len(build(Office, {"room": [4, 5]}).far_walls()) == 0


def test_scored_statistics_and_their_signed_errors_on_known_numbers():
    st = {"no_echo": 0.15, "flicker": 0.03, "histogram": np.full(10, 0.085)}
    assert np.allclose(scored(st), [0.15, 0.03] + [0.085] * 10)
    real = scored({"no_echo": 0.10, "flicker": 0.04, "histogram": np.full(10, 0.085)})
    assert np.allclose(signed_errors(scored(st), real), [0.5, -0.25] + [0.0] * 10)


@pytest.mark.skipif(not UCI_CSV.is_file(), reason=f"{UCI_CSV} (the real ring's data) is absent")
def test_the_benchs_real_weave_is_the_real_rings():
    args = bench_parser().parse_args([str(UCI_CSV), "--real-weave"])
    weave_from(load_uci(UCI_CSV), args)
    assert args.weave == pytest.approx(WEAVE, abs=0.005)
    assert args.weave_period == pytest.approx([18.8], abs=0.1)


def test_the_shipped_offices_openings_are_doorways_on_the_lanes_straight_legs():
    office, clearance = load_office(OFFICE_FILE), bench_parser().parse_args(["x"]).wall_distance
    for opening in office.openings:
        a, b = opening.span
        along = office.side_length(opening.side)
        if (a, b) != (0.0, along):  # a whole open side is the search's open-side shape
            assert DOORWAY[0] - 1e-3 <= b - a <= DOORWAY[1] + 1e-3
            assert a >= clearance + 0.5 - 1e-3 and b <= along - clearance - 0.5 + 1e-3


def test_an_office_open_on_one_side_has_three_walls_and_its_lane_clear():
    office = build(Office, {"room": [4.4, 5.0], "openings": [{"side": "bottom", "span": [0, 4.4]}]})
    width, height = office.room
    assert office.openings == [Opening(side="bottom", span=(0.0, width))]
    walls = office.wall_segments()
    assert not np.any((walls[:, 1] == 0) & (walls[:, 3] == 0)) and len(walls) == 3
    args = bench_parser().parse_args(["x"])
    half_width = lane_half_width(args)
    assert lane_intrusions(office, office.lane(args.wall_distance), half_width) == []
