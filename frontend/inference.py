"""Running a trained front end: one frame at a time (:class:`FrontEnd`), or many recordings in
lock-step for evaluation (:func:`rollout`). Both feed the pose head's own motion estimates back
into the window, exactly as a live run must."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

import egst_graph
from egst_graph.config import MotionLimits
from egst_graph.frames import (
    FrontendStep,
    RingGeometry,
    UltrasonicFrame,
    check_step,
    checked_frame,
)
from frontend.checkpoint import check_geometry, load_model, model_paths
from frontend.model import BatchOnePlan, FrontendNet, ScanOutput
from frontend.window import MAX_AGE, MISSING, Window

if TYPE_CHECKING:  # only a type here: importing it would import the simulator (1 s) into every run
    from frontend.data import FrameData

DEFAULT_MODEL = Path(egst_graph.__file__).resolve().parent / "models" / "default"
FIRST_FRAME_COV = np.diag([1e-6, 1e-6, 1e-6])  # no previous frame: the "motion" is exactly zero


def scan_ranges(out: ScanOutput, threshold: float) -> torch.Tensor:
    """SPEC scan: the mode range where the generator is confident something is there, else +inf."""
    return torch.where(
        out.confidence >= threshold, out.mode_range(), torch.full_like(out.hit_logit, torch.inf)
    )


class FrontEnd:
    """A trained front end with its own sliding window: ``step(frame) -> FrontendStep``.

    Its answers are always finite and possible within ``limits``: readings outside the ring's
    limits are read per REP 117 before the network sees them, and an answer that is not finite
    or not possible (:func:`~egst_graph.frames.check_step`) is replaced, said in the step's
    events and never fed back into the window.
    """

    def __init__(
        self,
        net: FrontendNet,
        geometry: RingGeometry,
        meta: dict[str, Any],
        name: str,
        limits: MotionLimits = MotionLimits(),
    ) -> None:
        self.net = net.eval()
        self.geometry = geometry
        self.meta = meta
        self.name = name
        self.limits = limits
        calib = meta.get("calibration", {})
        self.temperature = float(calib.get("temperature", 1.0))
        self.threshold = float(calib.get("confidence_threshold", 0.5))
        self.gain = np.asarray(calib.get("motion_gain", (1.0, 1.0, 1.0)), float)
        self._plan = BatchOnePlan(self.net)  # the net's weights never change here
        self._window = Window(net.cfg.window + 1, geometry.n_sensors)
        self._prev: ScanOutput | None = None
        self._last_stamp: float | None = None  # of the previous frame; None: no frame yet

    @classmethod
    def load(cls, path: str | Path | None = None) -> "FrontEnd":
        """A model file (``X``, ``X.safetensors`` or ``X.json``); None = the shipped default."""
        path = DEFAULT_MODEL if path is None else Path(path)
        net, geometry, meta = load_model(path)
        return cls(net, geometry, meta, str(model_paths(path)[0]))

    def check_geometry(self, ring: RingGeometry, source: str) -> None:
        """Raise :class:`~frontend.checkpoint.GeometryMismatch` unless ``ring`` is the model's."""
        check_geometry(self.geometry, ring, self.name, source)

    def reset(self) -> None:
        self._window.reset()
        self._prev = None
        self._last_stamp = None

    @torch.inference_mode()
    def step(self, frame: UltrasonicFrame) -> FrontendStep:
        frame, events = checked_frame(frame, self.geometry)
        first = self._last_stamp is None
        self._window.push(frame)
        w = self._window.arrays()
        a = [w[k] for k in ("state", "range", "age", "motion")]
        if self._plan is not None:
            out, beams = self._plan.run(*a, self._prev)
            conf, mode, finite = beams.confidence, beams.mode, beams.finite
        else:  # FrontendNet.step's own path
            x = [torch.from_numpy(v)[None] for v in a]
            out = self.net.step(x[0].long(), *x[1:], self._prev)
            conf, mode = (t[0].numpy() for t in (out.cur.confidence, out.cur.mode_range()))
            # (numpy: a tenth of torch's time for this check here)
            finite = all(
                np.isfinite(t.numpy()).all() for t in (out.cur.hit_logit, out.cur.range_logits)
            )
        self._prev = out.cur if finite else None  # None: generated again from the window
        if first:
            rel, cov = np.zeros(3), FIRST_FRAME_COV.copy()
        else:
            rel = self.gain * out.pose.mean.numpy()[0]
            cov = self.gain[:, None] * self.gain * out.pose.first_covariance(self.temperature)
        step = check_step(
            FrontendStep(
                frame,
                np.where(conf >= self.threshold, mode, np.inf).astype(float),  # as scan_ranges
                conf.astype(float),
                rel,
                cov,
                tuple(events),
            ),
            None if first else frame.stamp - self._last_stamp,
            self.limits,
        )
        self._window.set_motion(step.rel_pose)
        self._last_stamp = frame.stamp
        return step


