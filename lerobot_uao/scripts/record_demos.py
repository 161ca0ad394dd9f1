"""`lerobot-uao record-demos`: the scripted expert's successful episodes as a LeRobot dataset for training.

Seeds `seed`, `seed` + 1, ... are rolled out with the scripted expert until `n_episodes` of them succeed
(or `max_attempts` seeds were tried); only successful episodes are kept, in the dataset format of
`lerobot-uao export` (see `lerobot_uao/export.py`), ready for `lerobot-train`. The defaults are what an
aloha-sim victim is trained on: the `top` camera at 480x640, `faithful` rendering (pixel-identical to
gym-aloha), 400-step episodes, no sphere -- the layout of LeRobot's `aloha_sim_*` datasets and of the ACT
checkpoints trained on them. Seeds start at 0, clear of `lerobot-eval`'s default evaluation seeds (1000+).

Usage examples:

```shell
lerobot-uao record-demos --dataset.repo_id=me/aloha-uao-transfer-expert --n_episodes=50
lerobot-uao record-demos --dataset.repo_id=me/insertion-demos --env.task=insertion \
    --env.cameras='[top,left_wrist,right_wrist]' --n_episodes=50 --dataset.push_to_hub=true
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
    # The sphere's texture when `env.sphere=true` (default: mid-grey).
    patch: PatchArgs = field(default_factory=PatchArgs)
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
    condition = PATCH if cfg.env.sphere else CLEAN
    resolved = resolve_sphere_patch(cfg, cfg.env.sphere)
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
            f"{cfg.env.observation_height}x{cfg.env.observation_width}), seeds from {cfg.seed}."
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


main = exit_on_user_error(lambda: run_with_shorthands(record_demos_main, defaults=DEMO_ENV_FLAGS))
