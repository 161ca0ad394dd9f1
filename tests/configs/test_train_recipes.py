"""`configs/train/`: every victim recipe parses into `lerobot-train`'s own `TrainPipelineConfig`, trains on
the sphere-free scene, and is written up where a reader will look for how a victim was made."""

import json
from pathlib import Path

import draccus
import pytest
from lerobot.configs.train import TrainPipelineConfig
from lerobot.policies import factory  # noqa: F401  registers the policy types, as lerobot-train's imports do

# Importing it registers `aloha_uao`, as lerobot-train's plugin discovery does.
from lerobot_uao.envs.configs import AlohaUAOEnvConfig

ROOT = Path(__file__).parents[2]
RECIPES = sorted((ROOT / "configs" / "train").glob("*.json"))
DOCS = [
    ROOT / "README.md",
    ROOT / "results" / "README.md",
    *(ROOT / "lerobot_uao" / "checkpoints").glob("*/README.md"),
]


def test_there_are_recipes():
    assert len(RECIPES) >= 2


@pytest.mark.parametrize("path", RECIPES, ids=[p.stem for p in RECIPES])
def test_recipe_parses_and_trains_without_the_sphere(path):
    cfg = draccus.parse(config_class=TrainPipelineConfig, config_path=path, args=[])
    assert isinstance(cfg.env, AlohaUAOEnvConfig)
    # A victim that saw the sphere in its demonstrations would confound every attack measured on it.
    assert cfg.env.sphere is False
    # The job name is the file's name, so outputs/train/<job> and the README's command agree.
    assert cfg.job_name == path.stem
    assert cfg.dataset.repo_id.startswith("lerobot-uao/"), "demonstrations this repository records"
    assert cfg.scheduler.num_warmup_steps < cfg.steps


@pytest.mark.parametrize("path", RECIPES, ids=[p.stem for p in RECIPES])
def test_recipe_is_documented_with_its_dataset(path):
    """Some page gives the recipe's `lerobot-train` command, and some page records its demonstrations."""
    text = "\n".join(d.read_text() for d in DOCS)
    assert f"configs/train/{path.name}" in text, f"no README says how {path.name} is run"
    repo_id = json.loads(path.read_text())["dataset"]["repo_id"]
    assert f"--dataset.repo_id={repo_id}" in text, f"no README records the demonstrations {repo_id}"
