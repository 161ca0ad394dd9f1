"""`tools/chunk_probe.py`: does a policy's first chunk follow the cube across seeds?"""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from lerobot_uao.envs import AlohaUAOEnvConfig
from lerobot_uao.envs.expert import ScriptedExpert
from lerobot_uao.victims import VictimConfig, make_victim

TOOL = Path(__file__).parents[2] / "tools" / "chunk_probe.py"
ENV = AlohaUAOEnvConfig(cameras=["top"], observation_height=120, observation_width=160, render_quality="fast")


class AverageReach:
    """A victim that ignores the pixels: the same chunk whatever the seed."""

    def reset(self, episodes):
        self.t = 0

    def act(self, observation):
        self.t += 1
        return np.full((1, 14), 0.01 * self.t, dtype=np.float32)


@pytest.fixture(scope="module")
def env():
    env = gym.make(ENV.gym_id, **ENV.gym_kwargs)
    yield env
    env.close()


def test_a_policy_blind_to_the_cube_has_no_spread_and_no_correlation(tool, env):
    result = tool.probe(AverageReach(), env, ScriptedExpert("transfer_cube"), [0, 1, 2, 3], steps=20, at=19)
    assert result["policy_spread"] == 0.0 and result["expert_spread"] > 0.01
    assert all(c is None for c in result["corr"].values())  # a constant has no correlation


def test_the_shipped_victim_follows_the_cube(tool, env):
    victim = make_victim(VictimConfig(name="act-aloha-uao", device="cpu"), ENV)
    result = tool.probe(victim, env, ScriptedExpert("transfer_cube"), list(range(5)), steps=100, at=99)
    assert result["policy_spread"] > 0.5 * result["expert_spread"]
    assert result["corr"]["waist"] > 0.9 and result["mean_abs_gap"] < 0.05


def test_too_few_seeds_or_a_step_outside_the_chunk_is_refused(tool, env):
    with pytest.raises(ValueError, match=">= 3 seeds"):
        tool.probe(AverageReach(), env, ScriptedExpert("transfer_cube"), [0, 1], steps=10, at=5)
    with pytest.raises(ValueError, match="at < steps"):
        tool.probe(AverageReach(), env, ScriptedExpert("transfer_cube"), [0, 1, 2], steps=10, at=10)
