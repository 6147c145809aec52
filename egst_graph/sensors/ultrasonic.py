"""The ultrasonic ring: single-echo sonars (DYP-A21 class) with their physics and timing.

One ping through the model:

1. The schedule fires the sensor at ``t``; its pose is the mount composed with the robot pose at
   ``t`` (the robot moves during a cycle, so the readings of one cycle come from different poses).
2. ``rays_per_cone`` rays sample the full cone. Each ray's echo amplitude is

       reflectivity * (exp(-(inc / specular_width)^2) + diffuse * cos(inc)) * g(phi)^2 * loss(r)

   (material lobe: smooth surfaces reflect like a mirror, so at oblique incidence the ping goes
   away; rough / porous ones also scatter some sound back) x (transducer gain ``g``, Gaussian in the
   off-axis angle ``phi``, once sending and once receiving) x (spherical spreading and air
   absorption over the round trip).
3. The first echo is the nearest ray hit whose amplitude clears the detection threshold
   (jittered per ping, so marginal targets flicker). Every wall stops sound, glass included;
   smoke does nothing to it.
4. The time of flight is converted with the speed of sound the sensor assumes, then noise,
   quantisation and the range limits (SPEC encoding: ``+inf`` nothing heard within range, ``-inf``
   nearer than ``min_range``), dropouts (``+inf``) and garbled readings (``nan``).
5. With the grouped schedule, a sensor may hear the echo of a group-mate's ping (crosstalk).
"""

from __future__ import annotations

import numpy as np

from egst_graph import se2
from egst_graph.config import UltrasonicConfig
from egst_graph.frames import PoseStream, RangeStream
from egst_graph.sensors.fan import cast_fans
from egst_graph.world import MATERIALS, World

# Air absorption of 40 kHz sound at room conditions, about 1.3 dB/m (ISO 9613-1), in nepers per metre.
_ABSORPTION_NP_PER_M = 0.15
# The receiver saturates up close: amplitudes are relative to a mirror on axis at this range.
_REFERENCE_RANGE = 2.0
# Per-ping log-normal jitter of the detection threshold (supply noise, ringing of the transducer).
_THRESHOLD_JITTER = 0.15
_FIRINGS_PER_CAST = 2048  # bounds the temporaries

_REFLECTIVITY = np.array([m.acoustic_reflectivity for m in MATERIALS])
_SPECULAR_WIDTH = np.radians([m.specular_width_deg for m in MATERIALS])
_DIFFUSE = np.array([m.diffuse for m in MATERIALS])


def speed_of_sound(temperature_c: float) -> float:
    """m/s in dry air (linear fit, good to 0.2 % between -20 and 50 C)."""
    return 331.3 + 0.606 * temperature_c


def firing_groups(cfg: UltrasonicConfig) -> list[list[int]]:
    """Sensors that fire in the same slot: one per sensor (sequential), or cones that do not overlap (grouped).

    Grouping is a greedy colouring of the overlap graph in sensor order: two sensors may share a
    slot when their facings differ by more than the cone angle.
    """
    n = cfg.ring.n_sensors
    if cfg.schedule == "sequential":
        return [[k] for k in range(n)]
    yaw = cfg.ring.sensor_yaws()
    overlap = np.abs(se2.wrap(yaw[:, None] - yaw[None, :])) <= np.radians(cfg.ring.fov_deg)
    groups: list[list[int]] = []
    for k in range(n):
        for g in groups:
            if not overlap[k, g].any():
                g.append(k)
                break
        else:
            groups.append([k])
    return groups


