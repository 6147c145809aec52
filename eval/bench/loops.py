"""Loop closures against the truth (prints numbers; not a test).

    python -m eval.bench.loops REC [REC ...] [--odometry learned,wheel,imu] [--config C]
        [--set KEY=VALUE ...] [--model M]

Each recording (a bag with a truth sidecar: `egst simulate`, `egst carmen-to-bag`) goes through
the shipped front end once, then the back end (its config: ``--config`` with ``--set`` on top,
e.g. ``--set loops.cov_scale=100``). Every loop closure it tried, kept by the robust kernel or
not, is set against the true relative pose between its two frames. Printed per recording:
- loops tried and kept;
- of the kept ones: median and p90 translation (m) and yaw (deg) error, the median NEES (3 dof,
  with the covariance the graph got: consistent is the chi-square median, 2.37), and the fraction
  off by more than 0.3 m or 3 deg;
- ATE after the final batch (m).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml

from backend.mapper import Mapper, MapperConfig
from egst_graph import se2
from egst_graph.config import ConfigError, build
from egst_graph.frames import FrontendStep, Recording
from egst_graph.io.bag import read_bag
from egst_graph.pipeline import build_mapper, mapper_config
from eval.ablation import FrontEnds
from eval.metrics import TrajectoryErrors, trajectory_errors

CHI2_3_MEDIAN = 2.366  # the median NEES of a consistent 3-dof estimate
OFF_M, OFF_DEG = 0.3, 3.0  # a kept loop off by more than either is counted as off


def configured(path: str | None, odometry: str | None, sets: list[str]) -> MapperConfig:
    """The back-end config (``mapper_config``) with ``KEY=VALUE`` overrides, dotted keys into
    its sections (values read as YAML); a bad key or value is a ``ConfigError`` naming it."""
    data = mapper_config(path, odometry=odometry).model_dump()
    for item in sets:
        key, eq, value = item.partition("=")
        if not eq:
            raise ConfigError(f"--set {item!r}: need KEY=VALUE")
        *sections, last = key.split(".")
        node = data
        for i, section in enumerate(sections):
            node = node.get(section) if isinstance(node, dict) else None
            if not isinstance(node, dict):
                raise ConfigError(f"--set: {'.'.join(sections[: i + 1])}: not a config section")
        node[last] = yaml.safe_load(value)
    return build(MapperConfig, data, "--set")


@dataclass
class FrontEndPass:
    """A recording through the front end once, to replay the back end on."""

    rec: Recording
    steps: list[FrontendStep]
    stamps: np.ndarray
    truth: np.ndarray  # the true poses at the steps' stamps

    @classmethod
    def run(cls, fronts: FrontEnds, path: str | Path) -> FrontEndPass:
        """A fresh front end of ``fronts``' kind (the oracle included) over the recording."""
        rec, truth = read_bag(path)
        if truth is None:
            raise SystemExit(f"{path}: no truth sidecar: this bench needs the true poses")
        front = fronts.make(rec, truth, seed=0)
        why = front.geometry.mismatch(rec.ring)
        if why is not None:
            raise SystemExit(f"{path}: the sensor ring does not match the front end's: {why}")
        steps = [front.step(frame) for frame in rec.frames()]
        stamps = np.array([s.frame.stamp for s in steps])
        return cls(rec, steps, stamps, se2.interpolate(truth.frame_stamps, truth.poses, stamps))

    def replay(self, cfg: MapperConfig) -> tuple[Mapper, np.ndarray]:
        """The back end over the steps; the mapper (its scan-to-map registrations and loop_log
        kept) and the final trajectory."""
        mapper, _ = build_mapper(self.rec, cfg)
        mapper.registrations, mapper.loop_log = [], []
        for step in self.steps:
            mapper.step(step)
        return mapper, mapper.finish()

    def errors(self, traj: np.ndarray) -> TrajectoryErrors:
        return trajectory_errors(self.stamps, traj, self.stamps, self.truth)


def summary(loop_log: list, truth_poses: np.ndarray) -> dict[str, float]:
    """The statistics of the module docstring over a mapper's ``loop_log``; NaN where no loop
    was kept."""
    err = []
    for i, j, rel, cov, _ in loop_log:
        true = se2.between(truth_poses[i], truth_poses[j])
        d = se2.between(true, rel)
        nees = se2.nees(rel[None], cov[None], true[None])[0]
        err.append((np.hypot(d[0], d[1]), np.degrees(abs(se2.wrap(d[2]))), nees))
    kept = np.array([e for e, (*_, ok) in zip(err, loop_log) if ok]).reshape(-1, 3)
    if not len(kept):
        kept = np.full((1, 3), np.nan)
    return {
        "tried": len(loop_log),
        "kept": sum(ok for *_, ok in loop_log),
        "err_m": np.median(kept[:, 0]),
        "err_m_p90": np.percentile(kept[:, 0], 90),
        "err_deg": np.median(kept[:, 1]),
        "err_deg_p90": np.percentile(kept[:, 1], 90),
        "nees": np.median(kept[:, 2]),
        "off": np.mean((kept[:, 0] > OFF_M) | (kept[:, 1] > OFF_DEG)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="+", help="bags with a truth sidecar")
    ap.add_argument("--odometry", default=None, help="as egst map's (default: all it has)")
    ap.add_argument("--config", default=None, help="back-end YAML (default: built-in)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--model", default="default", help="front end: a model file or oracle")
    args = ap.parse_args()
    torch.set_num_threads(1)
    try:
        cfg = configured(args.config, args.odometry, args.set)
    except ConfigError as err:
        ap.error(str(err))
    fronts = FrontEnds(args.model)
    print(
        f"loops.cov_scale {cfg.loops.cov_scale:g}; NEES median of a consistent loop "
        f"{CHI2_3_MEDIAN}; off: beyond {OFF_M} m or {OFF_DEG} deg\n"
        "recording              tried  kept  err med / p90 (m)  yaw med / p90 (deg)  "
        "NEES med   off    ATE (m)"
    )
    for path in args.recordings:
        run = FrontEndPass.run(fronts, path)
        mapper, traj = run.replay(cfg)
        s = summary(mapper.loop_log, run.truth)
        print(
            f"{Path(path).name[:22]:22s} {s['tried']:5d} {s['kept']:5d}    "
            f"{s['err_m']:6.3f} / {s['err_m_p90']:.3f}      {s['err_deg']:6.2f} / "
            f"{s['err_deg_p90']:5.2f}     {s['nees']:8.1f}  {s['off']:4.0%}  "
            f"{run.errors(traj).ate_rmse:8.3f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
