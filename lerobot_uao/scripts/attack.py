"""Optimize a Universal Adversarial Object texture against LeRobot policies (the paper's Algorithm 1).

Usage examples:

```shell
# Pi0 (the configurable default checkpoint), 500 SPSA iterations, the paper's settings.
lerobot-uao attack --policy pi0 --env.task=transfer_cube --attack.iterations=500 --output_dir=outputs/attack/pi0

# The sphere's colour by CMA-ES (`cmaes` library) instead of SPSA; or SPSA with Adam over 27
# spherical-harmonic coefficients of the 128x128 texture.
lerobot-uao attack --policy act-aloha-uao --attack.texture_hw=[1,1] --attack.optimizer.type=cmaes \
    --attack.optimizer.population_size=4 --attack.iterations=15
lerobot-uao attack --policy act-aloha-uao --attack.parameterization.type=sh --attack.parameterization.degree=2 \
    --attack.optimizer.type=spsa --attack.optimizer.update_rule=adam --attack.optimizer.lr=0.05

# White-box: gradient steps through the differentiable sphere and the policy (observations re-collected
# under the patch every 5 steps); the held-out checks are rollouts in MuJoCo's render, as always.
lerobot-uao attack --policy act-aloha-uao --attack.optimizer.type=whitebox --attack.iterations=60 \
    --attack.optimizer.lr=0.01 --attack.optimizer.collect_every=5 --attack.optimizer.collect_episodes=8

# A saved LeRobot checkpoint; several tasks and modes give one universal patch.
lerobot-uao attack --policy.path=outputs/train/act/checkpoints/last/pretrained_model \
    --tasks='[transfer_cube,insertion]' --modes='[easy,hard]' --env.cameras='[top]' \
    --attack.weights.traj=0.3 --attack.weights.alpha=1.0 --attack.query.seeds_per_query=4

# Coarse to fine: start a 128x128 texture from a 1x1 run's patch (each texel of it becomes a block).
lerobot-uao attack --policy act-aloha-uao --attack.texture_hw=[128,128] \
    --attack.init_patch=outputs/attack/colour/patch --output_dir=outputs/attack/fine

# Continue a run that was interrupted (same flags; `iterations` may grow).
lerobot-uao attack --policy.path=... --output_dir=outputs/attack/act --resume=true

# From a config file, as LeRobot allows.
lerobot-uao attack --config_path=configs/attack_act.json

# On a Ray cluster (`ray start` ran here; see examples/ray_cluster.md): same log and patch as locally.
lerobot-uao attack --policy pi0 --backend=ray --backend.address=auto --backend.n_workers=8 \
    --backend.gpus_per_worker=1 --output_dir=outputs/attack/pi0
```

The output directory holds `patch/` (Hub-ready: `lerobot-uao push OUTPUT_DIR/patch USER/NAME`),
`log.jsonl` (one line per iteration: every loss term of every query, the optimizer's own fields —
SPSA: ‖ĝ‖, c, η; CMA-ES: σ —, elapsed time, and the held-out evaluations with their intervals),
`checkpoints/`, `attack_config.json` and `loss_curve.png`.

Flags of the optimizer are its config's fields (`--attack.optimizer.<field>`, listed by `--help`), so
they cannot drift from it. Spellings from before the optimizer seam still work, with a note:
`--attack.c0=` (and `c_decay`, `c_min`, `lr`, `n_directions`, `init_scale`, `max_delta`,
`adam_beta1`, `adam_beta2`, `adam_eps`) become `--attack.optimizer.<field>=`, and
`--attack.optimizer=sgd|adam` becomes `--attack.optimizer.update_rule=`; `--attack.optimizer=cmaes`
is `--attack.optimizer.type=cmaes`.
"""

import datetime as dt
import json
import sys
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from lerobot.configs import parser
from lerobot.configs.policies import PreTrainedConfig

