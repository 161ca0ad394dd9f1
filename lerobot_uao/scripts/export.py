"""`lerobot-uao export`: roll a victim out clean and/or with the UAO and write a LeRobot v3.0 dataset.

Every episode is stored with LeRobot's own `LeRobotDataset` (one video stream per camera, state, action,
reward/success/done, the sphere's position and visibility) plus per-episode metadata (condition, seed,
success, TD of the seed's pair, patch id / content hash / Hub revision, mode, victim) as `uao/...` columns
of `meta/episodes`. With `--condition=both` (default) the clean and the `patch` episode of each seed
are adjacent. Episodes are committed batch by batch: a killed export keeps every committed episode
readable and `--resume=true` continues with the seeds still missing. See `lerobot_uao/export.py`.

Usage examples:

```shell
lerobot-uao export --policy.path=outputs/train/act/checkpoints/last/pretrained_model \
    --env.task=transfer_cube --env.cameras='[top]' --patch.path=outputs/attack/patch \
    --dataset.repo_id=me/uao-act-transfer --eval.n_episodes=50
lerobot-uao export --policy expert --condition=clean --env.episode_length=400 \
    --dataset.repo_id=me/expert-clean --dataset.root=outputs/datasets/expert --eval.n_episodes=5
# continue a killed export (same flags), then publish it the LeRobot way
lerobot-uao export ... --resume=true --dataset.push_to_hub=true
# roll out on a Ray cluster (`ray start` ran here); the dataset is the same, episode for episode
lerobot-uao export ... --backend=ray --backend.address=auto --backend.n_workers=8
```

Load the result with LeRobot: `LeRobotDataset("me/uao-act-transfer", root=...)`, or
`lerobot_uao.export.load_dataset`, which picks a video backend that works here.
"""

import datetime as dt
import logging
import math
import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from lerobot import policies  # noqa: F401  (registers the policy types --policy.type/.path name)
from lerobot.configs import parser
from lerobot.configs.policies import PreTrainedConfig

from lerobot_uao.backends import (
    BackendConfig,
    BackendSession,
    LocalBackendConfig,
    VictimSpec,
    expand_backend_shorthand,
)
from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.envs.tasks import get_task
from lerobot_uao.export import (
    DatasetArgs,
    DatasetWriteError,
    EpisodeRecord,
    ExportWriter,
    dataset_features,
    export_rollouts,
    push_dataset,
    read_episodes,
)
from lerobot_uao.hub import ResolvedPatch
from lerobot_uao.metrics import (
    CLEAN,
    LEGACY_CONDITIONS,
    PATCH,
    canonical_condition,
    success_rate,
    wilson_interval,
)
from lerobot_uao.rollout import seeds_from
from lerobot_uao.scripts.common import PatchArgs, exit_on_user_error
from lerobot_uao.victims import VictimConfig, expand_policy_shorthand, resolve_policy_path

CHOICES = (CLEAN, PATCH, "both")
# Settings of the env that change what an episode is; a --resume must keep them.
ENV_IDENTITY_FIELDS = (
    "task",
    "mode",
    "cameras",
    "observation_height",
    "observation_width",
    "render_quality",
    "episode_length",
    "fps",
    "obs_type",
    "sphere_cameras",
    "radius_m",
    "sphere_pos_m",
    "min_visible_cameras",
    "placement_cameras",
)


@dataclass
class RolloutArgs:
    """How many episodes and how they are stepped (`--eval.*`, as in `lerobot-eval`)."""

    # Seeds per condition: `seed`, `seed` + 1, ... (lerobot-eval's seeds).
    n_episodes: int = 10
    # Sub-envs stepped together; a batch's episodes are also committed together (a kill loses at most
    # the batch in flight; its frames stream to disk, batch_size x conditions episodes until the commit).
    batch_size: int = 1
    # Step the sub-envs in worker processes when batch_size > 1.
    use_async_envs: bool = False
    # Preprocess only the observations the policy reads (every frame is still rendered and stored);
    # the dataset is bit-identical. false: every step through the policy's preprocessing.
    lazy_observations: bool = True


