"""Bad input never spoils a run silently (issue 12, the data half): wild readings, dead sensors,
corrupt models, absurd configs and non-finite answers each become a clear error or an event and
a safe fallback, never a NaN in an output or a traceback. Known answers, a few seconds."""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.mapper import Mapper, MapperConfig
from backend.occupancy import OccupancyGrid
from egst_graph import se2
from egst_graph.config import ConfigError, MotionLimits, RingConfig, SimConfig, build
from egst_graph.frames import (
    FrontendStep,
    RangeStream,
    Recording,
    RingGeometry,
    UltrasonicFrame,
    assemble_frames,
    check_step,
    fastest_motion_cov,
    scan_angles,
)
from egst_graph.io.bag import BagError, read_bag, write_bag
from egst_graph.pipeline import input_events, mapper_config, run_map
from egst_graph.sim.simulate import simulate
from eval.metrics import trajectory_errors
from eval.report import evaluate_run
from frontend.checkpoint import ModelFileError, load_model, model_paths, save_model, sha256_file
from frontend.data import DataConfig, dataset_path, frames_from_recording, recording_specs
from frontend.inference import DEFAULT_MODEL, FrontEnd
from frontend.model import FrontendNet
from frontend.synthetic import toy_recording
from frontend.train import load_config
from frontend.window import ECHO, MAX_AGE, MISSING, encode_readings

RING = RingGeometry.from_config(RingConfig())
PERIOD = 1.0 / 3.0


def ring_stream(cycles: int, silent: int | None = None, dies_at: float = 0.0) -> RangeStream:
    """A sequential 3 Hz ring (sensor k fires at k/36 s into each cycle), every reading 2 m;
    sensor ``silent`` gives none from ``dies_at`` on."""
    t = (np.arange(cycles)[:, None] * PERIOD + np.arange(12)[None] * PERIOD / 12).ravel()
    k = np.tile(np.arange(12), cycles)
    keep = np.ones(len(t), bool) if silent is None else ~((k == silent) & (t >= dies_at))
    return RangeStream(t[keep], k[keep], np.full(keep.sum(), 2.0))


# ---------------------------------------------------------------------------------------------
# readings outside the sensor's limits


def test_readings_outside_the_sensor_limits_are_read_per_rep_117(tmp_path):
    raw = [-1.5, 0.0, 0.3, 0.5, 2.0, 5.0, 6.0, 100.0, 1e30, np.nan, np.inf, -np.inf]
    rec = Recording(RING, RangeStream(np.arange(12) * 0.03, np.arange(12), np.array(raw)))
    back, _ = read_bag(write_bag(tmp_path / "wild", rec))
    expected = [np.nan, np.nan, -np.inf, 0.5, 2.0, 5.0, np.inf, np.nan, np.nan, np.nan]
    assert np.array_equal(back.ultrasonic.ranges, expected + [np.inf, -np.inf], equal_nan=True)
    assert back.events == [
        "/ultrasonic/range: 1 range reading(s) below min_range 0.5 m read as too close (-inf) "
        "(REP 117), e.g. 0.3 m: us_03 x1",
        "/ultrasonic/range: 1 range reading(s) beyond max_range 5 m read as no echo (+inf) "
        "(REP 117), e.g. 6 m: us_07 x1",
        "/ultrasonic/range: 4 range reading(s) negative, zero or beyond 10 m read as invalid "
        "(nan) (REP 117), e.g. -1.5 m: us_01 x1, us_02 x1, us_08 x1, us_09 x1",
    ]


def test_a_bag_whose_range_limits_are_absurd_is_refused(tmp_path):
    ring = replace(RING, max_range=1e30)
    rec = Recording(ring, RangeStream(np.arange(12) * 0.03, np.arange(12), np.full(12, 2.0)))
    with pytest.raises(BagError, match="max_range 1e\\+30 m: need .* max_range <= 100 m"):
        read_bag(write_bag(tmp_path / "absurd", rec))


