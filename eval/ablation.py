"""The ablation / comparison table: every method on the same held-out recordings, in one run.

``egst ablate --config configs/ablation.yaml --out DIR``. One recording's path through it:

1. it is simulated clean and in each degraded condition a row asks for (smoke, glass, foam: the
   same room and the same trajectory, only materials and smoke change);
2. every row runs its method on it (:data:`METHODS`): the ground truth itself, the LiDAR baseline,
   the sonar cone map at the true poses, or the mapping pipeline with the front end and one
   back-end configuration (``egst_graph.pipeline``);
3. :func:`score` measures the result by SPEC section 4 (``eval.metrics``): the trajectory at the
   ultrasonic frame stamps against the truth, the map (moved by the same alignment) against the
   observable walls, and the compute time per frame;
4. the numbers go to ``DIR/per_recording.json`` at once (an interrupted run keeps them); the mean
   per row to ``DIR/ablation.md`` and ``DIR/ablation.csv``; figures to ``DIR/figures/``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, model_validator

from backend.forward_map import ForwardMapConfig, forward_map_of_stream, sensor_poses
from backend.occupancy import OccupancyGrid
from egst_graph import se2
from egst_graph.atomic import atomic_write_text
from egst_graph.config import SimConfig, _Section, build, load_yaml
from egst_graph.frames import (
    FrontendStep,
    PoseStream,
    Recording,
    Truth,
    UltrasonicFrame,
    scan_angles,
)
from egst_graph.io.bag import read_bag
from egst_graph.io.outputs import write_run_json
from egst_graph.pipeline import (
    MappingRun,
    PipelineError,
    RunInfo,
    build_mapper,
    mapper_config,
    model_info,
)
from egst_graph.plot import plot_frame
from egst_graph.sim.simulate import simulate
from eval import figures
from eval.ablation_table import Row, csv_text, markdown
from eval.baselines.lidar import BaselineConfig, odometry_at, run_baseline, save_result
from eval.baselines.sonar_map import integrate_readings
from eval.metrics import TruthMap, score_run, truth_map
from frontend.baselines import KissIcpScanOdometry
from frontend.checkpoint import model_paths
from frontend.data import seen_by
from frontend.inference import DEFAULT_MODEL, FrontEnd
from frontend.oracle import OracleFrontEnd

Condition = Literal["clean", "smoke", "dense-smoke", "glass", "foam", "metal", "heat"]
MethodName = Literal[
    "truth",
    "ideal-scans",
    "scans-at-truth",
    "lidar",
    "sonar-cone",
    "forward-map",
    "paper",
    "kiss-icp",
    "full",
    "wheel",
    "wheel-imu",
    "fused",
    "full-wheel",
    "full-wheel-imu",
    "full-fused",
    "fixed-cov",
    "no-scan-to-map",
    "echo",
    "no-loops",
]


class AblationError(ValueError):
    """The ablation cannot run as configured (seeds used in training, a missing model, ...)."""


# --------------------------------------------------------------------------------------------
# Configuration


class RecordingSpec(_Section):
    """A recording to simulate (world, seed, duration), or a bag with its truth sidecar."""

    world: str | None = Field(
        None, description="a world name of egst_graph.sim.worlds (paper-room, series-1, ...)"
    )
    seed: int | None = Field(
        None, ge=0, description="world, trajectory and noise seed; one no model trained on"
    )
    duration: float = Field(60.0, gt=5.0, le=3600.0, description="simulated seconds")
    bag: str | None = Field(
        None, description="instead: a bag with its truth sidecar (e.g. egst carmen-to-bag)"
    )

    @model_validator(mode="after")
    def _one_source(self) -> "RecordingSpec":
        if (self.bag is None) == (self.world is None or self.seed is None):
            raise ValueError(
                "give either world and seed (a simulation) or bag (a recording), not both"
            )
        return self

    @property
    def name(self) -> str:
        return Path(self.bag).name if self.bag else f"{self.world}-{self.seed}"

    def describe(self) -> str:
        return (
            f"bag {self.bag}"
            if self.bag
            else f"{self.world} seed {self.seed} ({self.duration:g} s)"
        )


class SonarConfig(_Section):
    resolution: float = Field(0.05, gt=0.0, le=1.0, description="m per cell")
    no_echo_free: bool = Field(True, description="a silent sensor frees its whole cone")


class FigureConfig(_Section):
    enabled: bool = True
    frames: tuple[int, ...] = Field(
        (), description="Fig. 4 frames of the first recording; empty = 3 spread over it"
    )


DEFAULT_ROWS: dict[str, tuple[str, ...]] = {
    "truth": ("clean",),
    "ideal-scans": ("clean",),
    "lidar": ("clean", "foam", "glass", "smoke"),
    "sonar-cone": ("clean", "foam", "glass", "smoke"),
    "paper": ("clean",),
    "kiss-icp": ("clean",),
    "full": ("clean", "foam", "glass", "smoke"),
    "fixed-cov": ("clean",),
    "no-scan-to-map": ("clean",),
    "echo": ("clean",),
    "no-loops": ("clean",),
}


class AblationConfig(_Section):
    """``configs/ablation.yaml``: which recordings, which rows in which conditions, which models."""

    recordings: tuple[RecordingSpec, ...] = Field(..., min_length=1)
    frontend: str = Field(
        "default",
        description="default = the shipped model; a model path; or oracle "
        "(frontend/oracle.py, reads the truth: for tests, not a learned model)",
    )
    mapper: str | None = Field(
        None, description="back-end YAML (backend.mapper.MapperConfig); null = defaults"
    )
    rows: dict[MethodName, tuple[Condition, ...]] = Field(
        default_factory=lambda: dict(DEFAULT_ROWS), description="method: the conditions it runs in"
    )
    lidar: BaselineConfig = BaselineConfig()
    lidar_scan_every: int = Field(
        1,
        ge=1,
        le=100,
        description="the LiDAR baseline takes every n-th scan "
        "(1 = all, 10 Hz; 2 = 5 Hz, half the compute)",
    )
    sonar: SonarConfig = SonarConfig()
    figures: FigureConfig = FigureConfig()


def load_config(path: str | Path) -> AblationConfig:
    """The config; a relative ``mapper`` path is taken from the current folder, else from the folder
    above the config's (the repository root for ``configs/*.yaml``), so ``egst demo`` runs anywhere."""
    cfg = build(AblationConfig, load_yaml(path), str(path))
    if (
        cfg.mapper is not None
        and not Path(cfg.mapper).is_absolute()
        and not Path(cfg.mapper).exists()
    ):
        beside = Path(path).resolve().parent.parent / cfg.mapper
        if beside.is_file():
            cfg = cfg.model_copy(update={"mapper": str(beside)})
    return cfg


