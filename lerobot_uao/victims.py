"""Victims: the policies under attack, loaded the LeRobot way, plus the scripted non-visual control.

A victim maps a batch of raw vector-env observations to a batch of actions. Three kinds:

- any LeRobot policy, from a checkpoint (`--policy.path=<local dir or Hub id>`, resolved by
  :func:`resolve_policy_path`) or built from its type (`--policy.type=act`, random weights), with the
  checkpoint's pre/post processors and the env's (`make_env_pre_post_processors`);
- the `pi0` shorthand (:data:`SHORTHANDS`): a configurable default Pi0 checkpoint
  (:data:`DEFAULT_PI0_CHECKPOINT`) whose camera names are mapped onto the env's automatically;
- the shipped ACT victims (`act-aloha-uao`, top camera; `act-aloha-uao-3cam`, three cameras;
  `act-aloha-uao-independent`, top camera, trained apart from the first; :data:`SHIPPED_VICTIMS`):
  LeRobot checkpoints trained in this repository with `lerobot-train` (recipes
  `configs/train/act_aloha_uao_transfer_cube.json`; for the second one
  `configs/train/act_aloha_uao_transfer_cube_3cam_warm.json` started from the first one's weights by
  `tools/warm_start.py`; for the third `configs/train/act_aloha_uao_transfer_cube_independent.json`,
  its own demonstrations and initialization) and stored in the package; each one's `uao_env.json`
  names the task and scene it was trained in, which the shorthand puts ahead of the user's `--env.*` flags;
- the scripted expert (`expert`), which reads the episodes' initial object poses and never the
  pixels: its success must not move with the sphere, which makes it the experiments' control.

Observation keys. The env's cameras reach a policy as `observation.images.<camera>` (`top`,
`left_wrist`, `right_wrist`). A checkpoint trained with other names (openpi's `cam_high`,
`cam_left_wrist`, `cam_right_wrist`; `lerobot/pi0_base`'s `base_0_rgb`, ...) needs a rename map from
env keys to checkpoint keys, applied by LeRobot's `RenameObservationsProcessorStep`, exactly like
`lerobot-eval --rename_map`:

    {"observation.images.top": "observation.images.cam_high"}

The seam with the rollout engine (which imports this module, never the reverse): before each batch
of episodes the engine calls `victim.reset(episodes)` with one :class:`EpisodeStart` per sub-env
(seed, the task's language string, the initial object poses), then `victim.act(observation)` once
per control step with the vector env's raw observation batch.

Which observations a victim reads. `victim.unread_observations()` says how many of the next
observations `act` will not read, answered from the victim's own state: a chunked ACT or Pi0 that has
just predicted a 100-action chunk will not read the next 99 (it pops them from its action queue), a
temporally ensembled ACT or a Diffusion Policy (which keeps an observation history) reads every one,
the scripted expert none (:data:`NEVER_READS`). The engine then renders and preprocesses only the
observations that are read and calls `act(None)` for the others, whose action comes from the queue
exactly as `select_action` would give it. Policy types are looked up in
:data:`OBSERVATION_SCHEDULES`; a type not listed there, a policy whose processors this module does not
know to be stateless (or that reads the state every step, e.g. relative actions), and a victim without
`unread_observations` read every observation.

Example:
    >>> from lerobot_uao.envs import AlohaUAOEnvConfig
    >>> env_cfg = AlohaUAOEnvConfig(cameras=["top"])
    >>> victim = make_victim(VictimConfig(name="expert"), env_cfg)
    >>> victim.name
    'expert'
"""

from __future__ import annotations

import json
import logging
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.configs import EnvConfig
    from lerobot.policies.pretrained import PreTrainedPolicy

logger = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_PI0_CHECKPOINT",
    "NEVER_READS",
    "OBSERVATION_SCHEDULES",
    "SHORTHANDS",
    "EpisodeStart",
    "ExpertVictim",
    "PolicyVictim",
    "Victim",
    "VictimConfig",
    "VictimError",
    "VictimRef",
    "check_policy_features",
    "expand_policy_shorthand",
    "make_policy_victim",
    "make_victim",
    "register_observation_schedule",
    "resolve_policy_path",
    "resolve_victim_ref",
    "suggest_rename_map",
]

# The Hub checkpoint `--policy pi0` (`VictimConfig.name="pi0"`) resolves to; override it with
# `VictimConfig.pi0_checkpoint` (e.g. a local fine-tune on ALOHA sim).
DEFAULT_PI0_CHECKPOINT = "lerobot/pi0_base"
# Checkpoints shipped inside the package, by shorthand name (see `lerobot_uao/checkpoints/`).
# `act-aloha-uao` sees the top camera; `act-aloha-uao-3cam`, fine-tuned from it on all three cameras,
# is the victim of the visibility study; `act-aloha-uao-independent` (top camera, other demonstrations,
# other initialization seed, nothing shared with the first) is the victim of the transfer study.
SHIPPED_VICTIMS = {
    name: Path(__file__).parent / "checkpoints" / name
    for name in ("act-aloha-uao", "act-aloha-uao-3cam", "act-aloha-uao-independent")
}
# The scene a shipped checkpoint was trained in: `{field: value}` of `AlohaUAOEnvConfig`.
SHIPPED_ENV_FILE = "uao_env.json"
# Shorthand victim names: `pi0` loads `pi0_checkpoint`; the `act-aloha-uao*` names the shipped ACT
# checkpoints; `expert` is the scripted non-visual control.
SHORTHANDS = ("pi0", *SHIPPED_VICTIMS, "expert")
# Policy types whose models pad cameras absent from the batch with blank images (pi0 family, SmolVLA).
PADS_MISSING_CAMERAS = ("pi0", "pi05", "pi0_fast", "smolvla")
# The scripted expert's timings are written for gym-aloha's 400-step episodes.
EXPERT_PLAN_LENGTH = 400

_IMAGES_PREFIX = "observation.images."
# A Hub repo id: `namespace/name`, one slash, no leading `.`, `/` or `~` (anything else is a path).
_HUB_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")


