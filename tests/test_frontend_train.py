"""Training, checkpoints, inference and DDP on a tiny model and a few toy recordings (seconds)."""

import hashlib
import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from egst_graph.config import RingConfig
from egst_graph.frames import RingGeometry
from frontend.checkpoint import GeometryMismatch, ModelFileError, load_model, save_model
from frontend.data import FrameData, SequenceDataset, frames_from_recording, seed_ranges
from frontend.inference import FrontEnd, rollout
from frontend.losses import composed_loss
from frontend.model import FrontendNet
from frontend.synthetic import toy_recording
from frontend.train import TrainConfig, run_along, train

TINY = {
    "epochs": 3,
    "batch_size": 16,
    "threads": 1,
    "warmup_steps": 2,
    "lr": 3e-3,
    "val_windows": 64,
    "model": {
        "d_model": 16,
        "heads": 2,
        "encoder_layers": 1,
        "decoder_layers": 1,
        "pose_channels": 8,
        "pose_hidden": 32,
        "beams_per_query": 8,
    },
}


def toy_data(seeds, duration=15.0) -> FrameData:
    return FrameData.concat(
        frames_from_recording(*toy_recording(s, duration), 5.0, {"world": "toy", "seed": s})
        for s in seeds
    )


def assert_only_the_pose_head_changed(before_path: Path, after_path: Path) -> None:
    before, _, _ = load_model(before_path)
    after, _, _ = load_model(after_path)
    gen_a, gen_b = before.generator.state_dict(), after.generator.state_dict()
    assert all(torch.equal(gen_a[k], gen_b[k]) for k in gen_a)
    head_a, head_b = before.pose_head.state_dict(), after.pose_head.state_dict()
    assert any(not torch.equal(head_a[k], head_b[k]) for k in head_a)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    torch.manual_seed(0)
    meta = train(
        TrainConfig.model_validate(TINY),
        out,
        data=(toy_data([0, 1]), toy_data([7])),
        progress=False,
        log=lambda s: None,
    )
    return out, meta


def test_tiny_model_trains_and_its_loss_falls(trained):
    out, meta = trained
    losses = [h["train"]["total"] for h in meta["history"]]
    assert losses[-1] < losses[0] - 0.3
    for name in ("model.safetensors", "model.json", "last.safetensors", "train_state.pt"):
        assert (out / name).is_file()
    cal = meta["calibration"]
    assert cal["temperature"] > 0 and cal["nees_calibrated"] == pytest.approx(3.0)


class Crash(Exception):
    pass


def crash_after_epoch_2(line: str) -> None:
    if line.startswith("epoch 2:"):
        raise Crash  # checkpoints of epoch 2 are written before its log line


def test_training_is_reproducible_and_resumes_after_a_crash(trained, tmp_path):
    _, meta = trained
    cfg = TrainConfig.model_validate(TINY)
    data = (toy_data([0, 1]), toy_data([7]))
    with pytest.raises(Crash):
        train(cfg, tmp_path, data=data, progress=False, log=crash_after_epoch_2)
    resumed = train(cfg, tmp_path, resume=True, data=data, progress=False, log=lambda s: None)
    assert [h["train"]["total"] for h in resumed["history"]] == pytest.approx(
        [h["train"]["total"] for h in meta["history"]], rel=1e-5
    )


def test_checkpoint_round_trip_gives_the_same_network(trained, tmp_path):
    out, _ = trained
    net, geometry, meta = load_model(out / "model")
    save_model(tmp_path / "copy", net, geometry, {"calibration": meta["calibration"]})
    net2, geometry2, _ = load_model(tmp_path / "copy.safetensors")
    assert geometry.mismatch(geometry2) is None
    x = (
        torch.randint(0, 5, (2, 4, 12)),
        torch.rand(2, 4, 12) * 5,
        torch.rand(2, 4, 12),
        torch.zeros(2, 2, 3),
    )
    a, b = net(*x), net2(*x)
    assert torch.equal(a.pose.mean, b.pose.mean) and torch.equal(
        a.cur.range_logits, b.cur.range_logits
    )


def test_bad_model_files_give_clear_errors(trained, tmp_path):
    out, _ = trained
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "absent")
    (tmp_path / "m.json").write_text((out / "model.json").read_text())
    (tmp_path / "m.safetensors").write_bytes(b"not a tensor file")
    with pytest.raises(ModelFileError, match="sha256 .* is not the .* that m.json records"):
        load_model(tmp_path / "m")
    meta = json.loads((out / "model.json").read_text())
    meta["weights"]["sha256"] = hashlib.sha256(b"not a tensor file").hexdigest()
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="not a readable safetensors"):
        load_model(tmp_path / "m")
    meta = json.loads((out / "model.json").read_text())
    meta["model"]["d_model"] = 24
    (tmp_path / "m.json").write_text(json.dumps(meta))
    (tmp_path / "m.safetensors").write_bytes((out / "model.safetensors").read_bytes())
    with pytest.raises(ModelFileError, match="do not fit"):
        load_model(tmp_path / "m")