@pytest.fixture(scope="module")
def one_thread():
    """Torch on one thread, as ``egst map`` times it (the 2-core test machine is shared)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def room():
    """20 s of the simulated paper room and its truth."""
    return simulate(SimConfig(duration=20.0, seed=5))


def test_one_wild_range_is_read_as_invalid_and_barely_moves_the_map(room, tmp_path, one_thread):
    rec, truth = room
    i = len(rec.ultrasonic.ranges) // 2
    ranges = rec.ultrasonic.ranges.copy()
    ranges[i] = 1e30
    wild = write_bag(
        tmp_path / "wild", replace(rec, ultrasonic=replace(rec.ultrasonic, ranges=ranges))
    )
    read = read_bag(wild)[0]
    ranges[i] = np.nan  # what the reader must make of it: the run is that of an invalid reading
    assert np.array_equal(read.ultrasonic.ranges, ranges.astype(np.float32), equal_nan=True)
    ate = {}
    for name, r in (("clean", rec), ("wild", read)):
        out = tmp_path / name
        run = run_map(r, out, FrontEnd.load(None), mapper_config(backend="none"), truth=truth)
        ate[name] = json.loads((out / "metrics.json").read_text())["trajectory"]["ate_m"]
    # a quarter of the clean ATE, or 2 cm where that is millimetres (a 20 s run that barely
    # moves); a reading taken at 1e30 m would throw the run off by metres
    assert abs(ate["wild"] - ate["clean"]) <= max(0.25 * ate["clean"], 0.02)
    assert sum("1 range reading(s) negative, zero or beyond 10 m" in e for e in run["events"]) == 1


# ---------------------------------------------------------------------------------------------
# frames from the sensors that answer


def test_a_full_ring_gives_one_frame_per_cycle_at_its_last_echo():
    stream = ring_stream(30)
    frames = assemble_frames(stream, 12)
    assert np.allclose([f.stamp for f in frames], stream.stamps[11::12])
    assert all(np.all(np.isfinite(f.stamps)) for f in frames)


def test_a_sensor_silent_from_the_start_costs_two_late_frames_then_the_ring_runs_on():
    frames = assemble_frames(ring_stream(90, silent=6), 12)
    stamps = np.array([f.stamp for f in frames])
    assert len(frames) >= 88  # 90 cycles: the first two frames wait 1.5 periods for us_07
    assert np.allclose(np.diff(stamps[2:]), PERIOD)
    assert all(np.isneginf(f.stamps[6]) and np.isnan(f.ranges[6]) for f in frames)
    events = input_events(frames, RING)
    assert [e for e in events if "us_07" in e] == ["sensor us_07 never gave a valid reading"]


def test_a_sensor_dying_midway_keeps_the_ring_rate_and_reads_as_missing():
    frames = assemble_frames(ring_stream(90, silent=4, dies_at=10.0), 12)
    stamps = np.array([f.stamp for f in frames])
    assert len(frames) >= 88
    assert np.allclose(np.diff(stamps[stamps > 11.0]), PERIOD)
    assert [e for e in input_events(frames, RING) if "us_05" in e] == [
        "sensor us_05 stopped reporting at t=9.97s"  # its last frame
    ]
    state = np.array([encode_readings(f.ranges, f.ages)[0] for f in frames])
    old = stamps > 29 * PERIOD + 4 / 36 + MAX_AGE  # its last reading is older than MAX_AGE
    assert np.all(state[old, 4] == MISSING) and np.all(state[stamps < 9.9, 4] == ECHO)
    assert np.all(np.delete(state, 4, axis=1) == ECHO)


def test_a_recording_without_us_07_gives_frames_at_the_normal_rate(room, tmp_path):
    rec, truth = room
    us = rec.ultrasonic
    keep = us.sensor != 6
    dead = replace(rec, ultrasonic=RangeStream(us.stamps[keep], us.sensor[keep], us.ranges[keep]))
    back, _ = read_bag(write_bag(tmp_path / "dead", dead))
    assert back.ring.frame_ids == RING.frame_ids  # us_07 keeps its place (from /tf_static)
    stamps = np.array([f.stamp for f in back.frames()])
    assert len(stamps) >= len(truth.frame_stamps) - 2
    assert np.median(np.diff(stamps)) == pytest.approx(
        np.median(np.diff(truth.frame_stamps)), rel=0.01
    )


# ---------------------------------------------------------------------------------------------
# model files


@pytest.fixture
def saved(tmp_path, tiny_model_config):
    torch.manual_seed(0)
    net = FrontendNet(tiny_model_config, RING)
    return net, save_model(tmp_path / "m", net, RING, {"calibration": {"temperature": 1.5}})


def _one_line_error(path, match):
    with pytest.raises(ModelFileError, match=match) as err:
        load_model(path)
    assert "\n" not in str(err.value)


def test_a_model_records_its_weights_and_loads_only_those(saved):
    _, weights = saved
    info = model_paths(weights)[1]
    record = json.loads(info.read_text())["weights"]
    assert record == {"file": "m.safetensors", "sha256": sha256_file(weights)}
    load_model(weights)
    data = bytearray(weights.read_bytes())
    data[-40:-36] = bytes(b ^ 0xFF for b in data[-40:-36])  # a few flipped bytes in the weights
    weights.write_bytes(bytes(data))
    _one_line_error(weights, r"m.safetensors: sha256 .* is not the .* that m.json records")


def test_non_finite_weights_are_refused(tmp_path, tiny_model_config):
    net = FrontendNet(tiny_model_config, RING)
    with torch.no_grad():
        net.pose_head.mlp[0].weight[0, 0] = float("nan")
    save_model(tmp_path / "nan", net, RING, {})
    _one_line_error(tmp_path / "nan", r"tensor pose_head.mlp.0.weight has 1 non-finite value")


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda m: [m], "must hold a JSON object, not a list"),
        (lambda m: {**m, "calibration": [1.0]}, "calibration: Input should be a valid dictionary"),
        (lambda m: {**m, "calibration": {"temperature": "hot"}}, "calibration.temperature"),
        (lambda m: {**m, "geometry": {**m["geometry"], "mounts": [[0, 0]]}}, "geometry.mounts"),
        (lambda m: {**m, "geometry": {**m["geometry"], "fov": 7.0}}, "geometry.fov"),
        (lambda m: {**m, "model": {**m["model"], "heads": 3}}, "heads 3 does not divide"),
        (lambda m: {**m, "history": {}}, "history: Input should be a valid list"),
        (
            lambda m: {**m, "weights": {**m["weights"], "file": "/abs/m.safetensors"}},
            "weights.file",
        ),
        (lambda m: {k: v for k, v in m.items() if k != "weights"}, "no weights record"),
    ],
)
def test_every_malformed_model_json_field_is_a_one_line_error_naming_it(saved, edit, match):
    _, weights = saved
    info = model_paths(weights)[1]
    info.write_text(json.dumps(edit(json.loads(info.read_text()))))
    _one_line_error(weights, match)


def test_the_shipped_model_records_its_weights():
    weights, info = model_paths(DEFAULT_MODEL)
    assert json.loads(info.read_text())["weights"] == {
        "file": "default.safetensors",
        "sha256": sha256_file(weights),
    }


# ---------------------------------------------------------------------------------------------
# bounds from physics in the configs


def test_a_grid_finer_than_a_centimetre_is_a_config_error_naming_key_and_bound(tmp_path):
    path = tmp_path / "map.yaml"
    path.write_text("grid:\n  resolution: 1.0e-6\n")
    with pytest.raises(ConfigError, match=r"map.yaml: grid.resolution: .*ge 0.01; got 1e-06"):
        mapper_config(path)
    with pytest.raises(ConfigError, match="grid: .*max_extent / resolution = 1000 / 0.01 = 100000"):
        build(MapperConfig, {"grid": {"resolution": 0.01, "max_extent": 1000.0}})


def test_the_grid_grows_to_its_extent_and_no_further():
    grid = OccupancyGrid(0.05, max_extent=20.0)
    angles = scan_angles()
    for x in (0.0, 8.0, 1e6):
        grid.integrate(np.array([x, 0.0, 0.0]), np.full(720, 2.0), angles, max_range=5.0)
    assert max(grid.shape) <= 400 and grid.outside == 2  # the 8 m and 1e6 m scans reached out


def test_the_mapper_keeps_going_past_its_map_extent_and_says_so():
    cfg = build(MapperConfig, {"backend": "none", "grid": {"max_extent": 10.0}})
    mapper = Mapper(RING, cfg)
    for k in range(60):  # 0.45 m a frame, 27 m in all: out of a 10 m map
        mapper.step(_step(k, rel=np.array([0.45, 0.0, 0.0]) if k else np.zeros(3)))
    assert max(mapper.occupancy().shape) <= 200
    assert sum("reached grid.max_extent (10 m)" in e for e in mapper.events) == 1
    assert mapper.trajectory()[-1, 0] == pytest.approx(59 * 0.45)


# ---------------------------------------------------------------------------------------------
# non-finite or impossible front-end answers


def _step(k, rel=np.zeros(3), cov=np.eye(3) * 1e-4, scan=None) -> FrontendStep:
    frame = UltrasonicFrame(k, k * PERIOD, np.full(12, 2.0), np.full(12, k * PERIOD))
    scan = np.full(720, 3.0) if scan is None else scan
    return FrontendStep(frame, scan, np.full(720, 0.9), rel, cov)


LIMITS = MotionLimits()
FASTEST = fastest_motion_cov(PERIOD, LIMITS)


@pytest.mark.parametrize(
    "rel, cov, rel_out, cov_out, event",
    [
        ([0.1, 0.0, 0.05], np.eye(3) * 1e-4, [0.1, 0.0, 0.05], np.eye(3) * 1e-4, None),
        ([np.nan, 0.0, 0.0], np.eye(3) * 1e-4, [0, 0, 0], FASTEST, "motion not finite"),
        ([25331.6, -49390.0, 0.0], np.eye(3) * 1e-4, [0, 0, 0], FASTEST, "beyond 2 m/s"),
        ([0.0, 0.0, 1.2], np.eye(3) * 1e-4, [0, 0, 0], FASTEST, "beyond 2 m/s, 3 rad/s"),
        ([0.1, 0.0, 0.0], -np.eye(3), [0.1, 0, 0], FASTEST, "not finite and positive definite"),
        ([0.1, 0.0, 0.0], np.full((3, 3), np.inf), [0.1, 0, 0], FASTEST, "positive definite"),
    ],
)
def test_an_impossible_motion_becomes_no_motion_with_the_fastest_covariance(
    rel, cov, rel_out, cov_out, event
):
    out = check_step(_step(1, np.array(rel), cov), PERIOD, LIMITS)
    assert np.array_equal(out.rel_pose, rel_out) and np.array_equal(out.rel_cov, cov_out)
    if event is None:
        assert out.events == ()
    else:
        assert len(out.events) == 1 and event in out.events[0]


def test_the_fastest_motion_covariance_is_a_frame_at_top_speed():
    assert np.allclose(np.diag(FASTEST), [(2.0 / 3.0) ** 2, (2.0 / 3.0) ** 2, 1.0])
    assert np.allclose(np.diag(fastest_motion_cov(None, LIMITS)), [4.0, 4.0, 9.0])  # 1 s


def test_scan_beams_that_are_no_range_are_left_out():
    scan = np.full(720, 3.0)
    scan[:4] = [np.nan, -np.inf, -1.0, 0.0]
    out = check_step(_step(1, scan=scan), PERIOD, LIMITS)
    assert np.all(np.isposinf(out.scan[:4])) and np.all(out.confidence[:4] == 0)
    assert np.all(out.scan[4:] == 3.0) and np.all(out.confidence[4:] == 0.9)
    assert out.events == (
        "4 beam(s) of the generated scan not a positive range or +inf, or without a finite "
        "confidence (e.g. nan m): left out",
    )


def test_a_front_end_that_answers_nan_once_does_not_freeze_the_run(one_thread):
    rec, _ = toy_recording(3, 6.0)
    frames = rec.frames()
    front = FrontEnd.load(None)
    real = front._plan.run  # the batch-1 path FrontEnd.step takes

    def nan_at_frame_5(*args):
        out, beams = real(*args)
        if nan_at_frame_5.calls == 5:
            out.pose.mean[:] = float("nan")
            out.cur.hit_logit[:] = float("nan")
            beams.confidence[:] = float("nan")  # as the plan reads it from those logits
        nan_at_frame_5.calls += 1
        return out, beams

    nan_at_frame_5.calls = 0
    front._plan.run = nan_at_frame_5
    steps = [front.step(f) for f in frames]
    assert np.array_equal(steps[5].rel_pose, np.zeros(3)) and steps[5].events
    assert np.all(np.isposinf(steps[5].scan)) and np.all(steps[5].confidence == 0)
    later = np.array([s.rel_pose for s in steps[6:]])
    assert np.all(np.isfinite(later)) and np.all(np.abs(later).sum(axis=1) > 0)  # not frozen
    assert all(not s.events for i, s in enumerate(steps) if i != 5)


def test_a_wild_reading_handed_straight_to_the_front_end_is_read_as_invalid(one_thread):
    rec, _ = toy_recording(3, 4.0)
    frames = rec.frames()
    wild, invalid = (
        [replace(f, ranges=np.where(np.arange(12) == 2, v, f.ranges)) for f in frames]
        for v in (1e30, np.nan)
    )
    a, b = FrontEnd.load(None), FrontEnd.load(None)
    for fa, fb in zip(wild, invalid):
        sa, sb = a.step(fa), b.step(fb)
        assert np.array_equal(sa.rel_pose, sb.rel_pose) and np.array_equal(sa.scan, sb.scan)
    assert "e.g. 1e+30 m: us_03 x1" in sa.events[0]


# ---------------------------------------------------------------------------------------------
# eval


def test_a_non_finite_trajectory_is_a_one_line_error(room, tmp_path):
    _, truth = room
    poses = truth.poses.copy()
    poses[20:55] = np.nan
    with pytest.raises(ValueError, match="the estimate has 35 non-finite pose"):
        trajectory_errors(truth.frame_stamps, poses, truth.frame_stamps, truth.poses)
    tum = tmp_path / "trajectory.tum"
    tum.write_text(
        "".join(
            f"{t:.9f} {x} {y} 0 0 0 {math.sin(a / 2)} {math.cos(a / 2)}\n"
            for t, (x, y, a) in zip(truth.frame_stamps, poses)
        )
    )
    with pytest.raises(ValueError, match="trajectory.tum: the estimate has 35 non-finite") as err:
        evaluate_run(tmp_path, truth, figures=False)
    assert "\n" not in str(err.value)


# ---------------------------------------------------------------------------------------------
# any /ultrasonic/range messages at all

READINGS = st.one_of(
    st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1e30, -1.5, 0.0, 1e-30, 0.3, 6.0, 100.0]),
    st.floats(0.5, 5.0),
)


@st.composite
def range_messages(draw) -> RangeStream:
    """A 3 Hz ring's stream with any readings, jittered stamps, messages dropped or sent under
    another sensor's id, and maybe a sensor dead from some moment."""
    cycles = draw(st.integers(2, 6))
    base = ring_stream(cycles)
    n = len(base.stamps)
    index = st.integers(0, n - 1)
    ranges = np.array(draw(st.lists(READINGS, min_size=n, max_size=n)))
    stamps, sensor = base.stamps.copy(), base.sensor.copy()
    for i, dt in draw(st.lists(st.tuples(index, st.floats(-0.05, 0.05)), max_size=10)):
        stamps[i] += dt
    for i, k in draw(st.lists(st.tuples(index, st.integers(0, 11)), max_size=8)):
        sensor[i] = k
    keep = np.ones(n, bool)
    keep[draw(st.lists(index, max_size=20))] = False
    if draw(st.booleans()):  # a sensor dead from some moment on
        dead, since = draw(st.integers(0, 11)), draw(st.floats(0.0, cycles * PERIOD))
        keep &= ~((sensor == dead) & (stamps >= since))
    order = np.argsort(stamps[keep], kind="stable")
    return RangeStream(
        np.maximum(stamps[keep][order], 0.0), sensor[keep][order], ranges[keep][order]
    )