class VictimError(ValueError):
    """A victim cannot be built from the given input; the message is one actionable line."""


@dataclass(frozen=True)
class EpisodeStart:
    """What a victim may know about one episode when it starts (nothing visual).

    Attributes:
        seed: The episode's seed.
        task_description: The task's language instruction (what LeRobot passes as `task`).
        object_poses: `(n_objects, 7)` initial object poses (xyz m, quaternion wxyz), or None if the
            env does not expose them.
    """

    seed: int
    task_description: str = ""
    object_poses: np.ndarray | None = None


@runtime_checkable
class Victim(Protocol):
    """The policy under attack, as the rollout engine drives it."""

    name: str

    def reset(self, episodes: Sequence[EpisodeStart]) -> None:
        """Start a batch of episodes, one `EpisodeStart` per sub-env (called after the env reset)."""
        ...

    def act(self, observation: dict[str, Any] | None) -> np.ndarray:
        """Map a raw vector-env observation batch to a `(B, 14)` action batch.

        `observation` is None only for a step the victim said it would not read
        (`unread_observations() > 0` just before the call).
        """
        ...

    def unread_observations(self) -> int:
        """How many of the next observations `act` will not read (0: it reads the next one).

        Optional: the engine treats a victim without this method as reading every observation. It is
        also asked once before each batch's `reset`: :data:`NEVER_READS` then promises that the victim
        reads nothing in that batch (not even the reset observation is rendered); any other answer
        given before `reset` is ignored.
        """
        ...


# `unread_observations()` of a victim that reads no observation at all (the scripted expert).
NEVER_READS = sys.maxsize


# --------------------------------------------------------------------------------------------------
# Which observations a LeRobot policy reads


def _rtc_enabled(policy: Any) -> bool:
    rtc = getattr(policy.config, "rtc_config", None)
    return rtc is not None and bool(getattr(rtc, "enabled", False))


def _queued(queue: Any) -> int:
    # A queue LeRobot renamed or dropped reads as empty: the policy then reads every observation.
    return len(queue) if queue is not None else 0


def _act_schedule(policy: Any) -> int:
    # Temporal ensembling predicts a chunk from every observation; chunked execution only when
    # `_action_queue` (filled with `n_action_steps` actions per prediction) is empty.
    if policy.config.temporal_ensemble_coeff is not None:
        return 0
    return _queued(getattr(policy, "_action_queue", None))


def _pi_schedule(policy: Any) -> int:
    # pi0, pi05, pi0_fast: `select_action` predicts when `_action_queue` is empty (RTC is refused there).
    return 0 if _rtc_enabled(policy) else _queued(getattr(policy, "_action_queue", None))


def _smolvla_schedule(policy: Any) -> int:
    # `select_action` predicts when `_queues[ACTION]` is empty; `adapt_to_pi_aloha` decodes the state
    # of every batch it is given, so that variant is stepped with every observation.
    if _rtc_enabled(policy) or getattr(policy.config, "adapt_to_pi_aloha", False):
        return 0
    return _queued(getattr(policy, "_queues", {}).get("action"))


def _every_observation(policy: Any) -> int:
    # Diffusion Policy: `select_action` pushes every observation into its `n_obs_steps` history.
    return 0


# Policy type (`config.type`) -> its schedule: the number of upcoming observations its `select_action`
# will not read, from the policy's own state. A type not listed here reads every observation.
OBSERVATION_SCHEDULES: dict[str, Callable[[Any], int]] = {
    "act": _act_schedule,
    "pi0": _pi_schedule,
    "pi05": _pi_schedule,
    "pi0_fast": _pi_schedule,
    "smolvla": _smolvla_schedule,
    "diffusion": _every_observation,
}

# Processor steps known to keep no state from one call to the next (qualified class names, exact
# classes only: a subclass may add state). A pipeline with any other step runs on every observation.
_STATELESS_STEPS = frozenset(
    {
        "lerobot.processor.rename_processor.RenameObservationsProcessorStep",
        "lerobot.processor.batch_processor.AddBatchDimensionProcessorStep",
        "lerobot.processor.device_processor.DeviceProcessorStep",
        "lerobot.processor.normalize_processor.NormalizerProcessorStep",
        "lerobot.processor.normalize_processor.UnnormalizerProcessorStep",
        "lerobot.processor.tokenizer_processor.TokenizerProcessorStep",
        "lerobot.processor.tokenizer_processor.ActionTokenizerProcessorStep",
        "lerobot.processor.newline_task_processor.NewLineTaskProcessorStep",
        "lerobot.policies.pi0.processor_pi0.Pi0NewLineProcessor",
        "lerobot.policies.pi05.processor_pi05.Pi05PrepareStateTokenizerProcessorStep",
        "lerobot.policies.pi0_fast.processor_pi0_fast.Pi0FastPrepareStateAndLanguageTokenizerProcessorStep",
        # Caches the last state for AbsoluteActionsProcessorStep, harmless while that one is disabled.
        "lerobot.processor.relative_action_processor.RelativeActionsProcessorStep",
        # Adds the state of the *current* observation to every action when enabled: then the policy
        # reads every observation's state (checked in `_every_step_reason`).
        "lerobot.processor.relative_action_processor.AbsoluteActionsProcessorStep",
    }
)


def register_observation_schedule(policy_type: str, schedule: Callable[[Any], int]) -> None:
    """Tell the rollout engine which observations a policy type's `select_action` reads.

    Args:
        policy_type: The policy's registered type (`config.type`), e.g. a plugin's `my_policy`.
        schedule: `schedule(policy) -> int`: how many of the next observations `select_action` will
            not read, from the policy's own state (e.g. `len(policy._action_queue)`); 0 means it
            reads the next one. Its `select_action` must then not touch the batch on those steps.

    Example:
        >>> register_observation_schedule("act", OBSERVATION_SCHEDULES["act"])
    """
    if not isinstance(policy_type, str) or not policy_type:
        raise ValueError(f"`policy_type` must be a policy type name, got {policy_type!r}.")
    if not callable(schedule):
        raise ValueError(f"`schedule` must be callable (policy -> int), got {schedule!r}.")
    OBSERVATION_SCHEDULES[policy_type] = schedule


