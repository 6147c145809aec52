"""Robot trajectories: limits, clearance, strafing and rotation in place, no getting stuck, pose lists."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from egst_graph import se2
from egst_graph.config import RobotConfig
from egst_graph.sim.robot import random_trajectory, trajectory_from_poses
from egst_graph.sim.world import World, point_segment_distance, polygon_segments
from egst_graph.sim.worlds import make_world

HOSPITAL = (
    Path(__file__).resolve().parents[1].parent
    / "shared"
    / "data"
    / "floorplans"
    / "hospital_section.png"
)
TOL = 1e-6


def _kinematics(stamps: np.ndarray, poses: np.ndarray):
    """Finite-difference speed, acceleration, yaw rate, yaw acceleration and heading/velocity offset."""
    dt = np.diff(stamps)
    v = np.diff(poses[:, :2], axis=0) / dt[:, None]
    w = se2.wrap(np.diff(poses[:, 2])) / dt
    accel = np.linalg.norm(np.diff(v, axis=0), axis=1) / dt[1:]
    yaw_accel = np.abs(np.diff(w)) / dt[1:]
    heading = se2.wrap(poses[:-1, 2] + 0.5 * se2.wrap(np.diff(poses[:, 2])))
    offset = np.abs(se2.wrap(np.arctan2(v[:, 1], v[:, 0]) - heading))
    return np.linalg.norm(v, axis=1), accel, np.abs(w), yaw_accel, offset


@pytest.mark.parametrize(
    "cfg",
    [
        RobotConfig(),
        RobotConfig(
            max_speed=1.2,
            max_accel=2.0,
            max_yaw_rate=2.5,
            max_yaw_accel=6.0,
            radius=0.2,
            clearance=0.1,
        ),
    ],
)
def test_limits_and_clearance_hold(cfg):
    world = make_world("series-2", 3)
    traj = random_trajectory(world, cfg, 60.0, np.random.default_rng(3))
    assert (
        np.allclose(np.diff(traj.stamps), 0.01)
        and traj.stamps[0] == 0.0
        and np.isclose(traj.stamps[-1], 60.0)
    )
    speed, accel, yaw_rate, yaw_accel, _ = _kinematics(traj.stamps, traj.poses)
    assert speed.max() <= cfg.max_speed + TOL and accel.max() <= cfg.max_accel + TOL
    assert yaw_rate.max() <= cfg.max_yaw_rate + TOL and yaw_accel.max() <= cfg.max_yaw_accel + TOL
    assert speed.max() >= 0.9 * cfg.max_speed  # the limits are used, not just respected
    clearance = point_segment_distance(traj.poses[:, :2], world.segments).min()
    assert clearance >= cfg.radius + cfg.clearance - TOL
    assert np.linalg.norm(traj.poses[0, :2] - world.free_point) < TOL


def test_mixes_translation_strafing_and_rotation_in_place():
    traj = random_trajectory(make_world("l-room", 1), RobotConfig(), 60.0, np.random.default_rng(1))
    speed, _, yaw_rate, _, offset = _kinematics(traj.stamps, traj.poses)
    moving = speed > 0.05
    forward = moving & ((offset < np.radians(10)) | (offset > np.radians(170)))
    strafing = moving & (offset > np.radians(30)) & (offset < np.radians(150))
    spinning = (speed < 1e-3) & (yaw_rate > 0.2)
    assert forward.mean() > 0.1 and strafing.mean() > 0.1 and spinning.mean() > 0.05
    assert (
        np.ptp(traj.poses[:, 0]) > 3.0 or np.ptp(traj.poses[:, 1]) > 3.0
    )  # it gets around the room


def test_deterministic_per_rng_seed():
    world = make_world("clutter", 2)
    a = random_trajectory(world, RobotConfig(), 20.0, np.random.default_rng(7))
    b = random_trajectory(world, RobotConfig(), 20.0, np.random.default_rng(7))
    c = random_trajectory(world, RobotConfig(), 20.0, np.random.default_rng(8))
    assert np.array_equal(a.poses, b.poses) and not np.allclose(a.poses, c.poses)


def test_it_stands_still_at_the_start_then_drives_the_same_path():
    """The start-up standstill holds the first pose exactly, moves nothing after it in space:
    the path from then on is the one without it, ``startup_still_s`` later."""
    world = make_world("l-room", 3)
    still = random_trajectory(world, RobotConfig(), 30.0, np.random.default_rng(4))
    moving = random_trajectory(
        world, RobotConfig(startup_still_s=0.0), 25.0, np.random.default_rng(4)
    )
    held = still.stamps <= 5.0
    assert np.array_equal(still.poses[held], np.tile(still.poses[0], (held.sum(), 1)))
    assert np.abs(still.poses[~held][:50] - still.poses[0]).max() > 1e-3  # then it moves
    assert np.allclose(still.poses[500:], moving.poses, atol=1e-9)  # 5 s at 100 Hz later


def test_a_closet_does_not_hang_the_robot_it_turns_in_place():
    closet = World(
        "closet",
        polygon_segments(np.array([[0, 0], [1.0, 0], [1.0, 1.0], [0, 1.0]])),
        np.zeros(4),
        free_point=np.array([0.5, 0.5]),
    )
    traj = random_trajectory(closet, RobotConfig(), 10.0, np.random.default_rng(0))
    assert np.isclose(traj.stamps[-1], 10.0)
    assert (
        np.abs(traj.poses[:, :2] - 0.5).max() <= 0.05 + TOL
    )  # clearance 0.45 leaves it 5 cm of play
    assert np.ptp(np.unwrap(traj.poses[:, 2])) > 0.5


def test_start_too_close_to_a_wall_is_a_clear_error():
    room = World(
        "room",
        polygon_segments(np.array([[0, 0], [4.0, 0], [4.0, 4.0], [0, 4.0]])),
        np.zeros(4),
        free_point=np.array([0.2, 2.0]),
    )
    with pytest.raises(
        ValueError, match=r"start point \[0.2, 2.0\] is 0.20 m from a wall, the robot needs 0.45 m"
    ):
        random_trajectory(room, RobotConfig(), 5.0, np.random.default_rng(0))


def test_doorway_robot_goes_through_the_door():
    world = make_world("doorway", 0)
    vertical = np.isclose(world.segments[:, 0], world.segments[:, 2])
    xs = np.unique(np.round(world.segments[vertical, 0], 6))
    partition = xs[(xs > world.bounds[0] + 1e-6) & (xs < world.bounds[2] - 1e-6)].mean()
    traj = random_trajectory(world, RobotConfig(), 180.0, np.random.default_rng(0))
    x = traj.poses[:, 0]
    assert (x < partition - 0.5).any() and (x > partition + 0.5).any()


@pytest.mark.skipif(
    not HOSPITAL.is_file(), reason=f"real floor plans not available ({HOSPITAL} absent)"
)
def test_travels_through_a_big_floor_plan():
    world = make_world(f"floorplan:{HOSPITAL}:40x18", 1)
    cfg = RobotConfig()
    traj = random_trajectory(world, cfg, 120.0, np.random.default_rng(1))
    speed = _kinematics(traj.stamps, traj.poses)[0]
    assert speed.sum() * 0.01 > 20.0  # metres driven in two minutes
    assert (
        point_segment_distance(traj.poses[::5, :2], world.segments).min()
        >= cfg.radius + cfg.clearance - TOL
    )


def test_trajectory_from_poses_resamples_linearly_and_the_short_way_round():
    times = np.array([0.0, 1.0, 2.0])
    poses = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, -3.0], [1.0, 2.0, -3.0]])  # yaw crosses +-pi
    traj = trajectory_from_poses(times, poses, rate_hz=10.0)
    assert len(traj.stamps) == 21 and np.allclose(traj.stamps, np.arange(21) / 10.0)
    assert np.allclose(traj.poses[5, :2], [0.5, 0.0]) and np.allclose(
        traj.poses[15, :2], [1.0, 1.0]
    )
    mid_yaw = traj.poses[5, 2]
    assert abs(abs(mid_yaw) - np.pi) < 1e-9  # through pi, not through 0


def test_trajectory_from_poses_rejects_bad_input():
    with pytest.raises(ValueError, match=r"times must increase: t\[2\] = 1.0 after t\[1\] = 1.0"):
        trajectory_from_poses(np.array([0.0, 1.0, 1.0]), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
        trajectory_from_poses(np.array([0.0, 1.0, 2.0]), np.zeros((3, 2)))
    bad = np.zeros((3, 3))
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="NaN/inf at pose 1"):
        trajectory_from_poses(np.array([0.0, 1.0, 2.0]), bad)
    with pytest.raises(ValueError, match="at least 2"):
        trajectory_from_poses(np.array([0.0]), np.zeros((1, 3)))
