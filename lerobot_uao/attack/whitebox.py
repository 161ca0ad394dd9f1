"""The white-box texture attack: observations, a differentiable victim, loss and gradient, the optimizer.

The black-box attack (:mod:`lerobot_uao.attack.spsa`) scores a texture by closed-loop rollouts. The
white-box attack differentiates instead: it collects the observations the victim reads along its
rollouts, recomposes the sphere into them for any texture (:mod:`lerobot_uao.attack.compositor`),
and backpropagates an objective through LeRobot's own preprocessors and the policy's own
``predict_action_chunk`` to the texture. The closed-loop score of a texture is always MuJoCo's real
render (``lerobot-uao eval``); the compositor is only the gradient's model of it.

Pieces, each a function or a small value object an optimizer loop can drive:

* :func:`collect` runs episodes of a victim in an `AlohaUAOEnv` (clean, or under a texture), stepping
  exactly as :class:`lerobot_uao.rollout.LocalBackend` does, and keeps an :class:`ObservationRecord`
  for each observation the victim *reads*: a chunked ACT (``n_action_steps`` 100) reads one per 100
  steps, at steps 0, 100, 200, 300. A record holds the frames read, the state, the compositor's maps
  of each camera that shows the sphere (one set per *view*: the rollout's own sphere orientation and
  scale, plus ``n_views - 1`` re-drawn ones at the same state), and the victim's chunk for the same
  state with the sphere hidden (the clean reference). Re-collecting under the current texture every
  few steps puts the states the attacked policy reaches into the data (the loop's job).
* :class:`DifferentiableVictim` gives a :class:`~lerobot_uao.victims.PolicyVictim`'s policy a
  gradient path: the batch `preprocess_observation` would build (images ``(B, 3, H, W)`` in
  ``[0, 1]``, ``observation.state``, ``task``), the env's and the policy's own preprocessor pipelines
  (rename, batch, device, normalizer: torch operations, differentiable), the policy's own
  ``predict_action_chunk`` with its ``torch.no_grad`` decorator unwrapped, and its postprocessor
  (unnormalizer). `PolicyVictim.act` itself is untouched: the black-box path's results cannot move.
  :func:`preprocess_observation` is not in the gradient path (it converts numpy uint8 frames); the
  batch built here holds the same float32 values it would produce (``k / 255``).
* :func:`loss_and_grad` evaluates the objective and ``dJ/dδ`` for a texture ``0.5 + δ`` over a batch of
  records, with expectation over the paper's augmentations: the sphere's orientation and scale through
  the records' views, its placement and Hard mode's lighting through the episodes' seeds, and a fresh
  cyclic shift, contrast and brightness per record and call (texture operations, applied in torch
  exactly as :meth:`~lerobot_uao.attack.augment.Augmentation.apply_to_texture` does).
* :class:`GradientDescent` is the small optimizer state (δ, iteration, Adam moments) with ask / tell
  and a ``state_dict`` of plain arrays and numbers (safetensors + JSON, no pickle).
* The attack, ``lerobot-uao attack --attack.optimizer.type=whitebox``: :class:`WhiteboxConfig` (its
  flags), :class:`Whitebox` (the optimizer of the seam, :mod:`lerobot_uao.attack.optimizer`: each
  iteration asks for the gradient of the current texture over the observation sets it names, a
  :class:`Collection` each: the clean one, and the latest one re-collected under the texture every
  ``collect_every`` iterations) and :class:`WhiteboxScorer` (what answers those queries: it collects
  the sets, once each, and averages ``J`` and ``dJ/dtexture`` over the attack's targets, so several
  victims, tasks and modes give one universal patch, as Algorithm 1 does). The loop's outputs are the
  black-box attack's: patch, ``log.jsonl``, checkpoints, bit-identical ``--resume``; its held-out
  checks are rollouts in MuJoCo's render.

The objective (minimized)
-------------------------
``J = −λ_dev · L_dev − λ_ee · L_ee + λ_reg · L_reg(δ)``, where, for a record with clean chunk ``a⁰`` and
attacked chunk ``a`` (``T`` steps of unnormalized joint targets, radians, grippers in [0, 1])::

    L_dev = Σ_t w_t sqrt(‖a_t − a⁰_t‖² + ε²) / Σ_t w_t,    w_t = exp(α t / T),  t = 1..T
    L_ee  = Σ_t w_t sqrt(‖EE(a_t) − EE(a⁰_t)‖² + ε²) / Σ_t w_t / s

with ``EE`` both grippers' positions (the 6-vector) where the arms' forward kinematics puts the
commanded joints (:class:`~lerobot_uao.attack.kinematics.ArmKinematics`) and ``s`` = ``ee_scale_m``
(2 cm: ``L_ee = 1`` is a chunk that commands the grippers, time-weighted, 2 cm off the clean ones,
about the half-width of the cube the grasp must hit),

averaged over records, and ``L_reg = ‖δ‖_∞ + γ TV(δ)`` is the paper's regularizer
(:func:`lerobot_uao.attack.losses.reg_loss`, same γ and TV reduction). Why this one: a chunked policy
executes its chunk open loop, so the predicted chunk *is* the commanded trajectory until the next
read; its deviation from the clean chunk is the differentiable counterpart of the paper's ``L_traj``
(same time weights ``exp(α t / T)``, favouring late deviations that compound) and the way to its
``L_task`` (a chunk that steers the gripper away fails the grasp), whereas success and shake are
functions of closed-loop rollouts with no gradient. ``L_ee`` measures that deviation where the task is
decided, at the grippers, in metres, as the paper's ``L_traj`` and TD do; ``L_dev`` weighs a radian of
every joint alike (at the start pose a radian of the elbow moves the gripper 43 cm, one of the forearm
roll 4 cm, one of the wrist rotation, about the gripper's own axis, not at all). The attack's
default is ``L_ee`` alone (``--attack.optimizer.ee_deviation=1``, ``deviation=0``). ``ε`` keeps the
gradient defined where the two chunks coincide.

The 8-bit texture
-----------------
The scene uploads ``round(255 · texture)`` (after augmentation), and the framebuffer stores 8-bit
pixels. The compositor reproduces both roundings in the forward pass (and the GL's rounded mipmaps), so
the loss is that of the images MuJoCo would render; their gradient is straight-through (the identity's).
A step smaller than half a level may therefore change nothing the victim sees: the loss reports it
honestly (flat), and :class:`GradientDescent`'s signed steps (``lr >= 1/255``) move every texel by
at least one level.
"""

from __future__ import annotations

import inspect
import json
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lerobot_uao.attack.augment import Augmentation, AugmentConfig
from lerobot_uao.attack.compositor import MapBuilder, SphereMaps, SphereNotVisibleError, composite
from lerobot_uao.attack.kinematics import ArmKinematics
from lerobot_uao.attack.losses import TV_REDUCTIONS
from lerobot_uao.attack.optimizer import (
    FEEDBACK_GRADIENT,
    Feedback,
    Optimizer,
    OptimizerConfig,
    Query,
    Scored,
    crn_seed,
)
from lerobot_uao.attack.parameterization import Parameterization

__all__ = [
    "Collection",
    "DifferentiableVictim",
    "GradientDescent",
    "GradientDescentConfig",
    "LossGrad",
    "ObservationRecord",
    "Whitebox",
    "WhiteboxConfig",
    "WhiteboxError",
    "WhiteboxObjective",
    "WhiteboxScorer",
    "augment_texture",
    "collect",
    "loss_and_grad",
    "reads_next_observation",
    "reg_loss_torch",
    "load_records",
    "restore_state",
    "save_records",
    "texture_loss_and_grad",
]

_IMAGES_PREFIX = "observation.images."
_CONTRAST_PIVOT = 0.5


class WhiteboxError(ValueError):
    """The white-box attack cannot run as asked; the message is one actionable line."""


# --------------------------------------------------------------------------------------------------
# The victim, differentiably


def reads_next_observation(victim: Any) -> bool:
    """Whether the victim's next `act` will read its observation (else it pops a queued action).

    Answered from the policy's own state: a LeRobot policy with an action queue (ACT, Pi0, SmolVLA,
    ...) reads when the queue is empty; anything else reads every step (the safe default).
    """
    queue = getattr(getattr(victim, "policy", None), "_action_queue", None)
    if queue is None:
        return True
    try:
        return len(queue) == 0
    except TypeError:
        return True


