"""The gradient core of the white-box texture attack: observations, a differentiable victim, loss and gradient.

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

The objective (minimized)
-------------------------
``J = −λ_dev · L_dev + λ_reg · L_reg(δ)``, where, for a record with clean chunk ``a⁰`` and attacked
chunk ``a`` (``T`` steps of unnormalized joint targets, radians, grippers in [0, 1])::

    L_dev = Σ_t w_t sqrt(‖a_t − a⁰_t‖² + ε²) / Σ_t w_t,    w_t = exp(α t / T),  t = 1..T

averaged over records, and ``L_reg = ‖δ‖_∞ + γ TV(δ)`` is the paper's regularizer
(:func:`lerobot_uao.attack.losses.reg_loss`, same γ and TV reduction). Why this one: a chunked policy
executes its chunk open loop, so the predicted chunk *is* the commanded trajectory until the next
read; its deviation from the clean chunk is the differentiable counterpart of the paper's ``L_traj``
(same time weights ``exp(α t / T)``, favouring late deviations that compound) and the way to its
``L_task`` (a chunk that steers the gripper away fails the grasp), whereas success and shake are
functions of closed-loop rollouts with no gradient. ``ε`` keeps the gradient defined where the two
chunks coincide.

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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lerobot_uao.attack.augment import Augmentation, AugmentConfig
from lerobot_uao.attack.compositor import MapBuilder, SphereMaps, SphereNotVisibleError, composite
from lerobot_uao.attack.losses import TV_REDUCTIONS

__all__ = [
    "DifferentiableVictim",
    "GradientDescent",
    "GradientDescentConfig",
    "LossGrad",
    "ObservationRecord",
    "WhiteboxError",
    "WhiteboxObjective",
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
    """Weights of the white-box objective ``J = −λ_dev · L_dev + λ_reg · L_reg`` (see the module docstring)."""

    # λ_dev: weight of the chunk deviation from the clean chunk (maximized).
    deviation: float = 1.0
    # λ_reg: weight of the paper's L_reg = ‖δ‖∞ + γ·TV(δ) (minimized); the paper's λ4.
    reg: float = 0.05
    # α of the time weights exp(α t / T) over the chunk (LossWeights.alpha's default).
    alpha: float = 1.0
    # γ: weight of TV inside L_reg (LossWeights.gamma's default).
    gamma: float = 1.0
    # TV reduction over texels and channels: "mean" or "sum" (LossWeights.tv_reduction's default).
    tv_reduction: str = "mean"
    # ε in sqrt(‖a − a⁰‖² + ε²): keeps the gradient defined where the chunks coincide (radians).
    eps: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("deviation", "reg", "alpha", "gamma", "eps"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value)):
                raise WhiteboxError(f"`{name}` must be a finite number, got {value!r}.")
        for name in ("deviation", "reg", "gamma"):
            if getattr(self, name) < 0:
                raise WhiteboxError(f"`{name}` must be >= 0, got {getattr(self, name)!r}.")
        if self.deviation == 0 and self.reg == 0:
            raise WhiteboxError("`deviation` and `reg` are both 0: nothing to optimize.")
        if not self.eps > 0:
            raise WhiteboxError(f"`eps` must be > 0, got {self.eps!r}.")
        if self.tv_reduction not in TV_REDUCTIONS:
            raise WhiteboxError(
                f"`tv_reduction` must be one of {list(TV_REDUCTIONS)}, got {self.tv_reduction!r}."
            )

    def deviation_loss(self, chunk: torch.Tensor, clean_chunk: torch.Tensor) -> torch.Tensor:
        """``(B,)`` time-weighted deviation ``L_dev`` of each chunk from its clean chunk."""
        t = chunk.shape[1]
        w = torch.exp(self.alpha * torch.arange(1, t + 1, dtype=chunk.dtype, device=chunk.device) / t)
        dist = torch.sqrt(((chunk - clean_chunk) ** 2).sum(-1) + self.eps**2)  # (B, T)
        return (dist * w).sum(1) / w.sum()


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

    Returns:
        The :class:`LossGrad`.

    Raises:
        WhiteboxError: No records, a ``delta`` of the wrong shape or not finite, or records of
            another texture size.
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
        # Only dJ/dδ: autograd.grad leaves the policy's weights (shared with the black-box path) alone
        # and skips their gradients.
        if dev.requires_grad:  # else no record of this minibatch shows the sphere
            (g,) = torch.autograd.grad(-objective.deviation * dev, d, allow_unused=True)
            if g is not None:
                grad_sum = g if grad_sum is None else grad_sum + g
        dev_sum += float(dev.detach())
    reg = reg_loss_torch(d, objective.gamma, objective.tv_reduction)
    (g,) = torch.autograd.grad(objective.reg * reg, d)
    grad_sum = g if grad_sum is None else grad_sum + g
    loss = -objective.deviation * dev_sum + objective.reg * float(reg.detach())
    grad = grad_sum.detach().numpy().astype(np.float32)
    return LossGrad(
        loss=float(loss),
        grad=grad,
        terms={
            "deviation": dev_sum,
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
