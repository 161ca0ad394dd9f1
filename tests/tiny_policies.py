"""Tiny random-weight LeRobot policies and a tiny fake env, shared by the victim and rollout tests."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.envs.registration import register, registry
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.factory import make_pre_post_processors
from lerobot.policies.pretrained import PreTrainedPolicy

from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.envs.tasks import START_ARM_QPOS
from lerobot_uao.victims import PolicyVictim

H, W = 48, 64
# ACT small enough for a 2-core CI machine (the ResNet-18 backbone is ACT's own, random here).
TINY_ACT = {
    "chunk_size": 5,
    "n_action_steps": 5,
    "dim_model": 32,
    "n_heads": 2,
    "dim_feedforward": 64,
    "n_encoder_layers": 1,
    "n_decoder_layers": 1,
    "use_vae": False,
    "pretrained_backbone_weights": None,
    "device": "cpu",
}
# Normalized action 0 maps to the arms' start pose, so random weights keep the arms near it.
START_ACTION = np.concatenate([START_ARM_QPOS[:6], [1.0], START_ARM_QPOS[8:14], [1.0]]).astype(np.float32)


def env_cfg(**overrides) -> AlohaUAOEnvConfig:
    """The smallest real scene: one 48x64 camera, fast rendering, short episodes."""
    kwargs = {
        "cameras": ["top"],
        "observation_height": H,
        "observation_width": W,
        "render_quality": "fast",
        "episode_length": 20,
        "sphere": False,
    }
    kwargs.update(overrides)
    return AlohaUAOEnvConfig(**kwargs)


def save_tiny_act(directory: Path, cameras=("top",), seed: int = 0, device: str = "cpu") -> Path:
    """Save a random tiny ACT checkpoint with its processors, expecting `observation.images.<cam>`."""
    input_features = {
        f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, H, W)) for c in cameras
    }
    input_features["observation.state"] = PolicyFeature(FeatureType.STATE, (14,))
    cfg = ACTConfig(
        input_features=input_features,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (14,))},
        **{**TINY_ACT, "device": device},
    )
    torch.manual_seed(seed)
    policy = ACTPolicy(cfg)
    stats = {
        f"observation.images.{c}": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.25)}
        for c in cameras
    }
    stats["observation.state"] = {"mean": torch.zeros(14), "std": torch.ones(14)}
    stats["action"] = {"mean": torch.from_numpy(START_ACTION), "std": torch.full((14,), 0.05)}
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    directory.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(directory)
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
    return directory


def _features(cameras=("top",)):
    inputs = {f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, H, W)) for c in cameras}
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (14,))
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (14,))}


def tiny_stats(cameras=("top",)) -> dict:
    """Dataset statistics for every normalization mode (mean/std and min/max), actions near the start pose."""
    start = torch.from_numpy(START_ACTION)
    stats = {
        f"observation.images.{c}": {
            "mean": torch.full((3, 1, 1), 0.5),
            "std": torch.full((3, 1, 1), 0.25),
            "min": torch.zeros((3, 1, 1)),
            "max": torch.ones((3, 1, 1)),
        }
        for c in cameras
    }
    stats["observation.state"] = {
        "mean": torch.zeros(14),
        "std": torch.ones(14),
        "min": torch.full((14,), -2.0),
        "max": torch.full((14,), 2.0),
    }
    stats["action"] = {"mean": start, "std": torch.full((14,), 0.05), "min": start - 0.1, "max": start + 0.1}
    return stats


def policy_victim(policy: PreTrainedPolicy, env: EnvConfig, cameras=("top",)) -> PolicyVictim:
    """A victim of an in-memory policy with LeRobot's own processors for its type (as make_policy_victim)."""
    from lerobot.envs.factory import make_env_pre_post_processors

    pre, post = make_pre_post_processors(policy.config, dataset_stats=tiny_stats(cameras))
    env_pre, env_post = make_env_pre_post_processors(env, policy.config)
    return PolicyVictim(policy, pre, post, env_pre, env_post)


def tiny_diffusion(seed: int = 0, cameras=("top",)):
    """LeRobot's DiffusionPolicy, small: observation history 2, horizon 8, 4 actions per chunk, 3 denoising steps."""
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    inputs, outputs = _features(cameras)
    cfg = DiffusionConfig(
        input_features=inputs,
        output_features=outputs,
        n_obs_steps=2,
        horizon=8,
        n_action_steps=4,
        down_dims=(16, 32),
        kernel_size=3,
        n_groups=4,
        diffusion_step_embed_dim=16,
        spatial_softmax_num_keypoints=8,
        pretrained_backbone_weights=None,
        use_group_norm=True,
        num_inference_steps=3,
        device="cpu",
    )
    torch.manual_seed(seed)
    return DiffusionPolicy(cfg)


UNLISTED_TYPE = "uao_test_unlisted"


def _unlisted_config_class():
    from lerobot.configs.policies import PreTrainedConfig

    if UNLISTED_TYPE in PreTrainedConfig.get_known_choices():
        return PreTrainedConfig.get_choice_class(UNLISTED_TYPE)

    @PreTrainedConfig.register_subclass(UNLISTED_TYPE)
    @dataclass
    class UnlistedACTConfig(ACTConfig):
        """ACT under a policy type the rollout engine has no observation schedule for (a plugin's)."""

    return UnlistedACTConfig