import lerobot_uao.attack.cmaes  # noqa: F401  (registers --attack.optimizer.type=cmaes)
import lerobot_uao.attack.whitebox  # noqa: F401  (registers --attack.optimizer.type=whitebox)
from lerobot_uao.attack.algorithm import AttackTarget, QueryConfig, UAOAttack
from lerobot_uao.attack.augment import AugmentConfig
from lerobot_uao.attack.losses import LossWeights
from lerobot_uao.attack.optimizer import OptimizerConfig
from lerobot_uao.attack.parameterization import ParameterizationConfig, TexelsConfig
from lerobot_uao.attack.spsa import OPTIMIZERS as SPSA_UPDATE_RULES
from lerobot_uao.attack.spsa import SPSAConfig
from lerobot_uao.backends import (
    BackendConfig,
    BackendSession,
    LocalBackendConfig,
    VictimSpec,
    expand_backend_shorthand,
)
from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.evaluate import EvalResults, StudyGrid, env_summary, write_metrics_json
from lerobot_uao.patch import DEFAULT_RADIUS_M, Patch, PatchError
from lerobot_uao.scripts.common import exit_on_user_error
from lerobot_uao.victims import (
    VictimConfig,
    VictimError,
    expand_policy_shorthand,
    resolve_policy_path,
    resolve_victim_ref,
)


@dataclass
class AttackArgs:
    """The attack loop, its optimizer and parameterization, augmentation, loss and queries (the paper's defaults)."""

    # Iterations of the loop, one ask and one tell each (SPSA scores 2 * n_directions textures per
    # iteration, CMA-ES population_size, white-box one gradient step).
    iterations: int = 500
    # Seed of the optimizer (start, directions / samples) and of every iteration's common random numbers
    # (episode seeds, augmentations); also seeds the victim's build.
    seed: int = 0
    # The optimizer, `--attack.optimizer.type=spsa` (the paper's, default), `cmaes`, or `whitebox` (gradient
    # steps through the compositor and the policy; LeRobot policy victims, local backend); its fields
    # are its flags.
    optimizer: OptimizerConfig = field(default_factory=SPSAConfig)
    # What the optimizer searches, `--attack.parameterization.type=texels` (default: one coordinate per
    # texel and channel of `texture_hw`) or `sh` (spherical harmonics up to `degree`).
    parameterization: ParameterizationConfig = field(default_factory=TexelsConfig)
    # Texture size [height, width] in texels.
    texture_hw: list[int] = field(default_factory=lambda: [128, 128])
    # Start from this patch directory's texture, resampled to `texture_hw` by nearest texel, instead
    # of the optimizer's own start (SPSA: δ ~ U(-init_scale, init_scale) around grey): coarse to fine (a
    # 1x1 run's colour as the start of an 8x8 or 128x128 one). Beyond the paper.
    init_patch: str | None = None
    weights: LossWeights = field(default_factory=LossWeights)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    query: QueryConfig = field(default_factory=QueryConfig)

    def init_texture(self):
        """The starting texture from `init_patch` at `texture_hw` ((H, W, 3) float32), or None.

        Raises:
            ValueError: `init_patch` is not a readable patch directory (the message names the flag).
        """
        if self.init_patch is None:
            return None
        try:
            patch = Patch.load(self.init_patch)
        except (PatchError, OSError) as exc:
            raise ValueError(
                f"`--attack.init_patch={self.init_patch}` is not a patch directory "
                f"(config.json + texture.safetensors, as an attack's `<output_dir>/patch`): {exc}"
            ) from exc
        return patch.resized(tuple(self.texture_hw)).texture


@dataclass
class RolloutArgs:
    """How episodes run (LeRobot's `--eval.*` names)."""

    # Sub-envs stepped together.
    batch_size: int = 1
    # Step sub-envs in worker processes.
    use_async_envs: bool = False
    # Render and preprocess only the observations the policy reads; the attack's log and patch are
    # bit-identical (not part of the run's identity: a run may be resumed with either). false: every step.
    lazy_observations: bool = True


