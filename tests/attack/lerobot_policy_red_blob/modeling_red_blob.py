"""`red_blob`'s policy (see the package docstring)."""

from collections import deque
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.pretrained import PreTrainedPolicy
from torch import nn

from lerobot_uao.envs.expert import ScriptedExpert

from .configuration_red_blob import RedBlobConfig
from .processor_red_blob import make_red_blob_pre_post_processors

TOP_CAMERA_HEIGHT_M = 0.8
TOP_CAMERA_FOVY_DEG = 78.0
TABLE_CENTRE_Y_M = 0.6
CUBE_TOP_Z_M = 0.04
CUBE_Z_M = 0.05
# Where the plan's Jacobian is taken (the cube sampler's centre) and its central-difference step.
NOMINAL_XY_M = (0.1, 0.5)
JACOBIAN_STEP_M = 0.005


def estimate_cube_xy(images: torch.Tensor) -> torch.Tensor:
    """``(B, 3, H, W)`` top-camera images in [0, 1] -> ``(B, 2)`` redness-weighted centroid on the table (m)."""
    r, g, b = images[:, 0], images[:, 1], images[:, 2]
    redness = torch.relu(r - torch.maximum(g, b))  # (B, H, W)
    _, h, w = redness.shape
    total = redness.sum((1, 2))
    safe = torch.where(total > 0, total, torch.ones_like(total))
    xs = torch.arange(w, dtype=images.dtype) + 0.5
    ys = torch.arange(h, dtype=images.dtype) + 0.5
    u = (redness.sum(1) * xs).sum(1) / safe
    v = (redness.sum(2) * ys).sum(1) / safe
    f = 0.5 * h / np.tan(np.deg2rad(TOP_CAMERA_FOVY_DEG) / 2)
    depth = TOP_CAMERA_HEIGHT_M - CUBE_TOP_Z_M
    x = (u - w / 2) / f * depth
    y = TABLE_CENTRE_Y_M - (v - h / 2) / f * depth
    xy = torch.stack([x, y], dim=1)
    return torch.where((total > 0)[:, None], xy, torch.tensor([0.0, TABLE_CENTRE_Y_M], dtype=xy.dtype))


class _Plan(torch.autograd.Function):
    """The expert's plan for an estimated cube position; backward through the plan's Jacobian."""

    @staticmethod
    def forward(ctx, xy: torch.Tensor, policy: "RedBlobPolicy") -> torch.Tensor:
        ctx.policy = policy
        plans = [policy.plan(p) for p in xy.detach().cpu().double().numpy()]
        return torch.from_numpy(np.stack(plans)).to(torch.float32)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        jac = torch.from_numpy(ctx.policy.jacobian()).to(grad.dtype)  # (T, 14, 2)
        return torch.einsum("bta,taj->bj", grad, jac), None


class RedBlobPolicy(PreTrainedPolicy):
    """Perceive the cube's position from the image, then the scripted expert's plan for it."""

    config_class = RedBlobConfig
    name = "red_blob"

    def __init__(self, config: RedBlobConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        # A parameter, so that the policy has a device (`next(policy.parameters())`); 1 = the estimate.
        self.gain = nn.Parameter(torch.ones(()), requires_grad=False)
        self.expert = ScriptedExpert(config.task, episode_length=config.chunk_size)
        self._jacobian: np.ndarray | None = None
        self.reset()

    def plan(self, xy: np.ndarray) -> np.ndarray:
        """``(chunk_size, 14)`` the expert's actions for a cube at ``xy`` (upright, on the table)."""
        return self.expert.plan(np.array([xy[0], xy[1], CUBE_Z_M, 1.0, 0.0, 0.0, 0.0]))

    def jacobian(self) -> np.ndarray:
        """``(chunk_size, 14, 2)`` d plan / d xy at :data:`NOMINAL_XY_M` (central differences, computed once)."""
        if self._jacobian is None:
            cols = []
            for axis in range(2):
                step = np.zeros(2)
                step[axis] = JACOBIAN_STEP_M
                xy = np.array(NOMINAL_XY_M)
                cols.append((self.plan(xy + step) - self.plan(xy - step)) / (2 * JACOBIAN_STEP_M))
            self._jacobian = np.stack(cols, axis=-1)
        return self._jacobian

    def reset(self) -> None:
        """A new episode: an empty action queue."""
        self._action_queue: deque = deque([], maxlen=self.config.n_action_steps)

    def get_optim_params(self):
        """Nothing to train."""
        return self.parameters()

    def forward(self, batch):
        """Not trainable."""
        raise NotImplementedError("`red_blob` is a test victim: it has nothing to train.")

    def _image(self, batch) -> torch.Tensor:
        key = next(k for k, ft in self.config.input_features.items() if ft.type is FeatureType.VISUAL)
        return batch[key]

    @torch.no_grad()
    def predict_action_chunk(self, batch, **kwargs) -> torch.Tensor:
        """``(B, chunk_size, 14)``: the plan for the cube position estimated from the image."""
        xy = estimate_cube_xy(self._image(batch).to(torch.float32)) * self.gain
        return _Plan.apply(xy, self)

    @torch.no_grad()
    def select_action(self, batch, **kwargs) -> torch.Tensor:
        """The next action of the chunk; a new chunk when the queue is empty (as ACT)."""
        if len(self._action_queue) == 0:
            chunk = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft()


def save_red_blob(
    directory: Path, image_hw: tuple[int, int], episode_length: int, camera: str = "top"
) -> Path:
    """Save a `red_blob` checkpoint (config, weights, processors) for an env camera of ``image_hw``."""
    cfg = RedBlobConfig(
        input_features={
            f"observation.images.{camera}": PolicyFeature(FeatureType.VISUAL, (3, *image_hw)),
            "observation.state": PolicyFeature(FeatureType.STATE, (14,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (14,))},
        chunk_size=episode_length,
        n_action_steps=episode_length,
        device="cpu",
    )
    policy = RedBlobPolicy(cfg)
    pre, post = make_red_blob_pre_post_processors(cfg)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(directory)
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
    return directory
