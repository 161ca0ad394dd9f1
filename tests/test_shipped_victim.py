"""The shipped ACT victims (`--policy act-aloha-uao`, `-3cam`, `-independent`): complete, small,
load the LeRobot way, and still do what their committed evaluations say, seed for seed."""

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
    checkpoint_scene,
    expand_policy_shorthand,
    make_victim,
    shipped_checkpoint,
    shipped_env_flags,
)

NAMES = list(SHIPPED_VICTIMS)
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


@pytest.mark.parametrize("name", NAMES)
def test_checkpoint_is_complete_small_and_stored_in_float16(name):
    ckpt = SHIPPED_VICTIMS[name]
    missing = [f for f in FILES if not (ckpt / f).is_file()]
    assert not missing, f"shipped checkpoint lacks {missing}"
    size = sum(f.stat().st_size for f in ckpt.iterdir() if f.is_file())
    assert size <= 40 * 2**20, f"{size / 2**20:.1f} MiB > 40 MiB"
    with safe_open(ckpt / "model.safetensors", "pt") as f:
        dtypes = {f.get_slice(k).get_dtype() for k in f.keys()}  # noqa: SIM118 (safe_open is not iterable)
    assert dtypes <= {"F16", "I64", "BOOL"}, dtypes
    config = json.loads((ckpt / "config.json").read_text())
    assert config["type"] == "act"
    assert config["pretrained_backbone_weights"] is None  # trained from scratch: nothing downloaded
    scene = json.loads((ckpt / "uao_env.json").read_text())
    image_keys = [k for k, ft in config["input_features"].items() if ft["type"] == "VISUAL"]
    assert image_keys == [f"observation.images.{cam}" for cam in scene["cameras"]]
    for key in image_keys:
        assert config["input_features"][key]["shape"] == [
            3,
            scene["observation_height"],
            scene["observation_width"],
        ]


@pytest.mark.parametrize("name", NAMES)
def test_committed_evaluation_meets_the_bar_and_agrees_between_tools(name):
    summary = json.loads((SHIPPED_VICTIMS[name] / "eval_summary.json").read_text())
    head = summary["headline"]
    assert head["n_episodes"] >= 50 and head["task"] == "transfer_cube"
    assert summary["lerobot_uao_eval"]["success"] == summary["lerobot_eval"]["success"]
    assert head["identical_between_tools"] is True
    assert head["clean_success_rate"] >= 0.6  # issue 6's bar
    assert head["clean_success_rate"] == pytest.approx(
        sum(summary["lerobot_eval"]["success"]) / head["n_episodes"]
    )


@pytest.mark.parametrize(
    ("name", "cameras"),
    [
        ("act-aloha-uao", "[top]"),
        ("act-aloha-uao-3cam", "[top,left_wrist,right_wrist]"),
        ("act-aloha-uao-independent", "[top]"),
    ],
)
def test_shorthand_puts_the_training_scene_first_so_user_flags_win(name, cameras):
    env_flags = shipped_env_flags(name)
    assert f"--env.cameras={cameras}" in env_flags and "--env.render_quality=fast" in env_flags
    assert env_flags[0] == "--env.task=transfer_cube"  # the task it was trained on
    argv = expand_policy_shorthand(["--env.observation_height=240", "--policy", name, "--seed=3"])
    assert argv == [*env_flags, "--env.observation_height=240", f"--victim.name={name}", "--seed=3"]


def test_metrics_record_the_checkpoints_own_policy_type(monkeypatch, tmp_path):
    """`metrics.json`'s policy type is the shipped checkpoint's, not assumed to be ACT."""
    from types import SimpleNamespace

    from lerobot_uao.scripts.eval import _policy_info

    (tmp_path / "config.json").write_text(json.dumps({"type": "diffusion"}))
    monkeypatch.setitem(victims_mod.SHIPPED_VICTIMS, "a-diffusion-victim", tmp_path)
    for name, kind in (("act-aloha-uao", "act"), ("a-diffusion-victim", "diffusion")):
        cfg = SimpleNamespace(victim=SimpleNamespace(name=name))
        assert _policy_info(cfg, name) == {"victim": name, "type": kind, "path": name}


def test_missing_shipped_files_name_the_fix(monkeypatch, tmp_path):
    monkeypatch.setitem(victims_mod.SHIPPED_VICTIMS, "act-aloha-uao", tmp_path / "gone")
    with pytest.raises(VictimError, match=r"missing from .*gone.*--policy.path="):
        shipped_checkpoint("act-aloha-uao")
    with pytest.raises(VictimError, match=r"No shipped checkpoint 'nope'"):
        shipped_checkpoint("nope")


@pytest.mark.parametrize("name", NAMES)
def test_loads_into_float32_and_acts(name):
    scene = json.loads((SHIPPED_VICTIMS[name] / "uao_env.json").read_text())
    victim = make_victim(VictimConfig(name=name, device="cpu"), AlohaUAOEnvConfig(**scene))
    params = list(victim.policy.parameters())
    assert {p.dtype for p in params} == {torch.float32}
    assert sum(p.numel() for p in params) > 10_000_000


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_reproduces_its_committed_episodes(name, tmp_path):
    """`lerobot-uao eval` on the first held-out seeds gives the committed per-seed successes."""
    from lerobot_uao.cli import main as cli

    summary = json.loads((SHIPPED_VICTIMS[name] / "eval_summary.json").read_text())
    n = 4
    rc = cli(
        [
            "eval",
            f"--policy={name}",
            f"--env.task={summary['headline']['task']}",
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


def test_checkpoint_scene_reads_uao_env_json_and_refuses_a_broken_one(tmp_path):
    assert checkpoint_scene(SHIPPED_VICTIMS["act-aloha-uao"])["task"] == "transfer_cube"
    assert checkpoint_scene(tmp_path) == {}  # a checkpoint packaged without a scene: no flags
    (tmp_path / "uao_env.json").write_text("{not json")
    with pytest.raises(VictimError, match="uao_env.json is not JSON"):
        checkpoint_scene(tmp_path)
    (tmp_path / "uao_env.json").write_text("[1, 2]")
    with pytest.raises(VictimError, match="must hold a JSON object of env fields, got list"):
        checkpoint_scene(tmp_path)
