"""Training data: simulated recordings turned into frames, labels and windows.

Every recording is one world (name, seed) with its own conditions, sensor noise and a slightly
perturbed sensor mounting, drawn from the recording's seed; in a training recording one or two
sensors may be dead, from the start or from some moment on (``dead_sensor_prob``), as the front
end must expect of a real ring. Train, validation and test use
disjoint world seeds: a held-out number is always on rooms the network never saw, never on
other frames of a room it trained on.

Labels are what the paper uses: the ideal 720-beam scan at the frame's stamp, clipped to the
array's 5 m, and the relative pose from the motion-capture stream interpolated to the frame
stamps (the paper's pre-integration).
"""

from __future__ import annotations

import hashlib
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Iterable

import numpy as np
import torch
from pydantic import Field, model_validator

from egst_graph import se2
from egst_graph.config import RingConfig, SimConfig, UltrasonicConfig, _Section
from egst_graph.frames import SCAN_BEAMS, Recording, Truth
from egst_graph.sim.simulate import simulate
from frontend.window import MAX_AGE, MISSING, encode_readings

SPLIT_SEED_BASE = {"train": 0, "val": 100_000, "test": 200_000}
PAPER_FAMILY = ("paper-room", "series-1", "series-2")


class DataConfig(_Section):
    """Which simulated recordings make up the data set, and how they are randomised."""

    worlds: tuple[str, ...] = (
        "paper-room",
        "series-1",
        "series-2",
        "l-room",
        "corridor",
        "doorway",
        "cylinders",
        "clutter",
    )
    train_seeds: int = Field(20, ge=1, description="recordings per world for training")
    val_seeds: int = Field(2, ge=1, description="recordings per world for validation / calibration")
    test_seeds: int = Field(3, ge=1, description="recordings per world held out for the benchmark")
    duration: float = Field(60.0, gt=1.0, le=3600.0, description="s per recording")
    condition_prob: float = Field(
        0.25, ge=0.0, le=1.0, description="chance of each of smoke, glass, foam"
    )
    mount_sigma_m: float = Field(
        0.003, ge=0.0, le=0.05, description="1-sigma mounting radius error"
    )
    mount_sigma_deg: float = Field(1.0, ge=0.0, le=10.0, description="1-sigma mounting yaw error")
    noise_scale: tuple[float, float] = Field(
        (0.5, 2.0), description="range noise scaled by U(lo, hi)"
    )
    dropout_max: float = Field(
        0.05, ge=0.0, le=1.0, description="per-recording dropout prob ~ U(0, max)"
    )
    temperature_c: tuple[float, float] = Field(
        (10.0, 30.0), description="air temperature ~ U(lo, hi)"
    )
    dead_sensor_prob: float = Field(
        0.15,
        ge=0.0,
        le=1.0,
        description="chance that a training recording has one or two dead sensors "
        "(each silent from the start or from a random moment on); validation and test have none",
    )
    robot_speed: tuple[float, float] | None = Field(
        None,
        description="m/s: each recording's robot has a top speed ~ U(lo, hi) (its legs cruise at "
        "0.4-1 of it); None: the simulator's robot.max_speed. Real robots cruise faster than the "
        "simulator's rooms let its robot: the Freiburg and Seattle logs at 0.3-0.8 m/s",
    )
    cache_dir: str = Field("runs/cache", description="where generated data sets are kept (.npz)")
    workers: int = Field(2, ge=1, le=64, description="processes generating recordings")

    @model_validator(mode="after")
    def _check_speed(self) -> "DataConfig":
        if (
            self.robot_speed is not None
            and not 0.0 < self.robot_speed[0] <= self.robot_speed[1] <= 5.0
        ):
            raise ValueError(f"robot_speed {list(self.robot_speed)} must be 0 < lo <= hi <= 5 m/s")
        return self


@dataclass(frozen=True)
class RecordingSpec:
    """One recording of the data set: enough to regenerate it exactly."""

    world: str
    seed: int
    split: str
    conditions: tuple[str, ...]
    sim: dict  # the SimConfig as a dict
    dead: tuple[tuple[int, float], ...] = ()  # (sensor, s from which it is silent; 0 = always)


def seed_ranges(data: dict) -> dict:
    """The worlds, and the first and last world seed of the training and the validation
    recordings, of a data config (as a model's JSON holds it)."""
    return {
        "worlds": list(data["worlds"]),
        "train": [SPLIT_SEED_BASE["train"], SPLIT_SEED_BASE["train"] + data["train_seeds"] - 1],
        "val": [SPLIT_SEED_BASE["val"], SPLIT_SEED_BASE["val"] + data["val_seeds"] - 1],
    }


