"""Wheel odometry and gyro between frames, the gyro's bias factor, and their fusion in the mapper:
known answers on hand-made streams and hand-checked graphs, then a simulated recording."""

import gtsam
import numpy as np
import pytest

from backend.gyro_factor import bias_key, bias_prior, freeze_turn, linear_turn, turn_factor
from backend.mapper import Mapper, MapperConfig
from backend.motion import (
    Gyro,
    GyroConfig,
    Motion,
    Turn,
    WheelConfig,
    WheelOdometry,
    fuse,
    inflate,
)
from backend.pose_graph import PoseGraph, key
from egst_graph import se2
from egst_graph.config import SimConfig, build
from egst_graph.frames import ImuStream, OdomStream
from egst_graph.pipeline import build_mapper
from egst_graph.sim.simulate import simulate
from eval.metrics import trajectory_errors
from frontend.oracle import OracleFrontEnd

NO_EXTRA = WheelConfig(
    relative_sigmas=(0.0, 0.0, 0.0), heading_walk=0.0, min_sigmas=(0.0, 0.0, 0.0)
)


def _straight(speed=0.5, rate=50.0, seconds=2.0, twist_var=(1e-4, 4e-4, 0.0)) -> OdomStream:
    t = np.arange(0.0, seconds, 1.0 / rate)
    poses = np.stack([speed * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    covs = np.tile(np.diag(twist_var), (len(t), 1, 1))
    return OdomStream(t, poses, np.tile([speed, 0.0, 0.0], (len(t), 1)), covs, covs)


def test_wheel_motion_between_two_stamps_off_the_message_clock():
    wheel = WheelOdometry.from_stream(_straight(), NO_EXTRA)
    motion, why = wheel.between(0.305, 0.705)
    assert why is None
    assert np.allclose(motion.rel, [0.2, 0.0, 0.0], atol=1e-12)
    # straight, no yaw variance: the twist variances times dt^2 add up, over 0.4 s in 20 messages
    pieces = np.diff(np.clip(np.arange(0.28, 0.74, 0.02), 0.305, 0.705))
    expected = np.sum(pieces**2)
    assert np.allclose(np.diag(motion.cov), [1e-4 * expected, 4e-4 * expected, 0.0], rtol=1e-9)


def test_wheel_covariance_grows_with_the_motion_and_has_a_floor():
    cfg = WheelConfig(
        relative_sigmas=(0.02, 0.03, 0.04), heading_walk=0.0, min_sigmas=(0.001, 0.001, 0.001)
    )
    wheel = WheelOdometry.from_stream(_straight(twist_var=(0.0, 0.0, 0.0)), cfg)
    motion, _ = wheel.between(0.0, 1.0)
    assert np.allclose(np.diag(motion.cov), [0.01**2 + 1e-6, 0.015**2 + 1e-6, 1e-6])


def test_a_straight_drive_widens_the_heading_by_its_random_walk_per_metre():
    """0.5 m straight, no turn: the yaw variance is the floor plus 0.002 rad^2/m x 0.5 m; 0.95 m
    on, 0.0019; x and y are untouched by it."""
    cfg = WheelConfig(
        relative_sigmas=(0.02, 0.03, 0.04), heading_walk=0.002, min_sigmas=(0.001,) * 3
    )
    wheel = WheelOdometry.from_stream(_straight(twist_var=(0.0, 0.0, 0.0)), cfg)
    half, _ = wheel.between(0.0, 1.0)
    assert np.allclose(np.diag(half.cov), [0.01**2 + 1e-6, 0.015**2 + 1e-6, 1e-6 + 0.001])
    longer, _ = wheel.between(0.0, 1.9)
    assert np.isclose(longer.cov[2, 2], 1e-6 + 0.0019)


def test_inflation_scales_the_variances_and_keeps_the_correlations():
    cov = np.array([[4.0, 2.0, 0.5], [2.0, 9.0, 0.0], [0.5, 0.0, 1.0]])
    out = inflate(cov, (4.0, 1.0, 9.0))  # sigmas x2, x1, x3
    assert np.allclose(out, [[16.0, 4.0, 3.0], [4.0, 9.0, 0.0], [3.0, 0.0, 9.0]])
    cfg = WheelConfig(
        relative_sigmas=(0.02, 0.03, 0.04),
        heading_walk=0.0,
        min_sigmas=(0.001, 0.001, 0.001),
        inflation=(4, 9, 16),
    )
    motion, _ = WheelOdometry.from_stream(_straight(twist_var=(0.0, 0.0, 0.0)), cfg).between(0, 1)
    assert np.allclose(np.diag(motion.cov), [4 * (1e-4 + 1e-6), 9 * (0.015**2 + 1e-6), 16e-6])


def test_wheel_odometry_that_does_not_cover_or_has_a_gap_says_why():
    stream = _straight()
    wheel = WheelOdometry.from_stream(stream, WheelConfig())
    motion, why = wheel.between(1.5, 2.5)
    assert motion is None and "does not cover 1.50-2.50 s (0.00-1.98 s)" in why
    keep = (stream.stamps < 0.8) | (stream.stamps > 1.5)
    holey = OdomStream(*(np.asarray(a)[keep] for a in vars(stream).values()))
    motion, why = WheelOdometry.from_stream(holey, WheelConfig()).between(0.7, 1.6)
    assert motion is None and "gap of 0.74 s" in why


def test_live_appends_must_move_forward():
    wheel = WheelOdometry(WheelConfig())
    wheel.append(1.0, np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="does not follow"):
        wheel.append(1.0, np.zeros(3), np.eye(3))


def _imu(rate_z: float, bias: float, var: float, hz=100.0, seconds=3.0) -> ImuStream:
    t = np.arange(0.0, seconds, 1.0 / hz)
    w = np.zeros((len(t), 3))
    w[:, 2] = rate_z + bias
    covs = np.tile(np.eye(3) * var, (len(t), 1, 1))
    return ImuStream(t, w, np.tile([0.0, 0.0, 9.81], (len(t), 1)), covs, covs)


def test_gyro_integrates_the_rate_between_any_two_stamps():
    cfg = GyroConfig(scale_sigma=0.01, min_sigma=0.001)
    gyro = Gyro.from_stream(_imu(0.5, 0.02, 1e-4), cfg)
    turn, why = gyro.turn(0.333, 0.666)
    assert why is None
    assert turn.measured == pytest.approx(0.52 * 0.333, abs=1e-12)
    assert turn.dt == pytest.approx(0.333)
    # 0.333 s of 0.01 s samples: var * dt * 0.333, plus the scale bound and the floor
    assert turn.var == pytest.approx(1e-4 * 0.01 * 0.333 + (0.01 * 0.52 * 0.333) ** 2 + 1e-6)


def test_gyro_bias_from_comparisons_is_their_weighted_mean_under_the_prior():
    cfg = GyroConfig(bias_sigma=0.01, scale_sigma=0.0, min_sigma=1e-3)
    gyro = Gyro.from_stream(_imu(0.2, -0.004, 1e-8, seconds=20.0), cfg)
    assert gyro.bias == 0.0
    for t0 in np.arange(0.0, 19.0, 0.5):  # another source that knows the true turn to 1e-3 rad
        turn = gyro.turn(t0, t0 + 0.5)[0]
        gyro.compare(turn, 0.2 * 0.5, 1e-6)
    # 38 comparisons of weight 0.25 / (2e-6 + 1e-8 * 0.005) against the prior's 1 / 0.01^2
    w = 38 * 0.25 / (1e-6 + 1e-8 * 0.01 * 0.5 + 1e-6)
    assert gyro.bias == pytest.approx(-0.004 * w / (w + 1e4), rel=1e-6)


def test_fusion_weights_by_information_and_a_gyro_alone_is_refused():
    a = Motion(np.array([0.10, 0.0, 0.02]), np.diag([1e-4, 1e-4, 1e-4]))
    b = Motion(np.array([0.12, 0.0, 0.00]), np.diag([1e-4, 1e-4, 3e-4]))
    fused = fuse([a, b])
    assert fused.rel[0] == pytest.approx(0.11, abs=2e-4)
    assert fused.rel[2] == pytest.approx(0.015, abs=1e-9)  # 3 : 1 weights
    assert fused.cov[2, 2] == pytest.approx(0.75e-4)
    gyro = Gyro.from_stream(_imu(0.3, 0.01, 1e-8), GyroConfig(min_sigma=1e-4, scale_sigma=0.0))
    turn = gyro.turn(0.0, 1.0)[0]
    with_gyro = fuse([a], turn, bias=0.01)
    assert with_gyro.rel[2] == pytest.approx(0.3, abs=1e-3)  # the gyro's turn, bias removed
    with pytest.raises(ValueError, match="do not fix x, y and yaw"):
        fuse([], turn)


def _anchored_with_bias(incremental: bool = True) -> tuple[PoseGraph, int]:
    """A graph with pose 0 fixed at the origin and a gyro bias (prior 0.05 rad/s)."""
    g = PoseGraph(incremental=incremental)
    b = bias_key(0)
    g.add_vector(b, np.zeros(1))
    g.add_factor(bias_prior(b, sigma=0.05))
    g.add_pose(0, np.zeros(3))
    g.add_prior(0, np.zeros(3), np.eye(3) * 1e-8)
    return g, b


def _turning_steps(native: bool, incremental_natives: bool = False):
    """The anchored graph with a bias driven round a turning path (39 noisy steps of 0.3 m and 0.2
    rad, the heading wrapping), a gyro turn factor a step (with its native stand-in if
    ``native``); yields ``(graph, bias key, k)`` after each step's update."""
    g, b = _anchored_with_bias()
    g.incremental_natives = incremental_natives
    gyro = Gyro.from_stream(_imu(0.4, 0.02, 1e-8, seconds=30.0), GyroConfig())
    noise = np.random.default_rng(7)
    for k in range(1, 40):
        step = np.array([0.3, 0.0, 0.2]) + noise.normal(0, [0.02, 0.02, 0.05])
        g.add_pose(k, se2.compose(g.pose(k - 1), step))
        g.add_between(k - 1, k, step, np.diag([4e-4, 4e-4, 2.5e-3]))
        turn = gyro.turn(0.5 * (k - 1), 0.5 * k)[0]
        i, j = key(k - 1), key(k)
        g.add_factor(
            turn_factor(i, j, b, turn), native=linear_turn(i, j, b, turn) if native else None
        )
        g.update()
        yield g, b, k


def test_turn_factor_estimates_the_bias_from_a_standstill():
    """Ten frames at standstill (wheels: no motion, tight), the gyro reading a constant 0.01
    rad/s: the graph must attribute it to the bias, and then turn a later 1 rad correctly."""
    g, b = _anchored_with_bias(incremental=False)
    dt, bias = 0.5, 0.01
    gyro_cfg = GyroConfig(scale_sigma=0.0, min_sigma=1e-3)
    for k in range(1, 12):
        turn_rate = 0.0 if k <= 10 else 2.0  # the last frame turns 1 rad
        gyro = Gyro.from_stream(_imu(turn_rate, bias, 1e-8, seconds=1.0), gyro_cfg)
        turn = gyro.turn(0.0, dt)[0]
        g.add_pose(k, g.pose(k - 1))
        i, j = key(k - 1), key(k)
        g.add_factor(turn_factor(i, j, b, turn), native=linear_turn(i, j, b, turn))
        if k <= 10:
            g.add_between(k - 1, k, np.zeros(3), np.eye(3) * 1e-8)
        else:
            g.add_between(k - 1, k, np.zeros(3), np.diag([1e-8, 1e-8, 10.0]))
    g.optimize()
    assert g.vector(b)[0] == pytest.approx(bias, abs=1e-4)
    assert g.pose(11)[2] == pytest.approx(1.0, abs=2e-3)


def test_turn_factor_and_its_native_stand_in_by_hand():
    """Poses at yaw 3.1 and -3.05 (the turn crosses +-pi), bias 0.01, measured 0.3 over 0.5 s,
    sigma 0.01: e = wrap(-6.15) - (0.3 - 0.005), whitened by 1/0.01, Jacobians -1 and +1 on
    the yaws and dt on the bias; the same from the Python factor, its frozen form (pose i at
    3.1), and the native stand-in made at another estimate (3.0, -2.9, bias 0.02)."""
    i, j, b = key(1), key(2), bias_key(0)
    turn = Turn(measured=0.3, dt=0.5, var=1e-4)

    def values(yaw_i: float, yaw_j: float, bias: float) -> gtsam.Values:
        v = gtsam.Values()
        v.insert(i, gtsam.Pose2(1.0, 2.0, yaw_i))
        v.insert(j, gtsam.Pose2(1.1, 2.0, yaw_j))
        v.insert(b, np.array([bias]))
        return v

    here = values(3.1, -3.05, 0.01)
    e = (-6.15 + 2 * np.pi) - (0.3 - 0.01 * 0.5)
    native = linear_turn(i, j, b, turn)(values(3.0, -2.9, 0.02))
    for factor in (turn_factor(i, j, b, turn), native):
        assert factor.error(here) == pytest.approx(0.5 * (e / 0.01) ** 2, rel=1e-12)
        a, rhs = factor.linearize(here).jacobian()
        assert rhs == pytest.approx([-e / 0.01], rel=1e-12)
        assert a == pytest.approx(np.array([[0, 0, -1, 0, 0, 1, 0.5]]) / 0.01)
    a, rhs = freeze_turn(i, j, b, turn)(here, {i}).linearize(here).jacobian()
    assert rhs == pytest.approx([-e / 0.01], rel=1e-12)
    assert a == pytest.approx(np.array([[0, 0, 1, 0.5]]) / 0.01)


def test_batch_with_native_stand_ins_is_the_python_factors_to_the_bit():
    """A turning loop (its heading crosses +-pi) with wheels, gyro turns with a bias and a loop
    closure: the batch solved through the stand-ins gives exactly the poses and bias of the
    batch over the Python factors (the stand-ins are made again at every iterate)."""
    solved = []
    for native in (False, True):
        for g, b, _ in _turning_steps(native):
            pass
        g.add_loop(0, 31, np.array([0.0, 0.0, 0.2]), np.eye(3) * 1e-3)
        g.optimize()
        solved.append((g.estimate(), g.vector(b)))
    (poses, bias), (native_poses, native_bias) = solved
    assert np.abs(np.diff(poses[:, 2])).max() > np.pi  # the heading wrapped
    assert np.array_equal(poses, native_poses)
    assert np.array_equal(bias, native_bias)


def test_isam2_on_native_stand_ins_tracks_the_python_factors():
    """The same turning loop solved incrementally, iSAM2 given the Python turn factors or (with
    ``incremental_natives``) their stand-ins made at the estimate when added: the same poses and
    bias after every update, to rounding, the loop and its relinearisations included (iSAM2
    relinearises the stand-ins far from where they were made); the graph keeps the Python
    factors."""
    runs = []
    for natives in (False, True):
        track = []
        for g, b, k in _turning_steps(True, incremental_natives=natives):
            track.append(np.r_[g.pose(k), g.vector(b)])
        before = g.estimate()
        g.add_loop(0, 31, np.array([0.0, 0.0, 0.2]), np.eye(3) * 1e-3)
        g.update()
        track.append(np.r_[g.estimate().ravel(), g.vector(b)])
        assert np.abs(g.estimate() - before).max() > 0.1  # the loop moved the poses
        assert isinstance(g.graph.at(g.graph.size() - 2), gtsam.CustomFactor)
        runs.append(track)
    for plain, native in zip(*runs):
        np.testing.assert_allclose(native, plain, rtol=0, atol=1e-8)
    assert np.abs(np.diff(runs[0][-1][:-1].reshape(-1, 3)[:, 2])).max() > np.pi  # wrapped


def test_a_window_freezes_gyro_factors_and_keeps_the_estimate():
    g, b = _anchored_with_bias()
    gyro = Gyro.from_stream(_imu(0.2, 0.0, 1e-8, seconds=1.0), GyroConfig())
    turn = gyro.turn(0.0, 0.5)[0]
    for k in range(1, 8):
        g.add_pose(k, g.pose(k - 1))
        g.add_between(k - 1, k, np.array([0.1, 0.0, 0.1]), np.diag([1e-6, 1e-6, 1.0]))
        i, j = key(k - 1), key(k)
        g.add_factor(
            turn_factor(i, j, b, turn),
            freeze=freeze_turn(i, j, b, turn),
        )
        g.update()
    before = g.estimate()
    assert g.forget_before(4) == 4
    g.update()
    assert np.allclose(g.estimate(), before[4:], atol=1e-6)
    assert g.estimate()[-1, 2] == pytest.approx(0.7, abs=1e-3)


@pytest.fixture(scope="module")
def recording():
    return simulate(SimConfig(world="paper-room", duration=40, seed=21))


def _ate(truth, traj) -> float:
    return trajectory_errors(truth.frame_stamps, traj, truth.frame_stamps, truth.poses).ate_rmse


def _map(rec, truth, sources, backend="graph", yaw_noise=0.04):
    cfg = build(MapperConfig, {"backend": backend, "odometry": {"sources": sources}})
    mapper, events = build_mapper(rec, cfg)
    front = OracleFrontEnd(truth, rec.ring, (0.03, 0.03, yaw_noise), seed=3)
    for frame in rec.frames():
        mapper.step(front.step(frame))
    return mapper, mapper.finish(), events


def test_wheel_and_gyro_fused_with_the_front_end_beat_each_alone(recording):
    rec, truth = recording
    assert rec.odom is not None and rec.imu is not None
    ate = {
        name: _ate(truth, _map(rec, truth, sources, backend="none")[1])
        for name, sources in {
            "learned": ["learned"],
            "wheel": ["wheel"],
            "all": ["learned", "wheel", "imu"],
        }.items()
    }
    assert ate["all"] < 0.7 * min(ate["learned"], ate["wheel"]), ate
    mapper, traj, _ = _map(rec, truth, None)
    assert mapper.sources == ("learned", "wheel", "imu")
    assert mapper.counters.wheel_added == mapper.counters.gyro_added == len(traj) - 1
    # the graph on all three beats each source alone too (not always their composition: on this
    # recording 0.050 against 0.047 m, README "Why the graph on wheels and gyro trails ...")
    assert _ate(truth, traj) < 0.7 * min(ate["learned"], ate["wheel"]), ate


def test_scan_to_map_registers_only_frames_without_wheel_odometry(recording):
    rec, truth = recording
    short = OdomStream(*(np.asarray(a)[rec.odom.stamps < 20.0] for a in vars(rec.odom).values()))
    cut = type(rec)(**{**vars(rec), "odom": short})  # wheels for the first 20 s only

    def counters(beside_wheels):
        cfg = {"scan_to_map": {"beside_wheels": beside_wheels}, "loops": {"enabled": False}}
        mapper, events = build_mapper(cut, build(MapperConfig, cfg))
        front = OracleFrontEnd(truth, rec.ring, seed=3)
        registered = []
        register = mapper.matcher.register
        mapper.matcher.register = lambda *a: registered.append(len(mapper) - 1) or register(*a)
        for frame in rec.frames():
            mapper.step(front.step(frame))
        return mapper, registered

    mapper, registered = counters(False)
    with_wheels = [k for k in range(len(mapper)) if mapper.stamps[k] < 20.0]
    assert registered and not set(registered) & set(with_wheels[1:])
    assert min(registered) > max(with_wheels)  # from the first frame the wheels miss
    mapper, registered = counters(True)
    assert set(with_wheels[3:]) <= set(registered)  # every frame after the warm-up


def test_missing_odometry_is_reported_and_the_run_goes_on(recording):
    rec, truth = recording
    short = OdomStream(*(np.asarray(a)[rec.odom.stamps < 20.0] for a in vars(rec.odom).values()))
    cut = type(rec)(**{**vars(rec), "odom": short, "imu": None})
    mapper, traj, events = _map(cut, truth, ["learned", "wheel", "imu"])
    assert any("'imu' asked for, but the recording has no /imu" in e for e in events)
    assert mapper.counters.wheel_missing > 0 and np.all(np.isfinite(traj))
    assert any("wheel odometry does not cover" in e for e in mapper.events)
    with pytest.raises(ValueError, match="the wheels must give the motion"):
        Mapper(rec.ring, MapperConfig(), gyro=Gyro(GyroConfig()), learned=False)
