"""LiDAR baseline on synthetic scans of a known room: it must recover the motion."""

import errno
import json

import numpy as np
import pytest

from backend.occupancy import OccupancyGrid
from backend.pose_graph import PoseGraph, chi2_ppf
from egst_graph import se2
from egst_graph.io.outputs import OutputError, read_tum
from egst_graph.signals import Stop
from egst_graph.sim.raycast import cast
from egst_graph.sim.world import circle_segments, polygon_segments
from eval.baselines import lidar as lidar_baseline
from eval.baselines.lidar import BaselineConfig
from eval.metrics import trajectory_errors


def _room() -> np.ndarray:
    walls = polygon_segments(np.array([[0, 0], [8, 0], [8, 5], [3, 5], [3, 6], [0, 6]], float))
    box = polygon_segments(np.array([[5.0, 1.5], [6.0, 1.5], [6.0, 2.2], [5.0, 2.2]]))
    return np.vstack([walls, box, circle_segments((2.0, 4.0), 0.3, 12)])


def _scans(
    poses: np.ndarray,
    segments: np.ndarray,
    n_beams: int = 360,
    noise: float = 0.005,
    fov: float = 2 * np.pi,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    angles = -fov / 2 + np.arange(n_beams) * fov / n_beams
    world = poses[:, None, 2] + angles[None]
    origins = np.repeat(poses[:, :2], n_beams, axis=0)
    d = cast(origins, world.ravel(), segments, 12.0).distance.reshape(len(poses), n_beams)
    return d + rng.normal(0, noise, d.shape), angles


def _path(n: int) -> np.ndarray:
    t = np.linspace(0, 1, n)
    return np.column_stack([1.2 + 5.0 * t, 1.0 + 2.5 * t**2, 0.2 + 1.2 * t])  # drive and turn


def test_recovers_the_motion_of_a_synthetic_sequence():
    truth = _path(30)
    ranges, angles = _scans(truth, _room())
    result = lidar_baseline.run_baseline(np.arange(30.0), ranges, angles)
    # The estimate starts at the origin: compare motion, not the frame.
    expected = se2.between(truth[0], truth)
    np.testing.assert_allclose(result.poses[-1, :2], expected[-1, :2], atol=0.05)
    assert abs(se2.wrap(result.poses[-1, 2] - expected[-1, 2])) < np.radians(1.0)
    e = trajectory_errors(np.arange(30.0), result.poses, np.arange(30.0), truth)
    assert e.ate_rmse < 0.03
    assert result.grid.occupied_points().shape[0] > 100
    assert result.frame_ms.shape == (30,)


def test_front_laser_with_large_jumps_and_mount():
    # A CARMEN-like 180 deg laser, 0.3 m / 10 deg between scans, mounted 0.1 m ahead of base_link.
    truth = _path(16)
    mount = np.array([0.1, 0.0, 0.0])
    ranges, angles = _scans(se2.compose(truth, mount), _room(), n_beams=180, fov=np.pi)
    result = lidar_baseline.run_baseline(np.arange(16.0), ranges, angles, mount=mount)
    e = trajectory_errors(np.arange(16.0), result.poses, np.arange(16.0), truth)
    assert e.ate_rmse < 0.05


def test_loop_closure_matches_the_return_against_old_submaps():
    # Out and back along the same path: the return is matched against the first submaps.
    out = _path(12)
    poses = np.vstack([out, out[::-1][1:]])
    ranges, angles = _scans(poses, _room(), n_beams=180, seed=1)
    cfg = lidar_baseline.BaselineConfig(submap_scans=4, loop_every=2)
    result = lidar_baseline.run_baseline(np.arange(len(poses), dtype=float), ranges, angles, cfg)
    assert len(result.loops) > 0
    assert all(loop.fitness >= cfg.loop_fitness for loop in result.loops)
    e = trajectory_errors(
        np.arange(len(poses), dtype=float), result.poses, np.arange(len(poses), dtype=float), poses
    )
    assert e.ate_rmse < 0.05


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="do not fit"):
        lidar_baseline.run_baseline(np.arange(3.0), np.ones((3, 10)), np.zeros(9))