def seen_by(meta: dict) -> list[dict]:
    """Every training stage's :func:`seed_ranges` that a model's JSON records (``seen``); a JSON
    from before they were recorded gives its own stage's, from its data config, or none."""
    if "seen" in meta:
        return meta["seen"]
    data = meta.get("config", {}).get("data")
    return [] if data is None else [seed_ranges(data)]


def recording_specs(
    cfg: DataConfig, split: str, base: RingConfig = RingConfig()
) -> list[RecordingSpec]:
    n = {"train": cfg.train_seeds, "val": cfg.val_seeds, "test": cfg.test_seeds}[split]
    specs = []
    for w, world in enumerate(cfg.worlds):
        for i in range(n):
            seed = SPLIT_SEED_BASE[split] + i
            rng = np.random.default_rng([seed, w, 7])  # this recording's own randomisation
            conditions = tuple(
                c for c in ("smoke", "glass", "foam") if rng.random() < cfg.condition_prob
            )
            yaws = np.degrees(base.sensor_yaws()) + rng.normal(
                0.0, cfg.mount_sigma_deg, base.n_sensors
            )
            ring = base.model_copy(
                update={
                    "radius": float(base.radius + rng.normal(0.0, cfg.mount_sigma_m)),
                    "yaws_deg": tuple(float(y) for y in yaws),
                }
            )
            k = rng.uniform(*cfg.noise_scale)
            us = UltrasonicConfig(
                ring=ring,
                range_noise_const=0.005 * k,
                range_noise_frac=0.0015 * k,
                dropout_prob=float(rng.uniform(0.0, cfg.dropout_max)),
                temperature_c=float(rng.uniform(*cfg.temperature_c)),
            )
            # The LiDAR is not used for training; the cheapest legal one keeps generation fast.
            sim = SimConfig(
                world=world,
                duration=cfg.duration,
                seed=seed,
                conditions=conditions,
                ultrasonic=us,
                lidar={"n_beams": 8, "rate_hz": 0.5},
                # no start-up standstill, as when the shipped model's data were made: the
                # recordings' pauses already teach standing still
                robot={"startup_still_s": 0.0},
            )
            if cfg.robot_speed is not None:  # its own generator: the other draws stay as they were
                speed = np.random.default_rng([seed, w, 13]).uniform(*cfg.robot_speed)
                sim = sim.model_copy(
                    update={"robot": sim.robot.model_copy(update={"max_speed": speed})}
                )
            dead = _dead_sensors(cfg, base.n_sensors, seed, w) if split == "train" else ()
            specs.append(
                RecordingSpec(world, seed, split, conditions, sim.model_dump(mode="json"), dead)
            )
    return specs


def _dead_sensors(
    cfg: DataConfig, n_sensors: int, seed: int, w: int
) -> tuple[tuple[int, float], ...]:
    """With chance ``dead_sensor_prob``, one or two sensors, each silent from the start or from a
    moment of the recording on (even odds). Drawn from a generator of their own: the recording's
    other draws are those it has without."""
    rng = np.random.default_rng([seed, w, 11])
    if rng.random() >= cfg.dead_sensor_prob:
        return ()
    sensors = rng.choice(n_sensors, 1 + int(rng.random() < 0.5), replace=False)
    return tuple(
        (int(k), 0.0 if rng.random() < 0.5 else float(rng.uniform(0.0, cfg.duration)))
        for k in sensors
    )


