"""What scan-to-map measures, against the truth (prints numbers; not a test).

    python -m eval.bench.scan_to_map REC [REC ...] [--odometry learned,wheel,imu] [--config C]

Each recording (a bag with a truth sidecar: `egst simulate`, `egst carmen-to-bag`) goes through
the shipped front end once; the back end then runs on those steps twice, with scan-to-map and
without. For every match (taken by the gate or not) the step it implies from frame k-1 (the
graph's pose then) is set against the true step, beside the odometry's step:
- forward ratio: the steps' forward motion summed over moving frames (true forward over 5 cm),
  over the true sum: 1 is unbiased, below 1 the map holds the scan back;
- median step error (translation, yaw) of the matches and of the odometry;
- NEES per axis (x, y, yaw) of the matches' steps with the covariance the graph gives them: 1
  each where it is calibrated as the between factor it enters as;
- ATE after the final batch, with scan-to-map and without.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from egst_graph import se2
from egst_graph.pipeline import mapper_config
from eval.ablation import FrontEnds
from eval.bench.loops import FrontEndPass

MOVING = 0.05  # m: a frame whose true forward step is longer counts in the forward ratio


def summary(mapper, truth_poses: np.ndarray) -> dict[str, float]:
    """The statistics of the module docstring over ``mapper.registrations``."""
    if not mapper.registrations:
        raise SystemExit("no scan-to-map match in the whole recording: nothing to measure")
    odom = np.asarray(mapper.odom)
    fwd, err, nees = [], [], []
    for k, measured, cov, _ in mapper.registrations:
        true = se2.between(truth_poses[k - 1], truth_poses[k])
        odometry = se2.between(odom[k - 1], odom[k])
        d_match = se2.log(se2.between(true, measured))
        d_odom = se2.log(se2.between(true, odometry))
        fwd.append((true[0], measured[0], odometry[0]))
        err.append((np.hypot(*d_match[:2]), abs(d_match[2]), np.hypot(*d_odom[:2]), abs(d_odom[2])))
        nees.append(d_match**2 / np.diag(cov))
    fwd, err, nees = np.array(fwd), np.array(err), np.array(nees)
    moving = fwd[:, 0] > MOVING
    true_sum = fwd[moving, 0].sum()
    return {
        "matches": len(err),
        "accepted": float(np.mean([r[3] for r in mapper.registrations])),
        "moving": int(moving.sum()),
        "forward_match": fwd[moving, 1].sum() / true_sum if moving.any() else np.nan,
        "forward_odom": fwd[moving, 2].sum() / true_sum if moving.any() else np.nan,
        "err_match_mm": 1000 * np.median(err[:, 0]),
        "err_match_deg": np.degrees(np.median(err[:, 1])),
        "err_odom_mm": 1000 * np.median(err[:, 2]),
        "err_odom_deg": np.degrees(np.median(err[:, 3])),
        "nees_x": nees[:, 0].mean(),
        "nees_y": nees[:, 1].mean(),
        "nees_yaw": nees[:, 2].mean(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="+", help="bags with a truth sidecar")
    ap.add_argument("--odometry", default=None, help="as egst map's (default: all it has)")
    ap.add_argument("--config", default=None, help="back-end YAML (default: built-in)")
    ap.add_argument("--model", default="default", help="front end: a model file or oracle")
    args = ap.parse_args()
    torch.set_num_threads(1)
    on = mapper_config(args.config, odometry=args.odometry)
    off = mapper_config(args.config, odometry=args.odometry, scan_to_map=False)
    fronts = FrontEnds(args.model)
    print(
        "recording            matches  taken  fwd ratio match/odom  step err match (mm, deg)  "
        "odom (mm, deg)  NEES x / y / yaw     ATE with / without (m)"
    )
    for path in args.recordings:
        run = FrontEndPass.run(fronts, path)
        mapper, traj = run.replay(on)
        s = summary(mapper, run.truth)
        ate = [run.errors(t).ate_rmse for t in (traj, run.replay(off)[1])]
        print(
            f"{Path(path).name[:20]:20s} {s['matches']:7d} {s['accepted']:6.0%}  "
            f"{s['forward_match']:8.3f} / {s['forward_odom']:.3f}      "
            f"{s['err_match_mm']:8.1f} {s['err_match_deg']:6.2f}          "
            f"{s['err_odom_mm']:5.1f} {s['err_odom_deg']:5.2f}   "
            f"{s['nees_x']:6.1f} / {s['nees_y']:5.1f} / {s['nees_yaw']:6.1f}   "
            f"{ate[0]:.3f} / {ate[1]:.3f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
