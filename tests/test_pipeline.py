"""`egst map` end to end on small simulated recordings: SPEC section 3 outputs, bad input."""

import errno
import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from backend.occupancy import OccupancyGrid, read_pgm
from egst_graph.config import ConfigError, RingConfig, SimConfig
from egst_graph.frames import RangeStream, RingGeometry
from egst_graph.io.bag import write_bag
from egst_graph.io.outputs import OutputError, read_egst_bag, read_tum
from egst_graph.pipeline import PipelineError, mapper_config, run_map
from egst_graph.signals import Stop
from egst_graph.sim.simulate import simulate
from frontend.oracle import OracleFrontEnd


@pytest.fixture(scope="module")
def recording():
    return simulate(SimConfig(world="paper-room", duration=25, seed=21))


def _quick():
    return mapper_config(loops=False)


def test_outputs_follow_spec(recording, tmp_path):
    rec, truth = recording
    cfg = _quick()  # the recording has wheels: register its scans too
    cfg = cfg.model_copy(
        update={"scan_to_map": cfg.scan_to_map.model_copy(update={"beside_wheels": True})}
    )
    run = run_map(rec, tmp_path, OracleFrontEnd(truth, rec.ring), cfg, truth=truth)
    n = len(rec.frames())
    # trajectory.tum: evo reads it, one pose per frame
    from evo.tools import file_interface

    traj = file_interface.read_tum_trajectory_file(str(tmp_path / "trajectory.tum"))
    assert traj.num_poses == n and np.allclose(traj.positions_xyz[:, 2], 0)
    stamps, poses = read_tum(tmp_path / "trajectory.tum")
    assert np.allclose(stamps, [f.stamp for f in rec.frames()])
    # map.yaml / map.pgm: what map_server reads
    meta = yaml.safe_load((tmp_path / "map.yaml").read_text())
    assert set(meta) == {
        "image",
        "resolution",
        "origin",
        "negate",
        "occupied_thresh",
        "free_thresh",
        "mode",
    }
    assert meta["mode"] == "trinary" and meta["resolution"] == 0.05 and len(meta["origin"]) == 3
    img = read_pgm(tmp_path / meta["image"])
    assert set(np.unique(img)) <= {0, 205, 254} and (img == 0).sum() > 100
    assert OccupancyGrid.load(tmp_path / "map.yaml").shape == img.shape
    # egst/ bag: every frame's scan, odometry and map pose
    bag = read_egst_bag(tmp_path)
    assert len(bag.stamps) == n and bag.map_poses is not None
    assert np.allclose(bag.map_poses, poses, atol=1e-6)
    # metrics.json and run.json
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["trajectory"]["ate_m"] < 0.2 and 0 < metrics["map"]["f1"] <= 1
    saved = json.loads((tmp_path / "run.json").read_text())
    assert saved["status"] == "finished" and saved["frames"] == n
    assert saved["config"]["loops"]["enabled"] is False
    for stage in ("total", "frontend", "backend", "backend.scan_to_map", "backend.isam2"):
        assert {"median_ms", "p95_ms", "max_ms"} <= set(saved["timings"][stage])
    assert {"gtsam", "kiss-icp", "numpy"} <= set(saved["versions"])
    assert (tmp_path / "map.png").stat().st_size > 1000
    assert run["counters"]["scan_to_map_added"] > 0


def test_geometry_mismatch_is_a_clear_error(recording, tmp_path):
    rec, truth = recording
    other = RingGeometry.from_config(RingConfig(fov_deg=40.0))
    with pytest.raises(PipelineError, match="fov"):
        run_map(rec, tmp_path, OracleFrontEnd(truth, other), _quick())
    assert not (tmp_path / "trajectory.tum").exists()


def test_no_mocap_no_truth_still_maps(recording, tmp_path):
    rec, truth = recording
    run_map(replace(rec, mocap=None), tmp_path, OracleFrontEnd(truth, rec.ring), _quick())
    assert (tmp_path / "trajectory.tum").exists() and (tmp_path / "map.pgm").exists()
    assert not (tmp_path / "metrics.json").exists()


def test_bad_input_keeps_going_and_says_what_happened(recording, tmp_path):
    rec, truth = recording
    us = rec.ultrasonic
    t, k, r = us.stamps, us.sensor, us.ranges.copy()
    keep = ~((t > 8.0) & (t < 11.0))  # a 3 s gap
    keep &= ~((k == 4) & (t > 15.0))  # us_05 dies at 15 s
    r[(t > 4.0) & (t < 5.5)] = np.inf  # every sensor hears nothing for 1.5 s
    bad = replace(rec, ultrasonic=RangeStream(t[keep], k[keep], r[keep]))
    run = run_map(bad, tmp_path, OracleFrontEnd(truth, rec.ring), _quick(), truth=truth)
    events = " | ".join(run["events"])
    assert (
        "gap of" in events
        and "us_05 stopped reporting" in events
        and "no echo from any sensor" in events
    )
    assert run["counters"]["gaps"] >= 1
    stamps, poses = read_tum(tmp_path / "trajectory.tum")
    assert len(stamps) == len(bad.frames()) and np.all(np.isfinite(poses))


def test_a_crash_keeps_what_was_mapped(recording, tmp_path):
    rec, truth = recording

    class Dying(OracleFrontEnd):
        def step(self, frame):
            if frame.index == 40:
                raise RuntimeError("sensor bus lost")
            return super().step(frame)

    with pytest.raises(RuntimeError):
        run_map(rec, tmp_path, Dying(truth, rec.ring), _quick(), flush_frames=0)
    saved = json.loads((tmp_path / "run.json").read_text())
    assert saved["status"] == "failed" and saved["frames"] == 40
    assert saved["reason"] == "RuntimeError: sensor bus lost"
    assert "sensor bus lost" in saved["events"][-1]
    assert len(read_tum(tmp_path / "trajectory.tum")[0]) == 40
    assert len(read_egst_bag(tmp_path).stamps) == 40  # what was mapped, all of it


