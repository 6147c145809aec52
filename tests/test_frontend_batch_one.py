"""The batch-1 inference path (BatchOnePlan) computes what FrontendNet.step computes."""

import numpy as np
import pytest
import torch

from egst_graph.config import RingConfig
from egst_graph.frames import RingGeometry
from frontend.inference import FrontEnd
from frontend.model import (
    BatchOnePlan,
    BeamReader,
    FrontendNet,
    PoseOutput,
    ScanOutput,
    frame_poses,
)
from frontend.synthetic import toy_recording
from frontend.window import MAX_AGE, N_STATES

RING = RingGeometry.from_config(RingConfig())


def random_window(rng: np.random.Generator, k: int, n: int) -> list[torch.Tensor]:
    """A (K+1)-frame batch-1 window with every state, echo ranges and ages, and motions."""
    state = rng.integers(0, N_STATES, (1, k + 1, n))
    ranges = np.where(state == 0, rng.uniform(0.5, 5.0, state.shape), 0.0)
    age = rng.uniform(0.0, MAX_AGE, state.shape)
    motion = rng.normal(0.0, [0.1, 0.05, 0.2], (1, k - 1, 3))
    return [torch.from_numpy(state)] + [
        torch.from_numpy(a.astype(np.float32)) for a in (ranges, age, motion)
    ]


def assert_same_step(a, b, atol: float) -> None:
    for sa, sb in ((a.prev, b.prev), (a.cur, b.cur)):
        assert torch.allclose(sa.hit_logit, sb.hit_logit, atol=atol)
        assert torch.allclose(sa.range_logits, sb.range_logits, atol=atol)
        assert torch.allclose(sa.mode_range(), sb.mode_range(), atol=atol)
    assert torch.allclose(a.pose.mean, b.pose.mean, atol=atol)
    assert torch.allclose(a.pose.chol, b.pose.chol, atol=atol)
    assert torch.allclose(a.pose.covariance(1.3), b.pose.covariance(1.3), atol=atol)


@pytest.mark.parametrize("k, layers", [(2, 1), (3, 1), (5, 1), (3, 2)])
def test_the_plan_steps_like_the_network(tiny_model_config, k, layers):
    """(Two layers: the decoder's first layer, with its constant queries, differs from the rest.)"""
    torch.manual_seed(k)
    cfg = tiny_model_config.model_copy(
        update={"window": k, "encoder_layers": layers, "decoder_layers": layers}
    )
    net = FrontendNet(cfg, RING).eval()
    with torch.no_grad():  # every weight and bias off its initial value (some start at zero)
        for p in net.parameters():
            p.add_(0.1 * torch.randn_like(p))
    plan, rng = BatchOnePlan(net), np.random.default_rng(k)
    with torch.inference_mode():
        # No previous scan (generated from the window), then the one the plan kept.
        x = random_window(rng, k, 12)
        ref, fast = net.step(*x, None), plan.step(*x, None)
        assert_same_step(fast, ref, atol=1e-5)
        x = random_window(rng, k, 12)
        assert_same_step(plan.step(*x, fast.cur), net.step(*x, ref.cur), atol=1e-5)


@pytest.mark.parametrize("k", [2, 3, 4, 6])
def test_the_plans_frame_poses_are_the_networks(tiny_model_config, k):
    motion = np.random.default_rng(k).normal(0.0, [0.3, 0.2, 0.5], (k - 2, 3))
    plan = BatchOnePlan(FrontendNet(tiny_model_config.model_copy(update={"window": k}), RING))
    ref = frame_poses(torch.from_numpy(motion)[None], k)[0].numpy()
    assert np.allclose(plan.frame_poses(motion), ref, atol=1e-12)


def test_the_shipped_front_end_answers_as_without_the_plan():
    frames = toy_recording(4, 8.0)[0].frames()
    fast, ref = FrontEnd.load(None), FrontEnd.load(None)
    ref._plan = None  # FrontendNet.step's own path
    for frame in frames:
        a, b = fast.step(frame), ref.step(frame)
        assert np.array_equal(np.isinf(a.scan), np.isinf(b.scan))
        fin = np.isfinite(a.scan)
        assert np.abs(a.scan[fin] - b.scan[fin]).max() < 1e-4
        assert np.abs(a.confidence - b.confidence).max() < 1e-5
        assert np.abs(a.rel_pose - b.rel_pose).max() < 1e-6
        assert np.abs(a.rel_cov - b.rel_cov).max() < 1e-7
        assert a.events == b.events