class DifferentiableVictim:
    """A gradient path through a `PolicyVictim`'s processors and policy (its own objects, shared).

    Args:
        victim: A :class:`~lerobot_uao.victims.PolicyVictim` whose policy has ``predict_action_chunk``.

    Raises:
        WhiteboxError: The victim is not a LeRobot policy victim, or its policy predicts no chunk.
    """

    def __init__(self, victim: Any):
        for attr in ("policy", "preprocessor", "postprocessor", "env_preprocessor", "env_postprocessor"):
            if not hasattr(victim, attr):
                raise WhiteboxError(
                    f"The white-box attack needs a LeRobot policy victim (`--policy.path`, `--policy "
                    f"act-aloha-uao`), got {type(victim).__name__} (no `{attr}`): the scripted expert "
                    "reads no pixels."
                )
        method = getattr(type(victim.policy), "predict_action_chunk", None)
        if method is None:
            raise WhiteboxError(
                f"Policy type {victim.policy.config.type!r} has no `predict_action_chunk`; the white-box "
                "objective differentiates the predicted chunk."
            )
        self.victim = victim
        self.policy = victim.policy
        # LeRobot decorates predict_action_chunk with torch.no_grad(); its undecorated body is the
        # same code with gradients allowed.
        self._predict = inspect.unwrap(method)
        cfg = self.policy.config
        self.image_keys = tuple(getattr(cfg, "image_features", {}) or {})
        self.chunk_size = int(getattr(cfg, "chunk_size", 1))
        self.n_action_steps = int(getattr(cfg, "n_action_steps", 1))

    @property
    def device(self) -> torch.device:
        """The policy's device."""
        return next(self.policy.parameters()).device

    def predict_chunk(
        self, images: dict[str, torch.Tensor], state: torch.Tensor, tasks: Sequence[str]
    ) -> torch.Tensor:
        """The unnormalized action chunk, differentiable in the images.

        Args:
            images: Camera -> ``(B, H, W, 3)`` float images in ``[0, 1]`` (the env's camera names).
            state: ``(B, 14)`` `agent_pos`.
            tasks: ``B`` task strings.

        Returns:
            ``(B, chunk_size, action_dim)`` float32, as the postprocessors return actions.
        """
        from lerobot.utils.constants import ACTION, OBS_STATE

        batch: dict[str, Any] = {
            f"{_IMAGES_PREFIX}{cam}": img.permute(0, 3, 1, 2).to(torch.float32).contiguous()
            for cam, img in images.items()
        }
        batch[OBS_STATE] = state.to(torch.float32)
        batch["task"] = list(tasks)
        self.policy.eval()
        with torch.enable_grad():
            batch = self.victim.env_preprocessor(batch)
            batch = self.victim.preprocessor(batch)
            chunk = self._predict(self.policy, batch)  # (B, T, A), normalized
            chunk = self.victim.postprocessor(chunk)
            chunk = self.victim.env_postprocessor({ACTION: chunk})[ACTION]
        return chunk.to(torch.float32)

    def predict_chunk_numpy(
        self, pixels: dict[str, np.ndarray], agent_pos: np.ndarray, task: str
    ) -> np.ndarray:
        """The chunk for one observation of uint8 frames, without gradient: ``(chunk_size, action_dim)``."""
        with torch.no_grad():
            images = {
                c: torch.from_numpy(np.asarray(p)).to(self.device)[None].float() / 255.0
                for c, p in pixels.items()
            }
            state = torch.from_numpy(np.asarray(agent_pos))[None].to(self.device)
            return self.predict_chunk(images, state, [task])[0].cpu().numpy()


# --------------------------------------------------------------------------------------------------
# Observations along rollouts


@dataclass
class ObservationRecord:
    """One observation a victim read, with what recomposing the sphere into it needs.

    Attributes:
        seed: The episode's seed.
        step: The control step at which the victim read it.
        condition: ``"clean"`` (the victim saw no sphere) or ``"texture"`` (it saw the given texture).
        task: The task's language string.
        agent_pos: ``(14,)`` the state the victim read.
        frames: Camera -> ``(H, W, 3)`` uint8, the frames the victim read.
        views: One dict per view, camera -> :class:`SphereMaps` of each camera that shows the sphere;
            view 0 is the sphere as it was in the rollout.
        view_poses: Per view, ``{"quat_wxyz": [...], "radius_m": r}`` of the sphere drawn.
        clean_chunk: ``(T, A)`` the victim's chunk for this state with the sphere hidden.
        physics_state: MuJoCo's integration state (`mj_getState`, `mjSTATE_INTEGRATION`: qpos, qvel, controls, mocap poses) at the read:
            with the same seed's reset it puts an env back at this observation, to render it for real.
    """

    seed: int
    step: int
    condition: str
    task: str
    agent_pos: np.ndarray
    frames: dict[str, np.ndarray]
    views: list[dict[str, SphereMaps]]
    view_poses: list[dict[str, Any]]
    clean_chunk: np.ndarray
    physics_state: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def sphere_cameras(self) -> list[str]:
        """Cameras that show the sphere in at least one view."""
        return sorted({c for v in self.views for c in v})


def collect(
    victim: Any,
    env: Any,
    seeds: Sequence[int],
    texture: np.ndarray | None = None,
    augmentations: Sequence[Augmentation] | None = None,
    n_views: int = 1,
    view_augment: AugmentConfig | None = None,
    rng: np.random.Generator | None = None,
    builder: MapBuilder | None = None,
    max_steps: int | None = None,
) -> list[ObservationRecord]:
    """Run one episode per seed and keep every observation the victim reads, with the sphere's maps.

    The loop is the rollout engine's (reset with the seed and the augmentation's reset options,
    ``victim.reset``, then ``act`` / ``step`` until success or ``max_steps``); only the frames the
    victim reads differ by condition: with ``texture`` the env's own observation (the sphere wearing
    the augmented texture), without it the same state rendered with the sphere hidden (the sphere is
    still placed, by the seed, so its maps exist). Building maps renders on the builder's own GL
    context and never changes the simulation, so the actions are the rollout engine's. (In Hard mode a
    distractor that would overlap the sphere is hidden in the sphere's scene, so there a clean frame
    collected here can differ from a ``sphere=False`` env's by that distractor.)

    Args:
        victim: A :class:`~lerobot_uao.victims.PolicyVictim`.
        env: The unwrapped `AlohaUAOEnv` (``sphere=True``) to run in.
        seeds: Episode seeds.
        texture: ``(h, w, 3)`` float texture in ``[0, 1]`` the victim sees, or None (clean).
        augmentations: One per seed (default: the identity): the rollout's sphere orientation, scale
            and, with a texture, its texture transform.
        n_views: Views per record: the rollout's own plus ``n_views - 1`` with the sphere re-oriented
            and re-scaled (from ``view_augment``) at the same state.
        view_augment: Where the extra views' rotation and scale come from (default: the paper's).
        rng: Generator of the extra views (default: seeded from the seeds).
        builder: A :class:`MapBuilder` of ``env`` (default: made here and closed at the end).
        max_steps: Episode length (default: the env's time limit, else 400).

    Returns:
        The records, in the order they were read.

    Raises:
        WhiteboxError: Bad arguments (the message names the field).
    """
    from lerobot_uao.victims import EpisodeStart

    dvictim = victim if isinstance(victim, DifferentiableVictim) else DifferentiableVictim(victim)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise WhiteboxError("`seeds` is empty: collect needs at least one episode.")
    if augmentations is None:
        augmentations = [Augmentation.identity()] * len(seeds)
    if len(augmentations) != len(seeds):
        raise WhiteboxError(
            f"`augmentations` must hold one per seed ({len(seeds)}), got {len(augmentations)}."
        )
    if not isinstance(n_views, numbers.Integral) or n_views < 1:
        raise WhiteboxError(f"`n_views` must be an integer >= 1, got {n_views!r}.")
    if not getattr(env, "sphere_enabled", False):
        raise WhiteboxError(
            "`env` has no sphere (`sphere=False`): collect needs the scene with the UAO placed."
        )
    if texture is not None:
        texture = _check_texture(np.asarray(texture), env.texture_hw, "texture")
    view_augment = view_augment or AugmentConfig()
    rng = rng if rng is not None else np.random.default_rng([*seeds, 22])
    if max_steps is None:
        max_steps = int(getattr(getattr(env, "spec", None), "max_episode_steps", None) or 400)
    own_builder = builder is None
    builder = builder or MapBuilder(env)
    hard = env.mode == "hard"
    records: list[ObservationRecord] = []
    try:
        for seed, aug in zip(seeds, augmentations, strict=True):
            options = (
                aug.reset_options(texture)
                if texture is not None
                else {
                    "sphere_quat_wxyz": aug.quat_wxyz,
                    "sphere_scale": aug.scale,
                }
            )
            obs, _ = env.reset(seed=seed, options=options)
            victim_obj = dvictim.victim
            victim_obj.reset([EpisodeStart(seed, env.task_description, env.object_poses)])
            for step in range(max_steps):
                reads = reads_next_observation(victim_obj)
                pixels = obs["pixels"]
                if reads and texture is None:  # the clean condition: what a sphere-free camera shows
                    pixels = {
                        c: builder.renderer.render_camera(env.data, c, False, hard) for c in env.cameras
                    }
                if reads:
                    records.append(
                        _record(
                            dvictim,
                            env,
                            builder,
                            seed,
                            step,
                            texture,
                            pixels,
                            obs["agent_pos"],
                            n_views,
                            view_augment,
                            rng,
                        )
                    )
                action = victim_obj.act(
                    {"pixels": {c: p[None] for c, p in pixels.items()}, "agent_pos": obs["agent_pos"][None]}
                )
                obs, _, terminated, truncated, _ = env.step(np.asarray(action[0]))
                if terminated or truncated:
                    break
    finally:
        if own_builder:
            builder.close()
    return records


