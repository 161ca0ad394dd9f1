"""`lerobot_uao.textures`: per-episode sphere textures are functions of the seed."""

from dataclasses import dataclass

import draccus
import numpy as np
import pytest

from lerobot_uao.patch import Patch
from lerobot_uao.textures import (
    TEXTURE_STREAM,
    PatchesConfig,
    RandomColourConfig,
    RandomTextureConfig,
    SphereTexturesConfig,
)


@pytest.mark.parametrize("textures", [RandomColourConfig(), RandomTextureConfig(hw=[4, 6])])
def test_generated_textures_are_functions_of_the_seed(textures):
    a, b, other = textures.shown(5), textures.shown(5), textures.shown(6)
    np.testing.assert_array_equal(a.texture, b.texture)
    assert a.content_hash == b.content_hash == Patch(a.texture).content_hash
    assert other.content_hash != a.content_hash
    assert a.texture.shape == (*textures.texture_hw(), 3) and a.texture.dtype == np.float32
    assert a.texture.min() >= 0.0 and a.texture.max() <= 1.0
    assert a.radius_m is None and a.revision == "" and a.patch_id == textures.type
    # Its own stream: not the env's placement (1) or Hard-scene (2) draws, nor default_rng(seed).
    expected = np.random.default_rng([5, TEXTURE_STREAM]).random(a.texture.shape).astype(np.float32)
    np.testing.assert_array_equal(a.texture, expected)


def test_patches_are_drawn_per_seed_resampled_and_keep_their_radius(tmp_path):
    red = Patch(np.array([[[1.0, 0.0, 0.0]]], np.float32), radius_m=0.02).save(tmp_path / "red")
    noise = Patch.random(seed=1, hw=(4, 8), radius_m=0.04).save(tmp_path / "noise")
    textures = PatchesConfig(paths=[str(red), str(noise)])
    assert textures.texture_hw() == (4, 8)
    shown = [textures.shown(s) for s in range(40)]
    ids = {s.patch_id for s in shown}
    assert ids == {str(red), str(noise)}  # both drawn over 40 seeds
    for s in shown:
        source = Patch.load(s.patch_id)
        assert s.content_hash == source.content_hash and s.radius_m == source.radius_m
        np.testing.assert_array_equal(s.texture, source.resized((4, 8)).texture)
    assert textures.identity() == {
        "type": "patches",
        "patch_content_hashes": [Patch.load(red).content_hash, Patch.load(noise).content_hash],
    }
    assert [x.patch_id for x in shown] == [textures.shown(s).patch_id for s in range(40)]


@dataclass
class Cmd:
    textures: SphereTexturesConfig | None = None


def test_choices_parse_from_the_command_line():
    cfg = draccus.parse(Cmd, args=["--textures.type=random_texture", "--textures.hw=[16,16]"]).textures
    assert isinstance(cfg, RandomTextureConfig) and cfg.texture_hw() == (16, 16)
    assert draccus.parse(Cmd, args=[]).textures is None
    assert SphereTexturesConfig.get_known_choices().keys() >= {"random_colour", "random_texture", "patches"}


def test_bad_settings_are_one_line():
    with pytest.raises(ValueError, match=r"`textures.paths` must name at least one"):
        PatchesConfig().check()
    with pytest.raises(ValueError, match=r"`textures.revisions` must have one entry per path \(2\), got 1"):
        PatchesConfig(paths=["a", "b"], revisions=["main"]).check()
    with pytest.raises(ValueError, match=r"`textures.hw` must be \[height, width\] >= 1, got \[0, 4\]"):
        RandomTextureConfig(hw=[0, 4]).texture_hw()
