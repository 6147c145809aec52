"""The `egst` command line as a user meets it: --help, --version, and output folders that cannot
take a run (a file, a full or read-only disk, a run already there) refused before any work."""

from __future__ import annotations

import errno
import json
import os
from dataclasses import replace

import pytest
import torch
from typer.testing import CliRunner

import frontend.train
from egst_graph import __version__
from egst_graph.cli import app
from egst_graph.config import SimConfig
from egst_graph.io.bag import write_bag
from egst_graph.sim.simulate import simulate
from frontend.checkpoint import ModelFileError
from frontend.inference import DEFAULT_MODEL
from frontend.train import TrainConfig, train

COMMANDS = [c.name or c.callback.__name__ for c in app.registered_commands]
HAS_MODEL = any(DEFAULT_MODEL.parent.glob(DEFAULT_MODEL.name + "*"))


def egst(*args, **env) -> tuple[int, str]:
    result = CliRunner().invoke(app, [str(a) for a in args], env={"COLUMNS": "200", **env})
    return result.exit_code, result.output


def test_every_command_shows_an_example_and_its_defaults():
    assert len(COMMANDS) == 16
    for name in COMMANDS:
        code, text = egst(name, "--help")
        assert code == 0 and "Example:" in text, name
        example = text.split("Example:")[1]
        assert f"egst {name}" in example, (name, example)
        # switches read --x/--no-x; the only "<bool>" left is typer's own --help row
        assert text.count("<bool>") == 1 and "--help" in text.split("<bool>")[0].splitlines()[-1]
    _, text = egst("map", "--help")
    assert (
        "--loops" in text and "--no-loops" in text and "[default: (from --config, else on)]" in text
    )
    assert "[default: learned-cov]" in text and "--no-force" in text
    _, text = egst("emulate", "--help")
    assert "[default: 600.0]" in text and "[default: (from --config, else a21-uart)]" in text


def test_version_is_a_root_option_and_a_command():
    assert egst("--version") == (0, f"{__version__}\n")
    assert egst("version") == (0, f"{__version__}\n")


# Every command that writes, with --out (or its run folder) pointing at PATH; inputs that do not
# exist: the output is checked first, before anything is read.
WRITERS = {
    "simulate": ["simulate", "paper-room", "--out", "{out}"],
    "carmen-to-bag": ["carmen-to-bag", "no.log", "--out", "{out}"],
    "train": ["train", "--config", "no.yaml", "--out", "{out}"],
    "recipe": ["recipe", "no.yaml", "--out", "{out}"],
    "frontend": ["frontend", "no-rec", "--out", "{out}"],
    "map": ["map", "no-rec", "--out", "{out}"],
    "lidar": ["lidar", "no-rec", "--out", "{out}"],
    "live": ["live", "--port", "/dev/no-port", "--out", "{out}"],
    "eval": ["eval", "{out}", "--truth", "no-rec"],
    "ablate": ["ablate", "--config", "no.yaml", "--out", "{out}"],
    "demo": ["demo", "--out", "{out}"],
}


def _one_line_error(code: int, text: str, *expected: str) -> None:
    assert code == 2 and text.count("\n") == 1 and text.startswith("error: "), text
    assert "Traceback" not in text and all(e in text for e in expected), text


@pytest.mark.parametrize("command", list(WRITERS))
def test_an_existing_file_as_out_is_one_line_naming_it(tmp_path, command):
    taken = tmp_path / "taken"
    taken.write_text("not a folder")
    code, text = egst(*[a.format(out=taken) for a in WRITERS[command]])
    if command in ("simulate", "carmen-to-bag"):  # a new bag: the name must be free
        _one_line_error(code, text, f"{taken}: already exists")
    else:
        _one_line_error(code, text, f"{taken}: not a folder; choose another --out")
    assert taken.read_text() == "not a folder"


@pytest.mark.parametrize("command", list(WRITERS))
@pytest.mark.parametrize(
    "code, words",
    [(errno.ENOSPC, "No space left on device"), (errno.EROFS, "Read-only file system")],
)
def test_a_full_or_read_only_disk_is_one_line_naming_the_path(
    tmp_path, monkeypatch, command, code, words
):
    def refuse(fd):  # every write is synced (atomic files, the probe): this is where it fails
        raise OSError(code, words)

    out = tmp_path / "out"
    if command == "eval":
        out.mkdir()  # a run folder that exists, on a disk that cannot take metrics.json
    monkeypatch.setattr(os, "fsync", refuse)
    exit_code, text = egst(*[a.format(out=out) for a in WRITERS[command]])
    monkeypatch.undo()
    _one_line_error(exit_code, text, f"{out}: cannot write in ", words)


