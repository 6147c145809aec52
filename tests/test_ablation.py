"""The ablation: sonar cone mapping on known geometry, kiss-icp odometry on exact scans, the
held-out seed check, and a small end-to-end run (table files, columns, the truth row's values)."""

import csv
import json

import numpy as np
import pytest
import torch

from backend.occupancy import OccupancyGrid
from egst_graph import se2
from egst_graph.config import RingConfig
from egst_graph.frames import RingGeometry
from egst_graph.sim.world import material_id
from eval.ablation import (
    AblationConfig,
    AblationError,
    FrontEnds,
    KissIcpOdometry,
    RecordingSpec,
    run_ablation,
    simulate_case,
)
from eval.ablation_table import CSV_KEYS
from eval.baselines.sonar_map import integrate_readings
from eval.metrics import trajectory_errors
from frontend.oracle import OracleFrontEnd
from frontend.synthetic import toy_recording

RING = RingGeometry.from_config(RingConfig())


def _p(grid: OccupancyGrid, x: float, y: float) -> float:
    r, c = grid.cells(np.array([x, y]))
    return float(grid.probabilities()[r, c])


def test_sonar_cone_marks_the_arc_and_frees_the_interior():
    grid = OccupancyGrid(0.05)
    r = 2.025  # mid-cell on the axis
    integrate_readings(
        grid, np.array([r]), np.zeros((1, 3)), RING
    )  # a sensor at the origin facing +x
    half = RING.fov / 2
    for a in (0.0, 0.9 * half, -0.9 * half):  # the whole arc, not just the axis
        assert _p(grid, r * np.cos(a), r * np.sin(a)) >= 0.65
        assert _p(grid, 1.0 * np.cos(a), 1.0 * np.sin(a)) < 0.5
    assert (
        _p(grid, 2.0 * np.cos(1.3 * half), 2.0 * np.sin(1.3 * half)) == 0.5
    )  # outside the cone: unknown
    assert _p(grid, 3.0, 0.0) == 0.5  # beyond the echo: unknown
    assert _p(grid, -1.0, 0.0) == 0.5  # behind the sensor


def test_sonar_silence_frees_the_cone_only_when_asked_and_nan_says_nothing():
    for no_echo_free, expect_free in ((True, True), (False, False)):
        grid = OccupancyGrid(0.05)
        integrate_readings(
            grid, np.array([np.inf, np.nan, -np.inf]), np.zeros((3, 3)), RING, no_echo_free
        )
        assert (_p(grid, 4.5, 0.0) < 0.5) == expect_free
        assert np.all(grid.probabilities() <= 0.5)  # nothing is marked occupied


def test_kiss_icp_on_exact_scans_follows_the_true_path():
    rec, truth = toy_recording(1, 15.0)
    exact = OracleFrontEnd(
        truth, rec.ring, rel_sigmas=(1e-6, 1e-6, 1e-6), range_sigma=0.0, drop_prob=0.0
    )
    odom = KissIcpOdometry(exact)
    frames = rec.frames()
    rel = np.array([odom.step(f).rel_pose for f in frames])
    est = se2.accumulate(np.zeros(3), rel)
    err = trajectory_errors(truth.frame_stamps, est, truth.frame_stamps, truth.poses)
    assert err.ate_rmse < 0.05, err.summary()


def test_a_seed_the_model_trained_on_is_refused(tmp_path, tiny_model_config):
    from frontend.checkpoint import save_model
    from frontend.model import FrontendNet

    torch.manual_seed(0)
    data = {"worlds": ["series-1"], "train_seeds": 10, "val_seeds": 2}
    save_model(
        tmp_path / "m", FrontendNet(tiny_model_config, RING), RING, {"config": {"data": data}}
    )
    fronts = FrontEnds(str(tmp_path / "m"))
    assert fronts.training_seeds() == [
        {"worlds": ["series-1"], "train": [0, 9], "val": [100000, 100001]}
    ]
    fronts.check_held_out(
        (RecordingSpec(world="series-1", seed=300001), RecordingSpec(world="l-room", seed=3))
    )
    for seed in (3, 100001):
        with pytest.raises(AblationError, match=f"series-1-{seed}: model .* used seeds"):
            fronts.check_held_out((RecordingSpec(world="series-1", seed=seed),))
    # a later stage on fewer seeds: the earlier stage's are still refused
    earlier = {"worlds": ["l-room"], "train": [0, 49], "val": [100000, 100001]}
    save_model(
        tmp_path / "m2",
        FrontendNet(tiny_model_config, RING),
        RING,
        {"config": {"data": data}, "seen": [earlier, fronts.training_seeds()[0]]},
    )
    with pytest.raises(AblationError, match="l-room-40: model .* used seeds 0..49"):
        FrontEnds(str(tmp_path / "m2")).check_held_out((RecordingSpec(world="l-room", seed=40),))


