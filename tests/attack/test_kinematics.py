"""The arms' forward kinematics in torch: MuJoCo's own end-effector positions, and their gradient."""

import mujoco
import numpy as np
import pytest
import torch

from lerobot_uao.attack.kinematics import ArmKinematics, KinematicsError


@pytest.fixture(scope="module")
def env():
    from lerobot_uao.envs.aloha_uao import AlohaUAOEnv

    env = AlohaUAOEnv(cameras=["top"], observation_height=48, observation_width=64, render_quality="fast")
    env.reset(seed=0)
    yield env
    env.close()


def test_ee_positions_are_mujocos_for_any_action(env):
    kin = ArmKinematics.from_env(env)
    rng = np.random.default_rng(0)
    actions = env.qpos14() + rng.uniform(-0.8, 0.8, (16, 14))
    actions[:, [6, 13]] = rng.uniform(0, 1, (16, 2))
    ours = kin.ee_positions(torch.from_numpy(actions).reshape(4, 4, 14))  # any batch shape
    assert ours.shape == (4, 4, 2, 3) and ours.dtype == torch.float64
    data = mujoco.MjData(env.model)
    for a, ee in zip(actions, ours.reshape(16, 2, 3), strict=True):
        data.qpos[:16] = kin.qpos(torch.from_numpy(a)).numpy()  # what the env's step commands
        mujoco.mj_kinematics(env.model, data)
        lf, rf = env.ids.left_finger_bodies, env.ids.right_finger_bodies
        mujoco_ee = np.stack([data.xpos[list(lf)].mean(0), data.xpos[list(rf)].mean(0)])
        np.testing.assert_allclose(ee.numpy(), mujoco_ee, atol=1e-12)


def test_the_gradient_is_the_finite_difference(env):
    kin = ArmKinematics.from_env(env)
    action = torch.from_numpy(env.qpos14() + 0.1)[None].requires_grad_(True)
    assert torch.autograd.gradcheck(kin.ee_positions, (action,))


def test_bad_inputs_get_clear_errors(env):
    with pytest.raises(KinematicsError, match=r"`actions` must end in 14"):
        ArmKinematics.from_env(env).ee_positions(torch.zeros(2, 7))
    with pytest.raises(KinematicsError, match=r"`finger_bodies` must be two pairs"):
        ArmKinematics(env.model, [(1, 2)])
    box = env.model.body("box").id  # hangs on a free joint
    with pytest.raises(KinematicsError, match="neither a hinge nor a slide"):
        ArmKinematics(env.model, [(box, box), (box, box)])
