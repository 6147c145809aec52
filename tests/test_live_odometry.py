"""Odometry input without ROS: the line protocol, the UDP receiver feeding the mapper's buffers, and
a live run on the emulator with the base's odometry (and with the base going silent midway)."""

import socket
import threading
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from backend.mapper import Mapper
from backend.motion import Gyro, GyroConfig, WheelConfig, WheelOdometry
from egst_graph import se2
from egst_graph.cli import app
from egst_graph.config import ConfigError, ImuConfig, RobotConfig, UltrasonicConfig, build
from egst_graph.frames import RingGeometry
from egst_graph.hardware.driver import A21Driver, DriverConfig, steady_clock
from egst_graph.hardware.emulator import (
    EmulatorConfig,
    OdometrySender,
    SimulatedRobot,
    VirtualArray,
)
from egst_graph.hardware.odometry_input import (
    GyroLine,
    LineError,
    OdometryInputConfig,
    OdometryReceiver,
    OdomLine,
    format_gyro,
    format_odom,
    parse_line,
    udp_address,
)
from egst_graph.live import InThread, LiveConfig, LiveSession, live_configs
from eval.bench.live import LiveOracle
from eval.metrics import trajectory_errors

SENSORS = UltrasonicConfig()
MOVING = RobotConfig(startup_still_s=0.0)  # a live test lasts seconds: no start-up standstill
GEOMETRY = RingGeometry.from_config(SENSORS.ring)
LOCAL = "udp://127.0.0.1:0"  # the system picks a free port


