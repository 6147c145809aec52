"""Loop closure: the descriptor finds a revisited place and its yaw; verification rejects a
place that only looks similar."""

import numpy as np

from backend.loop_closure import (
    TARGETS_KEPT,
    LoopCloser,
    LoopConfig,
    descriptor_distance,
    polar_descriptor,
)
from backend.scan_to_map import ScanMatcher, ScanToMapConfig
from egst_graph import se2
from egst_graph.frames import scan_angles
from egst_graph.sim.raycast import cast
from egst_graph.sim.world import polygon_segments

L_ROOM = polygon_segments(np.array([[0, 0], [7, 0], [7, 3], [3, 3], [3, 6], [0, 6]], float))
RECT = polygon_segments(np.array([[0, 0], [7, 0], [7, 6], [0, 6]], float))
SMALL = polygon_segments(np.array([[0, 0], [7, 0], [7, 4.5], [0, 4.5]], float))


def _closer(**loops) -> LoopCloser:
    """A loop closer with the mapper's defaults but ``loops``, a 5 m sensor."""
    return LoopCloser(LoopConfig(**loops), ScanMatcher(ScanToMapConfig()), max_range=5.0)


def _submap(pose, segments, noise=0.01, seed=0):
    """Scan end points in the pose's frame, as the mapper's local submap would hold them."""
    a = scan_angles()
    r = cast(np.broadcast_to(pose[:2], (len(a), 2)), pose[2] + a, segments, 5.0).distance
    ok = np.isfinite(r)
    pts = np.stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])], axis=1)
    return pts + np.random.default_rng(seed).normal(0, noise, pts.shape)


def test_descriptor_shift_gives_the_yaw():
    p = np.array([1.5, 1.5, 0.0])
    a = polar_descriptor(_submap(p, L_ROOM), 10, 60, 5.0)
    b = polar_descriptor(_submap(p + [0, 0, np.radians(42)], L_ROOM), 10, 60, 5.0)  # 7 sectors
    dist, shift = descriptor_distance(b, a)
    assert dist < 0.3
    assert -shift * 6 % 360 == 42  # b's frame is turned by +42 deg: roll by -7 sectors


def test_detects_a_revisit_and_measures_it():
    closer = _closer(min_separation=50)
    first, later = np.array([1.5, 1.5, 0.2]), np.array([1.7, 1.4, 1.1])
    closer.add(0, closer.keyframe(_submap(first, L_ROOM)), first)
    drift = np.array([0.3, -0.25, 0.15])  # the estimate of the later pose has drifted
    poses = {0: first, 100: se2.compose(later, drift)}
    loop = closer.detect(100, closer.keyframe(_submap(later, L_ROOM, seed=1)), poses)
    assert loop is not None and (loop.i, loop.j) == (0, 100)
    true_rel = se2.between(first, later)
    assert np.abs(loop.rel[:2] - true_rel[:2]).max() < 0.03
    assert abs(se2.wrap(loop.rel[2] - true_rel[2])) < np.radians(1)


def test_rejects_a_different_place():
    closer = _closer(min_separation=50)
    p = np.array([1.5, 1.5, 0.0])
    closer.add(0, closer.keyframe(_submap(p, L_ROOM)), p)
    # a smaller room shares the corner at (0, 0), but its wall y = 4.5 is nowhere in the L room
    assert closer.detect(100, closer.keyframe(_submap(p, SMALL, seed=1)), {0: p, 100: p}) is None
    # a 7 x 6 room: every wall it shows is also in the L room, but it lacks the L's inner corner
    # (about a third of the old view): a subset of the old view is not the same place
    assert closer.detect(100, closer.keyframe(_submap(p, RECT, seed=1)), {0: p, 100: p}) is None


def test_recent_and_far_keyframes_are_not_candidates():
    closer = _closer(min_separation=50, search_radius=2.0)
    p = np.array([1.5, 1.5, 0.0])
    closer.add(0, closer.keyframe(_submap(p, L_ROOM)), p)
    assert (
        closer.detect(30, closer.keyframe(_submap(p, L_ROOM)), {0: p, 30: p}) is None
    )  # too recent
    far = p + [3.0, 0, 0]
    assert (
        closer.detect(100, closer.keyframe(_submap(p, L_ROOM)), {0: p, 100: far}) is None
    )  # estimate says far away


