"""The validation sweep that chose the back end's settings: ATE on held-out recordings (prints
numbers; not a test).

    python -m eval.bench.validation [--dir runs/val] [--long] [--odometry learned,wheel,imu]
        [--set KEY=VALUE ...] [--against KEY=VALUE ...]

The recordings are made once into ``--dir`` (one that exists is not made again), as ``egst
simulate`` and ``egst carmen-to-bag`` make them:
- simulated: five 45 s rooms, paper-room, series-2, l-room, corridor, clutter, seeds
  100011..100015;
- real: the sensors simulated along 90 s of two real buildings' logs (CARMEN Freiburg 101 and
  Seattle, seeds 100101 / 100102);
- long (``--long``): 600 s of paper-room and l-room, seeds 100021 / 100022.
The shipped front end runs once per recording; the back end then runs with the default config
and the ``--set`` overrides, and with ``--against`` also with those on top.
Printed: per recording the ATE (m) and its % of the path, then the means over each group. A
simulated seed the model trained or calibrated on is refused.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from egst_graph.config import ConfigError, SimConfig
from egst_graph.io.bag import write_bag
from egst_graph.sim.simulate import simulate
from eval.ablation import AblationError, FrontEnds, RecordingSpec
from eval.bench.loops import FrontEndPass, configured
from eval.data.carmen import read_carmen
from eval.data.real_geometry import RealGeometryConfig, carmen_recording

CARMEN = Path(__file__).resolve().parents[3] / "shared" / "data" / "carmen"
GROUPS = ("simulated", "real", "long")


@dataclass(frozen=True)
class Validation:
    """One validation recording: a simulated world or a CARMEN log, a seed, a duration."""

    group: str  # one of GROUPS
    source: str  # a simulator world, or a CARMEN log's file name
    seed: int
    duration: float

    @property
    def name(self) -> str:
        return f"{self.source.removesuffix('-corrected.log.gz')}-{self.seed}"


SHORT = (
    *(
        Validation("simulated", world, seed, 45.0)
        for world, seed in zip(
            ("paper-room", "series-2", "l-room", "corridor", "clutter"), range(100011, 100016)
        )
    ),
    Validation("real", "freiburg-101-corrected.log.gz", 100101, 90.0),
    Validation("real", "seattle-corrected.log.gz", 100102, 90.0),
)
LONG = (
    Validation("long", "paper-room", 100021, 600.0),
    Validation("long", "l-room", 100022, 600.0),
)


def recordings(long: bool = False) -> tuple[Validation, ...]:
    return SHORT + LONG if long else SHORT


def make_recording(v: Validation, path: Path, carmen: Path = CARMEN) -> None:
    """Write ``v`` as the bag ``path`` (``egst simulate`` / ``egst carmen-to-bag`` with defaults)."""
    if v.group == "real":
        cfg = RealGeometryConfig(max_duration=v.duration, seed=v.seed)
        rec, truth = carmen_recording(read_carmen(carmen / v.source), cfg)
    else:
        rec, truth = simulate(SimConfig(world=v.source, seed=v.seed, duration=v.duration))
    write_bag(path, rec, truth)


def ensure(
    recs: Iterable[Validation], folder: Path, make: Callable[[Validation, Path], None]
) -> list[Path]:
    """The bags of ``recs`` in ``folder``, those missing made with ``make``."""
    paths = []
    for v in recs:
        path = folder / v.name
        if not path.exists():
            print(f"making {path} ...", flush=True)
            make(v, path)
        paths.append(path)
    return paths


def check_held_out(recs: Iterable[Validation], fronts: FrontEnds) -> None:
    """An :class:`~eval.ablation.AblationError` naming a simulated seed the model saw."""
    fronts.check_held_out(
        tuple(
            RecordingSpec(world=v.source, seed=v.seed, duration=v.duration)
            for v in recs
            if v.group != "real"
        )
    )


def means(rows: list[tuple[Validation, list[tuple[float, float]]]]) -> dict[str, np.ndarray]:
    """Per group present: the mean (ATE, %) of each config's column, shape (configs, 2)."""
    return {
        g: np.mean([r for v, r in rows if v.group == g], axis=0)
        for g in GROUPS
        if any(v.group == g for v, _ in rows)
    }


def header(labels: list[str]) -> str:
    """The table's head: ATE and its % of the path under each config's label."""
    return f"{'ATE (m, % of path)':22s}" + "".join(f"{label[:25]:>27s}" for label in labels)


def line(name: str, cells) -> str:
    """A table row: (ATE m, % of path) per config, side by side."""
    return f"{name:22s}" + "".join(f"{ate:17.3f} m {pct:5.2f} %" for ate, pct in cells)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", type=Path, default=Path("runs/val"), help="recordings (made once)")
    ap.add_argument("--long", action="store_true", help="also the two 600 s recordings")
    ap.add_argument("--carmen", type=Path, default=CARMEN, help="folder of the CARMEN logs")
    ap.add_argument("--odometry", default=None, help="as egst map's (default: all it has)")
    ap.add_argument("--config", default=None, help="back-end YAML (default: built-in)")
    ap.add_argument("--model", default="default", help="front end: a model file or oracle")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--against", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    torch.set_num_threads(1)
    recs = recordings(args.long)
    fronts = FrontEnds(args.model)
    columns = [args.set] + ([args.set + args.against] if args.against else [])
    try:
        check_held_out(recs, fronts)
        configs = {
            " ".join(c) or "default": configured(args.config, args.odometry, c) for c in columns
        }
    except (AblationError, ConfigError) as err:
        ap.error(str(err))
    args.dir.mkdir(parents=True, exist_ok=True)
    paths = ensure(recs, args.dir, lambda v, p: make_recording(v, p, args.carmen))
    print(header(list(configs)))
    rows = []
    for v, path in zip(recs, paths):
        run = FrontEndPass.run(fronts, path)
        errors = [run.errors(run.replay(cfg)[1]) for cfg in configs.values()]
        rows.append((v, [(e.ate_rmse, e.ate_percent) for e in errors]))
        print(line(v.name, rows[-1][1]), flush=True)
    for group, m in means(rows).items():
        print(line(f"mean {group}", m))


if __name__ == "__main__":
    main()