def unlisted_act_victim(env: EnvConfig, seed: int = 0) -> PolicyVictim:
    """A chunked tiny ACT whose config is of an unlisted type: it must be stepped with every observation."""
    inputs, outputs = _features()
    cfg = _unlisted_config_class()(input_features=inputs, output_features=outputs, **TINY_ACT)
    torch.manual_seed(seed)
    policy = ACTPolicy(cfg)
    act_cfg = ACTConfig(input_features=inputs, output_features=outputs, **TINY_ACT)
    pre, post = make_pre_post_processors(act_cfg, dataset_stats=tiny_stats())
    from lerobot.envs.factory import make_env_pre_post_processors

    env_pre, env_post = make_env_pre_post_processors(env, act_cfg)
    return PolicyVictim(policy, pre, post, env_pre, env_post)


def _pi0_class():
    from lerobot.policies.pi0.modeling_pi0 import PI0Policy
    from lerobot.utils.constants import OBS_LANGUAGE_TOKENS, OBS_STATE

    class TinyPI0Policy(PI0Policy):
        """LeRobot's `PI0Policy` -- its `select_action`, `reset`, action queue and processors -- around a
        small network instead of PaliGemma (the real 4 B-parameter model: tests/test_pi0_real.py, slow)."""

        def __init__(self, config, seed: int = 0):
            PreTrainedPolicy.__init__(self, config)
            torch.manual_seed(seed)
            # Mean colour per camera, the state and the mean language token -> a chunk of actions.
            n_in = 3 * len(config.image_features) + 14 + 1
            self.head = torch.nn.Linear(n_in, config.chunk_size * 14)
            self.reset()

        @torch.no_grad()
        def predict_action_chunk(self, batch, **kwargs):
            images = [batch[k].mean(dim=(2, 3)) for k in self.config.image_features]
            tokens = batch[OBS_LANGUAGE_TOKENS].float().mean(dim=1, keepdim=True) / 100.0
            x = torch.cat([*images, batch[OBS_STATE], tokens], dim=1)
            return self.head(x).view(x.shape[0], self.config.chunk_size, 14)

    return TinyPI0Policy


def tiny_pi0(seed: int = 0, cameras=("top",), chunk: int = 5):
    """A `pi0` policy (PI0Config, chunked: `n_action_steps` = `chunk_size` = `chunk`), small network.

    Its processors need the PaliGemma tokenizer: plant one first (test_pi0_real.plant_paligemma_tokenizer).
    """
    from lerobot.policies.pi0.configuration_pi0 import PI0Config

    inputs, outputs = _features(cameras)
    cfg = PI0Config(
        input_features=inputs,
        output_features=outputs,
        chunk_size=chunk,
        n_action_steps=chunk,
        device="cpu",
        push_to_hub=False,
    )
    return _pi0_class()(cfg, seed=seed)


# --------------------------------------------------------------------------------------------------
# A fake env (Gymnasium GenericTestEnv style): succeeds at a seed-dependent step, ignores actions.
FAKE_GYM_ID = "lerobot_uao_tests/Fake-v0"


class FakeEnv(gym.Env):
    """Pixels and state that change with seed and step; success (reward 1) at step 3 + seed % 5."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, report_ee: bool = True):
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({"top": spaces.Box(0, 255, (H, W, 3), np.uint8)}),
                "agent_pos": spaces.Box(-10, 10, (14,), np.float64),
            }
        )
        self.action_space = spaces.Box(-10, 10, (14,), np.float32)
        self.report_ee = report_ee
        self.task = "fake"
        self._t = 0
        self._seed = 0

    @property
    def task_description(self) -> str:
        return "do the fake thing"

    def _obs(self):
        rng = np.random.default_rng([self._seed, self._t])
        return {
            "pixels": {"top": rng.integers(0, 256, (H, W, 3), dtype=np.uint8)},
            "agent_pos": rng.normal(size=14),
        }

    def _info(self, success: bool):
        info = {"is_success": success}
        if self.report_ee:
            info["ee_pos_m"] = np.full((2, 3), float(self._t))
        return info

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self._seed = int(seed) if seed is not None else int(self.np_random.integers(1000))
        self._t = 0
        self.object_poses = np.full((1, 7), float(self._seed))
        return self._obs(), self._info(False)

    def step(self, action):
        self._t += 1
        success = self._t == 3 + self._seed % 5
        return self._obs(), float(success), success, False, self._info(success)


if FAKE_GYM_ID not in registry:
    register(id=FAKE_GYM_ID, entry_point=FakeEnv)


if "uao_test_fake" not in EnvConfig.get_known_choices():

    @EnvConfig.register_subclass("uao_test_fake")
    @dataclass
    class FakeEnvConfig(EnvConfig):
        """LeRobot EnvConfig of `FakeEnv`."""

        episode_length: int = 10
        report_ee: bool = True
        features: dict[str, PolicyFeature] = field(
            default_factory=lambda: {
                "action": PolicyFeature(FeatureType.ACTION, (14,)),
                "agent_pos": PolicyFeature(FeatureType.STATE, (14,)),
                "pixels/top": PolicyFeature(FeatureType.VISUAL, (H, W, 3)),
            }
        )
        features_map: dict[str, str] = field(
            default_factory=lambda: {
                "action": "action",
                "agent_pos": "observation.state",
                "pixels/top": "observation.images.top",
            }
        )

        @property
        def gym_id(self) -> str:
            return FAKE_GYM_ID

        @property
        def gym_kwargs(self) -> dict:
            return {"max_episode_steps": self.episode_length, "report_ee": self.report_ee}

else:  # re-imported (e.g. by another test module): reuse the registered class
    FakeEnvConfig = EnvConfig.get_choice_class("uao_test_fake")
