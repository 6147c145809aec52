"""The shipped front end's whole training recipe, one stage after another:
``egst recipe configs/recipe.yaml --out runs/recipe``.

A stage is a training config of ``configs/`` started from the model of the stage before it. The
recipe writes each stage's config into the run folder with its ``init`` pointing at that model and
its data cache inside the run folder (so a run from scratch generates, and times, its own data),
then runs ``egst train`` on it, under ``torchrun`` where the stage asks for several processes. A
stage whose model is there is done: running the recipe again continues where it stopped. Each
stage's wall time goes to ``times.json``; the last stage's model is the recipe's result.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import yaml
from pydantic import Field, model_validator

from egst_graph.atomic import atomic_write_text
from egst_graph.config import ConfigError, _Section, build, load, load_yaml
from frontend.train import TrainConfig


class Stage(_Section):
    name: str = Field(..., pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", description="its run folder")
    train: str = Field(..., description="the training YAML it runs")
    init: str | None = Field(None, description="the earlier stage whose model it starts from")
    processes: int = Field(2, ge=1, le=64, description="1: egst train; more: under torchrun")
    set: dict[str, Any] = Field(
        default_factory=dict,
        description="keys of the training YAML set otherwise for this recipe (dotted: data.workers)",
    )


class RecipeConfig(_Section):
    stages: list[Stage] = Field(..., min_length=1)

    @model_validator(mode="after")
    def _each_init_is_an_earlier_stage(self) -> "RecipeConfig":
        seen: set[str] = set()
        for stage in self.stages:
            if stage.name in seen:
                raise ValueError(f"stage {stage.name!r} appears twice")
            if stage.init is not None and stage.init not in seen:
                raise ValueError(
                    f"stage {stage.name!r}: init {stage.init!r} is not an earlier stage"
                )
            seen.add(stage.name)
        return self


def load_recipe(path: str | Path) -> RecipeConfig:
    return load(RecipeConfig, path)


def stage_config(stage: Stage, out: Path) -> dict[str, Any]:
    """The stage's training YAML as this recipe runs it; checked, so that a bad key fails before
    any stage has run."""
    data = load_yaml(stage.train)
    data["init"] = str(out / stage.init / "model") if stage.init else None
    data.setdefault("data", {})["cache_dir"] = str(out / "cache")
    for key, value in stage.set.items():
        *parents, leaf = key.split(".")
        section = data
        for part in parents:
            section = section.setdefault(part, {})
            if not isinstance(section, dict):
                raise ConfigError(f"stage {stage.name}: set {key}: {part} is not a section")
        section[leaf] = value
    build(TrainConfig, data, f"{stage.train} (stage {stage.name})")
    return data


class StageFailed(RuntimeError):
    pass


def train_command(stage: Stage, config: Path, run_dir: Path) -> list[str]:
    egst = [str(Path(sys.executable).with_name("egst")), "train"]  # this environment's
    if stage.processes > 1:
        torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
        egst = [*torchrun, f"--nproc_per_node={stage.processes}", *egst]
    resume = ["--resume"] if (run_dir / "last.safetensors").exists() else []
    return [*egst, "--config", str(config), "--out", str(run_dir), *resume]


def run_recipe(
    recipe: RecipeConfig,
    out: str | Path,
    run: Callable[[list[str]], None] = lambda cmd: subprocess.run(cmd, check=True),
    log: Callable[[str], None] = print,
) -> dict[str, float]:
    """Run every stage not yet done; returns each stage's wall time in seconds."""
    out = Path(out)
    configs = {s.name: stage_config(s, out) for s in recipe.stages}
    times_file = out / "times.json"
    times: dict[str, float] = json.loads(times_file.read_text()) if times_file.exists() else {}
    for stage in recipe.stages:
        run_dir = out / stage.name
        if (run_dir / "model.safetensors").exists():
            log(f"{stage.name}: done ({times.get(stage.name, float('nan')) / 60:.1f} min)")
            continue
        config = atomic_write_text(out / f"{stage.name}.yaml", yaml.safe_dump(configs[stage.name]))
        log(f"{stage.name}: {stage.train} from {stage.init or 'scratch'}, {stage.processes} proc.")
        t0 = time.time()
        try:
            run(train_command(stage, config, run_dir))
        except subprocess.CalledProcessError as err:
            raise StageFailed(
                f"stage {stage.name}: egst train exited with {err.returncode} (its output is "
                f"above); the stages before it are kept: run the recipe again to go on"
            ) from None
        finally:  # a stopped attempt's time counts too: the recipe's time is every attempt's
            times[stage.name] = times.get(stage.name, 0.0) + time.time() - t0
            atomic_write_text(times_file, json.dumps(times, indent=1))
        log(f"{stage.name}: {times[stage.name] / 60:.1f} min")
    log(f"recipe: {sum(times.values()) / 60:.1f} min; model {out / recipe.stages[-1].name}/model")
    return times
