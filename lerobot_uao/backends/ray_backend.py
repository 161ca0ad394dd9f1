"""Rollouts on Ray: a pool of actors, each with its own env and its own replica of the victim.

Needs the `ray` extra (`pip install 'lerobot-uao[ray]'`); nothing else in the package imports Ray.

Architecture::

    driver (this process)                               RolloutWorker i (a Ray actor, any node)
    RayBackend.run(victim, seeds, reset_options)
      textures -> ray.put, once per distinct texture     built once per worker and kept:
      seeds -> work items of `n_envs` seeds      ---->     env    LocalBackend(env_cfg, n_envs), in-process
      one item in flight per worker (ray.wait)             victim factory() (GPU when the actor has one)
      dead worker -> new actor, item rerun       <----   WorkItem -> LocalBackend.run -> [EpisodeResult]
      results put back in `seeds` order

**Same episodes as the local backend.** A work item is exactly one batch of
`LocalBackend(env_cfg, n_envs)`: the same seeds grouped the same way, a short last batch padded the same
way, run by `LocalBackend.run` itself inside the worker. An episode is a function of its seed and reset
options (object poses, UAO placement, Hard-mode scene; textures never leak from one episode into the
next, see :class:`lerobot_uao.rollout.EpisodeOptions`), and the victim is reset per batch, so a work
item's results do not depend on which worker ran it or what that worker ran before:
`RayBackend(env_cfg, ..., n_envs=k).run(...)` returns `LocalBackend(env_cfg, n_envs=k).run(...)`, seed
for seed (bit-identical actions for the scripted expert and ACT, tested). A stochastic policy (diffusion,
flow matching) needs `reseed_on_reset=True` (`--victim.reseed_on_reset=true`, the attack's default): without
it, it draws from its process's torch generator, whose state depends on the batches run before.

**Textures travel once.** Each distinct texture of a `run` (by identity, then by content) is put in
the object store once and work items carry its reference; an
:class:`~lerobot_uao.attack.augment.AugmentedTexture` (what the attack passes) ships its unaugmented
texture the same way and its augmentation as a few numbers, so an SPSA probe texture is shipped once
per `run` (one probe, one target), not once per episode. Env and victim configs are put once per
backend and victim; a worker fetches them only when it builds its env or victim replica.

**Lazy observations and observers.** Each worker runs its items with `lazy_observations` as the
backend was built with (the same episodes, see :mod:`lerobot_uao.rollout`). An observer's per-step
calls happen here, in the driver: the episodes it wants frames of come back with their frames and
are replayed to it step by step as their work item finishes (so its episodes arrive in the order the
items finish), and their frames are then dropped unless `record_frames` asked for them.

**A dead worker loses nothing.** A worker that dies (process killed, node lost, out of memory) fails
its in-flight item with `RayActorError`: the pool kills what is left of it, starts a replacement with
the same resources and reruns that item, up to `max_retries` times per item. Results are collected
per item, one list per item, so an item that ran twice is counted once; an error inside a worker (a
bad reset option, a victim that cannot be built) is not retried and is raised here.

Example:
    >>> from functools import partial
    >>> from lerobot_uao.envs import AlohaUAOEnvConfig
    >>> from lerobot_uao.victims import VictimConfig, make_victim
    >>> cfg = AlohaUAOEnvConfig(cameras=["top"], observation_height=48, observation_width=64,
    ...                         render_quality="fast", episode_length=100, sphere=False)
    >>> expert = partial(make_victim, VictimConfig(name="expert"), cfg)  # picklable, built per worker
    >>> with RayBackend(cfg, expert, n_workers=2) as backend:  # doctest: +SKIP
    ...     [(r.seed, r.success) for r in backend.run(None, [0, 1, 2])]
    [(0, True), (1, True), (2, True)]
"""

from __future__ import annotations

import hashlib
import logging
import os
import time
import uuid
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, is_dataclass, replace
from typing import Any

import numpy as np

