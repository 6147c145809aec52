"""Sensor physics on hand-made geometry with known answers."""

import numpy as np
import pytest

from egst_graph import schedule, se2
from egst_graph.config import LidarConfig, MocapConfig, RingConfig, UltrasonicConfig
from egst_graph.frames import PoseStream, scan_angles
from egst_graph.sim.raycast import cast
from egst_graph.sim.sensors import labels, lidar, mocap, ultrasonic
from egst_graph.sim.sensors.fan import cast_fans, cast_rays
from egst_graph.sim.world import (
    Smoke,
    World,
    circle_segments,
    extinction_from_visibility,
    material_id,
    polygon_segments,
    two_way_transmission,
)

QUIET = dict(
    range_noise_const=0.0, range_noise_frac=0.0, resolution=0.0, dropout_prob=0.0, invalid_prob=0.0
)


def one_sensor(**kw) -> UltrasonicConfig:
    """A single sensor at the robot centre facing +x."""
    return UltrasonicConfig(ring=RingConfig(n_sensors=1, radius=0.0, yaws_deg=(0.0,)), **kw)


def world(*walls: tuple[np.ndarray, str], smoke: tuple[Smoke, ...] = ()) -> World:
    segs = np.concatenate([np.atleast_2d(np.asarray(s, float)) for s, _ in walls])
    mats = np.concatenate([np.full(len(np.atleast_2d(s)), material_id(m)) for s, m in walls])
    return World("test", segs, mats, smoke)


def still(pose=(0.0, 0.0, 0.0)) -> PoseStream:
    return PoseStream(np.array([0.0, 100.0]), np.array([pose, pose], float))


def wall_at_x(x: float, material: str = "plaster"):
    return np.array([x, -20.0, x, 20.0]), material


def oblique_wall(material: str):
    """A wall through (2, 0) whose normal is 45 deg off the sensor axis."""
    return np.array([2.0 - 10.0, 10.0, 2.0 + 10.0, -10.0]), material


def ping(
    w: World,
    cfg: UltrasonicConfig,
    truth: PoseStream | None = None,
    seconds: float = 10.0,
    seed: int = 0,
):
    return ultrasonic.simulate_ultrasonic(
        w, truth or still(), cfg, 0.0, seconds, np.random.default_rng(seed)
    )


@pytest.mark.parametrize("d", [1.0, 2.5, 4.5])
def test_sensor_facing_wall_reads_its_distance_within_noise(d):
    cfg = one_sensor()
    r = ping(world(wall_at_x(d)), cfg, seconds=100.0).ranges
    ok = np.isfinite(r)
    assert ok.mean() > 0.95  # only dropouts (1 %) and garbled readings (0.2 %) are lost
    sigma = cfg.range_noise_const + cfg.range_noise_frac * d
    assert np.all(np.abs(r[ok] - d) < 5 * sigma + cfg.resolution)
    assert abs(np.mean(r[ok]) - d) < 3 * sigma / np.sqrt(ok.sum()) + cfg.resolution


@pytest.mark.parametrize("smooth", ["glass", "metal", "plaster"])
def test_oblique_smooth_wall_is_missed_but_rough_foam_is_heard(smooth):
    cfg = one_sensor(**QUIET)
    assert np.all(np.isposinf(ping(world(oblique_wall(smooth)), cfg).ranges))
    heard = ping(world(oblique_wall("foam_brick")), cfg).ranges
    assert np.isfinite(heard).mean() > 0.9
    # The nearest point of the wall inside the cone (edge ray, 1.45 m) to the axis hit (2 m).
    assert np.all((heard > 1.4) & (heard <= 2.0 + 1e-9))


