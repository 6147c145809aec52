"""The incremental mapper on a small simulated recording, with the oracle-with-noise front end."""

import numpy as np
import pytest

from backend.mapper import Mapper, MapperConfig, Rows
from backend.motion import Gyro, GyroConfig
from egst_graph import se2
from egst_graph.config import ConfigError, SimConfig, build
from egst_graph.sim.simulate import simulate
from eval.metrics import trajectory_errors
from frontend.oracle import OracleFrontEnd

# a loop as confident as submap registration claims (~4 mm, 0.1 deg), before the mapper's inflation
REGISTRATION_COV = np.diag([0.004, 0.004, 0.0015]) ** 2


@pytest.fixture(scope="module")
def recording():
    rec, truth = simulate(SimConfig(world="paper-room", duration=30, seed=11))
    return rec, truth, rec.frames()


def _run(recording, cfg: dict, seed: int = 2, finish: bool = True):
    rec, truth, frames = recording
    front = OracleFrontEnd(truth, rec.ring, seed=seed)
    mapper = Mapper(rec.ring, build(MapperConfig, cfg))
    for f in frames:
        mapper.step(front.step(f))
    return mapper, (mapper.finish() if finish else mapper.trajectory())


def _ate(recording, traj):
    truth = recording[1]
    return trajectory_errors(truth.frame_stamps, traj, truth.frame_stamps, truth.poses).ate_rmse


def test_graph_beats_plain_composition(recording):
    _, plain = _run(recording, {"backend": "none"})
    mapper, graph = _run(recording, {"loops": {"enabled": False}})
    assert mapper.counters.scan_to_map_added > 0.8 * len(graph)
    assert _ate(recording, graph) < 0.5 * _ate(recording, plain)
    # the odometry the mapper reports is the plain composition of the same relative poses
    assert np.allclose(np.asarray(mapper.odom), plain)


def test_learned_inflation_scales_the_learned_covariance_beside_a_gyro_only(recording):
    rec, truth, frames = recording
    steps = [OracleFrontEnd(truth, rec.ring, seed=2).step(f) for f in frames[:2]]
    cfg = {"backend": "none", "odometry": {"inflation": [4.0, 9.0, 16.0]}}
    # the learned motion alone: as the front end gave it
    mapper = Mapper(rec.ring, build(MapperConfig, cfg))
    for s in steps:
        mapper.step(s)
    assert np.allclose(mapper.odom_covs[-1], steps[1].rel_cov)
    # beside a gyro that has no data (the frame goes on with the learned motion): inflated
    mapper = Mapper(rec.ring, build(MapperConfig, cfg), gyro=Gyro(GyroConfig()))
    for s in steps:
        mapper.step(s)
    d = np.sqrt([4.0, 9.0, 16.0])
    assert np.allclose(mapper.odom_covs[-1], steps[1].rel_cov * np.outer(d, d))
    cfg["odometry"]["covariance"] = "fixed"  # the inflation was measured on the learned one
    mapper = Mapper(rec.ring, build(MapperConfig, cfg), gyro=Gyro(GyroConfig()))
    for s in steps:
        mapper.step(s)
    assert np.allclose(np.diag(mapper.odom_covs[-1]), np.square([0.06, 0.06, 0.035]))


def test_incremental_and_batch_agree(recording):
    mapper, _ = _run(recording, {"loops": {"enabled": False}}, finish=False)
    incremental = mapper.trajectory()
    batch = mapper.finish()
    assert np.abs(incremental[:, :2] - batch[:, :2]).max() < 0.01
    assert np.abs(se2.wrap(incremental[:, 2] - batch[:, 2])).max() < np.radians(0.5)


def test_false_loop_closure_is_overruled(recording):
    mapper, before = _run(recording, {"loops": {"enabled": False}}, finish=False)
    truth = recording[1].poses
    true_rel = se2.between(truth[5], truth[80])
    wrong = se2.compose(true_rel, np.array([1.2, -0.8, 0.6]))
    accepted = mapper.add_loop(5, 80, wrong, REGISTRATION_COV)
    assert not accepted and mapper.counters.loops_rejected == 1
    after = mapper.finish()
    assert _ate(recording, after) < _ate(recording, before) + 0.02  # the map is not wrecked
    assert any("over-ruled" in e for e in mapper.events)


def test_true_loop_closure_is_accepted(recording):
    mapper, _ = _run(recording, {"loops": {"enabled": False}}, finish=False)
    truth = recording[1].poses
    assert mapper.add_loop(5, 80, se2.between(truth[5], truth[80]), REGISTRATION_COV)


