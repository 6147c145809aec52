"""Classical odometry between two frame stamps: wheel odometry (``/odom``) and a z gyro (``/imu``).

Both are buffers of timed messages that a recording fills at once (``from_stream``) and a live
run fills as messages arrive (``append``); the mapper asks each for the motion between the
previous frame's stamp and this one's. A buffer that does not cover the interval answers None
and says why, and the frame goes on with the other sources.

Wheel odometry: the relative pose between the odometry poses interpolated at the two stamps (REP
105: the motion, never the absolute pose), with the covariance of the message twists integrated
over the interval, widened by a fraction of the motion (the wheel radius and base errors that no
message knows) and by a heading random walk per metre driven (unequal wheels and slip turn the
base as it drives straight), and floored (a standing robot's ticks say "no motion" to a tick, not
to a nanometre).

Gyro: the integral of the z rate over the interval (each sample is the mean rate over its own
period, as a MEMS gyro's filtered output is), with the white noise of the samples, a scale
error bound, and a bias that the pose graph estimates (:mod:`backend.gyro_factor`). For the plain
composition, where no graph estimates it, the bias is the running weighted mean of what the gyro
turned beyond the other sources (a constant bias's Kalman filter: the other sources' errors
average out, the bias does not).
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import Field

from egst_graph import se2
from egst_graph.config import _Section
from egst_graph.frames import ImuStream, OdomStream

# a variance factor of :func:`inflate`: widening only (a covariance is never made tighter)
Inflation = Annotated[float, Field(ge=1.0, le=1e6)]


class WheelConfig(_Section):
    """The mapper's ``wheel`` section: wheel odometry between frames as a between factor."""

    relative_sigmas: tuple[float, float, float] = Field(
        (0.05, 0.05, 0.08),
        description="1-sigma added per unit of motion: radius, slip and base errors the message's "
        "covariance leaves out (x, y per metre, yaw per radian); on the simulator's Mecanum model "
        "(sized on the CARMEN robots' drift) these and the heading walk give a mean per-frame "
        "NEES of 0.57 (2.0 without the walk; five 45 s validation rooms)",
    )
    heading_walk: float = Field(
        0.0008,
        ge=0.0,
        le=1.0,
        description="rad^2 per metre driven, added to the yaw variance: the heading random walk "
        "of unequal wheel radii and slip that a message's per-sample covariance leaves out (the "
        "CARMEN logs' median fit, eval.bench.odometry_drift); without it a straight drive's yaw "
        "had only the floor and the gyro's bias absorbed the wheels' heading error; the sim "
        "wheels' yaw chained over 30 frames: NEES 8.6 without, 2.3 with it",
    )
    min_sigmas: tuple[float, float, float] = Field(
        (0.002, 0.002, 0.002), description="floor per frame: m, m, rad"
    )
    inflation: tuple[Inflation, Inflation, Inflation] = Field(
        (1.0, 1.0, 1.0),
        description="variance factors (x, y, yaw) on the frame's covariance: chained over 30 frames "
        "the sim wheels' per-axis NEES is 10.3, 7.1, 38.9 (per-run radius and base errors, slip "
        "correlated over 1 s), but those factors made the full back end worse (synthetic wheel + "
        "gyro 0.081 -> 0.149 m, yaw alone x39 0.148; without scan-to-map and loops a looser yaw helped, "
        "0.082 -> 0.067 m): the generated scans' factors then steer the heading; off",
    )
    max_gap_s: float = Field(
        0.5,
        gt=0.0,
        le=60.0,
        description="odometry messages further apart than this: no motion known",
    )


class GyroConfig(_Section):
    """The mapper's ``gyro`` section: the integrated z rate between frames, with its bias."""

    bias_sigma: float = Field(
        0.0058,
        gt=0.0,
        le=1.0,
        description="rad/s, prior 1-sigma of the bias: BMI088 zero-rate offset +-1 deg/s read as "
        "3 sigma (0.33 deg/s)",
    )
    bias_walk: float = Field(
        1.0e-5,
        ge=0.0,
        le=0.01,
        description="rad/s/sqrt(s), the bias's random walk: BMI088 bias stability 2 deg/h "
        "(estimate; 9.7e-6)",
    )
    bias_segment_s: float = Field(
        60.0, gt=0.0, le=3600.0, description="one bias variable per this many seconds"
    )
    scale_sigma: float = Field(
        0.01, ge=0.0, le=0.5, description="1-sigma scale error bound, fraction of the turn"
    )
    min_sigma: float = Field(
        0.001, gt=0.0, le=1.0, description="rad, floor per frame (quantisation, timing: 0.06 deg)"
    )
    max_gap_s: float = Field(
        0.1, gt=0.0, le=60.0, description="gyro samples further apart than this: no turn known"
    )