# --------------------------------------------------------------------------------------------
# Front ends


class FrontEnds:
    """Fresh front ends of the configured kind, one per run (a front end keeps a sliding window)."""

    def __init__(self, spec: str) -> None:
        self.spec = spec
        self.path: Path | None = None
        self.meta: dict[str, Any] = {}
        if spec != "oracle":
            path = DEFAULT_MODEL if spec == "default" else Path(spec)
            front = FrontEnd.load(path)  # a ModelFileError (ValueError) names a missing or bad file
            self.path, self.meta = model_paths(path)[0], front.meta
        self.description = self._describe()

    def make(self, rec: Recording, truth: Truth, seed: int):
        if self.path is None:
            return OracleFrontEnd(truth, rec.ring, seed=seed)
        return FrontEnd.load(self.path)

    def training_seeds(self) -> list[dict[str, Any]] | None:
        """The worlds and seeds each stage of the model trained and calibrated on (its
        model.json), or None where it does not say."""
        return seen_by(self.meta) or None

    def check_held_out(self, recordings: tuple[RecordingSpec, ...]) -> None:
        for seen in self.training_seeds() or []:
            for r in (r for r in recordings if r.bag is None):
                for split in ("train", "val"):
                    lo, hi = seen[split]
                    if r.world in seen["worlds"] and lo <= r.seed <= hi:
                        raise AblationError(
                            f"recording {r.name}: model {self.path} used seeds {lo}..{hi} of "
                            f"{r.world} for {split}; choose a held-out seed"
                        )

    def _describe(self) -> dict[str, Any]:
        """What run.json and the table's header say about the front end."""
        if self.path is None:
            return {
                "kind": "oracle-with-noise (frontend/oracle.py): reads the simulator's truth, "
                "NOT a learned model"
            }
        shipped = self.path.with_suffix("") == DEFAULT_MODEL
        return {
            "kind": "shipped model" if shipped else "model",
            **model_info(self.path),
            "training_seeds": self.training_seeds(),
        }


