"""The gyro's turn between two poses, with the gyro's bias as a variable of the graph.

    e = wrap( (theta_j - theta_i) - (measured - b * dt) ),   sigma^2 = the turn's variance

A ``Pose2``'s tangent is (x, y, theta) and its retraction adds to theta directly, so the
Jacobians are -1 and +1 on the two yaws and dt on the bias. The bias is one variable per
``bias_segment_s`` of the recording, tied to the next by its random walk
(``b_next - b ~ N(0, walk^2 * segment)``) and the first to a prior from the datasheet, so the
graph estimates it from everything else that sees the heading (learned odometry, wheels,
scan-to-map, loops) rather than assuming it.
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np

from backend.motion import Turn
from egst_graph import se2


def bias_key(segment: int) -> int:
    """The GTSAM key of the gyro bias over segment ``segment``."""
    return gtsam.symbol("b", int(segment))


def _residual(turn: Turn, theta_i: float, theta_j: float, bias: float) -> np.ndarray:
    return np.array([se2.wrap(theta_j - theta_i - (turn.measured - bias * turn.dt))])


def turn_factor(i: int, j: int, b: int, turn: Turn) -> gtsam.CustomFactor:
    """Poses ``i`` -> ``j`` (GTSAM keys) turned by the gyro's ``turn`` with bias ``b``."""
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(np.sqrt(turn.var)))

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        ki, kj, kb = this.keys()
        e = _residual(
            turn,
            values.atPose2(ki).theta(),
            values.atPose2(kj).theta(),
            values.atVector(kb)[0],
        )
        if jacobians is not None:
            jacobians[0] = np.array([[0.0, 0.0, -1.0]])
            jacobians[1] = np.array([[0.0, 0.0, 1.0]])
            jacobians[2] = np.array([[turn.dt]])
        return e

    return gtsam.CustomFactor(noise, [i, j, b], error)


def linear_turn(
    i: int, j: int, b: int, turn: Turn
) -> Callable[[gtsam.Values], gtsam.NonlinearFactor]:
    """:func:`turn_factor` as a factor GTSAM evaluates itself, for a batch solve: made at an
    ``estimate``, it is GTSAM's linear factor ``e0 + A * local`` around it, where ``e0`` is
    the residual there and ``local`` the variables' local coordinates from it (a ``Pose2``'s
    third is its yaw change, wrapped). The error is linear in the yaws and the bias, so this is
    the same error and Jacobians wherever the residual stays within +-pi (at the estimate it is
    made at, the same numbers to the bit). A Python ``CustomFactor`` is called from C++, with a
    copy of every variable, at each linearisation and error: on a 10 min recording (1800 turns)
    the final batch took 14.0 s with them, 5.4 s with these (see PoseGraph.optimize)."""
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(np.sqrt(turn.var)))
    d_i, d_j, d_b = np.array([[0.0, 0.0, -1.0]]), np.array([[0.0, 0.0, 1.0]]), np.array([[turn.dt]])

    def at(estimate: gtsam.Values) -> gtsam.NonlinearFactor:
        pose_i, pose_j, bias = estimate.atPose2(i), estimate.atPose2(j), estimate.atVector(b)
        point = gtsam.Values()
        point.insert(i, pose_i)
        point.insert(j, pose_j)
        point.insert(b, bias)
        e0 = _residual(turn, pose_i.theta(), pose_j.theta(), bias[0])
        linear = gtsam.JacobianFactor(i, d_i, j, d_j, b, d_b, -e0, noise)
        return gtsam.LinearContainerFactor(linear, point)

    return at


def frozen_turn_factor(theta_i: float, j: int, b: int, turn: Turn) -> gtsam.CustomFactor:
    """:func:`turn_factor` with the first pose's heading fixed at ``theta_i`` (a frozen pose)."""
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(np.sqrt(turn.var)))

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians) -> np.ndarray:
        kj, kb = this.keys()
        e = _residual(turn, theta_i, values.atPose2(kj).theta(), values.atVector(kb)[0])
        if jacobians is not None:
            jacobians[0] = np.array([[0.0, 0.0, 1.0]])
            jacobians[1] = np.array([[turn.dt]])
        return e

    return gtsam.CustomFactor(noise, [j, b], error)


def freeze_turn(i: int, j: int, b: int, turn: Turn):
    """How a window freezes :func:`turn_factor` ``(i, j, b)``: pose i dropped, a factor on j and
    the bias; both dropped, what the pair said of the bias (exact: the error is linear in it)."""

    def frozen(estimate: gtsam.Values, dropped: set[int]) -> gtsam.NonlinearFactor:
        theta_i = estimate.atPose2(i).theta()
        if j not in dropped:
            return frozen_turn_factor(theta_i, j, b, turn)
        dyaw = _residual(turn, theta_i, estimate.atPose2(j).theta(), 0.0)[0]  # turned - measured
        return bias_prior(b, np.sqrt(turn.var) / turn.dt, -dyaw / turn.dt)

    return frozen


def bias_prior(b: int, sigma: float, mean: float = 0.0) -> gtsam.NonlinearFactor:
    return gtsam.PriorFactorVector(
        b, np.array([mean]), gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))
    )


def bias_walk(a: int, b: int, sigma: float) -> gtsam.NonlinearFactor:
    """Bias ``b`` is bias ``a`` after a random walk of ``sigma`` (rad/s)."""
    return gtsam.BetweenFactorVector(
        a, b, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, max(float(sigma), 1e-9))
    )