@dataclass(frozen=True)
class Motion:
    """A relative pose (x, y, yaw) of the later stamp seen from the earlier, with its covariance."""

    rel: np.ndarray
    cov: np.ndarray


@dataclass(frozen=True)
class Turn:
    """The gyro's yaw change between two stamps, before its bias: ``measured - bias * dt`` is the
    turn; ``var`` holds the noise and the scale bound, not the bias."""

    measured: float
    dt: float
    var: float


def _bracket(stamps: list[float], t0: float, t1: float) -> slice:
    """The messages from the last at or before ``t0`` to the first at or after ``t1``."""
    return slice(max(bisect_right(stamps, t0) - 1, 0), bisect_left(stamps, t1) + 1)


class WheelOdometry:
    """Odometry messages: poses of ``base_link`` in ``odom`` with their twist covariances."""

    def __init__(self, cfg: WheelConfig) -> None:
        self.cfg = cfg
        self._stamps: list[float] = []
        self._poses: list[np.ndarray] = []
        self._twist_covs: list[np.ndarray] = []

    @classmethod
    def from_stream(cls, stream: OdomStream, cfg: WheelConfig) -> "WheelOdometry":
        wheel = cls(cfg)
        wheel._stamps = [float(t) for t in stream.stamps]
        wheel._poses = list(np.asarray(stream.poses, float))
        wheel._twist_covs = list(np.asarray(stream.twist_covs, float))
        return wheel

    def __len__(self) -> int:
        return len(self._stamps)

    def append(self, stamp: float, pose: np.ndarray, twist_cov: np.ndarray) -> None:
        """One message; stamps must increase (the bag reader and the live input check it)."""
        if self._stamps and stamp <= self._stamps[-1]:
            raise ValueError(f"odometry stamp {stamp} does not follow {self._stamps[-1]}")
        self._poses.append(np.asarray(pose, float))
        self._twist_covs.append(np.asarray(twist_cov, float))
        self._stamps.append(float(stamp))  # last: a reader in another thread never sees it alone

    def between(self, t0: float, t1: float) -> tuple[Motion | None, str | None]:
        """The motion from ``t0`` to ``t1``, or None and why not."""
        stamps = self._stamps
        if not stamps or t0 < stamps[0] or t1 > stamps[-1]:
            span = f"{stamps[0]:.2f}-{stamps[-1]:.2f} s" if stamps else "no message"
            return None, f"wheel odometry does not cover {t0:.2f}-{t1:.2f} s ({span})"
        b = _bracket(stamps, t0, t1)
        s, poses = np.asarray(stamps[b]), np.asarray(self._poses[b])
        gap = float(np.diff(s).max(initial=0.0))
        if gap > self.cfg.max_gap_s:
            return None, f"wheel odometry has a gap of {gap:.2f} s within {t0:.2f}-{t1:.2f} s"
        knots = np.clip(s, t0, t1)  # t0, the messages in between, t1
        at = se2.interpolate(s, poses, knots)
        rel = se2.between(at[0], at[-1])
        # each message's twist covariance over its share of the time, carried to the end:
        # the sum of Ad(rest^-1) Q Ad(rest^-1)^T, rest the motion from that knot to t1
        q = np.asarray(self._twist_covs[b][1:]) * np.diff(knots)[:, None, None] ** 2
        ad = se2.adjoint(se2.inverse(se2.between(at[1:], at[-1])))
        cov = np.einsum("mij,mjk,mlk->il", ad, q, ad)
        c = self.cfg
        dist = float(np.hypot(*rel[:2]))
        extra = np.asarray(c.relative_sigmas) * np.array([dist, dist, abs(rel[2])])
        walk = np.array([0.0, 0.0, c.heading_walk * dist])
        cov = cov + np.diag(np.square(extra) + np.square(c.min_sigmas) + walk)
        return Motion(rel, inflate(cov, c.inflation)), None