def test_frontend_nonsense_and_gaps_keep_going(recording):
    rec, truth, frames = recording
    front = OracleFrontEnd(truth, rec.ring, seed=4)
    mapper = Mapper(rec.ring)
    for k, f in enumerate(frames):
        step = front.step(f)
        if k == 20:  # a front end that emits a non-finite pose
            step = type(step)(
                step.frame, step.scan, step.confidence, np.full(3, np.nan), step.rel_cov
            )
        mapper.step(step)
    assert [e for e in mapper.events if "motion not finite" in e][0].startswith("frame 20 ")
    assert np.all(np.isfinite(mapper.finish()))


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="scan_to_map.radius"):
        build(MapperConfig, {"scan_to_map": {"radius": -1}}, "test.yaml")
    with pytest.raises(ConfigError, match="echo.colour: unknown key"):
        build(MapperConfig, {"echo": {"colour": 1}}, "test.yaml")


def test_occupancy_is_rebuilt_at_the_final_poses(recording):
    mapper, traj = _run(recording, {"loops": {"enabled": False}})
    grid = mapper.occupancy()
    assert np.abs(np.asarray(mapper._integrated_at)[:, :2] - traj[:, :2]).max() <= 0.02
    assert len(grid.occupied_points()) > 100


def test_a_window_bounds_what_is_kept_and_keeps_the_accuracy(recording):
    _, full = _run(recording, {"loops": {"enabled": False}})
    mapper, windowed = _run(recording, {"loops": {"enabled": False}, "window": 30})
    frames = len(recording[2])
    assert len(windowed) == frames and frames > 80
    assert len(mapper.graph) <= 30 + 30 // 4 and len(mapper._scans) == len(mapper.graph)
    assert _ate(recording, windowed) < _ate(recording, full) + 0.02
    grid = mapper.occupancy()  # the frozen frames' grid plus the window, rebuilt
    assert len(grid.occupied_points()) > 100 and not mapper._to_freeze
    # a loop to a frozen frame pulls the current pose towards where that frame was left
    truth = recording[1].poses
    first, last = 5, frames - 1
    assert first < mapper._first
    rel = se2.between(
        mapper.pose_of(first),
        se2.compose(mapper.pose_of(first), se2.between(truth[first], truth[last])),
    )
    assert mapper.add_loop(first, last, rel, REGISTRATION_COV)
    wrong = se2.compose(rel, np.array([1.2, -0.8, 0.6]))
    assert not mapper.add_loop(first, last, wrong, REGISTRATION_COV)


def test_rows_keep_fixed_shape_rows_compactly():
    rows = Rows(3, 3)
    for k in range(4):
        rows.append(np.eye(3) * k)
    assert len(rows) == 4 and np.asarray(rows).shape == (4, 3, 3)
    assert np.array_equal(rows[-1], np.eye(3) * 3) and np.array_equal(rows[1], np.eye(3))
    with pytest.raises(IndexError, match="row 4 of 4"):
        rows[4]


def test_registrations_keep_every_scan_to_map_match_with_its_gate(recording):
    rec, truth, frames = recording
    front = OracleFrontEnd(truth, rec.ring, seed=2)
    mapper = Mapper(rec.ring, build(MapperConfig, {"loops": {"enabled": False}}))
    mapper.registrations = []
    for f in frames:
        mapper.step(front.step(f))
    regs = mapper.registrations
    c = mapper.counters
    assert len(regs) == c.scan_to_map_added + c.scan_to_map_gated > 0
    assert sum(taken for *_, taken in regs) == c.scan_to_map_added
    # oracle scans: each match's step is within a few cm of the true step
    k, measured, cov, _ = regs[len(regs) // 2]
    true = se2.between(truth.poses[k - 1], truth.poses[k])
    assert np.linalg.norm(se2.log(se2.between(true, measured))[:2]) < 0.05
    assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)


@pytest.mark.parametrize("skip", [0, 2])
def test_a_frame_is_not_registered_against_the_newest_scans(recording, skip):
    rec, truth, frames = recording
    front = OracleFrontEnd(truth, rec.ring, seed=2)
    cfg = {"loops": {"enabled": False}, "scan_to_map": {"skip_recent": skip}}
    mapper = Mapper(rec.ring, build(MapperConfig, cfg))
    in_map: list[int] = []  # frames whose points the local map took, in order
    add, register = mapper.local_map.add, mapper.matcher.register

    def spy_add(pose, pts):
        in_map.append(next(i for i, p in enumerate(mapper._points) if p is pts))
        add(pose, pts)

    def spy_register(pts, w, local_map, guess):
        seen.append((len(mapper._points) - 1, list(in_map)))
        return register(pts, w, local_map, guess)

    seen: list[tuple[int, list[int]]] = []
    mapper.local_map.add, mapper.matcher.register = spy_add, spy_register
    for f in frames[:12]:
        mapper.step(front.step(f))
    # frame k meets the scans of frames 0 .. k-1-skip, each once
    assert [k for k, _ in seen] == list(range(3, 12))
    assert all(ids == list(range(k - skip)) for k, ids in seen)
    # after a loop the local map is rebuilt from the same frames: all but the newest `skip`
    in_map.clear()
    mapper.add_loop(2, 10, se2.between(truth.poses[2], truth.poses[10]), np.eye(3) * 1e-4)
    assert in_map == list(range(12 - skip))