def test_concave_corner_returns_the_ping_even_from_mirror_walls():
    # Two metal walls meeting at a right angle 2 m ahead, each 45 deg to the sensor axis.
    left, right = np.array([2.0, 0.0, -1.0, 3.0]), np.array([2.0, 0.0, -1.0, -3.0])
    cfg = one_sensor(**QUIET)
    assert np.all(np.isposinf(ping(world((left, "metal")), cfg).ranges))
    assert np.all(np.isposinf(ping(world((right, "metal")), cfg).ranges))
    r = ping(world((left, "metal"), (right, "metal")), cfg).ranges
    # A retro-reflector: the echo reads about the distance to the corner.
    assert np.all(np.abs(r - 2.0) < 0.05)
    # The same walls as a convex corner (the edge of a metal box) send every ray away: nothing.
    box_edge = world(
        (np.array([2.0, 0.0, 5.0, 3.0]), "metal"), (np.array([2.0, 0.0, 5.0, -3.0]), "metal")
    )
    assert np.all(np.isposinf(ping(box_edge, cfg).ranges))


def test_too_close_reads_minus_inf_and_empty_space_plus_inf():
    cfg = one_sensor(**QUIET)
    assert np.all(np.isneginf(ping(world(wall_at_x(0.3)), cfg).ranges))
    assert np.all(np.isposinf(ping(world(wall_at_x(-3.0)), cfg).ranges))  # wall behind the sensor
    assert np.all(np.isposinf(ping(world(wall_at_x(5.5)), cfg).ranges))  # beyond max_range
    empty = World("empty", np.zeros((0, 4)), np.zeros(0, int))
    assert np.all(np.isposinf(ping(empty, cfg).ranges))
    assert np.all(
        np.isposinf(
            lidar.simulate_lidar(
                empty, still(), LidarConfig(), 0.0, 0.5, np.random.default_rng(0)
            ).ranges
        )
    )


def test_dropouts_read_no_echo_and_garbled_readings_nan():
    cfg = one_sensor(**{**QUIET, "dropout_prob": 0.3, "invalid_prob": 0.2})
    r = ping(world(wall_at_x(2.0)), cfg, seconds=200.0).ranges
    assert abs(np.isposinf(r).mean() - 0.3) < 0.05 and abs(np.isnan(r).mean() - 0.2) < 0.05
    assert np.allclose(r[np.isfinite(r)], 2.0)


def test_nearest_object_in_cone_wins_even_off_axis():
    pole = circle_segments((1.5 * np.cos(np.radians(20)), 1.5 * np.sin(np.radians(20))), 0.1, 48)
    r = ping(world(wall_at_x(4.0), (pole, "wood")), one_sensor(**QUIET)).ranges
    assert np.all(np.abs(r - 1.4) < 0.02)
    # The same pole outside the cone (40 deg off axis) is not heard: the wall is.
    pole_out = circle_segments(
        (1.5 * np.cos(np.radians(40)), 1.5 * np.sin(np.radians(40))), 0.1, 48
    )
    r = ping(world(wall_at_x(4.0), (pole_out, "wood")), one_sensor(**QUIET)).ranges
    assert np.all(np.abs(r - 4.0) < 1e-6)


def test_wrong_temperature_compensation_scales_range():
    d = 3.0
    cfg = one_sensor(temperature_c=35.0, compensation_temperature_c=5.0, **QUIET)
    stream = ping(world(wall_at_x(d)), cfg)
    c_true, c_assumed = ultrasonic.speed_of_sound(35.0), ultrasonic.speed_of_sound(5.0)
    assert np.allclose(stream.ranges, d * c_assumed / c_true)
    fire, _ = schedule.firing_schedule(cfg, 0.0, 10.0)
    assert np.allclose(stream.stamps, fire + 2 * d / c_true)  # stamps are the true echo arrival


