"""Build rollout backends from a `--backend` config; victims as picklable recipes for remote workers.

A command opens one :class:`BackendSession` from its `--backend` config and asks it for victims and
backends; the session decides where they live:

    with BackendSession(cfg.backend) as session:
        victim = session.victim(VictimSpec(cfg.victim, env_cfg, cfg.policy))  # built here, or on workers
        backend = session.make_backend(env_cfg, n_envs=cfg.eval.batch_size, use_async=...)
        results = backend.run(victim, seeds)

`local`: the victim is built in this process and the backend is a
:class:`~lerobot_uao.rollout.LocalBackend`. `ray`: one pool of Ray workers for the whole command
(every env and victim shares it: the attack's clean and adversarial envs of every target, without
asking for `n_workers x gpus_per_worker` GPUs per env), the victim a
:class:`~lerobot_uao.backends.ray_backend.RemoteVictim` whose replicas the workers build from the spec.
:func:`make_backend` is the one-backend form (a Ray backend then has its own pool).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from lerobot_uao.backends.configs import BackendConfig, LocalBackendConfig, RayBackendConfig
from lerobot_uao.rollout import LocalBackend, RolloutBackend
from lerobot_uao.victims import VictimConfig, make_victim

if TYPE_CHECKING:
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.configs import EnvConfig

    from lerobot_uao.victims import Victim

__all__ = ["BackendSession", "VictimSpec", "make_backend"]


@dataclass
class VictimSpec:
    """How to build a victim (`make_victim`'s arguments), picklable: a remote worker builds its own replica.

    Calling it builds the victim; the configs are copied first (`make_victim` fills in the policy's
    device and features), so one spec builds the same victim every time, in any process.

    Example:
        >>> from lerobot_uao.envs import AlohaUAOEnvConfig
        >>> VictimSpec(VictimConfig(name="expert"), AlohaUAOEnvConfig(cameras=["top"]))().name
        'expert'
    """

    # Shorthand (`expert`, `pi0`), rename map, device, reseeding, expert plan length.
    victim: VictimConfig
    # The env the victim runs in (features, processors; the scripted expert's task).
    env: EnvConfig
    # The `--policy.path` / `--policy.type` config; None for a shorthand victim.
    policy: PreTrainedConfig | None = None
    # Seed of random, numpy and torch right before building (LeRobot's `set_seed`), so a random-weight
    # policy (`--policy.type=...`) gets the same weights in every replica; None: the process's state.
    seed: int | None = None

    def __call__(self) -> Victim:
        """Build the victim (`make_victim`)."""
        if self.seed is not None:
            from lerobot.utils.random_utils import set_seed

            set_seed(int(self.seed))
        return make_victim(copy.deepcopy(self.victim), copy.deepcopy(self.env), copy.deepcopy(self.policy))


def _ray_backend_module():
    try:
        from lerobot_uao.backends import ray_backend
    except ImportError as err:
        if "lerobot-uao[ray]" in str(err):
            raise
        raise ImportError(
            f"The Ray backend cannot load: {err}. Install it with: pip install 'lerobot-uao[ray]'"
        ) from err
    return ray_backend


def _check_config(cfg: BackendConfig) -> None:
    if not isinstance(cfg, BackendConfig):
        raise ValueError(f"`backend` must be a BackendConfig (local or ray), got {type(cfg).__name__}.")
    if not isinstance(cfg, LocalBackendConfig | RayBackendConfig):
        raise ValueError(
            f"Backend {cfg.type!r} has no factory here. Available: {sorted(BackendConfig.get_known_choices())}"
        )


class BackendSession:
    """What one command's `--backend` opens: nothing for `local`, one pool of Ray workers for `ray`.

    Args:
        cfg: The backend config.
        init_kwargs: More `ray.init` arguments if the session starts Ray (ignored for `local`).
    """

    def __init__(self, cfg: BackendConfig, init_kwargs: dict[str, Any] | None = None):
        _check_config(cfg)
        self.cfg = cfg
        self.workers = None
        if isinstance(cfg, RayBackendConfig):
            self.workers = _ray_backend_module().RayWorkerPool(
                n_workers=cfg.n_workers,
                address=cfg.address,
                gpus_per_worker=cfg.gpus_per_worker,
                cpus_per_worker=cfg.cpus_per_worker,
                max_retries=cfg.max_retries,
                init_kwargs=init_kwargs,
            )

    def victim(self, spec: VictimSpec) -> Victim:
        """The victim `spec` describes: built here (local), or a `RemoteVictim` built by each worker (ray)."""
        return spec() if self.workers is None else self.workers.remote_victim(spec)

    def make_backend(
        self,
        env_cfg: Any,
        n_envs: int = 1,
        use_async: bool = False,
        show_progress: bool = False,
        lazy_observations: bool = True,
    ) -> RolloutBackend:
        """A backend for `env_cfg`: `LocalBackend(env_cfg, n_envs, use_async)`, or a `RayBackend` on the pool.

        On Ray, `n_envs` sub-envs per work item (the results are `LocalBackend(env_cfg, n_envs)`'s);
        `use_async` has no effect there (each worker steps its sub-envs in-process).
        `lazy_observations`: render and preprocess only the observations the victim reads (same results).
        """
        if self.workers is None:
            return LocalBackend(
                env_cfg,
                n_envs=n_envs,
                use_async=use_async,
                show_progress=show_progress,
                lazy_observations=lazy_observations,
            )
        ray_backend = _ray_backend_module()
        return ray_backend.RayBackend(
            env_cfg,
            n_envs=n_envs,
            show_progress=show_progress,
            workers=self.workers,
            lazy_observations=lazy_observations,
        )

    def close(self) -> None:
        """Stop the workers (Ray), if any."""
        if self.workers is not None:
            self.workers.close()
            self.workers = None

    def __enter__(self) -> BackendSession:
        """Use as a context manager that closes the session."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the session."""
        self.close()


def make_backend(
    backend_cfg: BackendConfig,
    env_cfg: Any,
    victim: VictimSpec | None = None,
    n_envs: int = 1,
    use_async: bool = False,
    show_progress: bool = False,
    lazy_observations: bool = True,
) -> RolloutBackend:
    """One backend from a `--backend` config (a Ray backend gets its own pool, stopped by its `close`).

    Args:
        backend_cfg: `LocalBackendConfig` or `RayBackendConfig`.
        env_cfg: The env config.
        victim: What the Ray workers build (`RayBackend.run(None, ...)` then runs it); unused locally,
            where the caller passes the victim it built to `run`.
        n_envs: Sub-envs stepped together (locally), or per work item (Ray): same results.
        use_async: Local sub-envs in worker processes.
        show_progress: A tqdm bar per run.
        lazy_observations: Render and preprocess only the observations the victim reads (same results).

    Returns:
        A :class:`~lerobot_uao.rollout.RolloutBackend`.
    """
    _check_config(backend_cfg)
    if isinstance(backend_cfg, LocalBackendConfig):
        return LocalBackend(
            env_cfg,
            n_envs=n_envs,
            use_async=use_async,
            show_progress=show_progress,
            lazy_observations=lazy_observations,
        )
    return _ray_backend_module().RayBackend(
        env_cfg,
        victim,
        n_workers=backend_cfg.n_workers,
        address=backend_cfg.address,
        gpus_per_worker=backend_cfg.gpus_per_worker,
        cpus_per_worker=backend_cfg.cpus_per_worker,
        max_retries=backend_cfg.max_retries,
        n_envs=n_envs,
        show_progress=show_progress,
        lazy_observations=lazy_observations,
    )
