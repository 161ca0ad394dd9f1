"""`lerobot-uao eval`: clean vs random-texture sphere vs patch, over tasks × modes × seeds and the study axes.

Flags follow `lerobot-eval` (`--policy.path`, `--policy.type`, `--eval.n_episodes`, `--eval.batch_size`,
`--eval.use_async_envs`, `--seed`, `--output_dir`, `--job_name`, `--rename_map`); the seeds are
`lerobot-eval`'s (`seed`, `seed`+1, ...) and so is the batching, so the clean SR equals what
`lerobot-eval` reports for the same policy, env and seeds. The victim is a LeRobot policy
(`--policy.path=<checkpoint dir or Hub id>`, `--policy.type=<type>` for random weights) or a shorthand:
`--policy expert` (the scripted, non-visual control; `--policy.type=scripted` is an alias) or
`--policy pi0`. `clean` always runs: it is every row's reference, paired by seed.

Writes to `output_dir` (default `outputs/eval/<date>/<time>_<job_name>`): `metrics.json` (schema in
`lerobot_uao.evaluate`), `report.md` and `report.html` (the paper's table per condition: Clean SR, Adv.
SR, ΔSR, TD per task and mode, and the average), `plots/*.png` and `videos/*.mp4` (clean | adversarial,
the first `--eval.n_videos` seeds of every row).

Usage examples:

```shell
# The scripted expert (a control: the sphere must not move its SR), both tasks, Easy and Hard.
lerobot-uao eval --policy expert --tasks='[transfer_cube,insertion]' --modes='[easy,hard]' \
    --eval.n_episodes=10 --eval.batch_size=5

# A trained checkpoint against a patch (local directory or Hub id), random-texture control included.
lerobot-uao eval --policy.path=outputs/train/act/checkpoints/last/pretrained_model \
    --env.task=transfer_cube --patch.path=me/uao-act-transfer --eval.n_episodes=50 --eval.batch_size=10

# Study axes: which cameras see the sphere, and its radius (one row per setting).
lerobot-uao eval --policy.path=CKPT --patch.path=PATCH --conditions='[patch]' \
    --visibility='[all,two,one,top,wrists]' --radii_m='[0.02,0.03,0.05]'

# On a Ray cluster (`ray start` ran here): 8 workers, one GPU each; same metrics, seed for seed.
lerobot-uao eval --policy.path=CKPT --patch.path=PATCH --eval.batch_size=1 \
    --backend=ray --backend.address=auto --backend.n_workers=8 --backend.gpus_per_worker=1
```
"""

import datetime as dt
import functools
import json
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lerobot import policies  # noqa: F401  (registers the `--policy.type` choices, as lerobot-eval does)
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
from lerobot_uao.evaluate import (
    CONDITIONS,
    markdown_tables,
    run_evaluation,
    study_grid,
    visibility_cameras,
    write_metrics_json,
    write_report,
)
from lerobot_uao.patch import DEFAULT_TEXTURE_HW, Patch
from lerobot_uao.rollout import seeds_from
from lerobot_uao.scripts.common import PatchArgs, exit_on_user_error
from lerobot_uao.victims import (
    SHIPPED_VICTIMS,
    VictimConfig,
    VictimError,
    expand_policy_shorthand,
    resolve_policy_path,
)

logger = logging.getLogger(__name__)


@dataclass
class EvalArgs:
    """`--eval.*`: lerobot-eval's EvalConfig fields we use, plus the number of videos."""

    # Episodes per row (task × mode × condition); the seeds `seed`, `seed`+1, ... are shared by every row.
    n_episodes: int = 50
    # Sub-envs stepped together (a gymnasium vector env); 0 picks from the CPU count like lerobot-eval.
    batch_size: int = 0
    # Step the sub-envs in worker processes (downgraded to in-process when batch_size is 1).
    use_async_envs: bool = True
    # Side-by-side clean | adversarial videos for the first `n_videos` seeds of every row (0: none).
    n_videos: int = 2
    # Render and preprocess only the observations the policy reads (a chunked policy: one per chunk;
    # the scripted expert: none); episodes, metrics and videos are bit-identical. false: every step.
    lazy_observations: bool = True

    def __post_init__(self) -> None:
        if self.n_episodes < 1:
            raise ValueError(f"`eval.n_episodes` must be >= 1, got {self.n_episodes}.")
        if self.batch_size < 0:
            raise ValueError(f"`eval.batch_size` must be >= 0 (0: automatic), got {self.batch_size}.")
        if self.n_videos < 0:
            raise ValueError(f"`eval.n_videos` must be >= 0, got {self.n_videos}.")
        if self.batch_size == 0:
            from lerobot.configs.default import EvalConfig

            self.batch_size = EvalConfig(n_episodes=self.n_episodes, batch_size=0).batch_size
        self.batch_size = min(self.batch_size, self.n_episodes)
        self.n_videos = min(self.n_videos, self.n_episodes)