class KissIcpOdometry:
    """A front end whose motion comes from kiss-icp registering each generated scan on its own
    local map (frame to map, ``frontend.baselines.KissIcpScanOdometry``); scans and confidences
    stay the wrapped front end's."""

    def __init__(self, frontend, sigmas: tuple[float, float, float] = (0.06, 0.06, 0.035)):
        self.frontend, self.geometry = frontend, frontend.geometry
        self.odom, self.pose = KissIcpScanOdometry(self.geometry.max_range), np.eye(4)
        self.cov = np.diag(
            np.square(sigmas)
        )  # kiss-icp gives none; the plain composition ignores it

    def step(self, frame: UltrasonicFrame) -> FrontendStep:
        s = self.frontend.step(frame)
        before, self.pose = self.pose, self.odom.register(np.asarray(s.scan, float))
        rel = se2.from_matrix(np.linalg.solve(before, self.pose))
        return FrontendStep(frame, s.scan, s.confidence, rel, self.cov)


class TrueMotion:
    """A front end whose motion is the true one between frames (the simulator's truth): the
    wrapped front end's scans at the true poses, the mapping ceiling of the scans alone."""

    def __init__(self, frontend, truth: Truth) -> None:
        self.frontend, self.geometry, self.truth = frontend, frontend.geometry, truth
        self.last: np.ndarray | None = None

    def step(self, frame: UltrasonicFrame) -> FrontendStep:
        s = self.frontend.step(frame)
        t = self.truth
        pose = se2.interpolate(t.frame_stamps, t.poses, np.array([frame.stamp]))[0]
        rel = np.zeros(3) if self.last is None else se2.between(self.last, pose)
        self.last = pose
        return FrontendStep(frame, s.scan, s.confidence, rel, np.eye(3) * 1e-8)


# --------------------------------------------------------------------------------------------
# Methods: one recording in one condition in, an estimate out


@dataclass
class Case:
    """One recording in one condition, with what every method needs."""

    spec: RecordingSpec
    condition: str
    rec: Recording
    truth: Truth
    walls: TruthMap  # the truth map cells, and those observable from the true path
    out: Path  # this case's run folders
    cfg: AblationConfig
    frontends: FrontEnds
    on_progress: Callable[[int, int], None] | None = None


@dataclass
class Estimate:
    """What a method produced: poses, the map's occupied cells (both in its own frame) and timings."""

    stamps: np.ndarray  # (T,)
    poses: np.ndarray  # (T, 3)
    occupied: np.ndarray  # (P, 2)
    frame_ms: np.ndarray | None = None  # (F,) compute per input frame; None for references
    input_hz: float = float("nan")  # the rate its input frames arrive at
    scans: tuple[np.ndarray, np.ndarray] | None = None  # generated (F, 720) ranges and confidences
    info: dict[str, Any] = field(default_factory=dict)


def _rate(stamps: np.ndarray) -> float:
    return (len(stamps) - 1) / float(stamps[-1] - stamps[0]) if len(stamps) > 1 else float("nan")


def run_truth(case: Case) -> Estimate:
    """The reference itself: true poses, the observable truth cells as the map (F1 1 by definition)."""
    return Estimate(case.truth.frame_stamps, case.truth.poses, case.walls.observed())


def run_ideal_scans(case: Case) -> Estimate:
    """The ideal 360 deg label scans (5 m) into the occupancy grid at the true poses: the best map
    this grid and metric give a perfect scan generator with perfect odometry."""
    grid = OccupancyGrid(case.cfg.sonar.resolution)
    angles = scan_angles()
    for pose, scan in zip(case.truth.poses, case.truth.ideal_scans):
        grid.integrate(pose, scan, angles, max_range=case.rec.ring.max_range)
    return Estimate(case.truth.frame_stamps, case.truth.poses, grid.occupied_points())


