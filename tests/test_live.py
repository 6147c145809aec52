"""Live SLAM end to end: virtual array on ptys -> pyserial driver -> front end -> mapper -> DIR; and bag replay."""

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from backend.mapper import Mapper
from egst_graph import se2
from egst_graph.cli import app
from egst_graph.config import RobotConfig, UltrasonicConfig
from egst_graph.frames import Recording, RingGeometry
from egst_graph.hardware.a21 import SPEED_OF_SOUND
from egst_graph.hardware.driver import A21Driver, ArrayNotFound, DriverConfig
from egst_graph.hardware.emulator import EmulatorConfig, SimulatedRobot, VirtualArray
from egst_graph.io.bag import read_bag, write_bag
from egst_graph.io.outputs import read_egst_bag, read_tum
from egst_graph.live import (
    InThread,
    LiveConfig,
    LiveSession,
    latency_figures,
    replay_frames,
    run,
)
from egst_graph.signals import Stop
from egst_graph.sim.sensors.ultrasonic import simulate_ultrasonic
from eval.bench.live import LiveOracle
from eval.metrics import trajectory_errors

SENSORS = UltrasonicConfig()
MOVING = RobotConfig(startup_still_s=0.0)  # a live test lasts seconds: no start-up standstill
GEOMETRY = RingGeometry.from_config(SENSORS.ring)


def robot(duration=30.0, seed=1, t0=None):
    return SimulatedRobot.create("paper-room", seed, duration, SENSORS, MOVING, t0=t0)


def test_live_end_to_end_through_pty_with_garbage_and_a_dead_sensor(tmp_path):
    bot = robot()
    ports = [str(tmp_path / f"us{k + 1:02d}") for k in range(12)]
    emu = EmulatorConfig(garbage_prob=0.2, corrupt_prob=0.05, dead_sensors=(7,), delay_scale=0.25)
    drv_cfg = DriverConfig(ports=tuple(ports), schedule="grouped", timeout_s=0.06, dead_after=2)
    stop = threading.Event()
    poses = []
    with VirtualArray(bot, ports, emu, seed=2), A21Driver(drv_cfg) as drv:
        session = LiveSession(
            LiveOracle(bot.world, bot.pose),
            Mapper(GEOMETRY),
            tmp_path / "out",
            errors=drv.stats.summary,
            record=tmp_path / "rec",
        )
        cap = threading.Timer(20.0, stop.set)  # about 4 s on an idle machine (7 frames/s)
        cap.start()
        t0 = time.perf_counter()
        for p in session.poses(InThread(drv.frames(stop.is_set), stop), on_pose=poses.append):
            assert np.all(np.isfinite(p.pose)) and p.latency_s >= 0
            if len(poses) == 30:
                stop.set()
        wall = time.perf_counter() - t0
        cap.cancel()
        summary = session.finish()

    # frames kept coming despite the faults, every one of them
    assert len(poses) >= 30 and [p.index for p in poses] == list(range(len(poses)))
    assert wall < 20.0
    errors = summary["errors"]
    assert errors["dead_sensors"] == ["us_07"]
    assert errors["garbage_bytes"] > 0 and errors["checksum_errors"] > 0
    assert summary["frames"] == len(poses) and summary["latency_ms"]["median"] < 200

    # each echo agrees with the world at its own stamp (right sensor, right time)
    rec, _ = read_bag(tmp_path / "rec")
    us = rec.ultrasonic
    assert 6 not in us.sensor
    # the recording is complete all the same: every sensor's mount (the dead us_07 too) in
    # /tf_static, the ring's cone and range window in the Range fields
    assert rec.ring.frame_ids == GEOMETRY.frame_ids and rec.ring.mismatch(GEOMETRY) is None
    diff = rec.ring.mounts - GEOMETRY.mounts
    assert np.allclose(diff[:, :2], 0, atol=1e-6) and np.allclose(
        se2.wrap(diff[:, 2]), 0, atol=1e-6
    )
    checker = SimulatedRobot(
        bot.world, bot.trajectory, SENSORS.model_copy(update={"dropout_prob": 0.0}), bot.t0, 9
    )
    finite = np.flatnonzero(np.isfinite(us.ranges))
    expected = np.array(
        [
            checker.ping(int(us.sensor[i]), us.stamps[i] - 2 * us.ranges[i] / SPEED_OF_SOUND)
            for i in finite
        ]
    )
    agree = np.abs(us.ranges[finite] - expected) < 0.05
    assert agree.mean() > 0.8

    # the trajectory written to DIR is close to the truth
    stamps, est = read_tum(tmp_path / "out" / "trajectory.tum")
    assert len(stamps) == len(poses)
    truth_t, truth_p = bot.truth()
    err = trajectory_errors(stamps, est, truth_t, truth_p)
    assert err.path_length > 0.5
    assert err.ate_rmse < 0.10
    assert (tmp_path / "out" / "map.pgm").is_file() and (tmp_path / "out" / "map.yaml").is_file()


