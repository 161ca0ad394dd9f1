"""Episodes per minute: every observation rendered and preprocessed vs lazy observations vs physics only.

For each victim the same seeds run, in one process (ratios within one run: the machine is shared):

- every step: `LocalBackend(lazy_observations=False)`, every observation rendered and preprocessed,
  as `lerobot-eval` does;
- lazy: `LocalBackend()`, the default: only the observations the victim reads;
- physics only: the lazy run's actions replayed into a bare `AlohaUAOEnv` that renders nothing (no
  vector env, no victim): the limit of a rollout.

It also prints renders per episode and checks that the lazy episodes equal the every-step ones, bit
for bit. Victims (`--victims`, comma-separated):

- `act-aloha-uao`: the shipped victim in its scene (top camera, 120x160, fast);
- `act-aloha-uao-3cam`: the three-camera victim (three cameras, 120x160, fast);
- `act-default-480`: LeRobot's default `ACTConfig` (ResNet-18, chunk 100, random weights) at gym-aloha's
  480x640 faithful top camera: what a user's aloha-sim checkpoint costs;
- `expert`: the scripted expert in act-aloha-uao's scene (it reads nothing).

`--layouts` instead times the lazy path of `act-aloha-uao` (and the expert) over vector-env layouts
(sub-envs per batch, sync or async workers) and says which ones give the episodes of one sync sub-env
bit for bit.

Usage: `python benchmarks/rollout_throughput.py [--episodes 2] [--episode-length 400] [--victims ...]`
"""

import argparse
import time

import numpy as np
import torch

import lerobot_uao  # noqa: F401  (MUJOCO_GL=egl)
from lerobot_uao.envs.aloha_uao import SKIP_ALL, AlohaUAOEnv
from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.rollout import LocalBackend
from lerobot_uao.victims import (
    VictimConfig,
    checkpoint_scene,
    make_policy_victim,
    make_victim,
    shipped_checkpoint,
)

VICTIMS = ("act-aloha-uao", "act-aloha-uao-3cam", "act-default-480", "expert")


def default_act_cfg(cameras, height, width):
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig

    inputs = {
        f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, height, width)) for c in cameras
    }
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (14,))
    return ACTConfig(
        input_features=inputs,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (14,))},
        pretrained_backbone_weights=None,
        device="cpu",
    )


def case(name, episode_length):
    """(victim, env config) of a benchmark victim."""
    if name in ("act-aloha-uao", "act-aloha-uao-3cam", "expert"):
        scene = checkpoint_scene(
            shipped_checkpoint("act-aloha-uao-3cam" if name.endswith("3cam") else "act-aloha-uao")
        )
        env = AlohaUAOEnvConfig(**{**scene, "episode_length": episode_length, "sphere": True})
        victim_name = "expert" if name == "expert" else name
        return make_victim(VictimConfig(name=victim_name, device="cpu"), env), env
    if name == "act-default-480":
        env = AlohaUAOEnvConfig(
            cameras=["top"],
            observation_height=480,
            observation_width=640,
            render_quality="faithful",
            episode_length=episode_length,
            sphere=True,
        )
        return make_policy_victim(default_act_cfg(["top"], 480, 640), env, device="cpu"), env
    raise SystemExit(f"victim {name!r} is not known. Available: {list(VICTIMS)}")


def timed_run(victim, env_cfg, seeds, n_envs=1, use_async=False, lazy=True):
    """(results, seconds, renders per sub-env) of one run; the env (its workers, GL contexts) is built first."""
    backend = LocalBackend(env_cfg, n_envs=n_envs, use_async=use_async, lazy_observations=lazy)
    before = np.asarray(backend.env.get_attr("render_count"))
    t0 = time.perf_counter()
    results = backend.run(victim, seeds)
    seconds = time.perf_counter() - t0
    renders = np.asarray(backend.env.get_attr("render_count")) - before
    backend.close()
    return results, seconds, renders


def physics_seconds(env_cfg, results):
    """Replay the episodes' actions into a bare env that renders nothing."""
    kwargs = dict(env_cfg.gym_kwargs)
    kwargs.pop("max_episode_steps")
    env = AlohaUAOEnv(**kwargs)
    t0 = time.perf_counter()
    for r in results:
        env.reset(seed=r.seed, options={"render_skips": SKIP_ALL})
        for action in r.actions:
            env.step(action)
    seconds = time.perf_counter() - t0
    env.close()
    return seconds


def same(a, b):
    return all(
        x.seed == y.seed
        and x.success == y.success
        and np.array_equal(x.actions, y.actions)
        and np.array_equal(x.ee_pos, y.ee_pos)
        for x, y in zip(a, b, strict=True)
    )


def throughput(args):
    seeds = list(range(1000, 1000 + args.episodes))
    print(
        f"{args.episodes} episodes (seeds {seeds[0]}..{seeds[-1]}), one sync sub-env, <= {args.episode_length} steps"
    )
    for name in args.victims.split(","):
        victim, env_cfg = case(name, args.episode_length)
        every, t_every, r_every = timed_run(victim, env_cfg, seeds, lazy=False)
        lazy, t_lazy, r_lazy = timed_run(victim, env_cfg, seeds)
        t_phys = physics_seconds(env_cfg, lazy)
        steps = sum(r.n_steps for r in lazy)
        per_min = [60 * len(seeds) / t for t in (t_every, t_lazy, t_phys)]
        print(
            f"{name:<19} {len(env_cfg.cameras)}x{env_cfg.observation_height}x{env_cfg.observation_width} "
            f"{env_cfg.render_quality:<8} every step {per_min[0]:7.2f} ep/min | lazy {per_min[1]:8.2f} ep/min "
            f"({per_min[1] / per_min[0]:6.1f}x) | physics only {per_min[2]:8.2f} ep/min (lazy at "
            f"{t_lazy / t_phys:4.2f}x its time) | renders/episode {r_every.sum() / len(seeds):6.1f} -> "
            f"{r_lazy.sum() / len(seeds):4.1f} | {steps / len(seeds):.0f} steps/episode | "
            f"identical: {same(every, lazy)}",
            flush=True,
        )


def layouts(args):
    seeds = list(range(1000, 1000 + args.episodes))
    grid = [(1, False), (2, False), (4, False), (2, True), (4, True)]
    print(
        f"lazy path, {args.episodes} episodes (seeds {seeds[0]}..{seeds[-1]}), <= {args.episode_length} steps"
    )
    for name in ("act-aloha-uao", "expert"):
        victim, env_cfg = case(name, args.episode_length)
        reference = None
        for n_envs, use_async in grid:
            results, seconds, _ = timed_run(victim, env_cfg, seeds, n_envs, use_async)
            reference = reference or results
            print(
                f"{name:<14} n_envs={n_envs} {'async' if use_async else 'sync ':<5} {60 * len(seeds) / seconds:7.2f} "
                f"ep/min | identical to 1 sync sub-env: {same(reference, results)}",
                flush=True,
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--episode-length", type=int, default=400)
    ap.add_argument("--victims", default=",".join(VICTIMS))
    ap.add_argument("--layouts", action="store_true", help="time vector-env layouts of the lazy path instead")
    args = ap.parse_args()
    torch.set_num_threads(1)
    (layouts if args.layouts else throughput)(args)


if __name__ == "__main__":
    main()
