"""`aloha_uao`: the LeRobot `EnvConfig` of the UAO ALOHA scene.

Stock LeRobot tools find it through the plugin shim distribution `lerobot_env_aloha_uao` (installed by
the Makefile), or explicitly with `--env.discover_packages_path=lerobot_uao.envs`:

    lerobot-eval --policy.path=outputs/train/act/checkpoints/last/pretrained_model \
        --env.type=aloha_uao --env.task=transfer_cube --env.patch_path=results/patch \
        --eval.n_episodes=50 --eval.batch_size=10
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_uao.envs import GYM_ID
from lerobot_uao.envs.render import QUALITIES
from lerobot_uao.envs.scene import CAMERAS
from lerobot_uao.envs.tasks import FPS, get_task

MODES = ("easy", "hard")


@EnvConfig.register_subclass("aloha_uao")
@dataclass
class AlohaUAOEnvConfig(EnvConfig):
    """ALOHA bimanual tasks (gym-aloha's scene and physics) with a Universal Adversarial Object."""

    # Task: transfer_cube or insertion.
    task: str | None = "transfer_cube"
    fps: int = FPS
    # Maximum control steps per episode (gym-aloha's lerobot config uses 400).
    episode_length: int = 400
    # easy: the clean table; hard: randomized lights, materials and distractor objects (from the seed).
    mode: str = "easy"
    # Cameras to observe: any subset of top, left_wrist, right_wrist.
    cameras: list[str] = field(default_factory=lambda: list(CAMERAS))
    observation_height: int = 480
    observation_width: int = 640
    # faithful: gym-aloha's shadows and multisampling; fast: neither (several times cheaper).
    render_quality: str = "faithful"
    # Put the UAO sphere in the scene (false: the clean condition, gym-aloha's scene as it is).
    sphere: bool = True
    # Cameras that see the sphere (default: all observed cameras).
    sphere_cameras: list[str] | None = None
    # Sphere radius in m (default: the patch's, else 0.03).
    radius_m: float | None = None
    # Fixed sphere centre [x, y, z] in m; unset samples a placement per episode from the seed.
    sphere_pos_m: list[float] | None = None
    # The placement must be visible in at least this many placement cameras at reset (default 2).
    min_visible_cameras: int | None = None
    # Cameras the placement rule counts (default: the sphere cameras). Every observed camera keeps a
    # seed's placement fixed whichever cameras render the sphere (a visibility study).
    placement_cameras: list[str] | None = None
    # Texture for the sphere: a patch directory (default: mid-grey).
    patch_path: str | None = None
    # Texture size [height, width] in texels when no patch is given (a patch brings its own).
    texture_hw: list[int] = field(default_factory=lambda: [128, 128])
    obs_type: str = "pixels_agent_pos"
    render_mode: str = "rgb_array"
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        get_task(self.task)  # raises, listing the known tasks
        if self.mode not in MODES:
            raise ValueError(f"Mode {self.mode!r} is not known. Available: {list(MODES)}")
        for cam in [*self.cameras, *(self.sphere_cameras or []), *(self.placement_cameras or [])]:
            if cam not in CAMERAS:
                raise ValueError(f"Camera {cam!r} is not known. Available: {list(CAMERAS)}")
        if self.render_quality not in QUALITIES:
            raise ValueError(
                f"`render_quality` must be one of {list(QUALITIES)}, got {self.render_quality!r}."
            )
        if self.radius_m is not None and not 0.0 < self.radius_m <= 0.1:
            raise ValueError(f"`radius_m` must be in (0, 0.1], got {self.radius_m!r}.")
        if len(self.texture_hw) != 2 or min(self.texture_hw) < 1:
            raise ValueError(f"`texture_hw` must be [height, width] >= 1, got {self.texture_hw!r}.")
        if self.episode_length < 1:
            raise ValueError(f"`episode_length` must be >= 1, got {self.episode_length}.")
        self.features[ACTION] = PolicyFeature(type=FeatureType.ACTION, shape=(14,))
        self.features_map[ACTION] = ACTION
        if self.obs_type == "pixels_agent_pos":
            self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(14,))
            self.features_map["agent_pos"] = OBS_STATE
        for cam in self.cameras:
            key = f"pixels/{cam}"
            self.features[key] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.observation_height, self.observation_width, 3)
            )
            self.features_map[key] = f"{OBS_IMAGES}.{cam}"

    @property
    def package_name(self) -> str:
        """Module whose import registers the gym id."""
        return "lerobot_uao.envs"

    @property
    def gym_id(self) -> str:
        """One gym id for every task; the task travels in `gym_kwargs`."""
        return GYM_ID

    @property
    def gym_kwargs(self) -> dict:
        """Keyword arguments of `AlohaUAOEnv` (plain values: they cross process boundaries)."""
        return {
            "task": self.task,
            "mode": self.mode,
            "cameras": list(self.cameras),
            "observation_height": self.observation_height,
            "observation_width": self.observation_width,
            "render_quality": self.render_quality,
            "sphere": self.sphere,
            "sphere_cameras": None if self.sphere_cameras is None else list(self.sphere_cameras),
            "radius_m": self.radius_m,
            "sphere_pos_m": self.sphere_pos_m,
            "min_visible_cameras": self.min_visible_cameras,
            "placement_cameras": None if self.placement_cameras is None else list(self.placement_cameras),
            "patch_path": self.patch_path,
            "texture_hw": tuple(self.texture_hw),
            "obs_type": self.obs_type,
            "render_mode": self.render_mode,
            "max_episode_steps": self.episode_length,
        }
