"""Batch-1 ``FrontEnd.step`` time per frame on one CPU thread over a recording (prints numbers;
not a test), and how far its outputs are from a reference run's.

    python -m eval.bench.frontend_speed /tmp/rec [--model M] [--passes 5] [--save out.npz]
    python -m eval.bench.frontend_speed /tmp/rec --compare out.npz

Each pass runs the whole recording from a reset front end; every step is timed, in wall time
and in this thread's CPU time (on a shared machine the first also measures the load). ``--save``
writes the first pass's outputs (scan, confidence, relative pose, covariance per frame);
``--compare`` prints the largest absolute difference of this run's outputs from such a file
(e.g. one written by an earlier version of the code).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch

from egst_graph.io.bag import read_bag
from frontend.inference import FrontEnd

OUTPUTS = ("scan", "confidence", "rel_pose", "rel_cov")


def run(
    front: FrontEnd, frames: list, passes: int
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Wall and CPU (this thread's) time of each step in ms, every pass, and the first pass's
    outputs, one array per :data:`OUTPUTS`."""
    wall: list[float] = []
    cpu: list[float] = []
    outputs: dict[str, list[np.ndarray]] = {k: [] for k in OUTPUTS}
    for p in range(passes):
        front.reset()
        for frame in frames:
            t0, c0 = time.perf_counter(), time.thread_time()
            step = front.step(frame)
            cpu.append(1000 * (time.thread_time() - c0))
            wall.append(1000 * (time.perf_counter() - t0))
            if p == 0:
                for k in OUTPUTS:
                    outputs[k].append(getattr(step, k))
    return np.array(wall), np.array(cpu), {k: np.stack(v) for k, v in outputs.items()}


def max_differences(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Largest absolute difference per output; +inf scan beams must be +inf on both sides."""
    out = {}
    for k in OUTPUTS:
        if a[k].shape != b[k].shape:
            raise ValueError(f"{k}: shape {a[k].shape} against the reference's {b[k].shape}")
        same_inf = np.isinf(a[k]) == np.isinf(b[k])
        if not same_inf.all():
            out[k] = float("inf")
            continue
        fin = np.isfinite(a[k])
        out[k] = float(np.abs(a[k][fin] - b[k][fin]).max(initial=0.0))
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("recording", help="a recording (rosbag2 folder or file)")
    p.add_argument("--model", default=None, help="model file; default: the shipped model")
    p.add_argument("--passes", type=int, default=5, help="runs over the whole recording")
    p.add_argument("--save", default=None, help="write the first pass's outputs here (.npz)")
    p.add_argument("--compare", default=None, help="print the max difference from this .npz")
    a = p.parse_args(argv)
    if a.passes < 1:
        p.error(f"--passes must be at least 1, got {a.passes}")
    torch.set_num_threads(1)
    frames = read_bag(a.recording)[0].frames()
    front = FrontEnd.load(a.model)
    load = os.getloadavg()[0]
    wall, cpu, outputs = run(front, frames, a.passes)
    print(
        f"FrontEnd.step over {len(frames)} frames x {a.passes} passes, batch 1, 1 thread, "
        f"load {load:.2f} -> {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    )
    for name, t in (("wall", wall), ("CPU", cpu)):
        print(
            f"  {name}: median {np.median(t):.2f} ms, p95 {np.percentile(t, 95):.2f} ms, "
            f"first step {t[0]:.1f} ms"
        )
    if a.save:
        np.savez(a.save, **outputs)
        print(f"wrote {a.save}")
    if a.compare:
        with np.load(a.compare) as ref:
            diff = max_differences(outputs, {k: ref[k] for k in OUTPUTS})
        print(
            "max abs difference from "
            + str(Path(a.compare))
            + ": "
            + ", ".join(f"{k} {v:.3g}" for k, v in diff.items())
        )


if __name__ == "__main__":
    main()
