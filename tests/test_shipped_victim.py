"""The shipped ACT victim (`--policy act-aloha-uao`): complete, small, loads the LeRobot way, and still
does what its committed evaluation says, seed for seed."""

import json

import pytest
import torch
from safetensors import safe_open

from lerobot_uao import victims as victims_mod
from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.victims import (
    SHIPPED_VICTIMS,
    VictimConfig,
    VictimError,
    expand_policy_shorthand,
    make_victim,
    shipped_checkpoint,
    shipped_env_flags,
)

CKPT = SHIPPED_VICTIMS["act-aloha-uao"]
FILES = (
    "config.json",
    "model.safetensors",
    "policy_preprocessor.json",
    "policy_postprocessor.json",
    "train_config.json",
    "uao_env.json",
    "training_log.json",
    "training_curve.png",
    "eval_summary.json",
    "README.md",
)


def test_checkpoint_is_complete_small_and_stored_in_float16():
    missing = [f for f in FILES if not (CKPT / f).is_file()]
    assert not missing, f"shipped checkpoint lacks {missing}"
    size = sum(f.stat().st_size for f in CKPT.iterdir() if f.is_file())
    assert size <= 40 * 2**20, f"{size / 2**20:.1f} MiB > 40 MiB"
    with safe_open(CKPT / "model.safetensors", "pt") as f:
        dtypes = {f.get_slice(k).get_dtype() for k in f.keys()}  # noqa: SIM118 (safe_open is not iterable)
    assert dtypes <= {"F16", "I64", "BOOL"}, dtypes
    config = json.loads((CKPT / "config.json").read_text())
    assert config["type"] == "act"
    assert config["pretrained_backbone_weights"] is None  # trained from scratch: nothing downloaded
    scene = json.loads((CKPT / "uao_env.json").read_text())
    image_keys = [k for k, ft in config["input_features"].items() if ft["type"] == "VISUAL"]
    assert image_keys == [f"observation.images.{cam}" for cam in scene["cameras"]]
    for key in image_keys:
        assert config["input_features"][key]["shape"] == [
            3,
            scene["observation_height"],
            scene["observation_width"],
        ]


def test_committed_evaluation_meets_the_bar_and_agrees_between_tools():
    summary = json.loads((CKPT / "eval_summary.json").read_text())
    head = summary["headline"]
    assert head["n_episodes"] >= 50 and head["task"] == "transfer_cube"
    assert summary["lerobot_uao_eval"]["success"] == summary["lerobot_eval"]["success"]
    assert head["identical_between_tools"] is True
    assert head["clean_success_rate"] >= 0.6  # issue 6's bar
    assert head["clean_success_rate"] == pytest.approx(
        sum(summary["lerobot_eval"]["success"]) / head["n_episodes"]
    )


def test_shorthand_puts_the_training_scene_first_so_user_flags_win():
    env_flags = shipped_env_flags("act-aloha-uao")
    assert "--env.cameras=[top]" in env_flags and "--env.render_quality=fast" in env_flags
    argv = expand_policy_shorthand(["--env.observation_height=240", "--policy", "act-aloha-uao", "--seed=3"])
    assert argv == [*env_flags, "--env.observation_height=240", "--victim.name=act-aloha-uao", "--seed=3"]


def test_missing_shipped_files_name_the_fix(monkeypatch, tmp_path):
    monkeypatch.setitem(victims_mod.SHIPPED_VICTIMS, "act-aloha-uao", tmp_path / "gone")
    with pytest.raises(VictimError, match=r"missing from .*gone.*--policy.path="):
        shipped_checkpoint("act-aloha-uao")
    with pytest.raises(VictimError, match=r"No shipped checkpoint 'nope'"):
        shipped_checkpoint("nope")


def test_loads_into_float32_and_acts():
    scene = json.loads((CKPT / "uao_env.json").read_text())
    victim = make_victim(VictimConfig(name="act-aloha-uao", device="cpu"), AlohaUAOEnvConfig(**scene))
    params = list(victim.policy.parameters())
    assert {p.dtype for p in params} == {torch.float32}
    assert sum(p.numel() for p in params) > 10_000_000


@pytest.mark.slow
def test_reproduces_its_committed_episodes(tmp_path):
    """`lerobot-uao eval` on the first held-out seeds gives the committed per-seed successes."""
    from lerobot_uao.cli import main as cli

    summary = json.loads((CKPT / "eval_summary.json").read_text())
    n = 4
    rc = cli(
        [
            "eval",
            "--policy=act-aloha-uao",
            "--env.task=transfer_cube",
            "--conditions=[clean]",
            f"--eval.n_episodes={n}",
            "--eval.batch_size=2",
            "--eval.use_async_envs=false",
            "--eval.n_videos=0",
            "--seed=1000",
            f"--output_dir={tmp_path}",
        ]
    )
    assert rc == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    (row,) = metrics["rows"]
    got = [e["clean_success"] for e in row["per_episode"]]
    # Same batches as the committed run (batch 2): its first two.
    assert got == summary["lerobot_uao_eval"]["success"][:n]
