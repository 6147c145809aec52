import numpy as np
import pytest

from egst_graph.config import MotionLimits
from egst_graph.frames import (
    FrontendStep,
    RingGeometry,
    UltrasonicFrame,
    _all_kept,
    _clearly_positive_definite,
    _positive_definite,
    check_step,
    checked_frame,
    classify_ranges,
    has_return,
    polar_points,
    scan_angles,
)


def test_polar_points_keep_only_beams_with_a_return():
    ranges = np.array([1.0, np.inf, -np.inf, np.nan, 0.0, 6.0, 2.0, 3.0])
    angles = scan_angles(len(ranges))
    assert has_return(ranges, max_range=5.0).tolist() == [
        True,
        False,
        False,
        False,
        False,
        False,
        True,
        True,
    ]
    pts = polar_points(ranges, angles, has_return(ranges, 5.0))
    assert pts.shape == (3, 2)
    assert np.allclose(np.hypot(pts[:, 0], pts[:, 1]), [1.0, 2.0, 3.0])
    assert np.allclose(pts[0], [-1.0, 0.0])  # beam 0 looks backwards (yaw = -pi)
    assert len(polar_points(ranges, angles)) == 4  # default: any return, no range limit


# ---------------------------------------------------------------------------------------------
# check_step's covariance rule: finite, and eigvalsh of the symmetric part > 0. A scalar LDL^T
# with a margin skips eigvalsh only where both must agree; everything else asks eigvalsh.


def _eigvalsh_rule(cov: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(cov)) and np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() > 0)


def _covariance_replaced(cov: np.ndarray) -> bool:
    frame = UltrasonicFrame(1, 0.1, np.full(12, 2.0), np.full(12, 0.1))
    step = FrontendStep(frame, np.full(720, 3.0), np.full(720, 0.9), np.zeros(3), cov)
    out = check_step(step, 0.1, MotionLimits())
    return any("positive definite" in e for e in out.events)


@pytest.mark.parametrize(
    "cov, clear, pd",
    [
        (np.eye(3) * 1e-4, True, True),
        (np.diag([1.0, 1.0, 1e-8]), True, True),  # 1e-8 > 1e-9 x trace
        (np.diag([1.0, 1.0, 1e-12]), False, True),  # positive, inside the margin: eigvalsh says
        (np.diag([1.0, 1.0, 0.0]), False, False),
        (np.diag([1.0, -1e-12, 1.0]), False, False),
        # not symmetric: its symmetric part, 1e-4 I, decides
        (np.array([[1e-4, 1.0, 0.0], [-1.0, 1e-4, 0.0], [0.0, 0.0, 1e-4]]), True, True),
        # off-diagonal squares overflow: no error, eigvalsh decides
        (np.array([[1e300, 1e160, 0.0], [1e160, 1e300, 0.0], [0.0, 0.0, 1e300]]), False, True),
        (np.array([[1.0, np.nan, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), False, False),
        (np.diag([np.inf, 1.0, 1.0]), False, False),
    ],
)
def test_the_covariance_rule_has_known_answers(cov, clear, pd):
    assert _clearly_positive_definite((0.5 * (cov + cov.T)).tolist()) is clear
    assert _positive_definite(cov) is pd and _eigvalsh_rule(cov) is pd
    assert _covariance_replaced(cov) is not pd


@pytest.mark.parametrize(
    "cov",
    [
        # singular, eigenvalue 0 read in round-off: with this numpy, eigvalsh says 5e-18 for the
        # first (positive definite) and numpy's Cholesky fails; -5e-16 for the second, where
        # the Cholesky succeeds
        np.array([[0.18, -0.09, -0.09], [-0.09, 0.05, 0.05], [-0.09, 0.05, 0.05]]),
        np.array([[1.377, -0.411, 1.562], [-0.411, 0.123, -0.466], [1.562, -0.466, 1.772]]),
    ],
)
def test_where_a_cholesky_and_eigvalsh_may_disagree_eigvalsh_decides(cov):
    assert not _clearly_positive_definite((0.5 * (cov + cov.T)).tolist())  # rank 2: no margin
    assert _positive_definite(cov) is _eigvalsh_rule(cov)
    assert _covariance_replaced(cov) is not _eigvalsh_rule(cov)


def test_the_covariance_rule_is_eigvalsh_s_on_near_singular_and_broken_matrices():
    rng = np.random.default_rng(3)
    fast = 0
    for i in range(3000):
        v = rng.normal(size=(3, 3)) * 10.0 ** rng.uniform(-8, 4)
        small = [1e-6, 1e-9, 1e-12, 1e-16, 0.0, -1e-14][i % 6]
        cov = [v @ v.T, v, v @ np.diag([1.0, 1.0, small]) @ v.T, np.round(v @ v.T, 2)][i % 4]
        if i % 9 == 0:
            cov[rng.integers(3), rng.integers(3)] = [np.nan, np.inf, -np.inf][i % 3]
        fast += _clearly_positive_definite((0.5 * (cov + cov.T)).tolist())
        assert _positive_definite(cov) is _eigvalsh_rule(cov), cov
    assert 500 < fast < 2500  # both paths were taken


# ---------------------------------------------------------------------------------------------
# checked_frame: a frame whose readings classify_ranges would all keep comes back as it is


RING = RingGeometry(np.zeros((12, 3)), 0.5, 0.2, 5.0, tuple(f"us_{i:02d}" for i in range(12)))


@pytest.mark.parametrize(
    "reading, kept",
    [
        (0.2, True),  # min_range
        (5.0, True),  # max_range
        (np.nextafter(0.2, 0.0), False),  # too close
        (np.nextafter(5.0, 6.0), False),  # no echo
        (10.0, False),
        (np.nextafter(10.0, 11.0), False),  # invalid
        (0.0, False),
        (-0.0, False),
        (-1.0, False),
        (np.inf, True),
        (-np.inf, True),
        (np.nan, True),
    ],
)
def test_a_frame_is_kept_exactly_when_classify_ranges_keeps_every_reading(reading, kept):
    ranges = np.full(12, 2.0)
    ranges[5] = reading
    frame = UltrasonicFrame(3, 1.0, ranges, np.full(12, 0.9))
    assert _all_kept(ranges, RING.min_range, RING.max_range) is kept
    assert bool((classify_ranges(ranges, RING.min_range, RING.max_range)[1] == 0).all()) is kept
    out, events = checked_frame(frame, RING)
    assert (out is frame and events == []) is kept
    if not kept:
        assert len(events) == 1 and "us_05 x1" in events[0]
