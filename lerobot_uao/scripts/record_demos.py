"""`lerobot-uao record-demos`: the scripted expert's successful episodes as a LeRobot dataset for training.

Seeds `seed`, `seed` + 1, ... are rolled out with the scripted expert until `n_episodes` of them succeed
(or `max_attempts` seeds were tried); only successful episodes are kept, in the dataset format of
`lerobot-uao export` (see `lerobot_uao/export.py`), ready for `lerobot-train`. The defaults are what an
aloha-sim victim is trained on: the `top` camera at 480x640, `faithful` rendering (pixel-identical to
gym-aloha), 400-step episodes, no sphere -- the layout of LeRobot's `aloha_sim_*` datasets and of the ACT
checkpoints trained on them. Seeds start at 0, clear of `lerobot-eval`'s default evaluation seeds (1000+).

`--textures.type=random_colour|random_texture|patches` puts the UAO in the scene (at the env's placement
rule, as in an attack) with a texture drawn per episode from the seed (`lerobot_uao/textures.py`): demos
for hardening a victim. The scripted expert plans from the object poses and never looks at the images,
so its actions are the same with and without the sphere (the physics is, too: the sphere never
collides); the dataset records what was shown: `uao.sphere_present/pos/visible` per frame,
`uao/patch_id` (the generator or the patch), `uao/patch_content_hash` and `uao/patch_revision` per
episode, and the textures' settings in `meta/uao.json`.

Usage examples:

```shell
lerobot-uao record-demos --dataset.repo_id=me/aloha-uao-transfer-expert --n_episodes=50
lerobot-uao record-demos --dataset.repo_id=me/insertion-demos --env.task=insertion \
    --env.cameras='[top,left_wrist,right_wrist]' --n_episodes=50 --dataset.push_to_hub=true
# demonstrations with the sphere in the scene, its texture drawn per episode from the seed (hardening)
lerobot-uao record-demos --dataset.repo_id=me/demos-random-colour --textures.type=random_colour
lerobot-uao record-demos --dataset.repo_id=me/demos-random-texture --textures.type=random_texture
lerobot-uao record-demos --dataset.repo_id=me/demos-patches --textures.type=patches \
    --textures.paths='[results/colour/attack/patch,results/insertion_colour/attack/patch]'
# then train on it with stock LeRobot
lerobot-train --dataset.repo_id=me/aloha-uao-transfer-expert --policy.type=act --env.type=aloha_uao \
    --env.task=transfer_cube --policy.push_to_hub=false
```
"""

import sys
from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import parser

from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.envs.tasks import get_task
from lerobot_uao.export import DatasetArgs, ExportWriter, dataset_features, record_demonstrations
from lerobot_uao.metrics import CLEAN, PATCH
from lerobot_uao.patch import DEFAULT_RADIUS_M
from lerobot_uao.rollout import LocalBackend
from lerobot_uao.scripts.common import PatchArgs, exit_on_user_error
from lerobot_uao.scripts.export import (
    env_identity,
    finish,
    patch_columns,
    print_commit,
    print_summary,
    resolve_sphere_patch,
    run_info,
    run_with_shorthands,
)
from lerobot_uao.textures import SphereTexturesConfig
from lerobot_uao.victims import VictimConfig, make_victim

# The scene's defaults that differ from `AlohaUAOEnvConfig`'s. draccus rebuilds a LeRobot `EnvConfig` from
# its class defaults as soon as any `--env.*` flag is given (ignoring `default_factory`), so on the command
# line they are passed as flags ahead of the user's, which override them.
DEMO_ENV_FLAGS = ("--env.cameras=[top]", "--env.sphere=false")


def _demo_env() -> AlohaUAOEnvConfig:
    return AlohaUAOEnvConfig(cameras=["top"], sphere=False)


@dataclass
class RecordDemosConfig:
    """`lerobot-uao record-demos`."""

    # The scene (default: top camera, 480x640, faithful, 400 steps, no sphere; `--env.sphere=true` adds it).
    env: AlohaUAOEnvConfig = field(default_factory=_demo_env)
    dataset: DatasetArgs = field(default_factory=DatasetArgs)
    # The sphere's texture when `env.sphere=true` (default: mid-grey), the same in every episode.
    patch: PatchArgs = field(default_factory=PatchArgs)
    # A texture per episode, drawn from the seed: random_colour, random_texture or patches
    # (`--textures.paths=[...]`); puts the sphere in the scene. Unset: `patch` (or no sphere).
    textures: SphereTexturesConfig | None = None
    # Successful episodes to keep.
    n_episodes: int = 50
    # Seeds to try at most (default: 2 x n_episodes); the run stops short, with exit code 1, past it.
    max_attempts: int | None = None
    # First seed.
    seed: int = 0
    # Control steps the expert's plan spans (>= 100; default: `env.episode_length`, or 400 below 100).
    expert_plan_length: int | None = None
    # Sub-envs stepped (and episodes committed) together.
    batch_size: int = 1
    # Step the sub-envs in worker processes when batch_size > 1.
    use_async_envs: bool = False
    # Continue the lerobot-uao dataset at `dataset.root` after its last stored seed.
    resume: bool = False
    # Replace the LeRobot dataset at `dataset.root`.
    overwrite: bool = False