def _every_step_reason(policy: Any, pipelines: Sequence[Any]) -> str | None:
    """Why `policy` must be stepped with every observation, or None if its schedule may skip some."""
    policy_type = getattr(policy.config, "type", None)
    if policy_type not in OBSERVATION_SCHEDULES:
        return f"policy type {policy_type!r} has no observation schedule (OBSERVATION_SCHEDULES)"
    for pipeline in pipelines:
        if getattr(pipeline, "before_step_hooks", None) or getattr(pipeline, "after_step_hooks", None):
            return f"processor pipeline {getattr(pipeline, 'name', '')!r} has step hooks"
        for step in getattr(pipeline, "steps", ()):
            cls = type(step)
            qualified = f"{cls.__module__}.{cls.__qualname__}"
            if qualified not in _STATELESS_STEPS:
                return f"processor step {cls.__name__} may keep state between observations"
            if cls.__name__ == "AbsoluteActionsProcessorStep" and getattr(step, "enabled", False):
                return "relative actions: every action is offset by the current observation's state"
    return None


# --------------------------------------------------------------------------------------------------
# LeRobot policies


class PolicyVictim:
    """A LeRobot policy with its processors, stepped exactly like `lerobot-eval`'s `rollout()`.

    Per step: `preprocess_observation` -> add `task` (the language string) -> env preprocessor ->
    policy preprocessor -> `select_action` (under `torch.inference_mode`) -> postprocessor -> env
    postprocessor -> numpy. A step whose observation the policy does not read (`act(None)`, see
    :meth:`unread_observations`) skips the observation's preprocessing: `select_action` pops the queued
    action without looking at its batch, and the postprocessors run as always.

    Args:
        policy: The policy (`PreTrainedPolicy`), already on its device.
        preprocessor: The policy's input pipeline (rename, batch, device, normalize, ...).
        postprocessor: The policy's output pipeline (unnormalize, to CPU).
        env_preprocessor: The env's observation pipeline (`make_env_pre_post_processors`).
        env_postprocessor: The env's action pipeline.
        name: Label recorded with every episode (default: the checkpoint path, else the policy type).
        use_amp: Run the step under `torch.autocast` on the policy's device (`--policy.use_amp`).
        reseed_on_reset: Reseed torch from the first episode's seed at every `reset`, so stochastic
            policies (diffusion, flow matching) draw the same noise in a clean and an adversarial
            run of the same seeds. Off by default: `lerobot-eval` seeds torch once per run.
    """

    def __init__(
        self,
        policy: PreTrainedPolicy,
        preprocessor: Any,
        postprocessor: Any,
        env_preprocessor: Any,
        env_postprocessor: Any,
        name: str | None = None,
        use_amp: bool = False,
        reseed_on_reset: bool = False,
    ):
        self.policy = policy
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self.env_preprocessor = env_preprocessor
        self.env_postprocessor = env_postprocessor
        cfg = policy.config
        self.name = name or (str(cfg.pretrained_path) if cfg.pretrained_path else cfg.type)
        self.use_amp = bool(use_amp)
        self.reseed_on_reset = bool(reseed_on_reset)
        self._tasks: list[str] | None = None
        # Why this policy must see every observation (None: its schedule says which ones it reads).
        self.every_step_reason = _every_step_reason(
            policy, [env_preprocessor, preprocessor, postprocessor, env_postprocessor]
        )
        self._schedule = None if self.every_step_reason else OBSERVATION_SCHEDULES[cfg.type]
        if self.every_step_reason:
            logger.info("%s reads every observation: %s.", self.name, self.every_step_reason)
        self.policy.eval()

    def reset(self, episodes: Sequence[EpisodeStart]) -> None:
        """Clear the policy's action queues and remember the episodes' task strings."""
        import torch

        if not episodes:
            raise ValueError("`episodes` must hold one EpisodeStart per sub-env, got none.")
        self.policy.eval()
        self.policy.reset()
        self._tasks = [e.task_description for e in episodes]
        if self.reseed_on_reset:
            torch.manual_seed(int(episodes[0].seed))

    def unread_observations(self) -> int:
        """How many of the next observations `act` will not read, from the policy's own queue.

        0 when it reads the next one: always for a policy of an unknown type, with temporal
        ensembling or an observation history, or with processors that may depend on every
        observation (:attr:`every_step_reason`).
        """
        if self._schedule is None:
            return 0
        return int(self._schedule(self.policy))

    def act(self, observation: dict[str, Any] | None) -> np.ndarray:
        """One control step for the batch (see the class docstring for the pipeline).

        Args:
            observation: The vector env's raw observation: `{"pixels": {cam: (B, H, W, 3) uint8},
                "agent_pos": (B, 14)}`; None for a step the policy does not read
                (`unread_observations() > 0`).

        Returns:
            `(B, action_dim)` float32 actions.

        Raises:
            RuntimeError: Called before `reset`, or without an observation the policy would read.
        """
        import torch
        from lerobot.envs.utils import preprocess_observation
        from lerobot.utils.constants import ACTION

        if self._tasks is None:
            raise RuntimeError("PolicyVictim.act called before reset(episodes).")
        if observation is None and self.unread_observations() == 0:
            raise RuntimeError(
                f"{self.name}: act(None) at a step whose observation the policy reads; pass the observation."
            )
        device = next(self.policy.parameters()).device
        amp = torch.autocast(device_type=device.type) if self.use_amp else nullcontext()
        with amp:
            if observation is None:
                batch: dict[str, Any] = {}  # select_action pops its queue without reading the batch
            else:
                batch = preprocess_observation(observation)
                batch["task"] = list(self._tasks)
                batch = self.env_preprocessor(batch)
                batch = self.preprocessor(batch)
            with torch.inference_mode():
                action = self.policy.select_action(batch)
            action = self.postprocessor(action)
            action = self.env_postprocessor({ACTION: action})[ACTION]
        action_np = action.to("cpu").numpy()
        if action_np.ndim != 2:
            raise RuntimeError(f"{self.name}: expected (batch, action_dim) actions, got {action_np.shape}.")
        return action_np


