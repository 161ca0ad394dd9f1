"""A differentiable compositor of the UAO sphere: MuJoCo's render of the sphere as a torch function.

For one env state and one camera, :class:`MapBuilder` reads from MuJoCo's own renders what the
sphere's pixels are made of; :func:`composite` then recomputes those pixels for any texture, in torch,
differentiably, batched over states, cameras and textures. Everything not sphere stays the render's.

What a sphere pixel is (MuJoCo's classic OpenGL renderer, ``GL_MODULATE`` fixed-function shading):

* **Which pixels** (:attr:`SphereMaps.pixel_index`): MuJoCo's segmentation render (occlusion-correct:
  an arm in front of the sphere owns its pixels), together with every pixel whose colour moves between
  a black and a white texture (with multisampling, the partly covered edge pixels too).
* **Which texels** (:attr:`SphereMaps.taps`, :attr:`SphereMaps.tap_weights`): MuJoCo samples the
  texture trilinearly (``GL_LINEAR_MIPMAP_LINEAR`` over the ``glGenerateMipmap`` pyramid,
  ``GL_REPEAT``). The texture coordinate of a pixel is exact geometry: the ray through the pixel's
  centre, built from the OpenGL camera MuJoCo drew with (``mjv_averageCamera``, ``mjr_lookAt``'s
  basis, the frustum), meets a triangle of the sphere's compiled mesh (``mesh_vert``, ``mesh_face``,
  ``mesh_texcoord`` as ``mjr_uploadMesh`` sends them) at the pose MuJoCo drew it; the barycentric
  coordinates of the hit interpolate the triangle's texture coordinates, which is what
  perspective-correct rasterization does at the pixel centre. Which mipmap levels a pixel blends, and
  with what weights, is the GL's own level-of-detail rule (derivatives over 2x2 quads, its own
  approximations), so it is *measured*, not modelled: the builder uploads probe pyramids whose levels
  have distinct colours (:meth:`~lerobot_uao.envs.render.MultiCameraRenderer.upload_texture_levels`)
  and reads each level's share in the render. Within a level the weights are bilinear at the texel
  centres. The pyramid itself is recomputed in torch with the GL's rounding
  (:data:`MIP_RULES`, matched once per builder against the levels the GL generated).
* **How light maps texel to pixel** (:attr:`SphereMaps.gain`, :attr:`SphereMaps.offset`): with
  ``GL_MODULATE`` the fragment colour is the filtered texel times the interpolated lit colour (ambient,
  diffuse, specular of every light, per vertex), so per pixel and channel the colour is
  ``gain · texel + offset``: shadows, highlights, Hard-mode light directions and tints included. Four
  uniform textures (0, 85, 170, 255) give both numbers by least squares over the renders that do not
  saturate. ``offset`` is 0 on a fully covered pixel in ``fast`` mode; a multisampled edge pixel
  (``faithful``) carries the covered fraction in ``gain`` and the background's share in ``offset``.

So, per pixel ``p`` and channel ``c``::

    image[p, c] = round255(clip(gain[p, c] · Σ_k w[p, k] · pyramid[taps[p, k], c] + offset[p, c], 0, 1))

where ``pyramid`` holds every mipmap level of the uint8 texture MuJoCo would be given
(``round(255 · texture)``, the env's ``set_texture``). The roundings are straight-through (their
gradient is the identity's), so the forward pass is MuJoCo's 8-bit arithmetic and the backward pass that
of the same map without rounding.

Accuracy, against MuJoCo's render of the same texture (``benchmarks/compositor_accuracy.py``; the
tolerance ``tests/attack/test_compositor.py`` holds it to): in ``fast`` mode at least 99 % of the
sphere's pixels within 2/255 in every channel (measured: 100 % at 120x160 and 224x224, top and wrist
cameras, Easy and Hard, except 0.02 % of wrist pixels at the sphere's poles, where the equirectangular
mapping is singular), every other pixel exact. ``faithful`` mode adds shadows (an additive pass per
shadow-casting light, each rounded to 8 bits, which the affine fit absorbs to about a level) and 4x
multisampling: every triangle that covers one of a pixel's samples is a fragment of its own, shaded
once at the pixel centre (its attributes extrapolated there) with its own level of detail. The maps
model that (the triangle under each of the GL's sample positions; levels from each triangle's 2x2-quad
derivatives, shifted so that their mean is the level the render shows), but the per-fragment levels
are only measured as the pixel's mean: 92-99.5 % of the sphere's pixels within 2/255, least on the
top camera at 120x160, where the 38-pixel sphere is mostly edge.

Example::

    env = AlohaUAOEnv(cameras=["top"], observation_height=120, observation_width=160, render_quality="fast")
    env.reset(seed=0)
    with MapBuilder(env) as builder:
        maps = builder.build("top")                   # the sphere as MuJoCo draws it at this state
    texture = torch.rand(1, 128, 128, 3, requires_grad=True)
    image = composite(texture, [maps])                # (1, 120, 160, 3) in [0, 1], MuJoCo's pixels
    image[0, ..., 0].sum().backward()                 # texture.grad: nonzero only where the sphere samples
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
import torch

from lerobot_uao.envs.render import MultiCameraRenderer, mip_level_count

__all__ = [
    "MIP_RULES",
    "CompositorError",
    "MapBuilder",
    "SphereMaps",
    "SphereNotVisibleError",
    "composite",
    "mip_pyramid",
    "quantize_texture",
]

# Uniform probe textures (uint8) whose renders give each pixel's gain and offset.
PROBE_LEVELS = (0, 85, 170, 255)
# A pixel belongs to the sphere if its segmentation says so, or if white and black textures move it
# by more than this many 8-bit levels in some channel (multisampled edges): 0, any pixel that moves.
EDGE_RESPONSE_LEVELS = 0
# Mipmap-level shares below this are measurement noise (8-bit renders) and are dropped.
LEVEL_WEIGHT_FLOOR = 0.02


class CompositorError(ValueError):
    """The compositor cannot be built or applied as asked; the message is one actionable line."""


class SphereNotVisibleError(CompositorError):
    """The sphere shows no pixel in the camera at this state (out of view, hidden, or occluded)."""


# --------------------------------------------------------------------------------------------------
# The mipmap pyramid, as the GL generates it


def _halve_pairwise_round(level: torch.Tensor) -> torch.Tensor:
    """One level down: average column pairs, rounding up at .5, then row pairs (llvmpipe's blit).

    Args:
        level: ``(N, h, w, 3)`` texels in 8-bit units (integers held as floats).
    """
    n, h, w, c = level.shape
    if w > 1:
        s = level.reshape(n, h, w // 2, 2, c).sum(3)
        level = _st_floor((s + 1.0) / 2.0)
    if h > 1:
        s = level.reshape(n, h // 2, 2, level.shape[2], c).sum(2)
        level = _st_floor((s + 1.0) / 2.0)
    return level


def _halve_mean(level: torch.Tensor) -> torch.Tensor:
    """One level down: the exact box average, no rounding (a GL whose rule is not matched)."""
    n, h, w, c = level.shape
    if w > 1:
        level = level.reshape(n, h, w // 2, 2, c).mean(3)
    if h > 1:
        level = level.reshape(n, h // 2, 2, level.shape[2], c).mean(2)
    return level


# How the GL computes mipmap level l + 1 from level l; `MapBuilder` picks the one that reproduces the
# levels its GL generated for a random texture, bit for bit ("mean" when none does).
MIP_RULES: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "pairwise_round": _halve_pairwise_round,
    "mean": _halve_mean,
}


def _st_floor(x: torch.Tensor) -> torch.Tensor:
    """``floor(x)`` forward, identity gradient (straight-through)."""
    return x + (torch.floor(x) - x).detach()


def _st_round(x: torch.Tensor) -> torch.Tensor:
    """``round(x)`` (half to even, as numpy) forward, identity gradient (straight-through)."""
    return x + (torch.round(x) - x).detach()


def _check_texture_hw(height: int, width: int) -> None:
    for name, n in (("height", height), ("width", width)):
        if n < 1 or n & (n - 1):
            raise CompositorError(
                f"The texture {name} must be a power of two (the GL's mipmaps are then 2x2 averages), "
                f"got {height}x{width}; use e.g. 1x1, 8x8 or 128x128."
            )


def quantize_texture(texture: torch.Tensor) -> torch.Tensor:
    """What the env uploads for a float texture: ``round(255 · texture)``, straight-through.

    Args:
        texture: ``(..., H, W, 3)`` float in ``[0, 1]``.

    Returns:
        The same shape in 8-bit units (integers in ``[0, 255]`` held as floats); the gradient is that
        of ``255 · texture``.
    """
    return _st_round(texture * 255.0)


def mip_pyramid(texture_u8: torch.Tensor, rule: str = "pairwise_round") -> torch.Tensor:
    """Every mipmap level of a batch of textures, flattened and concatenated, level 0 first.

    Args:
        texture_u8: ``(N, H, W, 3)`` texels in 8-bit units (see :func:`quantize_texture`).
        rule: A key of :data:`MIP_RULES`.

    Returns:
        ``(N, n_texels, 3)`` with ``n_texels = Σ_l h_l w_l``; texel ``(row, col)`` of level ``l`` is at
        ``level_offsets(H, W)[l] + row * w_l + col``.
    """
    if rule not in MIP_RULES:
        raise CompositorError(f"`rule` must be one of {sorted(MIP_RULES)}, got {rule!r}.")
    if texture_u8.ndim != 4 or texture_u8.shape[-1] != 3:
        raise CompositorError(f"`texture_u8` must have shape (N, H, W, 3), got {tuple(texture_u8.shape)}.")
    n, h, w, _ = texture_u8.shape
    _check_texture_hw(h, w)
    halve = MIP_RULES[rule]
    levels = [texture_u8]
    for _ in range(mip_level_count(h, w) - 1):
        levels.append(halve(levels[-1]))
    return torch.cat([lv.reshape(n, -1, 3) for lv in levels], dim=1)


def level_shapes(height: int, width: int) -> list[tuple[int, int]]:
    """``(h_l, w_l)`` of every mipmap level of a ``height`` x ``width`` texture."""
    return [(max(1, height >> lv), max(1, width >> lv)) for lv in range(mip_level_count(height, width))]


def level_offsets(height: int, width: int) -> list[int]:
    """Index of each level's first texel in :func:`mip_pyramid`'s flat layout."""
    offsets, total = [], 0
    for h, w in level_shapes(height, width):
        offsets.append(total)
        total += h * w
    return offsets


# --------------------------------------------------------------------------------------------------
# Per-pixel maps of one (state, camera)


@dataclass(frozen=True)
class SphereMaps:
    """What MuJoCo draws for the sphere in one camera at one state (see the module docstring).

    Attributes:
        camera: The camera's name.
        image_hw: ``(H, W)`` of the image.
        texture_hw: ``(h, w)`` of the texture the maps sample.
        pixel_index: ``(P,)`` int64 flat indices ``row * W + col`` of the sphere's pixels.
        taps: ``(P, K)`` int64 texel indices into :func:`mip_pyramid`'s flat layout.
        tap_weights: ``(P, K)`` float32 filter weights (each row sums to 1; unused taps weigh 0).
        gain: ``(P, 3)`` float32, the colour a pixel gains per unit of filtered texel.
        offset: ``(P, 3)`` float32, its colour with a black texture, ``[0, 1]`` units.
        base_image: ``(H, W, 3)`` uint8, the render (sphere pixels are replaced by :func:`composite`).
        mip_rule: The key of :data:`MIP_RULES` the GL's pyramid follows.
        segmentation_pixels: Number of pixels whose segmentation is the sphere (the rest of ``P`` are
            partly covered edge pixels).
    """

    camera: str
    image_hw: tuple[int, int]
    texture_hw: tuple[int, int]
    pixel_index: np.ndarray
    taps: np.ndarray
    tap_weights: np.ndarray
    gain: np.ndarray
    offset: np.ndarray
    base_image: np.ndarray
    mip_rule: str = "pairwise_round"
    segmentation_pixels: int = 0
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def n_pixels(self) -> int:
        """Number of sphere pixels ``P``."""
        return int(self.pixel_index.shape[0])

    def mask(self) -> np.ndarray:
        """``(H, W)`` bool, True on the sphere's pixels."""
        out = np.zeros(self.image_hw[0] * self.image_hw[1], bool)
        out[self.pixel_index] = True
        return out.reshape(self.image_hw)

    def arrays(self) -> dict[str, np.ndarray]:
        """The array fields by name (safetensors-ready; the scalars are in :meth:`header`)."""
        return {
            "pixel_index": self.pixel_index,
            "taps": self.taps,
            "tap_weights": self.tap_weights,
            "gain": self.gain,
            "offset": self.offset,
            "base_image": self.base_image,
        }

    def header(self) -> dict[str, Any]:
        """The scalar fields as JSON-ready values."""
        return {
            "camera": self.camera,
            "image_hw": list(self.image_hw),
            "texture_hw": list(self.texture_hw),
            "mip_rule": self.mip_rule,
            "segmentation_pixels": self.segmentation_pixels,
            "metadata": dict(self.metadata),
        }

    @classmethod
    def from_parts(cls, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> SphereMaps:
        """Rebuild from :meth:`header` and :meth:`arrays` (e.g. after a safetensors round trip)."""
        return cls(
            camera=str(header["camera"]),
            image_hw=tuple(int(x) for x in header["image_hw"]),
            texture_hw=tuple(int(x) for x in header["texture_hw"]),
            mip_rule=str(header["mip_rule"]),
            segmentation_pixels=int(header["segmentation_pixels"]),
            metadata=dict(header.get("metadata", {})),
            **{
                k: np.asarray(arrays[k])
                for k in ("pixel_index", "taps", "tap_weights", "gain", "offset", "base_image")
            },
        )


def composite(
    textures: torch.Tensor,
    maps: Sequence[SphereMaps],
    texture_of_map: Sequence[int] | torch.Tensor | None = None,
    quantize: bool = True,
) -> torch.Tensor:
    """MuJoCo's images of the sphere for given textures, differentiable in the textures.

    Args:
        textures: ``(N, h, w, 3)`` float textures in ``[0, 1]`` (what ``AlohaUAOEnv.set_texture``
            takes), one per distinct texture.
        maps: The ``M`` (state, camera) maps to draw, all with the same image size.
        texture_of_map: ``(M,)`` which texture each map shows (default: ``N == M``, map ``i`` shows
            texture ``i``; or ``N == 1``, every map shows it).
        quantize: Round as MuJoCo does, straight-through: the texture to 8 bits (`set_texture`), the
            mipmap levels (the GL's rule) and the pixels (the framebuffer). False: the same map without
            any rounding (smooth; what the straight-through gradient is the gradient of).

    Returns:
        ``(M, H, W, 3)`` float images in ``[0, 1]``: the maps' base renders with the sphere's pixels
        recomputed from the textures.

    Raises:
        CompositorError: On a texture that is not ``(N, h, w, 3)`` in ``[0, 1]`` and finite, maps of
            another texture or image size, or a bad ``texture_of_map``.
    """
    if not maps:
        raise CompositorError("`maps` is empty: pass at least one SphereMaps.")
    if not isinstance(textures, torch.Tensor):
        raise CompositorError(f"`textures` must be a torch tensor, got {type(textures).__name__}.")
    if textures.ndim != 4 or textures.shape[-1] != 3:
        raise CompositorError(f"`textures` must have shape (N, h, w, 3), got {tuple(textures.shape)}.")
    with torch.no_grad():
        finite = bool(torch.isfinite(textures).all())
        if not finite:
            n_bad = int((~torch.isfinite(textures)).sum())
            raise CompositorError(f"`textures` holds {n_bad} NaN or inf values; a texture must be finite.")
        lo, hi = float(textures.min()), float(textures.max())
    if lo < 0.0 or hi > 1.0:
        raise CompositorError(f"`textures` must lie in [0, 1], got [{lo:.4g}, {hi:.4g}]; clamp it first.")
    n_tex = textures.shape[0]
    texture_hw = tuple(int(x) for x in textures.shape[1:3])
    image_hw = maps[0].image_hw
    rules = {m.mip_rule for m in maps}
    for i, m in enumerate(maps):
        if tuple(m.texture_hw) != texture_hw:
            raise CompositorError(
                f"`maps[{i}]` samples a {m.texture_hw[0]}x{m.texture_hw[1]} texture, but `textures` are "
                f"{texture_hw[0]}x{texture_hw[1]}: build the maps in a scene of the texture's size."
            )
        if tuple(m.image_hw) != tuple(image_hw):
            raise CompositorError(
                f"`maps[{i}]` is {m.image_hw}, `maps[0]` {image_hw}: one image size per call."
            )
    if len(rules) != 1:
        raise CompositorError(f"`maps` mix mipmap rules {sorted(rules)}: build them with one GL.")
    n_maps = len(maps)
    if texture_of_map is None:
        if n_tex == n_maps:
            texture_of_map = torch.arange(n_maps)
        elif n_tex == 1:
            texture_of_map = torch.zeros(n_maps, dtype=torch.long)
        else:
            raise CompositorError(
                f"{n_tex} textures for {n_maps} maps: pass `texture_of_map` (which texture each map shows)."
            )
    texture_of_map = torch.as_tensor(texture_of_map, dtype=torch.long)
    if texture_of_map.shape != (n_maps,) or (
        n_maps and (texture_of_map.min() < 0 or texture_of_map.max() >= n_tex)
    ):
        raise CompositorError(
            f"`texture_of_map` must be {n_maps} indices in [0, {n_tex}), got {texture_of_map.tolist()}."
        )

    device, dtype = textures.device, textures.dtype
    rule = rules.pop()
    if quantize:
        pyramid = mip_pyramid(quantize_texture(textures), rule)  # (N, n_texels, 3), 8-bit units
    else:
        pyramid = mip_pyramid(textures * 255.0, "mean")
    h_img, w_img = image_hw
    # One flat list of sphere pixels over all maps.
    counts = [m.n_pixels for m in maps]
    k_max = max(m.taps.shape[1] for m in maps)

    def cat(name: str, pad_to: int | None = None) -> np.ndarray:
        parts = []
        for m in maps:
            a = getattr(m, name)
            if pad_to is not None and a.shape[1] < pad_to:
                a = np.concatenate([a, np.zeros((a.shape[0], pad_to - a.shape[1]), a.dtype)], 1)
            parts.append(a)
        return np.concatenate(parts, 0)

    taps = torch.from_numpy(cat("taps", k_max)).to(device)  # (P, K)
    weights = torch.from_numpy(cat("tap_weights", k_max)).to(device, dtype)  # (P, K)
    gain = torch.from_numpy(cat("gain")).to(device, dtype)  # (P, 3)
    offset = torch.from_numpy(cat("offset")).to(device, dtype)  # (P, 3)
    map_of_pixel = torch.repeat_interleave(torch.arange(n_maps), torch.tensor(counts)).to(device)  # (P,)
    tex_of_pixel = texture_of_map.to(device)[map_of_pixel]  # (P,)
    texels = pyramid[tex_of_pixel[:, None], taps]  # (P, K, 3)
    filtered = (texels * weights[..., None]).sum(1) / 255.0  # (P, 3) in [0, 1]
    colour = torch.clamp(gain * filtered + offset, 0.0, 1.0)
    if quantize:
        colour = _st_round(colour * 255.0) / 255.0
    base = torch.from_numpy(np.stack([m.base_image for m in maps])).to(device, dtype) / 255.0
    flat_index = torch.from_numpy(np.concatenate([m.pixel_index for m in maps])).to(device)
    flat_index = flat_index + map_of_pixel * (h_img * w_img)
    images = base.reshape(n_maps * h_img * w_img, 3).index_put((flat_index,), colour)
    return images.reshape(n_maps, h_img, w_img, 3)


# --------------------------------------------------------------------------------------------------
# Building the maps from MuJoCo's renders


def _mesh_triangles(model: mujoco.MjModel, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
    """``(F, 3, 3)`` float32 vertex positions and ``(F, 3, 2)`` texcoords, as ``mjr_uploadMesh`` draws."""
    vadr, fadr, fnum = model.mesh_vertadr[mesh_id], model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    tadr = model.mesh_texcoordadr[mesh_id]
    if tadr < 0:
        raise CompositorError("The sphere mesh has no texture coordinates; build the scene with `uv_sphere`.")
    faces = model.mesh_face[fadr : fadr + fnum]  # (F, 3) vertex ids
    face_tex = model.mesh_facetexcoord[fadr : fadr + fnum]  # (F, 3) texcoord ids
    verts = model.mesh_vert[vadr + faces].astype(np.float32)  # (F, 3, 3)
    tex = model.mesh_texcoord[tadr + face_tex].astype(np.float32)  # (F, 3, 2)
    return verts, tex


def _pixel_rays(cam: mujoco.MjvGLCamera, height: int, width: int, x_gl: np.ndarray, y_gl: np.ndarray):
    """World origins and directions of the rays through window points, float64.

    Args:
        cam: The OpenGL camera MuJoCo drew with (`mjv_averageCamera` of the scene's two).
        height: Viewport height in pixels.
        width: Viewport width in pixels.
        x_gl: ``(P,)`` window x (pixel ``col`` spans ``[col, col + 1)``).
        y_gl: ``(P,)`` window y, OpenGL's: from the bottom (image row ``r`` spans ``[H - r - 1, H - r)``).
    """
    f = np.asarray(cam.forward, np.float64)
    f = f / np.linalg.norm(f)
    s = np.cross(f, np.asarray(cam.up, np.float64))  # mjr_lookAt's basis
    s = s / np.linalg.norm(s)
    u = np.cross(s, f)
    u = u / np.linalg.norm(u)
    top, bottom, near = float(cam.frustum_top), float(cam.frustum_bottom), float(cam.frustum_near)
    halfwidth = float(cam.frustum_width) or 0.5 * width / height * (top - bottom)
    x = float(cam.frustum_center) + (2.0 * x_gl / width - 1.0) * halfwidth  # on the near plane
    y = bottom + y_gl / height * (top - bottom)
    direction = x[:, None] * s + y[:, None] * u + near * f  # (P, 3)
    origin = np.broadcast_to(np.asarray(cam.pos, np.float64), direction.shape)
    return origin, direction


class _Triangles:
    """The sphere's triangles in the world that face the eye, for ray queries (float64).

    The sphere is convex, so a triangle facing away is never the first one a ray from the eye meets.
    """

    def __init__(self, tri_world: np.ndarray, tri_uv: np.ndarray, eye: np.ndarray):
        facing = (
            np.einsum(
                "fk,fk->f",
                np.cross(tri_world[:, 1] - tri_world[:, 0], tri_world[:, 2] - tri_world[:, 0]),
                tri_world[:, 0] - eye,
            )
            < 0
        )
        tri_world, tri_uv = tri_world[facing], tri_uv[facing]
        self.v0 = tri_world[:, 0]
        self.e1 = tri_world[:, 1] - self.v0
        self.e2 = tri_world[:, 2] - self.v0
        self.normal = np.cross(self.e1, self.e2)
        self.uv = tri_uv.astype(np.float64)  # (F, 3, 2)

    def first_hit(self, origin: np.ndarray, direction: np.ndarray, chunk: int = 256) -> np.ndarray:
        """``(P,)`` index of the nearest front-facing triangle each ray passes through, -1 for none."""
        out = np.full(origin.shape[0], -1, np.int64)
        for start in range(0, origin.shape[0], chunk):
            o, d = origin[start : start + chunk], direction[start : start + chunk]
            bary, dist = self._all_planes(o, d)
            inside = (bary.min(-1) >= 0) & (dist > 0) & (np.einsum("pk,fk->pf", d, self.normal) < 0)
            dist = np.where(inside, dist, np.inf)
            best = np.argmin(dist, 1)
            hit = np.isfinite(dist[np.arange(len(o)), best])
            out[start : start + chunk] = np.where(hit, best, -1)
        return out

    def least_outside(self, origin: np.ndarray, direction: np.ndarray, chunk: int = 256) -> np.ndarray:
        """``(P,)`` index of the front-facing triangle whose plane hit is least outside it."""
        out = np.zeros(origin.shape[0], np.int64)
        for start in range(0, origin.shape[0], chunk):
            o, d = origin[start : start + chunk], direction[start : start + chunk]
            bary, dist = self._all_planes(o, d)
            front = (dist > 0) & (np.einsum("pk,fk->pf", d, self.normal) < 0)
            outside = np.where(front, np.maximum(0.0, -bary.min(-1)), np.inf)
            out[start : start + chunk] = np.argmin(outside, 1)
        return out

    def _all_planes(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Barycentrics ``(p, F, 3)`` and distances ``(p, F)`` of every ray on every triangle's plane."""
        pvec = np.cross(d[:, None, :], self.e2[None])  # Möller-Trumbore
        det = np.einsum("pfk,fk->pf", pvec, self.e1)
        det = np.where(np.abs(det) > 1e-30, det, 1e-30)
        tvec = o[:, None, :] - self.v0[None]
        b1 = np.einsum("pfk,pfk->pf", tvec, pvec) / det
        qvec = np.cross(tvec, self.e1[None])
        b2 = np.einsum("pk,pfk->pf", d, qvec) / det
        dist = np.einsum("fk,pfk->pf", self.e2, qvec) / det
        return np.stack([1.0 - b1 - b2, b1, b2], -1), dist

    def uv_on_plane(self, tri: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """``(P, 2)`` texture coordinates of triangle ``tri[p]``'s plane where ray ``p`` meets it.

        Unclamped barycentrics: outside the triangle this extrapolates its attributes, as the GL does
        for a fragment whose pixel centre the triangle does not cover.
        """
        v0, e1, e2 = self.v0[tri], self.e1[tri], self.e2[tri]
        pvec = np.cross(direction, e2)
        det = np.einsum("pk,pk->p", pvec, e1)
        det = np.where(np.abs(det) > 1e-30, det, 1e-30)
        tvec = origin - v0
        b1 = np.einsum("pk,pk->p", tvec, pvec) / det
        b2 = np.einsum("pk,pk->p", direction, np.cross(tvec, e1)) / det
        bary = np.stack([1.0 - b1 - b2, b1, b2], 1)
        return np.einsum("pk,pkc->pc", bary, self.uv[tri])


def _bilinear_taps(uv: np.ndarray, h: int, w: int, offset: int) -> tuple[np.ndarray, np.ndarray]:
    """GL_LINEAR taps of one level with GL_REPEAT: ``(P, 4)`` flat indices and weights."""
    x = uv[:, 0] * w - 0.5
    y = uv[:, 1] * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    cols = np.stack([x0, x0 + 1, x0, x0 + 1], 1) % w
    rows = np.stack([y0, y0, y0 + 1, y0 + 1], 1) % h
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    return offset + rows * w + cols, wts


class MapBuilder:
    """Builds :class:`SphereMaps` for an `AlohaUAOEnv`'s current state, from MuJoCo's own renders.

    It renders on its own GL context (a :class:`MultiCameraRenderer` of the env's model, with the env's
    cameras, size and quality), so probing never touches the env's renderer, its texture, or
    ``model.tex_data``; the env's state (``env.data``: arms, objects, the sphere's pose, Hard mode's
    lights and distractors) is read, never written.

    Args:
        env: The `AlohaUAOEnv` (unwrapped) whose scene to probe.
        fit_mip_rule: Match the GL's mipmap rounding once against a random texture (else "mean").
        level_probe_rotations: Renders per mipmap level, each with the level in another colour
            channel (1 to 3); more average the 8-bit noise of the measured level shares down.
    """

    def __init__(self, env: Any, fit_mip_rule: bool = True, level_probe_rotations: int = 1):
        if level_probe_rotations not in (1, 2, 3):
            raise CompositorError(
                f"`level_probe_rotations` must be 1, 2 or 3, got {level_probe_rotations!r}."
            )
        self.level_probe_rotations = int(level_probe_rotations)
        self.env = env
        self.model = env.model
        self.renderer = MultiCameraRenderer(
            env.model, env.cameras, env.observation_height, env.observation_width, env.render_quality
        )
        self.quality = self.renderer.quality
        ids = env.ids
        self.sphere_geom, self.sphere_mesh, self.texture_id = (
            ids.sphere_geom,
            ids.sphere_mesh,
            ids.sphere_texture,
        )
        self.texture_hw = (
            int(self.model.tex_height[self.texture_id]),
            int(self.model.tex_width[self.texture_id]),
        )
        _check_texture_hw(*self.texture_hw)
        self.n_levels = mip_level_count(*self.texture_hw)
        self.shapes = level_shapes(*self.texture_hw)
        self.offsets = level_offsets(*self.texture_hw)
        self.mip_rule = self._match_mip_rule() if fit_mip_rule else "mean"
        # Where each pixel's samples lie (GL window units from its lower-left corner): the centre
        # without multisampling, the GL's own sample pattern with it.
        self.sample_positions = self.renderer.sample_positions()

    def close(self) -> None:
        """Free the builder's GL context."""
        self.renderer.close()

    def __enter__(self) -> MapBuilder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------------------------------------
    def _uniform_levels(self, rgb: Sequence[int] | Callable[[int], Sequence[int]]) -> list[np.ndarray]:
        out = []
        for lv, (h, w) in enumerate(self.shapes):
            colour = rgb(lv) if callable(rgb) else rgb
            out.append(np.broadcast_to(np.asarray(colour, np.uint8), (h, w, 3)).copy())
        return out

    def _match_mip_rule(self) -> str:
        """The :data:`MIP_RULES` key that reproduces this GL's generated levels for a random texture."""
        tex = np.random.default_rng(0).integers(0, 256, (*self.texture_hw, 3), dtype=np.uint8)
        try:
            self.renderer.upload_texture_image(self.texture_id, tex)
            got = np.concatenate(
                [lv.reshape(-1, 3) for lv in self.renderer.read_texture_levels(self.texture_id)]
            )
        finally:
            self.renderer.upload_texture(self.texture_id)
        ref = torch.from_numpy(tex.astype(np.float32))[None]
        for name in MIP_RULES:
            if name != "mean" and np.array_equal(mip_pyramid(ref, name)[0].numpy(), got.astype(np.float32)):
                return name
        return "mean"

    def build(self, camera: str) -> SphereMaps:
        """The maps of one camera at the env's current state.

        Args:
            camera: One of the env's cameras that shows the sphere (`env.sphere_cameras`).

        Returns:
            The camera's :class:`SphereMaps`.

        Raises:
            CompositorError: The camera is not one the env shows the sphere to.
            SphereNotVisibleError: No pixel of the camera shows the sphere at this state.
        """
        env, r = self.env, self.renderer
        if camera not in env.sphere_cameras or not env.sphere_enabled:
            raise CompositorError(
                f"Camera {camera!r} does not show the sphere in this env (sphere cameras: "
                f"{list(env.sphere_cameras) if env.sphere_enabled else []})."
            )
        data = env.data
        hard = env.mode == "hard"
        h_img, w_img = env.observation_height, env.observation_width
        r.upload_mesh(self.sphere_mesh)  # the env may have rescaled the sphere

        def render_with(levels: list[np.ndarray]) -> np.ndarray:
            r.upload_texture_levels(self.texture_id, levels)
            return r.render_camera(data, camera, show_sphere=True, show_distractors=hard).astype(np.int32)

        try:
            seg = r.render_camera(data, camera, show_sphere=True, show_distractors=hard, segmentation=True)
            probes = [render_with(self._uniform_levels((t, t, t))) for t in PROBE_LEVELS]  # (H, W, 3) each
            response = np.abs(probes[-1] - probes[0]).max(-1)
            seg_mask = seg == self.sphere_geom
            mask = seg_mask | (response > EDGE_RESPONSE_LEVELS)
            pixel_index = np.flatnonzero(mask.reshape(-1))
            if pixel_index.size == 0:
                raise SphereNotVisibleError(
                    f"The sphere shows no pixel in camera {camera!r} at this state (sphere at "
                    f"{np.round(data.mocap_pos[env.ids.sphere_mocap], 3).tolist()} m): out of view, or "
                    "hidden behind the arms. Drop this (state, camera) or move the sphere."
                )
            # Gain and offset: least squares over the probes that did not saturate, per pixel and channel.
            t = np.asarray(PROBE_LEVELS, np.float64) / 255.0  # (4,)
            y = np.stack([p.reshape(-1, 3)[pixel_index] for p in probes], 0) / 255.0  # (4, P, 3)
            valid = (y < 1.0) | (t[:, None, None] == 0)
            gain, offset = _masked_line_fit(t, y, valid)
            # Level shares: level l coloured in one channel per render, three channel rotations.
            weights = np.zeros((pixel_index.size, self.n_levels))
            norm = np.zeros((pixel_index.size, self.n_levels))
            n_groups = math.ceil(self.n_levels / 3)
            for rot in range(self.level_probe_rotations if self.n_levels > 1 else 0):
                for group in range(n_groups):

                    def colour(lv: int, group: int = group, rot: int = rot) -> tuple[int, int, int]:
                        rgb = [0, 0, 0]
                        if lv // 3 == group:
                            rgb[(lv + rot) % 3] = 255
                        return tuple(rgb)

                    img = render_with(self._uniform_levels(colour)).reshape(-1, 3)[pixel_index] / 255.0
                    for lv in range(group * 3, min(self.n_levels, group * 3 + 3)):
                        c = (lv + rot) % 3
                        g = gain[:, c]
                        weights[:, lv] += g * (img[:, c] - offset[:, c])
                        norm[:, lv] += g * g
            base = probes[0].astype(np.uint8)
        finally:
            r.upload_texture(self.texture_id)
        level_w = np.where(norm > 1e-12, weights / np.maximum(norm, 1e-12), 0.0)
        level_w = _clean_level_weights(level_w)  # (P, n_levels), measured

        # Texture coordinates from the geometry MuJoCo drew.
        scn = r.scene
        cam = mujoco.mjv_averageCamera(scn.camera[0], scn.camera[1])
        geom = next(
            (
                g
                for g in scn.geoms[: scn.ngeom]
                if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid == self.sphere_geom
            ),
            None,
        )
        if geom is None:
            raise SphereNotVisibleError(f"The sphere is not in camera {camera!r}'s scene (hidden group?).")
        verts, tex = _mesh_triangles(self.model, self.sphere_mesh)
        rot = np.asarray(geom.mat, np.float64).reshape(3, 3)
        tris = _Triangles(
            verts.astype(np.float64) @ rot.T + np.asarray(geom.pos, np.float64),
            tex,
            np.asarray(cam.pos, np.float64),
        )
        rows, cols = np.divmod(pixel_index, w_img)
        x_c, y_c = cols + 0.5, h_img - rows - 0.5  # pixel centres, GL window coordinates
        o_c, d_c = _pixel_rays(cam, h_img, w_img, x_c, y_c)

        # Fragments: one per covered sample, each the triangle over that sample, shaded at the pixel
        # centre (its attributes extrapolated there), with its own level of detail.
        samples = self.sample_positions
        n_s = len(samples)
        tri = np.stack(
            [
                tris.first_hit(*_pixel_rays(cam, h_img, w_img, cols + sx, h_img - rows - 1 + sy))
                for sx, sy in samples
            ],
            1,
        )  # (P, S), -1 where the sample misses the sphere
        none = (tri < 0).all(1)
        if none.any():  # response without a covered sample (an edge within rounding): nearest triangle
            tri[none, 0] = tris.least_outside(o_c[none], d_c[none])
        covered = tri >= 0
        frag_w = covered / covered.sum(1, keepdims=True)  # (P, S)
        tri = np.where(covered, tri, 0)
        uv = np.stack([tris.uv_on_plane(tri[:, k], o_c, d_c) for k in range(n_s)], 1)  # (P, S, 2)
        if n_s == 1:
            frag_levels = level_w[:, None, :]  # measured: the GL's own rule for the one fragment
        else:
            # Multisampled: the GL's render measures only the pixel's mean level, so each fragment
            # takes its own level of detail from its triangle's 2x2-quad derivatives, all shifted
            # so that their mean is the measured one.
            lam = np.stack([self._lod(tris, tri[:, k], cam, rows, cols) for k in range(n_s)], 1)
            lam = np.clip(lam, 0.0, self.n_levels - 1)
            measured = (level_w * np.arange(self.n_levels)).sum(1)  # (P,)
            lam = lam + (measured - (lam * frag_w).sum(1))[:, None]
            frag_levels = _trilinear_weights(lam, self.n_levels)  # (P, S, n_levels)

        taps, tap_w = [], []
        for lv in range(self.n_levels):
            share = frag_levels[:, :, lv] * frag_w  # (P, S)
            if not (share > 0).any():
                continue
            h, w = self.shapes[lv]
            for k in range(n_s):
                idx, wts = _bilinear_taps(uv[:, k], h, w, self.offsets[lv])
                taps.append(idx)
                tap_w.append(wts * share[:, k : k + 1])
        return SphereMaps(
            camera=camera,
            image_hw=(h_img, w_img),
            texture_hw=self.texture_hw,
            pixel_index=pixel_index.astype(np.int64),
            taps=np.concatenate(taps, 1).astype(np.int64),
            tap_weights=np.concatenate(tap_w, 1).astype(np.float32),
            gain=gain.astype(np.float32),
            offset=offset.astype(np.float32),
            base_image=base,
            mip_rule=self.mip_rule,
            segmentation_pixels=int(seg_mask.sum()),
            metadata={"quality": self.quality, "samples": n_s},
        )

    def _lod(
        self, tris: _Triangles, tri: np.ndarray, cam: Any, rows: np.ndarray, cols: np.ndarray
    ) -> np.ndarray:
        """Level of detail of triangle ``tri[p]``'s fragment at pixel ``p``: coarse 2x2-quad derivatives."""
        h_img, w_img = self.env.observation_height, self.env.observation_width
        th, tw = self.texture_hw
        gl_row = h_img - 1 - rows
        x0 = (cols - cols % 2) + 0.5  # the quad's lower-left pixel centre
        y0 = (gl_row - gl_row % 2) + 0.5
        uv00 = tris.uv_on_plane(tri, *_pixel_rays(cam, h_img, w_img, x0, y0))
        uv10 = tris.uv_on_plane(tri, *_pixel_rays(cam, h_img, w_img, x0 + 1, y0))
        uv01 = tris.uv_on_plane(tri, *_pixel_rays(cam, h_img, w_img, x0, y0 + 1))
        scale = np.array([tw, th], np.float64)
        rho = np.maximum(
            np.linalg.norm((uv10 - uv00) * scale, axis=1), np.linalg.norm((uv01 - uv00) * scale, axis=1)
        )
        return np.log2(np.maximum(rho, 1e-12))


def _clean_level_weights(level_w: np.ndarray) -> np.ndarray:
    """Measured level shares: noise floor dropped, non-negative, rows summing to 1."""
    level_w = np.clip(level_w, 0.0, None)
    level_w[level_w < LEVEL_WEIGHT_FLOOR] = 0.0
    dark = level_w.sum(1) <= 0
    level_w[dark, 0] = 1.0  # no measurable response (an unlit pixel): any level, its gain is 0
    return level_w / level_w.sum(1, keepdims=True)


def _trilinear_weights(lam: np.ndarray, n_levels: int) -> np.ndarray:
    """``GL_LINEAR_MIPMAP_LINEAR``'s level weights for levels of detail ``lam``: ``(..., n_levels)``."""
    lam = np.clip(lam, 0.0, n_levels - 1)  # <= 0: magnification, the base level alone
    low = np.floor(lam).astype(np.int64)
    frac = lam - low
    out = np.zeros((*lam.shape, n_levels))
    np.put_along_axis(out, low[..., None], (1.0 - frac)[..., None], -1)
    high = np.minimum(low + 1, n_levels - 1)
    hi_w = np.take_along_axis(out, high[..., None], -1) + frac[..., None]
    np.put_along_axis(out, high[..., None], hi_w, -1)
    return out


def _masked_line_fit(t: np.ndarray, y: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per (pixel, channel) least-squares line ``y = gain · t + offset`` over the valid probes.

    Args:
        t: ``(K,)`` probe values.
        y: ``(K, P, 3)`` responses.
        valid: ``(K, P, 3)`` bool; at least the first two probes count where fewer are valid.
    """
    valid = valid.copy()
    few = valid.sum(0) < 2
    valid[:2] |= few[None]
    w = valid.astype(np.float64)
    n = w.sum(0)
    st = (w * t[:, None, None]).sum(0)
    sy = (w * y).sum(0)
    stt = (w * t[:, None, None] ** 2).sum(0)
    sty = (w * t[:, None, None] * y).sum(0)
    den = n * stt - st * st
    gain = (n * sty - st * sy) / np.where(den > 0, den, 1.0)
    offset = (sy - gain * st) / n
    return gain, offset