class Gyro:
    """z-rate samples, each the mean rate over the period that ends at its stamp."""

    def __init__(self, cfg: GyroConfig) -> None:
        self.cfg = cfg
        self._stamps: list[float] = []
        self._angle: list[float] = [0.0]  # integral of the rate up to each stamp (first: 0)
        self._var: list[float] = [0.0]  # and of the noise variance x dt^2
        self._bias_info = 1.0 / cfg.bias_sigma**2  # the datasheet's prior, mean 0 ...
        self._bias_sum = 0.0  # ... and information-weighted sum of the bias seen since

    @classmethod
    def from_stream(cls, stream: ImuStream, cfg: GyroConfig) -> "Gyro":
        gyro = cls(cfg)
        for t, w, c in zip(
            stream.stamps, stream.angular_velocity[:, 2], stream.angular_velocity_covs[:, 2, 2]
        ):
            gyro.append(float(t), float(w), float(c))
        return gyro

    def __len__(self) -> int:
        return len(self._stamps)

    def append(self, stamp: float, rate: float, var: float) -> None:
        """One sample (rad/s, its variance); stamps must increase."""
        if self._stamps:
            if stamp <= self._stamps[-1]:
                raise ValueError(f"gyro stamp {stamp} does not follow {self._stamps[-1]}")
            dt = stamp - self._stamps[-1]
            self._angle.append(self._angle[-1] + rate * dt)
            self._var.append(self._var[-1] + var * dt * dt)
        self._stamps.append(float(stamp))  # last, as for the wheels

    def _at(self, t: float) -> tuple[float, float]:
        """The integrals at ``t`` (within the samples), linear between two stamps."""
        s = self._stamps
        k = min(max(bisect_left(s, t), 1), len(s) - 1)
        f = (t - s[k - 1]) / (s[k] - s[k - 1])
        return (
            self._angle[k - 1] + f * (self._angle[k] - self._angle[k - 1]),
            self._var[k - 1] + f * (self._var[k] - self._var[k - 1]),
        )

    def turn(self, t0: float, t1: float) -> tuple[Turn | None, str | None]:
        """The integrated rate from ``t0`` to ``t1``, or None and why not."""
        s = self._stamps
        if len(s) < 2 or t0 < s[0] or t1 > s[-1]:
            span = f"{s[0]:.2f}-{s[-1]:.2f} s" if s else "no sample"
            return None, f"the gyro does not cover {t0:.2f}-{t1:.2f} s ({span})"
        gap = float(np.diff(s[_bracket(s, t0, t1)]).max(initial=0.0))
        if gap > self.cfg.max_gap_s:
            return None, f"the gyro has a gap of {gap:.2f} s within {t0:.2f}-{t1:.2f} s"
        (a0, v0), (a1, v1) = self._at(t0), self._at(t1)
        measured = a1 - a0
        var = v1 - v0 + (self.cfg.scale_sigma * measured) ** 2 + self.cfg.min_sigma**2
        return Turn(measured, t1 - t0, var), None

    def compare(self, turn: Turn, yaw: float, var: float) -> None:
        """Other sources say the robot turned ``yaw`` (variance ``var``) over ``turn``'s interval:
        what the gyro read beyond it is bias, to the precision of both."""
        w = turn.dt**2 / (turn.var + var)
        self._bias_info += w
        self._bias_sum += w * (turn.measured - yaw) / turn.dt

    @property
    def bias(self) -> float:
        """rad/s: the bias estimated from the comparisons so far (0, the prior, before any)."""
        return self._bias_sum / self._bias_info


def inflate(cov: np.ndarray, factors) -> np.ndarray:
    """``cov`` with its variances multiplied by ``factors`` (x, y, yaw), correlations kept."""
    d = np.sqrt(np.asarray(factors, float))
    return cov * d[:, None] * d[None, :]


def fuse(motions: list[Motion], turn: Turn | None = None, bias: float = 0.0) -> Motion:
    """The information-weighted mean of relative poses (in the tangent space, where one frame's
    small motion is nearly linear) and optionally a gyro turn ``turn.measured - bias * turn.dt``."""
    info = np.zeros((3, 3))
    vec = np.zeros(3)
    for m in motions:
        w = np.linalg.inv(m.cov)
        info += w
        vec += w @ se2.log(m.rel)
    if turn is not None:
        info[2, 2] += 1.0 / turn.var
        vec[2] += (turn.measured - bias * turn.dt) / turn.var
    if np.linalg.matrix_rank(info) < 3:
        raise ValueError("these sources do not fix x, y and yaw: a gyro needs learned or wheel")
    cov = np.linalg.inv(info)
    return Motion(se2.exp(cov @ vec), 0.5 * (cov + cov.T))