def run_lidar(case: Case) -> Estimate:
    lidar = case.rec.lidar
    if lidar is None or len(lidar.stamps) < 3:
        raise AblationError(f"{case.spec.name}: the recording has no LiDAR scans")
    every = slice(None, None, case.cfg.lidar_scan_every)
    stamps = lidar.stamps[every]
    odom = case.rec.odom  # the robot's odometry as the motion prior, as Cartographer takes it
    res = run_baseline(
        stamps,
        lidar.ranges[every],
        lidar.angles,
        case.cfg.lidar,
        case.rec.lidar_mount,
        progress=case.on_progress,
        odometry=None if odom is None else odometry_at(odom, stamps),
    )
    save_result(res, case.out / "lidar")
    return Estimate(
        res.stamps,
        res.poses,
        res.grid.occupied_points(),
        res.frame_ms,
        _rate(res.stamps),
        info=res.summary(),
    )


def run_forward_map(case: Case) -> Estimate:
    """Every reading into one forward-model map at the true poses (mocap, 50 Hz). A batch solve
    over the whole recording, not a per-frame update: its compute is the solve's wall time
    (``info["solve_s"]``), with no per-frame timing."""
    rec, truth = case.rec, case.truth
    trajectory = rec.mocap if rec.mocap is not None else PoseStream(truth.frame_stamps, truth.poses)
    t0 = time.perf_counter()
    result = forward_map_of_stream(
        rec.ultrasonic, rec.ring, trajectory, ForwardMapConfig(resolution=case.cfg.sonar.resolution)
    )
    solve_s = time.perf_counter() - t0
    stamps = truth.frame_stamps
    return Estimate(
        stamps,
        trajectory.at(stamps),
        result.occupied_points(),
        info={"solve_s": solve_s, "sweeps": result.sweeps},
    )


def run_sonar_cone(case: Case) -> Estimate:
    """Every reading into a sonar cone map at the true poses (mocap, 50 Hz), timed per frame."""
    rec, truth = case.rec, case.truth
    trajectory = rec.mocap if rec.mocap is not None else PoseStream(truth.frame_stamps, truth.poses)
    us = rec.ultrasonic
    poses = sensor_poses(us, rec.ring, trajectory)
    grid = OccupancyGrid(case.cfg.sonar.resolution)
    # each frame integrates the readings that arrived since the previous one
    ends = np.searchsorted(us.stamps, truth.frame_stamps, side="right")
    frame_ms = np.zeros(len(ends))
    for k, (lo, hi) in enumerate(zip(np.r_[0, ends[:-1]], ends)):
        t0 = time.perf_counter()
        integrate_readings(
            grid, us.ranges[lo:hi], poses[lo:hi], rec.ring, case.cfg.sonar.no_echo_free
        )
        frame_ms[k] = 1e3 * (time.perf_counter() - t0)
    stamps = truth.frame_stamps
    return Estimate(stamps, trajectory.at(stamps), grid.occupied_points(), frame_ms, _rate(stamps))


def run_pipeline(case: Case, row: str, switches: dict[str, Any], wrap=None) -> Estimate:
    """One run of the mapping pipeline (front end + back end), outputs in ``case.out / row``."""
    torch.set_num_threads(1)  # SPEC: compute time per frame on one CPU core
    rec = case.rec
    front = case.frontends.make(rec, case.truth, case.spec.seed or 0)
    why = front.geometry.mismatch(rec.ring)
    if why is not None:
        raise PipelineError(
            f"{case.spec.name}: the sensor ring does not match the front end's: {why}"
        )
    if wrap is not None:
        front = wrap(front)
    cfg = mapper_config(case.cfg.mapper, **{"odometry": "learned", **switches})
    mapper, odometry_events = build_mapper(rec, cfg)
    if set(mapper.sources) != set(cfg.odometry.sources):  # a row must be what its name says
        raise AblationError(
            f"{case.spec.name}: row {row} needs odometry {list(cfg.odometry.sources)}: "
            + "; ".join(odometry_events)
        )
    run = MappingRun(
        front,
        mapper,
        case.out / row,
        RunInfo(f"simulated {case.spec.name} ({case.condition})", case.frontends.description),
        cfg.model_dump(mode="json"),
        truth=case.truth,
        mocap=rec.mocap,
    )
    run.events.extend(odometry_events)
    result = run.run(rec.frames(), rec.ring)
    steps = run.steps
    stamps = np.array([s.frame.stamp for s in steps])
    return Estimate(
        stamps,
        mapper.trajectory(),
        mapper.occupancy().occupied_points(),
        np.asarray(run.timer.samples["total"]),
        _rate(stamps),
        (np.array([s.scan for s in steps]), np.array([s.confidence for s in steps])),
        info={
            "counters": result["counters"],
            "finish_ms": result["timings"]["finish"]["median_ms"],
            "evidence": cfg.grid.evidence,  # what the map was built from; its solve time:
            "echo_map_ms": result["timings"].get("backend.echo_map", {}).get("max_ms"),
        },
    )