def _recording(duration: float, seed: int = 4) -> tuple[Recording, SimulatedRobot]:
    bot = robot(duration + 1.0, seed, t0=0.0)
    stream = simulate_ultrasonic(
        bot.world, bot.trajectory, SENSORS, 0.0, duration, np.random.default_rng(seed)
    )
    return Recording(ring=GEOMETRY, ultrasonic=stream, source="test"), bot


def test_replay_keeps_the_rate_and_the_recording_round_trips(tmp_path):
    rec, bot = _recording(3.0)
    session = LiveSession(
        LiveOracle(bot.world, bot.pose),
        Mapper(GEOMETRY),
        tmp_path / "out",
        cfg=LiveConfig(egst_bag=True),
        record=tmp_path / "again",
    )
    t0 = time.perf_counter()
    poses = list(session.poses(replay_frames(rec, rate=4.0)))
    wall = time.perf_counter() - t0
    session.finish()
    frames = rec.frames()
    bag_span = frames[-1].stamp - frames[0].stamp
    assert len(poses) == len(frames) and [p.stamp for p in poses] == [f.stamp for f in frames]
    assert bag_span / 4.0 <= wall < bag_span / 4.0 + 1.0
    again, _ = read_bag(tmp_path / "again")
    n = np.searchsorted(rec.ultrasonic.stamps, frames[-1].stamp, side="right")
    np.testing.assert_allclose(again.ultrasonic.stamps, rec.ultrasonic.stamps[:n], atol=1e-9)
    assert np.array_equal(again.ultrasonic.sensor, rec.ultrasonic.sensor[:n])
    np.testing.assert_array_equal(
        again.ultrasonic.ranges, rec.ultrasonic.ranges[:n].astype(np.float32)
    )
    stamps, est = read_tum(tmp_path / "out" / "trajectory.tum")
    assert len(stamps) == len(frames)
    egst = read_egst_bag(tmp_path / "out")
    np.testing.assert_allclose(egst.stamps, stamps, atol=1e-6)
    np.testing.assert_allclose(egst.map_poses, est, atol=1e-4)


def test_outputs_are_refreshed_while_running(tmp_path):
    rec, bot = _recording(4.0)
    session = LiveSession(
        LiveOracle(bot.world, bot.pose), Mapper(GEOMETRY), tmp_path, cfg=LiveConfig(refresh_s=0.05)
    )
    seen = []
    for p in session.poses(replay_frames(rec, rate=0.0)):
        time.sleep(0.01)
        if (tmp_path / "trajectory.tum").is_file():
            seen.append(len(read_tum(tmp_path / "trajectory.tum")[0]))
    assert seen and seen[0] < len(rec.frames())  # written before the end, with what was there
    assert sorted(seen) == seen  # only ever growing, never a truncated file