def test_geometry_mismatch_is_refused_with_a_clear_message(trained):
    front = FrontEnd.load(trained[0] / "model")
    front.check_geometry(RingGeometry.from_config(RingConfig()), "same.bag")  # no error
    with pytest.raises(GeometryMismatch, match="8 sensors, expected 12"):
        front.check_geometry(RingGeometry.from_config(RingConfig(n_sensors=8)), "other.bag")
    with pytest.raises(GeometryMismatch, match="us_01 mounted at"):
        front.check_geometry(RingGeometry.from_config(RingConfig(radius=0.25)), "wide.bag")


def test_frontend_steps_frame_by_frame_like_the_batched_rollout(trained):
    front = FrontEnd.load(trained[0] / "model")
    rec, truth = toy_recording(11, 8.0)
    steps = [front.step(f) for f in rec.frames()]
    assert all(s.scan.shape == (720,) and s.rel_cov.shape == (3, 3) for s in steps)
    assert np.all(steps[0].rel_pose == 0)
    assert all(np.all((s.confidence >= 0) & (s.confidence <= 1)) for s in steps)
    assert all(np.all(np.isinf(s.scan) | ((s.scan > 0) & (s.scan <= 5.0))) for s in steps)
    batched = rollout(front.net, frames_from_recording(rec, truth, 5.0, {}), gain=front.gain)
    assert np.allclose([s.rel_pose for s in steps], batched.rel_pose, atol=1e-5)
    assert np.allclose(
        steps[-1].rel_cov, front.temperature * batched.rel_cov[-1], rtol=1e-4, atol=1e-9
    )
    front.reset()
    assert np.allclose(front.step(rec.frames()[0]).scan, steps[0].scan, equal_nan=True)


def test_a_gained_model_steps_like_the_gained_rollout(trained, tmp_path):
    net, geometry, meta = load_model(trained[0] / "model")
    g = np.array([1.6, 0.7, 1.3])
    calibration = {**meta["calibration"], "motion_gain": g.tolist()}
    save_model(tmp_path / "gained", net, geometry, {"calibration": calibration})
    rec, truth = toy_recording(11, 8.0)
    front, plain = FrontEnd.load(tmp_path / "gained"), FrontEnd.load(trained[0] / "model")
    steps = np.array([front.step(f).rel_pose for f in rec.frames()])
    plain_steps = np.array([plain.step(f).rel_pose for f in rec.frames()])
    batched = rollout(net, frames_from_recording(rec, truth, 5.0, {}), gain=g)
    assert np.allclose(steps, batched.rel_pose, atol=1e-5)
    ratio = g / plain.gain  # the trained model has a gain of its own
    assert steps[1] == pytest.approx(ratio * plain_steps[1], rel=1e-5)  # no motion fed back yet


