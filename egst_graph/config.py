"""Typed, validated configuration, loaded from YAML.

Every section is a frozen pydantic model with its defaults from ``../shared/SPEC.md``. A bad
value is reported as ``ConfigError`` naming the file, the dotted key and the allowed range, never
as a pydantic traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RingConfig(_Section):
    """Geometry of the ultrasonic ring (SPEC section 1)."""

    n_sensors: int = Field(12, ge=1, le=64)
    radius: float = Field(0.20, ge=0.0, le=2.0, description="mounting circle radius, m")
    fov_deg: float = Field(65.0, gt=0.0, lt=180.0, description="full cone angle")
    min_range: float = Field(0.50, ge=0.0, le=5.0)
    max_range: float = Field(5.00, gt=0.0, le=20.0)
    yaws_deg: tuple[float, ...] | None = Field(
        None, description="facing of each sensor; default: sensor k at -(k-1)*360/n deg (clockwise)"
    )

    @model_validator(mode="after")
    def _check(self) -> "RingConfig":
        if self.min_range >= self.max_range:
            raise ValueError(
                f"min_range ({self.min_range}) must be below max_range ({self.max_range})"
            )
        if self.yaws_deg is not None and len(self.yaws_deg) != self.n_sensors:
            raise ValueError(
                f"yaws_deg has {len(self.yaws_deg)} entries, n_sensors is {self.n_sensors}"
            )
        return self

    def sensor_yaws(self) -> np.ndarray:
        """Facing of every sensor in ``base_link``, radians."""
        if self.yaws_deg is not None:
            return np.radians(np.asarray(self.yaws_deg, float))
        return -np.arange(self.n_sensors) * (2.0 * np.pi / self.n_sensors)

    def mounts(self) -> np.ndarray:
        """(N, 3) mounting pose of every sensor in ``base_link``: on the circle, facing outward."""
        yaw = self.sensor_yaws()
        return np.stack([self.radius * np.cos(yaw), self.radius * np.sin(yaw), yaw], axis=-1)

    def frame_ids(self) -> list[str]:
        return [f"us_{k + 1:02d}" for k in range(self.n_sensors)]


class UltrasonicConfig(_Section):
    """The sensor model: physics and timing of single-echo sonars (DYP-A21 class)."""

    ring: RingConfig = RingConfig()
    cycle_hz: float = Field(3.0, gt=0.0, le=100.0, description="full cycles of the ring per second")
    schedule: Literal["sequential", "grouped"] = "sequential"
    rays_per_cone: int = Field(33, ge=3, le=257, description="rays sampled across the cone")
    edge_gain: float = Field(
        0.25,
        gt=0.0,
        le=1.0,
        description="transducer sensitivity at the cone edge, relative to the axis",
    )
    range_noise_const: float = Field(0.005, ge=0.0, le=0.5, description="1-sigma noise, m")
    range_noise_frac: float = Field(0.0015, ge=0.0, le=0.1, description="1-sigma noise per metre")
    resolution: float = Field(0.001, ge=0.0, le=0.1, description="output quantum, m (A21: 1 mm)")
    temperature_c: float = Field(20.0, ge=-40.0, le=80.0, description="air temperature")
    compensation_temperature_c: float = Field(
        20.0, ge=-40.0, le=80.0, description="temperature the sensor assumes for the speed of sound"
    )
    dropout_prob: float = Field(
        0.01, ge=0.0, le=1.0, description="echo missed: reported as no echo"
    )
    invalid_prob: float = Field(
        0.002, ge=0.0, le=1.0, description="garbled reading: reported as nan"
    )
    crosstalk_prob: float = Field(
        0.0, ge=0.0, le=1.0, description="chance that a group-mate's echo is heard"
    )
    detection_threshold: float = Field(
        0.14,
        gt=0.0,
        le=1.0,
        description="echo amplitude needed to trigger (relative to a mirror on axis at 2 m): a "
        "plaster wall at normal incidence fades to it at about 5.2 m, just past the A21's 5 m "
        "datasheet range for a flat target (0.08 before the near-field law of session 14: 6.4 m); "
        "calibrated against the UCI ring (README 'Against real ultrasonic data')",
    )


class HeatConfig(_Section):
    """Hot air of the simulator's ``heat`` condition: a fire's plume at the height of the ring, a
    hot core inside a warm halo, around a random free point; ambient (``temperature_c``) elsewhere.

    Only the speed of sound changes (``sim/air.py``). The temperatures are modelling choices for
    air near the floor beside a small fire, below the hot upper layer of a burning room (which
    reaches hundreds of degrees); the sensor keeps assuming ``compensation_temperature_c``.
    """

    core_temperature_c: float = Field(60.0, gt=-40.0, le=200.0, description="air in the core")
    core_radius: float = Field(1.0, gt=0.0, le=20.0, description="m")
    halo_temperature_c: float = Field(35.0, gt=-40.0, le=200.0, description="air in the halo")
    halo_radius: float = Field(2.5, gt=0.0, le=50.0, description="m, outer edge of the halo")

    @model_validator(mode="after")
    def _check(self) -> "HeatConfig":
        if self.halo_radius < self.core_radius:
            raise ValueError(
                f"halo_radius ({self.halo_radius}) must be at least core_radius ({self.core_radius})"
            )
        return self


class LidarConfig(_Section):
    """2-D LiDAR (RPLIDAR A2 class): 720 bins, 10 Hz."""

    n_beams: int = Field(720, ge=8, le=8192)
    rate_hz: float = Field(10.0, gt=0.0, le=100.0)
    min_range: float = Field(0.15, ge=0.0, le=5.0)
    max_range: float = Field(12.0, gt=0.0, le=100.0)
    range_noise: float = Field(0.01, ge=0.0, le=1.0, description="1-sigma, m")
    mount: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="base_link -> laser (x, y, yaw)"
    )


class SmokeConfig(_Section):
    """Smoke of the simulator's ``smoke`` and ``dense-smoke`` conditions, set by visibility.

    Visibility V (m) and the extinction coefficient sigma (1/m) are tied by the fire-safety
    convention V = C / sigma (README "Smoke and the LiDAR").
    """

    visibility_constant: float = Field(
        3.0,
        gt=0.0,
        le=20.0,
        description="C of V = C / sigma: 3 for light-reflecting signs (Jin; the FDS default), "
        "8 for light-emitting ones",
    )
    light_visibility: tuple[float, float] = Field(
        (5.0, 15.0),
        description="m, range each 'smoke' cloud draws its visibility from: the LiDAR still sees "
        "walls within a few metres (modelling choice, README)",
    )
    dense_visibility: tuple[float, float] = Field(
        (0.5, 1.0),
        description="m, range the room-filling 'dense-smoke' draws from: below the visibility at "
        "which a 2-D LiDAR loses the walls (README)",
    )
    backscatter: float = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description="chance that light scattered by the smoke before the surface comes back as an "
        "early return (modelling assumption, README)",
    )

    @model_validator(mode="after")
    def _check(self) -> "SmokeConfig":
        for key in ("light_visibility", "dense_visibility"):
            lo, hi = getattr(self, key)
            if not 0.0 < lo <= hi <= 1000.0:
                raise ValueError(f"{key} ({lo}, {hi}): need 0 < low <= high <= 1000 m")
        return self


class MocapConfig(_Section):
    rate_hz: float = Field(50.0, gt=0.0, le=1000.0)
    position_noise: float = Field(0.001, ge=0.0, le=0.1, description="1-sigma, m")
    yaw_noise: float = Field(0.002, ge=0.0, le=0.1, description="1-sigma, rad")


class WheelOdometryConfig(_Section):
    """Mecanum wheel odometry (DJI RoboMaster S1/EP class): four wheels in an X roller layout.

    Every run draws its own radius, per-wheel radius and base errors (``radius_error``,
    ``wheel_radius_mismatch`` and ``base_error`` are the 1-sigma of those draws); slip is a
    fraction of each body velocity, correlated over ``slip_correlation_s``. The spreads are set so
    that the odometry is no kinder than the CARMEN robots' (``eval.bench.odometry_drift``, README
    "Simulated odometry against real"); the ratios between the slip axes follow a Mecanum study.
    """

    rate_hz: float = Field(50.0, ge=20.0, le=1000.0, description="SPEC: at least 20 Hz")
    wheel_radius: float = Field(
        0.050,
        gt=0.0,
        le=0.5,
        description="m; RoboMaster S1/EP class Mecanum wheel, ~100 mm diameter (estimate, unverified)",
    )
    half_length: float = Field(
        0.100,
        gt=0.0,
        le=2.0,
        description="lx, m, wheel axle to centre along x; estimate from the EP's 200 mm wheelbase",
    )
    half_width: float = Field(
        0.100,
        gt=0.0,
        le=2.0,
        description="ly, m, wheel to centre along y; estimate from the EP's ~200 mm track",
    )
    ticks_per_rev: int = Field(
        8192 * 19,
        ge=1,
        le=10**7,
        description="encoder ticks per wheel turn; RoboMaster M3508 motor, 8192-count rotor encoder x "
        "~19:1 gearbox (estimate, unverified)",
    )
    radius_error: float = Field(
        0.01, ge=0.0, le=0.2, description="1-sigma relative wheel radius error per run (estimate)"
    )
    base_error: float = Field(
        0.06,
        ge=0.0,
        le=0.2,
        description="1-sigma relative effective (lx + ly) error per run (the rollers' contact "
        "points move across the wheel's width): set from the CARMEN logs' median yaw error per "
        "radian turned, 5.4 % (a 1-sigma of 6 % gives a median |error| of 4 %, the rest is slip)",
    )
    forward_slip: float = Field(
        0.01, ge=0.0, le=0.5, description="1-sigma slip, fraction of the forward speed (estimate)"
    )
    strafe_slip: float = Field(
        0.075,
        ge=0.0,
        le=0.5,
        description="1-sigma slip, fraction of the sideways speed: 7.5 x forward_slip, the ratio "
        "of lateral to rectilinear velocity loss (1.42 % to 0.19 %) of the Mecanum platform "
        "model in Hindawi J. Robotics 2018, 'Modeling and Kinematics Simulation of a Mecanum "
        "Wheel Platform in RecurDyn', Table 2",
    )
    yaw_slip: float = Field(
        0.046,
        ge=0.0,
        le=0.5,
        description="1-sigma slip, fraction of the yaw rate: 4.6 x forward_slip, that study's "
        "ratio of in-place rotation to rectilinear velocity loss (0.87 % to 0.19 %)",
    )
    slip_per_accel: float = Field(
        0.05,
        ge=0.0,
        le=5.0,
        description="extra slip fraction per m/s^2 of body acceleration (estimate)",
    )
    wheel_radius_mismatch: float = Field(
        0.007,
        ge=0.0,
        le=0.2,
        description="1-sigma relative radius error of each wheel on its own, per run (a rigid "
        "four-wheel chassis loads its wheels unequally, compressing the rollers unequally): the "
        "base then curves and crabs when it drives straight or strafes (1-sigma 2.5 x this rad/m "
        "at lx + ly = 0.2 m); set with yaw_slip_per_m from the CARMEN logs' median yaw error per metre "
        "(0.83 deg/m)",
    )
    yaw_slip_per_m: float = Field(
        0.035,
        ge=0.0,
        le=1.0,
        description="rad/m, 1-sigma yaw-rate slip per m/s of translation (the wheels slip "
        "unequally): with slip_correlation_s a heading random walk of about 2 x this^2 x speed x "
        "correlation rad^2/m, 0.001 at 0.4 m/s, above the CARMEN logs' median fitted 0.0008",
    )
    slip_correlation_s: float = Field(
        1.0,
        ge=0.0,
        le=60.0,
        description="s, correlation time of the slip (a floor patch, a load shift; estimate): "
        "0 = white per sample, which averages out",
    )


class ImuConfig(_Section):
    """MEMS IMU (Bosch BMI088, the RoboMaster development board's IMU): z gyro and accelerometer."""

    rate_hz: float = Field(100.0, ge=100.0, le=2000.0, description="SPEC: at least 100 Hz")
    mount: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="base_link -> imu_link (x, y, yaw)"
    )
    gyro_noise_density: float = Field(
        np.radians(0.014),
        ge=0.0,
        le=0.1,
        description="rad/s/sqrt(Hz), angle random walk; BMI088 typical 0.014 deg/s/sqrt(Hz) "
        "(Bosch datasheet BST-BMI088-DS001, confirmed by Bosch on its sensor forum)",
    )
    gyro_bias: float = Field(
        np.radians(1.0) / 3.0,
        ge=0.0,
        le=0.5,
        description="rad/s, 1-sigma per-run bias; BMI088 typical zero-rate offset +-1 deg/s "
        "(Bosch) read as 3 sigma",
    )
    gyro_bias_walk: float = Field(
        np.radians(2.0 / 3600.0),
        ge=0.0,
        le=0.01,
        description="rad/s/sqrt(s), bias random walk; from BMI088 bias stability 2 deg/h (estimate)",
    )
    gyro_scale_error: float = Field(
        0.01,
        ge=0.0,
        le=0.2,
        description="1-sigma per-run scale error (estimate: MEMS sensitivity tolerance ~1 %)",
    )
    accel_noise_density: float = Field(
        175e-6 * 9.80665,
        ge=0.0,
        le=0.1,
        description="m/s^2/sqrt(Hz); BMI088 accelerometer ~175 ug/sqrt(Hz) (datasheet figure, "
        "not re-verified here)",
    )