def test_run_json_keeps_its_pace_while_no_frame_comes_after_a_slow_refresh(tmp_path):
    """A slow trajectory rewrite spaces the refreshes out (5 % of the time), but with no new
    frame run.json alone is rewritten every refresh_s: a lost port shows while it is lost."""
    rec, bot = _recording(2.0)
    session = LiveSession(
        LiveOracle(bot.world, bot.pose), Mapper(GEOMETRY), tmp_path, cfg=LiveConfig(refresh_s=0.05)
    )
    for _ in session.poses(replay_frames(rec, rate=0.0)):
        pass
    session.refresh()  # every frame written
    session._refresh_every = 60.0  # as after a rewrite that took 3 s
    written = []

    def nothing_comes():  # an idle source: None, then the next poll 0.06 s later
        for _ in range(6):
            yield None
            written.append((tmp_path / "run.json").stat().st_mtime_ns)
            time.sleep(0.06)

    assert list(session.poses(nothing_comes())) == []
    assert len(set(written)) >= 4  # rewritten about every 0.05 s, not once a minute


def test_in_thread_stops_passes_errors_on_and_bounds_its_backlog():
    def broken():
        yield 1
        raise RuntimeError("port exploded")

    got = []
    with pytest.raises(RuntimeError, match="port exploded"):
        for x in InThread(broken(), threading.Event()):
            got.append(x)
    assert got == [1]

    def endless():
        while True:
            yield 0
            time.sleep(0.01)

    stop, n = threading.Event(), 0
    for _ in InThread(endless(), stop):
        n += 1
        if n == 5:
            stop.set()
    assert n <= 7

    slow = InThread(range(200), threading.Event(), maxsize=10)
    seen = []
    for x in slow:
        seen.append(x)
        time.sleep(0.002 if x else 0.2)  # the first step is slow: the producer runs ahead meanwhile
    assert seen[-1] == 199 and slow.dropped == 200 - len(seen) > 0
    assert seen == sorted(seen)  # the oldest went, the order stayed


def test_latency_figures_show_growth():
    flat = latency_figures(np.full(400, 5.0))
    assert flat["median"] == 5.0 and flat["median_by_quarter"] == [5.0] * 4
    growing = latency_figures(np.linspace(1, 100, 400))
    q = growing["median_by_quarter"]
    assert q == sorted(q) and q[-1] > 5 * q[0]
    assert latency_figures(np.array([])) == {}


def test_status_line_reports_rate_latency_and_errors(tmp_path):
    rec, bot = _recording(2.0)
    errors = {"timeouts": 3, "checksum_errors": 2, "reconnects": 1, "dead_sensors": ["us_05"]}
    session = LiveSession(
        LiveOracle(bot.world, bot.pose), Mapper(GEOMETRY), tmp_path, errors=lambda: errors
    )
    faults = "timeouts 3  checksum 2  reconnects 1  dead us_05"
    assert session.status_line() == f"waiting for frames  {faults}"
    list(session.poses(replay_frames(rec, rate=2.0)))
    line = session.status_line()
    assert "Hz" in line and "latency" in line and line.endswith(faults)
    rate = float(line.split("Hz")[0].split()[-1])
    assert 2 * 3.0 * 0.7 < rate < 2 * 3.0 * 1.3  # twice the ring's 3 Hz
    errors["lost_ports"] = ["/dev/ttyUSB0"]
    assert session.status_line().endswith(f"{faults}  LOST /dev/ttyUSB0 (reconnecting)")


def test_a_lost_port_shows_on_the_status_line_and_in_run_json_while_no_frame_comes(tmp_path):
    bot = robot()
    bus = [str(tmp_path / "rs485")]
    emu = EmulatorConfig(protocol="a21-modbus", delay_scale=0.1)
    cfg = DriverConfig(protocol="a21-modbus", ports=tuple(bus), schedule="grouped", timeout_s=0.05)
    stop, lines, jsons = Stop(), [], []
    with VirtualArray(bot, bus, emu, seed=2) as va, A21Driver(cfg) as drv:
        session = LiveSession(
            LiveOracle(bot.world, bot.pose),
            Mapper(GEOMETRY),
            tmp_path / "out",
            LiveConfig(refresh_s=0.1, status_s=0.1),
            errors=drv.stats.summary,
        )
        original = session._print_status
        session._print_status = lambda: (lines.append(session.status_line()), original())

        def watch():  # what another program sees in run.json meanwhile
            while not stop.is_set():
                jsons.append(json.loads((tmp_path / "out" / "run.json").read_text()))
                time.sleep(0.05)

        watcher = threading.Thread(target=watch)
        watcher.start()
        threading.Timer(1.0, va.drop_port, (0, 2.0)).start()
        frames = InThread(drv.frames(stop.is_set), stop, idle_s=0.1)
        summary = run(session, frames, stop, duration=5.0)
        watcher.join()
    lost = [line for line in lines if f"LOST {bus[0]} (reconnecting)" in line]
    assert lost and not lines[-1].count("LOST")  # shown while it was gone, not after
    assert any(j["errors"]["lost_ports"] == bus and j["status"] == "running" for j in jsons)
    assert summary["status"] == "finished" and summary["errors"]["lost_ports"] == []
    assert summary["errors"]["disconnects"] >= 1 and summary["errors"]["reconnects"] >= 1