try:
    import ray
    from ray.exceptions import (
        NodeDiedError,
        OutOfMemoryError,
        RayActorError,
        RayTaskError,
        WorkerCrashedError,
    )
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "The Ray backend needs Ray, which is not installed: pip install 'lerobot-uao[ray]'"
    ) from err

from lerobot_uao.rollout import (
    EpisodeResult,
    FrameRecorder,
    LocalBackend,
    RolloutObserver,
    RolloutProgress,
    StepRecord,
)
from lerobot_uao.victims import Victim

logger = logging.getLogger(__name__)

__all__ = [
    "RayBackend",
    "RayWorkerPool",
    "RemoteVictim",
    "RolloutWorker",
    "WorkItem",
    "WorkerLostError",
    "WorkerStartError",
]

# Registry string of this backend (`--backend.type=ray`).
NAME = "ray"
# A work item failed because its worker is gone (killed, crashed, out of memory, node lost): rerun it.
WORKER_LOST = (RayActorError, WorkerCrashedError, NodeDiedError, OutOfMemoryError)


class WorkerLostError(RuntimeError):
    """A work item lost its worker more often than `max_retries` allows."""


class WorkerStartError(ValueError):
    """The workers did not start: the cluster lacks the resources they ask for (or they crash at start)."""


# --------------------------------------------------------------------------------------------------
# What travels to the workers


@dataclass(frozen=True)
class _TextureSlot:
    """Stands for texture `index` of a work item's `texture_refs` in shipped reset options."""

    index: int


@dataclass
class WorkItem:
    """One batch of episodes for one worker: `LocalBackend(env, n_envs).run(victim, seeds, options)`.

    Object references sit in one-element lists, which Ray does not resolve on the way in: a worker
    fetches a config only when it builds that env or victim, and only the textures the item uses.
    """

    env_key: str
    env_ref: list[Any]  # [ObjectRef of the env config]
    n_envs: int
    victim_key: str
    victim_ref: list[Any]  # [ObjectRef of the victim factory]
    seeds: list[int]
    options: list[dict[str, Any] | None]  # textures replaced by _TextureSlot
    texture_refs: list[Any]  # the run's distinct textures (ObjectRefs)
    base_texture: _TextureSlot | None  # RayBackend.set_texture's texture, if any
    record_frames: bool
    condition: str
    lazy_observations: bool = True
    frames_for: list[int] = field(default_factory=list)  # item-local episodes whose frames come back


class _TextureShare:
    """Puts each distinct texture of one `run` in the object store once; swaps textures for slots."""

    def __init__(self) -> None:
        self.refs: list[Any] = []
        self._by_id: dict[int, tuple[np.ndarray, int]] = {}  # keeps the array alive: ids stay unique
        self._by_digest: dict[str, int] = {}

    def slot(self, texture: Any) -> _TextureSlot:
        arr = texture if isinstance(texture, np.ndarray) else np.asarray(texture)
        hit = self._by_id.get(id(texture))
        if hit is not None:
            return _TextureSlot(hit[1])
        h = hashlib.blake2b(np.ascontiguousarray(arr).view(np.uint8).reshape(-1), digest_size=16)
        digest = f"{arr.dtype.str}{arr.shape}{h.hexdigest()}"
        index = self._by_digest.get(digest)
        if index is None:
            index = len(self.refs)
            self.refs.append(ray.put(arr))
            self._by_digest[digest] = index
        self._by_id[id(texture)] = (texture, index)
        return _TextureSlot(index)

    def swap(self, options: dict[str, Any] | None) -> dict[str, Any] | None:
        if not options or "texture" not in options:
            return options
        tex = options["texture"]
        if isinstance(tex, np.ndarray):
            shipped = self.slot(tex)
        elif is_dataclass(tex) and isinstance(getattr(tex, "base_texture", None), np.ndarray):
            # A deferred texture (AugmentedTexture): ship its base once, the rest as is.
            shipped = replace(tex, base_texture=self.slot(tex.base_texture))
        else:
            shipped = tex
        return {**options, "texture": shipped}