@dataclass
class ExportConfig:
    """`lerobot-uao export`."""

    env: AlohaUAOEnvConfig = field(default_factory=AlohaUAOEnvConfig)
    dataset: DatasetArgs = field(default_factory=DatasetArgs)
    eval: RolloutArgs = field(default_factory=RolloutArgs)
    # The victim: `--policy.path=<checkpoint dir or Hub id>`, `--policy.type=<type>` (random weights), or the
    # shorthands `--policy pi0` / `--policy expert` (which set `victim.name`).
    policy: PreTrainedConfig | None = None
    victim: VictimConfig = field(default_factory=VictimConfig)
    # The sphere's texture in the `patch` condition (default: mid-grey).
    patch: PatchArgs = field(default_factory=PatchArgs)
    # clean (no sphere), patch (the sphere with `patch`; `adversarial` is its old name), or both on the
    # same seeds, paired.
    condition: str = "both"
    # First seed (lerobot-eval's default).
    seed: int = 1000
    # Continue the lerobot-uao dataset at `dataset.root`: seeds already stored are skipped.
    resume: bool = False
    # Replace the LeRobot dataset at `dataset.root`.
    overwrite: bool = False
    # Where rollouts run: local (default) or ray (`--backend=ray --backend.address=...`). On ray, each
    # batch of `eval.batch_size` seeds runs as one-episode work items spread over the workers.
    backend: BackendConfig = field(default_factory=LocalBackendConfig)

    def __post_init__(self):
        if self.condition == "adversarial":  # the name before the conditions were unified
            self.condition = LEGACY_CONDITIONS[self.condition]
        if self.condition not in CHOICES:
            raise ValueError(f"`condition` must be one of {list(CHOICES)}, got {self.condition!r}.")
        if path := parser.get_path_arg("policy"):
            self.policy = resolve_policy_path(path, parser.get_cli_overrides("policy"))

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        """Lets the parser load the policy config from `--policy.path=...` (as `lerobot-eval` does)."""
        return ["policy"]

    @property
    def conditions(self) -> list[str]:
        """The conditions run, in storage order."""
        return [CLEAN, PATCH] if self.condition == "both" else [self.condition]


def env_identity(env: AlohaUAOEnvConfig) -> dict[str, Any]:
    """The env settings recorded in the dataset's manifest and checked on `--resume`."""
    return {f"env.{name}": getattr(env, name) for name in ENV_IDENTITY_FIELDS}


def condition_envs(env: AlohaUAOEnvConfig, conditions: list[str], patch_dir: str | None) -> dict[str, Any]:
    """One env config per condition: clean has no sphere; patch has it, with the patch."""
    envs = {}
    for condition in conditions:
        cfg = AlohaUAOEnvConfig(**{**_env_kwargs(env), "sphere": condition == PATCH})
        cfg.patch_path = patch_dir if condition == PATCH else None
        envs[condition] = cfg
    return envs


def _env_kwargs(env: AlohaUAOEnvConfig) -> dict[str, Any]:
    skip = {"features", "features_map"}
    return {k: v for k, v in asdict(env).items() if k not in skip}


def resolve_sphere_patch(cfg: Any, needs_sphere: bool) -> ResolvedPatch | None:
    """The sphere's patch from `cfg.patch.path` (or `cfg.env.patch_path`); None: mid-grey, or no sphere."""
    if cfg.patch.path is not None and cfg.env.patch_path is not None:
        raise ValueError("Pass the sphere's texture once: `--patch.path` or `--env.patch_path`, not both.")
    if not needs_sphere:
        given = cfg.patch.path or cfg.env.patch_path
        if given is not None:
            raise ValueError(
                f"`patch.path` {given!r} has no effect without the sphere (condition clean); drop it, or "
                f"record with the sphere."
            )
        return None
    if cfg.env.patch_path is not None:
        return PatchArgs(path=cfg.env.patch_path).resolve()
    return cfg.patch.resolve()