@dataclass
class FrameData:
    """All frames of a set of recordings, concatenated; ``rec`` says which recording each is."""

    state: np.ndarray  # (F, N) int8, window.py states
    range: np.ndarray  # (F, N) float32
    age: np.ndarray  # (F, N) float32
    motion: np.ndarray  # (F, 3) label: mocap motion from the previous frame (0 for a first frame)
    motion_true: np.ndarray  # (F, 3) exact motion (simulator truth), for evaluation
    scan: np.ndarray  # (F, 720) float16 ideal ranges, +inf beyond 5 m
    rec: np.ndarray  # (F,) int32
    index: np.ndarray  # (F,) int32 frame index within its recording
    meta: list[dict]  # per recording: world, seed, split, conditions

    def __len__(self) -> int:
        return len(self.rec)

    def save(self, path: Path) -> None:
        arrays = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "meta"}
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, meta=np.array(json.dumps(self.meta)), **arrays)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> "FrameData":
        with np.load(path, allow_pickle=False) as z:
            kw = {f.name: z[f.name] for f in fields(cls) if f.name != "meta"}
            return cls(meta=json.loads(str(z["meta"])), **kw)

    @classmethod
    def concat(cls, parts: Iterable["FrameData"]) -> "FrameData":
        parts = list(parts)
        offsets = np.cumsum([0] + [len(p.meta) for p in parts])
        kw = {
            f.name: np.concatenate([getattr(p, f.name) for p in parts])
            for f in fields(cls)
            if f.name not in ("meta", "rec")
        }
        rec = np.concatenate([p.rec + o for p, o in zip(parts, offsets)])
        return cls(rec=rec.astype(np.int32), meta=[m for p in parts for m in p.meta], **kw)

    def select(self, recordings: np.ndarray) -> "FrameData":
        """The frames of some recordings (renumbered 0..)."""
        recordings = np.asarray(recordings)
        keep = np.isin(self.rec, recordings)
        remap = np.full(len(self.meta), -1)
        remap[recordings] = np.arange(len(recordings))
        kw = {
            f.name: getattr(self, f.name)[keep]
            for f in fields(self)
            if f.name not in ("meta", "rec")
        }
        return FrameData(
            rec=remap[self.rec[keep]].astype(np.int32),
            meta=[self.meta[i] for i in recordings],
            **kw,
        )


def frames_from_recording(
    rec: Recording,
    truth: Truth,
    max_range: float,
    meta: dict,
    dead: tuple[tuple[int, float], ...] = (),
) -> FrameData:
    """Frames and labels of one simulated recording, with the ``dead`` sensors' readings from
    their moment on taken out of the stream: each frame keeps the sensor's last reading before
    it died, growing old (missing once older than ``MAX_AGE``), or none at all. The frames keep
    their stamps, so the labels stay exact (assembled from the stream without those readings,
    a frame would close up to one sensor slot earlier)."""
    frames = rec.frames()
    if rec.mocap is None:
        raise ValueError(
            f"recording {rec.source or meta}: no motion-capture stream to label motions from"
        )
    if len(frames) != len(truth.frame_stamps):
        raise ValueError(
            f"recording {rec.source or meta}: {len(frames)} frames but {len(truth.frame_stamps)} "
            "truth frames"
        )
    stamps = np.array([f.stamp for f in frames])
    ranges = np.stack([f.ranges for f in frames])
    read_at = np.stack([f.stamps for f in frames])
    for k, since in dead:
        _silence(ranges, read_at, rec, k, since)
    state, rng, age = encode_readings(ranges, stamps[:, None] - read_at)
    scan = np.where(truth.ideal_scans <= max_range, truth.ideal_scans, np.inf)
    n = len(frames)
    return FrameData(
        state,
        rng,
        age,
        se2.relative_chain(rec.mocap.at(stamps)).astype(np.float32),
        se2.relative_chain(truth.poses).astype(np.float32),
        scan.astype(np.float16),
        np.zeros(n, np.int32),
        np.arange(n, dtype=np.int32),
        [meta],
    )


def _silence(ranges: np.ndarray, read_at: np.ndarray, rec: Recording, k: int, since: float) -> None:
    """In place: sensor ``k``'s readings from ``since`` on replaced by its last one before."""
    us = rec.ultrasonic
    mine = us.sensor == k
    before = np.flatnonzero(mine & (us.stamps < since))
    last_r, last_t = (
        (us.ranges[before[-1]], us.stamps[before[-1]]) if len(before) else (np.nan, -np.inf)
    )
    after = read_at[:, k] >= since
    ranges[after, k], read_at[after, k] = last_r, last_t


def _generate(spec: RecordingSpec) -> FrameData:
    cfg = SimConfig.model_validate(spec.sim)
    rec, truth = simulate(cfg)
    meta = {
        "world": spec.world,
        "seed": spec.seed,
        "split": spec.split,
        "conditions": list(spec.conditions),
        "dead": [list(d) for d in spec.dead],
    }
    return frames_from_recording(rec, truth, cfg.ultrasonic.ring.max_range, meta, spec.dead)


NOT_IN_DATA = ("wheel_odometry", "imu")  # SimConfig sections the data set does not use


