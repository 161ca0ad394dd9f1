"""How exactly the differentiable compositor reproduces MuJoCo's render of the sphere, and what its maps cost.

For each rendering quality (`fast`, `faithful`), image size and camera: random seeds (the env's own
placement), a random sphere orientation and scale (the paper's augmentation ranges) per seed, Easy
or Hard mode, and two textures per state (texel noise; 8x8 blocks of colour, whose sharp edges survive
the mipmaps). Prints, over the sphere's pixels, the share within 1 and 2 of 255 levels (max over
channels), the largest error, the number of sphere pixels per map, and the seconds to build one map
(renders on the builder's own GL context included). Pixels outside the sphere are checked to be the
render's exactly.

Usage: `python benchmarks/compositor_accuracy.py [--seeds 6] [--mode easy|hard|both]`
"""

import argparse
import time

import numpy as np
import torch

import lerobot_uao  # noqa: F401  (MUJOCO_GL=egl)
from lerobot_uao.attack.compositor import MapBuilder, composite
from lerobot_uao.envs.aloha_uao import AlohaUAOEnv

CASES = [
    (q, hw, cam)
    for q in ("fast", "faithful")
    for hw in ((120, 160), (224, 224))
    for cam in ("top", "left_wrist")
]


def textures(rng, hw):
    h, w = hw
    noise = rng.random((h, w, 3)).astype(np.float32)
    blocks = np.repeat(np.repeat(rng.random((8, 8, 3)), h // 8, 0), w // 8, 1).astype(np.float32)
    return {"noise": noise, "blocks": blocks}


def run_case(quality, hw, camera, mode, n_seeds, rng):
    env = AlohaUAOEnv(
        cameras=(camera,),
        observation_height=hw[0],
        observation_width=hw[1],
        render_quality=quality,
        mode=mode,
        min_visible_cameras=1,
    )
    errs, build_s, n_px, outside_wrong = [], [], [], 0
    try:
        with MapBuilder(env) as builder:
            for seed in range(n_seeds):
                q = rng.normal(size=4)
                env.reset(
                    seed=seed,
                    options={
                        "sphere_quat_wxyz": q / np.linalg.norm(q),
                        "sphere_scale": rng.uniform(0.8, 1.2),
                    },
                )
                t0 = time.perf_counter()
                maps = builder.build(camera)
                build_s.append(time.perf_counter() - t0)
                n_px.append(maps.n_pixels)
                for tex in textures(rng, env.texture_hw).values():
                    env.set_texture(tex)
                    ref = env._observation()["pixels"][camera].astype(np.int64)
                    img = composite(torch.from_numpy(tex)[None], [maps])[0].numpy()
                    err = np.abs(np.round(img * 255).astype(np.int64) - ref).max(-1).reshape(-1)
                    inside = np.zeros(err.size, bool)
                    inside[maps.pixel_index] = True
                    errs.append(err[inside])
                    outside_wrong += int((err[~inside] != 0).sum())
    finally:
        env.close()
    e = np.concatenate(errs)
    return {
        "within1": float(np.mean(e <= 1)),
        "within2": float(np.mean(e <= 2)),
        "max": int(e.max()),
        "mean": float(e.mean()),
        "pixels": float(np.mean(n_px)),
        "build_s": float(np.median(build_s)),
        "outside_wrong": outside_wrong,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--mode", choices=("easy", "hard", "both"), default="both")
    args = parser.parse_args()
    torch.set_num_threads(1)
    modes = ("easy", "hard") if args.mode == "both" else (args.mode,)
    print(
        "| quality | size | camera | mode | sphere px / map | ≤1/255 | ≤2/255 | max | mean | other px ≠ | build s / map |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for quality, hw, camera in CASES:
        for mode in modes:
            r = run_case(
                quality, hw, camera, mode, args.seeds, np.random.default_rng([len(camera), hw[0], len(mode)])
            )
            print(
                f"| {quality} | {hw[0]}x{hw[1]} | {camera} | {mode} | {r['pixels']:.0f} | {100 * r['within1']:.1f} % | "
                f"{100 * r['within2']:.2f} % | {r['max']} | {r['mean']:.2f} | {r['outside_wrong']} | {r['build_s']:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
