"""The parameterizations: texels are the paper's texture offset, spherical harmonics a low-frequency
basis on the sphere (orthonormal, seamless at longitude 0, uniform colour spanned by Y_00)."""

from dataclasses import dataclass, field

import draccus
import numpy as np
import pytest

from lerobot_uao.attack.parameterization import (
    ParameterizationConfig,
    ShConfig,
    ShParameterization,
    TexelsParameterization,
    real_spherical_harmonics,
)


def test_texels_decode_is_the_paper_texture_in_the_input_dtype():
    p = TexelsParameterization((4, 4))
    z = np.random.default_rng(0).uniform(-0.7, 0.7, (4, 4, 3)).astype(np.float32)
    out = p.decode(z)
    assert out.dtype == np.float32 and p.shape == (4, 4, 3) and p.dim == 48
    np.testing.assert_array_equal(out, np.clip(np.float32(0.5) + z, 0.0, 1.0))
    batch = p.decode(np.stack([z, -z]).astype(np.float64))
    assert batch.shape == (2, 4, 4, 3) and batch.dtype == np.float64
    np.testing.assert_array_equal(p.encode(p.decode(z.astype(np.float64) * 0.5)), z.astype(np.float64) * 0.5)


def test_spherical_harmonics_are_orthonormal_on_the_sphere():
    # Area-weighted mean of Y_i Y_j over a fine grid: the identity (mean square 1 per harmonic).
    n = 160
    theta = np.pi * (np.arange(n) + 0.5) / n
    phi = 2 * np.pi * (np.arange(2 * n) + 0.5) / (2 * n)
    tt, pp = np.meshgrid(theta, phi, indexing="ij")
    y = real_spherical_harmonics(3, tt, pp).reshape(-1, 16)
    w = np.sin(tt).reshape(-1, 1)
    gram = (y * w).T @ y / w.sum()
    np.testing.assert_allclose(gram, np.eye(16), atol=1e-3)
    np.testing.assert_allclose(y[:, 0], 1.0)


def test_sh_degree_zero_is_the_colour_and_the_basis_is_seamless():
    p = ShParameterization((16, 32), degree=2)
    assert p.shape == (9, 3) and p.describe() == {
        "type": "sh",
        "texture_hw": [16, 32],
        "dim": 27,
        "degree": 2,
    }
    colour = np.zeros(p.shape)
    colour[0] = [0.3, -0.2, 0.1]
    np.testing.assert_allclose(p.decode(colour), np.broadcast_to([0.8, 0.3, 0.6], (16, 32, 3)))
    # A uniform texture encodes to its Y_00 coefficient alone (exactly in the span).
    np.testing.assert_allclose(
        p.encode(np.full((16, 32, 3), 0.75)), np.pad([[0.25] * 3], ((0, 8), (0, 0))), atol=1e-12
    )
    # Smooth across the seam: the last column is as close to the first as neighbouring columns are.
    z = np.random.default_rng(1).normal(0, 0.1, p.shape)
    tex = p.offset(z)
    seam = np.abs(tex[:, -1] - tex[:, 0]).max()
    inner = np.abs(np.diff(tex, axis=1)).max()
    assert seam <= inner * 1.01
    # The encode of a decoded (unclipped) texture recovers z: the basis has full column rank here.
    np.testing.assert_allclose(p.encode(0.5 + tex), z, atol=1e-10)


@dataclass
class Cmd:
    parameterization: ParameterizationConfig = field(default_factory=ShConfig)


def test_configs_parse_and_validate():
    cfg = draccus.parse(
        Cmd, args=["--parameterization.type=sh", "--parameterization.degree=3"]
    ).parameterization
    assert isinstance(cfg, ShConfig) and cfg.type == "sh" and cfg.build((8, 8)).dim == 48
    texels = draccus.parse(Cmd, args=["--parameterization.type=texels"]).parameterization
    assert texels.build((1, 1)).dim == 3
    with pytest.raises(
        ValueError, match=r"`parameterization.degree` must be an integer in \[0, 16\], got 17"
    ):
        ShConfig(degree=17)
    with pytest.raises(ValueError, match=r"`texture_hw` must be a pair \(H, W\) of positive integers"):
        TexelsParameterization((0, 4))
    with pytest.raises(ValueError, match=r"`z` must have shape \(9, 3\)"):
        ShParameterization((4, 4)).decode(np.zeros((4, 4, 3)))


@pytest.mark.parametrize(
    "p", [TexelsParameterization((3, 5)), ShParameterization((8, 16), degree=2)], ids=["texels", "sh"]
)
def test_offset_vjp_is_the_transpose_of_the_offset(p):
    """<g, B(z)> = <Bᵀ g, z> for any z and g: what a gradient optimizer pulls dJ/dtexture back with."""
    rng = np.random.default_rng(5)
    z, g = rng.normal(size=p.shape), rng.normal(size=(*p.texture_hw, 3))
    assert np.sum(g * p.offset(z)) == pytest.approx(np.sum(p.offset_vjp(g) * z), rel=1e-12)
    assert p.offset_vjp(g).shape == p.shape
    with pytest.raises(ValueError, match=r"`grad` must have shape"):
        p.offset_vjp(np.zeros((2, 2, 3)))
