"""Algorithm 1 of the paper: one universal UAO texture against several (victim, env) targets, any optimizer.

Per iteration k, with the optimizer behind the ask/tell seam (:mod:`lerobot_uao.attack.optimizer`;
`--attack.optimizer.type=spsa` is the paper's, `cmaes` is CMA-ES):

1. The optimizer asks: a :class:`~lerobot_uao.attack.optimizer.Query` of textures (SPSA: the n
   direction pairs P ± c_k Δ; CMA-ES: one generation) and the iteration's `crn_seed`.
2. The common random numbers (seeded by `crn_seed`) draw, per target, the episode seeds (from that
   target's pool of seeds whose *clean* run succeeds: a pair whose clean run fails has nothing to
   attack and is skipped) and one augmentation per seed (rotation, scale, texture shift, contrast,
   brightness; :mod:`lerobot_uao.attack.augment`). Every texture of the query uses the same seeds and
   augmentations.
3. The scorer of the query's `feedback` kind scores it. The built-in one (`loss`, black-box) rolls all
   of the query's textures out in one backend `run` per target, with the UAO in the scene (per-episode
   reset options carry each texture); the clean rollouts come from a cache (they do not depend on the
   texture). The objective J (:mod:`lerobot_uao.attack.losses`, minimized) is averaged over targets,
   so several victims, tasks and Easy/Hard give one universal patch. A gradient method brings its own
   scorer for `feedback="gradient"` through its config's `scorers()`; this loop never names a method.
4. The optimizer is told; the log line, the Hub-ready patch and an atomic checkpoint are written.

Batching: the run's episodes are laid out texture by texture, each texture's seeds padded (copies of
its last episode, dropped) to whole batches of the backend's `n_envs`, so every texture's episodes run
in exactly the batches they would run in alone: the results do not depend on how many textures share
the run (a stochastic victim reseeded per batch keeps its common random numbers), and on the Ray
backend the whole query is spread over the workers at once.

Runs survive: `output_dir/checkpoints/` holds one directory per kept iteration and a `latest` pointer
replaced atomically (`os.replace`), so a kill at any instant leaves a loadable checkpoint. `resume`
continues bit-identically: the optimizer's `state_dict` is restored (arrays from safetensors, the rest
from JSON), the per-iteration randomness is a function of (seed, iteration) only, the clean cache is
recomputed (deterministic), and the JSONL log is truncated to the checkpoint's iteration. Checkpoints
written before the seam (version 1, SPSA only) resume as SPSA.

The held-out check (:meth:`UAOAttack.held_out_eval`) is the evaluation's own row
(:class:`lerobot_uao.evaluate.RowResult`: success rates with Wilson intervals, ΔSR with the paired
bootstrap interval, TD), on the `patch` condition.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.numpy import load_file, save_file

from lerobot_uao.attack.augment import Augmentation, AugmentConfig
from lerobot_uao.attack.losses import LossBreakdown, LossWeights, objective
from lerobot_uao.attack.optimizer import FEEDBACK_LOSS, Feedback, OptimizerConfig, Query, Scored, split_state
from lerobot_uao.attack.parameterization import Parameterization, ParameterizationConfig, TexelsConfig
from lerobot_uao.attack.spsa import SPSAConfig
from lerobot_uao.envs.scene import CAMERAS
from lerobot_uao.evaluate import EvalCondition, RowResult, pair_records
from lerobot_uao.metrics import PATCH
from lerobot_uao.patch import Patch

CHECKPOINT_FORMAT = "lerobot-uao-attack-checkpoint"
CHECKPOINT_VERSION = "2"
# Version 1 (before the optimizer seam): SPSA's state under "spsa"; still resumed.
_CHECKPOINT_VERSION_SPSA_ONLY = "1"
LOG_NAME = "log.jsonl"
PATCH_DIR = "patch"
CHECKPOINTS_DIR = "checkpoints"
# Config fields a resumed run may change (extending a run, re-scheduling evaluations).
RESUMABLE_CHANGES = ("iterations", "eval_every", "keep_checkpoints")


class AttackError(ValueError):
    """The attack cannot run as configured; the message is one actionable line."""


@dataclass
class QueryConfig:
    """Which episodes each query and each held-out evaluation runs."""

    # Optimization seeds: seed_pool_start, ..., seed_pool_start + seed_pool_size - 1.
    seed_pool_start: int = 0
    seed_pool_size: int = 16
    # Seeds per query, drawn per iteration from the pool's clean successes (the same for every texture of
    # the iteration: common random numbers).
    seeds_per_query: int = 4
    # Evaluate the current patch on held-out seeds every this many iterations (0: only at the end).
    eval_every: int = 25
    # Held-out seeds: eval_start_seed, ..., never used during optimization.
    eval_start_seed: int = 100_000
    eval_n_episodes: int = 8
    # Checkpoints kept on disk (the newest ones).
    keep_checkpoints: int = 2

    def __post_init__(self):
        for name in ("seed_pool_size", "seeds_per_query", "eval_n_episodes", "keep_checkpoints"):
            if getattr(self, name) < 1:
                raise AttackError(f"`{name}` must be >= 1, got {getattr(self, name)!r}.")
        if self.eval_every < 0:
            raise AttackError(f"`eval_every` must be >= 0, got {self.eval_every!r}.")
        if self.seeds_per_query > self.seed_pool_size:
            raise AttackError(
                f"`seeds_per_query`={self.seeds_per_query} exceeds `seed_pool_size`={self.seed_pool_size}."
            )
        pool = range(self.seed_pool_start, self.seed_pool_start + self.seed_pool_size)
        held_out = range(self.eval_start_seed, self.eval_start_seed + self.eval_n_episodes)
        if max(pool.start, held_out.start) < min(pool.stop, held_out.stop):
            raise AttackError(
                f"Held-out seeds {held_out.start}..{held_out.stop - 1} overlap the optimization pool "
                f"{pool.start}..{pool.stop - 1}; move `eval_start_seed`."
            )

    @property
    def pool(self) -> list[int]:
        """The optimization seeds."""
        return list(range(self.seed_pool_start, self.seed_pool_start + self.seed_pool_size))

    @property
    def held_out(self) -> list[int]:
        """The held-out evaluation seeds."""
        return list(range(self.eval_start_seed, self.eval_start_seed + self.eval_n_episodes))


@dataclass
class AttackTarget:
    """One (victim, env) pair the universal patch is optimized against.

    Attributes:
        name: Label in logs and reports, e.g. `act/transfer_cube/easy`.
        victim: The policy (see :mod:`lerobot_uao.victims`).
        clean: Backend whose env has no sphere (the clean condition).
        adversarial: Backend whose env has the sphere; textures come per episode in reset options.
        metadata: What the patch card says about this target (victim, task, mode).
    """

    name: str
    victim: Any
    clean: Any
    adversarial: Any
    metadata: dict[str, Any] = field(default_factory=dict)


@dataclass
class IterationRecord:
    """What one iteration did (one JSONL line)."""

    iteration: int
    elapsed_s: float
    step: dict[str, Any]
    targets: dict[str, Any]
    held_out: dict[str, Any] | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        out = {
            "iteration": self.iteration,
            "elapsed_s": round(self.elapsed_s, 4),
            **self.step,
            "targets": self.targets,
        }
        if self.held_out is not None:
            out["held_out"] = self.held_out
        return out


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


class UAOAttack:
    """The paper's Algorithm 1 with any ask/tell optimizer, resumable.

    Args:
        targets: The (victim, env) pairs; the objective is their mean.
        output_dir: Where the patch, the log, the checkpoints and the plot go.
        optimizer: Which optimizer and its hyper-parameters (default: SPSA with the paper's settings).
        iterations: Iterations to run (each one ask and one tell).
        seed: Seed of the optimizer (initialization, sampling) and of every iteration's common random numbers.
        parameterization: What the optimizer searches (default: the texels of ``texture_hw``); a config
            or a built :class:`~lerobot_uao.attack.parameterization.Parameterization`.
        augment: Per-query augmentation of the object.
        weights: Loss weights λ1..λ4 and α, β, γ.
        query: Seeds per query and held-out evaluation.
        texture_hw: Texture size in texels (the paper's 128 x 128).
        init_texture: Start from this ``texture_hw`` texture in [0, 1] (coarse to fine) instead of
            the optimizer's own start (SPSA: random δ_0 around grey). A resume restores the checkpoint.
        radius_m: The sphere's radius recorded in the patch.
        config_record: The run's full config (JSON-ready); a resume must match it except
            :data:`RESUMABLE_CHANGES`.
        resume: Continue from `output_dir`'s latest checkpoint.
        scorers: Scorers by feedback kind, ``fn(attack, query) -> Scored``, added to the built-in
            ``"loss"`` one (:meth:`score_rollouts`); the optimizer config's ``scorers()`` go here.
    """

    def __init__(
        self,
        targets: Sequence[AttackTarget],
        output_dir: str | Path,
        optimizer: OptimizerConfig | None = None,
        iterations: int = 500,
        seed: int = 0,
        parameterization: ParameterizationConfig | Parameterization | None = None,
        augment: AugmentConfig | None = None,
        weights: LossWeights | None = None,
        query: QueryConfig | None = None,
        texture_hw: tuple[int, int] = (128, 128),
        init_texture: np.ndarray | None = None,
        radius_m: float = 0.03,
        config_record: Mapping[str, Any] | None = None,
        resume: bool = False,
        scorers: Mapping[str, Callable[[UAOAttack, Query], Scored]] | None = None,
    ):
        if not targets:
            raise AttackError("No attack target: give at least one victim and env.")
        names = [t.name for t in targets]
        if len(set(names)) != len(names):
            raise AttackError(f"Target names must be unique, got {names}.")
        if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
            raise AttackError(f"`iterations` must be an integer >= 1, got {iterations!r}.")
        self.targets = list(targets)
        self.output_dir = Path(output_dir)
        self.optimizer_cfg = optimizer if optimizer is not None else SPSAConfig()
        if not isinstance(self.optimizer_cfg, OptimizerConfig):
            raise AttackError(
                f"`optimizer` must be an OptimizerConfig (`--attack.optimizer.type=...`), got "
                f"{type(self.optimizer_cfg).__name__}."
            )
        self.iterations = int(iterations)
        self.seed = int(seed)
        self.augment = augment or AugmentConfig()
        self.weights = weights or LossWeights()
        self.query = query or QueryConfig()
        self.texture_hw = tuple(texture_hw)
        self.radius_m = float(radius_m)
        self.config_record = dict(config_record or {})
        if init_texture is not None and tuple(np.shape(init_texture)[:2]) != self.texture_hw:
            raise AttackError(
                f"`init_texture` is {np.shape(init_texture)[0]}x{np.shape(init_texture)[1]}, but "
                f"`texture_hw` is {self.texture_hw[0]}x{self.texture_hw[1]}: resize it first (`Patch.resized`)."
            )
        if parameterization is None:
            parameterization = TexelsConfig()
        if isinstance(parameterization, ParameterizationConfig):
            parameterization = parameterization.build(self.texture_hw)
        if parameterization.texture_hw != self.texture_hw:
            raise AttackError(
                f"The parameterization is of a {parameterization.texture_hw} texture, `texture_hw` is "
                f"{self.texture_hw}."
            )
        self.parameterization = parameterization
        self.optimizer = self.optimizer_cfg.build(
            parameterization, iterations=self.iterations, seed=self.seed, init_texture=init_texture
        )
        self.scorers: dict[str, Callable[[UAOAttack, Query], Scored]] = {
            FEEDBACK_LOSS: UAOAttack.score_rollouts,
            **self.optimizer_cfg.scorers(),
            **(scorers or {}),
        }
        self._clean: dict[tuple[str, int], Any] = {}
        self._ok_seeds: dict[str, list[int]] = {}
        self._held_out_cache: tuple[int, dict[str, RowResult]] | None = None
        self._record_pending = False
        self._t0 = time.perf_counter()
        self._elapsed_before = 0.0
        if resume:
            self._resume()
        else:
            self._start_fresh()

    @property
    def done(self) -> bool:
        """Whether all `iterations` have run."""
        return self.optimizer.iteration >= self.iterations

    @property
    def label(self) -> str:
        """The optimizer's display name (`SPSA`, `CMA-ES`): progress bar, patch card."""
        return self.optimizer.label or self.optimizer.name

    # ----------------------------------------------------------------------------------------------
    # Output directory, checkpoints, resume
    @property
    def log_path(self) -> Path:
        """The per-iteration JSONL log."""
        return self.output_dir / LOG_NAME

    @property
    def patch_dir(self) -> Path:
        """The current patch, in the Hub-ready format."""
        return self.output_dir / PATCH_DIR

    def _start_fresh(self) -> None:
        ckpts = self.output_dir / CHECKPOINTS_DIR
        if (ckpts / "latest").exists():
            raise AttackError(
                f"{self.output_dir} already holds an attack run; pass `--resume=true` to continue it or "
                "choose another `--output_dir`."
            )
        ckpts.mkdir(parents=True, exist_ok=True)
        self.log_path.write_text("")
        self._write_config_record()

    def _write_config_record(self) -> None:
        _write_atomic(
            self.output_dir / "attack_config.json", json.dumps(self.config_record, indent=2, default=str)
        )

    def _resume(self) -> None:
        latest = self.output_dir / CHECKPOINTS_DIR / "latest"
        if not latest.is_file():
            raise AttackError(
                f"Nothing to resume in {self.output_dir}: no checkpoints/latest. Start without --resume."
            )
        ckpt = self.output_dir / CHECKPOINTS_DIR / latest.read_text().strip()
        meta = json.loads((ckpt / "state.json").read_text())
        version = meta.get("version")
        if meta.get("format") != CHECKPOINT_FORMAT or version not in (
            CHECKPOINT_VERSION,
            _CHECKPOINT_VERSION_SPSA_ONLY,
        ):
            raise AttackError(
                f"{ckpt} is not a lerobot-uao attack checkpoint (format {meta.get('format')!r}, version "
                f"{version!r}; this version reads {CHECKPOINT_VERSION!r} and {_CHECKPOINT_VERSION_SPSA_ONLY!r})."
            )
        saved_optimizer = "spsa" if version == _CHECKPOINT_VERSION_SPSA_ONLY else meta.get("optimizer")
        if saved_optimizer != self.optimizer.name:
            raise AttackError(
                f"Cannot resume {self.output_dir} with `--attack.optimizer.type={self.optimizer.name}`: its "
                f"checkpoint holds the state of {saved_optimizer!r}. Resume with "
                f"`--attack.optimizer.type={saved_optimizer}`, or choose another `--output_dir`."
            )
        saved = meta.get("config_record", {})
        diffs = sorted(
            k
            for k in set(saved) | set(self.config_record)
            if k not in RESUMABLE_CHANGES and saved.get(k) != self.config_record.get(k)
        )
        if diffs:
            old = (
                " (it was written before the optimizer seam, checkpoint version 1)" if version == "1" else ""
            )
            raise AttackError(
                f"Cannot resume {self.output_dir}: it was started with a different config "
                f"(differs in {diffs}){old}. Resume with the same flags, or choose another `--output_dir`."
            )
        # A resume may change the resumable settings (more `iterations`): the run's record says how it goes
        # on, from its first new checkpoint (a resume killed before one leaves the record of the log's run).
        self._record_pending = True
        arrays = load_file(str(ckpt / "state.safetensors"))
        rest = meta["spsa"] if version == _CHECKPOINT_VERSION_SPSA_ONLY else meta["optimizer_state"]
        try:
            self.optimizer.load_state_dict({**rest, **arrays})
        except ValueError as exc:
            raise AttackError(f"Cannot resume {self.output_dir} from {ckpt.name}: {exc}") from exc
        self._elapsed_before = float(meta["elapsed_s"])
        # Keep exactly the log lines of the iterations the checkpoint holds.
        lines = self.log_path.read_text().splitlines() if self.log_path.exists() else []
        kept = [ln for ln in lines if ln.strip() and json.loads(ln)["iteration"] < self.optimizer.iteration]
        _write_atomic(self.log_path, "".join(ln + "\n" for ln in kept))

    def _checkpoint(self, elapsed_s: float) -> None:
        ckpts = self.output_dir / CHECKPOINTS_DIR
        name = f"{self.optimizer.iteration:06d}"
        tmp = ckpts / f".{name}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        arrays, rest = split_state(self.optimizer.state_dict())
        save_file(arrays, str(tmp / "state.safetensors"))
        meta = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "iteration": self.optimizer.iteration,
            "elapsed_s": elapsed_s,
            "optimizer": self.optimizer.name,
            "optimizer_state": rest,
            "config_record": self.config_record,
        }
        (tmp / "state.json").write_text(json.dumps(meta, default=str))
        final = ckpts / name
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        _write_atomic(ckpts / "latest", name)
        if self._record_pending:
            self._write_config_record()
            self._record_pending = False
        kept = sorted(p for p in ckpts.iterdir() if p.is_dir() and not p.name.startswith("."))
        for old in kept[: -self.query.keep_checkpoints]:
            shutil.rmtree(old, ignore_errors=True)

    def _save_patch(self) -> Patch:
        meta = {
            "attack": f"lerobot-uao {self.label} (Algorithm 1)",
            "optimizer": self.optimizer.name,
            "parameterization": self.parameterization.describe(),
            "iteration": self.optimizer.iteration,
            "targets": [t.name for t in self.targets],
            **_card_fields(self.targets),
        }
        patch = Patch(self.optimizer.texture.astype(np.float32), radius_m=self.radius_m, metadata=meta)
        patch.save(self.patch_dir)
        return patch

    # ----------------------------------------------------------------------------------------------
    # Rollouts
    def _clean_results(self, target: AttackTarget, seeds: Sequence[int]) -> list[Any]:
        missing = [s for s in seeds if (target.name, s) not in self._clean]
        if missing:
            for s, res in zip(
                missing, target.clean.run(target.victim, missing, condition="clean"), strict=True
            ):
                self._clean[(target.name, s)] = res
        return [self._clean[(target.name, s)] for s in seeds]

    def prepare(self) -> dict[str, list[int]]:
        """Run (and cache) the clean rollouts of every pool seed; keep the seeds whose clean run succeeds.

        Raises:
            AttackError: A target whose victim fails every clean episode: there is nothing to attack.
        """
        if self._ok_seeds:
            return self._ok_seeds
        for t in self.targets:
            results = self._clean_results(t, self.query.pool)
            ok = [r.seed for r in results if r.success]
            if not ok:
                raise AttackError(
                    f"Victim of target {t.name!r} fails all {len(results)} clean episodes of seeds "
                    f"{self.query.pool[0]}..{self.query.pool[-1]}: there is nothing to attack. Check the "
                    "policy and the env (task, cameras, resolution) it was trained for."
                )
            self._ok_seeds[t.name] = ok
        return self._ok_seeds

    def _draw(self, crn_seed: int) -> dict[str, tuple[list[int], list[Augmentation]]]:
        """Per target: the iteration's seeds and their augmentations (common to all of its textures)."""
        rng = np.random.default_rng(crn_seed)
        draws = {}
        for t in self.targets:
            ok = self._ok_seeds[t.name]
            n = min(self.query.seeds_per_query, len(ok))
            seeds = sorted(int(s) for s in rng.choice(ok, size=n, replace=False))
            augs = self.augment.sample_batch(rng, n, texture_w=self.texture_hw[1])
            draws[t.name] = (seeds, list(augs))
        return draws

    def evaluate_textures(
        self,
        target: AttackTarget,
        textures: Sequence[np.ndarray],
        seeds: Sequence[int],
        augmentations: Sequence[Augmentation] | None = None,
    ) -> list[LossBreakdown | None]:
        """Objective of each texture on one target's seeds, all in one backend `run`.

        Every texture sees the same seeds and augmentations (common random numbers); clean pairs
        that failed are skipped (None where none is left). The episodes are laid out texture by
        texture, each group padded to whole batches of the backend's `n_envs` (see the module
        docstring), so a texture's episodes run in the batches they would run in alone.
        """
        seeds = [int(s) for s in seeds]
        augmentations = list(augmentations or [Augmentation.identity()] * len(seeds))
        n_envs = int(getattr(target.adversarial, "n_envs", 1))
        group = -(-len(seeds) // n_envs) * n_envs  # episodes per texture, whole batches
        run_seeds: list[int] = []
        options: list[dict[str, Any]] = []
        for texture in textures:
            # Deferred: the env augments; a distributed backend ships `texture` once, not per episode.
            opts = [aug.reset_options(texture, deferred=True) for aug in augmentations]
            pad = group - len(seeds)  # copies of the last episode fill its last batch; dropped below
            run_seeds += seeds + seeds[-1:] * pad
            options += opts + opts[-1:] * pad
        adv_all = target.adversarial.run(
            target.victim, run_seeds, reset_options_per_seed=options, condition=PATCH
        )
        clean = self._clean_results(target, seeds)
        out: list[LossBreakdown | None] = []
        for i, texture in enumerate(textures):
            adv = adv_all[i * group : i * group + len(seeds)]
            pairs = [(c, a) for c, a in zip(clean, adv, strict=True) if c.success]
            if not pairs:
                out.append(None)
                continue
            delta = np.asarray(texture, np.float64) - 0.5
            out.append(objective([c for c, _ in pairs], [a for _, a in pairs], delta, self.weights))
        return out

    def evaluate_texture(
        self,
        target: AttackTarget,
        texture: np.ndarray,
        seeds: Sequence[int],
        augmentations: Sequence[Augmentation] | None = None,
    ) -> LossBreakdown | None:
        """:meth:`evaluate_textures` of one texture."""
        return self.evaluate_textures(target, [texture], seeds, augmentations)[0]

    def score_rollouts(self, query: Query) -> Scored:
        """The built-in scorer (`feedback="loss"`): every texture of the query rolled out on every target.

        The loss of a texture is the mean of its objective over the targets that have a clean
        success among the iteration's seeds; the log gets, per target, the seeds and every texture's
        loss terms under its label.

        Raises:
            AttackError: No target had a clean success.
        """
        draws = self._draw(query.crn_seed)
        values: list[list[float]] = [[] for _ in range(query.n)]
        per_target: dict[str, Any] = {}
        for t in self.targets:
            seeds, augs = draws[t.name]
            breakdowns = self.evaluate_textures(t, list(query.textures), seeds, augs)
            entry: dict[str, Any] = {"seeds": seeds, **{label: [] for label in dict.fromkeys(query.labels)}}
            for label, b in zip(query.labels, breakdowns, strict=True):
                entry[label].append(b.as_dict() if b is not None else None)
            per_target[t.name] = entry
            if all(b is not None for b in breakdowns):
                for i, b in enumerate(breakdowns):
                    values[i].append(b.objective)
        if not values[0]:
            raise AttackError(f"Iteration {query.iteration}: no target had a clean success.")
        return Scored(Feedback([float(np.mean(v)) for v in values]), per_target)

    def _patch_condition(self, target: AttackTarget, texture: np.ndarray) -> EvalCondition:
        env = getattr(target.adversarial, "env_cfg", None)
        cameras = getattr(env, "sphere_cameras", None) or getattr(env, "cameras", None) or [CAMERAS[0]]
        radius = getattr(env, "radius_m", None) or self.radius_m
        return EvalCondition(PATCH, np.asarray(texture, np.float32), tuple(cameras), float(radius))

    def held_out_rows(self, texture: np.ndarray | None = None) -> dict[str, RowResult]:
        """The evaluation's rows of a texture (default: the current one) on the held-out seeds.

        One :class:`lerobot_uao.evaluate.RowResult` per target, clean vs `patch`, its raw episodes kept.
        The current texture's rows are computed once per iteration (the last iteration's check is
        also the final one the CLI reports).
        """
        if texture is None and self._held_out_cache is not None:
            iteration, rows = self._held_out_cache
            if iteration == self.optimizer.iteration:
                return rows
        current = texture is None
        texture = self.optimizer.texture if texture is None else texture
        rows = {}
        for t in self.targets:
            seeds = self.query.held_out
            options = [Augmentation.identity().reset_options(texture) for _ in seeds]
            adv = t.adversarial.run(t.victim, seeds, reset_options_per_seed=options, condition=PATCH)
            clean = self._clean_results(t, seeds)
            rows[t.name] = RowResult(
                str(t.metadata.get("task", "")),
                str(t.metadata.get("mode", "")),
                self._patch_condition(t, texture),
                str(t.metadata.get("victim", getattr(t.victim, "name", ""))),
                pair_records(clean, adv),
                clean_episodes=clean,
                adv_episodes=adv,
            )
        if current:
            self._held_out_cache = (self.optimizer.iteration, rows)
        return rows

    def held_out_eval(self, texture: np.ndarray | None = None) -> dict[str, Any]:
        """Clean vs UAO success, ΔSR and TD with their intervals on the held-out seeds (the log's form).

        Per target: :meth:`lerobot_uao.evaluate.RowResult.aggregates` (`clean_sr`, `adv_sr`,
        `delta_sr`, `td`, `n_episodes` and their 95 % intervals).
        """
        return {name: row.aggregates() for name, row in self.held_out_rows(texture).items()}

    # ----------------------------------------------------------------------------------------------
    # The loop
    def _scorer(self, feedback: str) -> Callable[[UAOAttack, Query], Scored]:
        if feedback not in self.scorers:
            raise AttackError(
                f"The {self.optimizer.name} optimizer asks for {feedback!r} feedback, which no scorer gives. "
                f"Available: {sorted(self.scorers)}"
            )
        return self.scorers[feedback]

    def step(self) -> IterationRecord:
        """One iteration of Algorithm 1: ask, score, tell."""
        t_start = time.perf_counter()
        self.prepare()
        query = self.optimizer.ask()
        scored = self._scorer(query.feedback)(self, query)
        fields = self.optimizer.tell(query, scored.feedback)
        record = IterationRecord(query.iteration, time.perf_counter() - t_start, fields, scored.targets)
        k = self.optimizer.iteration
        if self.query.eval_every and (k % self.query.eval_every == 0 or self.done):
            record.held_out = self.held_out_eval()
        return record

    def run(
        self, progress: bool = True, on_iteration: Callable[[IterationRecord], None] | None = None
    ) -> Patch:
        """Run the remaining iterations; returns the final patch (also in `output_dir/patch`)."""
        from tqdm import tqdm

        self.prepare()
        bar = tqdm(
            total=self.iterations,
            initial=self.optimizer.iteration,
            desc=self.label,
            disable=not progress,
            unit="it",
        )
        patch = None
        try:
            while not self.done:
                record = self.step()
                with self.log_path.open("a") as f:
                    f.write(json.dumps(record.as_dict(), default=_json_default) + "\n")
                patch = self._save_patch()
                elapsed = self._elapsed_before + time.perf_counter() - self._t0
                self._checkpoint(elapsed)
                bar.update(1)
                bar.set_postfix(loss=f"{record.step['loss_mean']:.4f}")
                if on_iteration is not None:
                    on_iteration(record)
        finally:
            bar.close()
            # A scorer that holds resources (the white-box one: envs, GL contexts) releases them.
            for scorer in {id(s): s for s in self.scorers.values()}.values():
                close = getattr(scorer, "close", None)
                if callable(close):
                    close()
        if patch is None:
            patch = self._save_patch()
        plot_log(self.log_path, self.output_dir / "loss_curve.png")
        return patch


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON-serializable: {type(obj).__name__}")


def _card_fields(targets: Sequence[AttackTarget]) -> dict[str, list[str]]:
    """`victims`, `tasks`, `modes` for the patch's model card (from the targets' metadata)."""
    out: dict[str, list[str]] = {}
    for key, meta_key in (("victims", "victim"), ("tasks", "task"), ("modes", "mode")):
        values = sorted({str(t.metadata[meta_key]) for t in targets if meta_key in t.metadata})
        if values:
            out[key] = values
    return out


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """The attack's JSONL log as a list of dicts."""
    return [json.loads(ln) for ln in Path(path).read_text().splitlines() if ln.strip()]


def plot_log(log_path: str | Path, out_png: str | Path) -> Path | None:
    """Loss curve (mean of each iteration's queries) and held-out success rates, as a PNG."""
    records = read_log(log_path)
    if not records:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [r["iteration"] for r in records]
    loss = [r["loss_mean"] for r in records]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(it, loss, lw=1)
    ax[0].set(
        xlabel="iteration",
        ylabel="objective J (minimized)",
        title="Queries (mean over the iteration's textures)",
    )
    evals = [(r["iteration"] + 1, r["held_out"]) for r in records if r.get("held_out")]
    for name in evals[0][1] if evals else {}:
        ax[1].plot(
            [k for k, _ in evals], [e[name]["adv_sr"] for _, e in evals], marker="o", label=f"{name} UAO"
        )
        ax[1].plot(
            [k for k, _ in evals], [e[name]["clean_sr"] for _, e in evals], ls="--", label=f"{name} clean"
        )
    ax[1].set(
        xlabel="iteration", ylabel="held-out success rate", ylim=(-0.05, 1.05), title="Held-out evaluation"
    )
    if evals:
        ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)
