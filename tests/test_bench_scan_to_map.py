"""eval.bench.scan_to_map's statistics on registrations with known answers."""

from types import SimpleNamespace

import numpy as np
import pytest

from egst_graph import se2
from eval.bench.scan_to_map import summary


def test_summary_measures_a_match_that_falls_short_and_its_nees():
    # The robot drives 0.1 m forward a frame; the odometry is exact, the matches see 0.08 m and
    # claim 1 cm / 1 cm / 0.01 rad: forward ratio 0.8, x error 2 cm = 2 sigma (NEES 4), y and yaw 0.
    truth = np.array([[0.1 * k, 0.0, 0.0] for k in range(5)])
    cov = np.diag([1e-4, 1e-4, 1e-4])
    regs = [(k, np.array([0.08, 0.0, 0.0]), cov, k % 2 == 0) for k in range(1, 5)]
    mapper = SimpleNamespace(registrations=regs, odom=truth.copy())
    s = summary(mapper, truth)
    assert s["matches"] == 4 and s["accepted"] == pytest.approx(0.5) and s["moving"] == 4
    assert s["forward_match"] == pytest.approx(0.8) and s["forward_odom"] == pytest.approx(1.0)
    assert s["err_match_mm"] == pytest.approx(20.0) and s["err_odom_mm"] == pytest.approx(0.0)
    assert s["nees_x"] == pytest.approx(4.0) and s["nees_y"] == pytest.approx(0.0, abs=1e-12)
    assert s["nees_yaw"] == pytest.approx(0.0, abs=1e-12)


def test_summary_counts_only_moving_frames_in_the_forward_ratio():
    # Frame 2 stands still (its match says 5 cm forward): the ratio is over the moving frame only.
    truth = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.2, 0.0, 0.0]])
    cov = np.eye(3)
    regs = [(1, np.array([0.1, 0.0, 0.0]), cov, True), (2, np.array([0.05, 0.0, 0.0]), cov, True)]
    s = summary(SimpleNamespace(registrations=regs, odom=truth.copy()), truth)
    assert s["moving"] == 1 and s["forward_match"] == pytest.approx(0.5)


def test_summary_of_a_turning_robot_uses_the_body_frame():
    # A 90 deg turn between frames: the true step is (0.1, 0, pi/2) in the robot's frame.
    start = np.zeros(3)
    step = np.array([0.1, 0.0, np.pi / 2])
    truth = np.array([start, se2.compose(start, step)])
    regs = [(1, step.copy(), np.eye(3), True)]
    s = summary(SimpleNamespace(registrations=regs, odom=truth.copy()), truth)
    assert s["forward_match"] == pytest.approx(1.0) and s["err_match_deg"] == pytest.approx(0.0)