@dataclass
class Rollout:
    """Per frame of a :class:`FrameData` (same order): what the front end said."""

    scan: np.ndarray  # (F, 720) SPEC scan (+inf where not confident)
    confidence: np.ndarray  # (F, 720)
    mode: np.ndarray  # (F, 720) mode range, confident or not
    rel_pose: np.ndarray  # (F, 3), zero for each recording's first frame; times the gain
    rel_cov: np.ndarray  # (F, 3, 3), scaled by the gain, temperature 1
    ms_per_step: float  # wall time of one lock-step over all recordings / number of recordings


@torch.inference_mode()
def rollout(
    net: FrontendNet, data: FrameData, threshold: float = 0.5, gain: np.ndarray | None = None
) -> Rollout:
    """Every recording of ``data`` through the front end, closed loop, all recordings at once;
    the relative poses times ``gain`` (the calibration's motion gain; None: 1), as fed back."""
    g = torch.ones(3) if gain is None else torch.tensor(gain, dtype=torch.float32)
    net = net.eval()
    k, n = net.cfg.window, data.state.shape[1]
    n_rec = len(data.meta)
    lengths = np.bincount(data.rec, minlength=n_rec)
    t_max = int(lengths.max())
    # Frames laid out (recording, K pad frames + time); padding is "missing", like a fresh Window.
    state = np.full((n_rec, k + t_max, n), MISSING, np.int64)
    rng = np.zeros((n_rec, k + t_max, n), np.float32)
    age = np.full((n_rec, k + t_max, n), MAX_AGE, np.float32)
    state[data.rec, k + data.index] = data.state
    rng[data.rec, k + data.index] = data.range
    age[data.rec, k + data.index] = data.age
    into = torch.zeros(n_rec, k + t_max, 3)  # estimated motion into each frame
    state, rng, age = torch.from_numpy(state), torch.from_numpy(rng), torch.from_numpy(age)
    out_scan = np.full((n_rec, t_max, 720), np.inf, np.float32)
    out_conf = np.zeros((n_rec, t_max, 720), np.float32)
    out_mode = np.zeros((n_rec, t_max, 720), np.float32)
    out_pose = np.zeros((n_rec, t_max, 3))
    out_cov = np.zeros((n_rec, t_max, 3, 3))
    prev = None
    start = time.perf_counter()
    for t in range(t_max):
        w = slice(t, t + k + 1)
        out = net.step(state[:, w], rng[:, w], age[:, w], into[:, t + 1 : t + k], prev)
        prev = out.cur
        if t > 0:
            into[:, t + k] = g * out.pose.mean
            out_pose[:, t] = into[:, t + k].double().numpy()
            out_cov[:, t] = (torch.outer(g, g) * out.pose.covariance()).double().numpy()
        out_scan[:, t] = scan_ranges(out.cur, threshold).numpy()
        out_conf[:, t] = out.cur.confidence.numpy()
        out_mode[:, t] = out.cur.mode_range().numpy()
    ms = 1000 * (time.perf_counter() - start) / max(1, t_max)
    out_cov[:, 0] = FIRST_FRAME_COV
    pick = (data.rec, data.index)
    return Rollout(
        out_scan[pick], out_conf[pick], out_mode[pick], out_pose[pick], out_cov[pick], ms / n_rec
    )