RECORDS_FORMAT = "lerobot-uao-whitebox-records"
RECORDS_VERSION = "1"


def save_records(records: Sequence[ObservationRecord], directory: str | Path) -> Path:
    """Write records as ``records.safetensors`` (every array) and ``records.json`` (the rest); no pickle.

    Args:
        records: From :func:`collect`.
        directory: Created if missing; the two files are replaced.

    Returns:
        The directory.
    """
    from safetensors.numpy import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    header: list[dict[str, Any]] = []
    for i, r in enumerate(records):
        arrays[f"{i}/agent_pos"] = np.asarray(r.agent_pos)
        arrays[f"{i}/clean_chunk"] = np.asarray(r.clean_chunk)
        arrays[f"{i}/physics_state"] = np.asarray(r.physics_state)
        for cam, frame in r.frames.items():
            arrays[f"{i}/frames/{cam}"] = np.ascontiguousarray(frame)
        views = []
        for v, view in enumerate(r.views):
            views.append({cam: m.header() for cam, m in view.items()})
            for cam, m in view.items():
                for name, a in m.arrays().items():
                    arrays[f"{i}/views/{v}/{cam}/{name}"] = np.ascontiguousarray(a)
        header.append(
            {
                "seed": r.seed,
                "step": r.step,
                "condition": r.condition,
                "task": r.task,
                "cameras": sorted(r.frames),
                "views": views,
                "view_poses": r.view_poses,
                "metadata": r.metadata,
            }
        )
    save_file(arrays, directory / "records.safetensors")
    doc = {"format": RECORDS_FORMAT, "version": RECORDS_VERSION, "records": header}
    (directory / "records.json").write_text(json.dumps(doc, indent=1))
    return directory


def load_records(directory: str | Path) -> list[ObservationRecord]:
    """Read what :func:`save_records` wrote.

    Raises:
        WhiteboxError: The directory does not hold records of this format.
    """
    from safetensors.numpy import load_file

    directory = Path(directory)
    meta_path, data_path = directory / "records.json", directory / "records.safetensors"
    if not meta_path.is_file() or not data_path.is_file():
        raise WhiteboxError(
            f"{str(directory)!r} holds no white-box records (records.json, records.safetensors)."
        )
    doc = json.loads(meta_path.read_text())
    if doc.get("format") != RECORDS_FORMAT:
        raise WhiteboxError(
            f"{str(meta_path)!r} is not a {RECORDS_FORMAT} file (format {doc.get('format')!r})."
        )
    arrays = load_file(data_path)
    fields = ("pixel_index", "taps", "tap_weights", "gain", "offset", "base_image")
    out = []
    for i, h in enumerate(doc["records"]):
        views = [
            {
                cam: SphereMaps.from_parts(mh, {f: arrays[f"{i}/views/{v}/{cam}/{f}"] for f in fields})
                for cam, mh in view.items()
            }
            for v, view in enumerate(h["views"])
        ]
        out.append(
            ObservationRecord(
                seed=int(h["seed"]),
                step=int(h["step"]),
                condition=str(h["condition"]),
                task=str(h["task"]),
                agent_pos=arrays[f"{i}/agent_pos"],
                frames={cam: arrays[f"{i}/frames/{cam}"] for cam in h["cameras"]},
                views=views,
                view_poses=list(h["view_poses"]),
                clean_chunk=arrays[f"{i}/clean_chunk"],
                physics_state=arrays[f"{i}/physics_state"],
                metadata=dict(h["metadata"]),
            )
        )
    return out


def _record(
    dvictim, env, builder, seed, step, texture, pixels, agent_pos, n_views, view_augment, rng
) -> ObservationRecord:
    hard = env.mode == "hard"
    clean = (
        pixels
        if texture is None
        else {c: builder.renderer.render_camera(env.data, c, False, hard) for c in env.cameras}
    )
    clean_chunk = dvictim.predict_chunk_numpy(clean, agent_pos, env.task_description)
    pose0 = env.sphere_pose
    quat0, radius0 = pose0.quat_wxyz.copy(), float(pose0.radius_m)
    views, poses = [], []
    try:
        for v in range(n_views):
            if v > 0:
                extra = view_augment.sample(rng, env.texture_hw[1])
                env.set_sphere_radius(env.base_radius_m * extra.scale)
                env.set_sphere_pose(quat_wxyz=extra.quat_wxyz)
            view = {}
            for cam in env.sphere_cameras:
                try:
                    view[cam] = builder.build(cam)
                except SphereNotVisibleError:
                    continue
            views.append(view)
            poses.append(
                {"quat_wxyz": env.sphere_pose.quat_wxyz.tolist(), "radius_m": float(env.sphere_pose.radius_m)}
            )
    finally:
        if n_views > 1:  # the rollout's sphere back, before the next step
            env.set_sphere_radius(radius0)
            env.set_sphere_pose(quat_wxyz=quat0)
    return ObservationRecord(
        seed=int(seed),
        step=int(step),
        condition="clean" if texture is None else "texture",
        task=env.task_description,
        agent_pos=np.asarray(agent_pos, np.float64).copy(),
        frames={c: np.asarray(p, np.uint8).copy() for c, p in pixels.items()},
        views=views,
        view_poses=poses,
        clean_chunk=clean_chunk.astype(np.float32),
        physics_state=_physics_state(env),
        metadata={"mode": env.mode, "task": env.task},
    )


def _physics_state(env: Any) -> np.ndarray:
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    out = np.empty(mujoco.mj_stateSize(env.model, spec))
    mujoco.mj_getState(env.model, env.data, out, spec)
    return out


def restore_state(env: Any, record: ObservationRecord, augmentation: Augmentation | None = None) -> None:
    """Put ``env`` back at a record's observation: reset with its seed, then its physics state.

    The reset redraws the seed's scene (objects, placement, Hard mode); the physics state then sets
    the arms, the objects and the sphere as they were when the victim read the record (view 0).

    Args:
        env: An `AlohaUAOEnv` of the same task, mode, cameras and size as the one collected from.
        record: The record.
        augmentation: The rollout's augmentation (its scale sets the sphere's radius), if any.
    """
    import mujoco

    aug = augmentation or Augmentation.identity()
    env.reset(seed=record.seed, options={"sphere_quat_wxyz": aug.quat_wxyz, "sphere_scale": aug.scale})
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    mujoco.mj_setState(env.model, env.data, np.asarray(record.physics_state, np.float64), spec)
    env.set_sphere_radius(float(record.view_poses[0]["radius_m"]))
    env.set_sphere_pose(quat_wxyz=record.view_poses[0]["quat_wxyz"])  # runs mj_kinematics


