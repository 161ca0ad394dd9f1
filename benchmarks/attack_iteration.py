"""Seconds per SPSA iteration for one (victim, task) pair, every step vs lazy observations, and where the time goes.

One iteration runs 2 probes x `seeds_per_query` adversarial episodes of up to `episode_length` steps
(the clean ones are cached by the attack). Each victim runs the same iteration twice in one process:
with every observation rendered and preprocessed (`lazy_observations=False`) and lazily (the default),
which gives the same episodes. Victims (`--victims`):

- `expert`: the scripted expert (non-visual: the policy costs nothing), `--cameras` at `--size`, fast;
- `act-default`: an ACT-sized policy (LeRobot's default ACTConfig: ResNet-18, 512-d transformer, chunk
  100; random weights: its cost, not its skill, matters here) in the same scene;
- `act-aloha-uao`: the shipped victim in its scene (top camera 120x160, fast), on the seeds of
  `configs/experiments/colour_attack.json`.

With one sync sub-env (the default) the split (policy, rendering, the rest: physics, placement,
vector env) is timed on the same episodes; `--batch-size 2 --use-async` is colour_attack.json's layout
(two worker processes; no split). The paper reports about 20 minutes per iteration on an A100.

Usage: `python benchmarks/attack_iteration.py [--victims act-aloha-uao] [--episode-length 400]
[--seeds-per-query 2] [--size 224] [--batch-size 2 --use-async]`
"""

import argparse
import time

import numpy as np
import torch

import lerobot_uao  # noqa: F401  (MUJOCO_GL=egl)
from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.rollout import LocalBackend
from lerobot_uao.victims import (
    VictimConfig,
    checkpoint_scene,
    make_policy_victim,
    make_victim,
    shipped_checkpoint,
)

VICTIMS = ("expert", "act-default", "act-aloha-uao")
COLOUR_ATTACK_POOL = 3000  # colour_attack.json's seed_pool_start


class Timed:
    """Wraps a victim, accumulating the seconds spent in `reset` and `act` (and passing its schedule on)."""

    def __init__(self, victim):
        self.victim, self.name, self.seconds = victim, victim.name, 0.0

    def reset(self, episodes):
        t0 = time.perf_counter()
        self.victim.reset(episodes)  # the scripted expert plans here
        self.seconds += time.perf_counter() - t0

    def unread_observations(self):
        return self.victim.unread_observations()

    def act(self, observation):
        t0 = time.perf_counter()
        out = self.victim.act(observation)
        self.seconds += time.perf_counter() - t0
        return out


def act_policy_cfg(cameras, size):
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig

    inputs = {f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, size, size)) for c in cameras}
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (14,))
    return ACTConfig(
        input_features=inputs,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (14,))},
        pretrained_backbone_weights=None,
        device="cpu",
    )


def _instrument(env):
    """Accumulate the seconds `env` spends rendering observations (steps and resets)."""
    render = [0.0]
    orig_obs = env._observation

    def timed_obs():
        t0 = time.perf_counter()
        out = orig_obs()
        render[0] += time.perf_counter() - t0
        return out

    env._observation = timed_obs
    return render


def iteration_seconds(victim, env_cfg, seeds, textures, n_envs, use_async, lazy):
    """One SPSA iteration's adversarial rollouts: 2 probes x seeds; (seconds, split or None, results)."""
    backend = LocalBackend(env_cfg, n_envs=n_envs, use_async=use_async, lazy_observations=lazy)
    timed = Timed(victim)
    _ = backend.env  # workers and GL contexts, outside the timing
    render = None if use_async else _instrument(backend.env.envs[0].unwrapped)
    results = []
    t0 = time.perf_counter()
    for tex in textures:
        results += backend.run(timed, seeds, reset_options_per_seed=[{"texture": tex}] * len(seeds))
    total = time.perf_counter() - t0
    backend.close()
    split = None if render is None or n_envs > 1 else {"policy": timed.seconds, "render": render[0]}
    return total, split, results


def case(name, args):
    if name == "act-aloha-uao":
        scene = checkpoint_scene(shipped_checkpoint(name))
        env = AlohaUAOEnvConfig(**{**scene, "episode_length": args.episode_length, "sphere": True})
        seeds = list(range(COLOUR_ATTACK_POOL, COLOUR_ATTACK_POOL + args.seeds_per_query))
        return make_victim(VictimConfig(name=name, device="cpu"), env), env, seeds
    cams = args.cameras.split(",")
    env = AlohaUAOEnvConfig(
        cameras=cams,
        observation_height=args.size,
        observation_width=args.size,
        render_quality="fast",
        episode_length=args.episode_length,
        sphere=True,
    )
    seeds = list(range(args.seeds_per_query))
    if name == "expert":
        return make_victim(VictimConfig(name="expert"), env), env, seeds
    if name == "act-default":
        return make_policy_victim(act_policy_cfg(cams, args.size), env, device="cpu"), env, seeds
    raise SystemExit(f"victim {name!r} is not known. Available: {list(VICTIMS)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--victims", default=",".join(VICTIMS))
    ap.add_argument("--episode-length", type=int, default=400)
    ap.add_argument("--seeds-per-query", type=int, default=2)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--cameras", default="top,left_wrist,right_wrist")
    ap.add_argument("--batch-size", type=int, default=1)
    ap.add_argument("--use-async", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    layout = f"{args.batch_size} {'async' if args.use_async else 'sync'} sub-env(s)"
    for name in args.victims.split(","):
        victim, env_cfg, seeds = case(name, args)
        textures = [rng.random((*env_cfg.texture_hw, 3)) for _ in range(2)]
        out = {}
        for lazy in (False, True):
            out[lazy] = iteration_seconds(
                victim, env_cfg, seeds, textures, args.batch_size, args.use_async, lazy
            )
        same = all(
            np.array_equal(a.actions, b.actions) and np.array_equal(a.ee_pos, b.ee_pos)
            for a, b in zip(out[False][2], out[True][2], strict=True)
        )
        steps = sum(r.n_steps for r in out[True][2])
        for lazy in (False, True):
            total, split, _ = out[lazy]
            where = ""
            if split is not None:
                rest = total - split["policy"] - split["render"]  # physics, placement sampling, vector env
                where = (
                    f": policy {split['policy'] / total:5.1%}, rendering {split['render'] / total:5.1%}, "
                    f"physics and the rest {rest / total:5.1%}"
                )
            print(
                f"{name:<14} {'lazy      ' if lazy else 'every step'} {total:7.2f} s/iteration "
                f"({2 * len(seeds)} episodes, {steps} steps, {len(env_cfg.cameras)}x{env_cfg.observation_height}x"
                f"{env_cfg.observation_width}, {layout}){where}",
                flush=True,
            )
        print(
            f"{name:<14} lazy {out[False][0] / out[True][0]:.1f}x faster, identical episodes: {same}",
            flush=True,
        )
    print("paper: about 1200 s/iteration on an A100 (Pi0; 500 iterations in about a week)")


if __name__ == "__main__":
    main()