def _pipeline(**switches: Any) -> Callable[[Case, str], Estimate]:
    return lambda case, row: run_pipeline(case, row, switches)


def run_scans_at_truth(case: Case, row: str) -> Estimate:
    """The generated scans composed on the true motion: the map the scans make without drift."""
    return run_pipeline(
        case, row, {"backend": "none"}, wrap=lambda front: TrueMotion(front, case.truth)
    )


def run_kiss_icp(case: Case, row: str) -> Estimate:
    """kiss-icp odometry on the generated scans, composed plainly, the map built as the paper row's."""
    return run_pipeline(case, row, {"backend": "none"}, wrap=KissIcpOdometry)


@dataclass(frozen=True)
class Method:
    label: str  # short: a table cell
    about: str  # one sentence for the table's legend
    run: Callable[..., Estimate]
    pipeline: bool = False  # takes (case, row) and writes a run folder


METHODS: dict[str, Method] = {
    "truth": Method(
        "ground truth",
        "the true poses; the map is the observable true walls (F1 1 by definition)",
        run_truth,
    ),
    "ideal-scans": Method(
        "ideal scans @ true poses",
        "the ideal 360° label scans (5 m) in the occupancy grid at "
        "the true poses: a perfect scan generator with perfect odometry",
        run_ideal_scans,
    ),
    "scans-at-truth": Method(
        "generated scans @ true poses",
        "the front end's generated scans in the occupancy grid at the true poses: the map "
        "the scans make without drift",
        run_scans_at_truth,
        True,
    ),
    "lidar": Method(
        "LiDAR baseline",
        "Cartographer-style 2-D LiDAR SLAM (eval.baselines.lidar), 10 Hz, 12 m",
        run_lidar,
    ),
    "sonar-cone": Method(
        "sonar cone map @ true poses",
        "the 12 raw readings, classical sonar cone model (arc "
        "occupied, interior free), at the true poses (mocap): the classical reference",
        run_sonar_cone,
    ),
    "forward-map": Method(
        "forward-model map @ true poses",
        "the 12 raw readings, forward sensor model (Thrun 2003: the map of oriented surfaces that "
        "best explains every echo, solved by iterated conditional modes), at the true poses (mocap)",
        run_forward_map,
    ),
    "paper": Method(
        "paper (EGST-UOAM)",
        "generated scans + learned relative poses, composed (back end none)",
        _pipeline(backend="none"),
        True,
    ),
    "kiss-icp": Method(
        "kiss-icp on generated scans",
        "classical odometry: kiss-icp registering each generated "
        "scan on its local map, composed; map as the paper row",
        run_kiss_icp,
        True,
    ),
    "full": Method(
        "full system",
        "GTSAM graph + learned covariances + scan-to-map + loop closure",
        _pipeline(),
        True,
    ),
    "wheel": Method(
        "wheel odometry",
        "the wheel odometry (/odom) alone, composed (the generated scans make the map)",
        _pipeline(backend="none", odometry="wheel"),
        True,
    ),
    "wheel-imu": Method(
        "wheel + gyro",
        "wheel odometry with the gyro's heading (bias from their comparison), composed",
        _pipeline(backend="none", odometry="wheel,imu"),
        True,
    ),
    "fused": Method(
        "learned + wheel + gyro",
        "the learned relative poses, wheel odometry and gyro fused per frame, composed",
        _pipeline(backend="none", odometry="learned,wheel,imu"),
        True,
    ),
    "full-wheel": Method(
        "full, wheel odometry",
        "the full back end with wheel odometry instead of the learned relative poses",
        _pipeline(odometry="wheel"),
        True,
    ),
    "full-wheel-imu": Method(
        "full, wheel + gyro",
        "the full back end on wheel odometry and the gyro (its bias a graph variable)",
        _pipeline(odometry="wheel,imu"),
        True,
    ),
    "full-fused": Method(
        "full, learned + wheel + gyro",
        "the full back end with every odometry source: learned, wheel and gyro factors",
        _pipeline(odometry="learned,wheel,imu"),
        True,
    ),
    "fixed-cov": Method(
        "full − learned cov",
        "the full system with fixed odometry covariances",
        _pipeline(fixed_cov=True),
        True,
    ),
    "no-scan-to-map": Method(
        "full − scan-to-map",
        "the full system without scan-to-map factors",
        _pipeline(scan_to_map=False),
        True,
    ),
    "echo": Method(
        "full + echo factors",
        "the full system with raw-echo factors (off by default)",
        _pipeline(echo=True),
        True,
    ),
    "no-loops": Method(
        "full − loop closure", "the full system without loop closure", _pipeline(loops=False), True
    ),
}


