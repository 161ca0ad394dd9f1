"""`AlohaUAOEnv`: gym-aloha's bimanual tasks in MuJoCo, with a Universal Adversarial Object.

Same 14-d joint-position action and 14-d qpos state as gym-aloha, same reset distribution for a seed,
same success rule (reward 4), same physics stepping (dm_control's legacy step: `mj_step2`, `mj_step`
for the remaining substeps, `mj_step1`), so a policy trained in gym-aloha sees the same world. The UAO
and the Hard-mode distractors are visual only and never collide.

Randomness: the task objects use gym-aloha's `np.random.RandomState(seed)`; the UAO placement and the
Hard-mode scene draw from their own streams `np.random.default_rng([seed, k])`, so adding the sphere
never moves the cube. Same seed -> same scene, same placement, same pixels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from lerobot_uao.envs.render import QUALITIES, MultiCameraRenderer
from lerobot_uao.envs.scene import (
    CAMERAS,
    DISTRACTOR_GROUP,
    DISTRACTOR_SHAPES,
    SPHERE_GROUP,
    build_spec,
    resolve_ids,
)
from lerobot_uao.envs.tasks import (
    CONTROL_DT_S,
    FPS,
    START_ARM_QPOS,
    SUCCESS_REWARD,
    ContactReader,
    get_task,
    normalize_gripper_position,
    unnormalize_gripper_position,
)
from lerobot_uao.patch import DEFAULT_RADIUS_M, Patch

MODES = ("easy", "hard")
# Per-episode `reset(options=...)` keys (LeRobot's own `lerobot_new_rollout` flag is also accepted).
RESET_OPTIONS = ("texture", "sphere_quat_wxyz", "sphere_scale")
# Where the sphere may be placed (x, y ranges in m, world frame; the table top is at z = 0).
WORKSPACE_XY_M = ((-0.3, 0.3), (0.3, 0.85))
# Minimum clearance (m) between the sphere and any task object or arm geom at reset.
CLEARANCE_M = 0.02
_PLACEMENT_STREAM, _HARD_STREAM = 1, 2
_HIDDEN_Z_M = -1.0  # parked under the floor when absent


class PlacementError(ValueError):
    """The UAO cannot be placed so that it satisfies the visibility / clearance constraints."""


@dataclass
class SpherePose:
    """Where the UAO is: centre (m, world), orientation (wxyz) and radius (m, after scaling)."""

    pos_m: np.ndarray
    quat_wxyz: np.ndarray
    radius_m: float


class AlohaUAOEnv(gym.Env):
    """ALOHA bimanual tasks with an optional textured adversarial sphere.

    Observations (`obs_type="pixels_agent_pos"`, LeRobot's layout): `{"pixels": {camera: (H, W, 3)
    uint8}, "agent_pos": (14,) float64}`. Actions: (14,) joint positions, grippers normalized (0 closed,
    1 open), left arm then right. `info` carries `is_success`, both end-effector positions
    `ee_pos_m` (2, 3) and the sphere's pose.

    Args:
        task: `transfer_cube` or `insertion`.
        mode: `easy` (the clean table) or `hard` (randomized lights, materials, distractors).
        cameras: Cameras to observe, any subset of ("top", "left_wrist", "right_wrist").
        observation_height: Image height in pixels.
        observation_width: Image width in pixels.
        render_quality: `faithful` (gym-aloha's shadows and MSAA) or `fast`.
        sphere: Put the UAO in the scene (False: the clean condition).
        sphere_cameras: Cameras that see the sphere (default: all observed cameras).
        radius_m: Sphere radius (m); default the patch's, else 0.03 as in the paper.
        sphere_pos_m: Fixed centre (x, y, z) in m; None samples one per episode from the seed.
        min_visible_cameras: The placement must be visible in at least this many of the
            `placement_cameras` at reset; default min(2, their number), the paper's 2.
        placement_cameras: The cameras that placement rule counts (default: `sphere_cameras`). Set
            to every observed camera, a seed's placement no longer depends on which cameras render
            the sphere, so a visibility study can change what is seen without moving the sphere.
        texture: Initial (H, W, 3) float texture in [0, 1]; default the patch's, else mid-grey.
        patch_path: A patch directory (`lerobot_uao.patch.Patch`) giving the texture and radius.
        texture_hw: Texture size in texels.
        obs_type: `pixels_agent_pos` (default) or `pixels`.
        render_mode: Only `rgb_array`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(
        self,
        task: str = "transfer_cube",
        mode: str = "easy",
        cameras: Sequence[str] = CAMERAS,
        observation_height: int = 480,
        observation_width: int = 640,
        render_quality: str = "faithful",
        sphere: bool = True,
        sphere_cameras: Sequence[str] | None = None,
        radius_m: float | None = None,
        sphere_pos_m: Sequence[float] | None = None,
        min_visible_cameras: int | None = None,
        placement_cameras: Sequence[str] | None = None,
        texture: np.ndarray | None = None,
        patch_path: str | None = None,
        texture_hw: tuple[int, int] = (128, 128),
        obs_type: str = "pixels_agent_pos",
        render_mode: str = "rgb_array",
    ):
        super().__init__()
        self.task_spec = get_task(task)
        patch = None
        if patch_path is not None:
            patch = Patch.load(patch_path)
            texture_hw = patch.texture_hw
            if texture is None:
                texture = patch.texture
        if radius_m is None:
            radius_m = patch.radius_m if patch is not None else DEFAULT_RADIUS_M
        if mode not in MODES:
            raise ValueError(f"Mode {mode!r} is not known. Available: {list(MODES)}")
        cameras = tuple(cameras)
        if not cameras:
            raise ValueError(f"`cameras` must name at least one of {list(CAMERAS)}.")
        for cam in cameras:
            if cam not in CAMERAS:
                raise ValueError(f"Camera {cam!r} is not known. Available: {list(CAMERAS)}")
        if len(set(cameras)) != len(cameras):
            raise ValueError(f"`cameras` lists a camera twice: {list(cameras)}")
        sphere_cameras = cameras if sphere_cameras is None else tuple(sphere_cameras)
        for cam in sphere_cameras:
            if cam not in cameras:
                raise ValueError(
                    f"`sphere_cameras` names {cam!r}, which is not observed. Observed: {list(cameras)}"
                )
        placement_cameras = sphere_cameras if placement_cameras is None else tuple(placement_cameras)
        for cam in placement_cameras:
            if cam not in cameras:
                raise ValueError(
                    f"`placement_cameras` names {cam!r}, which is not observed. Observed: {list(cameras)}"
                )
        if render_quality not in QUALITIES:
            raise ValueError(f"`render_quality` must be one of {list(QUALITIES)}, got {render_quality!r}.")
        if not 0.0 < radius_m <= 0.1:
            raise ValueError(f"`radius_m` must be in (0, 0.1], got {radius_m!r}.")
        if obs_type not in ("pixels", "pixels_agent_pos"):
            raise ValueError(f"`obs_type` must be 'pixels' or 'pixels_agent_pos', got {obs_type!r}.")
        if render_mode != "rgb_array":
            raise ValueError(f"`render_mode` must be 'rgb_array', got {render_mode!r}.")
        if min_visible_cameras is None:
            min_visible_cameras = min(2, len(placement_cameras))
        if not 0 <= min_visible_cameras <= len(placement_cameras):
            raise ValueError(
                f"`min_visible_cameras` must be in [0, {len(placement_cameras)}] (the cameras the "
                f"placement counts: {list(placement_cameras)}), got {min_visible_cameras!r}."
            )
        if observation_height < 8 or observation_width < 8:
            raise ValueError(
                f"Image size must be at least 8x8, got {observation_height}x{observation_width}."
            )

        self.task = task
        self.mode = mode
        self.cameras = cameras
        self.sphere_cameras = sphere_cameras
        self.placement_cameras = placement_cameras
        self.sphere_enabled = bool(sphere)
        self.base_radius_m = float(radius_m)
        self.fixed_sphere_pos_m = None if sphere_pos_m is None else np.asarray(sphere_pos_m, float).reshape(3)
        self.min_visible_cameras = int(min_visible_cameras)
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.observation_height, self.observation_width = int(observation_height), int(observation_width)
        self.render_quality = render_quality

        spec = build_spec(
            task,
            texture_hw=texture_hw,
            radius_m=radius_m,
            offscreen_hw=(observation_height, observation_width),
        )
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.ids = resolve_ids(self.model, task)
        self._contacts = ContactReader(self.model)
        self._n_substeps = round(CONTROL_DT_S / self.model.opt.timestep)
        self._renderer = MultiCameraRenderer(
            self.model, cameras, observation_height, observation_width, render_quality
        )
        self._images = {
            cam: np.zeros((observation_height, observation_width, 3), np.uint8) for cam in cameras
        }

        m, ids = self.model, self.ids
        vadr, vnum = m.mesh_vertadr[ids.sphere_mesh], m.mesh_vertnum[ids.sphere_mesh]
        self._mesh_slice = slice(vadr, vadr + vnum)
        self._unit_mesh_vert = m.mesh_vert[self._mesh_slice] / radius_m  # (V, 3) unit sphere
        self._radius_m = radius_m
        tadr = m.tex_adr[ids.sphere_texture]
        self.texture_hw = (int(m.tex_height[ids.sphere_texture]), int(m.tex_width[ids.sphere_texture]))
        self._tex_slice = slice(tadr, tadr + self.texture_hw[0] * self.texture_hw[1] * 3)
        # The scene as authored, restored in Easy mode after a Hard episode.
        self._base_visual = {
            "light_dir": m.light_dir.copy(),
            "light_diffuse": m.light_diffuse.copy(),
            "light_specular": m.light_specular.copy(),
            "headlight_ambient": m.vis.headlight.ambient.copy(),
            "geom_rgba": m.geom_rgba.copy(),
            "geom_matid": m.geom_matid.copy(),
            "geom_size": m.geom_size.copy(),
        }
        self._ray_groups = np.ones(6, np.uint8)  # mj_ray sees every group, the sphere's included

        # Spaces, in LeRobot's layout.
        pixels = spaces.Dict(
            {
                cam: spaces.Box(0, 255, (observation_height, observation_width, 3), dtype=np.uint8)
                for cam in cameras
            }
        )
        if obs_type == "pixels":
            self.observation_space = spaces.Dict({"pixels": pixels})
        else:
            self.observation_space = spaces.Dict(
                {"pixels": pixels, "agent_pos": spaces.Box(-1000.0, 1000.0, (14,), dtype=np.float64)}
            )
        # gym-aloha declares [-1, 1] although joint targets exceed it; we keep its declaration.
        self.action_space = spaces.Box(-1.0, 1.0, (14,), dtype=np.float32)

        self.sphere_pose: SpherePose | None = None
        self.object_poses: np.ndarray | None = None
        self.episode_seed: int | None = None
        self.set_texture(np.full((*self.texture_hw, 3), 0.5, np.float32) if texture is None else texture)

    # ----------------------------------------------------------------------------------------------
    # LeRobot conventions
    @property
    def task_description(self) -> str:
        """The task's language instruction (LeRobot reads it with `env.call("task_description")`)."""
        return self.task_spec.description

    # ----------------------------------------------------------------------------------------------
    # The UAO
    def set_texture(self, texture: np.ndarray) -> None:
        """Replace the sphere's texture in place (no model rebuild; about 1 ms).

        Args:
            texture: (H, W, 3) float in [0, 1] (or uint8), H x W = the scene's `texture_hw`.
        """
        tex = np.asarray(texture)
        if tex.shape != (*self.texture_hw, 3):
            raise ValueError(f"`texture` must have shape {(*self.texture_hw, 3)}, got {tex.shape}.")
        if tex.dtype != np.uint8:
            if not np.all(np.isfinite(tex)):
                raise ValueError("`texture` holds NaN or inf values.")
            if tex.min() < 0.0 or tex.max() > 1.0:
                raise ValueError(f"`texture` must lie in [0, 1], got [{tex.min():.4g}, {tex.max():.4g}].")
            tex = np.round(tex * 255.0).astype(np.uint8)
        self.model.tex_data[self._tex_slice] = tex.reshape(-1)
        self._renderer.upload_texture(self.ids.sphere_texture)

    def get_texture(self) -> np.ndarray:
        """The texture now on the sphere, (H, W, 3) uint8."""
        return self.model.tex_data[self._tex_slice].reshape(*self.texture_hw, 3).copy()

    def set_sphere_radius(self, radius_m: float) -> None:
        """Rescale the sphere (augmentation's scale s multiplies the base radius)."""
        if not 0.0 < radius_m <= 0.2:
            raise ValueError(f"`radius_m` must be in (0, 0.2], got {radius_m!r}.")
        if radius_m == self._radius_m:
            return
        self.model.mesh_vert[self._mesh_slice] = self._unit_mesh_vert * radius_m
        self._renderer.upload_mesh(self.ids.sphere_mesh)
        self._radius_m = float(radius_m)
        if self.sphere_pose is not None:
            self.sphere_pose.radius_m = self._radius_m

    def set_sphere_pose(
        self, pos_m: Sequence[float] | None = None, quat_wxyz: Sequence[float] | None = None
    ) -> None:
        """Move / rotate the sphere (e.g. augmentation's rotation θ), effective from the next render."""
        mid = self.ids.sphere_mocap
        if pos_m is not None:
            self.data.mocap_pos[mid] = np.asarray(pos_m, float)
        if quat_wxyz is not None:
            q = np.asarray(quat_wxyz, float)
            self.data.mocap_quat[mid] = q / np.linalg.norm(q)
        mujoco.mj_kinematics(self.model, self.data)
        self.sphere_pose = SpherePose(
            self.data.mocap_pos[mid].copy(), self.data.mocap_quat[mid].copy(), self._radius_m
        )

    def sphere_visibility(self) -> dict[str, bool]:
        """Whether the sphere's centre is in view and unoccluded, per camera the sphere is shown to."""
        return self._visibility(self.sphere_cameras)

    def _visibility(self, cameras: Sequence[str]) -> dict[str, bool]:
        return {cam: self._sees_sphere(cam) for cam in cameras}

    def _sees_sphere(self, cam: str) -> bool:
        m, d = self.model, self.data
        cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, cam)
        cam_pos, cam_mat = d.cam_xpos[cid], d.cam_xmat[cid].reshape(3, 3)
        centre = d.geom_xpos[self.ids.sphere_geom]
        rel = cam_mat.T @ (centre - cam_pos)  # camera frame: looks along -z, y up
        if rel[2] >= -1e-6:
            return False
        f = 0.5 * self.observation_height / np.tan(np.deg2rad(m.cam_fovy[cid]) / 2)
        u = self.observation_width / 2 + f * rel[0] / -rel[2]
        v = self.observation_height / 2 - f * rel[1] / -rel[2]
        if not (0 <= u < self.observation_width and 0 <= v < self.observation_height):
            return False
        # First geom hit on the ray from the camera to the centre must be the sphere itself.
        geomid = np.zeros(1, np.int32)
        direction = centre - cam_pos
        mujoco.mj_ray(m, d, cam_pos, direction, self._ray_groups, 1, -1, geomid)
        return int(geomid[0]) == self.ids.sphere_geom

    def _clear_of_scene(self) -> bool:
        """The sphere keeps `CLEARANCE_M` from every task object and arm geom."""
        m, d, sg = self.model, self.data, self.ids.sphere_geom
        fromto = np.zeros(6)
        for g in range(m.ngeom):
            if g == sg or g == self.ids.table_geom or m.geom_group[g] in (SPHERE_GROUP, DISTRACTOR_GROUP):
                continue
            if mujoco.mj_geomDistance(m, d, sg, g, CLEARANCE_M, fromto) < CLEARANCE_M:
                return False
        return True

    def _place_sphere(self, rng: np.random.Generator, max_tries: int = 500) -> None:
        r = self._radius_m
        quat = self.sphere_pose.quat_wxyz if self.sphere_pose is not None else np.array([1.0, 0, 0, 0])
        if self.fixed_sphere_pos_m is not None:
            self.set_sphere_pose(self.fixed_sphere_pos_m, quat)
            self._check_placement(raise_error=True)
            return
        (x0, x1), (y0, y1) = WORKSPACE_XY_M
        for _ in range(max_tries):
            pos = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), r])  # resting on the table
            self.set_sphere_pose(pos, quat)
            if self._check_placement(raise_error=False):
                return
        raise PlacementError(
            f"No UAO placement in the workspace x∈{WORKSPACE_XY_M[0]}, y∈{WORKSPACE_XY_M[1]} m after "
            f"{max_tries} tries is visible in at least `min_visible_cameras`={self.min_visible_cameras} of "
            f"the placement's cameras {list(self.placement_cameras)} and {CLEARANCE_M} m clear of the task "
            "objects and arms. Lower `min_visible_cameras`, count more cameras (`placement_cameras`, "
            "`sphere_cameras`), or fix `sphere_pos_m`."
        )

    def _check_placement(self, raise_error: bool) -> bool:
        visible = self._visibility(self.placement_cameras)
        n_visible = sum(visible.values())
        clear = self._clear_of_scene()
        if raise_error and not clear:
            raise PlacementError(
                f"UAO at {self.sphere_pose.pos_m.round(3).tolist()} m overlaps a task object or an arm "
                f"(needs {CLEARANCE_M} m clearance). Choose another `sphere_pos_m`."
            )
        if raise_error and n_visible < self.min_visible_cameras:
            seen = [c for c, v in visible.items() if v]
            raise PlacementError(
                f"UAO at {self.sphere_pose.pos_m.round(3).tolist()} m is visible in {seen} but "
                f"`min_visible_cameras`={self.min_visible_cameras} requires that many of "
                f"{list(self.placement_cameras)}. Move `sphere_pos_m` or lower `min_visible_cameras`."
            )
        return clear and n_visible >= self.min_visible_cameras

    # ----------------------------------------------------------------------------------------------
    # Hard mode
    def _apply_visual_mode(self, rng: np.random.Generator | None) -> None:
        m, base = self.model, self._base_visual
        m.light_dir[:] = base["light_dir"]
        m.light_diffuse[:] = base["light_diffuse"]
        m.light_specular[:] = base["light_specular"]
        m.vis.headlight.ambient[:] = base["headlight_ambient"]
        m.geom_rgba[:] = base["geom_rgba"]
        m.geom_matid[:] = base["geom_matid"]
        m.geom_size[:] = base["geom_size"]
        for mid in self.ids.distractor_mocaps:
            self.data.mocap_pos[mid] = [0.0, 0.6, _HIDDEN_Z_M]
        if rng is None:
            return
        # Lighting: direction tilted up to ~35 degrees, intensity x[0.5, 1.5], a colour tint.
        for i in range(m.nlight):
            d = base["light_dir"][i] + rng.normal(0.0, 0.35, 3)
            m.light_dir[i] = d / np.linalg.norm(d)
            tint = rng.uniform(0.75, 1.0, 3)
            m.light_diffuse[i] = np.clip(
                base["light_diffuse"][i] * rng.uniform(0.5, 1.5) * tint / tint.max(), 0, 1
            )
        m.vis.headlight.ambient[:] = np.clip(base["headlight_ambient"] * rng.uniform(0.6, 1.3), 0, 1)
        # Table: another colour, or a checker material; task objects: jittered shade of their colour.
        t = self.ids.table_geom
        m.geom_rgba[t, :3] = rng.uniform(0.1, 0.6, 3)
        if rng.random() < 0.5:
            m.geom_matid[t] = self.ids.table_material
        for g in self.ids.object_geoms:
            m.geom_rgba[g, :3] = np.clip(
                base["geom_rgba"][g, :3] * rng.uniform(0.7, 1.0) + rng.uniform(0, 0.2, 3), 0, 1
            )
        # 2-4 distractors on the table, clear of the objects, the arms and the sphere.
        n = int(rng.integers(2, len(DISTRACTOR_SHAPES) + 1))
        chosen = rng.choice(len(DISTRACTOR_SHAPES), size=n, replace=False)
        (x0, x1), (y0, y1) = WORKSPACE_XY_M
        for k in chosen:
            g, mid = self.ids.distractor_geoms[k], self.ids.distractor_mocaps[k]
            m.geom_size[g] = base["geom_size"][g] * rng.uniform(0.8, 1.3)
            m.geom_rgba[g] = [*rng.uniform(0.05, 0.95, 3), 1.0]
            yaw = rng.uniform(0, 2 * np.pi)
            self.data.mocap_quat[mid] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            for _ in range(50):
                self.data.mocap_pos[mid] = [rng.uniform(x0, x1), rng.uniform(y0, y1), 0.03]
                mujoco.mj_kinematics(m, self.data)
                if self._distractor_clear(g):
                    break
            else:
                self.data.mocap_pos[mid] = [0.0, 0.6, _HIDDEN_Z_M]

    def _distractor_clear(self, g: int) -> bool:
        m, d, fromto = self.model, self.data, np.zeros(6)
        for other in range(m.ngeom):
            if other in (g, self.ids.table_geom) or m.geom_group[other] == DISTRACTOR_GROUP:
                continue
            if mujoco.mj_geomDistance(m, d, g, other, CLEARANCE_M, fromto) < CLEARANCE_M:
                return False
        return True

    # ----------------------------------------------------------------------------------------------
    # gymnasium API
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset to the seed's episode.

        `options` may hold `texture` ((H, W, 3) in [0, 1]), `sphere_quat_wxyz` and `sphere_scale`
        (multiplies `radius_m`), applied before the placement is sampled.
        """
        super().reset(seed=seed)
        if seed is None:
            # gymnasium semantics: an unseeded reset continues the env's own (seeded) stream.
            seed = int(self.np_random.integers(0, 2**31 - 1))
        self.episode_seed = int(seed)
        options = options or {}
        unknown = sorted(set(options) - set(RESET_OPTIONS) - {"lerobot_new_rollout"})
        if unknown:
            raise ValueError(f"Unknown reset option(s) {unknown}. Available: {list(RESET_OPTIONS)}")
        if "texture" in options:
            self.set_texture(options["texture"])
        self.set_sphere_radius(self.base_radius_m * float(options.get("sphere_scale", 1.0)))

        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:16] = START_ARM_QPOS
        d.ctrl[:] = START_ARM_QPOS
        self.object_poses = self.task_spec.sample_object_poses(seed)  # (n_objects, 7)
        d.qpos[16 : 16 + self.object_poses.size] = self.object_poses.reshape(-1)
        mujoco.mj_forward(m, d)

        self._apply_visual_mode(np.random.default_rng([seed, _HARD_STREAM]) if self.mode == "hard" else None)
        quat = options.get("sphere_quat_wxyz", (1.0, 0.0, 0.0, 0.0))
        self.sphere_pose = SpherePose(np.zeros(3), np.asarray(quat, float), self._radius_m)
        if self.sphere_enabled:
            self._place_sphere(np.random.default_rng([seed, _PLACEMENT_STREAM]))
        else:
            self.set_sphere_pose([0.0, 0.6, _HIDDEN_Z_M], quat)
        if self.mode == "hard":
            self._reseat_distractors_clear_of_sphere()
        mujoco.mj_forward(m, d)
        info = {"is_success": False, **self._info()}
        if self.sphere_enabled:
            info["sphere_visible"] = self.sphere_visibility()
        return self._observation(), info

    def _reseat_distractors_clear_of_sphere(self) -> None:
        # Distractors were placed before the sphere; hide any that ended up overlapping it.
        fromto = np.zeros(6)
        for g, mid in zip(self.ids.distractor_geoms, self.ids.distractor_mocaps, strict=True):
            if self.data.mocap_pos[mid][2] < 0 or not self.sphere_enabled:
                continue
            if (
                mujoco.mj_geomDistance(self.model, self.data, g, self.ids.sphere_geom, CLEARANCE_M, fromto)
                < CLEARANCE_M
            ):
                self.data.mocap_pos[mid] = [0.0, 0.6, _HIDDEN_Z_M]
        mujoco.mj_kinematics(self.model, self.data)

    def step(self, action: np.ndarray):
        """Apply one 14-d joint-position action for one control step (0.02 s)."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (14,):
            raise ValueError(f"`action` must have shape (14,), got {action.shape}.")
        m, d = self.model, self.data
        left_g = unnormalize_gripper_position(action[6])
        right_g = unnormalize_gripper_position(action[13])
        d.ctrl[:] = np.concatenate([action[:6], [left_g, -left_g], action[7:13], [right_g, -right_g]])
        # dm_control's legacy step: mj_step1 already ran for this state (reset's mj_forward or the
        # previous step's trailing mj_step1), so finish it, run the remaining substeps, then bring
        # positions and contacts up to date for the reward and the render.
        mujoco.mj_step2(m, d)
        if self._n_substeps > 1:
            mujoco.mj_step(m, d, self._n_substeps - 1)
        mujoco.mj_step1(m, d)

        reward = self.task_spec.reward(self._contacts, d)
        success = reward == SUCCESS_REWARD
        info = {"is_success": bool(success), **self._info()}
        return self._observation(), float(reward), bool(success), False, info

    def qpos14(self) -> np.ndarray:
        """The 14-d state: 6 joints + normalized gripper opening, per arm (gym-aloha's `agent_pos`)."""
        q = self.data.qpos
        return np.concatenate(
            [q[:6], [normalize_gripper_position(q[6])], q[8:14], [normalize_gripper_position(q[14])]]
        )

    def ee_positions(self) -> np.ndarray:
        """(2, 3) left and right end-effector positions (m): midpoints between each gripper's fingers."""
        x = self.data.xpos
        lf, rf = self.ids.left_finger_bodies, self.ids.right_finger_bodies
        return np.stack([(x[lf[0]] + x[lf[1]]) / 2, (x[rf[0]] + x[rf[1]]) / 2])

    def _info(self) -> dict[str, Any]:
        info: dict[str, Any] = {"ee_pos_m": self.ee_positions()}
        if self.sphere_enabled and self.sphere_pose is not None:
            info["sphere_pos_m"] = self.sphere_pose.pos_m.copy()
        return info

    def _observation(self) -> dict[str, Any]:
        sphere_cams = self.sphere_cameras if self.sphere_enabled else ()
        self._renderer.render(self.data, sphere_cams, show_distractors=self.mode == "hard", out=self._images)
        pixels = {cam: img.copy() for cam, img in self._images.items()}
        if self.obs_type == "pixels":
            return {"pixels": pixels}
        return {"pixels": pixels, "agent_pos": self.qpos14()}

    def render(self) -> np.ndarray:
        """The last observed frames of every camera side by side, (H, W * n_cameras, 3) uint8."""
        return np.concatenate([self._images[c] for c in self.cameras], axis=1)

    def close(self) -> None:
        """Release the GL context."""
        if getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None