def _unswap(options: dict[str, Any] | None, textures: dict[int, np.ndarray]) -> dict[str, Any] | None:
    if not options or "texture" not in options:
        return options
    tex = options["texture"]
    if isinstance(tex, _TextureSlot):
        tex = textures[tex.index]
    elif is_dataclass(tex) and isinstance(getattr(tex, "base_texture", None), _TextureSlot):
        tex = replace(tex, base_texture=textures[tex.base_texture.index])
    return {**options, "texture": tex}


def _slots(options: dict[str, Any] | None) -> list[int]:
    tex = (options or {}).get("texture")
    if isinstance(tex, _TextureSlot):
        return [tex.index]
    base = getattr(tex, "base_texture", None)
    return [base.index] if isinstance(base, _TextureSlot) else []


# --------------------------------------------------------------------------------------------------
# The worker


class RolloutWorker:
    """A Ray actor: keeps one env per backend and one replica of each victim, runs work items.

    Args:
        torch_threads: `torch.set_num_threads` for this worker (its CPU share).
    """

    def __init__(self, torch_threads: int = 1):
        if not ray.get_gpu_ids():
            # No GPU was granted: keep the replica off the node's GPUs even if CUDA could see them.
            os.environ["CUDA_VISIBLE_DEVICES"] = ""
        import torch

        import lerobot_uao  # noqa: F401  (MUJOCO_GL=egl before MuJoCo loads)

        torch.set_num_threads(max(1, int(torch_threads)))
        self._envs: dict[str, LocalBackend] = {}
        self._base_textures: dict[str, str] = {}  # env key -> ref of the base texture applied
        self._victims: dict[str, Victim] = {}

    def pid(self) -> int:
        """This worker's process id."""
        return os.getpid()

    def cpu_seconds(self) -> float:
        """CPU time this worker process has used (`time.process_time`), for benchmarks."""
        return time.process_time()

    def victim_name(self, victim_key: str, victim_ref: list[Any]) -> str:
        """Build (and keep) the victim, return its `name`."""
        return self._victim(victim_key, victim_ref).name

    def run(self, item: WorkItem) -> list[EpisodeResult]:
        """Run one work item; the results are in `item.seeds` order."""
        env = self._envs.get(item.env_key)
        if env is None:
            env = self._envs[item.env_key] = LocalBackend(ray.get(item.env_ref[0]), n_envs=item.n_envs)
        victim = self._victim(item.victim_key, item.victim_ref)
        needed = sorted({i for o in item.options for i in _slots(o)} | self._base_slot(item))
        textures = dict(zip(needed, ray.get([item.texture_refs[i] for i in needed]), strict=True))
        if item.base_texture is not None:
            ref_hex = item.texture_refs[item.base_texture.index].hex()
            if self._base_textures.get(item.env_key) != ref_hex:
                env.set_texture(textures[item.base_texture.index])
                self._base_textures[item.env_key] = ref_hex
        options = [_unswap(o, textures) for o in item.options]
        env.lazy_observations = item.lazy_observations
        recorder = FrameRecorder(item.frames_for) if item.frames_for and not item.record_frames else None
        return env.run(
            victim,
            item.seeds,
            options,
            record_frames=item.record_frames,
            condition=item.condition,
            observer=recorder,
        )

    def release(self, env_key: str) -> None:
        """Close and forget the env of a closed backend."""
        env = self._envs.pop(env_key, None)
        self._base_textures.pop(env_key, None)
        if env is not None:
            env.close()

    @staticmethod
    def _base_slot(item: WorkItem) -> set[int]:
        return set() if item.base_texture is None else {item.base_texture.index}

    def _victim(self, key: str, ref: list[Any]) -> Victim:
        if key not in self._victims:
            factory = ray.get(ref[0])
            self._victims[key] = factory()
        return self._victims[key]


# --------------------------------------------------------------------------------------------------
# The pool