def test_a_flush_writes_the_trajectory_and_map_but_scores_only_at_the_end(recording, tmp_path):
    rec, truth = recording
    seen = []

    class Watching(OracleFrontEnd):
        def step(self, frame):
            if frame.index == 25:  # after the flush at 20 frames
                seen.append({p.name for p in tmp_path.iterdir()})
                seen.append(json.loads((tmp_path / "run.json").read_text())["status"])
            return super().step(frame)

    run_map(rec, tmp_path, Watching(truth, rec.ring), _quick(), truth=truth, flush_frames=20)
    files, status = seen
    assert status == "running" and {"trajectory.tum", "map.pgm", "map.png"} <= files
    assert not {"metrics.json", "egst"} & files
    assert (tmp_path / "metrics.json").is_file()


def test_a_stop_writes_everything_mapped_so_far_as_interrupted(recording, tmp_path):
    rec, truth = recording
    stop = Stop()

    class Stopping(OracleFrontEnd):
        def step(self, frame):
            if frame.index == 30:
                stop.request("SIGTERM")  # as the signal handler does, between two frames
            return super().step(frame)

    run = run_map(rec, tmp_path, Stopping(truth, rec.ring), _quick(), stop=stop)
    saved = json.loads((tmp_path / "run.json").read_text())
    assert run["status"] == "interrupted"
    assert saved["status"] == "interrupted" and saved["reason"] == "SIGTERM"
    assert saved["frames"] == 31 == len(read_tum(tmp_path / "trajectory.tum")[0])
    assert len(read_egst_bag(tmp_path).stamps) == 31
    assert {"trajectory.tum", "map.yaml", "egst/", "metrics.json"} <= set(saved["outputs"])


def test_an_output_that_cannot_be_written_spoils_nothing_else(recording, tmp_path, monkeypatch):
    rec, truth = recording

    def broken_png(*_args, **_kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(OccupancyGrid, "save_png", broken_png)
    with pytest.raises(OutputError, match=f"{tmp_path}: could not write map.png.*No space left"):
        run_map(rec, tmp_path, OracleFrontEnd(truth, rec.ring), _quick(), truth=truth)
    saved = json.loads((tmp_path / "run.json").read_text())
    assert saved["status"] == "failed" and "map.png" in saved["reason"]
    assert "map.png" not in saved["outputs"] and not (tmp_path / "map.png").exists()
    n = len(rec.frames())
    assert saved["frames"] == n == len(read_tum(tmp_path / "trajectory.tum")[0])
    assert len(read_egst_bag(tmp_path).stamps) == n and (tmp_path / "metrics.json").is_file()


def test_a_full_disk_leaves_nothing_that_looks_finished(recording, tmp_path, monkeypatch):
    rec, truth = recording
    real_fsync, calls = os.fsync, []

    def fills_up(fd):  # the disk fills after the first few files
        calls.append(fd)
        if len(calls) > 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fills_up)
    with pytest.raises(OSError):
        run_map(rec, tmp_path, OracleFrontEnd(truth, rec.ring), _quick(), flush_frames=20)
    monkeypatch.undo()
    saved = json.loads((tmp_path / "run.json").read_text())
    assert saved["status"] == "running"  # the last run.json that fitted: never "finished"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files left


def test_mapper_config_switches(tmp_path):
    cfg = mapper_config(backend="none", scan_to_map=False, echo=False, loops=False, fixed_cov=True)
    assert cfg.backend == "none" and not cfg.scan_to_map.enabled and not cfg.echo.enabled
    assert not cfg.loops.enabled and cfg.odometry.covariance == "fixed"
    default = Path(__file__).resolve().parents[1] / "configs" / "map_default.yaml"
    assert mapper_config(default) == mapper_config()
    bad = tmp_path / "bad.yaml"
    bad.write_text("scan_to_map:\n  voxel_size: -2\n")
    with pytest.raises(ConfigError, match="voxel_size"):
        mapper_config(bad)


def test_cli_map_errors_are_clear(tmp_path):
    from typer.testing import CliRunner

    from egst_graph.cli import app

    result = CliRunner().invoke(
        app, ["map", str(tmp_path / "missing"), "--out", str(tmp_path / "out")]
    )
    assert result.exit_code == 2 and "missing" in result.output and "Traceback" not in result.output
    result = CliRunner().invoke(
        app, ["map", str(tmp_path), "--out", str(tmp_path / "out"), "--backend", "lidar"]
    )
    assert result.exit_code == 2 and "backend" in result.output


def test_cli_map_with_the_shipped_model(recording, tmp_path):
    from typer.testing import CliRunner

    from egst_graph.cli import app
    from frontend.inference import DEFAULT_MODEL

    if not any(DEFAULT_MODEL.parent.glob(DEFAULT_MODEL.name + "*")):
        pytest.skip(f"no shipped front-end model at {DEFAULT_MODEL} yet")
    rec, truth = recording
    write_bag(tmp_path / "rec", rec, truth)
    result = CliRunner().invoke(
        app, ["map", str(tmp_path / "rec"), "--out", str(tmp_path / "out"), "--no-loops"]
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out" / "metrics.json").exists() and (tmp_path / "out" / "map.yaml").exists()