def dataset_path(cfg: DataConfig, split: str) -> Path:
    """The cache file of one split: named by a hash of what its recordings are made from. Dead
    sensors and robot speeds count only where they change the recordings (training,
    ``dead_sensor_prob`` > 0; ``robot_speed`` set), so the other caches keep the names they had
    before the options."""
    unused = {"cache_dir", "workers"}
    if split != "train" or cfg.dead_sensor_prob == 0:
        unused.add("dead_sensor_prob")
    if cfg.robot_speed is None:
        unused.add("robot_speed")
    # a data set holds readings and labels only; the odometry and IMU models draw from their own
    # generators and change neither, so they do not name the cache
    sim = {k: v for k, v in recording_specs(cfg, split)[0].sim.items() if k not in NOT_IN_DATA}
    key = json.dumps(
        [sim, cfg.model_dump(mode="json", exclude=unused), split],
        sort_keys=True,
    )
    return Path(cfg.cache_dir) / f"{split}-{hashlib.sha1(key.encode()).hexdigest()[:12]}.npz"


def build_split(cfg: DataConfig, split: str, log=print) -> FrameData:
    """Generate (or load from the cache) every recording of one split."""
    path = dataset_path(cfg, split)
    if path.is_file():
        return FrameData.load(path)
    specs = recording_specs(cfg, split)
    log(f"generating {len(specs)} {split} recordings ({cfg.duration:.0f} s each) -> {path}")
    with ProcessPoolExecutor(cfg.workers) as pool:
        parts = list(pool.map(_generate, specs))
    data = FrameData.concat(parts)
    path.parent.mkdir(parents=True, exist_ok=True)
    data.save(path)
    return data


# ---------------------------------------------------------------------------------------------
# Windows for training


