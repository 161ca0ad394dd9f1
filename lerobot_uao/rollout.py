"""Rollouts: run seeded episodes of a victim in the `aloha_uao` scene and record what happened.

The loop is `lerobot-eval`'s `rollout()` step for step (reset with the batch's seeds, reset the
policy, step until every sub-env is done or `episode_length` steps have run, `done` latched, success
read from `final_info` when a sub-env finishes), so for the same policy, env and seeds our success
rate equals `lerobot-eval`'s and the actions are identical (`tests/test_rollout.py` checks both
against LeRobot's own `eval_policy`). Seeds are batched in groups of `n_envs` like `eval_policy`; a
short last batch is padded with copies of its last seed, whose episodes are dropped.

Pairing: an episode is a function of its seed (object poses, UAO placement, Hard-mode scene), so a
clean and a UAO run of the same seeds start from identical states and every comparison is paired.

Lazy observations (`lazy_observations=True`, the default). A chunked policy reads one observation per
action chunk (the shipped ACT victims read 4 of a 400-step episode's 400). Before each step the engine asks
the victim how many of the next observations it will not read (`victim.unread_observations()`, see
:mod:`lerobot_uao.victims`) and hands it `None` instead of those, so neither LeRobot's preprocessing
nor the policy touches them; and it tells each sub-env, once per chunk (`set_attr("render_skips", k)`:
one round trip to the async workers per chunk, not per step), not to render the next `k` (after the
batch's last read, and for a victim that reads nothing, the rest of the episode). A skipped
observation is `AlohaUAOEnv`'s placeholder (black images, the real state, `info["render_skipped"]`);
the engine checks before every `act` that reads that no sub-env's observation is one, so a
placeholder never reaches a policy. Physics, rewards, successes and end-effector positions do not
depend on rendering, so every recorded field is bit-identical to the every-step path
(`lazy_observations=False`, which renders and preprocesses every observation, as `lerobot-eval`
does). Episodes whose frames are recorded (`record_frames`, or an observer that asks for them) are
rendered every step. An env without `render_skips` (any other LeRobot env) renders every step; its
unread observations are still not preprocessed.

Observers. `run(..., observer=...)` takes a :class:`RolloutObserver`: it says which episodes need
their frames (those sub-envs render every step) and is called after every step of every episode with
a :class:`StepRecord` (frames, state, action, reward, success, end-effector positions), then once per
finished episode. Dataset export streams frames to disk through one, evaluation records its videos
in the scored pass through one (:class:`FrameRecorder`, which also backs `record_frames=True`).

Per-episode options. `run(..., reset_options_per_seed=[...])` gives each episode its own reset
options (`texture`, `sphere_quat_wxyz`, `sphere_scale` for `AlohaUAOEnv`): gymnasium's vector
`reset(options=...)` sends one dict to every sub-env, so each sub-env is wrapped in
:class:`EpisodeOptions`, whose `next_reset_options` is set per sub-env with `set_attr` before the
batch's reset and merged into that sub-env's reset options. A texture given for one episode does not
leak into the next: episodes without a `texture` option see the base texture (the env's
`patch_path`, or what :meth:`LocalBackend.set_texture` set).

Backends. :class:`RolloutBackend` is the seam every caller uses (evaluation, the attack, export):
:class:`LocalBackend` runs a gymnasium vector env in this process (sync) or in worker processes
(async); a distributed backend implements the same protocol (`lerobot_uao.backends.ray_backend`).
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

import lerobot_uao.envs  # noqa: F401  (registers the gym id in this and in worker processes)
from lerobot_uao.envs.aloha_uao import RENDER_SKIPPED, RESET_OPTIONS, SKIP_ALL
from lerobot_uao.metrics import CLEAN, PATCH
from lerobot_uao.victims import NEVER_READS, EpisodeStart, Victim

__all__ = [
    "RESET_OPTION_KEYS",
    "EpisodeOptions",
    "EpisodeResult",
    "FrameRecorder",
    "LocalBackend",
    "RolloutBackend",
    "RolloutObserver",
    "RolloutProgress",
    "StepRecord",
    "make_vector_env",
    "seeds_from",
]

# Reset options AlohaUAOEnv understands (checked here too, before any worker is involved).
RESET_OPTION_KEYS = RESET_OPTIONS


@dataclass
class EpisodeResult:
    """One recorded episode; satisfies `lerobot_uao.attack.losses.EpisodeLike` (`ee_pos`, `success`).

    Step `t` (0 <= t < `n_steps`) is: the victim saw `states[t]` (and `frames[cam][t]`), chose
    `actions[t]`, the env stepped, giving `rewards[t]`, `step_success[t]` and the end-effector
    positions `ee_pos[t]` after the step (MuJoCo forward kinematics of the new state).

    Attributes:
        seed: The episode's seed.
        success: Whether the task succeeded (`lerobot-eval`'s per-episode `success`).
        n_steps: Steps run: up to and including the first success, else `episode_length`.
        ee_pos: `(T, 2, 3)` left and right end-effector positions after each step (m, world).
        actions: `(T, action_dim)` actions applied, as the victim returned them.
        states: `(T, 14)` `agent_pos` the victim saw before each action (None for `obs_type=pixels`).
        rewards: `(T,)` rewards.
        step_success: `(T,)` per-step success flags.
        condition: `clean` or `patch` (the env's `sphere` setting; :data:`lerobot_uao.metrics.CONDITIONS`),
            or the label given to `run`.
        victim: The victim's `name`.
        object_poses: `(n_objects, 7)` initial object poses, or None if the env does not expose them.
        sphere_pos_m: `(3,)` UAO centre at reset, or None without the sphere.
        sphere_visible: Per sphere camera, whether the UAO was in view at reset (None without it).
        frames: Camera -> `(T, H, W, 3)` uint8 observed frames, when recorded.
    """

    seed: int
    success: bool
    n_steps: int
    ee_pos: np.ndarray
    actions: np.ndarray
    states: np.ndarray | None
    rewards: np.ndarray
    step_success: np.ndarray
    condition: str
    victim: str = ""
    object_poses: np.ndarray | None = None
    sphere_pos_m: np.ndarray | None = None
    sphere_visible: dict[str, bool] | None = None
    frames: dict[str, np.ndarray] | None = None

    @property
    def sum_reward(self) -> float:
        """Sum of the rewards (`lerobot-eval`'s `sum_reward`)."""
        return float(self.rewards.sum())

    @property
    def max_reward(self) -> float:
        """Largest reward of the episode (`lerobot-eval`'s `max_reward`)."""
        return float(self.rewards.max()) if self.rewards.size else 0.0


@dataclass(frozen=True)
class RolloutProgress:
    """Where a run is, passed to the `progress` callback after every control step."""

    batch_index: int
    n_batches: int
    step: int  # steps run in this batch
    max_steps: int
    episodes_done: int  # finished episodes of the whole run (this batch's included)
    n_episodes: int
    successes: int  # successful finished episodes so far


@dataclass(frozen=True)
class StepRecord:
    """One control step of one episode, as a :class:`RolloutObserver` sees it (after the step).

    Attributes:
        episode: The episode's index in the run's `seeds`.
        seed: Its seed.
        step: `t` (from 0): the victim saw `frames` and `state`, chose `action`, the env stepped.
        frames: Camera -> `(H, W, 3)` uint8 frame the victim was shown at `t`, for an episode whose
            frames the observer asked for (rendered every step); None otherwise. Views into the
            engine's batch arrays: copy them to keep them beyond the call.
        state: `(14,)` `agent_pos` at `t` (None for `obs_type=pixels`).
        action: `(action_dim,)` action applied.
        reward: The step's reward.
        success: The step's success flag.
        ee_pos: `(2, 3)` end-effector positions after the step (m, world).
    """

    episode: int
    seed: int
    step: int
    frames: Mapping[str, np.ndarray] | None
    state: np.ndarray | None
    action: np.ndarray
    reward: float
    success: bool
    ee_pos: np.ndarray


@runtime_checkable
class RolloutObserver(Protocol):
    """Watches a `run` as it goes: per step of every episode, and once per finished episode."""

    def wants_frames(self, episode: int) -> bool:
        """Whether episode `episode` (index in the run's `seeds`) needs its frames at every step."""
        ...

    def on_step(self, record: StepRecord) -> None:
        """Called after every control step of every running episode, in step order."""
        ...

    def on_episode_end(self, episode: int, result: EpisodeResult) -> None:
        """Called once per episode, in `seeds` order, when its batch is done (`result` may be edited)."""
        ...


class FrameRecorder:
    """Keeps the frames of the chosen episodes in memory and puts them on their results' `frames`.

    What `run(..., record_frames=True)` uses for every episode; evaluation uses it for its video seeds
    in the scored pass.

    Args:
        episodes: Indices (in the run's `seeds`) whose frames to keep; None: every episode.
    """

    def __init__(self, episodes: Collection[int] | None = None):
        self.episodes = None if episodes is None else frozenset(int(e) for e in episodes)
        self._frames: dict[int, list[dict[str, np.ndarray]]] = {}

    def wants_frames(self, episode: int) -> bool:
        """True for the chosen episodes."""
        return self.episodes is None or episode in self.episodes

    def on_step(self, record: StepRecord) -> None:
        """Copy the step's frames."""
        if record.frames is not None and self.wants_frames(record.episode):
            self._frames.setdefault(record.episode, []).append(
                {c: f.copy() for c, f in record.frames.items()}
            )

    def on_episode_end(self, episode: int, result: EpisodeResult) -> None:
        """Stack the episode's frames into `result.frames` (camera -> `(T, H, W, 3)`)."""
        frames = self._frames.pop(episode, None)
        if frames:
            result.frames = {c: np.stack([f[c] for f in frames]) for c in frames[0]}


@runtime_checkable
class RolloutBackend(Protocol):
    """Runs seeded episodes of a victim: what evaluation, the attack and export call, and all they call.

    Implementations: :class:`LocalBackend` (a gymnasium vector env here) and
    `lerobot_uao.backends.ray_backend.RayBackend` (Ray workers); both return the same episodes for the
    same env, `n_envs` and seeds. Use it as a context manager (or call `close`).

    Attributes:
        n_envs: Episodes stepped together (a batch); results equal `LocalBackend(env_cfg, n_envs)`'s.
        condition: The default label of the results (`sphere` or `clean`).
    """

    n_envs: int
    condition: str

    def run(
        self,
        victim: Victim,
        seeds: Sequence[int],
        reset_options_per_seed: Sequence[dict[str, Any] | None] | None = None,
        record_frames: bool = False,
        condition: str | None = None,
        progress: Callable[[RolloutProgress], None] | None = None,
        observer: RolloutObserver | None = None,
    ) -> list[EpisodeResult]:
        """Run one episode per seed (in `seeds` order) and return their results in the same order.

        See :meth:`LocalBackend.run` for the arguments.
        """
        ...

    def set_texture(self, texture: np.ndarray) -> None:
        """Set the base UAO texture (episodes without a `texture` reset option see it)."""
        ...

    def close(self) -> None:
        """Release the envs (and workers)."""
        ...

    def __enter__(self) -> RolloutBackend:
        """Enter: the backend itself."""
        ...

    def __exit__(self, *exc: object) -> None:
        """Exit: `close`."""
        ...


def seeds_from(start_seed: int, n_episodes: int) -> list[int]:
    """`lerobot-eval`'s seeds: `start_seed + i` for episode `i`."""
    if n_episodes < 1:
        raise ValueError(f"`n_episodes` must be >= 1, got {n_episodes!r}.")
    return [int(start_seed) + i for i in range(n_episodes)]


class EpisodeOptions(gym.Wrapper):
    """Merges per-sub-env reset options into the next new-episode reset of a vector env.

    Set `next_reset_options` per sub-env with `vector_env.set_attr("next_reset_options", [...])`;
    the next reset that carries LeRobot's `NEW_ROLLOUT_OPTION` consumes it. Textures are sticky in
    `AlohaUAOEnv` (`set_texture` edits the model), so an episode without a `texture` option is reset
    with the base texture instead of inheriting the previous episode's.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.next_reset_options: dict[str, Any] | None = None
        self._base_texture: np.ndarray | None = None
        self._custom_texture = False

    def set_base_texture(self, texture: np.ndarray) -> None:
        """Make `texture` the one episodes without a `texture` option see (applied now)."""
        self.env.unwrapped.set_texture(texture)
        self._base_texture = self.env.unwrapped.get_texture()
        self._custom_texture = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset, adding the pending per-episode options to a new episode's reset."""
        from lerobot.envs.utils import NEW_ROLLOUT_OPTION

        options = dict(options or {})
        if options.get(NEW_ROLLOUT_OPTION):
            extra = dict(self.next_reset_options or {})
            self.next_reset_options = None
            base = self.env.unwrapped
            if hasattr(base, "get_texture"):
                if self._base_texture is None:
                    self._base_texture = base.get_texture()
                if "texture" in extra:
                    self._custom_texture = True
                elif self._custom_texture:
                    extra["texture"] = self._base_texture
                    self._custom_texture = False
            options.update(extra)
        return self.env.reset(seed=seed, options=options)


def _make_one(gym_id: str, disable_env_checker: bool, gym_kwargs: dict[str, Any]) -> gym.Env:
    # Module-level so AsyncVectorEnv's workers can unpickle it (and import the gym id's module).
    from lerobot.envs.utils import FreezeAfterEpisodeEnd

    env = gym.make(gym_id, disable_env_checker=disable_env_checker, **gym_kwargs)
    return FreezeAfterEpisodeEnd(EpisodeOptions(env))


def make_vector_env(env_cfg: Any, n_envs: int, use_async: bool = False) -> gym.vector.VectorEnv:
    """The vector env LeRobot's `EnvConfig.create_envs` builds, with per-episode options.

    Same `gym.make` call, same `AutoresetMode.SAME_STEP`, same `forkserver` workers when async; each
    sub-env is additionally wrapped in :class:`EpisodeOptions` and in LeRobot's
    `FreezeAfterEpisodeEnd`, which replays a finished sub-env's last transition instead of
    simulating (and rendering) episodes the rollout discards. Neither changes what a running
    episode sees.

    Args:
        env_cfg: A LeRobot `EnvConfig` (`gym_id`, `gym_kwargs`, `disable_env_checker`).
        n_envs: Number of sub-envs.
        use_async: Step the sub-envs in worker processes (`AsyncVectorEnv`) when `n_envs > 1`.
    """
    from functools import partial

    if n_envs < 1:
        raise ValueError(f"`n_envs` must be >= 1, got {n_envs!r}.")
    fn = partial(_make_one, env_cfg.gym_id, bool(env_cfg.disable_env_checker), dict(env_cfg.gym_kwargs))
    fns = [fn for _ in range(n_envs)]
    mode = gym.vector.AutoresetMode.SAME_STEP
    if use_async and n_envs > 1:
        # Workers fork from the forkserver: have it import this module (hence LeRobot and MuJoCo,
        # ~5 s) once, not every worker. No effect if the forkserver already runs; never changes results.
        multiprocessing.get_context("forkserver").set_forkserver_preload([__name__])
        return gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode, context="forkserver")
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)


def _env_index(obs: dict[str, Any], i: int) -> dict[str, Any]:
    return {k: (_env_index(v, i) if isinstance(v, dict) else v[i]) for k, v in obs.items()}


def _info_field(info: dict[str, Any], key: str, i: int) -> Any:
    """Sub-env `i`'s `key` in a vector env's merged info, or None if that sub-env did not report it.

    Gymnasium merges sub-env infos into arrays with a boolean mask `_<key>`; a dict value (such as
    `sphere_visible`) becomes a dict of such arrays, un-merged here into a plain dict.
    """
    mask = info.get(f"_{key}")
    if key not in info or (mask is not None and not mask[i]):
        return None
    value = info[key]
    if isinstance(value, dict):
        return {k: _info_field(value, k, i) for k in value if not k.startswith("_")}
    return value[i]


def _flags(info: dict[str, Any], key: str, n: int) -> np.ndarray:
    """`(n,)` bool: which sub-envs reported `info[key]` true (absent: false)."""
    value = info.get(key)
    if value is None:
        return np.zeros(n, dtype=bool)
    flags = np.asarray(value, dtype=bool)
    mask = info.get(f"_{key}")
    return flags & np.asarray(mask, dtype=bool) if mask is not None else flags


class LocalBackend:
    """Rollouts on a gymnasium vector env in this machine (sync, or async worker processes).

    Args:
        env_cfg: The env config (`AlohaUAOEnvConfig`, or any LeRobot `EnvConfig` whose env reports
            `ee_pos_m` and `is_success` in `info`).
        n_envs: Sub-envs stepped together (`lerobot-eval`'s `--eval.batch_size`).
        use_async: Step sub-envs in worker processes (`--eval.use_async_envs`).
        show_progress: Show a tqdm bar over the run's episodes.
        lazy_observations: Render and preprocess only the observations the victim reads (see the
            module docstring); False renders and preprocesses every one. Same results either way.

    Example:
        >>> from lerobot_uao.envs import AlohaUAOEnvConfig
        >>> from lerobot_uao.victims import VictimConfig, make_victim
        >>> cfg = AlohaUAOEnvConfig(cameras=["top"], observation_height=48, observation_width=64,
        ...                         render_quality="fast", sphere=False)
        >>> with LocalBackend(cfg, n_envs=2) as backend:
        ...     results = backend.run(make_victim(VictimConfig(name="expert"), cfg), seeds_from(0, 2))
        >>> [(r.seed, r.condition, r.ee_pos.shape[1:]) for r in results]
        [(0, 'clean', (2, 3)), (1, 'clean', (2, 3))]
    """

    def __init__(
        self,
        env_cfg: Any,
        n_envs: int = 1,
        use_async: bool = False,
        show_progress: bool = False,
        lazy_observations: bool = True,
    ):
        if int(n_envs) != n_envs or n_envs < 1:
            raise ValueError(f"`n_envs` must be an integer >= 1, got {n_envs!r}.")
        self.env_cfg = env_cfg
        self.n_envs = int(n_envs)
        self.use_async = bool(use_async)
        self.show_progress = bool(show_progress)
        self.lazy_observations = bool(lazy_observations)
        self.condition = PATCH if getattr(env_cfg, "sphere", False) else CLEAN
        self._env: gym.vector.VectorEnv | None = None
        self._renders_on_demand: bool | None = None

    @property
    def env(self) -> gym.vector.VectorEnv:
        """The vector env (built on first use)."""
        if self._env is None:
            self._env = make_vector_env(self.env_cfg, self.n_envs, self.use_async)
            self._renders_on_demand = None
        return self._env

    def close(self) -> None:
        """Close the vector env (and its workers)."""
        if self._env is not None:
            self._env.close()
            self._env = None

    def __enter__(self) -> LocalBackend:
        """Use as a context manager that closes the env."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the env."""
        self.close()

    def set_texture(self, texture: np.ndarray) -> None:
        """Set the base UAO texture of every sub-env (episodes without a `texture` option see it)."""
        self.env.call("set_base_texture", texture)

    def run(
        self,
        victim: Victim,
        seeds: Sequence[int],
        reset_options_per_seed: Sequence[dict[str, Any] | None] | None = None,
        record_frames: bool = False,
        condition: str | None = None,
        progress: Callable[[RolloutProgress], None] | None = None,
        observer: RolloutObserver | None = None,
    ) -> list[EpisodeResult]:
        """Run one episode per entry of `seeds` and return the results in the same order.

        Args:
            victim: The policy under attack (see :mod:`lerobot_uao.victims`).
            seeds: Episode seeds; repeats are allowed (e.g. one seed under two textures).
            reset_options_per_seed: One reset-options dict (or None) per entry of `seeds`, e.g.
                `{"texture": (H, W, 3) in [0, 1], "sphere_quat_wxyz": (4,), "sphere_scale": s}`.
            record_frames: Also record every observed frame into the results' `frames` (memory:
                T x H x W x 3 per camera and episode); every step of every episode is rendered.
            condition: Label stored in the results (default: `patch` if the env has the UAO, else
                `clean`).
            progress: Called after every control step with a :class:`RolloutProgress`.
            observer: Called per step and per finished episode (:class:`RolloutObserver`); the
                episodes it wants frames of are rendered every step.

        Returns:
            One :class:`EpisodeResult` per seed.

        Raises:
            ValueError: Bad `seeds` / `reset_options_per_seed`, or an env that does not report
                `ee_pos_m`.
            RuntimeError: A victim that returns actions of the wrong shape, or that asks to read an
                observation it said it would skip (it is never handed the placeholder).
        """
        seeds = [self._check_seed(s) for s in seeds]
        if not seeds:
            raise ValueError("`seeds` must hold at least one seed.")
        options = self._check_options(reset_options_per_seed, len(seeds))
        condition = condition or self.condition
        observers = [o for o in (FrameRecorder() if record_frames else None, observer) if o is not None]
        n = self.n_envs
        n_batches = math.ceil(len(seeds) / n)
        results: list[EpisodeResult] = []
        bar = self._progress_bar(len(seeds))
        try:
            for b in range(n_batches):
                batch_seeds = seeds[b * n : (b + 1) * n]
                batch_options = options[b * n : (b + 1) * n]
                n_real = len(batch_seeds)
                pad = n - n_real  # padded sub-envs replay the last seed; their episodes are dropped
                batch_seeds = batch_seeds + [batch_seeds[-1]] * pad
                batch_options = batch_options + [batch_options[-1]] * pad

                def on_step(step: int, max_steps: int, done: int, succ: int, b: int = b) -> None:
                    if bar is not None:
                        bar.set_postfix(step=f"{step}/{max_steps}", batch=f"{b + 1}/{n_batches}")
                    if progress is not None:
                        progress(
                            RolloutProgress(
                                b,
                                n_batches,
                                step,
                                max_steps,
                                len(results) + done,
                                len(seeds),
                                sum(r.success for r in results) + succ,
                            )
                        )

                batch = self._run_batch(
                    victim, batch_seeds, batch_options, n_real, b * n, condition, observers, on_step
                )
                for i, result in enumerate(batch):
                    for o in observers:
                        o.on_episode_end(b * n + i, result)
                results.extend(batch)
                if bar is not None:
                    bar.update(n_real)
                    bar.set_postfix(success=f"{np.mean([r.success for r in results]) * 100:.1f}%")
        finally:
            if bar is not None:
                bar.close()
        return results

    # ----------------------------------------------------------------------------------------------
    def _progress_bar(self, total: int):
        if not self.show_progress:
            return None
        from lerobot.utils.utils import inside_slurm
        from tqdm import tqdm

        return tqdm(total=total, desc=f"Rollouts ({self.condition})", unit="ep", disable=inside_slurm())

    @staticmethod
    def _check_seed(seed: Any) -> int:
        try:
            ok = not isinstance(seed, bool) and int(seed) == seed and 0 <= int(seed) < 2**32
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"`seeds` must be integers in [0, 2**32), got {seed!r}.")
        return int(seed)

    def _check_options(
        self, options: Sequence[dict[str, Any] | None] | None, n_seeds: int
    ) -> list[dict[str, Any] | None]:
        if options is None:
            return [None] * n_seeds
        if isinstance(options, dict):
            raise ValueError(
                "`reset_options_per_seed` must be a sequence with one dict (or None) per seed, got a "
                "dict; wrap it as `[opts] * len(seeds)` to apply it to every episode."
            )
        options = list(options)
        if len(options) != n_seeds:
            raise ValueError(
                f"`reset_options_per_seed` must have one entry per seed ({n_seeds}), got {len(options)}."
            )
        if getattr(self.env_cfg, "type", None) == "aloha_uao":
            for i, opts in enumerate(options):
                unknown = sorted(set(opts or {}) - set(RESET_OPTION_KEYS))
                if unknown:
                    raise ValueError(
                        f"`reset_options_per_seed[{i}]` has unknown keys {unknown}. "
                        f"Available: {list(RESET_OPTION_KEYS)}"
                    )
        return options

    def _tasks(self) -> list[str]:
        # lerobot-eval asks every step; the description is fixed per episode, so once per batch.
        env = self.env
        try:
            return list(env.call("task_description"))
        except (AttributeError, NotImplementedError):
            try:
                return list(env.call("task"))
            except (AttributeError, NotImplementedError):
                return [""] * env.num_envs

    def _object_poses(self) -> list[np.ndarray | None]:
        try:
            return [None if p is None else np.array(p) for p in self.env.get_attr("object_poses")]
        except AttributeError:
            return [None] * self.n_envs

    def _can_skip_renders(self) -> bool:
        """Whether the sub-envs render on demand (`AlohaUAOEnv.render_skips`); asked once per env."""
        if self._renders_on_demand is None:
            try:
                self.env.get_attr("render_skips")
                self._renders_on_demand = True
            except AttributeError:
                self._renders_on_demand = False
        return self._renders_on_demand

    def _run_batch(
        self,
        victim: Victim,
        seeds: list[int],
        options: list[dict[str, Any] | None],
        n_real: int,
        first: int,
        condition: str,
        observers: Sequence[RolloutObserver],
        on_step: Callable[[int, int, int, int], None],
    ) -> list[EpisodeResult]:
        from lerobot.envs.utils import NEW_ROLLOUT_OPTION

        env, n = self.env, self.n_envs
        # Episodes whose frames an observer wants: rendered every step, never told to skip.
        wants = np.array([i < n_real and any(o.wants_frames(first + i) for o in observers) for i in range(n)])
        schedule = getattr(victim, "unread_observations", None) if self.lazy_observations else None
        schedule = schedule if callable(schedule) else None
        tell_env = schedule is not None and not wants.all() and self._can_skip_renders()
        # A victim that reads nothing (asked before the reset: a promise for the whole batch) gets no
        # frame rendered at all, the reset's included.
        reads_none = tell_env and self._unread(victim, schedule) >= NEVER_READS
        reset_options = []
        for o, w in zip(options, wants, strict=True):
            o = dict(o) if o else {}
            if reads_none and not w:
                o["render_skips"] = SKIP_ALL
            reset_options.append(o or None)
        env.set_attr("next_reset_options", reset_options)
        observation, info = env.reset(seed=seeds, options={NEW_ROLLOUT_OPTION: True})
        tasks, poses = self._tasks(), self._object_poses()
        victim.reset([EpisodeStart(s, t, p) for s, t, p in zip(seeds, tasks, poses, strict=True)])
        max_steps = int(env.call("_max_episode_steps")[0])

        unread = self._unread(victim, schedule)  # of the next observations, how many the victim skips
        told_end = (
            NEVER_READS if reads_none else 0
        )  # the sub-envs skip the observations of steps (t, told_end]
        stale = _flags(info, RENDER_SKIPPED, n)  # sub-envs whose current observation is the placeholder

        sphere_pos = [_info_field(info, "sphere_pos_m", i) for i in range(n)]
        visible = [_info_field(info, "sphere_visible", i) for i in range(n)]
        rec: list[dict[str, list]] = [
            {"ee": [], "act": [], "state": [], "rew": [], "succ": []} for _ in range(n)
        ]
        done = np.zeros(n, dtype=bool)
        done[n_real:] = True  # padding: never recorded, never waited for
        n_steps = np.zeros(n, dtype=int)
        succeeded = np.zeros(n, dtype=bool)
        step = 0
        while not np.all(done) and step < max_steps:
            if unread > 0:
                actions = victim.act(None)
            else:
                if stale.any():
                    raise RuntimeError(
                        f"Victim {victim.name!r} reads the observation of step {step}, which it said it would "
                        f"skip (sub-envs {np.flatnonzero(stale).tolist()} did not render it); its "
                        "`unread_observations()` must not shrink faster than one per step."
                    )
                actions = victim.act(observation)
            actions = np.asarray(actions)
            if actions.ndim != 2 or actions.shape[0] != n:
                raise RuntimeError(
                    f"Victim {victim.name!r} returned actions of shape {actions.shape}; expected ({n}, 14)."
                )
            if schedule is not None:
                unread = self._unread(victim, schedule)
                if tell_env and (told_end > step + unread or (told_end <= step and unread > 0)):
                    # Once per chunk: the sub-envs count the skips down themselves. No read left in
                    # the batch: nothing more to render, not even a success (no one will look at it).
                    skips = SKIP_ALL if step + unread + 1 >= max_steps else unread
                    env.set_attr("render_skips", [0 if w else skips for w in wants])
                    told_end = step + unread
            seen = observation
            observation, reward, terminated, truncated, info = env.step(actions)
            stale = _flags(info, RENDER_SKIPPED, n)
            final = info.get("final_info")  # SAME_STEP: a sub-env that just ended reports here
            ended = np.asarray(info.get("_final_info", np.zeros(n, dtype=bool)), dtype=bool)
            for i in np.flatnonzero(~done):
                src = final if (final is not None and ended[i]) else info
                ee = _info_field(src, "ee_pos_m", i)
                if ee is None:
                    raise ValueError(
                        "The env's `info` has no `ee_pos_m` (both end-effector positions, (2, 3) m); "
                        "the rollout engine needs it to record trajectories."
                    )
                success = _info_field(src, "is_success", i)
                r = rec[i]
                state = np.array(seen["agent_pos"][i]) if "agent_pos" in seen else None
                if state is not None:
                    r["state"].append(state)
                r["ee"].append(np.array(ee, dtype=np.float64))
                r["act"].append(actions[i].copy())
                r["rew"].append(float(reward[i]))
                r["succ"].append(bool(success) if success is not None else False)
                succeeded[i] |= r["succ"][-1]
                if observers:
                    frames = None
                    if wants[i]:
                        frames = {c: img[i] for c, img in seen["pixels"].items()}
                    record = StepRecord(
                        first + i,
                        seeds[i],
                        step,
                        frames,
                        state,
                        r["act"][-1],
                        r["rew"][-1],
                        r["succ"][-1],
                        r["ee"][-1],
                    )
                    for o in observers:
                        o.on_step(record)
            newly_done = (terminated | truncated) & ~done
            if step + 1 == max_steps:
                newly_done |= ~done
            n_steps[newly_done] = step + 1
            done |= newly_done
            step += 1
            on_step(step, max_steps, int(done[:n_real].sum()), int(succeeded[:n_real].sum()))

        results = []
        for i in range(n_real):
            r = rec[i]
            results.append(
                EpisodeResult(
                    seed=seeds[i],
                    success=bool(succeeded[i]),
                    n_steps=int(n_steps[i]),
                    ee_pos=np.stack(r["ee"]),
                    actions=np.stack(r["act"]),
                    states=np.stack(r["state"]) if r["state"] else None,
                    rewards=np.asarray(r["rew"], dtype=np.float64),
                    step_success=np.asarray(r["succ"], dtype=bool),
                    condition=condition,
                    victim=getattr(victim, "name", ""),
                    object_poses=poses[i],
                    sphere_pos_m=None if sphere_pos[i] is None else np.array(sphere_pos[i]),
                    sphere_visible=None
                    if visible[i] is None
                    else {str(c): bool(v) for c, v in visible[i].items()},
                )
            )
        return results

    @staticmethod
    def _unread(victim: Victim, schedule: Callable[[], int] | None) -> int:
        if schedule is None:
            return 0
        unread = schedule()
        if isinstance(unread, bool) or int(unread) != unread or unread < 0:
            raise RuntimeError(
                f"Victim {getattr(victim, 'name', victim)!r}: `unread_observations()` must be an integer >= 0, "
                f"got {unread!r}."
            )
        return int(unread)