@dataclass
class AttackPipelineConfig:
    """`lerobot-uao attack`."""

    # The scene: cameras, resolution, render quality, sphere visibility and radius. `env.task` and
    # `env.mode` are the defaults of `tasks` / `modes`.
    env: AlohaUAOEnvConfig = field(default_factory=AlohaUAOEnvConfig)
    # Tasks attacked together, by every victim (default: `--policy`'s [env.task]; each of `victims` its
    # own task, the one in its uao_env.json).
    tasks: list[str] | None = None
    # Modes attacked together, easy / hard (default: [env.mode]); every victim is attacked in each.
    modes: list[str] | None = None
    # The victim: `--policy.path=<dir or Hub id>`, `--policy.type=<type>`, or `--policy pi0|expert|act-aloha-uao...`.
    policy: PreTrainedConfig | None = None
    # (`reseed_on_reset` defaults to true here, see ATTACK_DEFAULT_FLAGS: common random numbers for
    # stochastic policies such as Pi0's flow-matching sampler.)
    victim: VictimConfig = field(default_factory=VictimConfig)
    # More victims attacked jointly (with `policy`, if given) for one universal patch, e.g.
    # [act-aloha-uao,act-aloha-uao-3cam,results/insertion_victim_long]: shorthands or checkpoint dirs /
    # Hub ids. Each runs in the scene it was trained in: its checkpoint's uao_env.json (task, cameras,
    # resolution, render quality) replaces those fields of `env`; the rest of `env` (episode_length,
    # radius_m, placement, ...) is shared. `victim.device` and `victim.reseed_on_reset` apply to all.
    victims: list[str] = field(default_factory=list)
    # The old spelling of `victims` (same meaning).
    extra_policy_paths: list[str] = field(default_factory=list)
    attack: AttackArgs = field(default_factory=AttackArgs)
    eval: RolloutArgs = field(default_factory=RolloutArgs)
    # Where rollouts run: local (default) or ray (`--backend=ray --backend.address=...`); not part of
    # the run's identity (same results), so a run may be resumed on another backend.
    backend: BackendConfig = field(default_factory=LocalBackendConfig)
    # Output directory (default outputs/attack/<date>/<time>_<job_name>).
    output_dir: str | None = None
    job_name: str = "uao"
    # Continue the run in `output_dir` from its latest checkpoint.
    resume: bool = False

    def __post_init__(self):
        policy_path = parser.get_path_arg("policy")
        if policy_path:
            self.policy = resolve_policy_path(policy_path, parser.get_cli_overrides("policy"))
        if self.output_dir is None:
            now = dt.datetime.now()
            self.output_dir = f"outputs/attack/{now:%Y-%m-%d}/{now:%H-%M-%S}_{self.job_name}"
        self._tasks_given = self.tasks is not None
        self.tasks = list(self.tasks or [self.env.task])
        self.modes = list(self.modes or [self.env.mode])
        for mode in self.modes:
            replace(self.env, mode=mode)  # validates
        for task in self.tasks:
            replace(self.env, task=task)
        self._entries = _victim_entries(self)  # resolves and checks `victims` (config files only)

    @property
    def victim_entries(self) -> "list[VictimEntry]":
        """Every victim of the run, `--policy` first, each with its scene and tasks."""
        return list(self._entries)

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        """Fields LeRobot's parser loads from `--<field>.path=`."""
        return ["policy"]

    def record(self) -> dict:
        """The config as JSON-ready data (what a resume must match)."""
        out = json.loads(json.dumps(asdict(self), default=str))
        for key in ("output_dir", "resume", "job_name", "backend"):
            out.pop(key, None)
        out["eval"].pop("lazy_observations", None)  # how rollouts run, not what they give
        if not out["victims"]:
            out.pop("victims")  # the record of a one-victim run reads as before `victims` existed
        # The choices' registered names (asdict drops the `type` property).
        out["attack"]["optimizer"] = {"type": self.attack.optimizer.type, **out["attack"]["optimizer"]}
        out["attack"]["parameterization"] = {
            "type": self.attack.parameterization.type,
            **out["attack"]["parameterization"],
        }
        # Flatten the fields a resume may extend (see algorithm.RESUMABLE_CHANGES).
        attack = out.pop("attack")
        out["iterations"] = attack.pop("iterations")
        query = attack.pop("query")
        out["eval_every"] = query.pop("eval_every")
        out["keep_checkpoints"] = query.pop("keep_checkpoints")
        out["attack"] = {**attack, "query": query}
        return out