def wait_until(condition, timeout=20.0) -> bool:
    """Poll ``condition`` (generous: the machine may be loaded); never asserts on the time."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def buffers():
    return WheelOdometry(WheelConfig()), Gyro(GyroConfig())


# --- the lines ---------------------------------------------------------------------------------


def test_parse_line_known_answers_and_round_trip():
    odom = parse_line("odom 1.5 -2 0.25")
    assert isinstance(odom, OdomLine) and odom.twist is None
    assert np.allclose(odom.pose, [1.5, -2.0, 0.25])
    odom = parse_line("  odom 1 2 3   0.5 -0.1 0.2 ")
    assert np.allclose(odom.pose, [1, 2, 3]) and np.allclose(odom.twist, [0.5, -0.1, 0.2])
    assert parse_line("gyro -0.125") == GyroLine(-0.125)
    pose, twist = np.array([12.345678, -0.5, -3.1]), np.array([0.4, 0.01, -1.2])
    back = parse_line(format_odom(pose, twist))
    assert np.allclose(back.pose, pose, atol=1e-6) and np.allclose(back.twist, twist, atol=1e-6)
    assert parse_line(format_odom(pose)).twist is None
    assert parse_line(format_gyro(0.0123456)).rate == pytest.approx(0.0123456, abs=1e-7)


@pytest.mark.parametrize(
    "line, kind, says",
    [
        ("", "malformed", "unknown line"),
        ("imu 0.1", "malformed", "unknown line"),
        ("ODOM 1 2 3", "malformed", "unknown line"),
        ("odom 1 2", "malformed", "odom takes 3 or 6 numbers, got 2"),
        ("odom 1 2 3 4", "malformed", "got 4"),
        ("gyro", "malformed", "gyro takes 1 numbers, got 0"),
        ("gyro 0.1 0.2", "malformed", "got 2"),
        ("gyro fast", "malformed", "not a number"),
        ("odom 1 2 3,0", "malformed", "not a number"),
        ("odom 1 nan 3", "non_finite", "not finite"),
        ("odom 1 2 3 inf 0 0", "non_finite", "not finite"),
        ("gyro -inf", "non_finite", "not finite"),
    ],
)
def test_parse_line_says_what_is_wrong(line, kind, says):
    with pytest.raises(LineError, match=says) as err:
        parse_line(line)
    assert err.value.kind == kind


def test_the_url_must_be_udp_host_port():
    assert udp_address("udp://127.0.0.1:5600") == ("127.0.0.1", 5600)
    assert udp_address("udp://localhost:0") == ("localhost", 0)
    for bad in ("tcp://127.0.0.1:5600", "udp://127.0.0.1", "udp://:5600", "127.0.0.1:5600"):
        with pytest.raises(ValueError, match="udp://HOST:PORT"):
            udp_address(bad)
    with pytest.raises(ConfigError, match="odometry_input.url"):
        build(LiveConfig, {"odometry_input": {"url": "serial:///dev/ttyUSB0"}}, "test[live]")
    _, live = live_configs(None, odometry_input="udp://127.0.0.1:5601")
    assert live.odometry_input.url == "udp://127.0.0.1:5601"


# --- the receiver, fed directly ----------------------------------------------------------------


def fed(wheel=None, gyro=None, **cfg) -> OdometryReceiver:
    """A receiver fed by the test (its socket bound, its thread not started)."""
    return OdometryReceiver(OdometryInputConfig(url=LOCAL, **cfg), wheel, gyro, steady_clock())


def test_odom_lines_fill_the_wheel_buffer_with_derived_twist_covariances():
    wheel, _ = buffers()
    rx = fed(wheel)
    # 0.5 m/s forward while turning 0.2 rad/s, one line every 20 ms, no twist on the lines
    t = np.arange(0.0, 1.0001, 0.02)
    poses = se2.accumulate(np.zeros(3), np.tile(se2.exp([0.01, 0.0, 0.004]), (len(t), 1)))
    for stamp, pose in zip(100.0 + t, poses):
        rx.feed(format_odom(pose), float(stamp))
    assert len(wheel) == len(t) and rx.streams["odom"].lines == len(t)
    motion, why = wheel.between(100.1, 100.9)
    assert why is None
    assert np.allclose(motion.rel, se2.between(poses[5], poses[45]), atol=1e-6)
    # twist covariance: slip fractions x the twist between the last two poses
    slip = np.array(OdometryInputConfig().twist_slip)
    assert np.allclose(np.sqrt(np.diag(wheel._twist_covs[-1])), slip * [0.5, 0.0, 0.2], atol=1e-5)
    rx.stop()


def test_bad_lines_are_counted_and_dropped_and_a_reset_re_anchors_the_stream():
    wheel, gyro = buffers()
    rx = fed(wheel, gyro)
    rx.feed("odom 0 0 0\ngyro 0.1", 10.00)
    rx.feed("odom 0.01 0 0 0.5 0 0\nodom 1 2\n\ngyro nan\nhello", 10.02)
    rx.feed("odom 0.02 0 0", 10.02)  # not after the last line: out of order
    rx.feed("odom 0.02 0 0", 10.04)
    rx.feed("odom 0 0 0", 10.06)  # the base restarted its odometry: a 2 cm jump back is fine ...
    rx.feed("odom 5 0 0", 10.08)  # ... 5 m in 20 ms is not
    rx.feed("odom 5.01 0 0", 10.10)
    s = rx.summary()
    assert (s["malformed"], s["non_finite"], s["out_of_order"], s["jumps"]) == (2, 1, 1, 1)
    assert s["odom_lines"] == 6 and s["gyro_lines"] == 1
    events = " | ".join(s["events"])
    assert "malformed line #1 dropped" in events and "non-finite line #1" in events
    assert "out-of-order line #1" in events and "odom jumped 5.00 m" in events
    # the jump is taken as standing: the stream goes on from the last pose before it
    stamps = [10.0, 10.02, 10.04, 10.06, 10.08, 10.10]
    assert wheel._stamps == stamps
    x = [p[0] for p in wheel._poses]
    assert np.allclose(x, [0.0, 0.01, 0.02, 0.0, 0.0, 0.01])
    rx.stop()


def test_bad_line_events_are_bounded():
    rx = fed()
    for k in range(150):
        rx.feed("garbage", float(k))
    assert rx.summary()["malformed"] == 150
    assert [e.split("odometry input: ")[1][:22] for e in rx.summary()["events"]] == [
        "malformed line #1 drop",
        "malformed line #10 dro",
        "malformed line #100 dr",
    ]
    rx.stop()


def test_gyro_lines_give_the_turn_with_the_noise_density_over_each_interval():
    _, gyro = buffers()
    rx = fed(gyro=gyro)
    for k in range(101):  # 0.3 rad/s for 1 s at 100 Hz
        rx.feed("gyro 0.3", 5.0 + 0.01 * k)
    turn, why = gyro.turn(5.1, 5.9)
    assert why is None
    assert turn.measured == pytest.approx(0.24) and turn.dt == pytest.approx(0.8)
    density, c = ImuConfig().gyro_noise_density, GyroConfig()
    expected = density**2 * 0.8 + (c.scale_sigma * 0.24) ** 2 + c.min_sigma**2
    assert turn.var == pytest.approx(expected, rel=1e-6)
    rx.stop()


def test_lines_of_a_kind_the_run_does_not_use_are_counted_only():
    wheel, _ = buffers()
    rx = fed(wheel)
    rx.feed("gyro 0.1\ngyro 0.2", 1.0)  # the second is not after the first: out of order
    rx.feed("odom 0 0 0", 1.0)
    s = rx.summary()
    assert s["unused_lines"] == 1 and s["out_of_order"] == 1 and len(wheel) == 1
    rx.stop()


# --- the receiver over a real socket ---------------------------------------------------------


def test_receiver_stamps_on_arrival_with_the_given_clock_and_reports_silence():
    wheel, gyro = buffers()
    clock = steady_clock()
    cfg = OdometryInputConfig(url=LOCAL, silence_s=0.3, wait_s=0.05)
    rx = OdometryReceiver(cfg, wheel, gyro, clock)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    before = clock()
    tx.sendto(b"odom 0 0 0\ngyro 0", rx.address)
    after = clock()
    time.sleep(0.3)  # unread meanwhile: its stamp must still be its arrival
    with rx:
        assert wait_until(lambda: len(wheel) == 1 and len(gyro) == 1)
        if rx.summary()["stamps"] == "kernel receive time":
            assert before <= wheel._stamps[0] <= after + 0.01
        assert gyro._stamps == wheel._stamps
        # covered: no wait; not covered and not silent: waits its bounded time, then goes on
        assert rx.wait_for(wheel._stamps[0]) is True
        assert rx.summary()["frames_waited"] == 0
        assert wait_until(lambda: rx.silent() == ["odom", "gyro"])
        assert rx.wait_for(clock() + 1.0) is True  # silent kinds are not waited for
        tx.sendto(b"odom 0.01 0 0", rx.address)
        assert wait_until(lambda: len(wheel) == 2)
        assert rx.silent() == ["gyro"]
        assert rx.wait_for(clock() + 1.0) is False  # odom alive, but not that far yet
        s = rx.summary()
        assert (s["frames_waited"], s["wait_timeouts"]) == (1, 1)
        # a line that arrives while a frame waits ends the wait
        stamp = clock() + 0.02
        threading.Timer(0.1, lambda: tx.sendto(b"odom 0.02 0 0", rx.address)).start()
        rx.cfg = rx.cfg.model_copy(update={"wait_s": 10.0})
        assert rx.wait_for(stamp) is True and len(wheel) == 3
    events = " | ".join(rx.summary()["events"])
    assert "no odom line for 0.3 s" in events and "odom lines back after" in events
    assert "no gyro line for 0.3 s" in events


def test_a_receiver_that_falls_behind_does_not_call_queued_lines_silent():
    wheel, gyro = buffers()
    cfg = OdometryInputConfig(url=LOCAL, silence_s=1.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with OdometryReceiver(cfg, wheel, gyro, steady_clock()) as rx:
        tx.sendto(b"odom 0 0 0\ngyro 0", rx.address)
        assert wait_until(lambda: len(gyro) == 1)
        with rx._arrived:  # its thread blocks on the next line: a busy interpreter, 1.5 s
            for k in range(1, 61):
                tx.sendto(f"odom {0.001 * k:.3f} 0 0".encode(), rx.address)
                tx.sendto(b"gyro 0.01", rx.address)
                time.sleep(0.025)
        assert wait_until(lambda: len(gyro) == 61 and len(wheel) == 61)
    assert not [e for e in rx.summary()["events"] if "back after" in e]
    assert np.diff(wheel._stamps).max() < 0.5  # stamped on arrival, not when read


def test_a_port_in_use_is_a_clear_error():
    with fed() as first:
        url = "udp://{}:{}".format(*first.address)
        with pytest.raises(OSError, match=f"cannot listen for odometry on {url}: "):
            OdometryReceiver(OdometryInputConfig(url=url), None, None, steady_clock())


# --- the emulated base ------------------------------------------------------------------------


def test_the_sender_sends_the_simulated_odometry_at_the_send_time():
    bot = SimulatedRobot.create("paper-room", 3, 20.0, SENSORS, MOVING, t0=time.time())
    sender = OdometrySender(bot, "udp://127.0.0.1:9", seed=3)
    o = sender.odom
    # the odometry line at a sample's own time is that sample; between samples interpolated
    line = parse_line(sender.line("odom", float(o.stamps[100])))
    assert np.allclose(line.pose, o.poses[100], atol=1e-6)
    assert np.allclose(line.twist, o.twists[100], atol=1e-6)
    mid = parse_line(sender.line("odom", float(o.stamps[100] + o.stamps[101]) / 2)).pose
    assert np.allclose(mid[:2], (o.poses[100, :2] + o.poses[101, :2]) / 2, atol=1e-6)
    # gyro: the first line has no interval yet; then the mean rate over the interval since
    assert sender.line("gyro", 2.0) is None
    rate = parse_line(sender.line("gyro", 3.0)).rate
    true_turn = se2.wrap(bot.trajectory.at(3.0)[2] - bot.trajectory.at(2.0)[2])
    assert rate == pytest.approx(true_turn, abs=0.02)  # bias (1/3 deg/s sigma), scale and noise
    sender.stop()


def test_live_run_on_the_emulator_uses_the_base_odometry_and_survives_its_silence(tmp_path):
    bot = SimulatedRobot.create("paper-room", 1, 60.0, SENSORS, MOVING, t0=time.time())
    ports = [str(tmp_path / f"us{k + 1:02d}") for k in range(12)]
    clock = steady_clock()
    drv_cfg = DriverConfig(ports=tuple(ports), schedule="grouped", timeout_s=0.06)
    wheel, gyro = buffers()
    mapper = Mapper(GEOMETRY, wheel=wheel, gyro=gyro)
    cfg = OdometryInputConfig(url=LOCAL, wait_s=0.5, silence_s=0.5)  # generous: a loaded machine
    stop = threading.Event()
    emu = EmulatorConfig(delay_scale=0.25)
    with (
        OdometryReceiver(cfg, wheel, gyro, clock) as rx,
        VirtualArray(bot, ports, emu, seed=2),
        A21Driver(drv_cfg, clock) as drv,
    ):
        sender = OdometrySender(bot, f"udp://{rx.address[0]}:{rx.address[1]}", seed=1).start()
        assert wait_until(lambda: len(wheel) > 5 and len(gyro) > 5)
        session = LiveSession(
            LiveOracle(bot.world, bot.pose), mapper, tmp_path / "out", odometry=rx
        )
        cap = threading.Timer(120.0, stop.set)  # a bound for a stuck run, never reached
        cap.start()
        poses, counters_at_stop = [], None
        for p in session.poses(InThread(drv.frames(stop.is_set), stop)):
            poses.append(p)
            if len(poses) == 15:
                sender.stop()  # the base goes silent midway
                counters_at_stop = dict(vars(mapper.counters))
            if len(poses) == 27:
                stop.set()
                break
        cap.cancel()
        assert wait_until(lambda: rx.silent() == ["odom", "gyro"])
        summary = session.finish()

    assert summary["status"] == "finished" and summary["frames"] == len(poses) == 27
    # before the base stopped, (nearly) every frame had its wheel and gyro factors
    assert counters_at_stop["wheel_added"] >= 12 and counters_at_stop["gyro_added"] >= 12
    assert summary["odometry_sources"] == ["learned", "wheel", "imu"]
    c = summary["counters"]
    assert c["wheel_missing"] >= 10 and c["gyro_missing"] >= 10  # the 12 frames after it ...
    assert c["wheel_added"] - counters_at_stop["wheel_added"] <= 2  # ... but those in flight
    events = " | ".join(summary["events"])
    assert "wheel odometry does not cover" in events and "the gyro does not cover" in events
    inp = summary["odometry_input"]
    assert inp["odom_lines"] > 0 and inp["gyro_lines"] > inp["odom_lines"]
    assert inp["malformed"] == inp["non_finite"] == inp["out_of_order"] == inp["jumps"] == 0
    assert inp["silent"] == ["odom", "gyro"]
    assert any("no odom line for 0.5 s" in e for e in inp["events"])
    # the estimate is close to the truth all along
    stamps = np.array([p.stamp for p in poses])
    err = trajectory_errors(stamps, mapper.trajectory(), *bot.truth())
    assert err.path_length > 0.5 and err.ate_rmse < 0.10


def test_the_base_odometry_through_the_socket_gives_the_true_motion_between_frames():
    """Emulated base -> UDP -> receiver -> buffer, asked for the motion between frame stamps
    on the receiver's clock: the true motion, to the wheel model's errors (slip, 1 % radius,
    2 % base), and the gyro's turn to its bias and noise."""
    bot = SimulatedRobot.create("paper-room", 2, 60.0, SENSORS, MOVING, t0=time.time())
    clock = steady_clock()
    wheel, gyro = buffers()
    with OdometryReceiver(OdometryInputConfig(url=LOCAL), wheel, gyro, clock) as rx:
        with OdometrySender(bot, f"udp://{rx.address[0]}:{rx.address[1]}", seed=2):
            assert wait_until(lambda: len(wheel) and wheel._stamps[-1] - wheel._stamps[0] > 4.0)
    t = np.array(wheel._stamps)
    frames = np.arange(t[0] + 0.1, t[-1] - 0.1, 0.3)
    rel_true = se2.between(bot.pose(frames[:-1]), bot.pose(frames[1:]))
    rel_est = np.array([wheel.between(a, b)[0].rel for a, b in zip(frames[:-1], frames[1:])])
    turns = np.array([gyro.turn(a, b)[0].measured for a, b in zip(frames[:-1], frames[1:])])
    assert np.hypot(*rel_true[:, :2].T).sum() > 0.5
    assert np.median(np.hypot(*(rel_est - rel_true)[:, :2].T)) < 0.01
    assert np.median(np.abs(se2.wrap(rel_est[:, 2] - rel_true[:, 2]))) < 0.01
    assert np.median(np.abs(se2.wrap(turns - rel_true[:, 2]))) < 0.01
    assert rx.summary()["odom_lines"] == len(t)


def test_cli_live_asks_for_an_input_for_wheel_and_imu(tmp_path):
    result = CliRunner().invoke(
        app,
        [
            "live",
            "--port",
            "socket://127.0.0.1:9",
            "--protocol",
            "a21-modbus",
            "--odometry",
            "learned,wheel,imu",
            "--out",
            str(tmp_path / "out"),
        ],
    )
    assert result.exit_code != 0
    assert "wheel and imu need the robot base's odometry input" in result.output
    assert "--odometry-input udp://HOST:PORT" in result.output
    result = CliRunner().invoke(
        app,
        [
            "live",
            "--replay",
            str(tmp_path),
            "--odometry-input",
            LOCAL,
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert result.exit_code != 0 and "--odometry-input is for live sensors" in result.output