def _is_hub_id(path: str) -> bool:
    return bool(_HUB_ID.match(path)) and not Path(path).exists()


def resolve_policy_path(path: str | Path, cli_overrides: Sequence[str] | None = None) -> PreTrainedConfig:
    """Load a checkpoint's policy config from a local directory or a Hub id, as `--policy.path` does.

    Only `config.json` is read here (the weights load in :func:`make_policy_victim`), so a wrong path
    or a mismatched checkpoint fails in seconds, even for a 3B-parameter model.

    Args:
        path: A directory written by `save_pretrained` (config.json, model.safetensors,
            policy_preprocessor.json, ...) or a Hub repo id such as `lerobot/pi0_base`.
        cli_overrides: draccus overrides of config fields, e.g. `["--n_action_steps=10"]`.

    Returns:
        The policy config with `pretrained_path` set.

    Raises:
        VictimError: The path does not exist, is not a LeRobot checkpoint, or is a Hub id that
            cannot be fetched (offline, unknown repo).

    Example:
        In a `@parser.wrap()` pipeline config, as `EvalPipelineConfig.__post_init__` does::

            if path := parser.get_path_arg("policy"):
                self.policy = resolve_policy_path(path, parser.get_cli_overrides("policy"))
    """
    from huggingface_hub.errors import LocalEntryNotFoundError
    from lerobot import policies  # noqa: F401  (registers LeRobot's policy types, as lerobot-eval does)
    from lerobot.configs.parser import PLUGIN_DISCOVERY_SUFFIX
    from lerobot.configs.policies import PreTrainedConfig

    path_str = str(path)
    if not path_str:
        raise VictimError("`policy.path` is empty: pass a checkpoint directory or a Hub id.")
    # `--policy.discover_packages_path=<package>` (a third-party policy type) is LeRobot's plugin flag:
    # `parser.wrap` imports the package before parsing; it is no field of the policy's config.
    overrides = [o for o in cli_overrides or [] if o.split("=", 1)[0] != f"--{PLUGIN_DISCOVERY_SUFFIX}"]
    if _is_hub_id(path_str):
        try:
            cfg = PreTrainedConfig.from_pretrained(path_str, cli_overrides=overrides)
        except LocalEntryNotFoundError as err:
            raise VictimError(
                f"`policy.path` {path_str!r} is a Hub id, but the Hub cannot be reached (offline or no "
                f"network) and it is not in the local Hugging Face cache; there is no local directory "
                f"of that name either. Download it where there is network (`hf download {path_str}`) or "
                f"pass a local checkpoint directory."
            ) from err
        except FileNotFoundError as err:
            raise VictimError(
                f"`policy.path` {path_str!r} is neither a local directory nor a policy on the Hugging "
                f"Face Hub (no config.json there): check the spelling, or log in for a private repo."
            ) from err
        except ValueError as err:
            raise VictimError(
                f"`policy.path` {path_str!r} is not a LeRobot policy checkpoint: {_one_line(err)}"
            ) from err
    else:
        cfg = _load_local_config(Path(path_str).expanduser(), overrides)
    cfg.pretrained_path = Path(path_str)
    return cfg


def _load_local_config(directory: Path, overrides: list[str]) -> PreTrainedConfig:
    from lerobot.configs.policies import PreTrainedConfig

    shown = str(directory)
    if not directory.exists():
        raise VictimError(
            f"`policy.path` {shown!r} does not exist; pass a checkpoint directory (the "
            f"`pretrained_model` folder that training writes) or a Hub id like 'lerobot/pi0_base'."
        )
    if not directory.is_dir():
        raise VictimError(f"`policy.path` {shown!r} is a file; pass the checkpoint directory that holds it.")
    if not (directory / "config.json").is_file():
        nested = directory / "pretrained_model"
        hint = (
            f" It holds a `pretrained_model` checkpoint: pass `--policy.path={nested}`."
            if (nested / "config.json").is_file()
            else " A checkpoint is the folder `save_pretrained` writes (config.json, model.safetensors)."
        )
        raise VictimError(
            f"`policy.path` {shown!r} is not a LeRobot checkpoint: it has no config.json.{hint}"
        )
    try:
        raw = json.loads((directory / "config.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise VictimError(
            f"`policy.path` {shown!r} is not a LeRobot checkpoint: config.json is not JSON ({err})."
        ) from err
    if not isinstance(raw, dict) or "type" not in raw:
        raise VictimError(
            f"`policy.path` {shown!r} is not a LeRobot policy checkpoint: its config.json has no "
            f"policy `type` (is it a dataset, a patch or a transformers model?)."
        )
    known = sorted(PreTrainedConfig.get_known_choices())
    if raw["type"] not in known:
        raise VictimError(
            f"`policy.path` {shown!r} is a policy of type {raw['type']!r}, which is not registered. "
            f"Available: {known} (a plugin policy needs its `lerobot_policy_*` package installed)."
        )
    if not (directory / "model.safetensors").is_file():
        raise VictimError(
            f"`policy.path` {shown!r} is not a complete LeRobot checkpoint: it has no model.safetensors."
        )
    if not (directory / "policy_preprocessor.json").is_file():
        raise VictimError(
            f"`policy.path` {shown!r} has no policy_preprocessor.json (saved by LeRobot < 0.4): "
            f"migrate it with `python -m lerobot.processor.migrate_policy_normalization "
            f"--pretrained-path {shown}`."
        )
    try:
        return PreTrainedConfig.from_pretrained(str(directory), cli_overrides=overrides)
    except Exception as err:  # draccus reports bad fields with several exception types
        raise VictimError(
            f"`policy.path` {shown!r}: its config.json does not parse: {_one_line(err)}"
        ) from err


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split())


