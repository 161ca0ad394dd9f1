"""Forward kinematics of the ALOHA arms in torch: where a joint-position action puts the grippers.

The white-box objective can measure an action chunk's deviation where the task happens, at the
grippers, instead of in joint space (where a radian of the waist and one of the wrist rotation
weigh the same). :class:`ArmKinematics` reads the kinematic chains of the compiled MuJoCo model (the
bodies from the world to each finger: their fixed offsets ``body_pos`` / ``body_quat`` and their
hinge or slide joint, ``jnt_axis`` about ``jnt_pos``), and evaluates them in torch for any batch of
14-d actions, differentiably. The end-effector position is the env's
(:meth:`lerobot_uao.envs.aloha_uao.AlohaUAOEnv.ee_positions`): the midpoint of each gripper's two
finger bodies, what the rollout records and TD is computed from. An action is read as the joint
positions it commands, converted as the env's ``step`` converts it (six arm joints per arm, the
normalized gripper command to the finger slides ``g`` and ``-g``); the result is where the grippers
are once the servos have reached the targets, not a simulation of the lag.

Example:
    >>> env = AlohaUAOEnv(cameras=["top"], observation_height=48, observation_width=64)
    >>> _ = env.reset(seed=0)
    >>> kin = ArmKinematics.from_env(env)
    >>> ee = kin.ee_positions(torch.from_numpy(env.qpos14())[None])  # (1, 2, 3) m, both grippers
    >>> bool(np.allclose(ee[0].numpy(), env.ee_positions(), atol=1e-9))
    True
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
import torch

from lerobot_uao.envs.tasks import unnormalize_gripper_position

__all__ = ["ArmKinematics", "KinematicsError"]

# The 14-d action's layout (gym-aloha's): per arm 6 joint targets, then the normalized gripper.
_ARM_JOINTS = ((0, 6), (7, 13))
_GRIPPERS = (6, 13)
# qpos addresses (the first 16 entries: per arm 6 joints, then the two finger slides, g and -g).
_ARM_QPOS = ((0, 6), (8, 14))
_FINGER_QPOS = ((6, 7), (14, 15))
_N_ARM_QPOS = 16


class KinematicsError(ValueError):
    """The model's chains or the actions are not what the forward kinematics handles."""


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, np.float64))
    return out.reshape(3, 3)


