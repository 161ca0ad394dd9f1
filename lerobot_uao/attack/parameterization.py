"""What the optimizer searches over: a vector ``z`` and the map ``z -> texture`` (``--attack.parameterization``).

Every optimizer of :mod:`lerobot_uao.attack.optimizer` moves a float array ``z`` of
:attr:`Parameterization.shape`; the sphere shows ``texture = clip(0.5 + B(z), 0, 1)``, ``(H, W, 3)`` in
``[0, 1]``, with ``B`` linear, so ``z = 0`` is the mid-grey sphere and ``z`` is the offset from it
(what :func:`lerobot_uao.attack.losses.reg_loss` penalizes is the texture's offset ``δ = texture − 0.5``,
whatever the parameterization). The box ``|z_i| <= max_delta`` every optimizer keeps ``z`` in is the
parameterization's own coordinates.

- ``texels`` (the default, the paper's): ``z`` is the ``(H, W, 3)`` texture offset itself, ``B`` the
  identity. ``--attack.texture_hw=[1,1]`` is the sphere's colour (3 numbers), ``[8,8]`` a coarse
  texture (192), ``[128,128]`` the paper's (49 152).
- ``sh``: real spherical harmonics up to ``degree`` L, one coefficient per harmonic and channel:
  ``z`` is ``((L+1)², 3)`` (L = 2: 27 numbers), evaluated at the centre of each texel of the
  equirectangular ``texture_hw`` map (row ``i`` at polar angle ``θ = π (i + ½) / H`` from the sphere's
  +z, column ``j`` at longitude ``φ = 2π (j + ½) / W``; :func:`lerobot_uao.envs.scene.uv_sphere`'s
  convention). Low frequency *on the sphere*: no seam at longitude 0 and no pinching at the poles, as a
  2-D DCT of the equirectangular map would have. Each harmonic is scaled to mean square 1 over the
  sphere, so ``Y_00 = 1`` and ``z[0]`` is the sphere's mean colour offset; degree 0 is the colour.

Example:
    >>> p = ShParameterization((16, 32), degree=1)
    >>> p.shape, p.dim
    ((4, 3), 12)
    >>> z = np.zeros(p.shape); z[0] = [0.5, -0.5, 0.0]  # the Y_00 coefficient: a uniform colour
    >>> p.decode(z)[0, 0].tolist()
    [1.0, 0.0, 0.5]
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Any

import draccus
import numpy as np

__all__ = [
    "Parameterization",
    "ParameterizationConfig",
    "ShConfig",
    "ShParameterization",
    "TexelsConfig",
    "TexelsParameterization",
]

_MID_GREY = 0.5
# Largest spherical-harmonic degree `sh` accepts: (L+1)^2 harmonics, each evaluated at every texel.
MAX_SH_DEGREE = 16


def _check_hw(texture_hw: Any) -> tuple[int, int]:
    try:
        h, w = texture_hw
        ok = all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1 for v in (h, w))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"`texture_hw` must be a pair (H, W) of positive integers, got {texture_hw!r}.")
    return int(h), int(w)


class Parameterization(abc.ABC):
    """A linear map from the optimizer's ``z`` to the sphere's ``(H, W, 3)`` texture around mid-grey."""

    #: The registry string (`texels`, `sh`).
    name: str = ""

    def __init__(self, texture_hw: tuple[int, int]):
        self.texture_hw = _check_hw(texture_hw)

    @property
    @abc.abstractmethod
    def shape(self) -> tuple[int, ...]:
        """Shape of ``z``."""

    @property
    def dim(self) -> int:
        """Number of entries of ``z`` (the search space's dimension)."""
        return int(np.prod(self.shape))

    @abc.abstractmethod
    def offset(self, z: np.ndarray) -> np.ndarray:
        """``B(z)``: the texture's offset from mid-grey, ``(..., H, W, 3)`` for ``z`` of ``(..., *shape)``."""

    def decode(self, z: np.ndarray) -> np.ndarray:
        """The texture ``clip(0.5 + B(z), 0, 1)``, ``(..., H, W, 3)``, in ``z``'s float dtype.

        Args:
            z: ``(*shape)`` or a batch ``(n, *shape)``.

        Returns:
            The texture(s) in ``[0, 1]``.

        Raises:
            ValueError: If ``z``'s trailing shape is not :attr:`shape`.
        """
        z = np.asarray(z)
        if z.shape[z.ndim - len(self.shape) :] != self.shape or z.ndim > len(self.shape) + 1:
            raise ValueError(f"`z` must have shape {self.shape} or (n, *{self.shape}), got {z.shape}.")
        if not np.issubdtype(z.dtype, np.floating):
            z = z.astype(np.float64)
        return np.clip(self.offset(z) + z.dtype.type(_MID_GREY), 0.0, 1.0)

    @abc.abstractmethod
    def encode(self, texture: np.ndarray) -> np.ndarray:
        """The ``z`` (float64) whose texture is closest to ``texture`` (exact when it is in the span)."""

    @abc.abstractmethod
    def offset_vjp(self, grad: np.ndarray) -> np.ndarray:
        """``Bᵀ g``: the gradient in ``z`` of a function whose gradient in the offset ``B(z)`` is ``grad``.

        What a gradient (white-box) optimizer steps on: ``grad`` is ``dJ/dtexture``, ``(H, W, 3)``, inside
        the clip (``B`` is linear, so this does not depend on ``z``); returns ``(*shape)``.
        """

    def describe(self) -> dict[str, Any]:
        """JSON-ready summary for logs and patch metadata."""
        return {"type": self.name, "texture_hw": list(self.texture_hw), "dim": self.dim}


class TexelsParameterization(Parameterization):
    """``z`` is the texture offset itself, ``(H, W, 3)``: the paper's parameterization."""

    name = "texels"

    @property
    def shape(self) -> tuple[int, ...]:
        """``(H, W, 3)``."""
        return (*self.texture_hw, 3)

    def offset(self, z: np.ndarray) -> np.ndarray:
        """The identity."""
        return z

    def encode(self, texture: np.ndarray) -> np.ndarray:
        """``texture − 0.5`` in float64."""
        texture = np.asarray(texture, dtype=np.float64)
        if texture.shape != self.shape:
            raise ValueError(f"`texture` must have shape {self.shape}, got {texture.shape}.")
        return texture - _MID_GREY

    def offset_vjp(self, grad: np.ndarray) -> np.ndarray:
        """The identity (``B`` is)."""
        grad = np.asarray(grad)
        if grad.shape != self.shape:
            raise ValueError(f"`grad` must have shape {self.shape}, got {grad.shape}.")
        return grad.copy()


def real_spherical_harmonics(degree: int, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Real spherical harmonics up to ``degree``, scaled to mean square 1 over the sphere.

    Order ``(l, m)`` = (0, 0), (1, −1), (1, 0), (1, 1), (2, −2), ...; ``Y_00 = 1``.

    Args:
        degree: Largest degree L >= 0.
        theta: Polar angles from +z, radians (any shape).
        phi: Longitudes, radians (same shape).

    Returns:
        ``(*theta.shape, (L+1)²)`` float64.
    """
    from scipy.special import sph_harm_y

    out = []
    for ell in range(degree + 1):
        for m in range(-ell, ell + 1):
            y = sph_harm_y(ell, abs(m), theta, phi)  # complex, orthonormal on the sphere
            if m > 0:
                real = math.sqrt(2.0) * (-1) ** m * y.real
            elif m < 0:
                real = math.sqrt(2.0) * (-1) ** m * y.imag
            else:
                real = y.real
            out.append(math.sqrt(4.0 * math.pi) * real)  # mean square over the sphere: 1
    out[0] = np.ones_like(out[0])  # Y_00 is the constant 1 exactly (sqrt(4π) · 1/sqrt(4π) rounds)
    return np.stack(out, axis=-1)


class ShParameterization(Parameterization):
    """Real spherical harmonics up to ``degree`` per channel, evaluated at every texel centre."""

    name = "sh"

    def __init__(self, texture_hw: tuple[int, int], degree: int = 2):
        super().__init__(texture_hw)
        if (
            isinstance(degree, bool)
            or not isinstance(degree, (int, np.integer))
            or not 0 <= degree <= MAX_SH_DEGREE
        ):
            raise ValueError(
                f"`parameterization.degree` must be an integer in [0, {MAX_SH_DEGREE}], got {degree!r}."
            )
        self.degree = int(degree)
        h, w = self.texture_hw
        theta = np.pi * (np.arange(h) + 0.5) / h  # (H,) polar angle of each row's centre
        phi = 2.0 * np.pi * (np.arange(w) + 0.5) / w  # (W,) longitude of each column's centre
        tt, pp = np.meshgrid(theta, phi, indexing="ij")
        self.basis = real_spherical_harmonics(self.degree, tt, pp).reshape(h * w, -1)  # (H*W, K)
        self.basis.flags.writeable = False

    @property
    def shape(self) -> tuple[int, ...]:
        """``((degree + 1)², 3)``."""
        return (self.basis.shape[1], 3)

    def offset(self, z: np.ndarray) -> np.ndarray:
        """``Σ_k z_k Y_k`` per channel, ``(..., H, W, 3)``."""
        flat = np.einsum("pk,...kc->...pc", self.basis.astype(z.dtype), z)
        return flat.reshape(*z.shape[:-2], *self.texture_hw, 3)

    def encode(self, texture: np.ndarray) -> np.ndarray:
        """Least squares over the texels (exact for a uniform colour, which ``Y_00`` spans)."""
        texture = np.asarray(texture, dtype=np.float64)
        if texture.shape != (*self.texture_hw, 3):
            raise ValueError(f"`texture` must have shape {(*self.texture_hw, 3)}, got {texture.shape}.")
        target = texture.reshape(-1, 3) - _MID_GREY
        z, *_ = np.linalg.lstsq(self.basis, target, rcond=None)
        return z

    def offset_vjp(self, grad: np.ndarray) -> np.ndarray:
        """``Σ_p Y_k(p) g[p, c]``: each harmonic's share of the per-texel gradient, ``((L+1)², 3)``."""
        grad = np.asarray(grad)
        if grad.shape != (*self.texture_hw, 3):
            raise ValueError(f"`grad` must have shape {(*self.texture_hw, 3)}, got {grad.shape}.")
        return np.einsum("pk,pc->kc", self.basis.astype(grad.dtype), grad.reshape(-1, 3))

    def describe(self) -> dict[str, Any]:
        """Adds the degree."""
        return {**super().describe(), "degree": self.degree}


@dataclass
class ParameterizationConfig(draccus.ChoiceRegistry, abc.ABC):
    """`--attack.parameterization.type=<name>`: how ``z`` maps to the texture (`texels`, `sh`)."""

    @property
    def type(self) -> str:
        """The registered name."""
        return self.get_choice_name(self.__class__)

    @abc.abstractmethod
    def build(self, texture_hw: tuple[int, int]) -> Parameterization:
        """The parameterization of a ``texture_hw`` texture."""


@ParameterizationConfig.register_subclass("texels")
@dataclass
class TexelsConfig(ParameterizationConfig):
    """One coordinate per texel and channel (`--attack.texture_hw=[1,1]` is the sphere's colour)."""

    def build(self, texture_hw: tuple[int, int]) -> Parameterization:
        """:class:`TexelsParameterization`."""
        return TexelsParameterization(texture_hw)


@ParameterizationConfig.register_subclass("sh")
@dataclass
class ShConfig(ParameterizationConfig):
    """Real spherical harmonics of the sphere up to `degree`, per channel: ((degree+1)^2, 3) coordinates."""

    # Largest harmonic degree L: (L+1)^2 coefficients per channel (0: the colour; 2: 27 numbers).
    degree: int = 2

    def __post_init__(self) -> None:
        if (
            isinstance(self.degree, bool)
            or not isinstance(self.degree, int)
            or not 0 <= self.degree <= MAX_SH_DEGREE
        ):
            raise ValueError(
                f"`parameterization.degree` must be an integer in [0, {MAX_SH_DEGREE}], got {self.degree!r}."
            )

    def build(self, texture_hw: tuple[int, int]) -> Parameterization:
        """:class:`ShParameterization`."""
        return ShParameterization(texture_hw, self.degree)
