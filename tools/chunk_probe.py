"""Does a policy's first action chunk follow the cube? A check of visual grounding, no rollout needed.

    python tools/chunk_probe.py --policy lerobot_uao/checkpoints/act-aloha-uao --cameras top \
        --out results/three_camera_victim/chunk_probe_top.json

For each seed the env is reset, the policy predicts its first chunk from that one observation (an
action-chunking policy is queried `--steps` times without stepping, which drains its queue), and the
scripted expert plans the same episode from the initial object poses. Where the cube is differs by
seed, so the expert's action at step `--at` spreads across seeds; a policy that sees the cube spreads
as much and correlates with it, one that learned an average reach does neither. Reported for the
acting arm (the right one in transfer_cube): the spread (std across seeds, mean over joints) of both,
their mean absolute gap, and the per-joint correlation across seeds (`corr`).

This is how the three-camera ACT trained from scratch was found to ignore the cube (results/README.md
§4c): its spread was 0.0007 against the expert's 0.068.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

ARM = {"left": slice(0, 7), "right": slice(7, 14)}
JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")


def probe(victim, env, expert, seeds: list[int], steps: int, at: int, arm: str = "right") -> dict:
    """The spread of the policy's and the expert's step-`at` actions across `seeds` (see module doc).

    Args:
        victim: A :class:`lerobot_uao.victims.PolicyVictim` for one sub-env.
        env: A single (not vector) `AlohaUAOEnv`, whose `object_poses` are set by reset.
        expert: A :class:`lerobot_uao.envs.expert.ScriptedExpert` for the env's task.
        seeds: Episodes to probe (at least 3).
        steps: Actions to draw from one observation (the policy's chunk length or less).
        at: Chunk step compared (< `steps`).
        arm: `right` or `left`.
    """
    from lerobot_uao.victims import EpisodeStart

    if len(seeds) < 3 or not 0 <= at < steps:
        raise ValueError(
            f"Need >= 3 seeds and 0 <= at < steps, got {len(seeds)} seeds, at={at}, steps={steps}."
        )
    joints = ARM[arm]
    policy, planned = [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        batch = {
            "pixels": {c: img[None] for c, img in obs["pixels"].items()},
            "agent_pos": obs["agent_pos"][None],
        }
        victim.reset([EpisodeStart(seed, "", env.unwrapped.object_poses)])
        chunk = np.stack([victim.act(batch)[0] for _ in range(steps)])
        policy.append(chunk[at, joints])
        planned.append(expert.plan(env.unwrapped.object_poses)[at, joints])
    p, e = np.stack(policy), np.stack(planned)
    # None where either side does not vary across seeds (the gripper, fully open while reaching).
    corr = {
        name: float(np.corrcoef(p[:, j], e[:, j])[0, 1])
        if p[:, j].std() > 1e-9 and e[:, j].std() > 1e-9
        else None
        for j, name in enumerate(JOINTS)
    }
    return {
        "seeds": list(seeds),
        "at": at,
        "arm": arm,
        "expert_spread": float(e.std(0).mean()),
        "policy_spread": float(p.std(0).mean()),
        "mean_abs_gap": float(np.abs(p - e).mean()),
        "corr": corr,
    }


def main(argv: list[str] | None = None) -> None:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", required=True, help="LeRobot pretrained_model directory")
    parser.add_argument("--cameras", default="top", help="comma-separated env cameras the policy sees")
    parser.add_argument("--seeds", type=int, nargs=2, default=[0, 10], metavar=("START", "COUNT"))
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--at", type=int, default=99)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import gymnasium as gym

    from lerobot_uao.envs import AlohaUAOEnvConfig
    from lerobot_uao.envs.expert import ScriptedExpert
    from lerobot_uao.victims import VictimConfig, make_victim, resolve_policy_path

    env_cfg = AlohaUAOEnvConfig(
        cameras=args.cameras.split(","), observation_height=120, observation_width=160, render_quality="fast"
    )
    victim = make_victim(VictimConfig(device="cpu"), env_cfg, resolve_policy_path(args.policy))
    env = gym.make(env_cfg.gym_id, **env_cfg.gym_kwargs)
    result = probe(
        victim,
        env,
        ScriptedExpert(env_cfg.task),
        list(range(args.seeds[0], sum(args.seeds))),
        args.steps,
        args.at,
    )
    result = {"policy": args.policy, "cameras": env_cfg.cameras, **result}
    text = json.dumps(result, indent=2) + "\n"
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