def _camera(key: str) -> str:
    return key.removeprefix(_IMAGES_PREFIX)


def _side(name: str) -> str | None:
    tokens = set(re.split(r"[^a-z]+", name.lower()))
    if "left" in tokens:
        return "left"
    if "right" in tokens:
        return "right"
    return None


def suggest_rename_map(provided: Sequence[str], missing: Sequence[str]) -> dict[str, str]:
    """Guess a rename map from the env's camera keys to the camera keys a checkpoint misses.

    Cameras are paired by side: a name with the token `left` (`left_wrist`, `cam_left_wrist`,
    `left_wrist_0_rgb`) goes with the other `left` name, likewise `right`; the remaining ones (`top`,
    `cam_high`, `base_0_rgb`) pair in order.

    Args:
        provided: Env image keys not used by the checkpoint, e.g. `["observation.images.top"]`.
        missing: Checkpoint image keys the env does not provide.

    Returns:
        `{env_key: checkpoint_key}` for the pairs found (possibly fewer than `missing`).

    Example:
        >>> suggest_rename_map(
        ...     ["observation.images.top", "observation.images.left_wrist"],
        ...     ["observation.images.cam_left_wrist", "observation.images.cam_high"],
        ... )
        {'observation.images.left_wrist': 'observation.images.cam_left_wrist', 'observation.images.top': 'observation.images.cam_high'}
    """
    free = list(provided)
    suggestion: dict[str, str] = {}
    for side in ("left", "right", None):
        wanted = [k for k in missing if _side(_camera(k)) == side]
        have = [k for k in free if _side(_camera(k)) == side]
        for src, dst in zip(have, wanted, strict=False):
            suggestion[src] = dst
            free.remove(src)
    return suggestion


def _env_policy_features(env_cfg: EnvConfig) -> dict:
    from lerobot.envs.utils import env_to_policy_features

    return env_to_policy_features(env_cfg)


def check_policy_features(
    policy_cfg: PreTrainedConfig,
    env_cfg: EnvConfig,
    rename_map: Mapping[str, str] | None = None,
    allow_missing_cameras: bool = False,
) -> None:
    """Check that the env, after `rename_map`, provides every observation the policy expects.

    Stricter than LeRobot's `validate_visual_features_consistency` (which accepts a policy that
    expects more cameras than the env has, then fails mid-rollout): every expected key must be
    provided, unless `allow_missing_cameras` and the policy pads absent cameras (pi0, pi05,
    pi0_fast, smolvla), in which case at least one camera must be present.

    Args:
        policy_cfg: The policy's config (its `input_features` are what it expects).
        env_cfg: The env's config (its `features` / `features_map` are what it provides).
        rename_map: Env observation key -> policy key.
        allow_missing_cameras: Let a padding policy run with a subset of its cameras.

    Raises:
        VictimError: Naming the missing keys, what the env provides and a suggested rename map.
    """
    from lerobot.configs import FeatureType

    rename_map = dict(rename_map or {})
    env_features = _env_policy_features(env_cfg)
    env_obs = {k: ft for k, ft in env_features.items() if ft.type is not FeatureType.ACTION}
    unknown = [k for k in rename_map if k not in env_obs]
    if unknown:
        raise VictimError(
            f"`rename_map` renames {unknown}, which the env does not provide (env keys: {sorted(env_obs)}); "
            f"its keys are env keys and its values the checkpoint's."
        )
    provided = {rename_map.get(k, k): ft for k, ft in env_obs.items()}
    expected = dict(policy_cfg.input_features or {})
    origin = policy_cfg.pretrained_path or f"type {policy_cfg.type!r}"
    # Vector sizes must agree, unless the policy pads them (pi0 family: `max_state_dim`, ...).
    pads = {FeatureType.STATE: "max_state_dim", FeatureType.ACTION: "max_action_dim"}
    expected_vectors = {k: ft for k, ft in expected.items() if ft.type is not FeatureType.VISUAL}
    expected_vectors.update(getattr(policy_cfg, "output_features", None) or {})
    for key, ft in expected_vectors.items():
        have = provided.get(key) if ft.type is not FeatureType.ACTION else env_features.get(key)
        if have is None or tuple(have.shape) == tuple(ft.shape) or hasattr(policy_cfg, pads.get(ft.type, "")):
            continue
        raise VictimError(
            f"The policy ({origin}) expects `{key}` of shape {tuple(ft.shape)}, the env has "
            f"{tuple(have.shape)} (a checkpoint for another robot?)."
        )
    missing = [k for k in expected if k not in provided]
    if not missing:
        return
    missing_visual = [k for k in missing if expected[k].type is FeatureType.VISUAL]
    missing_other = [k for k in missing if k not in missing_visual]
    present_visual = [k for k, ft in expected.items() if ft.type is FeatureType.VISUAL and k in provided]
    if (
        not missing_other
        and allow_missing_cameras
        and policy_cfg.type in PADS_MISSING_CAMERAS
        and present_visual
    ):
        logger.warning("%s runs without cameras %s (padded with blank images).", policy_cfg.type, missing)
        return
    unused = [
        k for k in env_obs if env_obs[k].type is FeatureType.VISUAL and rename_map.get(k, k) not in expected
    ]
    suggestion = {**rename_map, **suggest_rename_map(unused, missing_visual)}
    msg = (
        f"The policy ({origin}) expects observation keys the env does not provide: {missing}. "
        f"The env provides {sorted(provided)}"
        + (f" after `rename_map`={rename_map}" if rename_map else "")
        + "."
    )
    if suggestion and suggestion != rename_map:
        msg += f" Map the env's cameras onto the checkpoint's with `--rename_map='{json.dumps(suggestion)}'`"
        msg += (
            "."
            if len(suggestion) - len(rename_map) == len(missing_visual)
            else ", and observe the other cameras with `--env.cameras`."
        )
    elif missing_visual:
        msg += " Observe more cameras with `--env.cameras` and map them with `--rename_map`."
    if missing_other:
        msg += f" Non-camera keys {missing_other} cannot be renamed into existence: this env cannot drive it."
    elif policy_cfg.type in PADS_MISSING_CAMERAS and present_visual:
        msg += " (This policy pads absent cameras: `allow_missing_cameras=true` runs it as is.)"
    raise VictimError(msg)