def _ddp_worker(rank: int, port: int, out: str, data) -> None:
    os.environ.update(
        RANK=str(rank),
        WORLD_SIZE="2",
        LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    train(
        TrainConfig.model_validate({**TINY, "epochs": 1, "device": "cpu"}),
        out,
        data=data,
        progress=False,
        log=lambda s: None,
    )


@pytest.mark.timeout(120)
def test_ddp_with_two_processes_on_gloo(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.start_processes(
        _ddp_worker,
        args=(port, str(tmp_path), (toy_data([0, 1]), toy_data([7]))),
        nprocs=2,
        join=True,
        start_method="spawn",
    )
    meta = json.loads((tmp_path / "model.json").read_text())
    assert meta["training"]["processes"] == 2
    assert np.isfinite(meta["history"][0]["train"]["total"])
    net, _, _ = load_model(tmp_path / "model")
    assert isinstance(net, FrontendNet)


def test_shipped_default_model_loads_and_runs():
    from frontend.inference import DEFAULT_MODEL

    if not DEFAULT_MODEL.with_suffix(".safetensors").is_file():
        pytest.skip(f"no shipped model at {DEFAULT_MODEL}.safetensors")
    front = FrontEnd.load(None)
    assert front.geometry.mismatch(RingGeometry.from_config(RingConfig())) is None
    assert DEFAULT_MODEL.with_suffix(".safetensors").stat().st_size < 8e6
    assert front.meta["calibration"]["temperature"] > 0
    rec, _ = toy_recording(2, 4.0)
    steps = [front.step(f) for f in rec.frames()]
    assert np.all(np.linalg.eigvalsh(np.array([s.rel_cov for s in steps[1:]])) > 0)


def test_pose_only_fine_tuning_leaves_the_scan_generator_alone(trained, tmp_path):
    out, _ = trained
    cfg = TrainConfig.model_validate(
        {
            **TINY,
            "epochs": 1,
            "init": str(out / "model"),
            "learn": "pose",
            "loss": {"pose_mse": 1.0},
        }
    )
    train(cfg, tmp_path, data=(toy_data([0, 1]), toy_data([7])), progress=False, log=lambda s: None)
    assert_only_the_pose_head_changed(out / "model", tmp_path / "model")
    assert json.loads((tmp_path / "model.json").read_text())["init"]["sha256"]
    with pytest.raises(ValueError, match="its network or ring differs"):
        train(
            TrainConfig.model_validate(
                {**TINY, "init": str(out / "model"), "model": {**TINY["model"], "d_model": 32}}
            ),
            tmp_path / "other",
            data=(toy_data([0]), toy_data([7])),
            progress=False,
            log=lambda s: None,
        )


def test_recorded_paths_are_portable(tmp_path, monkeypatch):
    from frontend.train import portable_path

    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    assert portable_path(tmp_path / "runs" / "m.safetensors") == "runs/m.safetensors"
    assert portable_path(Path("/elsewhere/x.safetensors")) == "x.safetensors"


# Training along sequences (issue 11, lever 3)


def test_a_sequence_runs_as_the_rollout_does(trained):
    net, _, _ = load_model(trained[0] / "model")
    k, length = net.cfg.window, 5
    data = toy_data([11], 10.0)
    truth_run = rollout(net, data)  # every motion fed back from the start of the recording
    ds = SequenceDataset(data, k, length)
    i = int(np.flatnonzero(data.index[ds.ends] >= length + k)[0])  # a full window before it
    t = int(ds.ends[i])
    item = ds[i]
    first = t - length + 1
    assert torch.allclose(item["target"], torch.from_numpy(data.motion[first : t + 1]))
    # with the rollout's own motions as the known ones, the sequence must continue it exactly
    item["known"] = torch.tensor(truth_run.rel_pose[first - k + 1 : first], dtype=torch.float32)
    into, prevs, curs = run_along(net, {key: v[None] for key, v in item.items()})
    assert len(prevs) == len(curs) == length
    assert np.allclose(into[0, k:].numpy(), truth_run.rel_pose[first : t + 1], atol=1e-5)


def test_the_composed_loss_punishes_a_bias_more_than_noise_of_the_same_size():
    scale = torch.tensor([0.1, 0.1, 0.1])
    target = torch.zeros(1, 4, 3)
    bias = target.clone()
    bias[..., 2] = 0.01  # every step 0.01 rad too far
    # composed yaw error after j + 1 steps (j + 1) 0.01, over scale sqrt(j + 1): squared
    # (j + 1) 0.01 ** 2 / 0.1 ** 2 = (j + 1) / 100, mean over j = 0..3: 2.5 / 100
    assert float(composed_loss(bias, target, scale)) == pytest.approx(0.025, rel=1e-5)
    noise = target.clone()
    noise[0, :, 2] = torch.tensor([0.01, -0.01, 0.01, -0.01])  # errors 0.01, 0, 0.01, 0
    # (1 / 1 + 0 + 1 / 3 + 0) / 100 / 4
    assert float(composed_loss(noise, target, scale)) == pytest.approx(1 / 300, rel=1e-5)


def test_a_fine_tuned_model_records_every_stage_seeds(trained, tmp_path):
    """The held-out checks read ``seen``: the start model's stages, then the new one's."""
    out, meta = trained
    assert meta["seen"] == [seed_ranges(TrainConfig.model_validate(TINY).data.model_dump())]
    cfg = {**TINY, "epochs": 1, "init": str(out / "model"), "data": {"train_seeds": 3}}
    after = train(
        TrainConfig.model_validate(cfg),
        tmp_path / "ft",
        data=(toy_data([0, 1]), toy_data([7])),
        progress=False,
        log=lambda s: None,
    )
    assert after["seen"] == [meta["seen"][0], {**meta["seen"][0], "train": [0, 2]}]
    assert json.loads((tmp_path / "ft" / "model.json").read_text())["seen"] == after["seen"]


def test_sequence_fine_tuning_trains_only_the_pose_head(trained, tmp_path):
    out, _ = trained
    cfg = {
        **TINY, "epochs": 1, "batch_size": 4, "init": str(out / "model"), "learn": "pose",
        "sequence": 4, "loss": {"pose_mse": 1.0, "pose_sequence": 1.0},
    }  # fmt: skip
    meta = train(
        TrainConfig.model_validate(cfg), tmp_path, data=(toy_data([0, 1]), toy_data([7])),
        progress=False, log=lambda s: None,
    )  # fmt: skip
    assert "sequence" in meta["history"][0]["train"]
    assert_only_the_pose_head_changed(out / "model", tmp_path / "model")


def test_a_sequence_needs_pose_only_learning_and_long_enough_recordings():
    with pytest.raises(ValueError, match="it needs learn: pose"):
        TrainConfig.model_validate({"sequence": 10})
    with pytest.raises(ValueError, match="no recording is longer than 1000 frames"):
        SequenceDataset(toy_data([0], 5.0), 3, 1000)
