"""Training the front end: ``egst train --config configs/train_default.yaml --out runs/NAME``.

Seeded and reproducible (same config, same numbers on the same machine), CPU or CUDA, and the
same code runs under ``torchrun --nproc_per_node N`` with DistributedDataParallel (gloo on CPU,
NCCL on GPUs). Every epoch writes ``last.safetensors`` + ``last.json`` and the optimiser state
``train_state.pt``, so ``--resume`` continues where a run stopped. At the end the covariance is
calibrated on the validation worlds (closed loop, as it will run) and ``model.safetensors`` +
``model.json`` hold the result.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
import torch
import torch.distributed as dist
from pydantic import Field, model_validator
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from egst_graph.config import RingConfig, _Section, load
from egst_graph.frames import RingGeometry, scan_angles
from frontend.calibrate import calibrate
from frontend.checkpoint import (
    check_geometry,
    load_model,
    load_training_state,
    model_paths,
    save_model,
    save_training_state,
    sha256_file,
)
from frontend.data import (
    DataConfig,
    FrameData,
    SequenceDataset,
    WindowDataset,
    build_split,
    seed_ranges,
    seen_by,
)
from frontend.inference import DEFAULT_MODEL
from frontend.losses import LossConfig, composed_loss, pose_loss, scan_loss
from frontend.model import FrontendNet, ModelConfig, ScanOutput


class TrainConfig(_Section):
    seed: int = Field(0, ge=0)
    epochs: int = Field(6, ge=1, le=10_000)
    batch_size: int = Field(64, ge=1, le=65_536, description="per process")
    lr: float = Field(2e-3, gt=0.0, le=1.0)
    weight_decay: float = Field(1e-4, ge=0.0, le=1.0)
    warmup_steps: int = Field(100, ge=0)
    grad_clip: float = Field(1.0, gt=0.0)
    threads: int = Field(2, ge=1, le=256, description="CPU threads per process")
    device: str = Field("auto", description="auto (CUDA when present), cpu, cuda")
    motion_noise: tuple[float, float, float] = Field(
        (0.03, 0.03, 0.02),
        description="1-sigma (m, m, rad) added to the fed-back motions, as the pose head errs",
    )
    rotate: bool = Field(True, description="12-fold rotational symmetry augmentation")
    init: str | None = Field(
        None,
        description="start from this model's weights (a model path, or 'default' "
        "for the shipped one); its network config must equal model:",
    )
    learn: Literal["all", "pose"] = Field(
        "all",
        description="pose: only the pose head learns, the scan "
        "generator stays as it is (fine-tuning the odometry)",
    )
    sequence: int = Field(
        1,
        ge=1,
        le=300,
        description="frames per training sample. 1: windows with known motions (noised truth); "
        "> 1: the front end runs along that many consecutive frames as at run time, its own "
        "motions fed back, and the loss adds the composed-motion error (loss.pose_sequence); "
        "only the pose head learns (learn: pose), batch_size counts sequences",
    )
    val_windows: int = Field(2048, ge=1, description="validation windows for the per-epoch loss")
    gain_window: int = Field(
        30,
        ge=1,
        le=10_000,
        description="frames over which the calibration's motion gain minimises the summed error "
        "(10 s at 3 Hz: the span odometry is integrated over between map corrections)",
    )
    ring: RingConfig = RingConfig()
    data: DataConfig = DataConfig()
    model: ModelConfig = ModelConfig()
    loss: LossConfig = LossConfig()

    @model_validator(mode="after")
    def _sequence_trains_the_pose_head(self) -> "TrainConfig":
        if self.sequence > 1 and self.learn != "pose":
            raise ValueError(
                f"sequence {self.sequence} trains the pose head along sequences with the scan "
                f"generator as it is: it needs learn: pose (is {self.learn!r})"
            )
        return self


def _seen(here: dict, start_meta: dict | None) -> list[dict]:
    """The start model's stages' seed ranges, then this stage's (once)."""
    earlier = seen_by(start_meta) if start_meta is not None else []
    return earlier + ([] if here in earlier else [here])