def test_readings_of_one_cycle_come_from_different_poses():
    # Twelve sensors all facing +x at the centre; the robot drives at 0.5 m/s towards a wall at x = 4
    # (nearer than 5 m, where a plaster wall's echo starts to fade into the threshold's jitter).
    ring = RingConfig(n_sensors=12, radius=0.0, yaws_deg=(0.0,) * 12)
    cfg = UltrasonicConfig(ring=ring, **QUIET)
    t = np.linspace(0.0, 4.0, 401)
    truth = PoseStream(t, np.stack([0.5 * t, 0 * t, 0 * t], axis=1))
    stream = ping(world(wall_at_x(4.0)), cfg, truth, seconds=3.0)
    assert np.all(np.diff(stream.stamps) >= 0)
    fire, sensor = schedule.firing_schedule(cfg, 0.0, 3.0)
    assert np.allclose(
        np.diff(fire[:12]), 1.0 / (3.0 * 12)
    )  # one slot per sensor, 3 cycles per second
    expected = 4.0 - 0.5 * fire
    order = np.argsort(fire + 2 * expected / ultrasonic.speed_of_sound(20.0), kind="stable")
    assert np.allclose(stream.ranges, expected[order])
    first_cycle = stream.ranges[stream.stamps < 1 / 3.0]
    assert first_cycle.max() - first_cycle.min() > 0.1  # the robot moved ~15 cm during the cycle


@pytest.mark.parametrize(
    "ring", [RingConfig(), RingConfig(n_sensors=8, fov_deg=40.0), RingConfig(n_sensors=16)]
)
def test_grouped_schedule_fires_only_non_overlapping_cones_together(ring):
    cfg = UltrasonicConfig(ring=ring, schedule="grouped")
    groups = schedule.firing_groups(cfg)
    assert sorted(k for g in groups for k in g) == list(range(ring.n_sensors))
    yaw = ring.sensor_yaws()
    for g in groups:
        for i in g:
            for j in g:
                if i != j:
                    assert abs(se2.wrap(yaw[i] - yaw[j])) > np.radians(ring.fov_deg)
    assert len(groups) < ring.n_sensors
    fire, sensor = schedule.firing_schedule(cfg, 0.0, 2.0)
    assert len(np.unique(fire)) == 2 * 3 * len(groups)  # 3 cycles per second, one slot per group
    assert len(fire) == 2 * 3 * ring.n_sensors
    if ring.n_sensors == 12:
        assert (
            len(groups) == 3
        )  # neighbours 30 and 60 deg apart overlap a 65 deg cone, 90 deg does not


def test_crosstalk_hears_group_mate_echo_path():
    # Sensor 0 faces a wall 1.8 m away, sensor 1 faces open space; they fire together.
    ring = RingConfig(n_sensors=2, radius=0.2, yaws_deg=(0.0, 180.0))
    w = world(wall_at_x(2.0))
    quiet = ping(w, UltrasonicConfig(ring=ring, schedule="grouped", **QUIET))
    assert np.all(np.isposinf(quiet.ranges[quiet.sensor == 1]))
    ghost = ping(w, UltrasonicConfig(ring=ring, schedule="grouped", crosstalk_prob=1.0, **QUIET))
    assert np.allclose(ghost.ranges[ghost.sensor == 1], (1.8 + 2.2) / 2)
    assert np.allclose(ghost.ranges[ghost.sensor == 0], 1.8)  # its own echo comes first


def room_lidar(material: str, seconds: float = 1.0, pose=(0.0, 0.0, 0.0)):
    room = polygon_segments(np.array([[-3.0, -3.0], [3.0, -3.0], [3.0, 3.0], [-3.0, 3.0]]))
    return lidar.simulate_lidar(
        world((room, material)), still(pose), LidarConfig(), 0.0, seconds, np.random.default_rng(0)
    )


def test_dark_foam_loses_most_lidar_beams_plaster_does_not():
    plaster, foam = room_lidar("plaster"), room_lidar("dark_foam")
    assert plaster.ranges.shape == (10, 720)
    assert np.isfinite(plaster.ranges).mean() > 0.9
    assert np.isfinite(foam.ranges).mean() < 0.15
    expected = 3.0 / np.maximum(np.abs(np.cos(plaster.angles)), np.abs(np.sin(plaster.angles)))
    ok = np.isfinite(plaster.ranges)
    assert np.all(np.abs(plaster.ranges - expected)[ok] < 5 * LidarConfig().range_noise)


