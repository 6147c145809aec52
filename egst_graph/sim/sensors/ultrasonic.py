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
4. The time of flight runs through the air along the path: where the world has hot air
   (``World.heat``) sound is faster there, so the echo comes back sooner; the first echo is the
   earliest one. It is converted with the speed of sound the sensor assumes, then noise,
   quantisation and the range limits (SPEC encoding: ``+inf`` nothing heard within range, ``-inf``
   nearer than ``min_range``), dropouts (``+inf``) and garbled readings (``nan``).
5. A concave corner sends the ping back even from mirror-like walls (two specular bounces: a
   retro-reflector), so corners are heard where each wall alone would be missed.
6. With the grouped schedule, a sensor may hear the echo of a group-mate's ping (crosstalk).
"""

from __future__ import annotations

import numpy as np

from egst_graph import se2
from egst_graph.config import UltrasonicConfig
from egst_graph.frames import PoseStream, RangeStream
from egst_graph.schedule import firing_schedule
from egst_graph.sim.air import acoustic_length, hottest, speed_of_sound
from egst_graph.sim.raycast import Hits
from egst_graph.sim.sensors.fan import cast_fans, cast_rays
from egst_graph.sim.world import MATERIALS, World

# Air absorption of 40 kHz sound at room conditions, about 1.3 dB/m (ISO 9613-1), in nepers per metre.
_ABSORPTION_NP_PER_M = 0.15
# Amplitudes are relative to a mirror on axis at this range (the detection threshold's unit).
_REFERENCE_RANGE = 2.0
# Per-ping log-normal jitter of the detection threshold (supply noise, ringing of the transducer).
_THRESHOLD_JITTER = 0.15
_FIRINGS_PER_CAST = 2048  # bounds the temporaries

_REFLECTIVITY = np.array([m.acoustic_reflectivity for m in MATERIALS])
_SPECULAR_WIDTH = np.radians([m.specular_width_deg for m in MATERIALS])
_DIFFUSE = np.array([m.diffuse for m in MATERIALS])


def simulate_ultrasonic(
    world: World,
    truth: PoseStream,
    cfg: UltrasonicConfig,
    t_start: float,
    t_end: float,
    rng: np.random.Generator,
) -> RangeStream:
    """Every echo of the pings fired in ``[t_start, t_end)``, stamped at echo time, sorted by stamp."""
    fire, sensor = firing_schedule(cfg, t_start, t_end)
    ring = cfg.ring
    c_true, c_assumed = (
        speed_of_sound(cfg.temperature_c),
        speed_of_sound(cfg.compensation_temperature_c),
    )
    # Farthest true distance that can still read inside max_range after conversion and noise
    # (through the hottest air, where sound is fastest).
    c_fastest = speed_of_sound(hottest(world.heat, cfg.temperature_c))
    horizon = ring.max_range * max(1.0, c_fastest / c_assumed) * 1.05 + 0.05
    poses = se2.compose(truth.at(fire), ring.mounts()[sensor])
    dist, bearing = np.empty(len(fire)), np.empty(len(fire))
    for lo in range(0, len(fire), _FIRINGS_PER_CAST):
        hi = lo + _FIRINGS_PER_CAST
        dist[lo:hi], bearing[lo:hi] = _first_echo(world, poses[lo:hi], cfg, horizon, rng)
    if cfg.schedule == "grouped" and cfg.crosstalk_prob > 0:
        dist = _crosstalk(fire, poses, dist, bearing, cfg.crosstalk_prob, rng)

    r = dist * (c_assumed / c_true)  # dist: acoustic, i.e. c_true * time of flight / 2
    r = r + rng.normal(size=len(r)) * (
        cfg.range_noise_const + cfg.range_noise_frac * np.where(np.isfinite(r), r, 0.0)
    )
    if cfg.resolution > 0:
        r = np.round(r / cfg.resolution) * cfg.resolution
    r = np.where(r > ring.max_range, np.inf, r)
    r = np.where(r < ring.min_range, -np.inf, r)
    u = rng.random(len(r))
    r = np.where(u < cfg.dropout_prob, np.inf, r)
    r = np.where((u >= cfg.dropout_prob) & (u < cfg.dropout_prob + cfg.invalid_prob), np.nan, r)
    # Stamp = echo arrival; a sensor that hears nothing reports when its listening window closes.
    listen = 2.0 * ring.max_range / c_assumed
    stamps = fire + np.where(np.isfinite(dist) & ~np.isposinf(r), 2.0 * dist / c_true, listen)
    order = np.argsort(stamps, kind="stable")
    return RangeStream(stamps[order], sensor[order], r[order])


def _first_echo(
    world: World, poses: np.ndarray, cfg: UltrasonicConfig, horizon: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Acoustic distance ``(M,)`` (ambient speed of sound x time of flight / 2) of the first echo
    each ping hears (``inf``: nothing above threshold) and its world bearing."""
    n = cfg.rays_per_cone
    half = np.radians(cfg.ring.fov_deg) / 2.0
    phi = np.linspace(-half, half, n)
    angles = poses[:, 2:3] + phi[None, :]
    origins = np.broadcast_to(poses[:, None, :2], (len(poses), n, 2))
    hits = cast_fans(
        origins, angles, angles[:, 0], 2.0 * half / (n - 1), world.segments, horizon, poses[:, :2]
    )
    mat = np.append(world.materials, 0)[hits.segment]  # segment -1 (no hit) reads the padding
    inc = np.arccos(np.clip(hits.cos_incidence, 0.0, 1.0))
    lobe = np.exp(-((inc / _SPECULAR_WIDTH[mat]) ** 2)) + _DIFFUSE[mat] * hits.cos_incidence
    gain = _gain(phi, half, cfg.edge_gain)
    amplitude = (
        _REFLECTIVITY[mat] * lobe * gain[None, :] ** 2 * _loss(hits.distance)
    )  # gain: send and receive
    threshold = cfg.detection_threshold * np.exp(_THRESHOLD_JITTER * rng.normal(size=len(poses)))
    heard = np.where(amplitude > threshold[:, None], hits.distance, np.inf)
    if world.heat:  # the first echo is the earliest, not the nearest
        direction = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        heard = _acoustic(world, cfg.temperature_c, origins, direction, heard)
    first = np.argmin(heard, axis=1)
    rows = np.arange(len(poses))
    dist, bearing = heard[rows, first], angles[rows, first]
    corner, corner_bearing = _corner_echoes(
        world, poses, angles, hits, dist, gain, half, cfg, threshold, horizon
    )
    earlier = corner < dist
    return np.where(earlier, corner, dist), np.where(earlier, corner_bearing, bearing)