def model_file(name: str | Path) -> str | Path:
    """A model path as given, or the shipped model for ``'default'``."""
    return DEFAULT_MODEL if name == "default" else name


def portable_path(path: Path) -> str:
    """``path`` as it reads on another machine: relative to the working directory when it lies
    below it (a checkout's ``egst_graph/models/...``, ``runs/...``), else its file name."""
    path = Path(path).resolve()
    try:
        return str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        return path.name


def load_config(path: str | Path) -> TrainConfig:
    return load(TrainConfig, path)


class _Dist:
    """Rank and size when launched by torchrun (env RANK / WORLD_SIZE), else a single process."""

    def __init__(self, device: torch.device) -> None:
        self.size = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local = int(os.environ.get("LOCAL_RANK", "0"))
        if self.size > 1 and not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.size > 1:
            dist.barrier()

    def mean(self, value: float) -> float:
        if self.size == 1:
            return value
        t = torch.tensor([value], dtype=torch.float64)
        dist.all_reduce(t)
        return float(t) / self.size

    def close(self) -> None:
        if self.size > 1 and dist.is_initialized():
            dist.destroy_process_group()


def pick_device(name: str, local_rank: int = 0) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ValueError("device 'cuda' asked for, but no CUDA device is available")
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    if name != "cpu":
        raise ValueError(f"device {name!r}: expected auto, cpu or cuda")
    return torch.device("cpu")


def losses_of(
    net: torch.nn.Module,
    batch: dict[str, torch.Tensor],
    angles: torch.Tensor,
    max_range: float,
    cfg: LossConfig,
    scans_learn: bool = True,
) -> dict[str, torch.Tensor]:
    """All losses of one batch: both generated scans (the previous one where it exists) and the
    pose; ``total`` leaves the scans out when only the pose head learns."""
    out = net(batch["state"], batch["range"], batch["age"], batch["motion"])
    valid = batch["valid"]
    cur = scan_loss(out.cur, batch["scan_cur"], angles, max_range, cfg)
    losses = {k: v for k, v in cur.items()}
    if valid.any():
        prev = ScanOutput(
            out.prev.hit_logit[valid], out.prev.range_logits[valid], out.prev.bin_centres
        )
        for k, v in scan_loss(prev, batch["scan_prev"][valid], angles, max_range, cfg).items():
            losses[k] = 0.5 * (losses[k] + v)
    losses.update(pose_loss(out.pose, batch["target"], valid, cfg))
    losses["total"] = losses["scan"] + losses["pose"] if scans_learn else losses["pose"]
    return losses


@torch.no_grad()
def run_along(
    net: FrontendNet, batch: dict[str, torch.Tensor]
) -> tuple[torch.Tensor, list[ScanOutput], list[ScanOutput]]:
    """Sequences of a :class:`SequenceDataset` batch run as at run time
    (:func:`frontend.inference.rollout`): the scan generator on each frame's window, the previous
    scan kept from the step before, the pose head's own motions fed back into the later windows.
    Returns the motion into each frame (B, K + L, 3: ``known`` then the pose head's) and, per
    step, the previous and current scans."""
    k = net.cfg.window
    state, rng, age = batch["state"], batch["range"], batch["age"]
    b, length = batch["target"].shape[:2]
    into = torch.zeros(b, k + length, 3, device=state.device)
    into[:, 1:k] = batch["known"]
    prevs, curs, prev = [], [], None
    for j in range(length):
        w = slice(j, j + k + 1)
        prev, cur = net.scans(state[:, w], rng[:, w], age[:, w], into[:, j + 1 : j + k], prev)
        into[:, j + k] = net.pose_head(prev, cur, state[:, w], rng[:, w], age[:, w]).mean
        prevs.append(prev)
        curs.append(cur)
        prev = cur
    return into, prevs, curs