def rotate_motion(motion: np.ndarray, angle: float) -> np.ndarray:
    """A motion seen from frames rotated by ``angle``: R(-angle) applied to its translation."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = motion[..., 0], motion[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y, motion[..., 2]], -1).astype(motion.dtype)


def frames_ending_at(d: FrameData, t: int, count: int):
    """Frames t-count+1..t of frame t's recording, earlier ones padded as missing: their indices
    ``idx`` (padding points at t), ``ok`` (False for padding), the readings ``state, rng, age``
    (count, N) and ``into`` (count-1, 3), the label motion into frames 1..count-1 (0 into the first
    frame of a recording)."""
    idx = t - np.arange(count - 1, -1, -1)
    ok = (idx >= 0) & (d.rec[np.clip(idx, 0, None)] == d.rec[t])
    idx = np.where(ok, idx, t)
    state = np.where(ok[:, None], d.state[idx], MISSING).astype(np.int64)
    rng = np.where(ok[:, None], d.range[idx], 0.0).astype(np.float32)
    age = np.where(ok[:, None], d.age[idx], MAX_AGE).astype(np.float32)
    into = np.where(ok[1:] & ok[:-1], 1.0, 0.0)[:, None] * d.motion[idx[1:]]
    return idx, ok, state, rng, age, into


def noisy(motion: np.ndarray, sigma: np.ndarray, gen: np.random.Generator) -> np.ndarray:
    """Known motions as the pose head would have fed them back: ``sigma`` noise on each one
    that exists (a zero motion is a recording's start, where there is none)."""
    exists = (motion != 0).any(-1, keepdims=True)
    return motion + gen.normal(size=motion.shape) * sigma * exists


def check_rotatable(n_sensors: int) -> None:
    """The ring's rotational symmetry shifts the scans by 720/N beams: N must divide them."""
    if SCAN_BEAMS % n_sensors:
        raise ValueError(
            f"rotation augmentation needs {SCAN_BEAMS} beams divisible by {n_sensors} sensors"
        )


def turned(m: int, readings: tuple[np.ndarray, ...], motions: tuple[np.ndarray, ...]):
    """Per-sensor ``readings`` (frames, N) and ``motions`` as they are with the ring turned by
    ``m`` sensor spacings (the ring's rotational symmetry)."""
    angle = 2 * np.pi * m / readings[0].shape[1]
    return (
        tuple(np.roll(a, m, axis=1) for a in readings),
        tuple(rotate_motion(x, angle) for x in motions),
    )


class WindowDataset(torch.utils.data.Dataset):
    """Sample t = the (K+1)-frame window ending at frame t, with its two scans and its motion.

    ``motion_noise`` (x, y, yaw sigma per frame) perturbs the known motions fed back into the
    window, as the pose head's own errors will at inference. ``rotate`` applies the ring's
    rotational symmetry: turning the robot by one sensor spacing shifts the readings by one
    sensor, the scans by 720/N beams and rotates the motions.
    """

    def __init__(
        self,
        data: FrameData,
        window: int,
        motion_noise: tuple[float, float, float] = (0.0, 0.0, 0.0),
        rotate: bool = False,
        seed: int = 0,
    ) -> None:
        self.data, self.k = data, window
        self.noise = np.asarray(motion_noise, np.float32)
        self.rotate = rotate
        self.n_sensors = data.state.shape[1]
        if rotate:
            check_rotatable(self.n_sensors)
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, t: int) -> dict[str, torch.Tensor]:
        gen = np.random.default_rng([self.seed, self.epoch, t])
        idx, ok, state, rng, age, into = frames_ending_at(self.data, t, self.k + 1)
        known = noisy(into[:-1], self.noise, gen)
        target = into[-1].astype(np.float32)
        d = self.data
        scans = d.scan[idx[-2:]].astype(np.float32)  # frames K-1 and K
        if not ok[-2]:
            scans[0] = scans[1]  # no previous frame: its scan is not trained (pose target invalid)
        if self.rotate:
            m = int(gen.integers(self.n_sensors))
            (state, rng, age), (known, target) = turned(m, (state, rng, age), (known, target))
            scans = np.roll(scans, -m * SCAN_BEAMS // self.n_sensors, axis=1)
        return {
            "state": torch.from_numpy(state),
            "range": torch.from_numpy(rng),
            "age": torch.from_numpy(age),
            "motion": torch.from_numpy(np.asarray(known, np.float32)),
            "target": torch.from_numpy(target),
            "valid": torch.tensor(bool(ok[-2])),
            "scan_prev": torch.from_numpy(scans[0]),
            "scan_cur": torch.from_numpy(scans[1]),
        }


class SequenceDataset(torch.utils.data.Dataset):
    """Sample i = ``length`` consecutive frames of one recording with the K frames before them, as
    the front end meets them at run time: ``state/range/age (K + length, N)``, ``known (K - 1, 3)``
    the motions into the K frames before the first (truth plus ``motion_noise``, as fed back),
    ``target (length, 3)`` the true motion into each of the ``length`` frames. The motions into
    the sequence's own frames are the pose head's, fed back as it runs along (frontend.train).

    Sequences tile each recording with a stride of ``length`` frames, from an offset drawn anew
    each epoch, so that an epoch sees every frame about once. ``rotate`` as in
    :class:`WindowDataset`, one rotation for the whole sequence.
    """

    def __init__(
        self,
        data: FrameData,
        window: int,
        length: int,
        motion_noise: tuple[float, float, float] = (0.0, 0.0, 0.0),
        rotate: bool = False,
        seed: int = 0,
    ) -> None:
        if rotate:
            check_rotatable(data.state.shape[1])
        self.data, self.k, self.length = data, window, length
        self.noise = np.asarray(motion_noise, np.float32)
        self.rotate, self.seed = rotate, seed
        self.set_epoch(0)

    def set_epoch(self, epoch: int) -> None:
        """Sequence ends for this epoch: frames whose ``length`` frames before them (themselves
        included) lie in one recording after its first frame, on a grid of stride ``length``."""
        self.epoch = epoch
        offset = int(np.random.default_rng([self.seed, epoch]).integers(self.length))
        i = self.data.index
        self.ends = np.flatnonzero((i >= self.length) & ((i - offset) % self.length == 0))
        if len(self.ends) == 0:
            raise ValueError(
                f"no recording is longer than {self.length} frames: no training sequence"
            )

    def __len__(self) -> int:
        return len(self.ends)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        t = int(self.ends[i])
        gen = np.random.default_rng([self.seed, self.epoch, t])
        _, _, state, rng, age, into = frames_ending_at(self.data, t, self.k + self.length)
        known = noisy(into[: self.k - 1], self.noise, gen)
        target = into[self.k - 1 :]
        if self.rotate:
            m = int(gen.integers(state.shape[1]))
            (state, rng, age), (known, target) = turned(m, (state, rng, age), (known, target))
        return {
            "state": torch.from_numpy(state),
            "range": torch.from_numpy(rng),
            "age": torch.from_numpy(age),
            "known": torch.from_numpy(np.asarray(known, np.float32)),
            "target": torch.from_numpy(np.asarray(target, np.float32)),
        }