def patch_columns(resolved: ResolvedPatch | None, given: str | None) -> dict[str, str]:
    """The `uao/patch_*` values of an episode with the sphere."""
    if resolved is None:
        return {"uao/patch_id": "", "uao/patch_content_hash": "", "uao/patch_revision": ""}
    return {
        "uao/patch_id": resolved.repo_id if resolved.source == "hub" else str(given),
        "uao/patch_content_hash": resolved.patch.content_hash,
        "uao/patch_revision": resolved.revision or "",
    }


def run_info(kind: str, env: AlohaUAOEnvConfig, seed: int, n_episodes: int) -> dict[str, Any]:
    """The manifest's record of one run (CleanRL-style run name, command line, request)."""
    now = dt.datetime.now(dt.UTC)
    return {
        "run_name": f"{env.task}__{kind}__{seed}__{int(now.timestamp())}",
        "started_utc": now.isoformat(timespec="seconds"),
        "argv": list(sys.argv),
        "n_episodes": n_episodes,
    }


def print_commit(indices: list[int], records: list[EpisodeRecord]) -> None:
    """One line per committed batch."""
    by_seed: dict[int, list[str]] = {}
    for r in records:
        meta = r.metadata
        by_seed.setdefault(meta["uao/seed"], []).append(
            f"{meta['uao/condition']} {'success' if meta['uao/success'] else 'failure'} ({r.result.n_steps} steps)"
        )
    td = [r.metadata["uao/td"] for r in records if not math.isnan(r.metadata["uao/td"])]
    seeds = "; ".join(f"seed {s}: {', '.join(parts)}" for s, parts in by_seed.items())
    span = f"episode {indices[0]}" if len(indices) == 1 else f"episodes {indices[0]}-{indices[-1]}"
    print(f"{span} saved. {seeds}" + (f"; TD {sum(td) / len(td):.3f}" if td else ""), flush=True)


def print_summary(repo_id: str, root: Path, added: int, skipped: int | None = None) -> None:
    """Success rates per condition and mean TD of the whole dataset (`skipped`: seeds already stored)."""
    rows = read_episodes(root)
    already = "" if skipped is None else f", {skipped} seeds already there"
    print(f"dataset {repo_id} at {root}: {len(rows)} episodes (+{added} this run{already})")
    for condition in (CLEAN, PATCH):
        succ = [r["uao/success"] for r in rows if canonical_condition(r["uao/condition"]) == condition]
        if succ:
            lo, hi = wilson_interval(sum(succ), len(succ))
            print(
                f"  {condition:<12} success {success_rate(succ):.0%} [{lo:.0%}, {hi:.0%}] over {len(succ)} seeds"
            )
    tds = [
        r["uao/td"]
        for r in rows
        if canonical_condition(r["uao/condition"]) == PATCH and not math.isnan(r["uao/td"])
    ]
    if tds:
        print(f"  TD mean {sum(tds) / len(tds):.3f} over {len(tds)} pairs")
    print(f'load it: LeRobotDataset("{repo_id}", root="{root}")')


def finish(writer: ExportWriter, cfg_dataset: DatasetArgs, tags: list[str], description: str) -> None:
    """Push the dataset when asked."""
    if cfg_dataset.push_to_hub:
        print(f"pushing {writer.root} to the Hub as {writer.repo_id} ...", flush=True)
        push_dataset(
            writer.repo_id,
            writer.root,
            private=cfg_dataset.private,
            tags=[*tags, *(cfg_dataset.tags or [])],
            description=description,
        )
        print(f"pushed: https://huggingface.co/datasets/{writer.repo_id}")


@parser.wrap()
def export_main(cfg: ExportConfig) -> int:
    """Entry point of `lerobot-uao export`."""
    with BackendSession(cfg.backend) as session:  # local: nothing; ray: the workers
        return _export(cfg, session)