class RemoteVictim:
    """A victim that lives on Ray workers: its name here, its replicas (built by `factory`) there.

    Pass it to :meth:`RayBackend.run` like any victim; it cannot act in this process. Made by
    :meth:`RayWorkerPool.remote_victim`.
    """

    def __init__(self, name: str, key: str, factory_ref: Any):
        self.name = name
        self.key = key
        self.factory_ref = factory_ref

    def reset(self, episodes: Sequence[Any]) -> None:
        """Not here: the workers run this victim."""
        raise RuntimeError(f"Victim {self.name!r} runs on Ray workers: pass it to a RayBackend's `run`.")

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        """Not here: the workers run this victim."""
        raise RuntimeError(f"Victim {self.name!r} runs on Ray workers: pass it to a RayBackend's `run`.")

    def __repr__(self) -> str:
        return f"RemoteVictim({self.name!r})"


class RayWorkerPool:
    """`n_workers` :class:`RolloutWorker` actors shared by every :class:`RayBackend` of a command.

    One pool per command, not per backend: the attack's clean and adversarial envs of every target
    then share the workers (and their victim replicas), and `gpus_per_worker` GPUs are asked for
    `n_workers` times in all.

    Args:
        n_workers: Rollout workers (actors).
        address: Ray cluster to connect to when Ray is not initialized yet (None: start one on this
            machine; `auto`; `HOST:6379`; `ray://HOST:10001`). Ignored if `ray.init` was already called.
        gpus_per_worker: GPUs each worker asks for (fractions share a GPU); 0 keeps policies on CPU.
        cpus_per_worker: CPUs each worker asks for (also its torch threads).
        max_retries: Reruns of a work item whose worker died, before :class:`WorkerLostError`.
        init_kwargs: More `ray.init` arguments when this pool starts Ray (e.g. `num_cpus`).
        start_timeout_s: Wait this long for every worker to start (None: do not wait here), then
            raise :class:`WorkerStartError`: a worker the cluster has no room for would wait forever.
    """

    def __init__(
        self,
        n_workers: int = 2,
        address: str | None = None,
        gpus_per_worker: float = 0.0,
        cpus_per_worker: float = 1.0,
        max_retries: int = 3,
        init_kwargs: dict[str, Any] | None = None,
        start_timeout_s: float | None = 300.0,
    ):
        if isinstance(n_workers, bool) or int(n_workers) != n_workers or n_workers < 1:
            raise ValueError(f"`n_workers` must be an integer >= 1, got {n_workers!r}.")
        if not gpus_per_worker >= 0:
            raise ValueError(f"`gpus_per_worker` must be >= 0, got {gpus_per_worker!r}.")
        if not cpus_per_worker > 0:
            raise ValueError(f"`cpus_per_worker` must be > 0, got {cpus_per_worker!r}.")
        if int(max_retries) != max_retries or max_retries < 0:
            raise ValueError(f"`max_retries` must be an integer >= 0, got {max_retries!r}.")
        self.max_retries = int(max_retries)
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            ray.init(address=address, **(init_kwargs or {}))
        elif address is not None:
            logger.info("Ray is already initialized: using that connection, not `address`=%r.", address)
        self._actor_cls = ray.remote(RolloutWorker).options(
            num_cpus=float(cpus_per_worker), num_gpus=float(gpus_per_worker), max_restarts=0
        )
        self._torch_threads = max(1, int(cpus_per_worker))
        self._actors = [self._new_actor() for _ in range(int(n_workers))]
        self.restarts = 0  # workers replaced after dying
        self.reruns = 0  # work items run again because their worker died
        self._wait_started(start_timeout_s, float(cpus_per_worker), float(gpus_per_worker))

    # ----------------------------------------------------------------------------------------------
    @property
    def n_workers(self) -> int:
        """Number of workers (constant: a dead one is replaced)."""
        return len(self._actors)

    @property
    def actors(self) -> list[Any]:
        """The current worker handles (a replacement takes its predecessor's place)."""
        return list(self._actors)

    def remote_victim(self, factory: Callable[[], Victim]) -> RemoteVictim:
        """Ship a victim factory to the workers and name the victim (a worker builds the first replica).

        Args:
            factory: A picklable zero-argument callable returning the victim, e.g.
                :class:`lerobot_uao.backends.VictimSpec` or `functools.partial(make_victim, ...)`;
                never a live policy (each worker builds its own replica, on its own device).
        """
        if not callable(factory):
            raise ValueError(
                f"`factory` must be a zero-argument callable returning a victim, got {factory!r}."
            )
        key, ref = uuid.uuid4().hex, ray.put(factory)
        name = self.call_any("victim_name", key, [ref])
        return RemoteVictim(name, key, ref)

    def call_any(self, method: str, *args: Any) -> Any:
        """`method(*args)` on one worker (replacing it if it died), for small questions."""
        for attempt in range(self.max_retries + 1):
            try:
                return ray.get(getattr(self._actors[0], method).remote(*args))
            except WORKER_LOST as err:
                self._replace(0, err)
                if attempt == self.max_retries:
                    raise WorkerLostError(f"Worker 0 died {attempt + 1} times answering {method!r}.") from err
            except RayTaskError as err:
                raise _cause(err) from err
        raise AssertionError("unreachable")  # pragma: no cover

    def run_items(
        self, items: Sequence[WorkItem], on_result: Callable[[int, list[EpisodeResult]], None] | None = None
    ) -> list[list[EpisodeResult]]:
        """Run every item, one in flight per worker; a dead worker's item is rerun on its replacement.

        Returns:
            One result list per item, in `items` order (each item counted exactly once).

        Raises:
            WorkerLostError: An item's worker died more than `max_retries` times.
        """
        results: list[list[EpisodeResult] | None] = [None] * len(items)
        pending = deque(range(len(items)))
        attempts = [0] * len(items)
        idle = deque(range(self.n_workers))
        in_flight: dict[Any, tuple[int, int]] = {}  # ObjectRef -> (item, worker slot)
        while pending or in_flight:
            while pending and idle:
                i, slot = pending.popleft(), idle.popleft()
                in_flight[self._actors[slot].run.remote(items[i])] = (i, slot)
            (ref,), _ = ray.wait(list(in_flight), num_returns=1)
            i, slot = in_flight.pop(ref)
            try:
                out = ray.get(ref)
            except WORKER_LOST as err:
                attempts[i] += 1
                self._replace(slot, err)  # also when giving up: the pool stays whole for the next run
                if attempts[i] > self.max_retries:
                    raise WorkerLostError(
                        f"The work item of seeds {items[i].seeds} lost its worker {attempts[i]} times "
                        f"(`max_retries`={self.max_retries}); last: {_one_line(err)}"
                    ) from err
                self.reruns += 1
                logger.warning(
                    "Rerunning seeds %s on the new worker %d (attempt %d).",
                    items[i].seeds,
                    slot,
                    attempts[i] + 1,
                )
                pending.appendleft(i)
                idle.appendleft(slot)
                continue
            except RayTaskError as err:
                raise _cause(err) from err
            if [r.seed for r in out] != list(items[i].seeds):
                raise RuntimeError(
                    f"Worker {slot} returned seeds {[r.seed for r in out]} for the item of seeds {items[i].seeds}."
                )
            results[i] = out
            idle.append(slot)
            if on_result is not None:
                on_result(i, out)
        return results  # type: ignore[return-value]  (every item has its list here)

    def release(self, env_key: str) -> None:
        """Let every worker close the env of a closed backend (fire and forget)."""
        for actor in self._actors:
            actor.release.remote(env_key)

    def close(self) -> None:
        """Stop the workers; shut Ray down if this pool started it."""
        for actor in self._actors:
            ray.kill(actor, no_restart=True)
        self._actors = []
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()

    def __enter__(self) -> RayWorkerPool:
        """Use as a context manager that stops the workers."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Stop the workers."""
        self.close()

    # ----------------------------------------------------------------------------------------------
    def _new_actor(self) -> Any:
        return self._actor_cls.remote(self._torch_threads)

    def _replace(self, slot: int, err: BaseException) -> None:
        logger.warning("Rollout worker %d died (%s); starting a replacement.", slot, _one_line(err)[:200])
        try:
            ray.kill(self._actors[slot], no_restart=True)
        except Exception:  # noqa: BLE001  (already gone, or its node is)
            logger.debug("kill of a dead worker failed", exc_info=True)
        self._actors[slot] = self._new_actor()
        self.restarts += 1

    def _wait_started(self, timeout_s: float | None, cpus: float, gpus: float) -> None:
        if timeout_s is None:
            return
        refs = [a.pid.remote() for a in self._actors]
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=timeout_s)
        try:
            ray.get(ready)  # a worker that crashed while starting raises here
        except WORKER_LOST as err:
            self.close()
            raise WorkerStartError(
                f"A Ray rollout worker died while starting: {_one_line(err)[:500]}"
            ) from err
        if len(ready) < len(refs):
            free = {k: v for k, v in ray.available_resources().items() if k in ("CPU", "GPU")}
            self.close()
            raise WorkerStartError(
                f"{len(refs) - len(ready)} of {len(refs)} Ray workers did not start within {timeout_s:.0f} s: "
                f"each asks for {cpus:g} CPU and {gpus:g} GPU and the cluster has {free} free. Lower "
                "`--backend.n_workers`, `--backend.cpus_per_worker` or `--backend.gpus_per_worker`, or add nodes."
            )