def test_run_json_stays_fresh_while_a_slow_map_refresh_waits(tmp_path, monkeypatch):
    rec, bot = _recording(2.0)
    errors = {"lost_ports": []}
    session = LiveSession(
        LiveOracle(bot.world, bot.pose),
        Mapper(GEOMETRY),
        tmp_path,
        LiveConfig(refresh_s=0.01),
        errors=lambda: errors,
    )
    save = session.mapper.grid.save
    monkeypatch.setattr(session.mapper.grid, "save", lambda d: (time.sleep(0.1), save(d)))

    def frames():  # the first refresh takes 0.1 s, so the map waits 2 s for the next
        replay = replay_frames(rec, rate=0.0)
        time.sleep(0.02)
        yield next(replay)
        yield next(replay)
        errors["lost_ports"] = ["/dev/ttyUSB0"]
        time.sleep(0.02)
        yield None

    assert len(list(session.poses(frames()))) == 2
    run_json = json.loads((tmp_path / "run.json").read_text())
    assert run_json["status"] == "running" and run_json["errors"]["lost_ports"] == ["/dev/ttyUSB0"]
    assert run_json["frames"] == 2 and len(read_tum(tmp_path / "trajectory.tum")[0]) == 1


def test_in_thread_says_when_nothing_comes():
    def slow():
        yield 1
        time.sleep(0.5)
        yield 2

    got = list(InThread(slow(), threading.Event(), idle_s=0.1))
    assert got[0] == 1 and got[-1] == 2 and 3 <= got.count(None) <= 5


def test_a_live_run_ends_finished_interrupted_or_failed(tmp_path):
    rec, bot = _recording(3.0)

    def session(name):
        return LiveSession(LiveOracle(bot.world, bot.pose), Mapper(GEOMETRY), tmp_path / name)

    done = run(session("done"), replay_frames(rec, rate=0.0), Stop(), status=False)
    assert done["status"] == "finished" and done["reason"] is None
    assert done["frames"] == len(rec.frames())

    stop = Stop()
    signalled = run(
        session("signal"),
        replay_frames(rec, rate=0.0),
        stop,
        on_pose=lambda p: p.index == 4 and stop.request("SIGTERM"),
        status=False,
    )
    assert signalled["status"] == "interrupted" and signalled["reason"] == "SIGTERM"
    assert signalled["frames"] == 5 == len(read_tum(tmp_path / "signal" / "trajectory.tum")[0])

    def broken():
        yield from replay_frames(rec, rate=0.0)
        raise ArrayNotFound("no answer from the A21 array on /dev/x")

    with pytest.raises(ArrayNotFound):
        run(session("failed"), broken(), Stop(), status=False)
    saved = json.loads((tmp_path / "failed" / "run.json").read_text())
    assert saved["status"] == "failed" and saved["reason"].startswith("ArrayNotFound: no answer")
    assert saved["frames"] == len(rec.frames())  # mapped before the failure, and written
    assert len(read_tum(tmp_path / "failed" / "trajectory.tum")[0]) == saved["frames"]


# --- the commands, as a user runs them ----------------------------------------------------------