# --------------------------------------------------------------------------------------------
# Scoring (SPEC section 4)


@dataclass
class Scored:
    metrics: dict[str, float]
    stamps: np.ndarray  # (T,) truth frame stamps inside the estimate's span
    aligned: np.ndarray  # (T, 3) estimate after the rigid SE(2) alignment
    truth: np.ndarray  # (T, 3)
    error: np.ndarray  # (T,) position error, m
    occupied: np.ndarray  # (P, 2) the map's occupied cells, aligned onto the truth


def score(est: Estimate, case: Case) -> Scored:
    """SPEC section 4 numbers of one estimate. Every trajectory is scored at the ultrasonic frame
    stamps (a 10 Hz LiDAR trajectory is interpolated to them), the map moved by the trajectory's
    alignment. ``hz`` is the rate a live run sustains: the input rate, unless the mean compute per
    frame is slower."""
    t = case.truth.frame_stamps
    t = t[(t >= est.stamps[0]) & (t <= est.stamps[-1])]
    poses = se2.interpolate(est.stamps, est.poses, t)
    scored = score_run(
        t, poses, case.truth.frame_stamps, case.truth.poses, est.occupied, case.walls
    )
    err = scored.trajectory
    m: dict[str, float] = {
        **err.summary(),
        **{f"map_{k}": v for k, v in scored.map.summary().items()},
    }
    if est.frame_ms is not None and len(est.frame_ms):
        ms = np.asarray(est.frame_ms, float)
        m.update(
            ms_median=float(np.median(ms)),
            ms_p95=float(np.percentile(ms, 95)),
            ms_mean=float(ms.mean()),
            input_hz=est.input_hz,
            hz=float(min(est.input_hz, 1e3 / ms.mean())),
        )
    return Scored(m, err.stamps, err.aligned, err.truth, err.position_error, scored.occupied)


# --------------------------------------------------------------------------------------------
# The table


def _held_out(seeds: list[dict] | None) -> str:
    """What the header says of the model's training seeds (``FrontEnds.training_seeds``)."""
    if seeds is None:
        return "the model's training seeds are unknown (its model.json has no data config)"
    return "; ".join(
        f"the model trained on seeds {s['train'][0]}..{s['train'][1]} and calibrated on "
        f"{s['val'][0]}..{s['val'][1]} of {', '.join(s['worlds'])}"
        for s in seeds
    ) + (", none of these" if len(seeds) == 1 else " (its stages), none of these")


def header_text(cfg: AblationConfig, frontends: FrontEnds, config_source: str) -> str:
    front = frontends.description
    recs = ", ".join(r.describe() for r in cfg.recordings)
    if frontends.path is None:
        model, held_out = front["kind"], "no model involved"
    else:
        model = f"{front['kind']} `{front['file']}` (sha256 {front['sha256'][:12]})"
        held_out = _held_out(front.get("training_seeds"))
    back = f"`{cfg.mapper}`" if cfg.mapper else "built-in defaults (backend.mapper.MapperConfig)"
    lines = [
        f"# Ablation: {len(cfg.recordings)} recording(s)",
        "",
        f"- Config `{config_source}`. Recordings: {recs}; {held_out}.",
        f"- Front end: {model}. Back end: {back}."
        + (f" LiDAR baseline: {_lidar_text(cfg)}." if "lidar" in cfg.rows else ""),
        "- Means over recordings (each recording: `per_recording.json`). SPEC section 4 via `eval.metrics`: every "
        "trajectory scored at the ultrasonic frame stamps against the simulator's truth after a rigid SE(2) "
        "alignment; the map moved by the same alignment, F1@0.10 / IoU against the walls observable within 5 m "
        "of the true path.",
        "- Hz = the rate a live run sustains: the input rate (ultrasonic 3 Hz, LiDAR 10 Hz) unless the mean "
        "compute per frame is slower; ms/frame = median compute per frame (LiDAR: per scan), one thread, on "
        f"{_cpu_name()}, a machine shared with other jobs.",
    ]
    if any(c != "clean" for cs in cfg.rows.values() for c in cs):
        lines.append(
            "- Conditions: the same world seed and trajectory with dark foam walls (absorb the LiDAR), "
            "a quarter of the walls glass (LiDAR sees through), light smoke clouds (visibility 5-15 m: "
            "attenuate the LiDAR), the room filled with dense smoke (visibility 0.5-1 m: the LiDAR "
            "sees the smoke, not the walls), or hot air (a 60 deg C plume: sound travels faster, "
            "ranges read short). Sound is not affected by smoke."
        )
    return "\n".join(lines)