def _corner_echoes(
    world: World,
    poses: np.ndarray,
    angles: np.ndarray,
    hits: Hits,
    direct: np.ndarray,
    gain: np.ndarray,
    half: float,
    cfg: UltrasonicConfig,
    threshold: np.ndarray,
    horizon: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Echoes that bounce twice, mirror-like, and come back: a concave corner is a retro-reflector.

    Each ray is reflected specularly where it first hits, cast on, and reflected again; the echo
    is heard when that second mirror direction points back at the sensor (within the second
    surface's specular width) and clears the threshold after both reflections, the transducer
    gain at the sending and the arriving angle, and the loss over half the path. Reads half the
    acoustic path length. The return leg is taken as unobstructed (in a corner, it is). Returns
    the earliest such echo of every ping (``inf`` if none) and the bearing it arrives from.
    """
    out, out_bearing = np.full(len(poses), np.inf), np.zeros(len(poses))
    # Going out and back over two surfaces is never shorter than twice the first hit, so only rays
    # whose first hit is nearer than the ping's direct echo can beat it (in time: through the
    # fastest air), and their amplitude is at most reflectivity x sending gain x loss at that hit.
    fastest = speed_of_sound(cfg.temperature_c) / speed_of_sound(
        hottest(world.heat, cfg.temperature_c)
    )
    bound = (
        _REFLECTIVITY[np.append(world.materials, 0)[hits.segment]]
        * gain[None, :]
        * _loss(hits.distance)
    )
    ping, ray = np.nonzero(
        (hits.segment >= 0)
        & (hits.distance * fastest < direct[:, None])
        & (bound > threshold[:, None])
    )
    if len(ping) == 0:
        return out, out_bearing
    sensor = poses[ping, :2]
    d = np.stack([np.cos(angles[ping, ray]), np.sin(angles[ping, ray])], axis=1)
    seg1 = hits.segment[ping, ray]
    p1 = sensor + (hits.distance[ping, ray, None] - 1e-6) * d  # just in front of the surface
    d1 = _mirror(d, world.segments[seg1])
    second = cast_rays(p1, np.arctan2(d1[:, 1], d1[:, 0]), world.segments, 2.0 * horizon)
    ok = np.flatnonzero(second.segment >= 0)
    ping, ray, sensor, d, p1, d1 = ping[ok], ray[ok], sensor[ok], d[ok], p1[ok], d1[ok]
    seg1 = seg1[ok]
    seg2, r2 = second.segment[ok], second.distance[ok]
    p2 = p1 + r2[:, None] * d1
    d2 = _mirror(d1, world.segments[seg2])
    back = sensor - p2
    r_back = np.hypot(back[:, 0], back[:, 1])
    path = hits.distance[ping, ray] + r2 + r_back
    off_mirror = np.arccos(np.clip(np.sum(d2 * back, axis=1) / r_back, -1.0, 1.0))
    arrival = np.arctan2(
        -back[:, 1], -back[:, 0]
    )  # direction of the echo's source seen from the sensor
    m1, m2 = world.materials[seg1], world.materials[seg2]
    amplitude = (
        _REFLECTIVITY[m1]
        * _REFLECTIVITY[m2]
        * np.exp(-((off_mirror / _SPECULAR_WIDTH[m2]) ** 2))
        * gain[ray]
        * _gain(se2.wrap(arrival - poses[ping, 2]), half, cfg.edge_gain)
        * _loss(path / 2.0)
    )
    heard = np.flatnonzero((amplitude > threshold[ping]) & (path / 2.0 < horizon))
    reads = path[heard] / 2.0
    if world.heat:  # each leg through the air it crosses
        h, t = heard, cfg.temperature_c
        reads = (
            _acoustic(world, t, sensor[h], d[h], hits.distance[ping[h], ray[h]])
            + _acoustic(world, t, p1[h], d1[h], r2[h])
            + _acoustic(world, t, p2[h], back[h] / r_back[h, None], r_back[h])
        ) / 2.0
    np.minimum.at(out, ping[heard], reads)
    winner = reads == out[ping[heard]]
    out_bearing[ping[heard[winner]]] = arrival[heard[winner]]
    return out, out_bearing


def _acoustic(
    world: World, ambient_c: float, origins: np.ndarray, directions: np.ndarray, lengths: np.ndarray
) -> np.ndarray:
    """``air.acoustic_length`` of paths of any leading shape (``directions (..., 2)``, unit)."""
    shape = np.shape(lengths)
    return acoustic_length(
        world.heat,
        ambient_c,
        np.reshape(origins, (-1, 2)),
        np.reshape(directions, (-1, 2)),
        np.reshape(lengths, -1),
    ).reshape(shape)


def _mirror(d: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Directions ``d (K, 2)`` reflected specularly off the paired segments ``(K, 4)``."""
    e = segments[:, 2:] - segments[:, :2]
    n = np.stack([-e[:, 1], e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]
    return d - 2.0 * np.sum(d * n, axis=1, keepdims=True) * n


def _gain(phi: np.ndarray, half: float, edge_gain: float) -> np.ndarray:
    """Transducer sensitivity off axis: Gaussian, g(0) = 1, g(fov / 2) = edge_gain."""
    return np.exp(np.log(edge_gain) * (phi / half) ** 2)


def _loss(r: np.ndarray) -> np.ndarray:
    """Spherical spreading of a mirror's echo (its image source at twice the range: 1 / r) and air
    absorption, out and back, relative to the reference range. Nearer echoes are louder: a receiver
    that saturates still triggers, so near, off-axis and oblique echoes are heard (the real UCI
    ring hears its followed wall 30 deg off the normal 96-98 % of the time)."""
    with np.errstate(divide="ignore"):
        return (_REFERENCE_RANGE / r) * np.exp(-2.0 * _ABSORPTION_NP_PER_M * (r - _REFERENCE_RANGE))


def _crosstalk(
    fire: np.ndarray,
    poses: np.ndarray,
    dist: np.ndarray,
    bearing: np.ndarray,
    prob: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """A sensor hears a random group-mate's echo path ``(|S_j P| + |P S_i|) / 2`` when that comes first."""
    group = np.concatenate(
        [[0], np.cumsum(np.diff(fire) > 0)]
    )  # pings fired together share a group
    first = np.searchsorted(group, group, side="left")
    size = np.searchsorted(group, group, side="right") - first
    local = np.arange(len(fire)) - first
    mate = first + (local + 1 + rng.integers(0, np.maximum(size - 1, 1))) % size
    listens = (size > 1) & (rng.random(len(fire)) < prob) & np.isfinite(dist[mate])
    # The point P that returned the mate's first echo.
    reach = np.where(listens, dist[mate], 0.0)
    echo_point = poses[mate, :2] + reach[:, None] * np.stack(
        [np.cos(bearing[mate]), np.sin(bearing[mate])], axis=1
    )
    ghost = (dist[mate] + np.linalg.norm(echo_point - poses[:, :2], axis=1)) / 2.0
    return np.where(listens & (ghost < dist), ghost, dist)