def _set_rename_map(preprocessor: Any, rename_map: dict[str, str]) -> None:
    """Put `rename_map` in the pipeline's rename step (inserting one first if it has none)."""
    from lerobot.processor.rename_processor import RenameObservationsProcessorStep

    for step in preprocessor.steps:
        if isinstance(step, RenameObservationsProcessorStep):
            step.rename_map = dict(rename_map)
            return
    preprocessor.steps.insert(0, RenameObservationsProcessorStep(rename_map=dict(rename_map)))


def make_policy_victim(
    policy_cfg: PreTrainedConfig,
    env_cfg: EnvConfig,
    rename_map: Mapping[str, str] | None = None,
    device: str | None = None,
    allow_missing_cameras: bool = False,
    name: str | None = None,
    reseed_on_reset: bool = False,
) -> PolicyVictim:
    """Build a LeRobot policy victim as `lerobot-eval` does (`make_policy`, `make_pre_post_processors`).

    With `policy_cfg.pretrained_path` set (from :func:`resolve_policy_path`) the weights and the
    saved processors are loaded; otherwise the policy is built from its type with random weights and
    fresh processors (features from the env, renamed by `rename_map`).

    Args:
        policy_cfg: The policy config (`--policy.path` resolved, or `--policy.type` built).
        env_cfg: The env the policy will run in.
        rename_map: Env observation key -> checkpoint key, e.g.
            `{"observation.images.top": "observation.images.cam_high"}`.
        device: Torch device; default CUDA when present (`auto_select_torch_device`), else the best
            available, overriding the device the checkpoint was saved with.
        allow_missing_cameras: See :func:`check_policy_features`.
        name: The victim's label (default: the checkpoint path or the policy type).
        reseed_on_reset: See :class:`PolicyVictim`.

    Returns:
        The victim, in eval mode.

    Raises:
        VictimError: Feature mismatch, or weights that cannot be fetched or do not fit.
    """
    from huggingface_hub.errors import LocalEntryNotFoundError
    from lerobot.configs import FeatureType
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.utils.device_utils import auto_select_torch_device

    rename_map = dict(rename_map or {})
    policy_cfg.device = device or auto_select_torch_device().type
    if not policy_cfg.input_features:
        # Built from its type: expect exactly what the env provides, under the renamed keys.
        check_policy_features(policy_cfg, env_cfg, rename_map)  # validates the map's keys
        policy_cfg.input_features = {
            rename_map.get(k, k): ft
            for k, ft in _env_policy_features(env_cfg).items()
            if ft.type is not FeatureType.ACTION
        }
    check_policy_features(policy_cfg, env_cfg, rename_map, allow_missing_cameras)
    origin = str(policy_cfg.pretrained_path) if policy_cfg.pretrained_path else policy_cfg.type
    try:
        policy = make_policy(cfg=policy_cfg, env_cfg=env_cfg, rename_map=rename_map or None)
        preprocessor, postprocessor = make_pre_post_processors(
            policy_cfg=policy_cfg,
            pretrained_path=policy_cfg.pretrained_path,
            preprocessor_overrides={
                "device_processor": {"device": str(policy.config.device)},
                "rename_observations_processor": {"rename_map": rename_map},
            },
        )
    except LocalEntryNotFoundError as err:
        raise VictimError(
            f"The weights of `policy.path` {origin!r} are not in the local Hugging Face cache and the Hub "
            f"cannot be reached (offline or no network): download them with `hf download {origin}`."
        ) from err
    except RuntimeError as err:
        if "size mismatch" in str(err) or "Error(s) in loading state_dict" in str(err):
            raise VictimError(
                f"The weights of {origin!r} do not fit the env's features (a different action or state "
                f"size?): {_one_line(err)[:300]}"
            ) from err
        raise
    if not policy_cfg.pretrained_path:
        _set_rename_map(preprocessor, rename_map)  # LeRobot applies overrides to loaded pipelines only
    env_preprocessor, env_postprocessor = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy_cfg)
    return PolicyVictim(
        policy,
        preprocessor,
        postprocessor,
        env_preprocessor,
        env_postprocessor,
        name=name,
        use_amp=bool(getattr(policy_cfg, "use_amp", False)),
        reseed_on_reset=reseed_on_reset,
    )


# --------------------------------------------------------------------------------------------------
# The scripted expert (control)


class ExpertVictim:
    """The scripted expert as a victim: plans each episode from its initial object poses only.

    It never reads the observation, so the sphere cannot change its actions: with the same seeds its
    actions, and hence its success, are identical with and without the UAO (the control).

    Args:
        task: `transfer_cube` or `insertion`.
        plan_length: Control steps the script is timed over (its reference is 400, gym-aloha's
            episode). Episodes shorter than the plan stop part-way; longer ones hold the last action.
    """

    name = "expert"

    def __init__(self, task: str, plan_length: int = EXPERT_PLAN_LENGTH):
        from lerobot_uao.envs.expert import ScriptedExpert

        self.task = task
        self._expert = ScriptedExpert(task, episode_length=plan_length)
        self._plans: np.ndarray | None = None  # (B, plan_length, 14)
        self._step = 0

    def reset(self, episodes: Sequence[EpisodeStart]) -> None:
        """Plan every episode of the batch from its `object_poses`."""
        if not episodes:
            raise ValueError("`episodes` must hold one EpisodeStart per sub-env, got none.")
        missing = [e.seed for e in episodes if e.object_poses is None]
        if missing:
            raise VictimError(
                f"The scripted expert needs each episode's `object_poses`; the env gave none for seeds "
                f"{missing} (it must expose `object_poses` after reset, as AlohaUAOEnv does)."
            )
        self._plans = np.stack([self._expert.plan(e.object_poses) for e in episodes])
        self._step = 0

    def unread_observations(self) -> int:
        """The expert reads no observation: :data:`NEVER_READS`."""
        return NEVER_READS

    def act(self, observation: dict[str, Any] | None) -> np.ndarray:
        """The planned `(B, 14)` actions of the current step (the observation is ignored)."""
        if self._plans is None:
            raise RuntimeError("ExpertVictim.act called before reset(episodes).")
        t = min(self._step, self._plans.shape[1] - 1)
        self._step += 1
        return self._plans[:, t].copy()


