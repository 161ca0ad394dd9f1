"""`tools/warm_start.py`: the top-camera victim widened to three cameras, weights unchanged."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from lerobot_uao.envs import AlohaUAOEnvConfig
from lerobot_uao.victims import SHIPPED_VICTIMS, VictimConfig, make_victim, resolve_policy_path

TOOL = Path(__file__).parents[2] / "tools" / "warm_start.py"
SOURCE = SHIPPED_VICTIMS["act-aloha-uao"]
CAMERAS = ["top", "left_wrist", "right_wrist"]


def dataset_features(cameras=CAMERAS, action_dim=14):
    image = {"dtype": "video", "shape": [120, 160, 3], "names": ["height", "width", "channel"]}
    features = {f"observation.images.{c}": dict(image) for c in cameras}
    features["observation.state"] = {"dtype": "float32", "shape": [14], "names": None}
    features["action"] = {"dtype": "float32", "shape": [action_dim], "names": None}
    return features


def dataset_stats(features):
    stats = {}
    for key, ft in features.items():
        shape = (3, 1, 1) if ft["dtype"] == "video" else tuple(ft["shape"])
        stats[key] = {
            "mean": np.full(shape, 0.25),
            "std": np.full(shape, 0.5),
            "min": np.zeros(shape),
            "max": np.ones(shape),
        }
    return stats


def test_widened_checkpoint_has_the_source_weights_and_sees_three_cameras(tool, tmp_path):
    features = dataset_features()
    summary = tool.widen(SOURCE, features, dataset_stats(features), tmp_path / "warm")
    assert summary["added"] == ["observation.images.left_wrist", "observation.images.right_wrist"]
    assert json.loads((tmp_path / "warm" / "warm_start.json").read_text())["kept"] == [
        "observation.images.top",
        "observation.state",
    ]
    source, warm = load_file(SOURCE / "model.safetensors"), load_file(tmp_path / "warm" / "model.safetensors")
    assert source.keys() == warm.keys()
    for key, value in source.items():
        torch.testing.assert_close(warm[key], value.to(warm[key].dtype), rtol=0, atol=0)

    env = AlohaUAOEnvConfig(
        cameras=CAMERAS, observation_height=120, observation_width=160, render_quality="fast"
    )
    victim = make_victim(VictimConfig(device="cpu"), env, resolve_policy_path(tmp_path / "warm"))
    assert list(victim.policy.config.image_features) == [f"observation.images.{c}" for c in CAMERAS]
    # The normalizer reads the dataset's stats, wrists included (0.25 / 0.5 above, not the source's).
    normalizer = next(s for s in victim.preprocessor.steps if type(s).__name__ == "NormalizerProcessorStep")
    torch.testing.assert_close(
        normalizer._tensor_stats["observation.images.right_wrist"]["mean"].flatten(), torch.full((3,), 0.25)
    )
    from lerobot_uao.victims import EpisodeStart

    victim.reset([EpisodeStart(0)])
    obs = {
        "pixels": {c: np.zeros((1, 120, 160, 3), np.uint8) for c in CAMERAS},
        "agent_pos": np.zeros((1, 14)),
    }
    assert victim.act(obs).shape == (1, 14)


def test_a_dataset_without_the_source_camera_or_with_another_action_is_refused(tool, tmp_path):
    features = dataset_features(cameras=["left_wrist"])
    with pytest.raises(tool.WarmStartError, match=r"lacks the source's inputs \['observation.images.top'\]"):
        tool.widen(SOURCE, features, dataset_stats(features), tmp_path / "a")
    features = dataset_features(action_dim=7)
    with pytest.raises(tool.WarmStartError, match="same action space"):
        tool.widen(SOURCE, features, dataset_stats(features), tmp_path / "b")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
