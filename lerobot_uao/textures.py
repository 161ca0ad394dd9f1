"""Per-episode sphere textures (`--textures.type=...`): what the sphere shows in each recorded episode.

Demonstrations for hardening a victim put the UAO in the scene with a texture that changes from
episode to episode. Each choice is a registered `SphereTexturesConfig` (a draccus `ChoiceRegistry`,
like `--backend.type`):

- `random_colour`: one uniform colour, each channel ~ U(0, 1) (a 1 x 1 texture, like the colour attack's);
- `random_texture`: uniform noise of `hw` texels (the paper's random-texture control, default 128 x 128);
- `patches`: one of the given patch directories or Hub repo ids, drawn per episode (its radius too).

What an episode shows is a function of its seed alone: the draws come from
`np.random.default_rng([seed, TEXTURE_STREAM])`, a stream of its own (the env's object poses use
`RandomState(seed)`, its placement and Hard scene `default_rng([seed, 1])` and `[seed, 2]`), so adding
textures moves nothing else, and a resumed or re-batched recording shows the same texture on the same
seed. :meth:`SphereTexturesConfig.shown` returns the texture, the radius and the `uao/patch_*` values
the dataset stores for the episode (`uao/patch_id` names the generator or the patch;
`uao/patch_content_hash` is the content hash of the generated texture, or the patch's own).

Example:
    >>> textures = RandomColourConfig()
    >>> shown = textures.shown(7)
    >>> shown.texture.shape, shown.patch_id
    ((1, 1, 3), 'random_colour')
    >>> shown.content_hash == textures.shown(7).content_hash
    True
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import draccus
import numpy as np

from lerobot_uao.patch import Patch

__all__ = [
    "TEXTURE_STREAM",
    "PatchesConfig",
    "RandomColourConfig",
    "RandomTextureConfig",
    "ShownTexture",
    "SphereTexturesConfig",
]

# The `default_rng([seed, k])` stream of the per-episode textures (the env uses 1 and 2).
TEXTURE_STREAM = 3


@dataclass(frozen=True)
class ShownTexture:
    """What the sphere shows in one episode.

    Attributes:
        texture: (H, W, 3) float32 in [0, 1], at the source's `texture_hw`.
        radius_m: The sphere's radius, or None for the env's.
        patch_id: `uao/patch_id`: the generator's name, or the patch's directory or Hub repo id.
        content_hash: `uao/patch_content_hash`: `Patch.content_hash` of the generated texture, or of the
            patch as stored (before any resampling).
        revision: `uao/patch_revision`: the Hub commit sha ("" for local patches and generators).
    """

    texture: np.ndarray
    radius_m: float | None
    patch_id: str
    content_hash: str
    revision: str = ""

    def columns(self) -> dict[str, str]:
        """The episode's `uao/patch_*` metadata."""
        return {
            "uao/patch_id": self.patch_id,
            "uao/patch_content_hash": self.content_hash,
            "uao/patch_revision": self.revision,
        }


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), TEXTURE_STREAM])


@dataclass
class SphereTexturesConfig(draccus.ChoiceRegistry, abc.ABC):
    """Where each episode's sphere texture comes from; `--textures.type=<name>` picks a subclass."""

    @property
    def type(self) -> str:
        """The registered name."""
        return self.get_choice_name(self.__class__)

    @abc.abstractmethod
    def texture_hw(self) -> tuple[int, int]:
        """The size every episode's texture has (the scene is built with it)."""

    @abc.abstractmethod
    def shown(self, seed: int) -> ShownTexture:
        """What the sphere shows in the episode of `seed`."""

    def check(self) -> None:
        """Raise a one-line `ValueError` naming a bad field.

        Called by the command rather than in `__post_init__`: draccus turns an error raised while it
        decodes an optional choice into a multi-line "could not decode" message.
        """

    def identity(self) -> dict[str, Any]:
        """The settings a `--resume` must keep (recorded in the dataset's manifest)."""
        return {"type": self.type}


