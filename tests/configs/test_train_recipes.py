"""`configs/train/`: every recipe parses into `lerobot-train`'s own `TrainPipelineConfig`, evaluates on the
sphere-free scene, and is written up where a reader will look for how a victim was made.

Two kinds of recipe. A *victim* recipe trains on sphere-free demonstrations: a victim that saw the sphere
in its demonstrations would confound every attack measured on it. A *hardening* recipe (`*_hardened.json`)
is the deliberate exception: it fine-tunes a shipped victim on demonstrations recorded with the sphere
(`lerobot-uao record-demos --textures.type=...`), to measure how far that defends against the attack.
Both evaluate on the sphere-free scene during training (`env.sphere=false`): the clean success a hardened
victim must keep. The kind is read from the file's name and checked against the documented commands."""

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
HARDENING_SUFFIX = "_hardened"
DOCS = [
    ROOT / "README.md",
    ROOT / "results" / "README.md",
    *(ROOT / "lerobot_uao" / "checkpoints").glob("*/README.md"),
]


def test_there_are_recipes():
    assert len(RECIPES) >= 2


@pytest.mark.parametrize("path", RECIPES, ids=[p.stem for p in RECIPES])
def test_recipe_parses_and_evaluates_without_the_sphere(path):
    cfg = draccus.parse(config_class=TrainPipelineConfig, config_path=path, args=[])
    assert isinstance(cfg.env, AlohaUAOEnvConfig)
    # In-training evaluation is the clean condition (for a hardened victim: the clean SR it must keep).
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
    recorded = [
        c for c in commands(text, f"--dataset.repo_id={repo_id}") if c.startswith("lerobot-uao record-demos")
    ]
    assert recorded, f"no README gives the record-demos command of {repo_id}"
    trained = commands(text, f"--config_path=configs/train/{path.name}")
    if path.stem.endswith(HARDENING_SUFFIX):
        # Demonstrations with the sphere, and a fine-tune of a shipped victim.
        assert all("--textures.type=" in c for c in recorded), recorded
        assert any("--policy.path=lerobot_uao/checkpoints/" in c for c in trained), trained
    else:
        assert not any("--textures" in c or "--env.sphere=true" in c for c in recorded), recorded


def commands(text: str, flag: str) -> list[str]:
    """The shell commands of `text` (backslash-continued lines joined) that hold `flag` as a whole word."""
    joined = text.replace("\\\n", " ")
    return [" ".join(line.split()) for line in joined.splitlines() if flag in line.split()]