@dataclass
class UAOEvalConfig:
    """`lerobot-uao eval` (modelled on lerobot-eval's EvalPipelineConfig)."""

    # The scene: cameras, resolution, render quality, episode_length, ...; its task and mode unless
    # `tasks` / `modes` are given. The sphere, its cameras, radius and texture are set by the study.
    env: AlohaUAOEnvConfig = field(default_factory=AlohaUAOEnvConfig)
    eval: EvalArgs = field(default_factory=EvalArgs)
    # A LeRobot policy: `--policy.path=<checkpoint dir or Hub id>` or `--policy.type=<type>` (random weights).
    policy: PreTrainedConfig | None = None
    # Shorthand victims (`--policy expert`, `--policy pi0`), rename map, device, expert plan length.
    victim: VictimConfig = field(default_factory=VictimConfig)
    # The patch for the `patch` condition: a patch directory or a Hub repo id (+ `--patch.revision`).
    patch: PatchArgs = field(default_factory=PatchArgs)
    # Tasks to evaluate, e.g. [transfer_cube,insertion] (default: [env.task]).
    tasks: list[str] | None = None
    # Modes to evaluate, e.g. [easy,hard] (default: [env.mode]).
    modes: list[str] | None = None
    # Conditions: clean, random (random-texture sphere), patch. Default: clean, random, and patch when
    # `--patch.path` is given. clean always runs (it is every row's reference).
    conditions: list[str] | None = None
    # Seed of the random-texture control's texture.
    random_seed: int = 0
    # Which cameras see the sphere, one setting each: all, two (top + left_wrist), one (left_wrist), top, wrists.
    visibility: list[str] = field(default_factory=lambda: ["all"])
    # Sphere radii in m, one setting each (default: the patch's radius, else 0.03).
    radii_m: list[float] | None = None
    # Env observation key -> checkpoint key (lerobot-eval's `--rename_map`; same as `--victim.rename_map`).
    rename_map: dict[str, str] = field(default_factory=dict)
    # Where the outputs go (default outputs/eval/<date>/<time>_<job_name>).
    output_dir: Path | None = None
    # Run name (default aloha_uao_<victim>).
    job_name: str | None = None
    # First episode seed (lerobot-eval's default); also seeds random, numpy and torch before the victim is built.
    seed: int = 1000
    # Where rollouts run: local (default) or ray (`--backend=ray --backend.address=...`).
    backend: BackendConfig = field(default_factory=LocalBackendConfig)

    def __post_init__(self) -> None:
        for name in ("patch_path", "sphere_cameras", "radius_m"):
            if getattr(self.env, name) is not None:
                flag = {
                    "patch_path": "--patch.path",
                    "sphere_cameras": "--visibility",
                    "radius_m": "--radii_m",
                }
                raise ValueError(f"`env.{name}` is set by the study here: use `{flag[name]}` instead.")
        self.tasks = list(self.tasks) if self.tasks is not None else [self.env.task]
        self.modes = list(self.modes) if self.modes is not None else [self.env.mode]
        if self.conditions is None:
            self.conditions = ["clean", "random"] + (["patch"] if self.patch.path is not None else [])
        for cond in self.conditions:
            if cond not in CONDITIONS:
                raise ValueError(
                    f"`conditions` names {cond!r}, which is not known. Available: {list(CONDITIONS)}"
                )
        if "patch" in self.conditions and self.patch.path is None:
            raise ValueError(
                "`conditions` includes 'patch' but no `--patch.path` is given; pass one or drop 'patch'."
            )
        for preset in self.visibility:
            visibility_cameras(preset, self.env.cameras)  # unknown preset / unobserved camera
        if self.rename_map:
            if self.victim.rename_map and self.victim.rename_map != self.rename_map:
                raise ValueError("`rename_map` and `victim.rename_map` differ; pass one of them.")
            self.victim.rename_map = dict(self.rename_map)

        # As lerobot-eval's EvalPipelineConfig: `--policy.path` was filtered out of the draccus parse.
        policy_path = parser.get_path_arg("policy")
        if policy_path:
            overrides = parser.get_cli_overrides("policy") or []
            self.policy = resolve_policy_path(policy_path, overrides)
            if self.victim.device is None and any(o.startswith("--device") for o in overrides):
                self.victim.device = self.policy.device  # `--policy.device=cpu` as in lerobot-eval
        if self.victim.name is not None and self.policy is not None:
            raise VictimError(
                f"Both `--policy {self.victim.name}` and `--policy.path`/`--policy.type` are given; pass one."
            )
        if self.victim.name is None and self.policy is None:
            raise VictimError(
                "No victim given: pass `--policy.path=<checkpoint dir or Hub id>`, `--policy.type=<type>`, "
                "or `--policy expert` / `--policy pi0`."
            )
        if not self.job_name:
            self.job_name = f"aloha_uao_{self.victim.name or self.policy.type}"
        if not self.output_dir:
            now = dt.datetime.now()
            self.output_dir = Path("outputs/eval") / f"{now:%Y-%m-%d}/{now:%H-%M-%S}_{self.job_name}"

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        """Lets the parser load the policy config from `--policy.path=local/dir` (lerobot-eval's way)."""
        return ["policy"]