@pytest.mark.parametrize("peak", [0, 7, 49])
def test_the_mode_is_the_mean_over_the_peak_and_its_neighbours(peak):
    centres = torch.arange(50, dtype=torch.float32) * 0.1 + 0.05
    p = torch.full((50,), 1e-4)
    p[peak], near = 0.5, [b for b in (peak - 1, peak + 1) if 0 <= b < 50]
    for b, w in zip(near, (0.2, 0.1)):
        p[b] = w
    out = ScanOutput(torch.zeros(1, 1), p.log()[None, None], centres)
    bins = [peak, *near]
    expected = sum(float(p[b] * centres[b]) for b in bins) / sum(float(p[b]) for b in bins)
    assert out.mode_range().item() == pytest.approx(expected, rel=1e-5)


def test_the_covariance_is_s_l_lt_s():
    chol = torch.tensor([[[2.0, 0.0, 0.0], [1.0, 3.0, 0.0], [-1.0, 0.5, 0.25]]])
    scale = torch.tensor([0.1, 0.2, 0.5])
    s = torch.diag(scale)
    expected = 2.0 * s @ chol[0] @ chol[0].T @ s
    pose = PoseOutput(torch.zeros(1, 3), chol, scale)
    assert torch.allclose(pose.covariance(2.0)[0], expected, atol=1e-7)
    assert np.allclose(pose.first_covariance(2.0), expected.numpy(), atol=1e-7)


@pytest.mark.parametrize("enabled", [True, False])
def test_the_plan_leaves_onednn_as_it_found_it(tiny_model_config, enabled):
    """The plan turns oneDNN off while it runs, and back to the caller's setting after."""
    plan, was = (
        BatchOnePlan(FrontendNet(tiny_model_config, RING).eval()),
        torch._C._get_mkldnn_enabled(),
    )
    try:
        torch._C._set_mkldnn_enabled(enabled)
        with torch.inference_mode():
            plan.step(*random_window(np.random.default_rng(0), tiny_model_config.window, 12), None)
        assert torch._C._get_mkldnn_enabled() is enabled
    finally:
        torch._C._set_mkldnn_enabled(was)


@pytest.mark.filterwarnings("ignore:invalid value")  # +inf logits: nan ranges, as they should
@pytest.mark.parametrize(
    "where, value, finite",
    [(None, 0.0, True), ("range", np.nan, False), ("range", np.inf, False)]
    + [("range", -np.inf, False), ("hit", np.nan, False), ("hit", -np.inf, False)],
)
def test_the_beam_reader_says_whether_every_logit_is_finite(where, value, finite):
    """-inf in a bin that is not the peak leaves the maximum finite: the reader still sees it."""
    rng = np.random.default_rng(5)
    logits = rng.normal(0.0, 3.0, (720, 50)).astype(np.float32)
    hit = rng.normal(0.0, 4.0, 720).astype(np.float32)
    if where == "range":
        logits[100, 17] = value
    elif where == "hit":
        hit[300] = value
    assert BeamReader((np.arange(50) * 0.1 + 0.05).astype(np.float32))(hit, logits).finite is finite


def test_the_beam_reader_reads_a_scan_as_scan_output_does():
    """Confidence, mean and mode range per beam, with peaks at both end bins, exact ties (the
    first bin wins, as argmax), a beam without a peak (nan logits: nan mode) and a flat one."""
    rng = np.random.default_rng(3)
    centres = (np.arange(50) * 0.1 + 0.05).astype(np.float32)
    logits = rng.normal(0.0, 3.0, (720, 50)).astype(np.float32)
    logits[0, 0], logits[1, 49] = 40.0, 40.0  # peaks at the ends: one neighbour
    logits[2, [7, 30]] = 40.0  # a tie far apart: bin 7's neighbours, not 30's
    logits[3, :] = 0.0  # flat: the first bin is the peak
    logits[4, 5] = np.nan
    hit = rng.normal(0.0, 4.0, 720).astype(np.float32)
    got = BeamReader(centres)(hit, logits)
    ref = ScanOutput(
        torch.from_numpy(hit)[None], torch.from_numpy(logits)[None], torch.from_numpy(centres)
    )
    for a, b in (
        (got.confidence, ref.confidence[0]),
        (got.mean, ref.mean_range()[0]),
        (got.mode, ref.mode_range()[0]),
    ):
        b = b.numpy()
        assert np.array_equal(np.isnan(a), np.isnan(b))
        ok = ~np.isnan(b)
        assert np.abs(a[ok] - b[ok]).max() < 1e-5
    assert np.isnan(got.mode[4]) and got.mode[2] == pytest.approx(0.75, abs=1e-4)
    assert got.mode[3] == pytest.approx(0.1, abs=1e-6)  # (0.05 + 0.15) / 2