@dataclass(frozen=True)
class VictimEntry:
    """One victim of an attack run: how to build it, the scene it runs in and the tasks it is attacked on.

    Attributes:
        label: Its name in target names (`<label>/<task>/<mode>`), logs and the patch card.
        victim: Shorthand, device, reseeding, rename map (`make_victim`'s options).
        policy: The checkpoint's or `--policy.type`'s config; None for a shorthand.
        env: Its scene (the run's `env`, with a checkpoint's uao_env.json fields applied).
        tasks: The tasks it is attacked on (each in every mode of the run).
    """

    label: str
    victim: VictimConfig
    policy: PreTrainedConfig | None
    env: AlohaUAOEnvConfig
    tasks: tuple[str, ...]


def _victim_entries(cfg: AttackPipelineConfig) -> list[VictimEntry]:
    """`--policy` (if any), then `victims` / `extra_policy_paths`, resolved and checked.

    Raises:
        VictimError: No victim; an entry that is no shorthand or checkpoint; a scene that does not
            parse; two victims with one label. Messages name the field (`victims[1]`).
    """
    entries: list[VictimEntry] = []
    if cfg.policy is not None or cfg.victim.name is not None:
        label = cfg.victim.name or cfg.policy.type
        entries.append(VictimEntry(label, cfg.victim, cfg.policy, cfg.env, tuple(cfg.tasks)))
    specs = [(f"victims[{i}]", s) for i, s in enumerate(cfg.victims)]
    specs += [(f"extra_policy_paths[{i}]", s) for i, s in enumerate(cfg.extra_policy_paths)]
    for where, spec in specs:
        ref = resolve_victim_ref(spec, where)
        try:
            # Fresh feature dicts: AlohaUAOEnvConfig fills them in __post_init__ from its cameras.
            env = replace(cfg.env, **{**ref.scene, "features": {}, "features_map": {}})
        except (TypeError, ValueError) as err:
            raise VictimError(
                f"`{where}` {spec!r}: the scene of its uao_env.json ({dict(ref.scene)}) is not an "
                f"`aloha_uao` env: {err}"
            ) from err
        tasks = tuple(cfg.tasks) if cfg._tasks_given else (env.task,)
        options = {"device": cfg.victim.device, "reseed_on_reset": cfg.victim.reseed_on_reset}
        if ref.name == "expert":
            options["expert_plan_length"] = cfg.victim.expert_plan_length
        if ref.name == "pi0":
            options.update(
                pi0_checkpoint=cfg.victim.pi0_checkpoint,
                allow_missing_cameras=cfg.victim.allow_missing_cameras,
            )
        entries.append(VictimEntry(ref.label, VictimConfig(name=ref.name, **options), ref.policy, env, tasks))
    if not entries:
        raise VictimError(
            "No victim given: pass `--policy.path=...`, `--policy.type=...`, `--policy pi0|expert|act-aloha-uao`, "
            "or `--victims=[act-aloha-uao,...]`."
        )
    labels = [e.label for e in entries]
    repeated = sorted({label for label in labels if labels.count(label) > 1})
    if repeated:
        raise VictimError(
            f"Victims {repeated} are given twice (victims: {labels}): every victim needs its own name "
            "(a checkpoint is named by its directory); drop the repeat or rename the directory."
        )
    return entries


def build_targets(cfg: AttackPipelineConfig, session: BackendSession | None = None) -> list[AttackTarget]:
    """One target per (victim, task, mode), victim-major; a policy is loaded once and shared by its targets.

    `session` (default: local) builds the victims and backends: `BackendSession(cfg.backend)`.
    """
    session = session or BackendSession(LocalBackendConfig())
    radius = cfg.env.radius_m if cfg.env.radius_m is not None else DEFAULT_RADIUS_M
    targets = []
    lazy = cfg.eval.lazy_observations
    for entry in cfg.victim_entries:
        loaded = {}
        for task in entry.tasks:
            for mode in cfg.modes:
                base = replace(
                    entry.env, task=task, mode=mode, texture_hw=list(cfg.attack.texture_hw), patch_path=None
                )
                clean_env = replace(base, sphere=False)
                adv_env = replace(base, sphere=True, radius_m=radius)
                # The scripted expert plans per task; a policy is one model for all of its targets.
                key = task if entry.victim.name == "expert" else None
                if key not in loaded:
                    loaded[key] = session.victim(
                        VictimSpec(entry.victim, adv_env, entry.policy, seed=cfg.attack.seed)
                    )
                targets.append(
                    AttackTarget(
                        name=f"{entry.label}/{task}/{mode}",
                        victim=loaded[key],
                        clean=session.make_backend(
                            clean_env, cfg.eval.batch_size, cfg.eval.use_async_envs, lazy_observations=lazy
                        ),
                        adversarial=session.make_backend(
                            adv_env, cfg.eval.batch_size, cfg.eval.use_async_envs, lazy_observations=lazy
                        ),
                        metadata={"victim": entry.label, "task": task, "mode": mode},
                    )
                )
    return targets


