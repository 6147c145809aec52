"""Pose graph: known answers on tiny graphs; batch and iSAM2 agree; robust loops resist outliers."""

import numpy as np
import pytest

from backend.pose_graph import PoseGraph, chi2_ppf, key
from egst_graph import se2

SQUARE = np.array([[0, 0, 0], [2, 0, np.pi / 2], [2, 2, np.pi], [0, 2, -np.pi / 2]], float)


def _square_graph(incremental: bool, noise: float = 0.0, seed: int = 0, loop=None, kernel="none"):
    """Four laps of a 2 m square, odometry with a bias, one loop per lap back to pose 0."""
    rng = np.random.default_rng(seed)
    truth = np.concatenate([SQUARE] * 4 + [SQUARE[:1]])
    g = PoseGraph(incremental=incremental)
    cov = np.diag([0.05, 0.05, 0.01]) ** 2
    g.add_pose(0, truth[0])
    g.add_prior(0, truth[0], np.eye(3) * 1e-6)
    g.update()
    est = truth[0]
    for k in range(1, len(truth)):
        rel = (
            se2.between(truth[k - 1], truth[k])
            + np.array([0.02, 0.0, 0.01])
            + rng.normal(0, noise, 3)
        )
        est = se2.compose(est, rel)
        g.add_pose(k, est)
        g.add_between(k - 1, k, rel, cov)
        if k % 4 == 0:
            g.add_loop(0, k, np.zeros(3), np.diag([0.01, 0.01, 0.005]) ** 2, kernel=kernel)
        if loop is not None and k == loop[1]:
            g.add_loop(loop[0], k, loop[2], np.diag([0.01, 0.01, 0.005]) ** 2, kernel="cauchy")
        g.update()
    return g, truth


@pytest.mark.parametrize("incremental", [True, False])
def test_loops_remove_drift(incremental):
    g, truth = _square_graph(incremental)
    before = (
        np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1).max()
        if not incremental
        else None
    )
    g.optimize()
    err = np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1)
    assert err.max() < 0.05
    if before is not None:
        assert before > 0.2  # dead reckoning drifted; the loops pulled it back


def test_incremental_matches_batch():
    g, _ = _square_graph(True, noise=0.01)
    isam = g.estimate()
    g.optimize()
    batch = g.estimate()
    assert np.abs(isam - batch).max() < 0.01  # iSAM2 relinearises lazily: millimetres, not zero


def test_marginal_covariance_grows_without_loops():
    g = PoseGraph()
    g.add_pose(0, np.zeros(3))
    g.add_prior(0, np.zeros(3), np.eye(3) * 1e-8)
    cov = np.diag([0.01, 0.01, 0.001])
    for k in range(1, 4):
        g.add_pose(k, np.array([k, 0.0, 0.0]))
        g.add_between(k - 1, k, np.array([1.0, 0, 0]), cov)
        g.update()
    # straight chain, no yaw error at pose 0: x variance adds up exactly
    assert g.marginal_covariance()[0, 0] == pytest.approx(0.03, rel=1e-3)
    assert g.marginal_covariance(1)[0, 0] == pytest.approx(0.01, rel=1e-3)


def test_false_loop_with_cauchy_does_not_wreck():
    wrong = np.array([1.5, -1.0, 2.0])  # pose 10 claimed to be far from where it is
    g, truth = _square_graph(True, loop=(3, 10, wrong))
    g.optimize()
    err = np.linalg.norm(g.estimate()[:, :2] - truth[:, :2], axis=1)
    assert err.max() < 0.1


def _anchored_pair(precisions: list[float]) -> PoseGraph:
    """Pose 0 fixed by a prior, pose 1 tied to it by a between factor of the given precisions."""
    import gtsam

    g = PoseGraph()
    g.add_pose(0, np.zeros(3))
    g.add_prior(0, np.zeros(3), np.eye(3) * 1e-4)
    g.update()
    g.add_pose(1, np.array([1.0, 0, 0]))
    g.add_factor(
        gtsam.BetweenFactorPose2(
            key(0), key(1), gtsam.Pose2(1, 0, 0), gtsam.noiseModel.Diagonal.Precisions(precisions)
        )
    )
    return g


def test_indeterminant_system_is_recovered():
    g = _anchored_pair([100.0, 100.0, 0.0])  # says nothing about yaw: rank-deficient information
    event = g.update()
    assert event is not None and "indeterminant" in event and "[1]" in event
    assert g.pose(1) == pytest.approx([1.0, 0, 0], abs=1e-6)
    g.add_pose(2, np.array([2.0, 0, 0]))
    g.add_between(1, 2, np.array([1.0, 0, 0]), np.eye(3) * 1e-4)
    assert g.update() is None  # and it goes on


def test_bad_covariance_is_named():
    g = PoseGraph()
    g.add_pose(0, np.zeros(3))
    with pytest.raises(ValueError, match="finite 3x3"):
        g.add_prior(0, np.zeros(3), np.full((3, 3), np.nan))


