"""The project's core data types: what a recording holds and what one frame is.

A :class:`Recording` is what a bag holds (SPEC section 2), as arrays; :func:`assemble_frames`
turns its per-echo stream into :class:`UltrasonicFrame` s, one per cycle of the ring, which is
what the front end and back end consume. :class:`Truth` is what only a simulator knows
(SPEC: sidecar next to the bag).

Range encoding follows SPEC / REP 117 everywhere: ``+inf`` no echo within range, ``-inf`` closer
than ``min_range``, ``nan`` invalid. :func:`classify_ranges` brings raw readings outside a sensor's
own limits into that encoding; :func:`checked_frame` and :func:`check_step` make a frame and a
front end's answer safe for the back end (no NaN, no impossible motion), saying what they changed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from egst_graph import se2
from egst_graph.config import MotionLimits, RingConfig

SCAN_BEAMS = 720

# What classify_ranges did to a raw reading
KEPT, READ_TOO_CLOSE, READ_NO_ECHO, READ_INVALID = range(4)
ABSURD_RANGE = 2.0  # x max_range: a reading beyond it is no "nothing heard" but garbage
FRAME_TIMEOUT = 1.5  # cycle periods after the previous frame: the next one is cut anyway
DEAD_AFTER = 2  # frames a sensor missed in a row: no frame waits for it until it reports again
PD_MARGIN = 1e-9  # x trace: a covariance this far inside positive definite skips eigvalsh


def scan_angles(n_beams: int = SCAN_BEAMS) -> np.ndarray:
    """SPEC beam layout: beam j at yaw = -pi + j * 2 pi / n in ``base_link``."""
    return -np.pi + np.arange(n_beams) * (2.0 * np.pi / n_beams)


def has_return(ranges: np.ndarray, max_range: float = np.inf) -> np.ndarray:
    """Beams that saw something: finite, positive and within ``max_range``."""
    ranges = np.asarray(ranges, float)
    return np.isfinite(ranges) & (ranges > 0) & (ranges <= max_range)


def classify_ranges(
    ranges: np.ndarray, min_range: float, max_range: float
) -> tuple[np.ndarray, np.ndarray]:
    """Raw readings in SPEC / REP 117 encoding against the sensor's own limits, and what was done
    to each (``KEPT``, ``READ_TOO_CLOSE``, ``READ_NO_ECHO``, ``READ_INVALID``).

    ``+inf``, ``-inf``, ``nan`` and finite readings within ``[min_range, max_range]`` are kept. A
    finite reading in ``(0, min_range)`` is too close (``-inf``); one in ``(max_range,
    ABSURD_RANGE * max_range]`` no echo within range (``+inf``); zero, negative or beyond
    ``ABSURD_RANGE * max_range`` is no distance the sensor can measure: invalid (``nan``).
    """
    r = np.array(ranges, float)
    kind = np.full(r.shape, KEPT, np.int8)
    finite = np.isfinite(r)
    close = finite & (r > 0) & (r < min_range)
    beyond = finite & (r > max_range) & (r <= ABSURD_RANGE * max_range)
    invalid = finite & ((r <= 0) | (r > ABSURD_RANGE * max_range))
    for mask, value, code in (
        (close, -np.inf, READ_TOO_CLOSE),
        (beyond, np.inf, READ_NO_ECHO),
        (invalid, np.nan, READ_INVALID),
    ):
        r[mask], kind[mask] = value, code
    return r, kind


def reclassified_events(
    raw: np.ndarray,
    kind: np.ndarray,
    sensor: np.ndarray,
    frame_ids: tuple[str, ...],
    min_range: float,
    max_range: float,
) -> list[str]:
    """One line per kind of change :func:`classify_ranges` made: how many, an example, which sensors."""
    read_as = {
        READ_TOO_CLOSE: f"below min_range {min_range:g} m read as too close (-inf)",
        READ_NO_ECHO: f"beyond max_range {max_range:g} m read as no echo (+inf)",
        READ_INVALID: f"negative, zero or beyond {ABSURD_RANGE * max_range:g} m read as invalid (nan)",
    }
    events = []
    for code, what in read_as.items():
        hit = kind == code
        if hit.any():
            per = np.bincount(sensor[hit], minlength=len(frame_ids))
            who = ", ".join(f"{frame_ids[s]} x{per[s]}" for s in np.flatnonzero(per))
            events.append(
                f"{int(hit.sum())} range reading(s) {what} (REP 117), e.g. {raw[hit][0]:g} m: {who}"
            )
    return events


def polar_points(
    ranges: np.ndarray, angles: np.ndarray, keep: np.ndarray | None = None
) -> np.ndarray:
    """``(P, 2)`` end points of the beams in ``keep`` (default: those with a return), in the scan's frame."""
    ranges, angles = np.asarray(ranges, float), np.asarray(angles, float)
    keep = has_return(ranges) if keep is None else keep
    r, a = ranges[keep], angles[keep]
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