def test_glass_stops_sound_but_not_light():
    w = world(wall_at_x(2.0, "glass"), wall_at_x(4.0))
    assert np.all(np.abs(ping(w, one_sensor(**QUIET)).ranges - 2.0) < 1e-9)
    scans = lidar.simulate_lidar(
        w, still(), LidarConfig(range_noise=0.0), 0.0, 1.0, np.random.default_rng(0)
    )
    a = scans.angles
    through = (np.abs(a) > np.radians(10)) & (np.abs(a) < np.radians(50))
    r = scans.ranges[:, through]
    assert np.isfinite(r).mean() > 0.9
    assert np.allclose(
        r[np.isfinite(r)], np.broadcast_to(4.0 / np.cos(a[through]), r.shape)[np.isfinite(r)]
    )
    normal = np.abs(a) < np.radians(2)  # within glass_normal_deg: the pane reflects straight back
    assert np.allclose(
        scans.ranges[:, normal][np.isfinite(scans.ranges[:, normal])],
        2.0 / np.cos(a[normal]).max(),
        atol=1e-3,
    )


def test_smoke_gives_early_lidar_returns_and_leaves_sound_unchanged():
    cloud = Smoke(np.array([[0.5, -2.0], [3.0, -2.0], [3.0, 2.0], [0.5, 2.0]]), extinction=2.0)
    clear, smoky = world(wall_at_x(4.0)), world(wall_at_x(4.0), smoke=(cloud,))
    cfg = LidarConfig(range_noise=0.0)
    a = lidar.simulate_lidar(clear, still(), cfg, 0.0, 2.0, np.random.default_rng(0))
    b = lidar.simulate_lidar(smoky, still(), cfg, 0.0, 2.0, np.random.default_rng(0))
    front = np.abs(a.angles) < np.radians(20)
    wall = 4.0 / np.cos(a.angles[front])
    rb = b.ranges[:, front]
    assert np.isfinite(a.ranges[:, front]).mean() > 0.9
    early = np.isfinite(rb) & (rb < wall - 0.1)
    assert early.mean() > 0.3 and np.all(rb[early] >= 0.5 - 1e-9)  # scattered inside the cloud
    # Crossing 2.5 m of smoke twice at 2 / m leaves exp(-10) of the light, far below the (12 / 4)^2
    # margin of a wall at 4 m: the wall is all but gone.
    assert (np.isfinite(rb) & (rb > wall - 0.1)).mean() < 0.01
    behind = np.abs(a.angles) > np.radians(120)  # beams that never enter the cloud are untouched
    assert np.isfinite(b.ranges[:, behind]).mean() == np.isfinite(a.ranges[:, behind]).mean() == 0.0
    cfg_us = one_sensor()
    assert np.array_equal(ping(clear, cfg_us).ranges, ping(smoky, cfg_us).ranges, equal_nan=True)


def slab(x0: float, x1: float, extinction: float, backscatter: float = 0.5) -> Smoke:
    """Smoke between x0 and x1, wide enough for every beam within 60 deg of +x."""
    return Smoke(
        np.array([[x0, -20.0], [x1, -20.0], [x1, 20.0], [x0, 20.0]]), extinction, backscatter
    )


def test_visibility_and_extinction_convert_with_the_sign_constant():
    assert extinction_from_visibility(3.0, 3.0) == 1.0  # light-reflecting signs: V = 3 / sigma
    assert extinction_from_visibility(0.5, 8.0) == 16.0  # light-emitting signs: V = 8 / sigma
    for v in (0.3, 1.0, 12.0):  # V = C / sigma is its own inverse
        assert np.isclose(extinction_from_visibility(extinction_from_visibility(v, 3.0), 3.0), v)
    with pytest.raises(ValueError, match="visibility"):
        extinction_from_visibility(0.0, 3.0)


def test_two_way_transmission_is_beer_lambert_out_and_back():
    assert np.isclose(two_way_transmission(2.0 * 1.5), np.exp(-6.0))  # sigma 2 /m over 1.5 m
    assert two_way_transmission(0.0) == 1.0