def firing_schedule(cfg: UltrasonicConfig, t_start: float, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    """Fire times ``(M,)`` and sensor indices ``(M,)`` inside ``[t_start, t_end)``, in time order.

    ``cycle_hz`` cycles per second (clock anchored at t = 0); the slots of one cycle are evenly spread.
    """
    groups = firing_groups(cfg)
    period = 1.0 / cfg.cycle_hz
    slot_time = np.concatenate([np.full(len(g), i * period / len(groups)) for i, g in enumerate(groups)])
    slot_sensor = np.concatenate([np.asarray(g, int) for g in groups])
    cycles = np.arange(np.floor(t_start / period) - 1, np.ceil(t_end / period) + 1)
    times = (cycles[:, None] * period + slot_time[None, :]).reshape(-1)
    sensor = np.tile(slot_sensor, len(cycles))
    keep = (times >= t_start) & (times < t_end)
    return times[keep], sensor[keep]


def simulate_ultrasonic(world: World, truth: PoseStream, cfg: UltrasonicConfig, t_start: float, t_end: float,
                        rng: np.random.Generator) -> RangeStream:
    """Every echo of the pings fired in ``[t_start, t_end)``, stamped at echo time, sorted by stamp."""
    fire, sensor = firing_schedule(cfg, t_start, t_end)
    ring = cfg.ring
    c_true, c_assumed = speed_of_sound(cfg.temperature_c), speed_of_sound(cfg.compensation_temperature_c)
    # Farthest true distance that can still read inside max_range after conversion and noise.
    horizon = ring.max_range * max(1.0, c_true / c_assumed) * 1.05 + 0.05
    poses = se2.compose(truth.at(fire), ring.mounts()[sensor])
    dist, bearing = np.empty(len(fire)), np.empty(len(fire))
    for lo in range(0, len(fire), _FIRINGS_PER_CAST):
        hi = lo + _FIRINGS_PER_CAST
        dist[lo:hi], bearing[lo:hi] = _first_echo(world, poses[lo:hi], cfg, horizon, rng)
    if cfg.schedule == "grouped" and cfg.crosstalk_prob > 0:
        dist = _crosstalk(fire, poses, dist, bearing, cfg.crosstalk_prob, rng)

    heard = np.isfinite(dist)
    r = dist * (c_assumed / c_true)
    r = r + rng.normal(size=len(r)) * (cfg.range_noise_const + cfg.range_noise_frac * np.where(heard, r, 0.0))
    if cfg.resolution > 0:
        r = np.round(r / cfg.resolution) * cfg.resolution
    r = np.where(r > ring.max_range, np.inf, r)
    r = np.where(r < ring.min_range, -np.inf, r)
    u = rng.random(len(r))
    r = np.where(u < cfg.dropout_prob, np.inf, r)
    r = np.where((u >= cfg.dropout_prob) & (u < cfg.dropout_prob + cfg.invalid_prob), np.nan, r)
    # Stamp = echo arrival; a sensor that hears nothing reports when its listening window closes.
    listen = 2.0 * ring.max_range / c_assumed
    stamps = fire + np.where(heard, 2.0 * dist / c_true, listen)
    order = np.argsort(stamps, kind="stable")
    return RangeStream(stamps[order], sensor[order], r[order])


def _first_echo(world: World, poses: np.ndarray, cfg: UltrasonicConfig, horizon: float,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """True distance ``(M,)`` of the first echo each ping hears (``inf``: nothing above threshold) and its world bearing."""
    n = cfg.rays_per_cone
    half = np.radians(cfg.ring.fov_deg) / 2.0
    phi = np.linspace(-half, half, n)
    angles = poses[:, 2:3] + phi[None, :]
    origins = np.broadcast_to(poses[:, None, :2], (len(poses), n, 2))
    hits = cast_fans(origins, angles, angles[:, 0], 2.0 * half / (n - 1), world.segments, horizon, poses[:, :2])
    mat = world.materials[np.maximum(hits.segment, 0)]
    inc = np.arccos(np.clip(hits.cos_incidence, 0.0, 1.0))
    lobe = np.exp(-((inc / _SPECULAR_WIDTH[mat]) ** 2)) + _DIFFUSE[mat] * hits.cos_incidence
    # Gain pattern g(phi) = exp(-k phi^2) with g(0) = 1, g(fov / 2) = edge_gain; squared: send and receive.
    gain2 = np.exp(2.0 * np.log(cfg.edge_gain) * (phi / half) ** 2)
    r = hits.distance
    loss = np.minimum(1.0, _REFERENCE_RANGE / r) * np.exp(-2.0 * _ABSORPTION_NP_PER_M * np.maximum(r - _REFERENCE_RANGE, 0.0))
    amplitude = _REFLECTIVITY[mat] * lobe * gain2[None, :] * loss
    threshold = cfg.detection_threshold * np.exp(_THRESHOLD_JITTER * rng.normal(size=(len(poses), 1)))
    heard = np.where(amplitude > threshold, r, np.inf)
    first = np.argmin(heard, axis=1)
    rows = np.arange(len(poses))
    return heard[rows, first], angles[rows, first]


def _crosstalk(fire: np.ndarray, poses: np.ndarray, dist: np.ndarray, bearing: np.ndarray, prob: float,
               rng: np.random.Generator) -> np.ndarray:
    """A sensor hears a random group-mate's echo path ``(|S_j P| + |P S_i|) / 2`` when that comes first."""
    group = np.concatenate([[0], np.cumsum(np.diff(fire) > 0)])  # pings fired together share a group
    first = np.searchsorted(group, group, side="left")
    size = np.searchsorted(group, group, side="right") - first
    local = np.arange(len(fire)) - first
    mate = first + (local + 1 + rng.integers(0, np.maximum(size - 1, 1))) % size
    listens = (size > 1) & (rng.random(len(fire)) < prob) & np.isfinite(dist[mate])
    # The point P that returned the mate's first echo.
    reach = np.where(listens, dist[mate], 0.0)
    echo_point = poses[mate, :2] + reach[:, None] * np.stack([np.cos(bearing[mate]), np.sin(bearing[mate])], axis=1)
    ghost = (dist[mate] + np.linalg.norm(echo_point - poses[:, :2], axis=1)) / 2.0
    return np.where(listens & (ghost < dist), ghost, dist)