def sequence_losses(
    net: FrontendNet, head: torch.nn.Module, batch: dict[str, torch.Tensor], cfg: LossConfig
) -> dict[str, torch.Tensor]:
    """The pose losses along sequences (:func:`run_along`): ``head`` (the pose head, perhaps
    wrapped for DDP) once more with gradients on all frames at once, its inputs now fixed; the
    per-frame losses and the composed-motion loss."""
    k = net.cfg.window
    _, prevs, curs = run_along(net, batch)
    target = batch["target"]
    b, length = target.shape[:2]

    def steps(x: torch.Tensor) -> torch.Tensor:  # (B, K + L, ...) -> (L * B, K + 1, ...)
        return torch.cat([x[:, j : j + k + 1] for j in range(length)])

    def stacked(scans: list[ScanOutput]) -> ScanOutput:
        return ScanOutput(
            torch.cat([s.hit_logit for s in scans]),
            torch.cat([s.range_logits for s in scans]),
            scans[0].bin_centres,
        )

    pose = head(
        stacked(prevs), stacked(curs), steps(batch["state"]), steps(batch["range"]),
        steps(batch["age"]),
    )  # fmt: skip
    flat = target.transpose(0, 1).reshape(-1, 3)
    losses = pose_loss(pose, flat, torch.ones(len(flat), dtype=torch.bool, device=flat.device), cfg)
    mean = pose.mean.reshape(length, b, 3).transpose(0, 1)
    losses["sequence"] = composed_loss(mean, target, pose.scale)
    losses["total"] = losses["pose"] + cfg.pose_sequence * losses["sequence"]
    return losses