def write_patch_extras(attack: UAOAttack, rows: dict, cfg: AttackPipelineConfig | None = None) -> Path:
    """`metrics.json` (the evaluation's format, `lerobot-uao-eval`) and `attack_config.json` beside the patch.

    Args:
        attack: The finished attack.
        rows: :meth:`UAOAttack.held_out_rows` of its final texture.
        cfg: The run's config (the env the metrics record); None: the first target's env.

    Returns:
        The metrics.json written.
    """
    rows = [rows[t.name] for t in attack.targets if t.name in rows]
    env = cfg.env if cfg is not None else getattr(attack.targets[0].adversarial, "env_cfg", None)
    results = EvalResults(
        rows=rows,
        seeds=list(attack.query.held_out),
        victim=", ".join(sorted({r.victim for r in rows})),
        grid=StudyGrid(
            tuple(dict.fromkeys(r.task for r in rows)),
            tuple(dict.fromkeys(r.mode for r in rows)),
            tuple({r.condition.env_key: r.condition for r in rows}.values()),
            str(attack.patch_dir),
        ),
        env=env_summary(env) if env is not None else {},
        n_envs=int(getattr(attack.targets[0].adversarial, "n_envs", 1)),
        use_async=bool(getattr(attack.targets[0].adversarial, "use_async", False)),
        n_videos=0,
    )
    patch = Patch.load(attack.patch_dir)
    path = write_metrics_json(
        results,
        attack.patch_dir / "metrics.json",
        patch={"path": str(attack.patch_dir), "content_hash": patch.content_hash, "revision": None},
        job_name=cfg.job_name if cfg is not None else None,
    )
    (attack.patch_dir / "attack_config.json").write_text(
        json.dumps(attack.config_record, indent=2, default=str)
    )
    return path


@parser.wrap()
def attack_main(cfg: AttackPipelineConfig) -> int:
    """Entry point of `lerobot-uao attack`."""
    with BackendSession(cfg.backend) as session:  # local: nothing; ray: the workers
        return _attack(cfg, session)


def _attack(cfg: AttackPipelineConfig, session: BackendSession) -> int:
    targets = build_targets(cfg, session)
    attack = UAOAttack(
        targets,
        cfg.output_dir,
        optimizer=cfg.attack.optimizer,
        iterations=cfg.attack.iterations,
        seed=cfg.attack.seed,
        parameterization=cfg.attack.parameterization,
        augment=cfg.attack.augment,
        weights=cfg.attack.weights,
        query=cfg.attack.query,
        texture_hw=tuple(cfg.attack.texture_hw),
        init_texture=cfg.attack.init_texture(),
        radius_m=cfg.env.radius_m if cfg.env.radius_m is not None else DEFAULT_RADIUS_M,
        config_record=cfg.record(),
        resume=cfg.resume,
        scorers=cfg.attack.optimizer.scorers(),
    )
    print(f"attacking {len(targets)} target(s): {', '.join(t.name for t in targets)} -> {cfg.output_dir}")
    attack.run()
    rows = attack.held_out_rows()
    write_patch_extras(attack, rows, cfg)
    for name, row in rows.items():
        td = "n/a" if row.td is None else f"{row.td:.3f}"
        lo, hi = row.delta_sr_ci
        print(
            f"{name}: clean SR {row.clean_sr:.0%}, UAO SR {row.adv_sr:.0%}, ΔSR {row.delta_sr:+.0%} "
            f"[{lo:+.0%}, {hi:+.0%}], TD {td} ({row.n_episodes} held-out seeds)"
        )
    print(
        f"patch: {attack.patch_dir}  log: {attack.log_path}  plot: {Path(cfg.output_dir) / 'loss_curve.png'}"
    )
    return 0


