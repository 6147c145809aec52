"""The incremental mapper: one FrontendStep in, the pose graph and the map brought up to date.

Follow one frame through :meth:`Mapper.step`:

0. the step is checked (:func:`~egst_graph.frames.checked_frame`,
   :func:`~egst_graph.frames.check_step`): readings outside the ring's limits, scan beams that are
   no range, a relative pose that is not finite or faster than ``odometry.limits``, a covariance
   that is not positive definite are replaced (no motion with the fastest motion's covariance)
   and recorded as events, so nothing non-finite ever enters the graph or the map;
1. odometry: the front end's relative pose is composed onto the plain odometry (the paper's
   answer, ``backend: none``) and, with the graph on, added as a between factor from the previous
   pose with the learned covariance (or a fixed one);
2. scan-to-map: the frame's confident beams are registered on the local voxel map around the
   predicted pose; the result becomes a second between factor if a chi-square test against the
   odometry lets it through;
3. raw echoes: the ring's 12 readings are fitted to the same map through the cone model, gated
   the same way; and (``anchor``) the last few ring cycles' readings registered on a forward-model
   map of the recent past by a correlative search (:mod:`backend.anchor`), gated the same way;
4. iSAM2 takes the new factors (an indeterminant system is anchored and recorded, not fatal);
5. the scan goes into the local map and the occupancy grid at the new estimate;
6. every few frames the local submap is a keyframe for loop closure; a verified loop is a robust
   factor, after which the local map is rebuilt from the corrected poses;
7. with a ``window`` (live runs), the oldest frames leave the graph frozen: their poses kept,
   their scans in a frozen grid, their factors turned into priors on the frames kept, so memory
   and per-frame cost stay bounded however long the run.

Offline mapping is the same object driven over the whole recording, then :meth:`Mapper.finish`
runs batch Levenberg-Marquardt and rebuilds the occupancy grid at the optimised poses.
"""

from __future__ import annotations

import copy
from array import array
from collections import deque
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from pydantic import Field

from backend.anchor import Anchor, AnchorConfig
from backend.echo_factor import EchoConfig, EchoModel
from backend.forward_map import ForwardMapConfig, forward_map_of_stream
from backend.gyro_factor import (
    bias_key,
    bias_prior,
    bias_walk,
    freeze_turn,
    linear_turn,
    turn_factor,
)
from backend.loop_closure import LoopCloser, LoopConfig
from backend.motion import (
    Gyro,
    GyroConfig,
    Inflation,
    Motion,
    Turn,
    WheelConfig,
    WheelOdometry,
    fuse,
    inflate,
)
from backend.occupancy import GridConfig, OccupancyGrid
from backend.pose_graph import IndeterminantSystem, PoseGraph, chi2_ppf, key
from backend.scan_to_map import LocalMap, ScanMatcher, ScanToMapConfig, one_per_voxel
from egst_graph import se2
from egst_graph.config import MotionLimits, _Section
from egst_graph.frames import (
    FrontendStep,
    PoseStream,
    RangeStream,
    RingGeometry,
    check_step,
    checked_frame,
    has_return,
    polar_points,
    scan_angles,
)
from egst_graph.timing import StageTimer

Source = Literal["learned", "wheel", "imu"]


class OdometryConfig(_Section):
    """The mapper's ``odometry`` section: the front end's relative poses as between factors, and
    which odometry sources the run uses."""

    sources: tuple[Source, ...] | None = Field(
        None,
        description="learned (the front end), wheel (/odom), imu (/imu's gyro); null = every "
        "source the recording has",
    )
    covariance: Literal["learned", "fixed"] = Field(
        "learned", description="the front end's covariance, or fixed_sigmas"
    )
    fixed_sigmas: tuple[float, float, float] = Field(
        (0.06, 0.06, 0.035), description="x m, y m, yaw rad per frame"
    )
    # issue 13: chained over 30 frames the learned poses' NEES is 12.7 (x 3.9, y 4.7, yaw 2.4 per
    # axis; validation worlds, seed 100000), not 3. Held-out ablations, full learned + wheel + gyro:
    # none 0.107 m / 0.740 m (synthetic / real), those per-axis factors 0.097 / 0.544 (real F1 0.41
    # -> 0.32), yaw only x30 0.116 synthetic, translation only x10 0.081 / 0.435 (F1 0.451 / 0.451).
    # Ultrasonic only (stage 7 model) it cost: full 0.261 -> 0.264 m, F1 0.316 -> 0.289 synthetic,
    # 3.539 -> 3.690 m, F1 0.184 -> 0.169 real; so only next to wheel odometry or a gyro
    inflation: tuple[Inflation, Inflation, Inflation] = Field(
        (10.0, 10.0, 1.0),
        description="variance factors (x, y, yaw) on the learned covariance (covariance: learned) "
        "in a run with wheel odometry or a gyro: its errors are correlated over frames, so a "
        "covariance right per frame (NEES 3) is overconfident chained (30 frames: 12.7); "
        "translation x10 chosen on the held-out ablations",
    )
    kernel: Literal["none", "huber", "cauchy"] = Field(
        "none", description="robust kernel on odometry factors"
    )
    kernel_width: float = Field(
        2.0, gt=0.0, le=100.0, description="kernel threshold, standard deviations"
    )
    gap_s: float = Field(
        1.0, gt=0.0, le=60.0, description="a frame gap longer than this is a gap: motion unknown"
    )
    gap_sigmas: tuple[float, float, float] = Field(
        (0.5, 0.5, 0.5), description="per second of gap, m m rad"
    )
    limits: MotionLimits = Field(
        MotionLimits(),
        description="a relative pose faster than this is not believed: no motion, wide covariance",
    )


