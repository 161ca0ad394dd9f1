"""`red_blob`'s config (see the package docstring)."""

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode
from lerobot.configs.policies import PreTrainedConfig
from lerobot.optim.optimizers import AdamConfig


@PreTrainedConfig.register_subclass("red_blob")
@dataclass
class RedBlobConfig(PreTrainedConfig):
    """One chunk per episode, planned from the cube's estimated position."""

    # Steps per chunk, and executed per read: the episode's length (one read, at step 0).
    chunk_size: int = 150
    n_action_steps: int = 150
    # Task of the scripted plan.
    task: str = "transfer_cube"
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    def validate_features(self) -> None:
        """One camera image, the 14-d state, the 14-d action."""
        if not any(ft.type is FeatureType.VISUAL for ft in self.input_features.values()):
            raise ValueError("`red_blob` needs a camera image among its input features.")

    @property
    def observation_delta_indices(self) -> None:
        """One observation."""
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        """A chunk."""
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        """No reward."""
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        """Not trained; LeRobot asks every config for one."""
        return AdamConfig(lr=1e-4)

    def get_scheduler_preset(self) -> None:
        """No schedule."""
        return None