@pytest.fixture(scope="module")
def fuzz_front(tiny_model_config, one_thread):
    torch.manual_seed(1)
    return FrontEnd(FrontendNet(tiny_model_config, RING), RING, {}, "tiny")


@settings(max_examples=25, deadline=None, derandomize=True)
@given(stream=range_messages())
def test_fuzz_any_range_messages_give_finite_poses_or_a_clear_error(stream, fuzz_front):
    if not len(stream.stamps):
        return
    with tempfile.TemporaryDirectory() as folder:
        try:
            back, _ = read_bag(write_bag(Path(folder) / "fuzz", Recording(RING, stream)))
        except BagError:  # e.g. a sensor reporting twice at one stamp: refused, with the reason
            return
    fuzz_front.reset()
    steps = [fuzz_front.step(frame) for frame in back.frames()]
    for s in steps:
        assert np.all(np.isfinite(s.rel_cov)) and np.all(np.linalg.eigvalsh(s.rel_cov) > 0)
        assert not np.any(np.isnan(s.scan)) and np.all((s.confidence >= 0) & (s.confidence <= 1))
    if steps:
        rel = np.array([s.rel_pose for s in steps])
        assert np.all(np.isfinite(se2.accumulate(np.zeros(3), rel)))


# ---------------------------------------------------------------------------------------------
# training for dead sensors