def test_correlative_search_finds_a_known_offset():
    rng = np.random.default_rng(3)
    target = rng.uniform(-5, 5, (400, 2))
    true = np.array([0.3, -0.2, np.radians(8.0)])
    points = se2.transform_points(
        se2.inverse(true), target[:200]
    )  # the same points, seen from `true`
    pose, score = lidar_baseline.Matcher(target).match(points, np.zeros(3), 0.5, np.radians(15))
    np.testing.assert_allclose(pose[:2], true[:2], atol=0.03)
    assert abs(pose[2] - true[2]) < np.radians(0.5)
    assert score > 0.9


def test_a_loop_in_a_periodic_corridor_is_ambiguous_and_a_unique_one_is_not():
    # Two walls with a pillar every 2 m: the scan fits one period either way nearly as well.
    x = np.arange(-12.0, 12.0, 0.05)
    walls = np.vstack([np.column_stack([x, np.full_like(x, s)]) for s in (-1.5, 1.5)])
    pillars = np.array([[px, 1.3] for px in np.arange(-12.0, 12.0, 2.0)])
    corridor = np.vstack([walls, pillars])
    cfg = BaselineConfig()
    seen = corridor[np.abs(corridor[:, 0]) < 4.0]  # the scan sees 8 m of the 24 m submap
    peaks = lidar_baseline.Matcher(corridor).match_all(seen, np.zeros(3), 5.0, np.radians(10))
    # Any place along it fits (the best here is 4 m off): the loop must be refused.
    assert lidar_baseline._ambiguous(peaks, cfg)
    rng = np.random.default_rng(4)
    room = rng.uniform(-5, 5, (400, 2))
    peaks = lidar_baseline.Matcher(room).match_all(room[:200], np.zeros(3), 5.0, np.radians(10))
    np.testing.assert_allclose(peaks[0][2], 0.0, atol=0.03)
    assert not lidar_baseline._ambiguous(peaks, cfg)


