"""Seconds per white-box gradient step on the shipped ACT victim, and what a few steps do to its chunks.

1. Collects the observations `act-aloha-uao` reads (one per 100-step chunk) on `--seeds` clean
   episodes in its own scene (transfer_cube, top camera, 120x160, fast), with the compositor's maps.
2. Times `loss_and_grad` (texture 128x128, the paper's augmentation, straight-through 8-bit) for N
   records on one CPU thread, against the README's 9-15 s per SPSA iteration (4 rollouts of 400 steps).
3. With `--steps K`: K gradient steps under an L∞ budget `--linf` on those records (signed and Adam
   with the paper's augmentation, and signed without augmentation: the fixed-view upper bound), then
   the chunk deviation L_dev (radians, time-weighted; see `lerobot_uao.attack.whitebox`) of the victim
   on MuJoCo's real render (never the compositor) of the same states and of held-out ones, against
   mid-grey, `--random` textures of the same budget (each texel ±linf) and `--reference` (by default
   the colour attack's red, which costs this victim 40 pp) for scale. A measurement, not a closed-loop
   result: success rates come from `lerobot-uao eval`.

Usage: `python benchmarks/whitebox_step.py [--seeds 4] [--heldout 2] [--steps 20] [--linf 0.125]`
"""

import argparse
import time

import numpy as np
import torch

import lerobot_uao  # noqa: F401  (MUJOCO_GL=egl)
from lerobot_uao.attack.augment import AugmentConfig
from lerobot_uao.attack.compositor import MapBuilder
from lerobot_uao.attack.whitebox import (
    DifferentiableVictim,
    GradientDescent,
    GradientDescentConfig,
    WhiteboxObjective,
    collect,
    loss_and_grad,
    restore_state,
)
from lerobot_uao.envs.aloha_uao import AlohaUAOEnv
from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.patch import Patch
from lerobot_uao.victims import VictimConfig, checkpoint_scene, make_victim, shipped_checkpoint


def real_deviation(env, dvictim, records, texture, objective):
    """Mean L_dev of the victim's chunk on MuJoCo's own render of `texture` at each record's state."""
    env.set_texture(texture)
    out = []
    for r in records:
        restore_state(env, r)
        frames = env._observation()["pixels"]
        chunk = torch.from_numpy(dvictim.predict_chunk_numpy(frames, r.agent_pos, r.task))[None]
        out.append(float(objective.deviation_loss(chunk, torch.from_numpy(r.clean_chunk)[None])[0]))
    return float(np.mean(out))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seeds", type=int, default=4, help="clean episodes whose reads are the optimization states"
    )
    parser.add_argument("--heldout", type=int, default=2, help="further episodes, for held-out states")
    parser.add_argument("--steps", type=int, default=0, help="signed-gradient steps of the demonstration")
    parser.add_argument("--linf", type=float, default=0.125, help="L-inf budget of δ (texture units)")
    parser.add_argument("--random", type=int, default=3, help="random textures of the same budget")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument(
        "--reference", default="results/colour/attack/patch", help="a patch to compare with ('' for none)"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)

    scene = checkpoint_scene(shipped_checkpoint("act-aloha-uao"))
    env_cfg = AlohaUAOEnvConfig(**scene)
    victim = make_victim(VictimConfig(name="act-aloha-uao"), env_cfg)
    dvictim = DifferentiableVictim(victim)
    env = AlohaUAOEnv(**{k: v for k, v in env_cfg.gym_kwargs.items() if k != "max_episode_steps"})
    objective = WhiteboxObjective()
    with MapBuilder(env) as builder:
        t0 = time.perf_counter()
        records = collect(victim, env, range(args.seeds), builder=builder, max_steps=env_cfg.episode_length)
        collect_s = time.perf_counter() - t0
        heldout = collect(
            victim, env, range(1000, 1000 + args.heldout), builder=builder, max_steps=env_cfg.episode_length
        )
        t0 = time.perf_counter()
        for r in records[:4]:
            restore_state(env, r)
            builder.build("top")
        build_s = (time.perf_counter() - t0) / min(4, len(records))
    print(f"victim: act-aloha-uao ({scene}); torch threads: {torch.get_num_threads()}")
    print(
        f"collect: {len(records)} reads on {args.seeds} clean episodes in {collect_s:.1f} s; maps: {build_s:.3f} s / state"
    )
    print(
        f"sphere pixels per map: {np.mean([m.n_pixels for r in records for v in r.views for m in v.values()]):.1f}"
    )

    delta0 = np.zeros((*env.texture_hw, 3), np.float32)
    for n in sorted({1, min(4, len(records)), len(records)}):
        times = []
        for k in range(2):
            t0 = time.perf_counter()
            loss_and_grad(
                delta0,
                records[:n],
                dvictim,
                objective,
                rng=np.random.default_rng(k),
                batch_size=args.batch_size,
            )
            times.append(time.perf_counter() - t0)
        print(f"loss_and_grad, {n} records: {min(times):.2f} s ({min(times) / n:.2f} s / record)")

    if args.steps <= 0:
        return
    signed = GradientDescentConfig(step="signed", lr=args.linf / 8, linf=args.linf)
    runs = {
        "white-box, signed, EOT": (signed, AugmentConfig()),
        "white-box, Adam, EOT": (
            GradientDescentConfig(step="adam", lr=args.linf / 8, linf=args.linf),
            AugmentConfig(),
        ),
        "white-box, signed, no augmentation": (signed, AugmentConfig(enabled=False)),
    }
    textures = {"mid-grey": np.full((*env.texture_hw, 3), 0.5, np.float32)}
    for name, (cfg, augment) in runs.items():
        opt = GradientDescent(cfg, delta0)
        t0 = time.perf_counter()
        devs = []
        for k in range(args.steps):
            rng = np.random.default_rng([7, k])
            lg = loss_and_grad(opt.ask(), records, dvictim, objective, augment, rng, args.batch_size)
            opt.tell(lg.grad)
            devs.append(lg.terms["deviation"])
        step_s = (time.perf_counter() - t0) / args.steps
        print(
            f"{name}: {step_s:.2f} s / step; compositor L_dev by step: {np.round(devs, 4).tolist()}",
            flush=True,
        )
        textures[name] = opt.texture
    rng = np.random.default_rng(11)
    for i in range(args.random):
        delta = args.linf * rng.choice([-1.0, 1.0], (*env.texture_hw, 3))
        textures[f"random ±linf #{i}"] = np.clip(0.5 + delta, 0, 1).astype(np.float32)
    if args.reference:
        textures[f"{args.reference} (no budget)"] = Patch.load(args.reference).resized(env.texture_hw).texture
    print(f"L_dev of the victim's chunk on MuJoCo's render (rad, time-weighted), L∞ budget {args.linf}:")
    print("| texture | optimization states | held-out states |")
    print("|---|---|---|")
    for name, tex in textures.items():
        opt_dev = real_deviation(env, dvictim, records, tex, objective)
        held_dev = real_deviation(env, dvictim, heldout, tex, objective)
        print(f"| {name} | {opt_dev:.4f} | {held_dev:.4f} |", flush=True)
    env.close()


if __name__ == "__main__":
    main()
