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
    closer.add(0, _submap(first, L_ROOM), first)
    drift = np.array([0.3, -0.25, 0.15])  # the estimate of the later pose has drifted
    poses = {0: first, 100: se2.compose(later, drift)}
    loop = closer.detect(100, _submap(later, L_ROOM, seed=1), poses)
    assert loop is not None and (loop.i, loop.j) == (0, 100)
    true_rel = se2.between(first, later)
    assert np.abs(loop.rel[:2] - true_rel[:2]).max() < 0.03
    assert abs(se2.wrap(loop.rel[2] - true_rel[2])) < np.radians(1)


def test_rejects_a_different_place():
    closer = _closer(min_separation=50)
    p = np.array([1.5, 1.5, 0.0])
    closer.add(0, _submap(p, L_ROOM), p)
    # a smaller room shares the corner at (0, 0), but its wall y = 4.5 is nowhere in the L room
    assert closer.detect(100, _submap(p, SMALL, seed=1), {0: p, 100: p}) is None
    # a 7 x 6 room: every wall it shows is also in the L room, but it lacks the L's inner corner
    # (about a third of the old view): a subset of the old view is not the same place
    assert closer.detect(100, _submap(p, RECT, seed=1), {0: p, 100: p}) is None


def test_recent_and_far_keyframes_are_not_candidates():
    closer = _closer(min_separation=50, search_radius=2.0)
    p = np.array([1.5, 1.5, 0.0])
    closer.add(0, _submap(p, L_ROOM), p)
    assert closer.detect(30, _submap(p, L_ROOM), {0: p, 30: p}) is None  # too recent
    far = p + [3.0, 0, 0]
    assert (
        closer.detect(100, _submap(p, L_ROOM), {0: p, 100: far}) is None
    )  # estimate says far away


def test_frozen_keyframes_are_thinned_by_area_and_capped():
    closer = _closer(min_separation=50)
    sub = _submap(np.array([1.5, 1.5, 0.0]), L_ROOM)
    for k in range(40):  # keyframes every 0.1 m along x, then two far apart
        closer.add(k, sub, np.array([0.1 * k, 0.0, 0.0]))
    closer.add(40, sub, np.array([10.0, 0.0, 0.0]))
    closer.add(41, sub, np.array([20.0, 0.0, 0.0]))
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
    closer.add(0, _submap(first, L_ROOM), first)
    poses = {0: first, 100: se2.compose(later, np.array([0.3, -0.25, 0.15]))}
    submap = _submap(later, L_ROOM, seed=1)
    fresh = closer.detect(100, submap, poses)
    target = closer._targets[0]
    kept = closer.detect(100, submap, poses)
    assert closer._targets[0] is target
    assert fresh is not None and kept is not None
    assert np.array_equal(fresh.rel, kept.rel) and np.array_equal(fresh.cov, kept.cov)
    for i in range(1, TARGETS_KEPT + 5):
        closer.add(i, submap, later)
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
    closer.add(0, _submap(first, L_ROOM), first)
    poses = {0: first, 100: se2.compose(later, np.array([0.0, 0.0, np.radians(40)]))}
    loop = closer.detect(100, _submap(later, L_ROOM, seed=1), poses)
    assert loop is not None and len(guesses) == 2
    assert abs(se2.wrap(loop.rel[2] - se2.between(first, later)[2])) < np.radians(1)
    # a place that only looks similar, at the true heading: the descriptor's yaw is the
    # estimate's, so one registration, not two from the same start
    p = np.array([1.5, 1.5, 0.0])
    closer = _closer(min_separation=50)
    guesses = _counting(closer)
    closer.add(0, _submap(p, L_ROOM), p)
    assert closer.detect(100, _submap(p, SMALL, seed=1), {0: p, 100: p}) is None
    assert len(guesses) == 1


def test_detect_then_add_thins_and_describes_the_submap_once():
    """The mapper detects from a keyframe's submap, then adds the same array: it is thinned and
    described once, and the keyframe stored is the one a fresh add would store; another submap
    added after a detect is thinned and described afresh."""
    first, later = np.array([1.5, 1.5, 0.2]), np.array([1.7, 1.4, 1.1])
    poses = {0: first, 100: later}
    a, b = _submap(later, L_ROOM, seed=1), _submap(first, RECT, seed=2)
    for detected, added in ((a, a), (a, b)):
        closer, plain = _closer(min_separation=50), _closer(min_separation=50)
        for c in (closer, plain):
            c.add(0, _submap(first, L_ROOM), first)
        thin, calls = closer._thin, []
        closer._thin = lambda *args: calls.append(args[0]) or thin(*args)
        closer.detect(100, detected, poses)
        closer.add(100, added, later)
        plain.add(100, added, later)
        assert sum(c is detected for c in calls) == 1  # the verification's own thinning aside
        assert sum(c is added for c in calls) == 1
        for name in ("_index", "_keys", "_descriptors", "_submaps", "_positions"):
            for x, y in zip(getattr(closer, name), getattr(plain, name)):
                assert np.array_equal(x, y)


def _shifted_copies_distance(a, b):
    """descriptor_distance as every sector shift of b, materialised (the formula it replaces)."""
    sectors = b.shape[1]
    roll = (np.arange(sectors)[None, :] - np.arange(sectors)[:, None]) % sectors
    shifts = b[:, roll].transpose(1, 0, 2)
    dot = np.einsum("rs,krs->ks", a, shifts)
    norm = np.linalg.norm(a, axis=0)[None] * np.linalg.norm(shifts, axis=1)
    both = norm > 0
    cos = np.where(both, dot / np.where(both, norm, 1.0), 0.0)
    empty_both = (np.linalg.norm(a, axis=0)[None] == 0) & (np.linalg.norm(shifts, axis=1) == 0)
    score = 1.0 - (cos.sum(1) + empty_both.sum(1)) / a.shape[1]
    k = int(np.argmin(score))
    return float(score[k]), k


def test_descriptor_distance_is_the_shifted_copies_one_to_the_bit():
    """0/1 descriptors, sparse and dense, with empty columns in one, the other and both, and b
    a rolled copy of a: the same distance and shift as comparing every shifted copy of b."""
    rng = np.random.default_rng(11)
    for density in (0.05, 0.2, 0.6):
        a = (rng.random((10, 60)) < density).astype(float)
        b = (rng.random((10, 60)) < density).astype(float)
        a[:, :5], b[:, 3:9] = 0.0, 0.0
        for other in (b, np.roll(a, 7, axis=1)):
            assert descriptor_distance(a, other) == _shifted_copies_distance(a, other)
    assert descriptor_distance(a, np.roll(a, 7, axis=1)) == (0.0, 60 - 7)  # rolled back by 7