def test_a_stopped_run_keeps_its_scans_and_a_failing_output_loses_nothing_else(tmp_path):
    truth = _path(20)
    ranges, angles = _scans(truth, _room())
    stop = Stop()

    def progress(k, n):
        if k == 8:
            stop.request("SIGINT")

    out = tmp_path / "run"
    result, run = lidar_baseline.run_into(
        out,
        np.arange(20.0),
        ranges,
        angles,
        BaselineConfig(),
        None,
        {"source": "t"},
        progress,
        stop,
    )
    assert len(result.stamps) == len(result.poses) == 8
    saved = json.loads((out / "run.json").read_text())
    assert saved == json.loads(json.dumps(run))  # what it returns is what it wrote
    assert saved["status"] == "interrupted" and saved["reason"] == "SIGINT"
    assert saved["scans"] == 8 == len(read_tum(out / "trajectory.tum")[0])
    assert saved["source"] == "t" and saved["timings"]["scan"]["frames"] == 8

    # the map picture fails: the trajectory, the map and run.json are still written
    def broken(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    again = tmp_path / "again"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(OccupancyGrid, "save_png", broken)
        with pytest.raises(OutputError, match=f"^{again}: could not write map.png"):
            lidar_baseline.save_result(result, again)
    saved = json.loads((again / "run.json").read_text())
    assert saved["status"] == "failed" and "No space left" in saved["reason"]
    assert saved["outputs"] == ["trajectory.tum", "map.pgm", "map.yaml", "run.json"]
    assert len(read_tum(again / "trajectory.tum")[0]) == 8


def test_a_failing_run_says_so_in_run_json(tmp_path):
    with pytest.raises(ValueError, match="do not fit"):
        lidar_baseline.run_into(
            tmp_path, np.arange(3.0), np.ones((3, 10)), np.zeros(9), BaselineConfig(), None, {}
        )
    saved = json.loads((tmp_path / "run.json").read_text())
    assert saved["status"] == "failed" and saved["reason"].startswith("ValueError: scans (3, 10)")


def _corridor_run(odometry: str, seed: int = 4):
    """A featureless corridor (walls at y = +-1, 60 m long, the ends out of range): scans fix y and
    yaw, never x. The robot's speed changes (stops, then 0.6 m per scan), so the last motion again
    is wrong; its odometry has a 2 % scale error."""
    walls = np.array([[-30.0, -1.0, 30.0, -1.0], [-30.0, 1.0, 30.0, 1.0]])
    steps = np.array([0.3] * 5 + [0.0] * 4 + [0.6] * 8 + [0.1] * 5)
    truth = np.column_stack([np.concatenate([[0.0], np.cumsum(steps)]), np.zeros(23), np.zeros(23)])
    ranges, angles = _scans(truth, walls, n_beams=180, fov=np.pi, seed=seed)
    odom = truth * [1.02, 1.0, 1.0]
    cfg = BaselineConfig(odometry=odometry)
    stamps = np.arange(len(truth), dtype=float)
    result = lidar_baseline.run_baseline(
        stamps, ranges, angles, cfg, odometry=(odom, np.ones(len(truth) - 1, bool))
    )
    return result, truth


def test_odometry_prior_fixes_the_motion_a_corridor_cannot():
    with_odom, truth = _corridor_run("auto")
    scans_only, _ = _corridor_run("none")
    # Along the corridor only the odometry knows the 6.8 m (it says 6.94); scan-to-map, whose
    # visible stretch ends 12 m ahead, gets 4.95 m, but its factors are loose along the walls
    # (match_covariance), so the odometry factors carry it (measured: 6.86 m). Scans alone: 0 m.
    # Its matches score under odometry_min_score (0.70), but its scans are degenerate, so no wide
    # retry (without that guard the retries jump back along the walls: measured 1.04 m off).
    assert abs(with_odom.poses[-1, 0] - truth[-1, 0]) < 0.4
    assert abs(scans_only.poses[-1, 0] - truth[-1, 0]) > 5.0
    np.testing.assert_allclose(with_odom.poses[:, 1], 0.0, atol=0.05)  # y: the walls fix it


def test_odometry_intervals_not_measured_fall_back_to_scans():
    truth = _path(16)
    ranges, angles = _scans(truth, _room(), n_beams=180, fov=np.pi)
    covered = np.ones(15, bool)
    covered[5] = False  # this interval's odometry is garbage, and marked as not measured
    odom = truth.copy()
    odom[6:, 0] += 3.0
    result = lidar_baseline.run_baseline(np.arange(16.0), ranges, angles, odometry=(odom, covered))
    e = trajectory_errors(np.arange(16.0), result.poses, np.arange(16.0), truth)
    assert e.ate_rmse < 0.05
    with pytest.raises(ValueError, match="odometry poses"):
        lidar_baseline.run_baseline(np.arange(16.0), ranges, angles, odometry=(odom[:5], covered))


def test_odometry_at_scans_of_a_recording():
    from egst_graph.frames import OdomStream

    t = np.arange(0.0, 2.01, 0.02)
    poses = np.column_stack([0.5 * t, np.zeros_like(t), 0.1 * t])
    z = np.zeros((len(t), 3, 3))
    odom = OdomStream(t, poses, np.zeros_like(poses), z, z)
    at, covered = lidar_baseline.odometry_at(odom, np.array([0.5, 1.25, 2.5]))
    np.testing.assert_allclose(at[:2], [[0.25, 0, 0.05], [0.625, 0, 0.125]], atol=1e-9)
    assert covered.tolist() == [True, False]  # 2.5 s is past the odometry's end


def _reversing_run(**cfg):
    """Forward 0.3 m per scan, then back the same way; the odometry, like Freiburg 079's, reports
    the reverse steps as forward ones (0.6 m off each, beyond the 0.5 m search window). In this
    small clean room the wrong pose still scores 0.60 (the right ones 0.79-0.98), as on Freiburg
    079, where the wrong ones score 0.26-0.69."""
    steps = np.array([0.3] * 8 + [-0.3] * 6)
    x = 1.5 + np.concatenate([[0.0], np.cumsum(steps)])
    truth = np.column_stack([x, np.full(len(x), 2.8), np.zeros(len(x))])
    odom = np.column_stack([np.concatenate([[0.0], np.cumsum(np.abs(steps))]), 0 * x, 0 * x])
    ranges, angles = _scans(truth, _room(), n_beams=180, fov=np.pi)
    stamps = np.arange(len(x), dtype=float)
    result = lidar_baseline.run_baseline(
        stamps, ranges, angles, BaselineConfig(**cfg), odometry=(odom, np.ones(len(x) - 1, bool))
    )
    return trajectory_errors(stamps, result.poses, stamps, truth).ate_rmse


def test_a_poor_match_retries_without_the_odometry_and_the_graph_discounts_it():
    # The poor score at the odometry's prediction sends the match to the wide window, and the
    # Cauchy kernel keeps the odometry factors' 0.6 m errors from pulling the graph.
    assert _reversing_run() < 0.03
    assert _reversing_run(odometry_min_score=0.0) > 0.3  # no retry: the match follows the odometry
    # the old threshold, 0.50: the wrong pose's 0.60 passes and the match follows the odometry
    assert _reversing_run(odometry_min_score=0.5) > 0.3
    assert _reversing_run(odometry_cauchy=100.0) > 0.05  # nearly Gaussian: the graph is pulled


def test_scan_to_map_factors_are_loose_where_the_scan_cannot_see():
    cfg = BaselineConfig()
    sxy, syaw = cfg.odom_sigmas
    a = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    ring = 3.0 * np.column_stack([np.cos(a), np.sin(a)])  # normals evenly all ways: information I/2
    np.testing.assert_allclose(
        lidar_baseline.match_covariance(ring, cfg),
        np.diag([sxy**2, sxy**2, syaw**2]),
        rtol=1e-9,  # each direction has about half of the normals, above the degenerate share
        atol=1e-15,
    )
    x = np.linspace(-5, 5, 200)
    corridor = np.vstack([np.column_stack([x, -np.ones(200)]), np.column_stack([x, np.ones(200)])])
    cov = lidar_baseline.match_covariance(corridor, cfg)
    # no normal along the walls: the cap, 50 sigma^2; across them all of the information
    np.testing.assert_allclose(np.diag(cov), [50 * sxy**2, sxy**2, syaw**2], rtol=1e-3)


def _pillared_corridor() -> np.ndarray:
    """Walls at y = +-1, 70 m long, with a 0.3 m pillar standing 0.3 m out of each wall every 3 m:
    every 3 m looks the same (the Infinite Corridor's retries took aliases 2.8-4.5 m back)."""
    walls = [np.array([[-30.0, -1.0, 40.0, -1.0], [-30.0, 1.0, 40.0, 1.0]])]
    for x in np.arange(-30.0, 40.0, 3.0):
        for y in (-1.0, 1.0):
            face = y - 0.3 * np.sign(y)
            walls.append(
                polygon_segments(np.array([[x, y], [x + 0.3, y], [x + 0.3, face], [x, face]]))
            )
    return np.vstack(walls)


def _pillared_run(**cfg) -> float:
    """2 m per scan with exact odometry, every match poor enough to retry: the error of the 22 m,
    m. The truth lies outside the wide window (1.5 m around the last pose), its alias a period
    back does not."""
    cfg = {"odometry_min_score": 1.0, **cfg}
    x = 2.0 * np.arange(12) + 0.5
    truth = np.column_stack([x, np.zeros(len(x)), np.zeros(len(x))])
    ranges, angles = _scans(truth, _pillared_corridor(), n_beams=180, fov=np.pi, seed=5)
    stamps = np.arange(len(x), dtype=float)
    result = lidar_baseline.run_baseline(
        stamps, ranges, angles, BaselineConfig(**cfg), odometry=(truth, np.ones(len(x) - 1, bool))
    )
    return float(result.poses[-1, 0] - (x[-1] - x[0]))


def test_no_retry_where_its_window_cannot_hold_the_odometry():
    # 2 m per scan is beyond the wide window's reach: no retry, the odometry's 22 m (measured:
    # 0.03 m short).
    assert abs(_pillared_run()) < 0.2
    # A window reaching 2.5 m holds the truth but takes the aliases a period back, which fit the
    # mapped walls better than the truth at the map's edge (measured: 21.0 m short).
    assert _pillared_run(wide_xy=2.5) < -2.0


def test_loop_candidates_are_measured_to_the_submaps_nearest_scan():
    # A corridor submap: scans 10..30 every 2 m along x (40 m). A revisit at (58, 0.5), beside
    # its last scan (x = 58), is 0.5 m from it, though 20 m from the submap's middle.
    nodes = np.array([[2.0 * (k - 10) + 18.0, 0.0, 0.0] for k in range(40)])
    submap = lidar_baseline.Submap(anchor=10, last=30, points=np.zeros((5, 2)))
    assert lidar_baseline.submap_distance(nodes, submap, np.array([58.0, 0.5])) == pytest.approx(
        0.5
    )
    # scans outside the submap (31.., at x >= 60) do not count
    assert lidar_baseline.submap_distance(nodes, submap, np.array([62.0, 0.0])) == pytest.approx(
        4.0
    )


@pytest.mark.parametrize(
    "disagreement_deg, count, agree, expected",
    [
        (2.0, 20, 0.5, 0.25),  # the odometry's heading errs by 2 deg a scan: a quarter of the pull
        (0.2, 20, 0.5, 1.0),  # it agrees with the scans: the whole pull
        (2.0, 4, 0.5, 1.0),  # too few matches to tell yet
        (2.0, 20, None, 1.0),  # the fixed pull
    ],
)
def test_the_yaw_pull_follows_the_odometrys_heading_agreement(
    disagreement_deg, count, agree, expected
):
    cfg = BaselineConfig(yaw_agreement_deg=agree, odometry_prior_weights=(1.0, 0.8))
    odo = lidar_baseline.ScanToMapOdometry(cfg)
    odo.yaw_disagreement.extend([np.radians(disagreement_deg)] * count)
    xy, yaw = odo._odometry_weights()
    assert xy == 1.0 and yaw == pytest.approx(0.8 * expected)


def test_the_heading_agreement_is_taken_over_the_last_matches_only():
    cfg = BaselineConfig(yaw_agreement_scans=10)
    odo = lidar_baseline.ScanToMapOdometry(cfg)
    odo.yaw_disagreement.extend([np.radians(5.0)] * 30 + [np.radians(0.1)] * 10)
    assert odo._odometry_weights()[1] == pytest.approx(cfg.odometry_prior_weights[1])


def test_a_loop_is_measured_against_both_poses_marginals():
    graph = PoseGraph(incremental=True)
    graph.add_pose(0, np.zeros(3))
    graph.add_prior(0, np.zeros(3), np.diag([0.01, 0.01, 1e-8]))
    graph.add_pose(1, np.array([2.0, 0.0, 0.0]))
    graph.add_between(0, 1, np.array([2.0, 0.0, 0.0]), np.diag([0.04, 0.04, 1e-8]))
    graph.update()
    loop_cov = np.diag([0.01, 0.01, 1e-4])
    # 0.3 m along x against x variances 0.01 (pose 0) + 0.05 (pose 1) + 0.01 (the loop)
    m2 = lidar_baseline.loop_disagreement(graph, 0, 1, np.array([2.3, 0.0, 0.0]), loop_cov)
    assert m2 == pytest.approx(0.09 / 0.07, rel=1e-3)
    # a loop 4.9 m off, as the Infinite Corridor's aliases were, is far beyond the 99 % gate (11.3)
    far = lidar_baseline.loop_disagreement(graph, 0, 1, np.array([6.9, 0.0, 0.0]), loop_cov)
    assert far > chi2_ppf(BaselineConfig().loop_gate, 3) > m2