def test_frozen_keyframes_are_thinned_by_area_and_capped():
    closer = _closer(min_separation=50)
    sub = _submap(np.array([1.5, 1.5, 0.0]), L_ROOM)
    for k in range(40):  # keyframes every 0.1 m along x, then two far apart
        closer.add(k, closer.keyframe(sub), np.array([0.1 * k, 0.0, 0.0]))
    closer.add(40, closer.keyframe(sub), np.array([10.0, 0.0, 0.0]))
    closer.add(41, closer.keyframe(sub), np.array([20.0, 0.0, 0.0]))
    closer.thin_before(38, spacing=0.5, most=100)
    assert closer._index == [
        0,
        5,
        10,
        15,
        20,
        25,
        30,
        35,
        38,
        39,
        40,
        41,
    ]  # one per 0.5 m; the recent kept
    closer.thin_before(38, spacing=0.5, most=3)
    assert closer._index == [25, 30, 35, 38, 39, 40, 41]


def test_a_kept_target_gives_the_same_loop_as_a_fresh_one():
    """Registration targets are built once per keyframe and reused: verifying twice against the
    same keyframe gives the same loop, bit for bit, and at most TARGETS_KEPT stay built."""
    closer = _closer(min_separation=50)
    first, later = np.array([1.5, 1.5, 0.2]), np.array([1.7, 1.4, 1.1])
    closer.add(0, closer.keyframe(_submap(first, L_ROOM)), first)
    poses = {0: first, 100: se2.compose(later, np.array([0.3, -0.25, 0.15]))}
    submap = _submap(later, L_ROOM, seed=1)
    fresh = closer.detect(100, closer.keyframe(submap), poses)
    target = closer._targets[0]
    kept = closer.detect(100, closer.keyframe(submap), poses)
    assert closer._targets[0] is target
    assert fresh is not None and kept is not None
    assert np.array_equal(fresh.rel, kept.rel) and np.array_equal(fresh.cov, kept.cov)
    for i in range(1, TARGETS_KEPT + 5):
        closer.add(i, closer.keyframe(submap), later)
        closer._target(i)
    assert len(closer._targets) == TARGETS_KEPT and 0 not in closer._targets


def _counting(closer: LoopCloser) -> list[np.ndarray]:
    """The guesses the closer's registrations start from, recorded as they are made."""
    guesses, register = [], closer.matcher.register

    def counted(source, weights, target, guess):
        guesses.append(np.asarray(guess))
        return register(source, weights, target, guess)

    closer.matcher.register = counted
    return guesses


def test_the_descriptor_yaw_is_tried_only_where_it_differs_from_the_estimate():
    first, later = np.array([1.5, 1.5, 0.2]), np.array([1.7, 1.4, 1.1])
    # a heading that drifted 40 deg: the estimate's guess fails, the descriptor's yaw finds it
    closer = _closer(min_separation=50)
    guesses = _counting(closer)
    closer.add(0, closer.keyframe(_submap(first, L_ROOM)), first)
    poses = {0: first, 100: se2.compose(later, np.array([0.0, 0.0, np.radians(40)]))}
    loop = closer.detect(100, closer.keyframe(_submap(later, L_ROOM, seed=1)), poses)
    assert loop is not None and len(guesses) == 2
    assert abs(se2.wrap(loop.rel[2] - se2.between(first, later)[2])) < np.radians(1)
    # a place that only looks similar, at the true heading: the descriptor's yaw is the
    # estimate's, so one registration, not two from the same start
    p = np.array([1.5, 1.5, 0.0])
    closer = _closer(min_separation=50)
    guesses = _counting(closer)
    closer.add(0, closer.keyframe(_submap(p, L_ROOM)), p)
    assert closer.detect(100, closer.keyframe(_submap(p, SMALL, seed=1)), {0: p, 100: p}) is None
    assert len(guesses) == 1