def _lr_factor(step: int, warmup: int, total: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return 0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def train(
    cfg: TrainConfig,
    out: str | Path,
    resume: bool = False,
    data: tuple[FrameData, FrameData] | None = None,
    log: Callable[[str], None] = print,
    progress: bool = True,
) -> dict[str, Any]:
    """Train, checkpoint every epoch, calibrate; returns the final model's meta (rank 0)."""
    out = Path(out)
    device = pick_device(cfg.device, int(os.environ.get("LOCAL_RANK", "0")))
    world = _Dist(device)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    geometry = RingGeometry.from_config(cfg.ring)
    t_start = time.time()
    if resume:  # before the data: a state that cannot be resumed must not cost its generation
        from safetensors.torch import load_file

        state = load_training_state(out / "train_state.pt")
        last_weights = load_file(str(out / "last.safetensors"))

    if data is None:  # rank 0 generates (or finds in the cache); the others then read the cache
        if world.main:
            train_data, val_data = (
                build_split(cfg.data, "train", log),
                build_split(cfg.data, "val", log),
            )
        world.barrier()
        if not world.main:
            train_data, val_data = (
                build_split(cfg.data, "train", log),
                build_split(cfg.data, "val", log),
            )
    else:
        train_data, val_data = data
    if train_data.state.shape[1] != geometry.n_sensors:
        raise ValueError(
            f"data has {train_data.state.shape[1]} sensors, config ring has {geometry.n_sensors}"
        )
    t_data = time.time() - t_start

    k = cfg.model.window
    if cfg.sequence > 1:
        train_ds = SequenceDataset(
            train_data, k, cfg.sequence, cfg.motion_noise, cfg.rotate, cfg.seed
        )
    else:
        train_ds = WindowDataset(train_data, k, cfg.motion_noise, cfg.rotate, cfg.seed)
    val_ds = WindowDataset(val_data, k, cfg.motion_noise, False, cfg.seed + 1)
    sampler = torch.utils.data.DistributedSampler(
        train_ds, world.size, world.rank, shuffle=True, seed=cfg.seed
    )
    loader = torch.utils.data.DataLoader(train_ds, cfg.batch_size, sampler=sampler, drop_last=True)
    val_idx = np.random.default_rng(cfg.seed).permutation(len(val_ds))[: cfg.val_windows]
    val_loader = torch.utils.data.DataLoader(torch.utils.data.Subset(val_ds, val_idx.tolist()), 256)

    net = FrontendNet(cfg.model, geometry).to(device)
    start_meta = None
    if cfg.init is not None:
        start, start_geometry, start_meta = load_model(model_file(cfg.init))
        if start.cfg != cfg.model or start_geometry.mismatch(geometry) is not None:
            raise ValueError(
                f"init {cfg.init}: its network or ring differs from this config's "
                f"(model: {start_meta.get('model')})"
            )
        net.load_state_dict(start.state_dict())
    if cfg.learn == "pose":
        net.generator.requires_grad_(False)
    # what the loss calls with gradients: along sequences only the pose head is
    model: torch.nn.Module = net.pose_head if cfg.sequence > 1 else net
    if world.size > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    opt = torch.optim.AdamW(
        [p for p in net.parameters() if p.requires_grad], lr=cfg.lr, weight_decay=cfg.weight_decay
    )
    total_steps = cfg.epochs * len(loader)
    if total_steps == 0:
        raise ValueError(
            f"{len(train_ds)} training windows are fewer than one batch of {cfg.batch_size} per process"
        )
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: _lr_factor(s, cfg.warmup_steps, total_steps)
    )
    angles = torch.tensor(scan_angles(), dtype=torch.float32, device=device)
    max_range = geometry.max_range

    first_epoch, history = 0, []
    if resume:
        net.load_state_dict(last_weights)
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        first_epoch, history = int(state["epoch"]) + 1, json.loads(state["history"])
        log(f"resuming {out} after epoch {first_epoch}")
    meta_base = {
        "config": cfg.model_dump(mode="json"),
        "data": {
            "train_frames": len(train_data),
            "val_frames": len(val_data),
            "train_recordings": len(train_data.meta),
            "val_recordings": len(val_data.meta),
            "worlds": list(cfg.data.worlds),
        },
        # every stage's recordings, for the held-out checks: a later stage may draw fewer seeds
        "seen": _seen(seed_ranges(cfg.data.model_dump()), start_meta),
    }
    if cfg.init is not None:  # which weights it started from: the file may be replaced later
        weights = model_paths(model_file(cfg.init))[0]
        meta_base["init"] = {
            "file": portable_path(weights),
            "sha256": sha256_file(weights),
        }

    columns = [
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    ]
    bar = Progress(*columns, disable=not (progress and world.main))
    with bar:
        task = bar.add_task(
            "train", total=total_steps, completed=first_epoch * len(loader), info=""
        )
        for epoch in range(first_epoch, cfg.epochs):
            sampler.set_epoch(epoch)
            train_ds.set_epoch(epoch)
            model.train()
            sums: dict[str, float] = {}
            t0, seen = time.time(), 0
            for i, batch in enumerate(loader):
                batch = _to(batch, device)
                if cfg.sequence > 1:
                    losses = sequence_losses(net, model, batch, cfg.loss)
                else:
                    losses = losses_of(
                        model, batch, angles, max_range, cfg.loss, cfg.learn == "all"
                    )
                opt.zero_grad(set_to_none=True)
                losses["total"].backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
                opt.step()
                sched.step()
                for name, v in losses.items():
                    sums[name] = sums.get(name, 0.0) + float(v.detach())
                seen += batch["target"][..., 0].numel() * world.size
                rate = seen / max(time.time() - t0, 1e-9)
                parts = ", ".join(
                    f"{name} {sums[name] / (i + 1):.3f}"
                    for name in ("scan", "pose", "sequence")
                    if name in sums
                )
                bar.update(
                    task,
                    advance=1,
                    description=f"epoch {epoch + 1}/{cfg.epochs}",
                    info=f"loss {sums['total'] / (i + 1):.3f} ({parts})  {rate:.0f} windows/s",
                )
            train_loss = {name: world.mean(v / len(loader)) for name, v in sums.items()}
            val_loss = evaluate_loss(net, val_loader, angles, max_range, cfg.loss, device)
            history.append(
                {
                    "epoch": epoch + 1,
                    "train": train_loss,
                    "val": val_loss,
                    "seconds": time.time() - t0,
                    "windows_per_s": seen / max(time.time() - t0, 1e-9),
                }
            )
            if world.main:
                save_model(out / "last", net, geometry, {**meta_base, "history": history})
                save_training_state(
                    out / "train_state.pt",
                    {
                        "optimizer": opt.state_dict(),
                        "scheduler": sched.state_dict(),
                        "epoch": epoch,
                        "history": json.dumps(history),
                    },
                )
                log(
                    f"epoch {epoch + 1}: train {train_loss['total']:.4f}  val {val_loss['total']:.4f} "
                    f"(scan {val_loss['scan']:.4f}, pose nll {val_loss['nll']:.3f})"
                )
            world.barrier()

    result: dict[str, Any] = {}
    if world.main:
        net_cpu = FrontendNet(cfg.model, geometry)
        net_cpu.load_state_dict({k: v.cpu() for k, v in net.state_dict().items()})
        calibration = calibrate(net_cpu, val_data, cfg.gain_window)
        log(_calibration_line(calibration, len(val_data.meta)))
        result = {
            **meta_base,
            "history": history,
            "calibration": calibration,
            "training": {
                "seconds": time.time() - t_start,
                "data_seconds": t_data,
                "steps": total_steps,
                "processes": world.size,
                "device": str(device),
                "torch": torch.__version__,
                "machine": platform.processor() or platform.machine(),
            },
        }
        save_model(out / "model", net_cpu, geometry, result)
        log(f"wrote {out / 'model.safetensors'} ({time.time() - t_start:.0f} s)")
    world.barrier()
    world.close()
    return result