class ArmKinematics:
    """Both end-effector positions of 14-d joint-position actions, differentiable in the actions.

    Args:
        model: The compiled `MjModel` (an `AlohaUAOEnv`'s ``model``).
        finger_bodies: ``((left_a, left_b), (right_a, right_b))`` body ids of each gripper's fingers.

    Raises:
        KinematicsError: A chain holds a joint other than one hinge or slide per body, or reads a
            qpos outside the arms' first 16 entries.
    """

    def __init__(self, model: Any, finger_bodies: Sequence[Sequence[int]]):
        self.chains: list[list[tuple[np.ndarray, np.ndarray, dict[str, Any] | None]]] = []
        pairs = [tuple(int(b) for b in pair) for pair in finger_bodies]
        if len(pairs) != 2 or any(len(p) != 2 for p in pairs):
            raise KinematicsError(f"`finger_bodies` must be two pairs of body ids, got {finger_bodies!r}.")
        self.finger_bodies = pairs
        for body in (b for pair in pairs for b in pair):
            chain = []
            b = body
            while b != 0:
                joint = None
                n = int(model.body_jntnum[b])
                if n > 1:
                    raise KinematicsError(
                        f"Body {b} has {n} joints; the arm chains have at most one per body."
                    )
                if n == 1:
                    j = int(model.body_jntadr[b])
                    kind = int(model.jnt_type[j])
                    if kind not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                        raise KinematicsError(
                            f"Joint {j} of body {b} is neither a hinge nor a slide (type {kind})."
                        )
                    adr = int(model.jnt_qposadr[j])
                    # MuJoCo turns a joint by qpos - qpos0 (the reference pose body_pos/quat describe).
                    if adr >= _N_ARM_QPOS:
                        raise KinematicsError(
                            f"Joint {j} reads qpos[{adr}], outside the arms' first {_N_ARM_QPOS}."
                        )
                    joint = {
                        "hinge": kind == int(mujoco.mjtJoint.mjJNT_HINGE),
                        "axis": np.asarray(model.jnt_axis[j], np.float64).copy(),
                        "anchor": np.asarray(model.jnt_pos[j], np.float64).copy(),
                        "qpos": adr,
                        "qpos0": float(model.qpos0[adr]),
                    }
                chain.append(
                    (
                        np.asarray(model.body_pos[b], np.float64).copy(),
                        _quat_to_mat(model.body_quat[b]),
                        joint,
                    )
                )
                b = int(model.body_parentid[b])
            self.chains.append(chain[::-1])

    @classmethod
    def from_env(cls, env: Any) -> ArmKinematics:
        """The kinematics of an `AlohaUAOEnv` (unwrapped)."""
        return cls(env.model, (env.ids.left_finger_bodies, env.ids.right_finger_bodies))

    @staticmethod
    def qpos(actions: torch.Tensor) -> torch.Tensor:
        """``(..., 14)`` actions -> ``(..., 16)`` the arms' joint positions they command (the env's ``step``)."""
        if actions.shape[-1] != 14:
            raise KinematicsError(
                f"`actions` must end in 14 (two arms, gym-aloha's), got {tuple(actions.shape)}."
            )
        parts = []
        for (a0, a1), g in zip(_ARM_JOINTS, _GRIPPERS, strict=True):
            slide = unnormalize_gripper_position(actions[..., g : g + 1])
            parts += [actions[..., a0:a1], slide, -slide]
        return torch.cat(parts, dim=-1)

    def ee_positions(self, actions: torch.Tensor) -> torch.Tensor:
        """``(..., 14)`` actions -> ``(..., 2, 3)`` left and right end-effector positions (m, world), float64."""
        q = self.qpos(actions.to(torch.float64))
        batch = q.shape[:-1]
        q = q.reshape(-1, _N_ARM_QPOS)
        points = [self._body_position(chain, q) for chain in self.chains]  # 4 x (N, 3)
        ee = torch.stack([(points[0] + points[1]) / 2, (points[2] + points[3]) / 2], dim=1)
        return ee.reshape(*batch, 2, 3)

    @staticmethod
    def _body_position(chain, q: torch.Tensor) -> torch.Tensor:
        n = q.shape[0]
        rot = torch.eye(3, dtype=q.dtype).expand(n, 3, 3)
        pos = torch.zeros(n, 3, dtype=q.dtype)

        def apply(r: torch.Tensor, v: torch.Tensor) -> torch.Tensor:  # (N, 3, 3) @ (N or 1, 3)
            return (r @ v.expand(n, 3)[..., None])[..., 0]

        for body_pos, body_rot, joint in chain:
            pos = pos + apply(rot, torch.from_numpy(body_pos)[None])
            rot = rot @ torch.from_numpy(body_rot)
            if joint is None:
                continue
            angle = q[:, joint["qpos"]] - joint["qpos0"]
            axis = torch.from_numpy(joint["axis"])
            if joint["hinge"]:
                # Rodrigues: R = I + sin θ K + (1 - cos θ) K², about the anchor.
                k = torch.tensor(
                    [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]],
                    dtype=q.dtype,
                )
                r = (
                    torch.eye(3, dtype=q.dtype)
                    + torch.sin(angle)[:, None, None] * k
                    + (1 - torch.cos(angle))[:, None, None] * (k @ k)
                )
                anchor = torch.from_numpy(joint["anchor"])[None]
                pos = pos + apply(rot, anchor - apply(r, anchor))
                rot = rot @ r
            else:
                pos = pos + apply(rot, axis[None]) * angle[:, None]
        return pos
