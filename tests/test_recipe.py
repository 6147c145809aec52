"""The training recipe runs its stages in order, each from the model of the one before, with its
data in the run folder; a stopped recipe continues where it stopped (no training here: the
stages' runner is replaced by one that writes a model file)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml

from egst_graph.config import ConfigError, build, load_yaml
from frontend.recipe import RecipeConfig, StageFailed, load_recipe, run_recipe, stage_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _recipe(**second) -> RecipeConfig:
    return build(
        RecipeConfig,
        {
            "stages": [
                {"name": "first", "train": str(CONFIGS / "train_default.yaml"), "processes": 1},
                {
                    "name": "second",
                    "train": str(CONFIGS / "train_more.yaml"),
                    "init": "first",
                    **second,
                },  # fmt: skip
            ]
        },
    )


class FakeTrain:
    """Stands in for ``egst train``: keeps each command and the config it was given, writes the
    model file (or fails on the stage named ``fail``)."""

    def __init__(self, fail: str | None = None) -> None:
        self.commands: list[list[str]] = []
        self.configs: dict[str, dict] = {}
        self.fail = fail

    def __call__(self, cmd: list[str]) -> None:
        self.commands.append(cmd)
        out = Path(cmd[cmd.index("--out") + 1])
        self.configs[out.name] = yaml.safe_load(Path(cmd[cmd.index("--config") + 1]).read_text())
        if out.name == self.fail:
            raise subprocess.CalledProcessError(1, cmd)
        out.mkdir(parents=True, exist_ok=True)
        (out / "model.safetensors").write_bytes(b"weights")


def test_each_stage_starts_from_the_one_before_and_keeps_its_data_in_the_run_folder(tmp_path):
    train = FakeTrain()
    times = run_recipe(_recipe(set={"batch_size": 32, "data.workers": 1}), tmp_path, train, str)
    first, second = train.commands
    assert "torch.distributed.run" not in " ".join(first)  # processes: 1
    assert "--nproc_per_node=2" in second  # the default
    assert train.configs["first"]["init"] is None
    assert train.configs["second"]["init"] == str(tmp_path / "first" / "model")
    for name in ("first", "second"):
        assert train.configs[name]["data"]["cache_dir"] == str(tmp_path / "cache")
    # the stage's own YAML, but for what the recipe sets
    original = load_yaml(CONFIGS / "train_more.yaml")
    assert (train.configs["second"]["batch_size"], original["batch_size"]) == (32, 64)
    assert train.configs["second"]["data"]["workers"] == 1
    assert train.configs["second"]["lr"] == original["lr"]
    assert set(times) == {"first", "second"}
    assert set(yaml.safe_load((tmp_path / "times.json").read_text())) == {"first", "second"}


def test_a_stopped_recipe_goes_on_from_the_stage_that_failed(tmp_path):
    with pytest.raises(StageFailed, match="stage second: egst train exited with 1"):
        run_recipe(_recipe(), tmp_path, FakeTrain(fail="second"), str)
    (tmp_path / "second").mkdir(exist_ok=True)
    (tmp_path / "second" / "last.safetensors").write_bytes(b"checkpoint")  # an epoch was done
    again = FakeTrain()
    times = run_recipe(_recipe(), tmp_path, again, str)
    assert [Path(c[c.index("--out") + 1]).name for c in again.commands] == ["second"]
    assert again.commands[0][-1] == "--resume"
    assert set(times) == {"first", "second"}  # the failed attempt's time is counted too
    assert run_recipe(_recipe(), tmp_path, FakeTrain(), str) == times  # all done: nothing runs


def test_bad_recipes_are_refused_before_any_stage_runs(tmp_path):
    with pytest.raises(ConfigError, match="init 'third' is not an earlier stage"):
        _recipe(init="third")
    train = FakeTrain()
    with pytest.raises(ConfigError, match=r"stage second\): batch_siz: unknown key"):
        run_recipe(_recipe(set={"batch_siz": 32}), tmp_path, train, str)
    with pytest.raises(ConfigError, match="set lr.warm: lr is not a section"):
        run_recipe(_recipe(set={"lr.warm": 1}), tmp_path, train, str)
    with pytest.raises(ConfigError, match="no such config file"):
        run_recipe(_recipe(train=str(tmp_path / "nope.yaml")), tmp_path, train, str)
    assert train.commands == []


def test_the_shipped_recipe_chains_every_stage_and_each_stage_config_is_valid(tmp_path):
    recipe = load_recipe(CONFIGS / "recipe.yaml")
    names = [s.name for s in recipe.stages]
    assert [s.init for s in recipe.stages] == [None, *names[:-1]]  # a chain, nothing skipped
    for stage in recipe.stages:
        stage_config(stage, tmp_path)  # raises ConfigError naming the key