@parser.wrap()
def record_demos_main(cfg: RecordDemosConfig) -> int:
    """Entry point of `lerobot-uao record-demos`."""
    repo_id = cfg.dataset.check()
    root = cfg.dataset.resolved_root()
    if cfg.n_episodes < 1:
        raise ValueError(f"`n_episodes` must be >= 1, got {cfg.n_episodes}.")
    max_attempts = 2 * cfg.n_episodes if cfg.max_attempts is None else cfg.max_attempts
    if max_attempts < 1:
        raise ValueError(f"`max_attempts` must be >= 1, got {max_attempts}.")
    if cfg.batch_size < 1:
        raise ValueError(f"`batch_size` must be >= 1, got {cfg.batch_size}.")
    per_seed = _per_episode_textures(cfg)
    condition = PATCH if cfg.env.sphere else CLEAN
    resolved = None if per_seed is not None else resolve_sphere_patch(cfg, cfg.env.sphere)
    if resolved is not None:
        print(f"patch {resolved.describe()}")
        cfg.env.patch_path = str(resolved.local_dir)
    victim = make_victim(VictimConfig(name="expert", expert_plan_length=cfg.expert_plan_length), cfg.env)
    patch_cols = patch_columns(resolved, cfg.patch.path or cfg.env.patch_path)
    identity: dict[str, Any] = {
        **env_identity(cfg.env),
        "condition": condition,
        "seed": cfg.seed,
        "victim": victim.name,
        "expert_plan_length": cfg.expert_plan_length,
        "patch_content_hash": patch_cols["uao/patch_content_hash"],
        "textures": None if cfg.textures is None else cfg.textures.identity(),
    }
    metadata = {"uao/task": cfg.env.task, "uao/mode": cfg.env.mode, "uao/victim": victim.name, **patch_cols}
    writer = ExportWriter.open(
        repo_id,
        root,
        dataset_features(cfg.env),
        cfg.env.fps,
        "demos",
        identity,
        resume=cfg.resume,
        overwrite=cfg.overwrite,
        run_info=run_info("demos", cfg.env, cfg.seed, cfg.n_episodes),
    )
    backend = LocalBackend(cfg.env, n_envs=cfg.batch_size, use_async=cfg.use_async_envs)
    try:
        print(
            f"recording {cfg.n_episodes} successful expert episodes into {root} ({writer.total_episodes} there)"
        )
        summary = record_demonstrations(
            writer,
            victim,
            backend,
            condition,
            cfg.seed,
            cfg.n_episodes,
            max_attempts,
            get_task(cfg.env.task).description,
            metadata,
            batch_size=cfg.batch_size,
            on_commit=print_commit,
            **(per_seed or {}),
        )
        print_summary(repo_id, root, summary.added)
        if summary.total < cfg.n_episodes:
            print(
                f"error: only {summary.total} of {cfg.n_episodes} episodes succeeded in {summary.attempts} seeds "
                f"({cfg.seed}..{cfg.seed + summary.attempts - 1}); raise `--max_attempts` and rerun with "
                f"--resume=true.",
                file=sys.stderr,
            )
            return 1
        description = (
            f"lerobot-uao record-demos: {summary.total} successful scripted-expert episodes in `aloha_uao` "
            f"({cfg.env.task}, {cfg.env.mode}, cameras {list(cfg.env.cameras)}, "
            f"{cfg.env.observation_height}x{cfg.env.observation_width}), seeds from {cfg.seed}"
            + (
                "."
                if cfg.textures is None
                else f", the sphere with per-episode textures {cfg.textures.identity()}."
            )
        )
        finish(writer, cfg.dataset, ["lerobot-uao", "aloha", cfg.env.task, "demonstrations"], description)
    except KeyboardInterrupt:
        print(
            f"interrupted: {root} holds {writer.total_episodes} complete episodes; rerun with --resume=true "
            f"to continue.",
            file=sys.stderr,
        )
        return 130
    finally:
        backend.close()
        writer.close()
    return 0


def _per_episode_textures(cfg: RecordDemosConfig) -> dict[str, Any] | None:
    """With `cfg.textures`: put the sphere in the scene and return `record_demonstrations`' per-seed hooks.

    The scene's texture size becomes the textures'; a patch is shown at its own radius (`sphere_scale`
    over the env's), a generated texture at the env's (`env.radius_m`, default 3 cm).
    """
    textures = cfg.textures
    if textures is None:
        return None
    textures.check()
    if cfg.patch.path is not None or cfg.env.patch_path is not None:
        raise ValueError(
            "Pass the sphere's texture once: `--textures.type=...` (one per episode) or `--patch.path` "
            "(the same in every episode), not both."
        )
    cfg.env.sphere = True
    cfg.env.texture_hw = list(textures.texture_hw())
    base_radius_m = cfg.env.radius_m if cfg.env.radius_m is not None else DEFAULT_RADIUS_M
    print(f"textures {textures.type}: {textures.identity()}, drawn per episode from the seed")

    def reset_options(seed: int) -> dict[str, Any]:
        shown = textures.shown(seed)
        options: dict[str, Any] = {"texture": shown.texture}
        if shown.radius_m is not None:
            options["sphere_scale"] = shown.radius_m / base_radius_m
        return options

    return {"reset_options": reset_options, "seed_metadata": lambda seed: textures.shown(seed).columns()}


main = exit_on_user_error(lambda: run_with_shorthands(record_demos_main, defaults=DEMO_ENV_FLAGS))