def test_dead_sensors_are_drawn_for_training_only_and_leave_the_other_draws_alone():
    cfg = DataConfig(train_seeds=10)
    off = cfg.model_copy(update={"dead_sensor_prob": 0.0})
    train = recording_specs(cfg, "train")
    dead = [s.dead for s in train if s.dead]
    assert 0 < len(dead) < len(train)
    assert all(1 <= len(d) <= 2 and all(0 <= k < 12 and 0 <= t < 60 for k, t in d) for d in dead)
    assert [replace(s, dead=()) for s in train] == recording_specs(off, "train")
    for split in ("val", "test"):
        assert recording_specs(cfg, split) == recording_specs(off, split)


def test_robot_speeds_are_drawn_per_recording_and_leave_the_other_draws_alone():
    cfg = DataConfig(train_seeds=10)
    fast = cfg.model_copy(update={"robot_speed": (0.5, 1.0)})
    for split in ("train", "val"):
        plain, drawn = recording_specs(cfg, split), recording_specs(fast, split)
        speeds = np.array([s.sim["robot"]["max_speed"] for s in drawn])
        assert np.all((speeds >= 0.5) & (speeds <= 1.0)) and speeds.std() > 0.1
        assert all(s.sim["robot"]["max_speed"] == 0.5 for s in plain)  # the simulator's own
        unspeed = [
            replace(s, sim={**s.sim, "robot": {**s.sim["robot"], "max_speed": 0.5}}) for s in drawn
        ]
        assert unspeed == plain
        assert dataset_path(fast, split) != dataset_path(cfg, split)
    with pytest.raises(ValueError, match="robot_speed"):
        DataConfig(robot_speed=(1.0, 0.5))