def test_a_bad_recipe_is_one_line_before_any_stage_runs(tmp_path):
    _one_line_error(
        *egst("recipe", tmp_path / "no.yaml", "--out", tmp_path / "r"), "no such config"
    )
    bad = tmp_path / "recipe.yaml"
    bad.write_text("stages: [{name: a, train: configs/train_default.yaml, init: b}]\n")
    _one_line_error(*egst("recipe", bad, "--out", tmp_path / "r"), "init 'b' is not an earlier")
    assert not (tmp_path / "r" / "times.json").exists()


def test_a_path_under_a_file_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    code, text = egst("map", "no-rec", "--out", tmp_path / "file" / "run")
    _one_line_error(code, text, f"{tmp_path}/file/run: not a folder ({tmp_path}/file is a file)")


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    """A 12 s paper room without truth or mocap (so `map` writes no metrics.json)."""
    rec, _ = simulate(SimConfig(world="paper-room", duration=12, seed=3))
    path = tmp_path_factory.mktemp("bag") / "rec"
    write_bag(path, replace(rec, mocap=None))
    return path


@pytest.mark.skipif(not HAS_MODEL, reason="no shipped front-end model")
def test_a_run_folder_is_replaced_only_with_force_and_then_nothing_stale_stays(small_bag, tmp_path):
    out = tmp_path / "run"
    (out / "egst").mkdir(parents=True)
    (out / "egst" / "old.mcap").write_text("an older run's bag")
    (out / "metrics.json").write_text('{"stale": true}')
    (out / "run.json").write_text('{"status": "finished"}')
    code, text = egst("map", small_bag, "--out", out, "--no-loops")
    _one_line_error(code, text, f"{out}: holds a run already; pass --force")
    assert (out / "metrics.json").is_file()  # refused: untouched

    code, text = egst("map", small_bag, "--out", out, "--no-loops", "--force")
    assert code == 0, text
    assert not (out / "metrics.json").exists() and not (out / "egst" / "old.mcap").exists()
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "finished" and "metrics.json" not in run["outputs"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        o.rstrip("/") for o in run["outputs"]
    )  # exactly what run.json lists

    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("not a run")
    code, text = egst("frontend", small_bag, "--out", tmp_path / "mine", "--force")
    _one_line_error(code, text, "holds files but no run.json (not a run folder)")


class NotJustTensors:
    """Something a weights-only load refuses (a pickled object)."""


def test_train_resume_checks_its_state_before_generating_data(tmp_path, monkeypatch):
    def no_data(*_args, **_kw):
        raise AssertionError("data generated before the training state was checked")

    monkeypatch.setattr(frontend.train, "build_split", no_data)
    with pytest.raises(ModelFileError, match="no training state to resume from"):
        train(TrainConfig(), tmp_path, resume=True)
    torch.save({"optimizer": NotJustTensors(), "epoch": 0}, tmp_path / "train_state.pt")
    with pytest.raises(ModelFileError, match="not a training state that can be resumed"):
        train(TrainConfig(), tmp_path, resume=True)


@pytest.mark.skipif(not HAS_MODEL, reason="no shipped front-end model")
def test_map_takes_the_odometry_sources_and_names_a_bad_one(small_bag, tmp_path):
    code, text = egst("map", small_bag, "--out", tmp_path / "bad", "--odometry", "learned,gps")
    _one_line_error(code, text, "odometry.sources.1: Input should be 'learned', 'wheel' or 'imu'")
    code, text = egst("map", small_bag, "--out", tmp_path / "run", "--odometry", "wheel,imu")
    assert code == 0, text
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["odometry_sources"] == ["wheel", "imu"]
    assert run["counters"]["wheel_added"] == run["counters"]["gyro_added"] == run["frames"] - 1


def test_calibrate_names_a_missing_model_before_any_work(tmp_path):
    code, text = egst(
        "calibrate", tmp_path / "nope", "--config", "configs/train_calibrated.yaml",
        "--out", tmp_path / "out" / "model",
    )  # fmt: skip
    assert code == 2 and "nope.safetensors: no such model file" in text, text