# --------------------------------------------------------------------------------------------------
# Configuration and dispatch


@dataclass
class VictimConfig:
    """How to build the victim besides `--policy.path` / `--policy.type` (pipeline configs embed it)."""

    # Shorthand victim: `pi0` (the checkpoint in `pi0_checkpoint`) or `expert` (the scripted,
    # non-visual control). Unset: the policy comes from `--policy.path` or `--policy.type`.
    name: str | None = None
    # Hub id or local directory that `name=pi0` loads.
    pi0_checkpoint: str = DEFAULT_PI0_CHECKPOINT
    # Env observation key -> checkpoint key, e.g. {"observation.images.top": "observation.images.cam_high"}.
    # With `name=pi0` and no map, the env's cameras are mapped onto the checkpoint's by side.
    rename_map: dict[str, str] = field(default_factory=dict)
    # Torch device (default: CUDA when present, else the best available).
    device: str | None = None
    # Let pi0 / pi05 / pi0_fast / smolvla run with a subset of their cameras (absent ones are padded).
    allow_missing_cameras: bool = False
    # Reseed torch per batch from its first seed, so stochastic policies pair clean and UAO runs.
    reseed_on_reset: bool = False
    # Control steps the scripted expert's plan spans (>= 100; default: the env's `episode_length`,
    # or 400 if that is shorter than 100).
    expert_plan_length: int | None = None

    def __post_init__(self):
        if self.name is not None and self.name not in SHORTHANDS:
            raise VictimError(f"Victim {self.name!r} is not known. Available: {list(SHORTHANDS)}")
        if self.expert_plan_length is not None and self.expert_plan_length < 100:
            raise VictimError(f"`expert_plan_length` must be >= 100, got {self.expert_plan_length!r}.")


def make_victim(
    cfg: VictimConfig, env_cfg: EnvConfig, policy_cfg: PreTrainedConfig | None = None
) -> PolicyVictim | ExpertVictim:
    """Build the victim a pipeline config asks for.

    Args:
        cfg: The victim options (shorthand, rename map, device, ...).
        env_cfg: The env config.
        policy_cfg: The `--policy.path` / `--policy.type` config; required unless `cfg.name` is set.

    Returns:
        The victim.

    Raises:
        VictimError: Conflicting or missing choices, or any loading error (one line each).
    """
    if cfg.name is not None and policy_cfg is not None:
        raise VictimError(f"Both `victim.name`={cfg.name!r} and a `--policy` are given; pass one of them.")
    if cfg.name == "expert":
        task = getattr(env_cfg, "task", None)
        plan_length = cfg.expert_plan_length
        if plan_length is None:
            episode_length = int(getattr(env_cfg, "episode_length", EXPERT_PLAN_LENGTH))
            plan_length = episode_length if episode_length >= 100 else EXPERT_PLAN_LENGTH
        try:
            return ExpertVictim(task, plan_length=plan_length)
        except (ValueError, FileNotFoundError) as err:
            raise VictimError(f"The scripted expert cannot run task {task!r}: {_one_line(err)}") from err
    rename_map = dict(cfg.rename_map)
    name = None
    if cfg.name in SHIPPED_VICTIMS:
        policy_cfg = resolve_policy_path(shipped_checkpoint(cfg.name))
        name = cfg.name  # its records name the shorthand, not this install's directory
    if cfg.name == "pi0":
        policy_cfg = resolve_policy_path(cfg.pi0_checkpoint)
        if not rename_map:
            rename_map = _auto_rename_map(policy_cfg, env_cfg)
            logger.info("pi0: rename map %s", rename_map)
    if policy_cfg is None:
        raise VictimError(
            "No victim given: pass `--policy.path=<checkpoint dir or Hub id>`, `--policy.type=<type>`, "
            f"or a shorthand `--policy <{'|'.join(SHORTHANDS)}>`."
        )
    return make_policy_victim(
        policy_cfg,
        env_cfg,
        rename_map=rename_map,
        device=cfg.device,
        allow_missing_cameras=cfg.allow_missing_cameras,
        name=name,
        reseed_on_reset=cfg.reseed_on_reset,
    )


def _auto_rename_map(policy_cfg: PreTrainedConfig, env_cfg: EnvConfig) -> dict[str, str]:
    from lerobot.configs import FeatureType

    expected = [k for k, ft in (policy_cfg.input_features or {}).items() if ft.type is FeatureType.VISUAL]
    env_visual = [k for k, ft in _env_policy_features(env_cfg).items() if ft.type is FeatureType.VISUAL]
    unused = [k for k in env_visual if k not in expected]
    missing = [k for k in expected if k not in env_visual]
    return suggest_rename_map(unused, missing)


def shipped_checkpoint(name: str) -> Path:
    """The directory of the shipped checkpoint `name` (a key of :data:`SHIPPED_VICTIMS`).

    Raises:
        VictimError: Unknown name, or the checkpoint's files are missing from this install.
    """
    if name not in SHIPPED_VICTIMS:
        raise VictimError(f"No shipped checkpoint {name!r}. Available: {list(SHIPPED_VICTIMS)}")
    path = SHIPPED_VICTIMS[name]
    if not (path / "model.safetensors").is_file() or not (path / "config.json").is_file():
        raise VictimError(
            f"The shipped checkpoint {name!r} is missing from {path} (model.safetensors, config.json): "
            f"reinstall lerobot-uao from a full clone, or pass `--policy.path=<checkpoint dir>`."
        )
    return path