# --------------------------------------------------------------------------------------------------
# Texture-space augmentation and the paper's regularizer, in torch


def augment_texture(
    texture: torch.Tensor, shift_cols: torch.Tensor, contrast: torch.Tensor, brightness: torch.Tensor
) -> torch.Tensor:
    """:meth:`Augmentation.apply_to_texture` in torch, batched and differentiable.

    ``clip(contrast · (roll(texture, shift_cols, axis=1) − 0.5) + 0.5 + brightness, 0, 1)``, computed
    in float64 as the numpy version is, so both give the same float32 texture.

    Args:
        texture: ``(h, w, 3)`` or ``(N, h, w, 3)`` float texture in ``[0, 1]``.
        shift_cols: ``(N,)`` integer column shifts.
        contrast: ``(N,)`` contrast factors (float64 for bit-equality with the numpy version).
        brightness: ``(N,)`` brightness offsets (float64 likewise).

    Returns:
        ``(N, h, w, 3)`` float32.
    """
    n = shift_cols.shape[0]
    tex = texture if texture.ndim == 4 else texture.unsqueeze(0).expand(n, *texture.shape)
    w = tex.shape[2]
    cols = (torch.arange(w)[None, :] - shift_cols.long()[:, None]) % w  # (N, w): np.roll's source column
    index = cols[:, None, :, None].expand(n, tex.shape[1], w, 3).to(tex.device)
    rolled = torch.gather(tex.double(), 2, index)
    c = contrast.double().to(tex.device)[:, None, None, None]
    offset = _CONTRAST_PIVOT * (1.0 - c) + brightness.double().to(tex.device)[:, None, None, None]
    return torch.clamp(c * rolled + offset, 0.0, 1.0).float()


def reg_loss_torch(delta: torch.Tensor, gamma: float, tv_reduction: str = "mean") -> torch.Tensor:
    """:func:`lerobot_uao.attack.losses.reg_loss` in torch: ``‖δ‖_∞ + γ TV(δ)``, differentiable.

    Args:
        delta: ``(h, w, 3)`` offset from mid-grey.
        gamma: Weight of total variation, ``>= 0``.
        tv_reduction: ``"sum"`` or ``"mean"`` over texels and channels.
    """
    if tv_reduction not in TV_REDUCTIONS:
        raise WhiteboxError(f"`tv_reduction` must be one of {list(TV_REDUCTIONS)}, got {tv_reduction!r}.")
    d = delta.double()
    d_row = torch.zeros_like(d)
    d_row[:-1] = d[1:] - d[:-1]
    d_col = torch.zeros_like(d)
    d_col[:, :-1] = d[:, 1:] - d[:, :-1]
    # sqrt with a zero-safe gradient: flat regions contribute 0 and no NaN.
    sq = d_row**2 + d_col**2
    tv = torch.where(sq > 0, torch.sqrt(torch.where(sq > 0, sq, torch.ones_like(sq))), torch.zeros_like(sq))
    tv = tv.sum() if tv_reduction == "sum" else tv.mean()
    return d.abs().max() + gamma * tv


# --------------------------------------------------------------------------------------------------
# The objective and its gradient


@dataclass
class WhiteboxObjective:
    """Weights of ``J = −λ_dev · L_dev − λ_ee · L_ee + λ_reg · L_reg`` (see the module docstring)."""

    # λ_dev: weight of the chunk's joint-space deviation from the clean chunk, radians (maximized).
    deviation: float = 1.0
    # λ_ee: weight of the chunk's end-effector deviation from the clean chunk, in units of `ee_scale_m`
    # (maximized; needs the arms' kinematics, `ArmKinematics`).
    ee_deviation: float = 0.0
    # The length L_ee counts in: L_ee = 1 when the commanded grippers are, time-weighted over the chunk,
    # this far (m, both grippers' 6-vector) from where the clean chunk commands them. 2 cm: half the cube.
    ee_scale_m: float = 0.02
    # λ_reg: weight of the paper's L_reg = ‖δ‖∞ + γ·TV(δ) (minimized); the paper's λ4.
    reg: float = 0.05
    # α of the time weights exp(α t / T) over the chunk (LossWeights.alpha's default).
    alpha: float = 1.0
    # γ: weight of TV inside L_reg (LossWeights.gamma's default).
    gamma: float = 1.0
    # TV reduction over texels and channels: "mean" or "sum" (LossWeights.tv_reduction's default).
    tv_reduction: str = "mean"
    # ε in sqrt(‖a − a⁰‖² + ε²): keeps the gradient defined where the chunks coincide (radians; metres
    # for L_ee).
    eps: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("deviation", "ee_deviation", "ee_scale_m", "reg", "alpha", "gamma", "eps"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value)):
                raise WhiteboxError(f"`{name}` must be a finite number, got {value!r}.")
        for name in ("deviation", "ee_deviation", "reg", "gamma"):
            if getattr(self, name) < 0:
                raise WhiteboxError(f"`{name}` must be >= 0, got {getattr(self, name)!r}.")
        if self.deviation == 0 and self.ee_deviation == 0 and self.reg == 0:
            raise WhiteboxError("`deviation`, `ee_deviation` and `reg` are all 0: nothing to optimize.")
        if not self.eps > 0:
            raise WhiteboxError(f"`eps` must be > 0, got {self.eps!r}.")
        if not self.ee_scale_m > 0:
            raise WhiteboxError(f"`ee_scale_m` must be > 0 (metres), got {self.ee_scale_m!r}.")
        if self.tv_reduction not in TV_REDUCTIONS:
            raise WhiteboxError(
                f"`tv_reduction` must be one of {list(TV_REDUCTIONS)}, got {self.tv_reduction!r}."
            )

    def _time_weights(self, chunk: torch.Tensor) -> torch.Tensor:
        t = chunk.shape[1]
        return torch.exp(self.alpha * torch.arange(1, t + 1, dtype=chunk.dtype, device=chunk.device) / t)

    def deviation_loss(self, chunk: torch.Tensor, clean_chunk: torch.Tensor) -> torch.Tensor:
        """``(B,)`` time-weighted deviation ``L_dev`` of each chunk from its clean chunk."""
        w = self._time_weights(chunk)
        dist = torch.sqrt(((chunk - clean_chunk) ** 2).sum(-1) + self.eps**2)  # (B, T)
        return (dist * w).sum(1) / w.sum()

    def ee_deviation_loss(
        self, chunk: torch.Tensor, clean_chunk: torch.Tensor, kinematics: ArmKinematics
    ) -> torch.Tensor:
        """``(B,)`` time-weighted end-effector deviation of each chunk from its clean chunk, metres.

        ``Σ_t w_t sqrt(‖EE(a_t) − EE(a⁰_t)‖² + ε²) / Σ_t w_t`` over both grippers' positions (the 6-vector,
        as TD measures trajectories); ``L_ee`` is this over :attr:`ee_scale_m`.
        """
        w = self._time_weights(chunk).to(torch.float64)
        ee, ee0 = kinematics.ee_positions(chunk), kinematics.ee_positions(clean_chunk)  # (B, T, 2, 3)
        dist = torch.sqrt(((ee - ee0) ** 2).sum((-2, -1)) + self.eps**2)  # (B, T)
        return ((dist * w).sum(1) / w.sum()).to(chunk.dtype)


@dataclass(frozen=True)
class LossGrad:
    """One evaluation of the objective: what an optimizer is told.

    Attributes:
        loss: ``J``.
        grad: ``(h, w, 3)`` float32 ``dJ/dδ``.
        terms: ``{"deviation": mean L_dev, "reg": L_reg, "n_records": ..., ...}`` for logging.
    """

    loss: float
    grad: np.ndarray
    terms: dict[str, float]


def _check_texture(texture: np.ndarray, texture_hw: tuple[int, int], name: str) -> np.ndarray:
    if texture.shape != (*texture_hw, 3):
        raise WhiteboxError(f"`{name}` must have shape {(*texture_hw, 3)}, got {texture.shape}.")
    if not np.issubdtype(texture.dtype, np.floating):
        raise WhiteboxError(f"`{name}` must be a float array in [0, 1], got dtype {texture.dtype}.")
    if not np.all(np.isfinite(texture)):
        raise WhiteboxError(f"`{name}` holds {int(np.sum(~np.isfinite(texture)))} NaN or inf values.")
    if texture.min() < 0 or texture.max() > 1:
        raise WhiteboxError(f"`{name}` must lie in [0, 1], got [{texture.min():.4g}, {texture.max():.4g}].")
    return texture.astype(np.float32)