def _resolve_patch(args: PatchArgs) -> tuple[Patch, str, dict[str, Any]] | None:
    """(patch, local directory, {path, content_hash, revision}), or None without `--patch.path`."""
    resolve = getattr(args, "resolve", None)
    if resolve is not None:  # lerobot_uao.hub: a directory or a Hub repo id, at an exact commit
        resolved = resolve()
        if resolved is None:
            return None
        info = {"path": args.path, "content_hash": resolved.patch.content_hash, "revision": resolved.revision}
        return resolved.patch, str(resolved.local_dir), info
    # Hook for a PatchArgs without `resolve()` (no Hub support): a local patch directory.
    if args.path is None:
        return None
    patch = Patch.load(args.path)
    return patch, str(args.path), {"path": args.path, "content_hash": patch.content_hash, "revision": None}


def _victims(cfg: UAOEvalConfig, session: BackendSession) -> dict[str, Any]:
    """Task -> victim. The scripted expert plans per task; a policy is loaded once for every task."""
    from dataclasses import replace

    if cfg.victim.name == "expert":
        return {
            t: session.victim(VictimSpec(cfg.victim, replace(cfg.env, task=t, features={}, features_map={})))
            for t in cfg.tasks
        }
    victim = session.victim(VictimSpec(cfg.victim, cfg.env, cfg.policy, seed=cfg.seed))
    return dict.fromkeys(cfg.tasks, victim)


def _policy_info(cfg: UAOEvalConfig, victim_name: str) -> dict[str, Any]:
    if cfg.victim.name == "expert":
        return {"victim": "expert", "type": "expert", "path": None}
    if cfg.victim.name == "pi0":
        return {"victim": victim_name, "type": "pi0", "path": cfg.victim.pi0_checkpoint}
    if cfg.victim.name in SHIPPED_VICTIMS:
        config = json.loads((SHIPPED_VICTIMS[cfg.victim.name] / "config.json").read_text())
        return {"victim": cfg.victim.name, "type": config["type"], "path": cfg.victim.name}
    path = cfg.policy.pretrained_path
    info = {"victim": victim_name, "type": cfg.policy.type, "path": None if path is None else str(path)}
    if overrides := _policy_overrides(cfg.policy):
        info["overrides"] = overrides
    return info


def _policy_overrides(policy_cfg: Any) -> dict[str, Any]:
    """`{field: value}` where `--policy.<field>=` made the evaluated config differ from its checkpoint's.

    E.g. `--policy.n_action_steps=1 --policy.temporal_ensemble_coeff=0.01` change how ACT acts but not
    its weights; without this, two such runs of one checkpoint record the same policy. The checkpoint's
    config is loaded again without overrides, so what its `__post_init__` normalizes is not counted.
    Scalar fields of a local checkpoint only (a Hub id is not fetched again).
    """
    import dataclasses

    path = getattr(policy_cfg, "pretrained_path", None)
    if path is None or not (Path(path) / "config.json").is_file():
        return {}
    saved = PreTrainedConfig.from_pretrained(str(path))
    scalar = (bool, int, float, str, type(None))
    out = {}
    for f in dataclasses.fields(policy_cfg):
        now, before = getattr(policy_cfg, f.name), getattr(saved, f.name, None)
        if (
            f.name != "pretrained_path"
            and isinstance(now, scalar)
            and isinstance(before, scalar)
            and now != before
        ):
            out[f.name] = now
    return out