def test_wall_behind_smoke_returns_while_the_smoke_leaves_it_margin():
    # Wall at 4 m behind 2 m of smoke (x 1..3), no backscatter: a beam at angle a returns with
    # chance reflectivity x min(1, (12 / R)^2 exp(-2 sigma L)), R = 4 / cos a, L = 2 / cos a.
    sigma = 0.8
    cfg = LidarConfig(range_noise=0.0)
    w = world(wall_at_x(4.0), smoke=(slab(1.0, 3.0, sigma, backscatter=0.0),))
    scans = lidar.simulate_lidar(w, still(), cfg, 0.0, 20.0, np.random.default_rng(1))
    a = scans.angles
    front = np.abs(a) < np.radians(20)
    c = np.cos(a[front])
    expected = 0.98 * np.minimum(1.0, (12.0 / (4.0 / c)) ** 2 * np.exp(-2 * sigma * 2.0 / c))
    got = np.isfinite(scans.ranges[:, front]).mean(axis=0)
    n = len(scans.ranges)
    assert np.all(np.abs(got - expected) < 5 * np.sqrt(expected * (1 - expected) / n) + 1e-9)
    assert np.abs(got.mean() - expected.mean()) < 0.03 and 0.2 < expected.mean() < 0.5
    # Every return is the wall itself: no backscatter, no early returns.
    r = scans.ranges[:, front]
    assert np.allclose(
        r[np.isfinite(r)], np.broadcast_to(4.0 / np.cos(a[front]), r.shape)[np.isfinite(r)]
    )


def test_beam_in_dense_smoke_returns_early_or_not_at_all():
    # The robot stands in smoke of visibility 0.5 m (sigma 6 /m); the wall 3 m away is gone: its
    # echo keeps 16 exp(-36) of the threshold. Half of the beams read the smoke itself.
    cfg = LidarConfig(range_noise=0.0)
    sigma = extinction_from_visibility(0.5, 3.0)
    w = world(wall_at_x(3.0), wall_at_x(-3.0), smoke=(slab(-10.0, 10.0, sigma),))
    scans = lidar.simulate_lidar(w, still(), cfg, 0.0, 5.0, np.random.default_rng(2))
    r = scans.ranges
    early = np.isfinite(r) | np.isneginf(r)  # -inf: the smoke answered nearer than min_range
    assert abs(early.mean() - 0.5) < 0.02
    assert np.all(r[np.isfinite(r)] < 2.0)  # nothing from the walls (all >= 3 m)
    # Free paths are exponential with mean 1 / sigma: the share nearer than min_range is known.
    near = np.isneginf(r).sum() / early.sum()
    assert abs(near - (1 - np.exp(-sigma * cfg.min_range))) < 0.03


def test_beams_outside_the_smoke_are_unchanged():
    cfg = LidarConfig(range_noise=0.0)
    clear = world(wall_at_x(4.0), wall_at_x(-2.0))
    smoky = world(wall_at_x(4.0), wall_at_x(-2.0), smoke=(slab(1.0, 3.0, 6.0),))
    a = lidar.simulate_lidar(clear, still(), cfg, 0.0, 20.0, np.random.default_rng(3))
    b = lidar.simulate_lidar(smoky, still(), cfg, 0.0, 20.0, np.random.default_rng(3))
    behind = np.abs(a.angles) > np.radians(120)  # towards the wall at x = -2, away from the smoke
    wall = 2.0 / np.abs(np.cos(a.angles[behind]))
    for scans in (a, b):
        r = scans.ranges[:, behind]
        assert np.allclose(r[np.isfinite(r)], np.broadcast_to(wall, r.shape)[np.isfinite(r)])
    # The same return chance (0.98, plaster), only drawn from a longer stream.
    assert (
        abs(np.isfinite(a.ranges[:, behind]).mean() - np.isfinite(b.ranges[:, behind]).mean())
        < 0.02
    )


def test_labels_see_glass_and_stop_at_max_range():
    w = world(wall_at_x(2.0, "glass"), wall_at_x(-7.0))
    scan = labels.ideal_scans(w, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2]]))
    a = scan_angles()
    assert scan.shape == (2, 720)
    front = np.abs(a) < np.radians(60)
    assert np.allclose(scan[0, front], 2.0 / np.cos(a[front]))
    assert np.all(np.isposinf(scan[0, np.abs(a) > np.radians(120)]))  # the far wall is beyond 5 m
    # Turned left by 90 deg the glass is on the right: beam at -90 deg in base_link.
    assert np.isclose(scan[1, np.argmin(np.abs(a + np.pi / 2))], 2.0)