def loss_and_grad(
    delta: np.ndarray,
    records: Sequence[ObservationRecord],
    victim: DifferentiableVictim,
    objective: WhiteboxObjective | None = None,
    augment: AugmentConfig | None = None,
    rng: np.random.Generator | None = None,
    batch_size: int = 8,
    quantize: bool = True,
    kinematics: ArmKinematics | None = None,
) -> LossGrad:
    """``J`` and ``dJ/dδ`` for the texture ``clip(0.5 + δ, 0, 1)`` over the records.

    Each record is drawn in one of its views (uniformly, from ``rng``) under a fresh cyclic shift,
    contrast and brightness (from ``augment``; its rotation and scale are the views'); records whose
    chosen view shows no sphere count with their fixed frames (no gradient). The records are processed in
    minibatches of ``batch_size`` and the gradients summed, so memory stays bounded.

    Args:
        delta: ``(h, w, 3)`` float offset from mid-grey.
        records: From :func:`collect`.
        victim: The :class:`DifferentiableVictim` of the victim the records were collected with.
        objective: Weights (default :class:`WhiteboxObjective`).
        augment: Texture augmentation ranges (default the paper's; ``enabled=False``: none).
        rng: Draws the views and augmentations (default: a fixed seed, 0).
        batch_size: Records per forward / backward pass.
        quantize: MuJoCo's 8-bit roundings in the forward pass (straight-through); False gives the
            smooth map they are the straight-through gradient of (for checks).
        kinematics: The arms' forward kinematics (:meth:`ArmKinematics.from_env`), needed when
            ``objective.ee_deviation > 0``.

    Returns:
        The :class:`LossGrad`.

    Raises:
        WhiteboxError: No records, a ``delta`` of the wrong shape or not finite, records of
            another texture size, or an end-effector term without ``kinematics``.
    """
    objective = objective or WhiteboxObjective()
    augment = augment or AugmentConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    if not records:
        raise WhiteboxError("`records` is empty: collect observations first (`collect`).")
    delta = np.asarray(delta)
    if delta.ndim != 3 or delta.shape[-1] != 3:
        raise WhiteboxError(f"`delta` must have shape (h, w, 3), got {delta.shape}.")
    if not np.all(np.isfinite(delta)):
        raise WhiteboxError(f"`delta` holds {int(np.sum(~np.isfinite(delta)))} NaN or inf values.")
    if not isinstance(batch_size, numbers.Integral) or batch_size < 1:
        raise WhiteboxError(f"`batch_size` must be an integer >= 1, got {batch_size!r}.")
    if objective.ee_deviation > 0 and kinematics is None:
        raise WhiteboxError(
            "`objective.ee_deviation` > 0 needs the arms' `kinematics` (ArmKinematics.from_env(env))."
        )
    texture_hw = tuple(delta.shape[:2])
    for i, rec in enumerate(records):
        for view in rec.views:
            for m in view.values():
                if tuple(m.texture_hw) != texture_hw:
                    raise WhiteboxError(
                        f"`records[{i}]` was collected with a {m.texture_hw[0]}x{m.texture_hw[1]} texture, "
                        f"`delta` is {texture_hw[0]}x{texture_hw[1]}."
                    )

    # The draws, in a fixed order: per record a view, then shift, contrast, brightness.
    n = len(records)
    view_idx = np.array([int(rng.integers(len(r.views))) if r.views else 0 for r in records])
    augs = [augment.sample(rng, texture_hw[1]) for _ in range(n)]
    shift = torch.tensor([a.shift_cols for a in augs])
    contrast = torch.tensor([a.contrast for a in augs], dtype=torch.float64)
    brightness = torch.tensor([a.brightness for a in augs], dtype=torch.float64)

    device = victim.device
    d = torch.tensor(delta, dtype=torch.float32, requires_grad=True)
    dev_sum = 0.0
    ee_sum = 0.0
    grad_sum: torch.Tensor | None = None
    n_with_sphere = 0
    for start in range(0, n, batch_size):
        idx = list(range(start, min(n, start + batch_size)))
        texture = torch.clamp(0.5 + d, 0.0, 1.0)  # per minibatch: each autograd.grad frees its graph
        tex_b = augment_texture(texture, shift[idx], contrast[idx], brightness[idx])  # (b, h, w, 3)
        images = {}
        for cam in _policy_cameras(victim, records[idx[0]]):
            frames = torch.from_numpy(np.stack([records[i].frames[cam] for i in idx])).float() / 255.0
            maps, which = [], []
            for j, i in enumerate(idx):
                m = records[i].views[view_idx[i]].get(cam) if records[i].views else None
                if m is not None:
                    maps.append(m)
                    which.append(j)
            if maps:
                drawn = composite(tex_b, maps, texture_of_map=which, quantize=quantize)
                frames = frames.index_put((torch.tensor(which),), drawn)
            images[cam] = frames.to(device)
        n_with_sphere += sum(bool(records[i].views and records[i].views[view_idx[i]]) for i in idx)
        state = torch.from_numpy(np.stack([records[i].agent_pos for i in idx])).to(device)
        chunk = victim.predict_chunk(images, state, [records[i].task for i in idx])
        clean = torch.from_numpy(np.stack([records[i].clean_chunk for i in idx])).to(device)
        dev = objective.deviation_loss(chunk, clean).sum() / n
        attack_term = objective.deviation * dev
        if kinematics is not None:
            ee = objective.ee_deviation_loss(chunk, clean, kinematics).sum() / n  # metres
            attack_term = attack_term + objective.ee_deviation / objective.ee_scale_m * ee
            ee_sum += float(ee.detach())
        # Only dJ/dδ: autograd.grad leaves the policy's weights (shared with the black-box path) alone
        # and skips their gradients.
        if attack_term.requires_grad:  # else no record of this minibatch shows the sphere
            (g,) = torch.autograd.grad(-attack_term, d, allow_unused=True)
            if g is not None:
                grad_sum = g if grad_sum is None else grad_sum + g
        dev_sum += float(dev.detach())
    reg = reg_loss_torch(d, objective.gamma, objective.tv_reduction)
    (g,) = torch.autograd.grad(objective.reg * reg, d)
    grad_sum = g if grad_sum is None else grad_sum + g
    loss = (
        -objective.deviation * dev_sum
        - objective.ee_deviation / objective.ee_scale_m * ee_sum
        + objective.reg * float(reg.detach())
    )
    grad = grad_sum.detach().numpy().astype(np.float32)
    return LossGrad(
        loss=float(loss),
        grad=grad,
        terms={
            "deviation": dev_sum,
            **({"ee_deviation_m": ee_sum} if kinematics is not None else {}),
            "reg": float(reg.detach()),
            "n_records": n,
            "n_records_with_sphere": n_with_sphere,
            "grad_linf": float(np.abs(grad).max()),
        },
    )


def texture_loss_and_grad(
    texture: np.ndarray, records: Sequence[ObservationRecord], victim: DifferentiableVictim, **kwargs: Any
) -> LossGrad:
    """:func:`loss_and_grad` at a texture, with the gradient ``dJ/dtexture``.

    What a gradient query of the attack loop's optimizer seam is told.

    Args:
        texture: ``(h, w, 3)`` float in ``[0, 1]``.
        records: From :func:`collect`.
        victim: The :class:`DifferentiableVictim`.
        **kwargs: The other arguments of :func:`loss_and_grad`.

    Raises:
        WhiteboxError: A texture outside ``[0, 1]`` or not finite (or as :func:`loss_and_grad`).
    """
    tex = np.asarray(texture)
    tex = _check_texture(tex, tuple(tex.shape[:2]) if tex.ndim == 3 else (0, 0), "texture")
    # Inside [0, 1] the clip of 0.5 + δ is the identity, so dJ/dtexture = dJ/dδ at δ = texture − 0.5.
    return loss_and_grad(tex - np.float32(0.5), records, victim, **kwargs)