class RobotConfig(_Section):
    """Omnidirectional Mecanum base (Robomaster AI class)."""

    max_speed: float = Field(0.5, gt=0.0, le=5.0, description="m/s")
    max_accel: float = Field(0.8, gt=0.0, le=10.0, description="m/s^2")
    max_yaw_rate: float = Field(1.2, gt=0.0, le=10.0, description="rad/s")
    max_yaw_accel: float = Field(2.5, gt=0.0, le=50.0, description="rad/s^2")
    radius: float = Field(
        0.30, gt=0.0, le=2.0, description="footprint radius for collision checks, m"
    )
    clearance: float = Field(
        0.15, ge=0.0, le=2.0, description="extra margin kept from obstacles, m"
    )
    startup_still_s: float = Field(
        5.0,
        ge=0.0,
        le=600.0,
        description="s standing still at the start, where a robot's gyro is calibrated (estimate)",
    )


class MotionLimits(_Section):
    """The fastest any robot carrying the ring moves: a relative pose between two frames beyond
    these times the frame period is physically impossible, so it is not believed (twice the
    simulated base's :class:`RobotConfig` limits and more)."""

    max_speed: float = Field(2.0, gt=0.0, le=20.0, description="m/s")
    max_yaw_rate: float = Field(3.0, gt=0.0, le=50.0, description="rad/s")