HAS_MODEL = (
    Path(__file__).resolve().parents[1] / "egst_graph" / "models" / "default.safetensors"
).is_file()


def _egst(*args) -> list[str]:
    return [str(Path(sys.executable).with_name("egst")), *map(str, args)]


def _wait_for(paths, proc, timeout=60.0):
    t0 = time.monotonic()
    while not all(Path(p).exists() for p in paths):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, "the emulator never made its ports"
        time.sleep(0.1)


def test_cli_emulate_serves_until_sigterm_and_cleans_up(tmp_path):
    bus, truth = tmp_path / "rs485", tmp_path / "truth.tum"
    proc = subprocess.Popen(
        _egst(
            "emulate",
            "paper-room",
            "--link",
            bus,
            "--protocol",
            "a21-modbus",
            "--seed",
            2,
            "--duration",
            30,
            "--truth",
            truth,
            "--delay-scale",
            0.3,
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for([bus], proc)
        with A21Driver(DriverConfig(protocol="a21-modbus", ports=(str(bus),))) as drv:
            frames = [drv.cycle() for _ in range(3)]
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert str(bus) in out and not bus.exists()  # the port is gone with the emulator
    # a room all round: most sensors hear a wall (a busy machine may time out an answer or two)
    assert frames[-1] is not None and np.isfinite(frames[-1].frame.ranges).sum() >= 6, frames
    stamps, poses = read_tum(truth)
    assert stamps[-1] - stamps[0] == pytest.approx(30.0, abs=0.05) and len(poses) > 2000


@pytest.mark.skipif(
    not HAS_MODEL, reason="no shipped front-end model (egst_graph/models/default) yet"
)
def test_cli_live_replay_finishes_cleanly_on_sigterm(tmp_path):
    rec, _ = _recording(20.0)
    write_bag(tmp_path / "rec", rec)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _egst("live", "--replay", tmp_path / "rec", "--rate", 1.0, "--out", out),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        _wait_for([out / "trajectory.tum"], proc)
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    stamps, _ = read_tum(out / "trajectory.tum")
    run = json.loads((out / "run.json").read_text())
    assert (
        0 < run["frames"] == len(stamps) < len(rec.frames())
    )  # stopped early, everything mapped so far written
    assert (out / "map.yaml").is_file() and (out / "map.png").is_file()


def test_cli_live_rejects_bad_input_clearly(tmp_path):
    bad = tmp_path / "live.yaml"
    bad.write_text("driver:\n  timeout_s: -1\n")
    taken = tmp_path / "taken"
    taken.mkdir()
    one_frame = tmp_path / "one"
    write_bag(one_frame, _recording(0.5)[0])  # one cycle and a half: one frame
    cases = [
        (["--port", "/dev/x", "--replay", "r"], "either --port"),
        (["--port", "/dev/x", "--config", bad], f"{bad}[driver]: timeout_s"),
        (["--port", "/dev/x", "--protocol", "a21-modbus", "--port", "/dev/y"], "one bus"),
        (["--replay", tmp_path / "missing"], "missing"),
        (["--port", "/dev/x", "--protocol", "a21-modbus"], "no such port: /dev/x (a21-modbus"),
        (["--port", "/dev/x", "--record", taken], f"{taken}: already exists"),
        (["--replay", one_frame], "frame(s); nothing to replay"),
    ]
    for args, message in cases:
        res = CliRunner().invoke(app, ["live", "--out", str(tmp_path / "o"), *map(str, args)])
        assert res.exit_code == 2 and message in res.output and "Traceback" not in res.output, (
            args,
            res.output,
        )


def test_a_live_run_keeps_a_window_unless_the_back_end_config_sets_one(tmp_path):
    from egst_graph.live import live_mapper_config
    from egst_graph.pipeline import mapper_config

    assert live_mapper_config(mapper_config(), LiveConfig()).window == 1800
    assert live_mapper_config(mapper_config(), LiveConfig(window=300)).window == 300
    own = tmp_path / "map.yaml"
    own.write_text("window: 600\n")
    assert live_mapper_config(mapper_config(own), LiveConfig()).window == 600