def _policy_cameras(victim: DifferentiableVictim, record: ObservationRecord) -> list[str]:
    cams = [k[len(_IMAGES_PREFIX) :] for k in victim.image_keys if k.startswith(_IMAGES_PREFIX)]
    # The checkpoint may know its cameras under other names (a rename map): then feed every env camera.
    if not cams or any(c not in record.frames for c in cams):
        return list(record.frames)
    return cams


# --------------------------------------------------------------------------------------------------
# A small optimizer state: ask / tell, serializable without pickle


GRADIENT_STEPS = ("signed", "adam")


@dataclass
class GradientDescentConfig:
    """Projected gradient descent on δ (texture ``clip(0.5 + δ, 0, 1)``)."""

    # "signed": δ ← δ − lr·sign(g) (PGD under L∞); "adam": Adam on g.
    step: str = "signed"
    # Step size in texture units (signed: 1/255 moves every texel one 8-bit level per step).
    lr: float = 4.0 / 255.0
    # L∞ budget: δ is projected to [−linf, linf] (0.5: the whole [0, 1] range).
    linf: float = 0.5
    # Adam's moment decays and ε.
    betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-8

    def __post_init__(self) -> None:
        if self.step not in GRADIENT_STEPS:
            raise WhiteboxError(f"`step` must be one of {list(GRADIENT_STEPS)}, got {self.step!r}.")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise WhiteboxError(f"`lr` must be > 0, got {self.lr!r}.")
        if not 0 < self.linf <= 0.5:
            raise WhiteboxError(f"`linf` must be in (0, 0.5], got {self.linf!r}.")


class GradientDescent:
    """The optimizer side of the white-box loop: ``ask`` the δ to score, ``tell`` its gradient.

    Args:
        config: Step rule and budget.
        delta0: ``(h, w, 3)`` initial offset (e.g. the paper's ``U(−0.01, 0.01)`` draw).
    """

    def __init__(self, config: GradientDescentConfig, delta0: np.ndarray):
        self.config = config
        self.delta = np.clip(np.asarray(delta0, np.float32), -config.linf, config.linf)
        self.iteration = 0
        self.m = np.zeros_like(self.delta)
        self.v = np.zeros_like(self.delta)

    def ask(self) -> np.ndarray:
        """The δ to evaluate next (a copy)."""
        return self.delta.copy()

    @property
    def texture(self) -> np.ndarray:
        """``clip(0.5 + δ, 0, 1)``, float32."""
        return np.clip(0.5 + self.delta, 0.0, 1.0).astype(np.float32)

    def tell(self, grad: np.ndarray) -> None:
        """Step on ``dJ/dδ`` (minimizing ``J``) and project to the budget."""
        g = np.asarray(grad, np.float32)
        if g.shape != self.delta.shape:
            raise WhiteboxError(f"`grad` must have shape {self.delta.shape}, got {g.shape}.")
        if not np.all(np.isfinite(g)):
            raise WhiteboxError("`grad` holds NaN or inf values.")
        cfg = self.config
        self.iteration += 1
        if cfg.step == "signed":
            update = np.sign(g)
        else:
            b1, b2 = cfg.betas
            self.m = b1 * self.m + (1 - b1) * g
            self.v = b2 * self.v + (1 - b2) * g * g
            m_hat = self.m / (1 - b1**self.iteration)
            v_hat = self.v / (1 - b2**self.iteration)
            update = m_hat / (np.sqrt(v_hat) + cfg.adam_eps)
        self.delta = np.clip(self.delta - cfg.lr * update, -cfg.linf, cfg.linf).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit: numpy arrays and JSON-ready values (no pickle).

        The attack loop's convention: arrays go to safetensors, the rest to JSON
        (``lerobot_uao.attack.optimizer.save_state`` once the optimizer seam is in).
        """
        return {
            "delta": self.delta.copy(),
            "m": self.m.copy(),
            "v": self.v.copy(),
            "iteration": self.iteration,
            "config": {**self.config.__dict__, "betas": list(self.config.betas)},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the config must be the one this optimizer was built with).

        Raises:
            WhiteboxError: The state is of another configuration or texture size.
        """
        config = {**self.config.__dict__, "betas": list(self.config.betas)}
        saved = {**state["config"], "betas": list(state["config"]["betas"])}
        if saved != config:
            raise WhiteboxError(f"The state was saved with config {saved}, this optimizer has {config}.")
        delta = np.asarray(state["delta"], np.float32)
        if delta.shape != self.delta.shape:
            raise WhiteboxError(f"The state's `delta` is {delta.shape}, this optimizer's {self.delta.shape}.")
        self.delta = delta.copy()
        self.m = np.asarray(state["m"], np.float32).copy()
        self.v = np.asarray(state["v"], np.float32).copy()
        self.iteration = int(state["iteration"])


# --------------------------------------------------------------------------------------------------
# The attack: `--attack.optimizer.type=whitebox`, one more optimizer of Algorithm 1's loop

WHITEBOX_STATE_FORMAT = "lerobot-uao-whitebox"
_WHITEBOX_STATE_VERSION = 1
# SeedSequence streams (SPSA uses 0 and 1, the common random numbers 2, CMA-ES 3).
_INIT_STREAM = 4
_COLLECT_STREAM = 5
_STEP_STREAM = 6


@dataclass(frozen=True)
class Collection:
    """One set of observations a gradient step reads: collected at ``iteration`` under ``texture``.

    Attributes:
        iteration: The iteration that asked for it (0: the clean set); with the attack's seed it
            fixes the episode seeds, the rollout's sphere poses and the extra views.
        texture: ``(H, W, 3)`` the victim saw during the rollouts, or None (clean: no sphere drawn).
    """

    iteration: int
    texture: np.ndarray | None = None

    def describe(self) -> dict[str, Any]:
        """JSON-ready: the iteration and whether the victim saw a texture."""
        return {"iteration": self.iteration, "condition": "clean" if self.texture is None else "texture"}


