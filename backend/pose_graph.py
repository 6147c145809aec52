"""A planar pose graph on GTSAM: one key per pose, batch Levenberg-Marquardt or iSAM2.

The graph keeps every factor and initial value it was given, so the same object can be solved
incrementally (iSAM2 sees only what is new at each :meth:`PoseGraph.update`, as GTSAM's own
examples insist) and, at any time, in batch from scratch (:meth:`PoseGraph.optimize`). Nothing
here knows about sensors: the ultrasonic mapper, the LiDAR baseline and the g2o benchmark all use
it the same way.

Covariances are in ``Pose2`` tangent order (x, y, yaw), the same order as ``egst_graph.se2``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import gtsam
import numpy as np
from scipy.special import gammaincinv

Kernel = Literal["none", "huber", "cauchy"]
# the factor with its dropped poses fixed at the estimate: (estimate, dropped keys) -> factor
Freezer = Callable[[gtsam.Values, set[int]], gtsam.NonlinearFactor]
# a Python factor's stand-in that GTSAM evaluates itself, for batch solves: estimate -> factor
Native = Callable[[gtsam.Values], gtsam.NonlinearFactor]

_WEAK_PRIOR_SIGMAS = np.array([10.0, 10.0, np.pi])  # anchors a pose without saying where it is


def chi2_ppf(p: float, dof: int) -> float:
    """The chi-square quantile: squared Mahalanobis bound of a ``dof``-dimensional residual at
    probability ``p``. scipy.stats.chi2.ppf's own formula, so the same bits, without importing
    scipy.stats (0.9 s of every run's start)."""
    return float(2.0 * gammaincinv(dof / 2.0, p))


class IndeterminantSystem(RuntimeError):
    """The linear system could not be solved even after anchoring the new poses."""


def key(i: int) -> int:
    """The GTSAM key of pose ``i``."""
    return gtsam.symbol("x", int(i))


def noise_model(
    cov: np.ndarray, kernel: Kernel = "none", width: float = 1.0, max_condition: float = 1e8
) -> gtsam.noiseModel.Base:
    """Gaussian noise of a 3x3 covariance, optionally wrapped in a robust M-estimator.

    The covariance is symmetrised and its eigenvalues clipped to [1e-10, 1e6] and to at least
    ``1/max_condition`` of the largest, so a network (or a scan matcher) that predicts an almost
    singular or absurd covariance cannot make the system indeterminant. ``width`` is the kernel's
    threshold in standard deviations (whitened units).
    """
    cov = np.asarray(cov, float)
    if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
        raise ValueError(
            f"covariance must be a finite 3x3 matrix, got shape {cov.shape}: {cov.tolist()}"
        )
    cov = 0.5 * (cov + cov.T)
    w, v = np.linalg.eigh(cov)
    w = np.clip(w, 1e-10, 1e6)
    cov = (v * np.maximum(w, w.max() / max_condition)) @ v.T
    gaussian = gtsam.noiseModel.Gaussian.Covariance(cov)
    if kernel == "none":
        return gaussian
    if kernel == "huber":
        est = gtsam.noiseModel.mEstimator.Huber.Create(width)
    elif kernel == "cauchy":
        est = gtsam.noiseModel.mEstimator.Cauchy.Create(width)
    else:
        raise ValueError(f"unknown robust kernel {kernel!r}; use none, huber or cauchy")
    return gtsam.noiseModel.Robust.Create(est, gaussian)


def _pose2(p: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _array(p: gtsam.Pose2) -> np.ndarray:
    return np.array([p.x(), p.y(), p.theta()])


def _is_indeterminant(err: RuntimeError) -> bool:
    text = str(err)
    return "Indeterminant" in text or "Indeterminate" in text


class PoseGraph:
    """Poses ``i`` (any ints, usually frame or keyframe numbers) and factors between them.

    ``incremental=True`` keeps an iSAM2 solution current after every :meth:`update`;
    ``incremental=False`` solves only when :meth:`optimize` is called (initial guesses until then).
    """

    def __init__(
        self,
        incremental: bool = True,
        relinearize_threshold: float = 0.01,
        loop_iterations: int = 3,
        incremental_natives: bool = False,
    ) -> None:
        self.incremental = incremental
        self.loop_iterations = loop_iterations
        # iSAM2 takes a factor's native stand-in (made at the estimate when it is added) instead
        # of the factor itself: see add_factor
        self.incremental_natives = incremental_natives
        self.graph = gtsam.NonlinearFactorGraph()  # everything, for batch solves and rebuilds
        self.initial = gtsam.Values()  # every pose's first guess
        self._params = gtsam.ISAM2Params()
        self._params.setRelinearizeThreshold(relinearize_threshold)
        self._isam = gtsam.ISAM2(self._params)
        self._new_graph = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._estimate = gtsam.Values()  # latest solution (or guesses where not solved yet)
        self._loop_pending = False
        self._indices: list[int] = []
        self._ascending = True  # every pose added after a smaller one
        self._vectors: list[int] = []  # keys of the vector variables (e.g. a gyro's bias)
        self._freezers: dict[int, Freezer] = {}  # graph index -> how to freeze that factor
        self._natives: dict[int, Native] = {}  # graph index -> its stand-in for batch solves

    # ---- building ------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._indices)

    def __contains__(self, i: int) -> bool:
        return self._estimate.exists(key(i))

    @property
    def indices(self) -> list[int]:
        return list(self._indices)

    def add_pose(self, i: int, guess: np.ndarray) -> None:
        """A new pose variable with its initial guess (e.g. the previous estimate composed with odometry)."""
        if i in self:
            raise ValueError(f"pose {i} already in the graph")
        p = _pose2(guess)
        self.initial.insert(key(i), p)
        self._new_values.insert(key(i), p)
        self._estimate.insert(key(i), p)
        self._ascending &= not self._indices or int(i) > self._indices[-1]
        self._indices.append(int(i))

    def add_vector(self, k: int, guess: np.ndarray) -> None:
        """A vector variable under its own key (not a pose index), e.g. a sensor bias."""
        if self._estimate.exists(k):
            raise ValueError(f"variable {gtsam.Symbol(k)} already in the graph")
        v = np.asarray(guess, float)
        self.initial.insert(k, v)
        self._new_values.insert(k, v)
        self._estimate.insert(k, v)
        self._vectors.append(k)

    def vector(self, k: int) -> np.ndarray:
        """The current estimate of vector variable ``k``."""
        if self.incremental and self._isam.valueExists(k):
            return np.asarray(self._isam.calculateEstimateVector(k))
        return np.asarray(self._estimate.atVector(k))

    def add_prior(
        self, i: int, pose: np.ndarray, cov: np.ndarray, kernel: Kernel = "none", width: float = 1.0
    ) -> None:
        self.add_factor(
            gtsam.PriorFactorPose2(key(i), _pose2(pose), noise_model(cov, kernel, width))
        )

    def add_between(
        self,
        i: int,
        j: int,
        rel: np.ndarray,
        cov: np.ndarray,
        kernel: Kernel = "none",
        width: float = 1.0,
    ) -> None:
        """Pose j seen from pose i is ``rel`` (x, y, yaw) with covariance ``cov``."""
        self.add_factor(
            gtsam.BetweenFactorPose2(key(i), key(j), _pose2(rel), noise_model(cov, kernel, width))
        )

    def add_loop(
        self,
        i: int,
        j: int,
        rel: np.ndarray,
        cov: np.ndarray,
        kernel: Kernel = "cauchy",
        width: float = 1.0,
    ) -> None:
        """A loop closure: a between factor, robust by default; the next update iterates more."""
        self.add_factor(
            gtsam.BetweenFactorPose2(key(i), key(j), _pose2(rel), noise_model(cov, kernel, width)),
            loop=True,
        )

    def add_loop_prior(
        self,
        j: int,
        pose: np.ndarray,
        cov: np.ndarray,
        kernel: Kernel = "cauchy",
        width: float = 1.0,
    ) -> None:
        """A loop closure to a pose no longer in the graph (see :meth:`forget_before`): pose j is
        ``pose``, a prior, robust by default; the next update iterates more."""
        self.add_factor(
            gtsam.PriorFactorPose2(key(j), _pose2(pose), noise_model(cov, kernel, width)), loop=True
        )

    def add_factor(
        self,
        factor: gtsam.NonlinearFactor,
        loop: bool = False,
        freeze: Freezer | None = None,
        native: Native | None = None,
    ) -> None:
        """Any GTSAM factor over keys made with :func:`key` and :meth:`add_vector` (e.g. a
        ``CustomFactor``); ``loop`` makes the next iSAM2 update iterate more, as a loop closure
        needs; ``freeze`` is how :meth:`forget_before` turns it into a factor without the poses it
        drops, fixed at their estimate (between factors need none); ``native`` makes, at an
        estimate, a factor that GTSAM evaluates without calling Python and that linearises
        there to the same numbers (what :meth:`optimize` solves instead of a ``CustomFactor``).

        With ``incremental_natives``, iSAM2 is given the stand-in made at the estimate now (every
        key of the factor must be in the graph) instead of the factor: for a factor linear in its
        variables' local coordinates (the gyro's turn) the same linearisation wherever iSAM2
        relinearises, up to rounding, without calling Python from C++ at each linearisation (10
        min recording, 1800 turns: about 5 s of Python callbacks inside iSAM2). The graph itself
        (batch solves, rebuilds, freezing) keeps ``factor``."""
        if freeze is not None:
            self._freezers[self.graph.size()] = freeze
        if native is not None:
            self._natives[self.graph.size()] = native
        self.graph.add(factor)
        if native is not None and self.incremental and self.incremental_natives:
            self._new_graph.add(native(self._estimate))
        else:
            self._new_graph.add(factor)
        self._loop_pending |= loop

    # ---- solving -----------------------------------------------------------------------------
    def update(self) -> str | None:
        """Feed the new factors and values to iSAM2 (no-op in batch mode).

        Returns None, or a sentence saying how an indeterminant system was recovered from (weak
        priors on the new poses and a rebuild from the whole graph). Raises
        :class:`IndeterminantSystem` if even that fails; the previous estimate is kept and the new
        factors and values wait for the next update.
        """
        if not self.incremental:
            self._new_graph, self._new_values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            return None
        new_graph, new_values = self._new_graph, self._new_values
        self._new_graph, self._new_values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        extra = self.loop_iterations if self._loop_pending else 0
        self._loop_pending = False
        try:
            self._isam_update(self._isam, new_graph, new_values, extra)
            self._refresh(new_values)
            return None
        except RuntimeError as err:
            if not _is_indeterminant(err):
                raise
            try:
                return self._rebuild_anchored(new_values, str(err).strip().splitlines()[:2])
            except IndeterminantSystem:
                # keep them for the next update, which may bring what constrains them
                self._new_graph.push_back(new_graph)
                self._new_values.insert(new_values)
                raise

    def _isam_update(
        self, isam: gtsam.ISAM2, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, extra: int
    ) -> None:
        isam.update(graph, values)
        for _ in range(extra):
            isam.update()

    def _refresh(self, new_values: gtsam.Values) -> None:
        """Pull only the new poses from iSAM2 (flat cost); a full copy is made on demand only."""
        for k in new_values.keys():
            if k in self._vectors:
                self._estimate.update(k, self._isam.calculateEstimateVector(k))
            else:
                self._estimate.update(k, self._isam.calculateEstimatePose2(k))

    def _rebuild_anchored(self, new_values: gtsam.Values, reason: list[str]) -> str:
        anchors = gtsam.NonlinearFactorGraph()
        weak = gtsam.noiseModel.Diagonal.Sigmas(_WEAK_PRIOR_SIGMAS)
        for k in new_values.keys():
            if k in self._vectors:
                v = new_values.atVector(k)
                anchors.add(
                    gtsam.PriorFactorVector(k, v, gtsam.noiseModel.Isotropic.Sigma(len(v), 1.0))
                )
            else:
                anchors.add(gtsam.PriorFactorPose2(k, new_values.atPose2(k), weak))
        for i in range(anchors.size()):
            self.graph.add(anchors.at(i))
        isam = gtsam.ISAM2(self._params)
        try:
            self._isam_update(isam, self.graph, self._estimate, self.loop_iterations)
        except RuntimeError as err:
            if not _is_indeterminant(err):
                raise
            raise IndeterminantSystem(
                f"indeterminant even with weak priors on {new_values.size()} new "
                f"pose(s): {' '.join(reason)}"
            ) from None
        self._isam = isam
        self._estimate = isam.calculateEstimate()
        names = sorted(gtsam.Symbol(k).index() for k in new_values.keys() if k not in self._vectors)
        return (
            f"indeterminant system at pose(s) {names}: {' '.join(reason)}; "
            f"anchored them with weak priors and rebuilt iSAM2"
        )

    def optimize(self, max_iterations: int = 100) -> float:
        """Batch Levenberg-Marquardt over the whole graph from the current estimate; returns the error.

        In incremental mode iSAM2 is then restarted from the batch solution, so later updates
        continue from it.
        """
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iterations)
        params.setRelativeErrorTol(1e-6)
        params.setAbsoluteErrorTol(1e-9)
        self.update()  # iSAM2 must have seen every factor before it restarts from the batch solution
        if self.incremental:
            self._estimate = self._isam.calculateEstimate()
        result, graph = self._levenberg_marquardt(params)
        self._estimate = result
        if self.incremental:
            self._isam = gtsam.ISAM2(self._params)
            self._isam.update(graph, result)
        return graph.error(result)

    def _levenberg_marquardt(
        self, params: gtsam.LevenbergMarquardtParams
    ) -> tuple[gtsam.Values, gtsam.NonlinearFactorGraph]:
        """GTSAM's Levenberg-Marquardt from the estimate: the solution, and the graph to
        linearise there.

        With native stand-ins, one iteration at a time (GTSAM's own loop: its convergence test,
        lambda carried from one iteration to the next), the stand-ins made again at each
        iterate: there they linearise to the Python factors' system, bit for bit, so each step
        is the one the Python factors would give, without calling Python from C++ at every
        linearisation and error (10 min recording, 1800 gyro factors: the final batch and the
        occupancy rebuild after it 14.0 s -> 5.4 s, the same trajectory to the bit).
        """
        values = self._estimate
        if not self._natives:
            return gtsam.LevenbergMarquardtOptimizer(
                self.graph, values, params
            ).optimize(), self.graph
        graph = self._native_graph(values)
        error = graph.error(values)
        if error <= params.getErrorTol():
            return values, graph
        for _ in range(params.getMaxIterations()):
            lm = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
            lm.iterate()
            values, new_error = lm.values(), lm.error()
            params.setlambdaInitial(lm.lambda_())
            graph = self._native_graph(values)
            if gtsam.checkConvergence(params, error, new_error) or not np.isfinite(error):
                break
            error = new_error
        return values, graph

    def _native_graph(self, estimate: gtsam.Values) -> gtsam.NonlinearFactorGraph:
        """The graph with each factor that has a native stand-in replaced by it, made at
        ``estimate``."""
        graph = gtsam.NonlinearFactorGraph()
        for n in range(self.graph.size()):
            native = self._natives.get(n)
            graph.add(self.graph.at(n) if native is None else native(estimate))
        return graph

    def forget_before(self, first: int) -> int:
        """Drop the poses before ``first`` (bounded memory for live runs); returns how many went.

        The dropped poses are frozen at their estimate: a factor between a dropped pose and a
        kept one becomes a prior on the kept one at ``frozen * measured``, with the same noise
        model (the same error, exactly); factors among dropped poses go. The kept poses are then
        conditioned on the frozen past, as a loop to a frozen pose (:meth:`add_loop_prior`) is.
        iSAM2 restarts on what is kept.
        """
        self.update()
        gone = [i for i in self._indices if i < first]
        if not gone:
            return 0
        if first not in self:
            raise ValueError(f"pose {first} is not in the graph: cannot keep the graph from it")
        estimate = self._isam.calculateEstimate() if self.incremental else self._estimate
        dropped = {key(i) for i in gone}
        kept = gtsam.NonlinearFactorGraph()
        freezers: dict[int, Freezer] = {}
        natives: dict[int, Native] = {}
        for n in range(self.graph.size()):
            factor = self.graph.at(n)
            if factor is None:
                continue
            keys = list(factor.keys())
            inside = [k not in dropped for k in keys]
            if all(inside):
                if n in self._freezers:
                    freezers[kept.size()] = self._freezers[n]
                if n in self._natives:
                    natives[kept.size()] = self._natives[n]
                kept.add(factor)
            elif any(inside):
                kept.add(self._frozen(factor, n, keys, inside, estimate))
        self._freezers, self._natives = freezers, natives
        self._indices = [i for i in self._indices if i >= first]
        values = gtsam.Values()
        for i in self._indices:
            values.insert(key(i), estimate.atPose2(key(i)))
        for k in self._vectors:
            values.insert(k, estimate.atVector(k))
        self.graph, self.initial, self._estimate = kept, gtsam.Values(values), values
        if self.incremental:
            self._isam = gtsam.ISAM2(self._params)
            self._isam.update(kept, values)
        return len(gone)

    def _frozen(self, factor, n: int, keys: list[int], inside: list[bool], estimate: gtsam.Values):
        """A factor from dropped poses to kept variables, with the dropped poses fixed."""
        if n in self._freezers:
            return self._freezers[n](estimate, {k for k, i in zip(keys, inside) if not i})
        if isinstance(factor, gtsam.BetweenFactorPose2) and not inside[0] and inside[1]:
            frozen = estimate.atPose2(keys[0]).compose(factor.measured())
            return gtsam.PriorFactorPose2(keys[1], frozen, factor.noiseModel())
        raise ValueError(
            f"cannot freeze a {type(factor).__name__} over "
            f"{[str(gtsam.Symbol(k)) for k in keys]}: only between factors from an older pose "
            f"to a newer one, or factors added with a freezer"
        )

    # ---- reading -----------------------------------------------------------------------------
    def pose(self, i: int) -> np.ndarray:
        """The current estimate of pose ``i`` (in incremental mode straight from iSAM2)."""
        if self.incremental and self._isam.valueExists(key(i)):
            return _array(self._isam.calculateEstimatePose2(key(i)))
        return _array(self._estimate.atPose2(key(i)))

    def estimate(self) -> np.ndarray:
        """(N, 3) poses in the order they were added. In incremental mode, a full iSAM2 solve."""
        if self.incremental and len(self._indices):
            self._estimate = self._isam.calculateEstimate()
        if self._ascending:  # added in key order, which is the Values' order: one C++ call
            return np.asarray(gtsam.utilities.extractPose2(self._estimate)).reshape(-1, 3)
        return np.array([_array(self._estimate.atPose2(key(i))) for i in self._indices]).reshape(
            -1, 3
        )

    def error(self) -> float:
        """Total factor error (0.5 * sum of squared whitened residuals) at the current estimate."""
        if self.incremental and len(self._indices):
            self._estimate = self._isam.calculateEstimate()
        return self.graph.error(self._estimate)

    def marginal_covariance(self, i: int | None = None) -> np.ndarray:
        """3x3 marginal covariance of pose ``i`` (default: the latest pose)."""
        i = self._indices[-1] if i is None else i
        if self.incremental:
            return np.asarray(self._isam.marginalCovariance(key(i)))
        return np.asarray(gtsam.Marginals(self.graph, self._estimate).marginalCovariance(key(i)))