def _lidar_text(cfg: AblationConfig) -> str:
    changed = {
        k: v
        for k, v in cfg.lidar.model_dump().items()
        if v != BaselineConfig.model_fields[k].default
    }
    n = cfg.lidar_scan_every
    every = "every scan" if n == 1 else f"one scan in {n} (10 Hz LiDAR: {10 / n:g} Hz)"
    settings = ", ".join(f"{k} {v}" for k, v in changed.items()) or "default settings"
    return f"{every}, {settings}"


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


# --------------------------------------------------------------------------------------------
# The run


@dataclass
class CaseResult:
    """The figures' material: per method, the scored estimate of one recording in one condition."""

    case: Case
    scored: dict[str, Scored] = field(default_factory=dict)
    scans: tuple[np.ndarray, np.ndarray] | None = None


def simulate_case(spec: RecordingSpec, condition: str) -> tuple[Recording, Truth]:
    """The recording in ``condition``: simulated, or read from its bag (clean only)."""
    if spec.bag is not None:
        if condition != "clean":
            raise AblationError(
                f"{spec.bag}: a recorded bag has no {condition} condition; run its rows clean only"
            )
        rec, truth = read_bag(spec.bag)
        if truth is None:
            raise AblationError(
                f"{spec.bag}: no truth sidecar next to the bag: nothing to score against"
            )
        return rec, truth
    conditions = () if condition == "clean" else (condition,)
    return simulate(
        SimConfig(world=spec.world, seed=spec.seed, duration=spec.duration, conditions=conditions)
    )


def _progress(show: bool):
    if not show:
        return nullcontext(None)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("{task.description:<60}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()
    )


def run_ablation(
    cfg: AblationConfig, out: str | Path, config_source: str = "config", progress: bool = False
) -> tuple[list[Row], str]:
    """Run every row on every recording; write the table, per-recording JSON and figures into ``out``.

    Returns the rows and the Markdown text of ``ablation.md``.
    """
    out = Path(out)
    frontends = FrontEnds(cfg.frontend)
    frontends.check_held_out(cfg.recordings)
    header = header_text(cfg, frontends, config_source)
    rows = [
        Row(m, METHODS[m].label, METHODS[m].about, c, [])
        for m, conditions in cfg.rows.items()
        for c in conditions
    ]
    conditions = list(dict.fromkeys(c for cs in cfg.rows.values() for c in cs))
    out.mkdir(parents=True, exist_ok=True)
    cfg = _snapshot_mapper(cfg, out)
    start = time.time(), time.process_time()
    with _progress(progress) as bar:
        total = len(cfg.recordings) * (len(rows) + len(conditions))
        task = bar.add_task("ablation", total=total) if bar else None
        sub = bar.add_task("", total=1, visible=False) if bar else None

        def say(text: str) -> None:
            if bar:
                bar.update(task, description=text)

        def sub_progress(done: int, of: int) -> None:
            bar.update(sub, completed=done, total=of, visible=done < of)

        for spec in cfg.recordings:
            first = spec is cfg.recordings[0]
            for condition in conditions:
                say(f"{spec.name} {condition}: simulating")
                case = make_case(
                    spec, condition, out, cfg, frontends, sub_progress if bar else None
                )
                if bar:
                    bar.advance(task)
                result = CaseResult(case)
                for row in (r for r in rows if r.condition == condition):
                    say(f"{spec.name} {condition}: {row.method}")
                    result_row = _run_row(row.method, case, result)
                    row.results.append(
                        {"recording": spec.name, **spec.model_dump(exclude_none=True), **result_row}
                    )
                    _write_json(out, cfg, header, rows, start)
                    if bar:
                        bar.advance(task)
                if cfg.figures.enabled:
                    say(f"{spec.name} {condition}: figures")
                    _figures(
                        result, out / "figures" / spec.name, fig4=first and condition == "clean"
                    )
    text = markdown(rows, header)
    atomic_write_text(out / "ablation.md", text)
    atomic_write_text(out / "ablation.csv", csv_text(rows))
    _write_json(out, cfg, header, rows, start)
    return rows, text