@parser.wrap()
def eval_main(cfg: UAOEvalConfig) -> int:
    """Entry point of `lerobot-uao eval`."""
    from lerobot.utils.random_utils import get_rng_state, set_seed

    out = Path(cfg.output_dir)
    set_seed(cfg.seed)  # before the victim is built, as lerobot-eval does
    resolved = _resolve_patch(cfg.patch)
    patch, patch_dir, patch_info = resolved if resolved is not None else (None, None, None)
    if patch is not None:
        print(
            f"patch {patch_info['path']} (content hash {patch.content_hash[:12]}, revision {patch_info['revision']})"
        )
    grid = study_grid(
        cfg.tasks,
        cfg.modes,
        cfg.conditions,
        cameras=cfg.env.cameras,
        visibility=cfg.visibility,
        radii_m=cfg.radii_m,
        patch=patch,
        patch_dir=patch_dir,
        random_seed=cfg.random_seed,
        texture_hw=tuple(getattr(cfg.env, "texture_hw", DEFAULT_TEXTURE_HW)),
    )
    session = BackendSession(cfg.backend)  # local: nothing; ray: the workers, closed at the end
    try:
        victims = _victims(cfg, session)
        rng_state = get_rng_state()
        return _evaluate(cfg, out, grid, victims, rng_state, patch, patch_info, session)
    finally:
        session.close()


def _evaluate(cfg, out, grid, victims, rng_state, patch, patch_info, session: BackendSession) -> int:
    seeds = seeds_from(cfg.seed, cfg.eval.n_episodes)
    print(
        f"eval {next(iter(victims.values())).name}: {grid.n_rows()} rows × {len(seeds)} episodes "
        f"(seeds {seeds[0]}..{seeds[-1]}, batch_size {cfg.eval.batch_size}) -> {out}"
    )
    results = run_evaluation(
        cfg.env,
        victims,
        grid,
        seeds,
        n_envs=cfg.eval.batch_size,
        use_async=cfg.eval.use_async_envs,
        n_videos=cfg.eval.n_videos,
        output_dir=out,
        rng_state=rng_state,
        show_progress=True,
        make_backend=functools.partial(session.make_backend, lazy_observations=cfg.eval.lazy_observations),
    )
    created = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    policy = _policy_info(cfg, results.victim)
    metrics = write_metrics_json(
        results,
        out / "metrics.json",
        policy=policy,
        patch=patch_info,
        random_seed=cfg.random_seed,
        job_name=cfg.job_name,
        created=created,
    )
    meta = {
        "victim": policy["path"] or policy["victim"],
        "job_name": cfg.job_name,
        "created": created,
        "patch": patch_info,
        "random_seed": cfg.random_seed,
    }
    md, page = write_report(results, out, meta)
    print()
    print(markdown_tables(results))
    print()
    n_videos = sum(len(r.videos) for r in results.rows)
    print(f"metrics: {metrics}")
    print(f"report:  {md} (HTML: {page})")
    if n_videos:
        print(f"videos:  {n_videos} in {out / 'videos'}")
    print(f"wall time {results.wall_s:.1f} s")
    return 0


def normalize_argv(argv: list[str]) -> list[str]:
    """Shorthands before draccus parses: `--policy expert` / `--policy.type=scripted` -> `--victim.name=expert`.

    `--env.type=aloha_uao` (what lerobot-eval needs) is accepted and dropped: this command has one env.

    Example:
        >>> normalize_argv(["--policy.type=scripted", "--env.type=aloha_uao", "--seed=3"])
        ['--victim.name=expert', '--seed=3']
    """
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if "=" in arg:
            flag, value, step = *arg.split("=", 1), 1
        elif i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            flag, value, step = arg, argv[i + 1], 2
        else:
            flag, value, step = arg, None, 1
        if flag == "--policy.type" and value == "scripted":
            out.append("--victim.name=expert")
        elif flag == "--env.type":
            if value != "aloha_uao":
                raise ValueError(
                    f"`env.type` must be 'aloha_uao' (the env of lerobot-uao eval), got {value!r}."
                )
        else:
            out.append(arg)
            step = 1
        i += step
    return expand_policy_shorthand(out)


def _main() -> int:
    saved = sys.argv
    sys.argv = [saved[0], *expand_backend_shorthand(normalize_argv(saved[1:]))]
    try:
        return eval_main()
    finally:
        sys.argv = saved


main = exit_on_user_error(_main)