def recalibrate(
    model: str | Path, cfg: TrainConfig, out: str | Path, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Calibrate a trained model again on ``cfg``'s validation split (the last step of
    :func:`train`, e.g. after the calibration itself changed); its weights stay as they are.
    Writes ``out`` (model files) and returns the new calibration; the old one is kept in the
    JSON's ``calibration_before``."""
    torch.set_num_threads(cfg.threads)
    net, geometry, meta = load_model(model_file(model))
    check_geometry(geometry, RingGeometry.from_config(cfg.ring), str(model), "the config's ring")
    t0 = time.time()
    val_data = build_split(cfg.data, "val", log)
    calibration = calibrate(net, val_data, cfg.gain_window)
    calibration["seconds"] = time.time() - t0
    log(f"{_calibration_line(calibration, len(val_data.meta))} ({calibration['seconds']:.0f} s)")
    config = {**meta.get("config", {}), "gain_window": cfg.gain_window}  # what calibrated it
    save_model(
        out, net, geometry,
        {**meta, "config": config, "calibration": calibration,
         "calibration_before": meta.get("calibration")},
    )  # fmt: skip
    return calibration


def _calibration_line(calibration: dict[str, Any], recordings: int) -> str:
    return (
        f"calibration on {recordings} validation recordings: gain "
        f"{np.round(calibration['motion_gain'], 3).tolist()}, temperature "
        f"{calibration['temperature']:.3f}, NEES {calibration['nees_calibrated']:.2f}"
    )


@torch.no_grad()
def evaluate_loss(
    net: FrontendNet,
    loader,
    angles: torch.Tensor,
    max_range: float,
    cfg: LossConfig,
    device: torch.device,
) -> dict[str, float]:
    net.eval()
    sums: dict[str, float] = {}
    n = 0
    for batch in loader:
        b = len(batch["target"])
        for name, v in losses_of(net, _to(batch, device), angles, max_range, cfg).items():
            sums[name] = sums.get(name, 0.0) + float(v) * b
        n += b
    return {name: v / max(n, 1) for name, v in sums.items()}


def main(argv: list[str] | None = None) -> None:
    """``python -m frontend.train --config C --out D [--resume]`` (what torchrun launches)."""
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--resume", action="store_true")
    a = p.parse_args(argv)
    train(load_config(a.config), a.out, a.resume)


if __name__ == "__main__":
    main()