def _snapshot_mapper(cfg: AblationConfig, out: Path) -> AblationConfig:
    """Every row reads the back-end config from ``out/mapper.yaml``, a copy taken now: all rows run
    with the same settings even if the source file is edited during a long run."""
    if cfg.mapper is None:
        return cfg
    if not Path(cfg.mapper).is_file():
        raise AblationError(f"mapper: {cfg.mapper}: no such back-end config file")
    snapshot = atomic_write_text(
        out / "mapper.yaml",
        f"# copy of {cfg.mapper} taken at the start of the run\n" + Path(cfg.mapper).read_text(),
    )
    return cfg.model_copy(update={"mapper": str(snapshot)})


def make_case(
    spec: RecordingSpec,
    condition: str,
    out: Path,
    cfg: AblationConfig,
    frontends: FrontEnds,
    on_progress,
) -> Case:
    rec, truth = simulate_case(spec, condition)
    walls = truth_map(truth.segments, truth.poses, cfg.sonar.resolution, rec.ring.max_range)
    return Case(
        spec,
        condition,
        rec,
        truth,
        walls,
        out / "runs" / spec.name / condition,
        cfg,
        frontends,
        on_progress,
    )


def _run_row(method: str, case: Case, result: CaseResult) -> dict[str, Any]:
    """Run and score one method; a failure is recorded with its reason, the run goes on."""
    m = METHODS[method]
    t0 = time.time()
    try:
        est = m.run(case, method) if m.pipeline else m.run(case)
        scored = score(est, case)
    except Exception as err:  # one method's failure must not lose the other rows
        return {"error": f"{type(err).__name__}: {err}", "wall_s": time.time() - t0}
    result.scored[method] = scored
    if est.scans is not None and result.scans is None:
        result.scans = est.scans
    return {"metrics": scored.metrics, "info": est.info, "wall_s": time.time() - t0}


def _write_json(
    out: Path, cfg: AblationConfig, header: str, rows: list[Row], start: tuple[float, float]
) -> None:
    write_run_json(
        out / "per_recording.json",
        {
            "header": header,
            "config": cfg.model_dump(mode="json"),
            "wall_s": time.time() - start[0],
            "cpu_s": time.process_time() - start[1],
            "rows": [
                {
                    "method": r.method,
                    "label": r.label,
                    "condition": r.condition,
                    "results": r.results,
                }
                for r in rows
            ],
        },
    )


def _figures(result: CaseResult, folder: Path, fig4: bool) -> None:
    case = result.case
    if not result.scored:
        return
    suffix = "" if case.condition == "clean" else f"-{case.condition}"
    title = f"{case.spec.name} ({case.condition})"
    panels = [
        figures.Panel(
            METHODS[m].label,
            s.stamps,
            s.aligned,
            s.truth,
            s.error,
            s.occupied,
            s.metrics["map_f1"],
            s.metrics["ate_m"],
        )
        for m, s in result.scored.items()
    ]
    figures.maps(panels, case.truth, folder / f"maps{suffix}.png", title)
    figures.trajectories(panels, case.truth, folder / f"trajectories{suffix}.png", title)
    figures.errors(panels, folder / f"error{suffix}.png", title)
    if (
        fig4 and result.scans is not None
    ):  # the paper's Fig. 4: readings, generated scan, LiDAR, truth
        n = min(len(case.truth.frame_stamps), len(result.scans[0]))
        frames = case.cfg.figures.frames or tuple(int(f * (n - 1)) for f in (0.25, 0.5, 0.75))
        for i in (i for i in frames if 0 <= i < n):
            plot_frame(
                case.rec,
                case.truth,
                i,
                folder / f"fig4-frame{i:04d}.png",
                generated=(result.scans[0][i], result.scans[1][i]),
            )