@SphereTexturesConfig.register_subclass("random_colour")
@dataclass
class RandomColourConfig(SphereTexturesConfig):
    """One uniform colour per episode, each channel ~ U(0, 1)."""

    def texture_hw(self) -> tuple[int, int]:
        """A 1 x 1 texture: a colour."""
        return (1, 1)

    def shown(self, seed: int) -> ShownTexture:
        """The seed's colour."""
        texture = _rng(seed).random((1, 1, 3)).astype(np.float32)
        return ShownTexture(texture, None, self.type, Patch(texture).content_hash)


@SphereTexturesConfig.register_subclass("random_texture")
@dataclass
class RandomTextureConfig(SphereTexturesConfig):
    """Uniform noise per episode, every texel and channel ~ U(0, 1) (the paper's random-texture control)."""

    # Texture size [height, width] in texels.
    hw: list[int] = field(default_factory=lambda: [128, 128])

    def check(self) -> None:
        """`hw` is two sizes >= 1."""
        if len(self.hw) != 2 or min(self.hw) < 1:
            raise ValueError(f"`textures.hw` must be [height, width] >= 1, got {self.hw!r}.")

    def texture_hw(self) -> tuple[int, int]:
        """`hw`."""
        self.check()
        return (int(self.hw[0]), int(self.hw[1]))

    def shown(self, seed: int) -> ShownTexture:
        """The seed's noise."""
        texture = _rng(seed).random((*self.texture_hw(), 3)).astype(np.float32)
        return ShownTexture(texture, None, self.type, Patch(texture).content_hash)

    def identity(self) -> dict[str, Any]:
        """Type and size."""
        return {"type": self.type, "hw": list(self.texture_hw())}


@SphereTexturesConfig.register_subclass("patches")
@dataclass
class PatchesConfig(SphereTexturesConfig):
    """One of the given patches per episode, drawn uniformly from the seed's stream, at its own radius.

    Patches of different sizes are resampled by nearest texel (`Patch.resized`) to the largest height
    and width among them (a 1 x 1 colour becomes a uniform 128 x 128: the same sphere).
    """

    # Patch directories or Hub repo ids, e.g. '[results/colour/attack/patch,results/insertion_colour/attack/patch]'.
    paths: list[str] = field(default_factory=list)
    # Hub revisions, one per path ('' or unset: main); only for Hub repo ids.
    revisions: list[str] | None = None

    def check(self) -> None:
        """At least one path, and as many revisions as paths."""
        if not self.paths:
            raise ValueError("`textures.paths` must name at least one patch directory or Hub repo id.")
        if self.revisions is not None and len(self.revisions) != len(self.paths):
            raise ValueError(
                f"`textures.revisions` must have one entry per path ({len(self.paths)}), got "
                f"{len(self.revisions)}."
            )

    def resolve(self) -> list[Any]:
        """Load every patch (downloading Hub ones) once; `lerobot_uao.hub.ResolvedPatch` per path."""
        if getattr(self, "_resolved", None) is None:
            from lerobot_uao.hub import resolve_patch

            self.check()
            revisions = self.revisions or [""] * len(self.paths)
            self._resolved = [
                resolve_patch(p, revision=r or None) for p, r in zip(self.paths, revisions, strict=True)
            ]
        return self._resolved

    def texture_hw(self) -> tuple[int, int]:
        """The largest height and width among the patches."""
        sizes = [r.patch.texture_hw for r in self.resolve()]
        return (max(h for h, _ in sizes), max(w for _, w in sizes))

    def shown(self, seed: int) -> ShownTexture:
        """The patch drawn for the seed, at `texture_hw`."""
        resolved = self.resolve()
        i = int(_rng(seed).integers(len(resolved)))
        r = resolved[i]
        hw = self.texture_hw()
        patch = r.patch.resized(hw) if r.patch.texture_hw != hw else r.patch
        patch_id = r.repo_id if r.source == "hub" else self.paths[i]
        # The patch's own content hash (the one its directory and card name), even when resampled.
        return ShownTexture(
            np.asarray(patch.texture), r.patch.radius_m, str(patch_id), r.patch.content_hash, r.revision or ""
        )

    def identity(self) -> dict[str, Any]:
        """Type and the patches' content hashes, in order."""
        return {"type": self.type, "patch_content_hashes": [r.patch.content_hash for r in self.resolve()]}
