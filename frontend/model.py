"""The front-end network: a transformer scan generator and a CNN pose head with covariance.

One frame's path through it (batch axis first everywhere):

1. :func:`reading_features`: every reading of the K-frame window becomes a token, in the
   coordinates of the *predicted* current pose (the frame before, moved on by the last known
   motion: constant velocity). Its features say where the sensor was, which way it looked,
   what it answered (one-hot state, range, echo point) and how old the answer is.
2. :class:`ScanGenerator`: self-attention over the tokens, then beam queries (one per
   ``beams_per_query`` beams, encoded by their angle) cross-attend to them and emit, per beam,
   the probability that something is within range and a *distribution* over its range (bins).
   A distribution, not a mean: regressing a many-valued answer with MSE gives blobs
   (FEASIBILITY), the mode of a distribution keeps corners and boxes.
3. :class:`PoseHead`: a circular 1-D CNN over the previous and current generated scans plus an
   MLP over the raw (K+1)-frame window gives the motion since the previous frame and a full 3x3
   covariance (Cholesky factor) in Pose2 tangent order (x, y, yaw). It is deliberately *not*
   given its own earlier motions: with them it learns constant velocity from the (perfect)
   training labels and, fed its own estimates in a live run, drifts towards zero motion
   (measured: 15 mm per frame with true past motions, 83 mm closed loop, zero motion 88 mm).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field, model_validator
from torch import nn

from egst_graph.config import _Section
from egst_graph.frames import SCAN_BEAMS, RingGeometry
from frontend.window import ECHO, MAX_AGE, N_STATES


class ModelConfig(_Section):
    """Size and shape of the network (the checkpoint stores it, so a model rebuilds itself)."""

    window: int = Field(3, ge=2, le=32, description="K: frames the scan generator sees (paper: 3)")
    d_model: int = Field(64, ge=8, le=512)
    heads: int = Field(4, ge=1, le=16)
    encoder_layers: int = Field(2, ge=1, le=8)
    decoder_layers: int = Field(2, ge=1, le=8)
    beams_per_query: int = Field(4, ge=1, le=60, description="beams decoded from one query token")
    range_bins: int = Field(50, ge=4, le=500, description="bins of the per-beam range distribution")
    pose_channels: int = Field(32, ge=4, le=256)
    pose_hidden: int = Field(128, ge=8, le=1024)
    pose_scale_xy: float = Field(
        0.1, gt=0.0, le=10.0, description="m; normalises translations inside the net"
    )
    pose_scale_yaw: float = Field(
        0.1, gt=0.0, le=10.0, description="rad; normalises yaw inside the net"
    )

    @model_validator(mode="after")
    def _fits(self) -> "ModelConfig":
        if SCAN_BEAMS % self.beams_per_query:
            raise ValueError(
                f"beams_per_query {self.beams_per_query} does not divide {SCAN_BEAMS} beams"
            )
        if self.d_model % self.heads:
            raise ValueError(f"heads {self.heads} does not divide d_model {self.d_model}")
        return self


# ---------------------------------------------------------------------------------------------
# SE(2) on tensors (same conventions as egst_graph.se2)


def se2_compose(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a[..., 2]), torch.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return torch.stack([x, y, a[..., 2] + b[..., 2]], dim=-1)


def se2_inverse(a: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a[..., 2]), torch.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return torch.stack([x, y, -a[..., 2]], dim=-1)


def frame_poses(motion: torch.Tensor, k: int) -> torch.Tensor:
    """Poses ``(B, k, 3)`` of a k-frame window in its predicted current frame.

    ``motion (B, k - 2, 3)`` holds the known motions between frames 0..k-2. The current frame's
    own motion is not known yet; it is predicted as the last known one (constant velocity), so
    the reference is where the robot probably is now.
    """
    b = motion.shape[0]
    zero = motion.new_zeros(b, 3)
    guess = motion[:, -1] if motion.shape[1] else zero
    poses = [se2_inverse(guess)]  # frame k-2 in the predicted current frame
    for i in range(k - 3, -1, -1):
        poses.insert(0, se2_compose(poses[0], se2_inverse(motion[:, i])))
    poses.append(zero)  # frame k-1 is the reference itself
    return torch.stack(poses, dim=1)


# ---------------------------------------------------------------------------------------------


def reading_features(
    state: torch.Tensor,
    rng: torch.Tensor,
    age: torch.Tensor,
    motion: torch.Tensor,
    mounts: torch.Tensor,
    max_range: float,
) -> torch.Tensor:
    """Token features ``(B, k * N, 14)`` of a k-frame window (see module docstring)."""
    b, k, n = state.shape
    poses = frame_poses(motion, k)  # (B, k, 3)
    sensor = se2_compose(poses[:, :, None, :], mounts[None, None])  # (B, k, N, 3)
    cos, sin = torch.cos(sensor[..., 2]), torch.sin(sensor[..., 2])
    onehot = F.one_hot(state.long(), N_STATES).to(rng.dtype)
    echo_x = (sensor[..., 0] + rng * cos) * onehot[..., 0]
    echo_y = (sensor[..., 1] + rng * sin) * onehot[..., 0]
    lag = (k - 1 - torch.arange(k, device=state.device, dtype=rng.dtype)) / k
    feats = torch.cat(
        [
            sensor[..., :2] / max_range,
            cos[..., None],
            sin[..., None],
            onehot,
            (rng / max_range)[..., None],
            (echo_x / max_range)[..., None],
            (echo_y / max_range)[..., None],
            (age / MAX_AGE)[..., None],
            lag[None, :, None, None].expand(b, k, n, 1),
        ],
        dim=-1,
    )
    return feats.reshape(b, k * n, -1)


N_FEATURES = 14


class CrossBlock(nn.Module):
    """Queries attend to the encoded readings, then an MLP (pre-norm, residual)."""

    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        self.norm_q, self.norm_kv, self.norm_mlp = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, d))

    def forward(self, q: torch.Tensor, kv: torch.Tensor) -> torch.Tensor:
        kv = self.norm_kv(kv)
        q = q + self.attn(self.norm_q(q), kv, kv, need_weights=False)[0]
        return q + self.mlp(self.norm_mlp(q))


@dataclass
class ScanOutput:
    hit_logit: torch.Tensor  # (B, 720): "something within range" logit
    range_logits: torch.Tensor  # (B, 720, R): distribution of the range given a hit
    bin_centres: torch.Tensor  # (R,) m
    probs: torch.Tensor | None = None  # softmax of range_logits where its maker already has it

    @property
    def confidence(self) -> torch.Tensor:
        return torch.sigmoid(self.hit_logit)

    def range_probs(self) -> torch.Tensor:
        """(B, 720, R) the range distribution given a hit."""
        return torch.softmax(self.range_logits, -1) if self.probs is None else self.probs

    def mean_range(self) -> torch.Tensor:
        """Expected range given a hit (differentiable; what the paper's losses see)."""
        return (self.range_probs() * self.bin_centres).sum(-1)

    def mode_range(self) -> torch.Tensor:
        """The most likely range, refined by the mean over the peak bin and its neighbours.

        This is the point estimate the scan reports: it stays on one surface where the
        distribution has two (a box in front of a wall), where the mean would fall between them.
        """
        p = self.range_probs()
        peak = p.argmax(-1, keepdim=True)
        # The three bins around the peak, zero-padded: an end bin has one neighbour.
        at = peak + torch.arange(3, device=p.device)
        w = F.pad(p, (1, 1)).gather(-1, at)
        return (w * F.pad(self.bin_centres, (1, 1))[at]).sum(-1) / w.sum(-1).clamp_min(1e-12)


class ScanGenerator(nn.Module):
    def __init__(self, cfg: ModelConfig, geometry: RingGeometry) -> None:
        super().__init__()
        self.cfg = cfg
        self.max_range = float(geometry.max_range)
        self.register_buffer("mounts", torch.tensor(geometry.mounts, dtype=torch.float32))
        d = cfg.d_model
        self.embed = nn.Linear(N_FEATURES, d)
        layer = nn.TransformerEncoderLayer(
            d, cfg.heads, 2 * d, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, cfg.encoder_layers, enable_nested_tensor=False)
        n_q = SCAN_BEAMS // cfg.beams_per_query
        # Query j covers beams j*bpq .. j*bpq+bpq-1 (SPEC layout); encode the angle of its centre.
        theta = -math.pi + (
            torch.arange(n_q) * cfg.beams_per_query + (cfg.beams_per_query - 1) / 2
        ) * (2 * math.pi / SCAN_BEAMS)
        harmonics = torch.arange(1, 5, dtype=torch.float32)
        self.register_buffer(
            "query_fourier",
            torch.cat(
                [torch.cos(theta[:, None] * harmonics), torch.sin(theta[:, None] * harmonics)],
                dim=1,
            ),
        )
        self.query_embed = nn.Linear(8, d)
        self.decoder = nn.ModuleList(CrossBlock(d, cfg.heads) for _ in range(cfg.decoder_layers))
        # Neighbouring queries see each other: walls and corners span several of them.
        self.smooth = nn.Conv1d(d, d, 5, padding=2, padding_mode="circular")
        self.norm_out = nn.LayerNorm(d)
        self.head = nn.Linear(d, cfg.beams_per_query * (1 + cfg.range_bins))
        edges = torch.linspace(0.0, self.max_range, cfg.range_bins + 1)
        self.register_buffer("bin_centres", 0.5 * (edges[1:] + edges[:-1]))

    def forward(
        self, state: torch.Tensor, rng: torch.Tensor, age: torch.Tensor, motion: torch.Tensor
    ) -> ScanOutput:
        """``state/rng/age (B, K, N)``, ``motion (B, K - 2, 3)`` (motions between frames 0..K-2)."""
        tokens = self.encoder(
            self.embed(reading_features(state, rng, age, motion, self.mounts, self.max_range))
        )
        b = tokens.shape[0]
        q = self.query_embed(self.query_fourier).expand(b, -1, -1)
        for block in self.decoder:
            q = block(q, tokens)
        q = q + self.smooth(q.transpose(1, 2)).transpose(1, 2)
        out = self.head(self.norm_out(q)).reshape(b, SCAN_BEAMS, 1 + self.cfg.range_bins)
        return ScanOutput(out[..., 0], out[..., 1:], self.bin_centres)


@dataclass
class PoseOutput:
    mean: torch.Tensor  # (B, 3) x, y (m), yaw (rad)
    chol: torch.Tensor  # (B, 3, 3) lower-triangular, in the net's normalised units
    scale: torch.Tensor  # (3,) the normalisation

    def covariance(self, temperature: float = 1.0) -> torch.Tensor:
        """(B, 3, 3) covariance in metres / radians, scaled by the calibration temperature."""
        s = self.scale[:, None] * self.chol  # S L: S L L^T S without the diagonal matrices
        return temperature * s @ s.transpose(-1, -2)

    def first_covariance(self, temperature: float = 1.0) -> np.ndarray:
        """``covariance(temperature)[0]`` in numpy, the same float32 products (the live front
        end's: at batch 1 the tensor ops took 113 us here, measured inside ``FrontEnd.step``)."""
        s = self.scale.numpy()[:, None] * self.chol.numpy()[0]
        return (temperature * s) @ s.T


class PoseHead(nn.Module):
    SCAN_POOL = 4  # 720 beams -> 180 cells of 2 deg before the CNN

    def __init__(self, cfg: ModelConfig, geometry: RingGeometry) -> None:
        super().__init__()
        self.max_range = float(geometry.max_range)
        c = cfg.pose_channels
        conv = dict(padding=2, padding_mode="circular")
        self.cnn = nn.Sequential(  # 180 -> 90 -> 45 -> 15 cells around the robot
            nn.Conv1d(4, c, 5, **conv),
            nn.GELU(),
            nn.Conv1d(c, c, 5, stride=2, **conv),
            nn.GELU(),
            nn.Conv1d(c, 2 * c, 5, stride=2, **conv),
            nn.GELU(),
            nn.Conv1d(2 * c, 2 * c, 5, stride=3, **conv),
            nn.GELU(),
        )
        n_cells = SCAN_BEAMS // self.SCAN_POOL // 12
        w, n = cfg.window + 1, geometry.n_sensors
        n_in = 2 * c * n_cells + w * n * (N_STATES + 2) + (w - 1) * n * 2
        h = cfg.pose_hidden
        self.mlp = nn.Sequential(
            nn.Linear(n_in, h), nn.GELU(), nn.Linear(h, h), nn.GELU(), nn.Linear(h, 9)
        )
        self.register_buffer(
            "scale", torch.tensor([cfg.pose_scale_xy, cfg.pose_scale_xy, cfg.pose_scale_yaw])
        )
        self.register_buffer("tril", torch.tril_indices(3, 3, -1))

    def forward(
        self,
        prev: ScanOutput,
        cur: ScanOutput,
        state: torch.Tensor,
        rng: torch.Tensor,
        age: torch.Tensor,
    ) -> PoseOutput:
        """Scans of frames K-1 and K and the raw ``(B, K+1, N)`` window."""
        # The scans are inputs here, not something the pose loss may reshape.
        scans = torch.stack(
            [
                prev.mean_range().detach() / self.max_range,
                prev.confidence.detach(),
                cur.mean_range().detach() / self.max_range,
                cur.confidence.detach(),
            ],
            dim=1,
        )
        scans = F.avg_pool1d(scans, self.SCAN_POOL)
        onehot = F.one_hot(state.long(), N_STATES).to(rng.dtype)
        window = torch.cat(
            [onehot, (rng / self.max_range)[..., None], (age / MAX_AGE)[..., None]], -1
        )
        # How much each sensor's echo moved since the frame before: the direct trace of the motion
        # along that sensor's axis, which a plain MLP over ranges would have to discover.
        both = onehot[:, 1:, :, 0] * onehot[:, :-1, :, 0]
        # (clipped: a jump to another surface is not motion)
        step = (both * (rng[:, 1:] - rng[:, :-1]) / self.scale[0]).clamp(-3.0, 3.0)
        change = torch.stack([step, both], -1)
        x = torch.cat([self.cnn(scans).flatten(1), window.flatten(1), change.flatten(1)], 1)
        out = self.mlp(x)
        b = out.shape[0]
        chol = torch.diag_embed(torch.exp(out[:, 3:6].clamp(-7.0, 3.0)))
        chol = chol.index_put(
            (torch.arange(b, device=out.device)[:, None], self.tril[0][None], self.tril[1][None]),
            out[:, 6:9],
        )
        return PoseOutput(out[:, :3] * self.scale, chol, self.scale)


@dataclass
class FrontendOutput:
    prev: ScanOutput  # scan of frame K-1 (the previous frame)
    cur: ScanOutput  # scan of frame K (the current one)
    pose: PoseOutput  # motion from frame K-1 to frame K


class FrontendNet(nn.Module):
    """Both networks on a (K+1)-frame window: two scans (previous, current) and the motion between.

    Inputs everywhere: ``state/rng/age (B, K+1, N)`` oldest frame first and ``motion (B, K-1, 3)``,
    the known motions between frames 0..K-1 (the motion into frame K is what the pose head
    estimates).
    """

    def __init__(self, cfg: ModelConfig, geometry: RingGeometry) -> None:
        super().__init__()
        self.cfg = cfg
        self.generator = ScanGenerator(cfg, geometry)
        self.pose_head = PoseHead(cfg, geometry)

    def forward(
        self, state: torch.Tensor, rng: torch.Tensor, age: torch.Tensor, motion: torch.Tensor
    ) -> FrontendOutput:
        """Training: both scans are generated (one batched call) and both are supervised."""
        k, b = self.cfg.window, state.shape[0]
        both = [torch.cat([x[:, :k], x[:, 1:]], 0) for x in (state, rng, age)]
        scans = self.generator(*both, torch.cat([motion[:, : k - 2], motion[:, 1:]], 0))
        prev = ScanOutput(scans.hit_logit[:b], scans.range_logits[:b], scans.bin_centres)
        cur = ScanOutput(scans.hit_logit[b:], scans.range_logits[b:], scans.bin_centres)
        return FrontendOutput(prev, cur, self.pose_head(prev, cur, state, rng, age))

    def step(
        self,
        state: torch.Tensor,
        rng: torch.Tensor,
        age: torch.Tensor,
        motion: torch.Tensor,
        prev: ScanOutput | None,
    ) -> FrontendOutput:
        """Inference: the previous scan is the one generated at the previous step (the same
        window and motions, so the same numbers), so only the current scan is generated
        (:class:`BatchOnePlan` computes the same for one window in fewer ops)."""
        prev, cur = self.scans(state, rng, age, motion, prev)
        return FrontendOutput(prev, cur, self.pose_head(prev, cur, state, rng, age))

    def scans(
        self,
        state: torch.Tensor,
        rng: torch.Tensor,
        age: torch.Tensor,
        motion: torch.Tensor,
        prev: ScanOutput | None,
    ) -> tuple[ScanOutput, ScanOutput]:
        """The two scans of :meth:`step`: ``prev`` as given (generated when None) and the
        current one."""
        k = self.cfg.window
        cur = self.generator(state[:, 1:], rng[:, 1:], age[:, 1:], motion[:, 1:])
        if prev is None:
            prev = self.generator(state[:, :k], rng[:, :k], age[:, :k], motion[:, : k - 2])
        return prev, cur


# ---------------------------------------------------------------------------------------------
# Batch-1 inference


Affine = tuple[torch.Tensor, torch.Tensor]  # (bias, weight transposed): x -> addmm(b, x, w)


def _affine(m: nn.Linear, rows: slice | torch.Tensor = slice(None)) -> Affine:
    """A linear layer's output ``rows`` as an :data:`Affine`."""
    return m.bias.detach()[rows], m.weight.detach()[rows].T.contiguous()


def _norm(m: nn.LayerNorm) -> tuple:
    return m.normalized_shape, m.weight.detach(), m.bias.detach(), m.eps


def _normed_affine(norm: nn.LayerNorm, w: torch.Tensor, b: torch.Tensor) -> Affine:
    """``x -> LayerNorm(x) @ w.T + b`` as an :data:`Affine` on the norm without its own scale and
    shift (folded into the weights, in float64), for projections that share one norm."""
    g, beta = norm.weight.detach().double(), norm.bias.detach().double()
    w = w.double()
    return (b.double() + w @ beta).float(), (w * g).T.float().contiguous()


def _conv(m: nn.Conv1d, length: int) -> tuple[Affine, np.ndarray]:
    """A circular 1-D convolution over ``length`` positions as (:data:`Affine` over its input
    windows, taps x in channels; the input rows of every window, flat)."""
    taps, pad, stride = m.kernel_size[0], m.padding[0], m.stride[0]
    if m.padding_mode != "circular":
        raise ValueError(f"{m}: the batch-1 path needs circular padding")
    starts = torch.arange((length + 2 * pad - taps) // stride + 1) * stride - pad
    rows = (starts[:, None] + torch.arange(taps)) % length
    w = m.weight.detach().transpose(1, 2).flatten(1)
    return (m.bias.detach(), w.T.contiguous()), rows.flatten().numpy()


def _placement(mounts: np.ndarray, max_range: float) -> np.ndarray:
    """``(4, N * 4)``: a frame's ``(x / max_range, y / max_range, cos yaw, sin yaw)`` times this
    is, per sensor mounted at ``mounts (N, 3)``, the same four numbers of the sensor (its mount
    composed on the frame's pose; the sensor's yaw through the angle sum)."""
    mx, my = mounts[:, 0] / max_range, mounts[:, 1] / max_range
    cm, sm = np.cos(mounts[:, 2]), np.sin(mounts[:, 2])
    one, zero = np.ones_like(mx), np.zeros_like(mx)
    place = np.stack(
        [
            np.stack([one, zero, zero, zero], -1),  # x over max_range
            np.stack([zero, one, zero, zero], -1),  # y
            np.stack([mx, my, cm, sm], -1),  # cos yaw
            np.stack([-my, mx, -sm, cm], -1),  # sin yaw
        ]
    )  # (4 frame numbers, N, 4 sensor numbers)
    return place.reshape(4, -1)


def _circular_conv(x: torch.Tensor, conv: tuple[Affine, np.ndarray]) -> torch.Tensor:
    """Conv1d with circular padding on a contiguous ``x (L, C)`` (positions first): one matmul
    over the windows gathered as rows (numpy's take: half of index_select's time here).
    Returns ``(L_out, C_out)``."""
    (b, w), rows = conv
    return torch.addmm(b, torch.from_numpy(x.numpy().take(rows, 0).reshape(-1, len(w))), w)


@contextmanager
def _without_onednn() -> Iterator[None]:
    """oneDNN off for the batch-1 path (restored after): with it on, ``F.gelu`` of a contiguous
    float tensor goes to oneDNN, whose cost per call outweighs these small layers' arithmetic;
    ATen's own vectorised kernel takes 3 us instead of 11 for a (1, 128) row, 10 instead of 16 for
    (36, 128), 21 instead of 27 for (90, 128) (measured, one thread, with the transposed view the
    previous code passed to keep oneDNN out). ``torch.backends.mkldnn.flags`` does the same but
    costs 19 us a call and warns about TF32; these two calls cost well under 1 us."""
    was = torch._C._get_mkldnn_enabled()
    torch._C._set_mkldnn_enabled(False)
    try:
        yield
    finally:
        torch._C._set_mkldnn_enabled(was)


def _heads(x: torch.Tensor, n: int, heads: int) -> torch.Tensor:
    """``(L, n * d)`` packed projections -> ``(n, heads, L, d / heads)``."""
    return x.view(x.shape[0], n, heads, -1).permute(1, 2, 0, 3)


def _attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Attention of queries already scaled by 1 / sqrt(dh), ``(heads, L, dh)`` each, merged
    back to ``(L, heads * dh)`` (bmm: matmul's broadcasting costs more than the product here)."""
    x = torch.bmm(torch.softmax(torch.bmm(q, k.transpose(1, 2)), -1), v)
    return x.transpose(0, 1).reshape(x.shape[1], -1)


def _attention(m: nn.MultiheadAttention) -> tuple[torch.Tensor, torch.Tensor, Affine]:
    """Packed in-projection (bias, weight) in PyTorch's layout, the queries' rows times
    1 / sqrt(dh) as attention scales them, and the out-projection."""
    w, b = m.in_proj_weight.detach(), m.in_proj_bias.detach()
    scale = torch.ones(len(w), 1)
    scale[: m.embed_dim] = 1.0 / math.sqrt(m.head_dim)
    return b * scale[:, 0], w * scale, _affine(m.out_proj)


@dataclass
class Beams:
    """One generated scan per beam, in numpy (``(720,)`` each): what the live front end and the
    pose head read from it."""

    confidence: np.ndarray  # sigmoid of the hit logit
    mean: np.ndarray  # ScanOutput.mean_range
    mode: np.ndarray  # ScanOutput.mode_range
    finite: bool  # every logit (hit and range) finite


class BeamReader:
    """:class:`Beams` of one scan from its ``hit (720,)`` and ``range (720, R)`` logits
    (float32 numpy): ``reader(hit, logits)``.

    The softmax's normaliser cancels in both the mean and the mode, so both come from
    ``e = exp(logit - max)`` laid out bins first (every reduction then runs along the beams):
    the mode's peak is the first bin where ``e`` is 1 (argmax of the probabilities, ties
    included), its neighbours zero-padded as in :meth:`ScanOutput.mode_range`.
    """

    def __init__(self, bin_centres: np.ndarray, beams: int = SCAN_BEAMS) -> None:
        n_bins = len(bin_centres)
        self.centres = np.zeros(n_bins + 2, np.float32)  # zero-padded, as e's rows
        self.centres[1:-1] = bin_centres
        self.sums = np.stack([self.centres, np.ones_like(self.centres)])
        # The first peak ranks highest; a beam without one (nan logits) gets the last bin.
        self.rank = np.arange(n_bins, 0, -1, dtype=np.min_scalar_type(n_bins))[:, None]
        self.around = np.arange(3)[:, None]  # padded rows of a peak and its neighbours
        self.flat = self.around * beams + np.arange(beams)  # their flat offsets in e
        self._e = np.zeros((n_bins + 2, beams), np.float32)  # e, its zero rows the padding

    def __call__(self, hit: np.ndarray, logits: np.ndarray) -> Beams:
        n_bins, e = len(self.rank), self._e
        lt = np.ascontiguousarray(logits.T)  # (R, 720)
        top = lt.max(0)
        t = torch.from_numpy(e[1:-1])
        torch.sub(torch.from_numpy(lt), torch.from_numpy(top), out=t).exp_()  # (torch's
        # exp: half of numpy's time here)
        # max and min propagate nan; so these see every nan and infinity, in a third of the
        # time isfinite takes over all the logits
        finite = bool(
            np.isfinite(top).all() and np.isfinite(lt.min(0)).all() and np.isfinite(hit).all()
        )
        weighted, total = self.sums @ e
        peak = np.minimum(n_bins - ((e[1:-1] == 1.0) * self.rank).max(0), n_bins - 1)
        peak = peak.astype(np.intp)
        w = e.take(peak * e.shape[1] + self.flat)  # (3, 720)
        return Beams(
            torch.sigmoid(torch.from_numpy(hit)).numpy(),
            weighted / total,
            (w * self.centres[peak + self.around]).sum(0) / w.sum(0),  # w.sum >= 1: e is 1 at
            # the peak
            finite,
        )


class BatchOnePlan:
    """:meth:`FrontendNet.step` for one window at inference, in few tensor ops.

    The network is small (about 14 M multiply-adds a frame, counted from the layer sizes): at
    batch 1, op overhead weighs as much as arithmetic. This computes the same functions in
    fewer ops, for the same outputs to float32 round-off: token features in numpy; attention
    as two batched matmuls and a softmax with the queries' scale in their projection; the first
    decoder layer's queries (constant) projected once; every decoder layer's keys and values in
    one matmul after one layer norm (their norms' scales and shifts folded into the weights);
    each linear layer one ``addmm`` on a transposed weight; each circular convolution one matmul
    over its windows gathered as rows (positions first, so the pose MLP's first weights are
    reordered instead of the features); the scan's confidence, mean and mode range in numpy
    (:class:`BeamReader`, no softmax over every beam); the previous frame's pose-head channels kept
    from the step that made them. It reads the net's weights once: build a new plan after
    changing them.
    """

    def __init__(self, net: FrontendNet) -> None:
        g, head, cfg = net.generator, net.pose_head, net.cfg
        self.k, self.heads, self.max_range = cfg.window, cfg.heads, g.max_range
        self.mounts = g.mounts.double().numpy()
        self.place = _placement(self.mounts, self.max_range)
        self.onehot = np.eye(N_STATES)
        self.lag = (self.k - 1 - np.arange(self.k)) / self.k
        self.embed, d = _affine(g.embed), cfg.d_model
        if any(e.activation is not F.gelu or not e.norm_first for e in g.encoder.layers):
            raise ValueError("the batch-1 path needs pre-norm GELU encoder layers")
        self.encoder = []
        for e in g.encoder.layers:
            b, w, out = _attention(e.self_attn)
            self.encoder.append(
                (_norm(e.norm1), (b, w.T.contiguous()), out, _norm(e.norm2))
                + (_affine(e.linear1), _affine(e.linear2))
            )
        self.decoder, kv = [], []
        for blk in g.decoder:
            b, w, out = _attention(blk.attn)
            kv.append(_normed_affine(blk.norm_kv, w[d:], b[d:]))
            self.decoder.append(
                (_norm(blk.norm_q), (b[:d], w[:d].T.contiguous()), out, _norm(blk.norm_mlp))
                + (_affine(blk.mlp[0]), _affine(blk.mlp[2]))
            )
        eps = {blk.norm_kv.eps for blk in g.decoder}
        if len(eps) != 1:
            raise ValueError(
                f"the batch-1 path needs one eps in the decoder's key norms, got {eps}"
            )
        self.kv_eps = eps.pop()
        self.kv = torch.cat([b for b, _ in kv]), torch.cat([w for _, w in kv], 1)
        with torch.no_grad():  # the first layer's queries do not depend on the window
            self.query = g.query_embed(g.query_fourier)
            norm_q, (bq, wq) = self.decoder[0][:2]
            self.query_heads = _heads(
                torch.addmm(bq, F.layer_norm(self.query, *norm_q), wq), 1, self.heads
            )[0]
            # the first layer's residual (the queries) and out-projection bias: one addend
            self.query_out = self.query + self.decoder[0][2][0]
        self.smooth = _conv(g.smooth, SCAN_BEAMS // cfg.beams_per_query)
        self.norm_out, self.head = _norm(g.norm_out), _affine(g.head)
        self.head_shape = (SCAN_BEAMS // cfg.beams_per_query, cfg.beams_per_query, -1)
        self.bin_centres, self.read = g.bin_centres, BeamReader(g.bin_centres.numpy())
        # avg_pool1d of both channels, interleaved per beam: (pool x 2, 2)
        self.pool = np.kron(np.ones((head.SCAN_POOL, 1)), np.eye(2)).astype(np.float32)
        self.pool /= head.SCAN_POOL
        self.cnn, length = [], SCAN_BEAMS // head.SCAN_POOL
        for m in head.cnn:
            if isinstance(m, nn.Conv1d):
                self.cnn.append(_conv(m, length))
                length = len(self.cnn[-1][1]) // m.kernel_size[0]
        self.scale, self.scale_np = head.scale, head.scale.numpy()
        self.tril = (head.tril[0] * 3 + head.tril[1]).numpy()  # in a flat 3 x 3
        (b1, w1), self.mlp = _affine(head.mlp[0]), [_affine(head.mlp[2]), _affine(head.mlp[4])]
        c_out = len(self.cnn[-1][0][0])
        w, n = cfg.window + 1, len(self.mounts)
        n_cnn = len(w1) - w * n * (N_STATES + 2) - (w - 1) * n * 2  # see PoseHead
        # The CNN's output comes positions first here, channels first in PoseHead.
        cnn_rows = w1[:n_cnn].reshape(c_out, n_cnn // c_out, -1).transpose(0, 1)
        self.mlp_in = (b1, torch.cat([cnn_rows.flatten(0, 1), w1[n_cnn:]]))
        # The last scan made here, its Beams and pose-head channels: the next step's previous.
        self._last: tuple[ScanOutput, Beams, np.ndarray] | None = None

    def frame_poses(self, motion: np.ndarray) -> np.ndarray:
        """:func:`frame_poses` of one window, ``(k, 3)``: back from the predicted current pose
        (the last known motion again), one frame at a time, in Python floats (k is small; numpy
        scalars cost several times as much per operation)."""
        poses = np.zeros((self.k, 3))
        x = y = t = 0.0
        known = motion.tolist()
        for i, (mx, my, mt) in zip(
            range(self.k - 2, -1, -1), [known[-1] if known else (0.0, 0.0, 0.0), *known[::-1]]
        ):
            c, s = math.cos(mt), math.sin(mt)
            ix, iy = -c * mx - s * my, s * mx - c * my  # the motion's inverse, composed on
            c, s = math.cos(t), math.sin(t)
            x, y, t = x + c * ix - s * iy, y + s * ix + c * iy, t - mt
            poses[i] = x, y, t
        return poses

    def features(self, state: np.ndarray, rng: np.ndarray, age: np.ndarray, motion: np.ndarray):
        """:func:`reading_features` of one window: ``(k, N)`` arrays, ``motion (k - 2, 3)``."""
        k, n = state.shape
        pose = self.frame_poses(motion)
        frame = np.empty((k, 4))  # each frame's x, y over max_range, cos and sin of its yaw
        frame[:, :2] = pose[:, :2] / self.max_range
        frame[:, 2], frame[:, 3] = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        f = np.empty((k, n, N_FEATURES))
        f[..., :4] = (frame @ self.place).reshape(k, n, 4)  # each sensor's x, y, cos, sin
        f[..., 4 : 4 + N_STATES] = self.onehot[state]
        f[..., 9] = rng / self.max_range
        # the echo point: the sensor's position plus the range along its axis
        f[..., 10:12] = (f[..., :2] + f[..., 9:10] * f[..., 2:4]) * (state == ECHO)[..., None]
        f[..., 12] = age / MAX_AGE
        f[..., 13] = self.lag[:, None]
        return torch.from_numpy(f.reshape(k * n, N_FEATURES).astype(np.float32))

    def scan(self, state, rng, age, motion) -> tuple[ScanOutput, Beams]:
        """:class:`ScanGenerator` on one window (numpy, as :meth:`features`) and its
        :class:`Beams`."""
        x = torch.addmm(self.embed[0], self.features(state, rng, age, motion), self.embed[1])
        for norm1, qkv, out, norm2, ff1, ff2 in self.encoder:
            qkv = torch.addmm(qkv[0], F.layer_norm(x, *norm1), qkv[1])
            x = x + torch.addmm(out[0], _attend(*_heads(qkv, 3, self.heads)), out[1])
            h = F.gelu(torch.addmm(ff1[0], F.layer_norm(x, *norm2), ff1[1]))
            x = x + torch.addmm(ff2[0], h, ff2[1])
        kv = torch.addmm(self.kv[0], F.layer_norm(x, x.shape[1:], eps=self.kv_eps), self.kv[1])
        q, width = self.query, kv.shape[1] // len(self.decoder)
        for i, (norm_q, proj_q, out, norm_mlp, mlp1, mlp2) in enumerate(self.decoder):
            k, v = _heads(kv[:, i * width : (i + 1) * width], 2, self.heads)
            if i == 0:
                q = torch.addmm(self.query_out, _attend(self.query_heads, k, v), out[1])
            else:
                qh = _heads(
                    torch.addmm(proj_q[0], F.layer_norm(q, *norm_q), proj_q[1]), 1, self.heads
                )[0]
                q = q + torch.addmm(out[0], _attend(qh, k, v), out[1])
            h = F.gelu(torch.addmm(mlp1[0], F.layer_norm(q, *norm_mlp), mlp1[1]))
            q = q + torch.addmm(mlp2[0], h, mlp2[1])
        q = q + _circular_conv(q, self.smooth)
        q = F.layer_norm(q, *self.norm_out)
        out = torch.addmm(self.head[0], q, self.head[1]).view(self.head_shape)
        hit, logits = out[..., 0].view(1, SCAN_BEAMS), out[..., 1:].view(1, SCAN_BEAMS, -1)
        both = out.numpy().reshape(SCAN_BEAMS, -1)  # one conversion for the reader's two views
        beams = self.read(both[:, 0], both[:, 1:])
        return ScanOutput(hit, logits, self.bin_centres), beams

    def beams(self, scan: ScanOutput) -> Beams:
        """:class:`Beams` of a batch-1 scan (kept for the last one made here)."""
        if self._last is not None and self._last[0] is scan:
            return self._last[1]
        return self.read(scan.hit_logit[0].numpy(), scan.range_logits[0].numpy())

    def channels(self, scan: ScanOutput, beams: Beams | None = None) -> np.ndarray:
        """The pose head's input channels of one scan, positions first: ``(180, 2)`` range and
        confidence (kept for the last scan made here)."""
        if self._last is not None and self._last[0] is scan:
            return self._last[2]
        beams = self.beams(scan) if beams is None else beams
        both = np.stack([beams.mean / np.float32(self.max_range), beams.confidence], 1)
        return both.reshape(-1, len(self.pool)) @ self.pool  # (180, pool x 2) @ (pool x 2, 2)

    def step(self, state, rng, age, motion, prev: ScanOutput | None) -> FrontendOutput:
        """:meth:`FrontendNet.step` on batch-1 tensors."""
        if state.shape[0] != 1:
            raise ValueError(f"the batch-1 path got a batch of {state.shape[0]}")
        return self.run(*(t[0].numpy() for t in (state, rng, age, motion)), prev)[0]

    @_without_onednn()
    def run(self, state, rng, age, motion, prev: ScanOutput | None) -> tuple[FrontendOutput, Beams]:
        """:meth:`FrontendNet.step` on one window as numpy arrays (``state/rng/age (K+1, N)``,
        ``motion (K-1, 3)``), and the current scan's :class:`Beams`."""
        k = self.k
        cur, beams = self.scan(state[1:], rng[1:], age[1:], motion[1:])
        if prev is None:
            prev, prev_beams = self.scan(state[:k], rng[:k], age[:k], motion[: k - 2])
            prev_channels = self.channels(prev, prev_beams)
        else:
            prev_channels = self.channels(prev)
        channels = self.channels(cur, beams)
        self._last = (cur, beams, channels)
        x = torch.from_numpy(np.concatenate([prev_channels, channels], 1))
        for conv in self.cnn:
            x = F.gelu(_circular_conv(x, conv))
        h = torch.cat([x.flatten(), torch.from_numpy(self.raw_window(state, rng, age))])[None]
        for i, (b, w) in enumerate([self.mlp_in, *self.mlp]):
            h = torch.addmm(b, h, w) if i == len(self.mlp) else F.gelu(torch.addmm(b, h, w))
        out = h.numpy()[0]
        chol = np.zeros(9, np.float32)  # 3 x 3, flat
        chol[::4] = np.exp(np.clip(out[3:6], -7.0, 3.0))
        chol[self.tril] = out[6:9]
        mean = torch.from_numpy(out[None, :3] * self.scale_np)
        chol = torch.from_numpy(chol.reshape(1, 3, 3))
        return FrontendOutput(prev, cur, PoseOutput(mean, chol, self.scale)), beams

    def raw_window(self, state: np.ndarray, rng: np.ndarray, age: np.ndarray) -> np.ndarray:
        """The pose MLP's inputs beside the CNN, as :class:`PoseHead` computes them from the
        ``(K+1, N)`` window: per reading its one-hot state, range and age, then per sensor and
        frame the echo change and whether both frames had an echo."""
        w, n = state.shape
        raw = np.empty(w * n * (N_STATES + 2) + (w - 1) * n * 2, np.float32)
        window = raw[: w * n * (N_STATES + 2)].reshape(w, n, N_STATES + 2)
        window[..., :N_STATES] = self.onehot[state]
        window[..., N_STATES] = rng / self.max_range
        window[..., N_STATES + 1] = age / MAX_AGE
        change = raw[w * n * (N_STATES + 2) :].reshape(w - 1, n, 2)
        echo = state == ECHO
        both = echo[1:] & echo[:-1]
        change[..., 0] = np.clip(both * (rng[1:] - rng[:-1]) / self.scale_np[0], -3.0, 3.0)
        change[..., 1] = both
        return raw


def paper_pose_form(rel_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's output form of a planar motion: translation (3,) and a proper rotation (3, 3)."""
    x, y, yaw = np.asarray(rel_pose, float)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([x, y, 0.0]), np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