@dataclass(frozen=True)
class RingGeometry:
    """Where the sensors are and what they can see; what a learned model is tied to."""

    mounts: np.ndarray  # (N, 3) base_link -> us_XX
    fov: float  # full cone angle, rad
    min_range: float
    max_range: float
    frame_ids: tuple[str, ...]

    @classmethod
    def from_config(cls, ring: RingConfig) -> "RingGeometry":
        return cls(
            ring.mounts(),
            float(np.radians(ring.fov_deg)),
            ring.min_range,
            ring.max_range,
            tuple(ring.frame_ids()),
        )

    @property
    def n_sensors(self) -> int:
        return len(self.mounts)

    def mismatch(self, other: "RingGeometry", tol: float = 1e-3) -> str | None:
        """A sentence saying how ``other`` differs from this geometry, or None if they agree."""
        if self.n_sensors != other.n_sensors:
            return f"{other.n_sensors} sensors, expected {self.n_sensors}"
        if self.frame_ids != other.frame_ids:
            return f"sensor frame ids {list(other.frame_ids)}, expected {list(self.frame_ids)}"
        d = np.abs(self.mounts - other.mounts)
        d[:, 2] = np.abs(se2.wrap(self.mounts[:, 2] - other.mounts[:, 2]))
        worst = int(np.argmax(d.max(axis=1)))
        if d[worst, :2].max() > tol or d[worst, 2] > np.radians(0.5):
            return (
                f"sensor {self.frame_ids[worst]} mounted at {np.round(other.mounts[worst], 3).tolist()}, "
                f"expected {np.round(self.mounts[worst], 3).tolist()} (x, y, yaw)"
            )
        for name in ("fov", "min_range", "max_range"):
            a, b = getattr(self, name), getattr(other, name)
            if abs(a - b) > tol:
                return f"{name} {b:.4g}, expected {a:.4g}"
        return None

    def to_dict(self) -> dict[str, Any]:
        return {
            "mounts": self.mounts.tolist(),
            "fov": self.fov,
            "min_range": self.min_range,
            "max_range": self.max_range,
            "frame_ids": list(self.frame_ids),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RingGeometry":
        return cls(
            np.asarray(d["mounts"], float),
            float(d["fov"]),
            float(d["min_range"]),
            float(d["max_range"]),
            tuple(d["frame_ids"]),
        )


@dataclass(frozen=True)
class RangeStream:
    """Every echo, in time order: one ``sensor_msgs/Range`` message each."""

    stamps: np.ndarray  # (M,) s
    sensor: np.ndarray  # (M,) int, index into the ring
    ranges: np.ndarray  # (M,) m, SPEC encoding


@dataclass(frozen=True)
class LaserScans:
    """2-D LiDAR scans (``sensor_msgs/LaserScan``) in frame ``laser``; stamp = first beam's time."""

    stamps: np.ndarray  # (L,)
    ranges: np.ndarray  # (L, B); +inf = no return
    angle_min: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + np.arange(self.ranges.shape[1]) * self.angle_increment


@dataclass(frozen=True)
class PoseStream:
    """Timed planar poses, e.g. motion capture of ``base_link`` in ``world``."""

    stamps: np.ndarray  # (P,)
    poses: np.ndarray  # (P, 3)

    def at(self, t: np.ndarray) -> np.ndarray:
        return se2.interpolate(self.stamps, self.poses, t)


@dataclass(frozen=True)
class OdomStream:
    """Wheel odometry (``nav_msgs/Odometry``): the integrated pose of ``base_link`` in ``odom`` and
    the body twist, each with its planar covariance over (x, y, yaw)."""

    stamps: np.ndarray  # (T,) s
    poses: np.ndarray  # (T, 3) x, y, yaw in odom
    twists: np.ndarray  # (T, 3) vx, vy (m/s), yaw rate (rad/s) in base_link
    pose_covs: np.ndarray  # (T, 3, 3)
    twist_covs: np.ndarray  # (T, 3, 3)


@dataclass(frozen=True)
class ImuStream:
    """Inertial readings (``sensor_msgs/Imu``, no orientation) in ``imu_link``."""

    stamps: np.ndarray  # (T,) s
    angular_velocity: np.ndarray  # (T, 3) rad/s
    linear_acceleration: np.ndarray  # (T, 3) m/s^2, gravity included (+9.81 on z when level)
    angular_velocity_covs: np.ndarray  # (T, 3, 3)
    linear_acceleration_covs: np.ndarray  # (T, 3, 3)
    mount: np.ndarray = field(default_factory=lambda: np.zeros(3))  # base_link -> imu_link


@dataclass(frozen=True)
class UltrasonicFrame:
    """One cycle of the ring: the latest reading of every sensor when the cycle completed."""

    index: int
    stamp: float  # s, time the cycle completed (its last echo)
    ranges: np.ndarray  # (N,) SPEC encoding
    stamps: np.ndarray  # (N,) time of each reading; -inf where the sensor never reported

    @property
    def ages(self) -> np.ndarray:
        return self.stamp - self.stamps


@dataclass
class Recording:
    ring: RingGeometry
    ultrasonic: RangeStream
    lidar: LaserScans | None = None
    mocap: PoseStream | None = None
    lidar_mount: np.ndarray = field(default_factory=lambda: np.zeros(3))
    source: str = ""
    events: list[str] = field(default_factory=list)  # what the reader changed in the input, and why
    odom: OdomStream | None = None  # wheel odometry
    imu: ImuStream | None = None

    def frames(self) -> list[UltrasonicFrame]:
        return assemble_frames(self.ultrasonic, self.ring.n_sensors)


def assemble_frames(stream: RangeStream, n_sensors: int) -> list[UltrasonicFrame]:
    """Cut the echo stream into cycles, from the sensors that answer.

    A frame is emitted once every sensor still alive has reported since the previous frame, or,
    so that a silent sensor cannot stall the ring, at the first reading more than
    ``FRAME_TIMEOUT`` cycle periods after the previous frame (or after the stream's first
    reading). A sensor that missed ``DEAD_AFTER`` frames in a row (one silent from the start, one
    that died) is not waited for until it reports again: it costs two late frames, then the ring
    runs at its own rate. The period is the median over the sensors that report of the median
    spacing of their readings. A full ring gives one frame per cycle, at its last echo.
    """
    timeout = FRAME_TIMEOUT * _cycle_period(stream, n_sensors)
    latest_r = np.full(n_sensors, np.nan)
    latest_t = np.full(n_sensors, -np.inf)
    # plain Python per echo (a 10-minute recording has some 20 000): numpy per element is slower
    seen = [False] * n_sensors
    missed = [0] * n_sensors  # frames in a row without this sensor
    waiting = n_sensors  # sensors alive that have not reported since the last frame
    frames: list[UltrasonicFrame] = []
    stamps = np.asarray(stream.stamps, float).tolist()
    last_emit = stamps[0] if stamps else 0.0
    for t, k, r in zip(
        stamps, np.asarray(stream.sensor).tolist(), np.asarray(stream.ranges).tolist()
    ):
        latest_r[k], latest_t[k] = r, t
        if not seen[k]:
            seen[k] = True
            waiting -= missed[k] < DEAD_AFTER
        if waiting == 0 or t - last_emit > timeout:
            frames.append(UltrasonicFrame(len(frames), t, latest_r.copy(), latest_t.copy()))
            missed = [0 if s else m + 1 for s, m in zip(seen, missed)]
            seen = [False] * n_sensors
            waiting = sum(m < DEAD_AFTER for m in missed)
            last_emit = t
    return frames


def _cycle_period(stream: RangeStream, n_sensors: int) -> float:
    """Median over the sensors with at least three readings of the median spacing of theirs."""
    gaps = []
    for k in range(n_sensors):
        t = stream.stamps[stream.sensor == k]
        if len(t) > 2:
            gaps.append(np.median(np.diff(t)))
    return float(np.median(gaps)) if gaps else np.inf


@dataclass
class Truth:
    """What only the simulator knows, aligned to the ultrasonic frames (sidecar of a bag)."""

    frame_stamps: np.ndarray  # (F,)
    poses: np.ndarray  # (F, 3) true base_link pose at each frame stamp
    ideal_scans: np.ndarray  # (F, 720) every material visible, +inf beyond label range
    segments: np.ndarray  # (S, 4) world geometry
    materials: np.ndarray  # (S,)
    smoke: list[tuple[np.ndarray, float]] = field(default_factory=list)  # (polygon, extinction)
    meta: dict[str, Any] = field(default_factory=dict)  # world name, seed, config, version

    @property
    def rel_poses(self) -> np.ndarray:
        """Relative pose since the previous frame (zero for the first)."""
        return se2.relative_chain(self.poses)


@dataclass(frozen=True)
class FrontendStep:
    """What the front end says about one frame; the only thing the back end hears from it."""

    frame: UltrasonicFrame
    scan: np.ndarray  # (720,) generated ranges in base_link (SPEC beam layout), +inf = nothing
    confidence: np.ndarray  # (720,) per-beam confidence in [0, 1]
    rel_pose: np.ndarray  # (3,) motion since the previous frame (x, y, yaw), zero for the first
    rel_cov: np.ndarray  # (3, 3) its covariance in Pose2 tangent order
    events: tuple[str, ...] = ()  # what was wrong with the frame or the answer, and what was done


def checked_frame(frame: UltrasonicFrame, ring: RingGeometry) -> tuple[UltrasonicFrame, list[str]]:
    """``frame`` with its readings in SPEC encoding against the ring's limits
    (:func:`classify_ranges`), and what was changed. A frame of another ring or without a finite
    stamp is a ``ValueError``."""
    if len(frame.ranges) != ring.n_sensors or len(frame.stamps) != ring.n_sensors:
        raise ValueError(
            f"frame {frame.index} has {len(frame.ranges)} readings and {len(frame.stamps)} "
            f"stamps, the ring has {ring.n_sensors} sensors"
        )
    if not np.isfinite(frame.stamp):
        raise ValueError(f"frame {frame.index}: stamp {frame.stamp} is not finite")
    if _all_kept(frame.ranges, ring.min_range, ring.max_range):
        return frame, []
    ranges, kind = classify_ranges(frame.ranges, ring.min_range, ring.max_range)
    if not kind.any():
        return frame, []
    sensors = np.arange(ring.n_sensors)
    events = reclassified_events(
        np.asarray(frame.ranges, float),
        kind,
        sensors,
        ring.frame_ids,
        ring.min_range,
        ring.max_range,
    )
    return replace(frame, ranges=ranges), events


def fastest_motion_cov(dt: float | None, limits: MotionLimits) -> np.ndarray:
    """Covariance of a motion known only to be possible: one sigma = the fastest motion in ``dt``
    (an unknown or non-positive ``dt`` counts as one second)."""
    dt = dt if dt is not None and np.isfinite(dt) and dt > 0 else 1.0
    v, w = limits.max_speed * dt, limits.max_yaw_rate * dt
    return np.diag([v * v, v * v, w * w])


def check_step(step: FrontendStep, dt: float | None, limits: MotionLimits) -> FrontendStep:
    """``step`` as a back end may take it, with an event for each change.

    Scan beams that are neither a positive range nor ``+inf`` become ``+inf`` with confidence 0;
    confidences are clipped to [0, 1]. A relative pose that is not finite, or (``dt``: seconds
    since the previous frame, None for the first) faster than ``limits``, becomes no motion with
    :func:`fastest_motion_cov`; so does a covariance that is not finite and positive definite.
    Shapes other than (720,) scans and a (3,) / (3, 3) motion are a ``ValueError``.
    """
    scan, conf = np.asarray(step.scan, float), np.asarray(step.confidence, float)
    rel, cov = np.asarray(step.rel_pose, float), np.asarray(step.rel_cov, float)
    shapes = (scan.shape, conf.shape, rel.shape, cov.shape)
    if shapes != ((SCAN_BEAMS,), (SCAN_BEAMS,), (3,), (3, 3)):
        raise ValueError(
            f"frame {step.frame.index}: front-end answer of shapes {shapes} (scan, confidence, "
            f"motion, covariance), expected {((SCAN_BEAMS,), (SCAN_BEAMS,), (3,), (3, 3))}"
        )
    events = list(step.events)
    bad = ~((scan > 0) & np.isfinite(conf))
    n_bad = int(np.count_nonzero(bad))
    if n_bad:
        events.append(
            f"{n_bad} beam(s) of the generated scan not a positive range or +inf, or "
            f"without a finite confidence (e.g. {scan[bad][0]:g} m): left out"
        )
        scan = np.where(bad, np.inf, scan)
        conf = np.where(bad, 0.0, np.clip(conf, 0.0, 1.0))
    else:  # (np.where over nothing: a copy, in twice the time)
        scan, conf = scan.copy(), np.clip(conf, 0.0, 1.0)
    why = _impossible_motion(rel, dt, limits)
    if why is not None:
        events.append(f"front-end motion {why}: taken as no motion, covariance of the fastest one")
        rel, cov = np.zeros(3), fastest_motion_cov(dt, limits)
    elif not _positive_definite(cov):
        events.append(
            "front-end covariance not finite and positive definite: that of the fastest motion used"
        )
        cov = fastest_motion_cov(dt, limits)
    return replace(
        step, scan=scan, confidence=conf, rel_pose=rel, rel_cov=cov, events=tuple(events)
    )


def _impossible_motion(rel: np.ndarray, dt: float | None, limits: MotionLimits) -> str | None:
    """Why ``rel`` cannot be a motion of ``dt`` seconds within ``limits``, or None."""
    x, y, yaw = rel.tolist()  # (scalars: numpy's per element cost more than the check)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
        return f"not finite ({rel.tolist()})"
    if dt is None or not math.isfinite(dt) or dt <= 0:
        return None
    dist, turn = float(np.hypot(x, y)), abs(float(se2.wrap(yaw)))
    if dist > limits.max_speed * dt or turn > limits.max_yaw_rate * dt:
        return (
            f"{dist:.3g} m, {np.degrees(turn):.3g} deg in {dt:.3g} s is beyond "
            f"{limits.max_speed:g} m/s, {limits.max_yaw_rate:g} rad/s"
        )
    return None


def _all_kept(ranges: np.ndarray, min_range: float, max_range: float) -> bool:
    """True only if :func:`classify_ranges` keeps every reading (a frame's few readings, in
    scalars: a tenth of its time); False: it may not, ask it. A finite reading is kept only
    within [min_range, max_range]: beyond it, it is read as no echo or as invalid."""
    return all(
        not math.isfinite(r) or (r > 0 and min_range <= r <= max_range)
        for r in np.asarray(ranges, float).ravel().tolist()
    )


def _positive_definite(cov: np.ndarray) -> bool:
    """The rule: finite, and the smallest eigenvalue (``eigvalsh``) of its symmetric part > 0."""
    sym = 0.5 * (cov + cov.T)
    if _clearly_positive_definite(sym.tolist()):
        return True
    if not np.all(np.isfinite(cov)):
        return False
    return bool(np.linalg.eigvalsh(sym).min() > 0)


def _clearly_positive_definite(s: list[list[float]]) -> bool:
    """True only if the symmetric 3 x 3 ``s`` minus ``PD_MARGIN`` x its trace on the diagonal
    has positive LDL^T pivots (in scalars: a tenth of ``eigvalsh``'s time). Then its smallest
    eigenvalue is above about ``PD_MARGIN`` x its norm, far beyond ``eigvalsh``'s round-off
    (some 1e-15 x the norm): ``eigvalsh`` finds it positive too. False (nan and inf included):
    not certain, :func:`_positive_definite` asks ``eigvalsh``."""
    (a, b, c), (_, d, e), (_, _, f) = s
    m = PD_MARGIN * (a + d + f)
    if not m > 0:  # also nan
        return False
    p0 = a - m
    if not p0 > 0:
        return False
    p1 = d - m - b * b / p0
    if not p1 > 0:
        return False
    g = e - b * c / p0
    return f - m - c * c / p0 - g * g / p1 > 0  # (g * g: ** 2 raises on overflow)


class FrontEndLike(Protocol):
    """A front end as the pipeline and the live loop drive it: one :class:`FrontendStep` per frame."""

    geometry: RingGeometry

    def step(self, frame: UltrasonicFrame) -> FrontendStep: ...