def checkpoint_scene(checkpoint: Path) -> dict[str, Any]:
    """`{field: value}` of the `AlohaUAOEnvConfig` a packaged checkpoint was trained in.

    Read from the directory's `uao_env.json` (task, cameras, resolution, rendering, sphere), which
    `tools/package_victim.py` writes; `{}` if it has none. The package's reader of that file: the
    `--policy` shorthand (:func:`shipped_env_flags`) and `tools/eval_victim.py` both use it.

    Raises:
        VictimError: The file is not a JSON object.
    """
    env_file = Path(checkpoint) / SHIPPED_ENV_FILE
    if not env_file.is_file():
        return {}
    try:
        scene = json.loads(env_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise VictimError(f"{env_file} is not JSON ({err}): restore it from the repository.") from err
    if not isinstance(scene, dict):
        raise VictimError(f"{env_file} must hold a JSON object of env fields, got {type(scene).__name__}.")
    return scene


def shipped_env_flags(name: str) -> list[str]:
    """`--env.<field>=<value>` flags of the scene the shipped checkpoint `name` was trained in."""
    return checkpoint_env_flags(shipped_checkpoint(name))


def checkpoint_env_flags(checkpoint: Path) -> list[str]:
    """`--env.<field>=<value>` flags of :func:`checkpoint_scene` (any packaged checkpoint directory)."""
    flags = []
    for key, value in checkpoint_scene(checkpoint).items():
        if isinstance(value, list):
            value = "[" + ",".join(str(v) for v in value) + "]"
        elif isinstance(value, bool):
            value = str(value).lower()
        flags.append(f"--env.{key}={value}")
    return flags


def expand_policy_shorthand(argv: Sequence[str]) -> list[str]:
    """Rewrite `--policy pi0` / `--policy=expert` into `--victim.name=...` for a draccus parser.

    Other arguments (`--policy.path=...`, `--policy.type=...`) pass through unchanged. A shipped
    checkpoint (`--policy act-aloha-uao`) also puts the `--env.*` flags of the scene it was trained in
    first, so that the user's own `--env.*` flags, which come later, still override them.

    Example:
        >>> expand_policy_shorthand(["--policy", "pi0", "--env.type=aloha_uao"])
        ['--victim.name=pi0', '--env.type=aloha_uao']
    """
    out: list[str] = []
    env_flags: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        arg = args[i]
        value = None
        if arg == "--policy" and i + 1 < len(args):
            value, i = args[i + 1], i + 2
        elif arg.startswith("--policy="):
            value, i = arg.split("=", 1)[1], i + 1
        else:
            out.append(arg)
            i += 1
            continue
        if value not in SHORTHANDS:
            raise VictimError(
                f"`--policy {value}` is not a shorthand. Available: {list(SHORTHANDS)}; otherwise pass "
                f"`--policy.path=<checkpoint dir or Hub id>` or `--policy.type=<type>`."
            )
        out.append(f"--victim.name={value}")
        if value in SHIPPED_VICTIMS:
            env_flags = shipped_env_flags(value)
    return [*env_flags, *out]


# --------------------------------------------------------------------------------------------------
# Several victims in one run (`lerobot-uao attack --victims=[...]`)


@dataclass(frozen=True)
class VictimRef:
    """One entry of a list of victims, resolved: its label, how to build it, the scene it was trained in.

    Attributes:
        label: The victim's name in target names, logs and the patch card: the shorthand, or the
            checkpoint directory's name (`results/insertion_victim_long` -> `insertion_victim_long`).
        name: The shorthand (`VictimConfig.name`), or None for a checkpoint.
        policy: The checkpoint's policy config (:func:`resolve_policy_path`), or None for a shorthand.
        scene: `{field: value}` of the `AlohaUAOEnvConfig` it was trained in (:func:`checkpoint_scene`;
            `{}` for `expert`, `pi0` and Hub ids, which run in the run's own `--env`).
        spec: The entry as given.
    """

    label: str
    name: str | None
    policy: Any
    scene: Mapping[str, Any]
    spec: str


def resolve_victim_ref(spec: str, where: str = "victims") -> VictimRef:
    """Resolve one entry of a victims list: a shorthand (:data:`SHORTHANDS`) or a checkpoint dir / Hub id.

    Only config files are read (the weights load when the victim is built), so a wrong entry fails in
    seconds.

    Args:
        spec: `act-aloha-uao`, `act-aloha-uao-3cam`, `expert`, `pi0`, ..., a local checkpoint directory
            (`results/insertion_victim_long`) or a Hub id.
        where: The field the entry came from, for error messages (`victims[2]`).

    Returns:
        The resolved reference.

    Raises:
        VictimError: An empty entry, a path that is not a LeRobot checkpoint, a bad `uao_env.json`;
            the message names `where` and the entry.

    Example:
        >>> ref = resolve_victim_ref("act-aloha-uao-3cam")
        >>> ref.label, ref.scene["cameras"]
        ('act-aloha-uao-3cam', ['top', 'left_wrist', 'right_wrist'])
    """
    if not isinstance(spec, str) or not spec.strip():
        raise VictimError(
            f"`{where}` is empty: give a shorthand ({', '.join(SHORTHANDS)}) or a checkpoint directory."
        )
    spec = spec.strip()
    if spec in SHORTHANDS:
        scene = checkpoint_scene(shipped_checkpoint(spec)) if spec in SHIPPED_VICTIMS else {}
        return VictimRef(spec, spec, None, dict(scene), spec)
    try:
        policy = resolve_policy_path(spec)
    except VictimError as err:
        message = str(err).replace(f"`policy.path` {spec!r} ", "").replace("`policy.path` ", "")
        raise VictimError(
            f"`{where}` {spec!r} is not a shorthand ({', '.join(SHORTHANDS)}); as a checkpoint it {message}"
        ) from err
    local = Path(spec).expanduser()
    scene = checkpoint_scene(local) if local.is_dir() else {}
    label = local.resolve().name if local.is_dir() else spec.rstrip("/").split("/")[-1]
    return VictimRef(label, None, policy, dict(scene), spec)