def _export(cfg: ExportConfig, session: BackendSession) -> int:
    repo_id = cfg.dataset.check()
    root = cfg.dataset.resolved_root()
    if cfg.eval.n_episodes < 1:
        raise ValueError(f"`eval.n_episodes` must be >= 1, got {cfg.eval.n_episodes}.")
    if cfg.eval.batch_size < 1:
        raise ValueError(f"`eval.batch_size` must be >= 1, got {cfg.eval.batch_size}.")
    conditions = cfg.conditions
    resolved = resolve_sphere_patch(cfg, PATCH in conditions)
    if resolved is not None:
        print(f"patch {resolved.describe()}")
    envs = condition_envs(cfg.env, conditions, None if resolved is None else str(resolved.local_dir))
    victim = session.victim(VictimSpec(cfg.victim, next(iter(envs.values())), cfg.policy, seed=cfg.seed))
    patch_cols = patch_columns(resolved, cfg.patch.path or cfg.env.patch_path)
    identity = {
        **env_identity(cfg.env),
        "condition": cfg.condition,
        "seed": cfg.seed,
        "victim": victim.name,
        "patch_content_hash": patch_cols["uao/patch_content_hash"] if PATCH in conditions else "",
    }
    features = dataset_features(cfg.env)
    seeds = seeds_from(cfg.seed, cfg.eval.n_episodes)
    description = (
        f"lerobot-uao export: victim `{victim.name}` in `aloha_uao` ({cfg.env.task}, {cfg.env.mode}), "
        f"conditions {conditions}, seeds {seeds[0]}..{seeds[-1]}. Per-episode metadata: the `uao/...` "
        f"columns of meta/episodes; provenance: meta/uao.json."
    )

    def metadata(condition: str) -> dict[str, Any]:
        blank = patch_columns(None, None)
        return {
            "uao/task": cfg.env.task,
            "uao/mode": cfg.env.mode,
            "uao/victim": victim.name,
            **(patch_cols if condition == PATCH else blank),
        }

    writer = ExportWriter.open(
        repo_id,
        root,
        features,
        cfg.env.fps,
        "export",
        identity,
        resume=cfg.resume,
        overwrite=cfg.overwrite,
        run_info=run_info("export", cfg.env, cfg.seed, cfg.eval.n_episodes),
    )
    n_envs = min(cfg.eval.batch_size, cfg.eval.n_episodes) if session.workers is None else 1
    backends = {
        c: session.make_backend(
            e, n_envs, cfg.eval.use_async_envs, lazy_observations=cfg.eval.lazy_observations
        )
        for c, e in envs.items()
    }
    try:
        print(
            f"exporting {conditions} x {len(seeds)} seeds into {root} ({writer.total_episodes} episodes there)"
        )
        summary = export_rollouts(
            writer,
            victim,
            backends,
            seeds,
            get_task(cfg.env.task).description,
            metadata,
            batch_size=cfg.eval.batch_size,
            on_commit=print_commit,
        )
        print_summary(repo_id, root, summary.added, len(summary.skipped_seeds))
        finish(writer, cfg.dataset, ["lerobot-uao", "aloha", cfg.env.task, *conditions], description)
    except KeyboardInterrupt:
        print(
            f"interrupted: {root} holds {writer.total_episodes} complete episodes; rerun with --resume=true "
            f"to continue.",
            file=sys.stderr,
        )
        return 130
    finally:
        for backend in backends.values():
            backend.close()
        writer.close()
    return 0


def run_with_shorthands(entry, defaults: tuple[str, ...] = ()) -> int:
    """Run `entry` (a `@parser.wrap()` main) on the command line; report write errors in one line.

    `--policy pi0|expert` is expanded; `defaults` are flags put before the user's (the last one wins).
    """
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 (LeRobot's video encoder) logs every stream at info level
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    saved = sys.argv
    sys.argv = [saved[0], *defaults, *expand_backend_shorthand(expand_policy_shorthand(saved[1:]))]
    try:
        return int(entry() or 0)
    except DatasetWriteError as err:
        logging.debug("write error", exc_info=True)
        print(f"error: {err}", file=sys.stderr)
        return 1
    finally:
        sys.argv = saved


main = exit_on_user_error(lambda: run_with_shorthands(export_main))