def test_a_condition_keeps_the_room_and_the_trajectory():
    spec = RecordingSpec(world="series-1", seed=300001, duration=6.0)
    (clean, clean_truth), (foam, foam_truth) = (
        simulate_case(spec, "clean"),
        simulate_case(spec, "foam"),
    )
    assert np.array_equal(clean_truth.segments, foam_truth.segments)
    changed = clean_truth.materials != foam_truth.materials  # the room's walls turn to dark foam
    assert changed.sum() >= 4 and np.all(foam_truth.materials[changed] == material_id("dark_foam"))
    t = np.linspace(
        0.5, 5.5, 50
    )  # frames fall at other stamps (echo times differ), the path is the same
    assert np.allclose(clean.mocap.at(t)[:, :2], foam.mocap.at(t)[:, :2], atol=0.005)


@pytest.mark.slow
def test_small_ablation_writes_the_table(tmp_path):
    cfg = AblationConfig(
        recordings=[{"world": "series-1", "seed": 300001, "duration": 12.0}],
        frontend="oracle",
        rows={
            "truth": ["clean"],
            "lidar": ["clean"],
            "sonar-cone": ["clean", "glass"],
            "scans-at-truth": ["clean"],
            "paper": ["clean"],
            "full": ["clean"],
            "wheel": ["clean"],
            "full-fused": ["clean"],
        },
        lidar={"loop_every": 1000},
        lidar_scan_every=2,
        figures={"frames": [10]},
    )
    rows, text = run_ablation(cfg, tmp_path, "test")
    for name in ("ablation.md", "ablation.csv", "per_recording.json"):
        assert (tmp_path / name).is_file()
    for png in ("maps", "trajectories", "error", "maps-glass", "fig4-frame0010"):
        assert (tmp_path / "figures" / "series-1-300001" / f"{png}.png").stat().st_size > 10_000
    assert "oracle-with-noise" in text and "| ground truth | clean | 1/1 | 0.000 |" in text

    table = list(csv.DictReader((tmp_path / "ablation.csv").open()))
    assert list(table[0]) == ["method", "label", "condition", "recordings", "failed"] + CSV_KEYS
    assert [(r["method"], r["condition"]) for r in table] == [
        ("truth", "clean"),
        ("lidar", "clean"),
        ("sonar-cone", "clean"),
        ("sonar-cone", "glass"),
        ("scans-at-truth", "clean"),
        ("paper", "clean"),
        ("full", "clean"),
        ("wheel", "clean"),
        ("full-fused", "clean"),
    ]
    by = {(r["method"], r["condition"]): r for r in table}
    assert float(by["truth", "clean"]["ate_m"]) == pytest.approx(0.0, abs=1e-9)
    assert float(by["truth", "clean"]["map_f1"]) == 1.0
    assert float(by["scans-at-truth", "clean"]["ate_m"]) < 0.005  # the true motion, composed
    assert float(by["full-fused", "clean"]["ate_m"]) < float(by["full", "clean"]["ate_m"])
    for key, r in by.items():
        assert r["failed"] == "0", key
        for k in ("ate_m", "rpe_trans_percent", "map_f1", "map_iou"):
            assert np.isfinite(float(r[k])), (key, k)
        if key[0] != "truth":
            assert 0 < float(r["ms_median"]) and 0 < float(r["hz"]) <= 10.0 + 1e-6, key

    saved = json.loads((tmp_path / "per_recording.json").read_text())
    full = next(r for r in saved["rows"] if r["method"] == "full")["results"][0]
    assert full["recording"] == "series-1-300001" and full["metrics"]["poses"] > 30
    assert (tmp_path / "runs" / "series-1-300001" / "clean" / "full" / "trajectory.tum").is_file()


def test_rows_read_a_copy_of_the_back_end_config(tmp_path):
    from eval.ablation import _snapshot_mapper

    source = tmp_path / "map.yaml"
    source.write_text("backend: graph\n")
    cfg = _snapshot_mapper(
        AblationConfig(recordings=[{"world": "series-1", "seed": 300001}], mapper=str(source)),
        tmp_path / "out",
    )
    source.write_text("backend: none\n")  # edited while the ablation runs
    assert (
        cfg.mapper == str(tmp_path / "out" / "mapper.yaml")
        and "backend: graph" in open(cfg.mapper).read()
    )
    with pytest.raises(AblationError, match="no such back-end config"):
        _snapshot_mapper(
            AblationConfig(recordings=[{"world": "series-1", "seed": 1}], mapper="nope.yaml"),
            tmp_path,
        )