def test_the_cache_names_of_the_shipped_configs_stay_as_they_were():
    cfg = load_config(Path(__file__).resolve().parents[1] / "configs/train_default.yaml").data
    # ultrasonic calibration and the heat section (issue 14) renamed them, then the robot's
    # start-up standstill (its recordings keep none: the same data under a new name), then the
    # detection threshold of the 1 / r near field (session 14: new data, so a new name)
    names = {"train": "train-b4629ab35353", "val": "val-4a8dfe343429", "test": "test-fc3ae5384a0b"}
    on = cfg.model_copy(update={"dead_sensor_prob": 0.15})
    for split, name in names.items():
        assert dataset_path(cfg, split).stem == name  # before the option existed
        assert (dataset_path(on, split).stem == name) == (split != "train")


def test_a_dead_sensor_in_training_data_reads_as_the_ring_would_show_it():
    rec, truth = toy_recording(1, 12.0)
    clean = frames_from_recording(rec, truth, 5.0, {})
    dead = frames_from_recording(rec, truth, 5.0, {}, dead=((6, 0.0), (3, 4.0)))
    us, t = rec.ultrasonic, truth.frame_stamps
    last = np.flatnonzero((us.sensor == 3) & (us.stamps < 4.0))[-1]
    assert np.all(dead.state[:, 6] == MISSING)
    assert np.all(dead.state[t > us.stamps[last] + MAX_AGE, 3] == MISSING)
    early = t < 4.0
    assert np.array_equal(dead.state[early, 3], clean.state[early, 3])
    held = ~early & (t <= us.stamps[last] + MAX_AGE)
    assert held.any() and np.allclose(dead.age[held, 3], t[held] - us.stamps[last], atol=1e-6)
    others = np.delete(np.arange(12), [3, 6])
    assert np.array_equal(dead.state[:, others], clean.state[:, others])
    assert np.array_equal(dead.scan, clean.scan) and np.array_equal(dead.motion, clean.motion)
