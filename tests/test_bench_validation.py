"""eval.bench.validation: the recording list, making only what is missing, the means, the seeds."""

import numpy as np
import pytest
import torch

from egst_graph.config import RingConfig
from egst_graph.frames import RingGeometry
from egst_graph.sim.worlds import WORLDS
from eval.ablation import AblationError, FrontEnds
from eval.bench.validation import (
    CARMEN,
    Validation,
    check_held_out,
    ensure,
    line,
    means,
    recordings,
)


def test_the_validation_recordings():
    short, full = recordings(), recordings(long=True)
    assert [(v.name, v.duration) for v in short] == [
        ("paper-room-100011", 45.0),
        ("series-2-100012", 45.0),
        ("l-room-100013", 45.0),
        ("corridor-100014", 45.0),
        ("clutter-100015", 45.0),
        ("freiburg-101-100101", 90.0),
        ("seattle-100102", 90.0),
    ]
    assert [(v.name, v.duration) for v in full[len(short) :]] == [
        ("paper-room-100021", 600.0),
        ("l-room-100022", 600.0),
    ]
    assert all(v.source in WORLDS for v in full if v.group != "real")
    if CARMEN.is_dir():  # ../shared/data is absent from a fresh clone
        assert all((CARMEN / v.source).is_file() for v in short if v.group == "real")


def test_only_missing_recordings_are_made(tmp_path):
    made = []

    def fake(v, path):
        made.append(v.name)
        path.mkdir()

    (tmp_path / "l-room-100013").mkdir()
    paths = ensure(recordings(), tmp_path, fake)
    assert paths == [tmp_path / v.name for v in recordings()]
    assert "l-room-100013" not in made and len(made) == len(recordings()) - 1
    made.clear()
    assert ensure(recordings(long=True), tmp_path, fake)[-1] == tmp_path / "l-room-100022"
    assert made == ["paper-room-100021", "l-room-100022"]


def test_means_per_group_and_the_table_line():
    sim = [Validation("simulated", "paper-room", s, 45.0) for s in (1, 2)]
    real = Validation("real", "seattle-corrected.log.gz", 3, 90.0)
    rows = [
        (sim[0], [(0.1, 1.0), (0.2, 2.0)]),
        (sim[1], [(0.3, 3.0), (0.6, 4.0)]),
        (real, [(0.5, 5.0), (0.4, 6.0)]),
    ]
    m = means(rows)
    assert list(m) == ["simulated", "real"]  # no long recording: no long mean
    assert np.allclose(m["simulated"], [[0.2, 2.0], [0.4, 3.0]])
    assert np.allclose(m["real"], [[0.5, 5.0], [0.4, 6.0]])
    assert line("mean real", m["real"]).split() == ["mean", "real", "0.500", "m", "5.00", "%"] + [
        "0.400",
        "m",
        "6.00",
        "%",
    ]


def test_a_seed_the_model_trained_or_calibrated_on_is_refused(tmp_path, tiny_model_config):
    from frontend.checkpoint import save_model
    from frontend.model import FrontendNet

    ring = RingGeometry.from_config(RingConfig())
    torch.manual_seed(0)
    data = {"worlds": ["corridor"], "train_seeds": 10, "val_seeds": 15}  # val 100000..100014
    save_model(
        tmp_path / "m", FrontendNet(tiny_model_config, ring), ring, {"config": {"data": data}}
    )
    with pytest.raises(AblationError, match="corridor-100014: model .* used seeds 100000..100014"):
        check_held_out(recordings(), FrontEnds(str(tmp_path / "m")))
    check_held_out(recordings(long=True), FrontEnds("default"))  # the shipped model never saw them