class MapperConfig(_Section):
    """Every ingredient of the back end, switchable for the ablation (``configs/map_default.yaml``).

    Each component's section lives beside it and is the one home of its defaults:
    :class:`~backend.scan_to_map.ScanToMapConfig`, :class:`~backend.echo_factor.EchoConfig`,
    :class:`~backend.loop_closure.LoopConfig`, :class:`~backend.occupancy.GridConfig`.
    """

    backend: Literal["none", "graph"] = Field(
        "graph", description="none = the paper's plain composition"
    )
    final_batch: bool = Field(
        True, description="batch Levenberg-Marquardt over the whole graph at the end"
    )
    # 30 min paper room: 0.1 against 0.01 takes the per-frame p95 from 13.1 to 9.5 ms for an
    # incremental ATE of 0.062 against 0.056 m (the offline batch at the end is not affected)
    relinearize_threshold: float = Field(
        0.1,
        gt=0.0,
        le=10.0,
        description="iSAM2: a pose's linearisation "
        "is redone when its update exceeds this (tangent units)",
    )
    window: int | None = Field(
        None,
        ge=10,
        le=10_000_000,
        description="frames kept in the pose graph; older "
        "ones are frozen, pose and map, so memory stays bounded (live); null = all (offline)",
    )
    odometry: OdometryConfig = OdometryConfig()
    wheel: WheelConfig = WheelConfig()
    gyro: GyroConfig = GyroConfig()
    scan_to_map: ScanToMapConfig = ScanToMapConfig()
    echo: EchoConfig = EchoConfig()
    anchor: AnchorConfig = AnchorConfig()
    loops: LoopConfig = LoopConfig()
    grid: GridConfig = GridConfig()


@dataclass(frozen=True)
class MapperStep:
    """What the mapper says after one frame."""

    index: int
    stamp: float
    pose: np.ndarray  # (3,) the back end's estimate now (map frame)
    cov: np.ndarray  # (3, 3)
    odom_pose: np.ndarray  # (3,) plain composition of the front end's motion (odom frame)
    odom_cov: np.ndarray  # (3, 3)
    step: FrontendStep  # the front end's step as the graph took it (checked: never a NaN)
    events: tuple[str, ...] = ()


@dataclass
class Counters:
    """How often each constraint was offered and taken, for run.json and the ablation."""

    scan_to_map_added: int = 0
    scan_to_map_gated: int = 0
    scan_to_map_failed: int = 0
    echo_added: int = 0
    echo_gated: int = 0
    echo_failed: int = 0
    anchor_added: int = 0
    anchor_gated: int = 0
    anchor_failed: int = 0
    loops_added: int = 0
    loops_rejected: int = 0
    indeterminant: int = 0
    gaps: int = 0
    wheel_added: int = 0
    wheel_missing: int = 0
    gyro_added: int = 0
    gyro_missing: int = 0


class Rows:
    """Fixed-shape rows in one growing float64 buffer, 8 bytes a number and no object per row:
    what the mapper keeps of every frame however long it runs. ``rows[i]`` is a copy;
    ``np.asarray(rows)`` is ``(N, *shape)``."""

    def __init__(self, *shape: int) -> None:
        self.shape, self._size = shape, int(np.prod(shape))
        self._data = array("d")

    def append(self, row) -> None:
        self._data.extend(np.asarray(row, float).ravel().tolist())

    def __len__(self) -> int:
        return len(self._data) // self._size

    def __getitem__(self, i: int) -> np.ndarray:
        if not -len(self) <= i < len(self):
            raise IndexError(f"row {i} of {len(self)}")
        i %= len(self)
        return np.array(self._data[i * self._size : (i + 1) * self._size]).reshape(self.shape)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return np.array(self._data, dtype=dtype or float).reshape(-1, *self.shape)