def test_lidar_beams_are_timed_so_a_turning_robot_skews_the_scan():
    w = world(wall_at_x(3.0))
    rate = 2.0  # rad/s: 0.2 rad over one revolution
    t = np.linspace(0.0, 2.0, 201)
    truth = PoseStream(t, np.stack([0 * t, 0 * t, rate * t], axis=1))
    cfg = LidarConfig(range_noise=0.0)
    scans = lidar.simulate_lidar(w, truth, cfg, 0.0, 0.1, np.random.default_rng(0))
    beam_t = scans.stamps[0] + np.arange(720) * scans.time_increment
    world_angle = rate * beam_t + scans.angles
    hits_wall = np.cos(world_angle) > 0.2
    r = scans.ranges[0]
    ok = hits_wall & np.isfinite(r)
    assert ok.sum() > 200
    assert np.allclose(r[ok], 3.0 / np.cos(world_angle[ok]))
    static = 3.0 / np.cos(scans.angles[ok])  # what an instantaneous scan at the stamp would read
    assert np.max(np.abs(r[ok] - static)) > 0.5


@pytest.mark.parametrize(
    "n_rays, step, stray",
    [(720, 2 * np.pi / 720, 0.05), (17, np.radians(65) / 16, 0.05), (33, np.radians(65) / 32, 0.0)],
)
def test_fan_cast_equals_plain_cast(n_rays, step, stray):
    rng = np.random.default_rng(3)
    segs = np.concatenate(
        [
            polygon_segments(np.array([[0, 0], [7, 0], [7, 5], [0, 5]], float)),
            circle_segments((2, 2), 0.3, 16),
            rng.random((30, 4)) * [7, 5, 7, 5],
        ]
    )
    f = 50
    centre = rng.random((f, 2)) * [6, 4] + 0.5
    spread, slack = rng.random(f) * stray, rng.random(f) * stray
    start = rng.uniform(-np.pi, np.pi, f)
    angles = (
        start[:, None] + np.arange(n_rays) * step + rng.uniform(-1, 1, (f, n_rays)) * slack[:, None]
    )
    th = rng.uniform(0, 2 * np.pi, (f, n_rays))
    origins = centre[:, None] + rng.random((f, n_rays, 1)) * spread[:, None, None] * np.stack(
        [np.cos(th), np.sin(th)], -1
    )
    got = cast_fans(origins, angles, start, step, segs, 4.0, centre, spread, slack)
    ref = cast(origins.reshape(-1, 2), angles.reshape(-1), segs, 4.0)
    assert np.array_equal(got.segment.reshape(-1), ref.segment)
    assert np.allclose(got.distance.reshape(-1), ref.distance)
    assert np.allclose(got.cos_incidence.reshape(-1), ref.cos_incidence)
    loose = cast_rays(origins.reshape(-1, 2), angles.reshape(-1), segs, 4.0)
    assert np.array_equal(loose.segment, ref.segment) and np.allclose(loose.distance, ref.distance)


def test_mocap_rate_and_millimetre_noise():
    cfg = MocapConfig()
    t = np.linspace(0, 20, 2001)
    truth = PoseStream(t, np.stack([0.1 * t, np.sin(t), 0.3 * t], 1))
    m = mocap.simulate_mocap(truth, cfg, 0.0, 10.0, np.random.default_rng(0))
    assert len(m.stamps) == 500 and np.allclose(np.diff(m.stamps), 1 / 50)
    err = m.poses - truth.at(m.stamps)
    err[:, 2] = se2.wrap(err[:, 2])
    assert np.allclose(
        err.std(0), [cfg.position_noise, cfg.position_noise, cfg.yaw_noise], rtol=0.15
    )
    assert np.abs(err.mean(0)).max() < 3e-4
