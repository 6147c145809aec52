"""eval.bench.loops: its statistics on loops with known errors, the mapper's loop_log, --set."""

import numpy as np
import pytest

from backend.mapper import Mapper, MapperConfig
from egst_graph import se2
from egst_graph.config import ConfigError, SimConfig, build
from egst_graph.io.bag import write_bag
from egst_graph.sim.simulate import simulate
from eval.ablation import FrontEnds
from eval.bench.loops import FrontEndPass, configured, summary
from frontend.oracle import OracleFrontEnd


def test_summary_of_loops_with_known_errors():
    # The robot stands at x = 0, 1, 2, 3; loops (0, 3) seen 0.1 m long, (1, 3) 0.5 m long,
    # (0, 2) 2 deg turned, (1, 2) off by 1 m but over-ruled. Sigma 0.1 m / 1 deg: NEES 1, 25, 4.
    truth = np.array([[float(k), 0.0, 0.0] for k in range(4)])
    cov = np.diag([0.1**2, 0.1**2, np.radians(1.0) ** 2])
    log = [
        (0, 3, np.array([3.1, 0.0, 0.0]), cov, True),
        (1, 3, np.array([2.5, 0.0, 0.0]), cov, True),
        (0, 2, np.array([2.0, 0.0, np.radians(2.0)]), cov, True),
        (1, 2, np.array([2.0, 0.0, 0.0]), cov, False),
    ]
    s = summary(log, truth)
    assert s["tried"] == 4 and s["kept"] == 3
    assert s["err_m"] == pytest.approx(0.1) and s["err_m_p90"] == pytest.approx(0.42)
    assert s["err_deg"] == pytest.approx(0.0, abs=1e-9)
    assert s["err_deg_p90"] == pytest.approx(1.6)
    assert s["nees"] == pytest.approx(4.0)
    assert s["off"] == pytest.approx(1 / 3)  # only the 0.5 m one: 2 deg is within 3


def test_summary_without_a_kept_loop_is_nan():
    s = summary([(0, 1, np.array([1.0, 0.0, 0.0]), np.eye(3), False)], np.zeros((2, 3)))
    assert (s["tried"], s["kept"]) == (1, 0) and np.isnan(s["err_m"]) and np.isnan(s["nees"])


def test_loop_log_records_what_add_loop_did():
    rec, truth = simulate(SimConfig(world="paper-room", duration=20, seed=11))
    cfg = build(MapperConfig, {"loops": {"enabled": False}})
    front = OracleFrontEnd(truth, rec.ring, seed=2)
    mapper = Mapper(rec.ring, cfg)
    assert mapper.loop_log is None  # off unless a caller asks
    mapper.loop_log = []
    for frame in rec.frames():
        mapper.step(front.step(frame))
    cov = np.diag([0.004, 0.004, 0.0015]) ** 2
    true = se2.between(truth.poses[5], truth.poses[50])
    wrong = se2.compose(true, np.array([1.2, -0.8, 0.6]))
    assert mapper.add_loop(5, 50, true, cov) and not mapper.add_loop(5, 50, wrong, cov)
    assert [(i, j, ok) for i, j, _, _, ok in mapper.loop_log] == [(5, 50, True), (5, 50, False)]
    assert np.array_equal(mapper.loop_log[1][2], wrong)
    assert np.allclose(mapper.loop_log[0][3], cov * cfg.loops.cov_scale)  # as the graph got it


def test_set_overrides_a_key_and_names_a_bad_one():
    cfg = configured(None, "wheel", ["loops.cov_scale=100", "scan_to_map.enabled=false"])
    assert cfg.loops.cov_scale == 100 and not cfg.scan_to_map.enabled
    assert cfg.odometry.sources == ("wheel",)
    with pytest.raises(ConfigError, match="loops.cov_scal: unknown key"):
        configured(None, None, ["loops.cov_scal=100"])
    with pytest.raises(ConfigError, match="loopz: not a config section"):
        configured(None, None, ["loopz.cov_scale=100"])
    with pytest.raises(ConfigError, match="loops.cov_scale"):
        configured(None, None, ["loops.cov_scale=-1"])
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        configured(None, None, ["loops.cov_scale"])


def test_a_front_end_pass_runs_the_oracle_on_a_bag_and_replays_with_both_logs(tmp_path):
    rec, truth = simulate(SimConfig(world="paper-room", duration=10, seed=11))
    write_bag(tmp_path / "bag", rec, truth)
    run = FrontEndPass.run(FrontEnds("oracle"), tmp_path / "bag")
    assert len(run.steps) == len(truth.frame_stamps) == len(run.truth)
    assert np.allclose(run.truth, truth.poses[: len(run.truth)], atol=1e-9)
    mapper, traj = run.replay(build(MapperConfig, {"odometry": {"sources": ["learned"]}}))
    assert mapper.registrations and mapper.loop_log == []  # 10 s: scan-to-map, no loop
    assert run.errors(traj).ate_rmse < 0.05  # the oracle's noisy steps, mapped