def _motion_back(rel: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """(N, 3) where the robot was ``fraction (N,)`` of the last frame's motion ``rel`` ago, seen
    from where it is now: Exp(-fraction * Log(rel)), constant twist over the frame."""
    xi = -fraction[:, None] * se2.log(rel)[None]
    vx, vy, w = xi[:, 0], xi[:, 1], xi[:, 2]
    small = np.abs(w) < 1e-9
    ws = np.where(small, 1.0, w)
    a = np.where(small, 1.0, np.sin(ws) / ws)  # sin(w)/w
    b = np.where(small, 0.0, (1.0 - np.cos(ws)) / ws)  # (1 - cos w)/w
    return np.stack([a * vx - b * vy, b * vx + a * vy, w], axis=1)


class Mapper:
    """The back end: drive it with :meth:`step`, read :meth:`trajectory` and :meth:`occupancy`.

    ``wheel`` and ``gyro`` are the classical odometry buffers (filled up front from a recording,
    or as messages arrive in a live run); ``learned`` says whether the front end's relative pose
    is a source too (its scans are always used).
    """

    def __init__(
        self,
        geometry: RingGeometry,
        config: MapperConfig | None = None,
        wheel: WheelOdometry | None = None,
        gyro: Gyro | None = None,
        learned: bool = True,
    ) -> None:
        self.cfg = config or MapperConfig()
        self.geometry = geometry
        self.wheel, self.gyro, self.learned = wheel, gyro, learned
        if not learned and wheel is None:
            raise ValueError(
                "odometry sources: without the learned front end the wheels must give the motion "
                "(a gyro fixes only the heading)"
            )
        self._missing: dict[str, bool] = {"wheel": False, "imu": False}  # last frame lacked it
        self._biases: list[int] = []  # gyro bias segments in the graph
        self.angles = scan_angles()
        c = self.cfg
        self.graph = (
            PoseGraph(True, c.relinearize_threshold, incremental_natives=True)
            if c.backend == "graph"
            else None
        )
        s = c.scan_to_map
        self.local_map = LocalMap(s.voxel_size, s.radius, s.points_per_voxel)
        self.matcher = ScanMatcher(s)
        self.echo = EchoModel(geometry, c.echo)
        self.anchor = Anchor(geometry, c.anchor)
        self.loops = LoopCloser(c.loops, self.matcher, geometry.max_range)
        self.grid = c.grid.new_grid()
        self._integrated_at: list[
            np.ndarray
        ] = []  # the pose each frame's scan went into the grid at
        self._readings = Rows(3)  # every raw reading once: stamp, sensor, range (grid.evidence)
        self._heard = np.full(geometry.n_sensors, -np.inf)  # the last reading's stamp per sensor
        self._echo_map: tuple[np.ndarray, OccupancyGrid] | None = None  # (poses, forward map)
        self.counters = Counters()
        self.timer = StageTimer()  # ms per frame of each back-end stage
        # (frame, measured step from k-1, covariance, accepted) of every scan-to-map match, when a
        # caller sets a list here (eval.bench.scan_to_map); None keeps nothing
        self.registrations: list[tuple[int, np.ndarray, np.ndarray, bool]] | None = None
        # (i, j, measured rel, covariance after cov_scale, accepted) of every loop add_loop tried,
        # when a caller sets a list here (eval.bench.loops); None keeps nothing
        self.loop_log: list[tuple[int, int, np.ndarray, np.ndarray, bool]] | None = None
        self.events: list[str] = []
        self.stamps = array("d")
        self.odom = Rows(3)  # the plain composition (odom frame) ...
        self.odom_covs = Rows(3, 3)  # ... and its covariance, every frame
        # Per frame from self._first on (all of them unless a window freezes the older ones):
        self._scans: list[tuple[np.ndarray, np.ndarray]] = []  # (ranges, confidence) float32
        self._points: list[np.ndarray] = []  # registration points, base_link
        self._first = (
            0  # frames before it are frozen: their poses here, their scans in _frozen_grid
        )
        self._frozen = Rows(3)  # x, y, yaw of each frozen frame
        self._frozen_grid = c.grid.new_grid()
        self._to_freeze: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = (
            deque()
        )  # (pose, ranges, conf)
        self._grid_first = 0  # self._first when the grid was last rebuilt
        self._last_loop = -(10**9)  # frame of the last accepted loop
        self._chi2_s2m = chi2_ppf(c.scan_to_map.gate, 3)
        self._chi2_echo = chi2_ppf(c.echo.gate, 3)
        self._chi2_anchor = chi2_ppf(c.anchor.gate, 3)

    # ---- one frame ---------------------------------------------------------------------------
    def step(self, fs: FrontendStep) -> MapperStep:
        k = len(self.stamps)
        fs = self._checked(fs, k)
        events = list(fs.events)
        learned = Motion(*self._odometry(fs, k, events))
        wheel, turn = self._classical(fs.frame.stamp, k, events)
        rel, rel_cov = self._fused(learned, wheel, turn, k, events)
        self._compose_odometry(rel, rel_cov, k)
        self.stamps.append(float(fs.frame.stamp))
        if self.cfg.grid.evidence != "scans":  # only an echo map needs the raw readings
            self._keep_readings(fs.frame)
        scan = np.asarray(fs.scan, np.float32), np.asarray(fs.confidence, np.float32)
        self._scans.append(scan)
        pts, w = self._registration_points(fs)
        self._points.append(pts)
        if self.cfg.anchor.enabled:
            self.anchor.add(k, fs.frame)

        if self.graph is None:
            pose, cov = self.odom[-1], self.odom_covs[-1]
        else:
            pose, cov = self._graph_step(k, fs, learned, rel, rel_cov, wheel, turn, pts, w, events)
        if self.graph is not None:
            with self.timer.stage("local_map"):
                self._grow_local_map(k)
        with self.timer.stage("occupancy"):
            self._integrate(pose, *scan)
            self._integrated_at.append(pose)
        if self.graph is not None and self.cfg.loops.enabled:
            with self.timer.stage("loops"):
                if k % self.cfg.loops.every == 0:
                    self._close_loops(k, pose, events)
                    pose = self.graph.pose(k)
        if self.graph is not None and self.cfg.window is not None:
            self._keep_window(self.cfg.window)
        self.events.extend(f"frame {k} (t={fs.frame.stamp:.2f}s): {e}" for e in events)
        return MapperStep(
            k,
            float(fs.frame.stamp),
            pose,
            cov,
            self.odom[-1],
            self.odom_covs[-1],
            fs,
            tuple(events),
        )

    def _keep_window(self, window: int) -> None:
        """Live runs: once a quarter window too many frames are in the graph, freeze the oldest
        (their pose stays as it is now, their scan goes into the frozen grid, a couple of frames
        per step so no frame pays for all of them)."""
        if len(self) - self._first > window + window // 4:
            with self.timer.stage("forget"):
                self._forget_before(len(self) - window)
        if self._to_freeze:
            with self.timer.stage("freeze"):
                self._freeze(2)

    def _forget_before(self, first: int) -> None:
        """Freeze frames ``self._first .. first - 1`` at their current estimates."""
        n = first - self._first
        poses = self.graph.estimate()[:n]
        for pose, (r, c) in zip(poses, self._scans[:n]):
            self._frozen.append(pose)
            self._to_freeze.append((pose, r, c))
        del self._scans[:n], self._points[:n], self._integrated_at[:n]
        self.graph.forget_before(first)
        self._first = first
        self.loops.refresh(self.trajectory())
        self.loops.thin_before(
            first, self.cfg.loops.frozen_spacing, self.cfg.loops.frozen_keyframes
        )

    def _freeze(self, most: int | None = None) -> None:
        """Integrate up to ``most`` (None: all) of the queued frozen scans into the frozen grid."""
        for _ in range(len(self._to_freeze) if most is None else min(most, len(self._to_freeze))):
            self._integrate(*self._to_freeze.popleft(), grid=self._frozen_grid)

    def pose_of(self, i: int) -> np.ndarray:
        """The current estimate of frame ``i``: frozen, or in the graph."""
        if i < self._first:
            return self._frozen[i]
        return self.graph.pose(i)

    def _checked(self, fs: FrontendStep, k: int) -> FrontendStep:
        """The step as the graph may take it (the fixed covariance, if configured, first)."""
        o = self.cfg.odometry
        frame, events = checked_frame(fs.frame, self.geometry)
        fs = replace(fs, frame=frame, events=fs.events + tuple(events))
        if o.covariance == "fixed":
            fs = replace(fs, rel_cov=np.diag(np.square(o.fixed_sigmas)))
        return check_step(fs, fs.frame.stamp - self.stamps[-1] if k else None, o.limits)

    def _odometry(
        self, fs: FrontendStep, k: int, events: list[str]
    ) -> tuple[np.ndarray, np.ndarray]:
        o = self.cfg.odometry
        rel, cov = fs.rel_pose, fs.rel_cov
        if o.covariance == "learned" and (self.wheel is not None or self.gyro is not None):
            cov = inflate(cov, o.inflation)
        if k > 0:
            dt = fs.frame.stamp - self.stamps[-1]
            if dt > o.gap_s:
                self.counters.gaps += 1
                events.append(
                    f"gap of {dt:.2f} s since the previous frame: motion treated as unknown"
                )
                cov = cov + np.diag(np.square(np.asarray(o.gap_sigmas) * dt))
        return rel, cov

    def _classical(
        self, stamp: float, k: int, events: list[str]
    ) -> tuple[Motion | None, Turn | None]:
        """Wheel motion and gyro turn since the previous frame (None where absent or unusable)."""
        if k == 0:
            return None, None
        t0 = self.stamps[-1]
        wheel = turn = None
        if self.wheel is not None:
            wheel, why = self.wheel.between(t0, stamp)
            self._note_missing("wheel", why, events)
        if self.gyro is not None:
            turn, why = self.gyro.turn(t0, stamp)
            self._note_missing("imu", why, events)
        return wheel, turn

    def _note_missing(self, source: str, why: str | None, events: list[str]) -> None:
        """Count a frame without ``source``; say so when it goes missing and when it is back."""
        if why is not None and source == "wheel":
            self.counters.wheel_missing += 1
        elif why is not None:
            self.counters.gyro_missing += 1
        if why is not None and not self._missing[source]:
            events.append(f"{why}: the frame goes on with the other odometry sources")
        elif why is None and self._missing[source]:
            events.append(f"{source} odometry is back")
        self._missing[source] = why is not None

    def _add_turn(self, k: int, turn: Turn, stamp: float) -> None:
        """The gyro factor k-1 -> k on the bias of this stamp's segment (a new segment: its bias
        variable, tied to the last one by the random walk, or to the datasheet prior)."""
        g, c = self.graph, self.cfg.gyro
        seg = self._segment(stamp)
        b = bias_key(seg)
        if not self._biases or self._biases[-1] != seg:
            if self._biases:
                last = bias_key(self._biases[-1])
                g.add_vector(b, g.vector(last))
                span = (seg - self._biases[-1]) * c.bias_segment_s
                g.add_factor(bias_walk(last, b, c.bias_walk * np.sqrt(span)))
            else:
                g.add_vector(b, np.array([self.gyro.bias]))
                g.add_factor(bias_prior(b, c.bias_sigma))
            self._biases.append(seg)
        i, j = key(k - 1), key(k)
        g.add_factor(
            turn_factor(i, j, b, turn),
            freeze=freeze_turn(i, j, b, turn),
            native=linear_turn(i, j, b, turn),
        )

    def _segment(self, stamp: float) -> int:
        """The gyro bias segment of ``stamp``."""
        return int((stamp - self.stamps[0]) // self.cfg.gyro.bias_segment_s)

    def _bias(self) -> float:
        """The gyro's bias now: the graph's latest estimate, or (plain composition, or before the
        graph has one) the gyro's comparison with the other sources."""
        if self.graph is not None and self._biases:
            return float(self.graph.vector(bias_key(self._biases[-1]))[0])
        return self.gyro.bias

    def _fused(
        self,
        learned: Motion,
        wheel: Motion | None,
        turn: Turn | None,
        k: int,
        events: list[str],
    ) -> tuple[np.ndarray, np.ndarray]:
        """The frame's motion from every source it has: the prediction, the plain composition and
        the reference that scan-to-map and the echoes are gated against."""
        if k == 0:
            return learned.rel, learned.cov
        motions = ([learned] if self.learned or wheel is None else []) + (
            [wheel] if wheel is not None else []
        )
        if not self.learned and wheel is None:
            events.append("no wheel odometry for this frame: the learned motion stands in")
        without_gyro = motions[0] if len(motions) == 1 else fuse(motions)
        if turn is None:
            return without_gyro.rel, without_gyro.cov
        fused = fuse(motions, turn, self._bias())
        self.gyro.compare(turn, without_gyro.rel[2], without_gyro.cov[2, 2])
        return fused.rel, fused.cov

    def _compose_odometry(self, rel: np.ndarray, rel_cov: np.ndarray, k: int) -> None:
        if k == 0:
            self.odom.append(np.zeros(3))
            self.odom_covs.append(np.zeros((3, 3)))
            return
        self.odom.append(se2.compose(self.odom[-1], rel))
        self.odom_covs.append(se2.propagate(self.odom_covs[-1], rel, rel_cov))

    def _registration_points(self, fs: FrontendStep) -> tuple[np.ndarray, np.ndarray]:
        """Confident beams as points in ``base_link``, one per voxel, with their confidence."""
        s = self.cfg.scan_to_map
        r, c = np.asarray(fs.scan, float), np.asarray(fs.confidence, float)
        ok = has_return(r, self.geometry.max_range) & (c >= s.min_confidence)
        pts = polar_points(r, self.angles, ok)
        first = one_per_voxel(pts, s.voxel_size)
        return pts[first], c[ok][first]

    def _graph_step(
        self,
        k: int,
        fs: FrontendStep,
        learned: Motion,
        rel: np.ndarray,
        rel_cov: np.ndarray,
        wheel: Motion | None,
        turn: Turn | None,
        pts: np.ndarray,
        w: np.ndarray,
        events: list[str],
    ) -> tuple[np.ndarray, np.ndarray]:
        g, o = self.graph, self.cfg.odometry
        if k == 0:
            g.add_pose(0, np.zeros(3))
            g.add_prior(0, np.zeros(3), np.eye(3) * 1e-8)
        else:
            prev = g.pose(k - 1)
            guess = se2.compose(prev, rel)
            g.add_pose(k, guess)
            if self.learned or wheel is None:
                g.add_between(k - 1, k, learned.rel, learned.cov, o.kernel, o.kernel_width)
            if wheel is not None:
                g.add_between(k - 1, k, wheel.rel, wheel.cov)
                self.counters.wheel_added += 1
            if turn is not None:
                self._add_turn(k, turn, fs.frame.stamp)
                self.counters.gyro_added += 1
            with self.timer.stage("scan_to_map"):
                guess = self._scan_to_map(k, prev, guess, rel, rel_cov, pts, w, wheel is not None)
            with self.timer.stage("echo"):
                self._echo(k, prev, guess, rel, rel_cov, fs.frame)
            with self.timer.stage("anchor"):
                self._anchor(k, prev, guess, rel, rel_cov)
        with self.timer.stage("isam2"):
            try:
                event = g.update()
            except IndeterminantSystem as err:
                self.counters.indeterminant += 1
                events.append(f"{err}; pose kept at its prediction, retried with the next frame")
                return g.pose(k), self.odom_covs[-1]
            if event is not None:
                self.counters.indeterminant += 1
                events.append(event)
            return g.pose(k), g.marginal_covariance(k)

    def _gated_between(
        self,
        k: int,
        prev: np.ndarray,
        pose: np.ndarray,
        cov: np.ndarray,
        rel: np.ndarray,
        rel_cov: np.ndarray,
        threshold: float,
    ) -> bool:
        """Add ``pose`` (a fix of frame k in the map) as a between factor from k-1 if it agrees with
        the odometry within ``threshold`` (squared Mahalanobis distance)."""
        measured = se2.between(prev, pose)
        m2 = float(se2.nees(rel[None], (rel_cov + cov)[None], measured[None])[0])
        if not np.isfinite(m2) or m2 > threshold:
            return False
        self.graph.add_between(k - 1, k, measured, cov)
        return True

    def _scan_to_map(self, k, prev, guess, rel, rel_cov, pts, w, wheels: bool) -> np.ndarray:
        s = self.cfg.scan_to_map
        if not s.enabled or k < s.warmup_frames or (wheels and not s.beside_wheels):
            return guess
        match = self.matcher.register(pts, w, self.local_map, guess)
        if match is None:
            self.counters.scan_to_map_failed += 1
            return guess
        cov = match.cov * s.cov_scale
        added = self._gated_between(k, prev, match.pose, cov, rel, rel_cov, self._chi2_s2m)
        if self.registrations is not None:
            self.registrations.append((k, se2.between(prev, match.pose), cov, added))
        if added:
            self.counters.scan_to_map_added += 1
            return match.pose
        self.counters.scan_to_map_gated += 1
        return guess

    def _echo(self, k, prev, guess, rel, rel_cov, frame) -> None:
        e = self.cfg.echo
        if not e.enabled or k < self.cfg.scan_to_map.warmup_frames:
            return
        near = self.local_map.near(guess[:2], self.geometry.max_range + 1.0)
        if len(near) < 3:
            return
        period = frame.stamp - self.stamps[k - 1]
        ages = frame.ages
        ranges = np.where(ages <= 1.5 * period, frame.ranges, np.nan)  # stale readings say nothing
        offsets = _motion_back(rel, np.where(np.isfinite(ages), ages, 0.0) / max(period, 1e-6))
        fit = self.echo.fit(
            ranges,
            guess,
            self.local_map.points()[near],
            lambda idx: self.local_map.normals(near[idx]),
            offsets,
        )
        if fit is None:
            self.counters.echo_failed += 1
            return
        if self._gated_between(
            k, prev, fit.pose, fit.cov * e.cov_scale, rel, rel_cov, self._chi2_echo
        ):
            self.counters.echo_added += 1
        else:
            self.counters.echo_gated += 1

    def _anchor(self, k, prev, guess, rel, rel_cov) -> None:
        if not self.cfg.anchor.enabled:
            return
        fix = self.anchor.fix(guess, self.pose_of)
        if fix is None:
            self.counters.anchor_failed += 1
        elif self._gated_between(k, prev, fix.pose, fix.cov, rel, rel_cov, self._chi2_anchor):
            self.counters.anchor_added += 1
        else:
            self.counters.anchor_gated += 1

    def _close_loops(self, k: int, pose: np.ndarray, events: list[str]) -> None:
        """Keyframe k: look for a loop, then remember k. The submap is the local map near the robot."""
        world = self.local_map.points()
        near = world[np.linalg.norm(world - pose[:2], axis=1) <= self.geometry.max_range]
        submap = se2.transform_points(se2.inverse(pose), near)
        quiet = k - self._last_loop >= self.cfg.loops.cooldown
        key = self.loops.keyframe(submap)
        loop = self.loops.detect(k, key, _PoseLookup(self.pose_of)) if quiet else None
        self.loops.add(k, key, pose)
        if loop is not None:
            self.add_loop(
                loop.i,
                loop.j,
                loop.rel,
                loop.cov,
                events,
                f"descriptor {loop.descriptor_distance:.2f}, inliers {loop.fitness:.0%}, "
                f"rms {loop.rms * 100:.1f} cm",
            )

    def add_loop(
        self,
        i: int,
        j: int,
        rel: np.ndarray,
        cov: np.ndarray,
        events: list[str] | None = None,
        why: str = "",
    ) -> bool:
        """A loop closure ``j`` seen from ``i`` as a Cauchy factor; False if, after optimisation,
        the kernel has over-ruled it (its residual is still beyond the 99 % chi-square bound)."""
        lp = self.cfg.loops
        events = self.events if events is None else events
        cov = cov * lp.cov_scale
        if i < self._first:  # a frozen keyframe: where it is now is a fixed point of the map
            self.graph.add_loop_prior(
                j, se2.compose(self.pose_of(i), rel), cov, "cauchy", lp.kernel_width
            )
        else:
            self.graph.add_loop(i, j, rel, cov, "cauchy", lp.kernel_width)
        self.graph.update()
        now = se2.between(self.pose_of(i), self.graph.pose(j))
        m2 = float(se2.nees(rel[None], cov[None], now[None])[0])
        rejected = m2 > chi2_ppf(0.99, 3)
        if self.loop_log is not None:
            self.loop_log.append((i, j, rel, cov, not rejected))
        if rejected:
            self.counters.loops_rejected += 1
            events.append(
                f"loop {i}->{j} over-ruled by the robust kernel (chi2 {m2:.1f}){': ' + why if why else ''}"
            )
            return False
        self.counters.loops_added += 1
        events.append(f"loop closed {i}->{j}{' (' + why + ')' if why else ''}")
        self._last_loop = j
        self._rebuild_local_map(len(self.stamps) - 1)
        self.loops.refresh(self.trajectory())
        return True

    def _grow_local_map(self, k: int) -> None:
        """Frame k's turn has passed: the scan ``skip_recent`` frames older joins the local map,
        at its current estimate."""
        j = k - self.cfg.scan_to_map.skip_recent
        if j >= self._first:
            self.local_map.add(self.graph.pose(j), self._points[j - self._first])

    def _rebuild_local_map(self, k: int) -> None:
        last = k - self.cfg.scan_to_map.skip_recent
        first = max(self._first, last + 1 - self.cfg.loops.rebuild_frames)
        self.local_map.rebuild(
            [(self.graph.pose(i), self._points[i - self._first]) for i in range(first, last + 1)]
        )

    def _integrate(
        self,
        pose: np.ndarray,
        ranges: np.ndarray,
        conf: np.ndarray,
        grid: OccupancyGrid | None = None,
    ) -> None:
        gc = self.cfg.grid
        grid = grid or self.grid
        w = np.where(conf >= gc.min_confidence, conf, 0.0)
        before = grid.outside
        grid.integrate(
            pose,
            ranges,
            self.angles,
            w,
            max_range=gc.max_range,
            inf_is_free=gc.free_beyond,
            free_margin=gc.free_margin,
        )
        if grid.outside and not before:
            self.events.append(
                f"the occupancy grid reached grid.max_extent ({gc.max_extent:g} m) at pose "
                f"({pose[0]:.1f}, {pose[1]:.1f}) m: what lies beyond is left out of the map"
            )

    # ---- results -----------------------------------------------------------------------------
    @property
    def sources(self) -> tuple[str, ...]:
        """The odometry sources this mapper uses."""
        used = {
            "learned": self.learned,
            "wheel": self.wheel is not None,
            "imu": self.gyro is not None,
        }
        return tuple(s for s, on in used.items() if on)

    def __len__(self) -> int:
        return len(self.stamps)

    def trajectory(self) -> np.ndarray:
        """(F, 3) the estimate of every frame so far."""
        if self.graph is None:
            return np.asarray(self.odom).reshape(-1, 3)
        return np.vstack([np.asarray(self._frozen), self.graph.estimate()])

    def finish(self) -> np.ndarray:
        """End of an offline run: batch optimisation (if configured), map rebuilt at the result."""
        if self.graph is not None and self.cfg.final_batch and len(self):
            self.graph.optimize()
        return self.trajectory()

    def _keep_readings(self, frame) -> None:
        """The frame's readings not kept yet (a frame repeats a sensor's last one until it
        answers again)."""
        new = np.flatnonzero(frame.stamps > self._heard)
        self._heard[new] = frame.stamps[new]
        for k in new:
            self._readings.append((frame.stamps[k], k, frame.ranges[k]))

    def occupancy(self, tol: float = 0.02) -> OccupancyGrid:
        """The output map at the current estimate, from ``grid.evidence``: the scans' grid
        (:meth:`scan_occupancy`), or the forward-model map of every raw reading at the sensor
        poses interpolated on the estimate at its stamp (with the scans' log-odds as its prior
        for ``both``); solved again only if a pose moved more than ``tol`` or frames came."""
        scans = self.scan_occupancy(tol)
        gc = self.cfg.grid
        if gc.evidence == "scans" or not len(self._readings):
            return scans
        traj = self.trajectory()
        if self._echo_map is not None:
            poses, fmap = self._echo_map
            if len(poses) == len(traj) and np.abs(poses[:, :2] - traj[:, :2]).max() <= tol:
                return fmap
        with self.timer.stage("echo_map"):
            prior = None
            if gc.evidence == "both":
                prior = copy.deepcopy(scans)
                prior.logodds *= gc.scan_weight
            readings = np.asarray(self._readings)
            stream = RangeStream(readings[:, 0], readings[:, 1].astype(int), readings[:, 2])
            fmap = forward_map_of_stream(
                stream,
                self.geometry,
                PoseStream(np.asarray(self.stamps), traj),
                ForwardMapConfig(resolution=gc.resolution),
                prior,
            ).grid
        self._echo_map = traj, fmap
        return fmap

    def scan_occupancy(self, tol: float = 0.02) -> OccupancyGrid:
        """The occupancy grid at the current estimate: rebuilt from every frame's scan if any pose
        moved more than ``tol`` since its scan went in (after a loop or the final optimisation).
        With a window, the frozen frames come from the frozen grid and the rest are rebuilt."""
        poses = (
            self.trajectory() if self.graph is None else self.graph.estimate()
        )  # frames from self._first
        if not len(poses):
            return self.grid
        moved = np.abs(poses[:, :2] - np.asarray(self._integrated_at)[:, :2]).max() > tol
        if moved or self._grid_first != self._first:
            self._freeze()
            if self._first:
                self.grid = copy.deepcopy(self._frozen_grid)
            else:
                self.grid.clear()
            for pose, (r, c) in zip(poses, self._scans):
                self._integrate(pose, r, c)
            self._integrated_at, self._grid_first = list(poses), self._first
        return self.grid


class _PoseLookup:
    """``poses[i]`` over the current estimate, without copying the whole trajectory."""

    def __init__(self, pose_of) -> None:
        self.pose_of = pose_of

    def __getitem__(self, i: int) -> np.ndarray:
        return self.pose_of(i)