class SimConfig(_Section):
    """One simulated recording."""

    world: str = "paper-room"
    duration: float = Field(60.0, gt=0.0, le=24 * 3600.0, description="s")
    seed: int = Field(0, ge=0)
    conditions: tuple[Literal["smoke", "glass", "foam", "metal", "dense-smoke", "heat"], ...] = ()
    ultrasonic: UltrasonicConfig = UltrasonicConfig()
    heat: HeatConfig = HeatConfig()
    lidar: LidarConfig = LidarConfig()
    mocap: MocapConfig = MocapConfig()
    robot: RobotConfig = RobotConfig()
    wheel_odometry: WheelOdometryConfig = WheelOdometryConfig()
    imu: ImuConfig = ImuConfig()


S = TypeVar("S", bound=BaseModel)


def _format_errors(err: ValidationError, source: str) -> str:
    lines = []
    for e in err.errors():
        key = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"]
        ctx = e.get("ctx") or {}
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif ctx:
            bounds = ", ".join(f"{k} {v}" for k, v in ctx.items() if k in ("ge", "gt", "le", "lt"))
            if bounds:
                msg = f"{msg} (allowed: {bounds}; got {e.get('input')!r})"
        lines.append(f"{source}: {key}: {msg}")
    return "\n".join(lines)


def build(model: type[S], data: dict[str, Any] | None, source: str = "config") -> S:
    """Validate ``data`` into ``model``; errors become ``ConfigError`` naming each bad key."""
    try:
        return model.model_validate(data or {})
    except ValidationError as err:
        raise ConfigError(_format_errors(err, source)) from None


def load_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    if data is not None and not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return data or {}


def load(model: type[S], path: str | Path, section: str | None = None) -> S:
    """Load ``model`` from a YAML file, optionally from one top-level ``section`` of it."""
    data = load_yaml(path)
    if section is not None:
        data = data.get(section, {})
    return build(model, data, source=str(path) + (f"[{section}]" if section else ""))