def _write_g2o(path, truth, loops, rng):
    """A small 2-D g2o file: a drifting odometry chain plus a few exact loops."""
    lines = []
    noisy = [truth[0]]
    for k in range(1, len(truth)):
        rel = se2.between(truth[k - 1], truth[k])
        noisy.append(se2.compose(noisy[-1], rel + rng.normal(0, [0.02, 0.02, 0.01])))
        lines.append(("EDGE_SE2", k - 1, k, rel))
    for i, j in loops:
        lines.append(("EDGE_SE2", i, j, se2.between(truth[i], truth[j])))
    info = "100 0 0 100 0 400"  # upper triangle of the information matrix: sigma 0.1 m, 0.05 rad
    text = [f"VERTEX_SE2 {k} {p[0]} {p[1]} {p[2]}" for k, p in enumerate(noisy)]
    text += [f"{t} {i} {j} {r[0]} {r[1]} {r[2]} {info}" for t, i, j, r in lines]
    path.write_text("\n".join(text) + "\n")


def test_g2o_batch_and_incremental_agree(tmp_path):
    from eval.bench.posegraph import read_g2o, solve_batch, solve_incremental

    rng = np.random.default_rng(5)
    truth = np.concatenate([SQUARE] * 5)
    _write_g2o(tmp_path / "square.g2o", truth, [(0, 4), (0, 12), (1, 17), (2, 18)], rng)
    edges, poses = read_g2o(tmp_path / "square.g2o")
    batch, inc = solve_batch(edges, poses), solve_incremental(edges, poses)
    assert batch.poses == inc.poses == 20 and batch.edges == 23
    assert batch.final_error < 0.05 * batch.initial_error
    assert inc.final_error == pytest.approx(batch.final_error, rel=0.05, abs=0.05)
    assert len(inc.step_ms) == 20


def test_real_g2o_graph():
    from pathlib import Path

    from eval.bench.posegraph import read_g2o, solve_incremental

    path = (
        Path(__file__).resolve().parents[1].parent
        / "shared"
        / "data"
        / "posegraphs"
        / "input_MITb_g2o.g2o"
    )
    if not path.is_file():
        pytest.skip(f"{path} absent (the shared reference data is not on this machine)")
    edges, poses = read_g2o(path)
    s = solve_incremental(edges, poses)
    assert (s.poses, s.edges) == (808, 827)
    assert s.final_error < 1e-6 * s.initial_error  # from 3.5e9 down to tens


def test_hopeless_system_raises_and_keeps_the_prediction():
    from backend.pose_graph import IndeterminantSystem

    # numerically hopeless information (1e40 next to 0): even weak priors cannot save it
    g = _anchored_pair([1e40, 1e-40, 0.0])
    with pytest.raises(IndeterminantSystem, match="weak priors"):
        g.update()
    assert g.pose(1) == pytest.approx([1.0, 0, 0])  # the prediction, nothing lost
    assert g.pose(0) == pytest.approx([0.0, 0, 0], abs=1e-9)


def test_forget_before_keeps_the_estimate_and_bounds_the_graph():
    g, truth = _square_graph(True, noise=0.01)
    before = g.estimate()
    assert g.forget_before(8) == 8
    assert len(g) == len(truth) - 8 and g.indices[0] == 8
    # conditioning on the past at its optimum leaves the optimum of the rest where it was
    assert np.abs(g.estimate() - before[8:]).max() < 5e-3  # (iSAM2 before: lazy, millimetres)
    assert g.marginal_covariance(8)[0, 0] > 0  # pose 8 hangs on pose 7's odometry, not pinned
    # a loop to a forgotten pose is a prior at where that pose was left
    n = len(truth)
    g.add_pose(n, se2.compose(g.pose(n - 1), np.array([0.5, 0.0, 0.0])))
    g.add_between(n - 1, n, np.array([0.5, 0.0, 0.0]), np.diag([0.05, 0.05, 0.01]) ** 2)
    g.add_loop_prior(
        n, se2.compose(before[4], np.array([0.5, 0.0, 0.0])), np.diag([0.01, 0.01, 0.005]) ** 2
    )
    g.update()
    assert np.abs(g.pose(n)[:2] - se2.compose(before[4], [0.5, 0.0, 0.0])[:2]).max() < 0.05
    assert g.forget_before(3) == 0  # already gone: nothing to do
    with pytest.raises(ValueError, match="pose 1000 is not in the graph"):
        g.forget_before(1000)


def test_estimate_keeps_the_order_poses_were_added_in():
    for order in ([0, 1, 2, 3], [3, 1, 0, 2]):
        g = PoseGraph(incremental=False)
        for i in order:
            g.add_pose(i, np.array([float(i), 0.0, 0.1 * i]))
        assert np.allclose(g.estimate()[:, 0], order)


def test_chi2_ppf_is_scipy_stats_to_the_bit():
    """The gate thresholds: chi-square quantiles as scipy.stats computes them (table: 11.345 for
    3 dof at 0.99, 7.815 at 0.95, 6.635 for 1 dof at 0.99)."""
    from scipy.stats import chi2

    assert chi2_ppf(0.99, 3) == pytest.approx(11.345, abs=1e-3)
    assert chi2_ppf(0.95, 3) == pytest.approx(7.815, abs=1e-3)
    assert chi2_ppf(0.99, 1) == pytest.approx(6.635, abs=1e-3)
    for p in (0.5, 0.9, 0.95, 0.99, 0.999):
        for dof in (1, 2, 3):
            assert chi2_ppf(p, dof) == chi2.ppf(p, dof)