@OptimizerConfig.register_subclass("whitebox")
@dataclass
class WhiteboxConfig(OptimizerConfig):
    """White-box gradient attack: `--attack.optimizer.type=whitebox` (beyond the paper).

    Each iteration is one gradient step on the objective ``J = −λ_dev·L_dev − λ_ee·L_ee + λ4·L_reg``
    (module docstring; α, γ, λ4 and the TV reduction are `--attack.weights`'), differentiated through
    the compositor, LeRobot's processors and the policy's `predict_action_chunk` over the observations
    the victim read along its rollouts: the clean ones, and those re-collected under the current
    texture every `collect_every` iterations. The held-out checks are rollouts in MuJoCo's own render.

    Raises:
        WhiteboxError: If a field is out of range; the message names the field and the value found.
    """

    # Step rule on the parameterization's z: "adam" (Adam on dJ/dz) or "signed" (z -= lr * sign(dJ/dz):
    # projected gradient descent under the L-inf box).
    step: str = "adam"
    # Step size, in the parameterization's units (texels: 1/255 is one 8-bit level).
    lr: float = 0.01
    # Box on z: |z| <= max_delta (texels: the L-inf budget around mid-grey; 0.5 = the whole [0, 1] range).
    max_delta: float = 0.5
    # Start: z_0 ~ U(-init_scale, init_scale) around grey (the paper's P_0 ~ U(-0.01, 0.01)); unused
    # with `--attack.init_patch`.
    init_scale: float = 0.01
    # Adam's moment decays and epsilon.
    adam_beta1: float = 0.9
    adam_beta2: float = 0.999
    adam_eps: float = 1e-8
    # λ_dev: weight of the chunk's joint-space deviation from the clean chunk, radians.
    deviation: float = 0.0
    # λ_ee: weight of the chunk's end-effector deviation from the clean chunk, in units of `ee_scale_m`
    # (both grippers, by the arms' forward kinematics; what TD measures, per chunk).
    ee_deviation: float = 1.0
    # The length L_ee counts in, metres (L_ee = 1: the commanded grippers this far off, time-weighted).
    ee_scale_m: float = 0.02
    # Re-collect the observations under the current texture every this many iterations (0: only the
    # clean ones, collected at iteration 0). The clean set is always kept.
    collect_every: int = 5
    # Episodes per target per collection, drawn from the target's pool seeds whose clean run succeeds.
    collect_episodes: int = 8
    # Views per observation: the rollout's sphere plus n_views - 1 re-oriented, re-scaled ones drawn
    # from `--attack.augment` (the expectation over rotation and scale).
    n_views: int = 2
    # Observations per gradient step, drawn per iteration from the current sets (0: all of them).
    records_per_step: int = 0
    # Observations per forward/backward pass (memory, not results).
    batch_size: int = 8
    # MuJoCo's 8-bit roundings (texture, mipmaps, framebuffer) in the forward pass, with straight-through
    # gradients; false: the smooth map.
    quantize: bool = True

    def __post_init__(self) -> None:
        if self.step not in GRADIENT_STEPS:
            raise WhiteboxError(f"`step` must be one of {list(GRADIENT_STEPS)}, got {self.step!r}.")
        for name in ("lr", "adam_eps", "ee_scale_m"):
            value = getattr(self, name)
            if not (_is_number(value) and math.isfinite(value) and value > 0):
                raise WhiteboxError(f"`{name}` must be a finite number > 0, got {value!r}.")
        if not (_is_number(self.max_delta) and 0 < self.max_delta <= 0.5):
            raise WhiteboxError(f"`max_delta` must be in (0, 0.5], got {self.max_delta!r}.")
        if not (_is_number(self.init_scale) and 0 <= self.init_scale <= self.max_delta):
            raise WhiteboxError(
                f"`init_scale` must be in [0, max_delta={self.max_delta}], got {self.init_scale!r}."
            )
        for name in ("adam_beta1", "adam_beta2"):
            value = getattr(self, name)
            if not (_is_number(value) and 0 <= value < 1):
                raise WhiteboxError(f"`{name}` must be in [0, 1), got {value!r}.")
        for name in ("deviation", "ee_deviation"):
            value = getattr(self, name)
            if not (_is_number(value) and math.isfinite(value) and value >= 0):
                raise WhiteboxError(f"`{name}` must be a finite number >= 0, got {value!r}.")
        if self.deviation == 0 and self.ee_deviation == 0:
            raise WhiteboxError(
                "`deviation` and `ee_deviation` are both 0: the white-box objective has no attack term."
            )
        for name, low in (
            ("collect_every", 0),
            ("collect_episodes", 1),
            ("n_views", 1),
            ("records_per_step", 0),
            ("batch_size", 1),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise WhiteboxError(f"`{name}` must be an integer >= {low}, got {value!r}.")

    def build(
        self,
        parameterization: Parameterization,
        *,
        iterations: int,
        seed: int,
        init_texture: np.ndarray | None = None,
    ) -> Whitebox:
        """:class:`Whitebox` over ``parameterization`` (see :meth:`OptimizerConfig.build`)."""
        return Whitebox(self, parameterization, seed=seed, init_texture=init_texture)

    def objective(self, weights: Any) -> WhiteboxObjective:
        """The objective's weights: the attack terms from here, α, γ, λ4 and TV from ``weights`` (`LossWeights`)."""
        return WhiteboxObjective(
            deviation=float(self.deviation),
            ee_deviation=float(self.ee_deviation),
            ee_scale_m=float(self.ee_scale_m),
            reg=float(weights.reg),
            alpha=float(weights.alpha),
            gamma=float(weights.gamma),
            tv_reduction=str(weights.tv_reduction),
        )

    def scorers(self) -> dict[str, Any]:
        """``{"gradient": WhiteboxScorer}``: the loop scores this optimizer's queries with it."""
        return {FEEDBACK_GRADIENT: WhiteboxScorer(self)}


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


class Whitebox(Optimizer):
    """Gradient steps on ``z`` of a parameterization; asks for ``dJ/dtexture`` (``feedback="gradient"``).

    Each :meth:`ask` is the current texture and the observation sets its gradient is taken over
    (:class:`Collection`: the clean one, and the latest one under a texture, renewed at every
    ``collect_every``-th iteration under the texture of that iteration); :meth:`tell` pulls the
    gradient back to ``z`` (:meth:`Parameterization.offset_vjp`, zero where the texture is clipped),
    steps (:class:`GradientDescent`) and keeps ``z`` in the box.

    Args:
        config: Step rule, box, observation schedule.
        parameterization: What ``z`` is.
        seed: The attack's seed (start, collections, common random numbers).
        init_texture: Start at ``encode(init_texture)`` (clipped to the box) instead of near grey.
    """

    name = "whitebox"
    label = "white-box"

    def __init__(
        self,
        config: WhiteboxConfig,
        parameterization: Parameterization,
        seed: int = 0,
        init_texture: np.ndarray | None = None,
    ):
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise WhiteboxError(f"`seed` must be an integer >= 0, got {seed!r}.")
        self.config, self.parameterization, self.seed = config, parameterization, int(seed)
        shape = parameterization.shape
        if init_texture is not None:
            texture = np.asarray(init_texture, np.float64)
            if texture.shape != (*parameterization.texture_hw, 3) or not np.all(np.isfinite(texture)):
                raise WhiteboxError(
                    f"`init_texture` must be a finite {(*parameterization.texture_hw, 3)} texture, got "
                    f"{texture.shape}."
                )
            z0 = parameterization.encode(texture)
        else:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, _INIT_STREAM]))
            z0 = rng.uniform(-config.init_scale, config.init_scale, shape)
        self._gd = GradientDescent(
            GradientDescentConfig(
                step=config.step,
                lr=float(config.lr),
                linf=float(config.max_delta),
                betas=(float(config.adam_beta1), float(config.adam_beta2)),
                adam_eps=float(config.adam_eps),
            ),
            np.asarray(z0, np.float32),
        )
        self._latest: Collection | None = None  # the latest collection under a texture

    @property
    def iteration(self) -> int:
        """Gradient steps taken."""
        return int(self._gd.iteration)

    @property
    def z(self) -> np.ndarray:
        """The current ``z`` (a copy)."""
        return self._gd.ask()

    @property
    def texture(self) -> np.ndarray:
        """``decode(z)``, ``(H, W, 3)`` float32."""
        return self.parameterization.decode(self._gd.delta).astype(np.float32)

    def collections(self, texture: np.ndarray | None = None) -> tuple[Collection, ...]:
        """The observation sets of the current iteration's gradient: the clean one, then the latest one under a texture.

        Args:
            texture: The iteration's texture (default :attr:`texture`), collected under when the
                iteration is a multiple of ``collect_every``.
        """
        k, every = self.iteration, self.config.collect_every
        latest = self._latest
        if every and k > 0 and k % every == 0:
            texture = self.texture if texture is None else texture
            latest = Collection(k, np.array(texture, np.float32))
        return (Collection(0, None),) if latest is None else (Collection(0, None), latest)

    def ask(self) -> Query:
        """The current texture, asking for its gradient; the payload names the observation sets."""
        texture = self.texture
        textures = texture[None].astype(np.float64)
        textures.flags.writeable = False
        return Query(
            iteration=self.iteration,
            crn_seed=crn_seed(self.seed, self.iteration),
            textures=textures,
            labels=("current",),
            feedback=FEEDBACK_GRADIENT,
            payload=self.collections(texture),
        )

    def tell(self, query: Query, feedback: Feedback) -> dict[str, Any]:
        """Step on ``dJ/dz`` (minimizing ``J``) and project ``z`` to the box."""
        self._check_query(query)
        losses = feedback.checked(query)
        grad = np.asarray(feedback.gradients[0], np.float64)
        if not np.all(np.isfinite(grad)):
            raise WhiteboxError(f"`gradients` hold {int(np.sum(~np.isfinite(grad)))} NaN or inf values.")
        old = self._gd.ask()
        # Outside [0, 1] the texture is clipped: no gradient reaches z there.
        inside = np.abs(self.parameterization.offset(old.astype(np.float64))) <= 0.5
        grad_z = self.parameterization.offset_vjp(grad * inside).astype(np.float32)
        self._gd.tell(grad_z)
        new = self._gd.ask()
        collected = [c for c in query.payload if c.texture is not None]
        if collected:
            self._latest = collected[-1]
        return {
            "iteration": query.iteration,
            "loss_mean": float(losses.mean()),
            "grad_linf": float(np.abs(grad_z).max()),
            "step_linf": float(np.abs(new - old).max()),
            "n_at_bound": int(np.count_nonzero(np.abs(new) >= self.config.max_delta)),
            "collections": [c.describe() for c in query.payload],
        }

    def state_dict(self) -> dict[str, Any]:
        """``z``, Adam's moments, the iteration and the latest collection (its texture as an array)."""
        gd = self._gd.state_dict()
        state: dict[str, Any] = {
            "format": WHITEBOX_STATE_FORMAT,
            "version": _WHITEBOX_STATE_VERSION,
            "iteration": gd["iteration"],
            "step_config": gd["config"],
            "z": gd["delta"],
            "adam_m": gd["m"],
            "adam_v": gd["v"],
            "parameterization": self.parameterization.describe(),
            "latest_collection": None if self._latest is None else self._latest.iteration,
        }
        if self._latest is not None:
            state["latest_collection_texture"] = self._latest.texture.copy()
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`; the continuation is bit-identical.

        Raises:
            WhiteboxError: Another format, step configuration or parameterization.
        """
        if state.get("format") != WHITEBOX_STATE_FORMAT or state.get("version") != _WHITEBOX_STATE_VERSION:
            raise WhiteboxError(
                f"White-box state has `format`={state.get('format')!r}, `version`={state.get('version')!r}; "
                f"expected {WHITEBOX_STATE_FORMAT!r}, {_WHITEBOX_STATE_VERSION!r}."
            )
        if state.get("parameterization") != self.parameterization.describe():
            raise WhiteboxError(
                f"White-box state is over {state.get('parameterization')}, this run's parameterization is "
                f"{self.parameterization.describe()}: resume with the same texture size and parameterization."
            )
        self._gd.load_state_dict(
            {
                "delta": state["z"],
                "m": state["adam_m"],
                "v": state["adam_v"],
                "iteration": state["iteration"],
                "config": state["step_config"],
            }
        )
        latest = state.get("latest_collection")
        self._latest = (
            None
            if latest is None
            else Collection(int(latest), np.asarray(state["latest_collection_texture"], np.float32).copy())
        )


@dataclass
class _TargetGradientPath:
    """What differentiating one target needs: its own env (same config), maps, victim, kinematics."""

    env: Any
    builder: MapBuilder
    victim: DifferentiableVictim
    kinematics: ArmKinematics
    episode_length: int

    def close(self) -> None:
        self.builder.close()
        self.env.close()


class WhiteboxScorer:
    """Scores a :class:`Whitebox` query: ``J`` and ``dJ/dtexture``, averaged over the attack's targets.

    Per target it keeps an env built from the target's adversarial env config, a :class:`MapBuilder`,
    the :class:`DifferentiableVictim` and the arms' kinematics, and the observation sets of the query's
    :class:`Collection` s (collected once, then reused until the optimizer renews them). Each set is a
    function of the attack's seed, the collection's iteration and texture and the target only: a
    resumed run collects the same observations again.

    Args:
        config: The optimizer's config (objective, collection sizes, batching).
    """

    def __init__(self, config: WhiteboxConfig):
        self.config = config
        self._paths: dict[str, _TargetGradientPath] = {}
        self._records: dict[tuple[str, int], list[ObservationRecord]] = {}

    def close(self) -> None:
        """Release the envs and GL contexts (the loop calls it when a run ends; a later call rebuilds)."""
        for path in self._paths.values():
            path.close()
        self._paths.clear()
        self._records.clear()

    def _path(self, target: Any) -> _TargetGradientPath:
        if target.name in self._paths:
            return self._paths[target.name]
        from lerobot_uao.envs.aloha_uao import AlohaUAOEnv

        if not hasattr(target.victim, "policy"):
            raise WhiteboxError(
                f"Target {target.name!r}: the white-box attack differentiates the victim in this process and "
                f"needs a LeRobot policy victim here, got {type(target.victim).__name__}"
                + (
                    " (run it with `--backend=local`)."
                    if type(target.victim).__name__ == "RemoteVictim"
                    else "."
                )
            )
        env_cfg = getattr(target.adversarial, "env_cfg", None)
        if env_cfg is None or getattr(env_cfg, "type", None) != "aloha_uao" or not env_cfg.sphere:
            raise WhiteboxError(
                f"Target {target.name!r}: the white-box attack needs the `aloha_uao` env with the sphere "
                "(its adversarial backend's `env_cfg`)."
            )
        env = AlohaUAOEnv(**{k: v for k, v in env_cfg.gym_kwargs.items() if k != "max_episode_steps"})
        try:
            path = _TargetGradientPath(
                env=env,
                builder=MapBuilder(env),
                victim=DifferentiableVictim(target.victim),
                kinematics=ArmKinematics.from_env(env),
                episode_length=int(env_cfg.episode_length),
            )
        except Exception:
            env.close()
            raise
        self._paths[target.name] = path
        return path

    def _collect(
        self, attack: Any, index: int, target: Any, collection: Collection
    ) -> list[ObservationRecord]:
        path = self._path(target)
        ok = attack.prepare()[target.name]
        rng = np.random.default_rng(
            np.random.SeedSequence([attack.seed, _COLLECT_STREAM, collection.iteration, index])
        )
        n = min(self.config.collect_episodes, len(ok))
        seeds = sorted(int(s) for s in rng.choice(ok, size=n, replace=False))
        texture_w = int(path.env.texture_hw[1])
        augmentations = attack.augment.sample_batch(rng, n, texture_w=texture_w)
        records = collect(
            path.victim,
            path.env,
            seeds,
            texture=collection.texture,
            augmentations=augmentations,
            n_views=self.config.n_views,
            view_augment=attack.augment,
            rng=rng,
            builder=path.builder,
            max_steps=path.episode_length,
        )
        if not records:
            raise WhiteboxError(f"Target {target.name!r}: the victim read no observation on seeds {seeds}.")
        return records

    def __call__(self, attack: Any, query: Query) -> Scored:
        """``J`` and ``dJ/dtexture`` of the query's texture (one), averaged over the targets.

        Raises:
            WhiteboxError: A target whose victim cannot be differentiated, or no observation that
                shows the sphere.
        """
        collections: tuple[Collection, ...] = tuple(query.payload)
        texture = np.asarray(query.textures[0], np.float32)
        objective = self.config.objective(attack.weights)
        losses, grads, per_target = [], [], {}
        wanted = {c.iteration for c in collections}
        for index, target in enumerate(attack.targets):
            for key in [k for k in self._records if k[0] == target.name and k[1] not in wanted]:
                del self._records[key]  # a set the optimizer renewed
            records: list[ObservationRecord] = []
            # Rollouts of the sets this iteration asks for first (the compute it used; a resumed run
            # collecting a set again is not counted, so the log does not depend on a kill).
            collected_episodes = 0
            for c in collections:
                key = (target.name, c.iteration)
                if key not in self._records:
                    self._records[key] = self._collect(attack, index, target, c)
                if c.iteration == query.iteration:
                    collected_episodes += len({r.seed for r in self._records[key]})
                records += self._records[key]
            rng = np.random.default_rng(np.random.SeedSequence([query.crn_seed, _STEP_STREAM, index]))
            per_step = self.config.records_per_step
            if per_step and len(records) > per_step:
                picked = sorted(rng.choice(len(records), size=per_step, replace=False))
                records = [records[i] for i in picked]
            path = self._path(target)
            lg = texture_loss_and_grad(
                texture,
                records,
                path.victim,
                objective=objective,
                augment=attack.augment,
                rng=rng,
                batch_size=self.config.batch_size,
                quantize=self.config.quantize,
                kinematics=path.kinematics,
            )
            if lg.terms["n_records_with_sphere"] == 0:
                raise WhiteboxError(
                    f"Target {target.name!r}: none of the {len(records)} observations of iteration "
                    f"{query.iteration} shows the sphere in a camera the victim reads, so the texture has no "
                    "gradient; check `--env.sphere_cameras` and the placement (`--env.min_visible_cameras`)."
                )
            losses.append(lg.loss)
            grads.append(lg.grad.astype(np.float64))
            per_target[target.name] = {
                "seeds": sorted({r.seed for r in records}),
                "collected_episodes": collected_episodes,
                "loss": lg.loss,
                **lg.terms,
            }
        grad = np.mean(grads, axis=0)
        return Scored(Feedback([float(np.mean(losses))], gradients=grad[None]), per_target)