# Attack defaults that differ from the nested configs' class defaults, given as leading flags: draccus
# rebuilds a nested config from its class defaults as soon as one of its flags is given, which would
# silently drop a `default_factory` instance. User flags come later and override these.
ATTACK_DEFAULT_FLAGS = ("--victim.reseed_on_reset=true",)


# Flags of the optimizer that were `--attack.<field>` before the seam (SPSA's), now `--attack.optimizer.<field>`.
LEGACY_OPTIMIZER_FLAGS = (
    "c0",
    "c_decay",
    "c_min",
    "lr",
    "n_directions",
    "init_scale",
    "max_delta",
    "adam_beta1",
    "adam_beta2",
    "adam_eps",
)


def expand_attack_shorthand(argv: list[str]) -> list[str]:
    """Rewrite the optimizer's and parameterization's shorthands and pre-seam spellings for draccus.

    `--attack.optimizer=<type>` / `--attack.parameterization=<type>` become `...type=<type>`;
    `--attack.optimizer=sgd|adam` (SPSA's update rule before the seam) becomes
    `--attack.optimizer.update_rule=`, and `--attack.<SPSA field>=` becomes `--attack.optimizer.<field>=`
    (each with a note on stderr). A value naming a file keeps draccus's meaning (a config file). A field
    flag without its choice's `type` gets the default's (`spsa`, `texels`) unless `--config_path` may set it.

    Example:
        >>> expand_attack_shorthand(["--attack.optimizer=cmaes", "--attack.iterations=3"])
        ['--attack.optimizer.type=cmaes', '--attack.iterations=3']
        >>> expand_attack_shorthand(["--attack.optimizer.lr=0.1"])
        ['--attack.optimizer.type=spsa', '--attack.optimizer.lr=0.1']

    Raises:
        ValueError: An unknown optimizer or parameterization name.
    """
    out = []
    for arg in argv:
        key, sep, value = arg.partition("=")
        for flag, registry in (
            ("--attack.optimizer", OptimizerConfig),
            ("--attack.parameterization", ParameterizationConfig),
        ):
            if key != flag or not sep or value.endswith((".json", ".yaml", ".yml")) or Path(value).is_file():
                continue
            known = sorted(registry.get_known_choices())
            if flag == "--attack.optimizer" and value in SPSA_UPDATE_RULES:
                arg = f"--attack.optimizer.update_rule={value}"
                print(f"note: `{key}={value}` is now spelled `{arg}` (SPSA's update rule).", file=sys.stderr)
            elif value in known:
                arg = f"{flag}.type={value}"
            else:
                raise ValueError(f"`{flag}` {value!r} is not known. Available: {known}")
        name = key.removeprefix("--attack.")
        if key.startswith("--attack.") and name in LEGACY_OPTIMIZER_FLAGS and sep:
            arg = f"--attack.optimizer.{name}={value}"
            print(f"note: `{key}` is now spelled `--attack.optimizer.{name}`.", file=sys.stderr)
        out.append(arg)
    # draccus builds a choice only from its `type`: a field flag alone means the default choice.
    from_file = any(a.split("=", 1)[0] == "--config_path" for a in out)
    for flag, default in (("--attack.optimizer", "spsa"), ("--attack.parameterization", "texels")):
        keys = {a.split("=", 1)[0] for a in out if a.startswith(f"{flag}.")}
        if keys and f"{flag}.type" not in keys and not from_file:
            out.insert(0, f"{flag}.type={default}")
    return out


def main() -> int:
    """`lerobot-uao attack`, with the `--policy pi0|expert` and `--attack.optimizer=<type>` shorthands."""
    sys.argv = [
        sys.argv[0],
        *ATTACK_DEFAULT_FLAGS,
        *expand_attack_shorthand(expand_backend_shorthand(expand_policy_shorthand(sys.argv[1:]))),
    ]
    return exit_on_user_error(attack_main)()
