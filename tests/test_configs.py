"""Every shipped ``configs/*.yaml`` loads into its model, and the files that say they hold the
defaults (or what the shipped model was trained with) still do: a default changed in code
without its YAML fails here, naming the key."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel

from backend.mapper import MapperConfig
from egst_graph.config import SimConfig, load, load_yaml
from eval.ablation import AblationConfig
from eval.ablation import load_config as load_ablation
from eval.bench.sim_calibration import Office, load_office
from frontend.checkpoint import model_paths
from frontend.inference import DEFAULT_MODEL
from frontend.recipe import RecipeConfig, load_recipe
from frontend.train import TrainConfig
from frontend.train import load_config as load_train

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
LOADERS = {
    "map_": lambda p: load(MapperConfig, p),
    "sim_": lambda p: load(SimConfig, p),
    "train_": load_train,
    "ablation": load_ablation,
    "demo": load_ablation,
    "recipe": load_recipe,
    "uci_office": load_office,
}
MODELS = {
    "map_": MapperConfig,
    "sim_": SimConfig,
    "train_": TrainConfig,
    "ablation": AblationConfig,
    "demo": AblationConfig,
    "recipe": RecipeConfig,
    "uci_office": Office,
}
# the stages of the shipped model, in order (the recipe): the same network and the same kind of
# recordings; some have dead sensors in their training recordings, the last two three times as
# many training seeds
SHIPPED_STAGES = tuple(Path(s.train).name for s in load_recipe(CONFIGS / "recipe.yaml").stages)


def _shipped_config() -> dict[str, Any]:
    """The TrainConfig the shipped model's model.json says it was trained with; a key the JSON
    predates is at its default (what the code did before the key existed)."""
    config = json.loads(model_paths(DEFAULT_MODEL)[1].read_text())["config"]
    return TrainConfig.model_validate(config).model_dump(mode="json")


def _prefix(path: Path) -> str:
    found = [p for p in LOADERS if path.name.startswith(p)]
    assert found, f"{path.name}: no loader; add its prefix to LOADERS"
    return found[0]


def _differences(model: BaseModel, data: dict[str, Any], key: str = "") -> list[str]:
    """``key: yaml X, default Y`` for every value ``data`` sets that is not ``model``'s."""
    out = []
    for name, value in data.items():
        default = getattr(model, name)
        if isinstance(default, BaseModel):
            out += _differences(default, value, f"{key}{name}.")
        elif _plain(value) != _plain(default):
            out.append(f"{key}{name}: yaml {value!r}, default {default!r}")
    return out


def _plain(value: Any) -> Any:
    """Tuples as lists, as YAML gives them."""
    return [_plain(v) for v in value] if isinstance(value, (list, tuple)) else value


def _keys(model: type[BaseModel], key: str = "") -> set[str]:
    """Dotted names of every leaf field of ``model``."""
    out = set()
    for name, field in model.model_fields.items():
        sub = field.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            out |= _keys(sub, f"{key}{name}.")
        else:
            out.add(f"{key}{name}")
    return out


def _set_keys(data: dict[str, Any], key: str = "") -> set[str]:
    out = set()
    for name, value in data.items():
        out |= _set_keys(value, f"{key}{name}.") if isinstance(value, dict) else {f"{key}{name}"}
    return out


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_config_loads_into_its_model(path):
    prefix = _prefix(path)
    assert isinstance(LOADERS[prefix](path), MODELS[prefix])


@pytest.mark.parametrize(
    "name", ["ablation.yaml", "ablation_real.yaml", "ablation_real_models.yaml", "demo.yaml"]
)
def test_ablation_configs_name_a_back_end_config_that_loads(name):
    cfg = load_ablation(CONFIGS / name)
    assert Path(cfg.mapper).resolve() == (CONFIGS / "map_default.yaml").resolve()
    mapper = load(MapperConfig, cfg.mapper)
    assert cfg.sonar.resolution == mapper.grid.resolution  # ablation.yaml: "as the back end's grid"


@pytest.mark.parametrize(
    "name, model", [("map_default.yaml", MapperConfig), ("sim_default.yaml", SimConfig)]
)
def test_the_default_files_hold_the_defaults(name, model):
    data = load_yaml(CONFIGS / name)
    assert not _differences(model(), data), "\n".join(_differences(model(), data))
    assert load(model, CONFIGS / name) == model()


def test_the_back_end_default_file_names_every_key():
    """``egst map`` without --config is configs/map_default.yaml: the file shows every knob."""
    missing = _keys(MapperConfig) - _set_keys(load_yaml(CONFIGS / "map_default.yaml"))
    assert not missing, f"configs/map_default.yaml lacks {sorted(missing)}"


def test_the_shipped_model_was_trained_with_the_last_stage_config():
    shipped = _shipped_config()
    stage = load_train(CONFIGS / SHIPPED_STAGES[-1]).model_dump(mode="json")
    diff = {k: (stage[k], shipped[k]) for k in stage if k != "init" and stage[k] != shipped[k]}
    assert not diff, f"{SHIPPED_STAGES[-1]} against the shipped model.json (yaml, shipped): {diff}"


@pytest.mark.parametrize("name", SHIPPED_STAGES)
def test_every_training_stage_used_the_shipped_data_and_network(name):
    shipped = _shipped_config()
    cfg = load_train(CONFIGS / name).model_dump(mode="json")
    for section in ("ring", "model"):
        assert cfg[section] == shipped[section], f"{name}: {section} is not the shipped model's"
    varies = ("dead_sensor_prob", "train_seeds")
    same = {k: v for k, v in cfg["data"].items() if k not in varies}
    assert same == {k: v for k, v in shipped["data"].items() if k not in varies}
    # the held-out checks read the shipped model's seeds: they must cover every stage's
    assert cfg["data"]["train_seeds"] <= shipped["data"]["train_seeds"]