def _replay(observer: RolloutObserver, episode: int, result: EpisodeResult, keep_frames: bool) -> None:
    """An episode that ran on a worker, step by step to `observer`, then its end.

    The frames that came back only for the observer leave the result first (`keep_frames`: they were
    asked for with `record_frames`); the observer may put its own there at the episode's end.
    """
    frames = result.frames if observer.wants_frames(episode) else None
    if not keep_frames:
        result.frames = None
    for t in range(result.n_steps):
        observer.on_step(
            StepRecord(
                episode=episode,
                seed=result.seed,
                step=t,
                frames=None if frames is None else {c: f[t] for c, f in frames.items()},
                state=None if result.states is None else result.states[t],
                action=result.actions[t],
                reward=float(result.rewards[t]),
                success=bool(result.step_success[t]),
                ee_pos=result.ee_pos[t],
            )
        )
    observer.on_episode_end(episode, result)


def _cause(err: RayTaskError) -> BaseException:
    """The worker's own exception (a VictimError, a bad reset option, ...), so callers can catch it."""
    cause = getattr(err, "cause", None)
    return cause if isinstance(cause, Exception) else err


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split())


# --------------------------------------------------------------------------------------------------
# The backend


class RayBackend:
    """Rollouts on Ray workers; the same `run` contract and results as :class:`LocalBackend`.

    Args:
        env_cfg: The env config (`AlohaUAOEnvConfig`, or any LeRobot `EnvConfig` whose env reports
            `ee_pos_m` and `is_success`); each worker builds its own env from it.
        victim_factory: Picklable zero-argument callable that builds the victim a `run` without a
            :class:`RemoteVictim` runs (:class:`lerobot_uao.backends.VictimSpec`, or
            `functools.partial(make_victim, ...)`); each worker calls it once.
        n_workers: Workers of a pool this backend starts (ignored with `workers`).
        address: Ray cluster of a pool this backend starts (see :class:`RayWorkerPool`).
        gpus_per_worker: GPUs per worker of a pool this backend starts.
        cpus_per_worker: CPUs per worker of a pool this backend starts.
        max_retries: Reruns of an item whose worker died, for a pool this backend starts.
        n_envs: Sub-envs each worker steps together per work item; results equal
            `LocalBackend(env_cfg, n_envs)`'s.
        show_progress: Show a tqdm bar over the run's episodes.
        workers: A pool to share (closing this backend then leaves it running).
        init_kwargs: More `ray.init` arguments for a pool this backend starts.
        lazy_observations: The workers render and preprocess only the observations the victim reads
            (:class:`~lerobot_uao.rollout.LocalBackend`); same results either way.
    """

    name = NAME

    def __init__(
        self,
        env_cfg: Any,
        victim_factory: Callable[[], Victim] | None = None,
        n_workers: int = 2,
        address: str | None = None,
        gpus_per_worker: float = 0.0,
        cpus_per_worker: float = 1.0,
        max_retries: int = 3,
        n_envs: int = 1,
        show_progress: bool = False,
        workers: RayWorkerPool | None = None,
        init_kwargs: dict[str, Any] | None = None,
        lazy_observations: bool = True,
    ):
        if victim_factory is not None and not callable(victim_factory):
            raise ValueError(
                f"`victim_factory` must be a zero-argument callable returning a victim, got {victim_factory!r}."
            )
        # A LocalBackend that is never stepped: its argument checks (it builds no env until used).
        self._checks = LocalBackend(env_cfg, n_envs=n_envs)
        self.env_cfg = env_cfg
        self.n_envs = self._checks.n_envs
        self.condition = self._checks.condition
        self.show_progress = bool(show_progress)
        self.lazy_observations = bool(lazy_observations)
        self._owns_workers = workers is None
        self.workers = workers or RayWorkerPool(
            n_workers, address, gpus_per_worker, cpus_per_worker, max_retries, init_kwargs
        )
        self._env_key = uuid.uuid4().hex
        self._env_ref = ray.put(env_cfg)
        self._factory = victim_factory
        self._default_victim: RemoteVictim | None = None
        self._base_texture: np.ndarray | None = None
        self._warned_width = False

    @property
    def victim(self) -> RemoteVictim:
        """The victim `victim_factory` builds, as a :class:`RemoteVictim` (named by a worker)."""
        if self._default_victim is None:
            if self._factory is None:
                raise ValueError(
                    "This RayBackend has no `victim_factory`: pass a RemoteVictim (RayWorkerPool.remote_victim) to `run`."
                )
            self._default_victim = self.workers.remote_victim(self._factory)
        return self._default_victim

    def set_texture(self, texture: np.ndarray) -> None:
        """Set the base UAO texture (episodes without a `texture` option see it), as LocalBackend's."""
        self._base_texture = np.array(texture, copy=True)

    def close(self) -> None:
        """Drop this backend's envs on the workers (and stop the pool if this backend started it)."""
        if self._owns_workers:
            self.workers.close()
        elif self.workers.n_workers:
            self.workers.release(self._env_key)

    def __enter__(self) -> RayBackend:
        """Use as a context manager that closes the backend."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the backend."""
        self.close()

    def run(
        self,
        victim: Victim | None,
        seeds: Sequence[int],
        reset_options_per_seed: Sequence[dict[str, Any] | None] | None = None,
        record_frames: bool = False,
        condition: str | None = None,
        progress: Callable[[RolloutProgress], None] | None = None,
        observer: RolloutObserver | None = None,
    ) -> list[EpisodeResult]:
        """Run one episode per entry of `seeds` on the workers; results in `seeds` order.

        Args:
            victim: A :class:`RemoteVictim`, or None / a victim named like the one `victim_factory`
                builds (only its name is used here: the workers run their own replicas).
            seeds: Episode seeds; repeats are allowed.
            reset_options_per_seed: As :meth:`LocalBackend.run`; textures are shipped once each.
            record_frames: Also record every observed frame (they travel back through the object store).
            condition: Label stored in the results (default: `patch` if the env has the UAO, else `clean`).
            progress: Called after every finished work item with a :class:`RolloutProgress`.
            observer: Replayed here, step by step, per episode of each finished work item; the
                episodes it wants frames of are rendered every step on the workers.

        Returns:
            One :class:`EpisodeResult` per seed, equal to :meth:`LocalBackend.run`'s with `n_envs`.

        Raises:
            ValueError: Bad `seeds` / `reset_options_per_seed`, or a victim this backend cannot build.
            WorkerLostError: A work item's worker died more than `max_retries` times.
        """
        seeds = [LocalBackend._check_seed(s) for s in seeds]
        if not seeds:
            raise ValueError("`seeds` must hold at least one seed.")
        options = self._checks._check_options(reset_options_per_seed, len(seeds))
        remote = self._remote(victim)
        condition = condition or self.condition
        share = _TextureShare()
        shipped = [share.swap(o) for o in options]
        base = None if self._base_texture is None else share.slot(self._base_texture)
        n = self.n_envs
        items = [
            WorkItem(
                env_key=self._env_key,
                env_ref=[self._env_ref],
                n_envs=n,
                victim_key=remote.key,
                victim_ref=[remote.factory_ref],
                seeds=seeds[b : b + n],
                options=shipped[b : b + n],
                texture_refs=share.refs,
                base_texture=base,
                record_frames=bool(record_frames),
                condition=condition,
                lazy_observations=self.lazy_observations,
                frames_for=[]
                if observer is None
                else [i - b for i in range(b, min(b + n, len(seeds))) if observer.wants_frames(i)],
            )
            for b in range(0, len(seeds), n)
        ]
        if len(items) < self.workers.n_workers and len(seeds) > len(items) and not self._warned_width:
            self._warned_width = True
            logger.warning(
                "%d seeds make %d work item(s) of n_envs=%d for %d workers: a smaller n_envs "
                "(`--eval.batch_size`) spreads them over more workers.",
                len(seeds),
                len(items),
                n,
                self.workers.n_workers,
            )
        bar = self._progress_bar(len(seeds), condition)
        done = {"items": 0, "episodes": 0, "successes": 0}
        max_steps = int(getattr(self.env_cfg, "episode_length", 0) or 1)

        def on_result(index: int, out: list[EpisodeResult]) -> None:
            if observer is not None:
                for i, result in enumerate(out):
                    _replay(observer, index * n + i, result, keep_frames=bool(record_frames))
            done["items"] += 1
            done["episodes"] += len(out)
            done["successes"] += sum(r.success for r in out)
            if bar is not None:
                bar.update(len(out))
                bar.set_postfix(success=f"{done['successes'] / done['episodes'] * 100:.1f}%")
            if progress is not None:
                progress(
                    RolloutProgress(
                        done["items"] - 1,
                        len(items),
                        max_steps,
                        max_steps,
                        done["episodes"],
                        len(seeds),
                        done["successes"],
                    )
                )

        try:
            per_item = self.workers.run_items(items, on_result)
        finally:
            if bar is not None:
                bar.close()
        return [r for out in per_item for r in out]

    # ----------------------------------------------------------------------------------------------
    def _remote(self, victim: Victim | None) -> RemoteVictim:
        if isinstance(victim, RemoteVictim):
            return victim
        if self._factory is None:
            raise ValueError(
                f"RayBackend cannot run the live victim {getattr(victim, 'name', victim)!r}: workers build "
                "their own replicas. Pass `victim_factory=` (e.g. lerobot_uao.backends.VictimSpec) or a "
                "RemoteVictim from RayWorkerPool.remote_victim."
            )
        remote = self.victim
        name = getattr(victim, "name", None)
        if victim is not None and name != remote.name:
            raise ValueError(
                f"`victim` is {name!r}, but this backend's `victim_factory` builds {remote.name!r}; pass the "
                "matching victim, None, or its RemoteVictim (`backend.victim`)."
            )
        return remote

    def _progress_bar(self, total: int, condition: str):
        if not self.show_progress:
            return None
        from lerobot.utils.utils import inside_slurm
        from tqdm import tqdm

        desc = f"Rollouts ({condition}, ray x{self.workers.n_workers})"
        return tqdm(total=total, desc=desc, unit="ep", disable=inside_slurm())
