import contextlib
import dataclasses
import json
import os
import pathlib
import pickle

import numpy as np
import pytest
from PIL import Image
from safetensors import safe_open
from safetensors.numpy import save_file

from lerobot_uao import patch as patch_module
from lerobot_uao.patch import (
    DEFAULT_TEXTURE_HW,
    FORMAT_NAME,
    FORMAT_VERSION,
    Patch,
    PatchError,
)

HW = (8, 6)  # small and non-square, so H/W mix-ups show
PATCH_FILES = {"config.json", "texture.safetensors", "texture.png"}
_DELETE = object()  # marks a config key to remove in _edit_config
ST_META = {"format": FORMAT_NAME, "version": FORMAT_VERSION}


def _texture(hw=HW, seed=0, dtype=np.float32):
    return np.random.default_rng(seed).random((*hw, 3)).astype(dtype)


def _write_patch_dir(directory, tensors, *, st_metadata=ST_META, **config_overrides):
    """Hand-craft a patch directory; the config is valid for `tensors["texture"]` unless overridden."""
    directory.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(directory / "texture.safetensors"), metadata=st_metadata)
    texture = tensors.get("texture")
    config = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "radius_m": 0.03,
        "texture_hw": list(texture.shape[:2]) if texture is not None and texture.ndim >= 2 else [8, 6],
        "content_hash": "0" * 64,
        "metadata": {},
    }
    # An invalid texture has no hash: load must fail on the texture before it looks at the hash.
    with contextlib.suppress(PatchError):
        config["content_hash"] = Patch(texture).content_hash
    config.update(config_overrides)
    (directory / "config.json").write_text(json.dumps(config))
    return directory


def _edit_config(directory, **changes):
    config_path = directory / "config.json"
    config = json.loads(config_path.read_text())
    for key, value in changes.items():
        if value is _DELETE:
            del config[key]
        else:
            config[key] = value
    config_path.write_text(json.dumps(config))


def _assert_one_line(excinfo):
    assert "\n" not in str(excinfo.value)


# ------------------------------------------------------------------------------------------ construction


def test_grey_is_mid_grey_with_default_size_and_radius():
    patch = Patch.grey()
    assert patch.texture.shape == (*DEFAULT_TEXTURE_HW, 3)
    assert patch.texture.dtype == np.float32
    assert np.all(patch.texture == 0.5)
    assert patch.radius_m == 0.03
    assert patch.texture_hw == DEFAULT_TEXTURE_HW
    assert patch.metadata == {"init": "grey"}


def test_random_is_deterministic_per_seed_and_records_it():
    a, b, c = Patch.random(7, hw=HW), Patch.random(7, hw=HW), Patch.random(8, hw=HW)
    assert np.array_equal(a.texture, b.texture)
    assert a == b
    assert not np.array_equal(a.texture, c.texture)
    assert a.content_hash != c.content_hash
    assert a.texture.dtype == np.float32
    assert a.texture.min() >= 0.0 and a.texture.max() < 1.0
    assert a.metadata == {"init": "random", "seed": 7}
    # Uniform noise, not a constant: the control must actually be textured.
    assert 0.2 < a.texture.std() < 0.4


def test_random_default_size_and_metadata_merge():
    patch = Patch.random(0, metadata={"note": "control"})
    assert patch.texture_hw == DEFAULT_TEXTURE_HW
    assert patch.metadata == {"init": "random", "seed": 0, "note": "control"}


@pytest.mark.parametrize("seed", [-1, 1.5, None, True, "0"])
def test_random_rejects_bad_seed(seed):
    with pytest.raises(PatchError, match="`seed` must be a non-negative integer"):
        Patch.random(seed, hw=HW)


@pytest.mark.parametrize("hw", [(0, 4), (4, -1), (4,), (4, 4, 4), (4.0, 4), (True, 4), 4, "ab"])
def test_constructors_reject_bad_hw(hw):
    with pytest.raises(PatchError, match="`hw` must be two"):
        Patch.grey(hw=hw)


def test_constructor_converts_float64_and_copies_input():
    source = _texture(dtype=np.float64)
    patch = Patch(source)
    assert patch.texture.dtype == np.float32
    assert patch.texture.flags.c_contiguous
    np.testing.assert_allclose(patch.texture, source, atol=1e-7)
    source[0, 0, 0] = 0.123
    assert patch.texture[0, 0, 0] != np.float32(0.123)


def test_constructor_makes_non_contiguous_input_contiguous():
    source = _texture(hw=(8, 12))[:, ::2]
    assert not source.flags.c_contiguous
    assert Patch(source).texture.flags.c_contiguous


def test_resized_repeats_each_texel_in_a_block_and_keeps_radius_and_metadata():
    texture = np.array([[[1, 0, 0], [0, 1, 0]], [[0, 0, 1], [1, 1, 1]]], np.float32)  # 2x2
    patch = Patch(texture, radius_m=0.02, metadata={"run": "coarse"})
    up = patch.resized((4, 6))
    assert up.texture_hw == (4, 6) and up.radius_m == 0.02 and up.metadata == {"run": "coarse"}
    np.testing.assert_array_equal(up.texture[:2, :3], np.broadcast_to(texture[0, 0], (2, 3, 3)))
    np.testing.assert_array_equal(up.texture[2:, 3:], np.broadcast_to(texture[1, 1], (2, 3, 3)))
    # 1x1 -> 8x8 is the colour everywhere; a downscale keeps every k-th texel.
    red = Patch(np.array([[[1.0, 0.0, 0.2]]], np.float32)).resized((8, 8))
    np.testing.assert_array_equal(red.texture, np.broadcast_to([1.0, 0.0, 0.2], (8, 8, 3)).astype(np.float32))
    np.testing.assert_array_equal(up.resized((2, 2)).texture, texture)
    with pytest.raises(PatchError, match="hw"):
        patch.resized((0, 4))


def test_patch_is_immutable_and_replace_revalidates():
    patch = Patch.grey(hw=HW)
    with pytest.raises(ValueError, match="read-only"):
        patch.texture[0, 0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        patch.radius_m = 0.05
    assert dataclasses.replace(patch, radius_m=0.05).radius_m == 0.05
    with pytest.raises(PatchError, match="radius_m"):
        dataclasses.replace(patch, radius_m=0.5)


@pytest.mark.parametrize(
    ("texture", "match"),
    [
        (np.zeros((8, 8), np.float32), r"`texture` has shape \(8, 8\), expected \(H, W, 3\)"),
        (np.zeros((8, 8, 4), np.float32), r"`texture` has shape \(8, 8, 4\)"),
        (np.zeros((3, 8, 8), np.float32), r"`texture` has shape \(3, 8, 8\)"),
        (np.zeros((0, 8, 3), np.float32), r"`texture` has shape \(0, 8, 3\)"),
        (np.zeros((8, 8, 3), np.uint8), r"`texture` has dtype uint8.*Patch\.from_png"),
        (np.zeros((8, 8, 3), bool), r"`texture` has dtype bool"),
        (np.zeros((8, 8, 3), complex), r"`texture` has dtype complex128"),
        ([[1, 2], [3]], r"`texture` is not an array"),
    ],
)
def test_constructor_rejects_bad_texture(texture, match):
    with pytest.raises(PatchError, match=match) as excinfo:
        Patch(texture)
    _assert_one_line(excinfo)


def test_constructor_counts_nan_and_inf():
    texture = _texture()
    texture[0, 0, :] = np.nan
    texture[1, 1, 0] = np.inf
    texture[2, 2, 0] = -np.inf
    with pytest.raises(PatchError, match=r"`texture` has 3 NaN and 2 inf values of 144"):
        Patch(texture)


def test_constructor_reports_range_with_min_and_max():
    texture = _texture()
    texture[0, 0, 0] = -0.25
    texture[1, 0, 0] = 1.5
    with pytest.raises(
        PatchError, match=r"`texture` values must be in \[0, 1\], got min -0\.25, max 1\.5 \(2 of"
    ):
        Patch(texture)


def test_float64_overflow_is_reported_as_range_not_inf():
    texture = _texture(dtype=np.float64)
    texture[0, 0, 0] = 1e300
    with pytest.raises(PatchError, match=r"max 1e\+300"):
        Patch(texture)


@pytest.mark.parametrize("radius_m", [0.0, -0.01, 0.1000001, 1.0, float("nan"), float("inf")])
def test_radius_out_of_range(radius_m):
    with pytest.raises(PatchError, match=r"`radius_m` must be in \(0, 0\.1\], got"):
        Patch.grey(hw=HW, radius_m=radius_m)


@pytest.mark.parametrize("radius_m", ["0.03", None, True, [0.03]])
def test_radius_wrong_type(radius_m):
    with pytest.raises(PatchError, match=r"`radius_m` must be a number"):
        Patch.grey(hw=HW, radius_m=radius_m)


@pytest.mark.parametrize("radius_m", [1e-6, 0.03, 0.1, np.float32(0.05), 1 / 40])
def test_radius_accepted_and_stored_as_float(radius_m):
    patch = Patch.grey(hw=HW, radius_m=radius_m)
    assert type(patch.radius_m) is float
    assert patch.radius_m == float(radius_m)


@pytest.mark.parametrize(
    ("metadata", "match"),
    [
        ([1, 2], r"`metadata` must be a dict"),
        ({"x": object()}, r"`metadata` is not JSON-serializable"),
        ({"x": float("nan")}, r"`metadata` is not JSON-serializable"),
        ({"x": np.float32(1.0)}, r"`metadata` is not JSON-serializable"),
        ({"x": (1, 2)}, r"`metadata` changes in a JSON round trip"),
        ({1: "a"}, r"`metadata` changes in a JSON round trip"),
    ],
)
def test_metadata_must_be_json(metadata, match):
    with pytest.raises(PatchError, match=match):
        Patch(_texture(), metadata=metadata)


def test_metadata_is_copied():
    metadata = {"run": {"seed": 1}}
    patch = Patch(_texture(), metadata=metadata)
    metadata["run"]["seed"] = 2
    assert patch.metadata == {"run": {"seed": 1}}


# ------------------------------------------------------------------------------------- equality and hash


def test_equality_compares_every_field():
    patch = Patch(_texture(), 0.03, {"a": 1})
    assert patch == Patch(_texture(), 0.03, {"a": 1})
    assert patch != Patch(_texture(seed=1), 0.03, {"a": 1})
    assert patch != Patch(_texture(), 0.04, {"a": 1})
    assert patch != Patch(_texture(), 0.03, {"a": 2})
    assert patch != "not a patch"
    with pytest.raises(TypeError, match="unhashable"):
        hash(patch)


def test_content_hash_depends_on_texture_only():
    texture = _texture()
    a = Patch(texture, 0.03, {"a": 1})
    assert a.content_hash == Patch(texture, 0.05, {}).content_hash
    assert len(a.content_hash) == 64 and int(a.content_hash, 16) >= 0
    # Same bytes, other shape: the shape is part of the hash.
    reshaped = Patch(texture.reshape(6, 8, 3))
    assert reshaped.content_hash != a.content_hash
    changed = texture.copy()
    changed[3, 2, 1] = np.nextafter(changed[3, 2, 1], np.float32(1.0))
    assert Patch(changed).content_hash != a.content_hash


def test_negative_zero_equals_zero_and_hashes_the_same():
    zeros = np.zeros((*HW, 3), np.float32)
    a, b = Patch(zeros), Patch(-zeros)
    assert a == b
    assert a.content_hash == b.content_hash


def test_repr_is_short():
    text = repr(Patch.random(0))
    assert text.startswith("Patch(texture_hw=(128, 128), radius_m=0.03, content_hash='")
    assert len(text) < 200


# ------------------------------------------------------------------------------------------ save / load


def test_save_load_round_trip_is_bit_exact(tmp_path):
    patch = Patch(_texture(), radius_m=0.025, metadata={"attack": "spsa", "steps": [1, 2], "ok": None})
    out = patch.save(tmp_path / "nested" / "uao")
    assert out == tmp_path / "nested" / "uao"
    assert {p.name for p in out.iterdir()} == PATCH_FILES
    loaded = Patch.load(out)
    assert loaded == patch
    assert loaded.texture.tobytes() == patch.texture.tobytes()
    assert loaded.radius_m == 0.025
    assert loaded.content_hash == patch.content_hash
    assert Patch.load(out / "texture.safetensors") == patch
    assert Patch.load(str(out)) == patch


def test_saved_files_follow_the_format(tmp_path):
    patch = Patch.random(3, hw=HW)
    out = patch.save(tmp_path / "uao")
    with safe_open(str(out / "texture.safetensors"), framework="numpy") as f:
        assert list(f.keys()) == ["texture"]
        assert f.metadata() == {"format": "lerobot-uao-patch", "version": "1"}
        tensor = f.get_tensor("texture")
    assert tensor.dtype == np.float32 and tensor.shape == (8, 6, 3)
    config = json.loads((out / "config.json").read_text())
    assert config == {
        "format": "lerobot-uao-patch",
        "version": "1",
        "radius_m": 0.03,
        "texture_hw": [8, 6],
        "content_hash": patch.content_hash,
        "metadata": {"init": "random", "seed": 3},
    }
    with Image.open(out / "texture.png") as image:
        assert image.mode == "RGB" and image.size == (6, 8)  # PIL size is (W, H)
        assert np.array_equal(np.asarray(image), patch.to_uint8())


def test_save_overwrites_and_keeps_other_files(tmp_path):
    out = Patch.random(0, hw=HW).save(tmp_path / "uao")
    (out / "README.md").write_text("model card")
    second = Patch.random(1, hw=(4, 4))
    second.save(out)
    assert Patch.load(out) == second
    assert (out / "README.md").read_text() == "model card"


def test_save_refuses_a_file_as_directory(tmp_path):
    target = tmp_path / "file"
    target.write_text("x")
    with pytest.raises(PatchError, match="exists and is not a directory"):
        Patch.grey(hw=HW).save(target)


def test_save_revalidates_mutated_metadata(tmp_path):
    patch = Patch.grey(hw=HW)
    patch.metadata["bad"] = {1, 2}
    with pytest.raises(PatchError, match="`metadata` is not JSON-serializable"):
        patch.save(tmp_path / "uao")
    assert not (tmp_path / "uao").exists()


def test_save_leaves_no_temp_files(tmp_path):
    out = tmp_path / "uao"
    for seed in range(3):
        Patch.random(seed, hw=HW).save(out)
    assert {p.name for p in out.iterdir()} == PATCH_FILES


def _failing_after(n_calls, real):
    calls = {"n": 0}

    def wrapper(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] > n_calls:
            raise OSError("simulated crash")
        return real(*args, **kwargs)

    return wrapper


def test_failed_write_keeps_old_patch_and_no_temp_files(tmp_path, monkeypatch):
    out = tmp_path / "uao"
    old = Patch.random(0, hw=HW)
    old.save(out)
    # Fail while the second temp file is being written: nothing has been moved into place yet.
    monkeypatch.setattr(patch_module.os, "fsync", _failing_after(1, os.fsync))
    with pytest.raises(OSError, match="simulated crash"):
        Patch.random(1, hw=HW).save(out)
    monkeypatch.undo()
    assert {p.name for p in out.iterdir()} == PATCH_FILES
    assert Patch.load(out) == old


def test_interrupted_overwrite_is_detected_not_mixed(tmp_path, monkeypatch):
    out = tmp_path / "uao"
    Patch.random(0, hw=HW).save(out)
    # The new texture is moved into place, then the "crash" comes before config.json is replaced.
    monkeypatch.setattr(patch_module.os, "replace", _failing_after(1, os.replace))
    with pytest.raises(OSError, match="simulated crash"):
        Patch.random(1, hw=HW).save(out)
    monkeypatch.undo()
    assert {p.name for p in out.iterdir()} == PATCH_FILES
    with pytest.raises(PatchError, match=r"`texture` hashes to .* but `content_hash` in .*config\.json"):
        Patch.load(out)


def test_interrupted_first_save_leaves_no_loadable_half_patch(tmp_path, monkeypatch):
    out = tmp_path / "uao"
    monkeypatch.setattr(patch_module.os, "replace", _failing_after(2, os.replace))
    with pytest.raises(OSError, match="simulated crash"):
        Patch.random(0, hw=HW).save(out)
    monkeypatch.undo()
    assert {p.name for p in out.iterdir()} == {"texture.safetensors", "texture.png"}
    with pytest.raises(PatchError, match=r"config\.json: missing; a patch directory holds"):
        Patch.load(out)


# ------------------------------------------------------------------------------------- load: bad input


def test_load_missing_directory(tmp_path):
    with pytest.raises(
        PatchError, match=r"nope: no such patch directory; .*texture\.safetensors and config\.json"
    ):
        Patch.load(tmp_path / "nope")


@pytest.mark.parametrize("missing", ["texture.safetensors", "config.json"])
def test_load_missing_file(tmp_path, missing):
    out = Patch.grey(hw=HW).save(tmp_path / "uao")
    (out / missing).unlink()
    with pytest.raises(PatchError, match=rf"uao/{missing}: missing; a patch directory holds") as excinfo:
        Patch.load(out)
    _assert_one_line(excinfo)


def test_load_other_file_path_points_to_from_png(tmp_path):
    out = Patch.grey(hw=HW).save(tmp_path / "uao")
    with pytest.raises(PatchError, match=r"texture\.png: expected a patch directory .*Patch\.from_png"):
        Patch.load(out / "texture.png")
    with pytest.raises(
        PatchError, match=r"config\.json: expected a patch directory or its texture\.safetensors"
    ):
        Patch.load(out / "config.json")


@pytest.mark.parametrize(
    "content",
    [b"", b"hello, not a tensor file", b"PK\x03\x04" + bytes(60), pickle.dumps({"texture": [0.5]})],
    ids=["empty", "garbage", "zip", "plain-pickle"],
)
def test_load_rejects_non_safetensors(tmp_path, content):
    out = Patch.grey(hw=HW).save(tmp_path / "uao")
    (out / "texture.safetensors").write_bytes(content)
    with pytest.raises(PatchError, match=r"uao/texture\.safetensors: is not a safetensors file") as excinfo:
        Patch.load(out)
    _assert_one_line(excinfo)


def test_load_rejects_truncated_safetensors(tmp_path):
    out = Patch.grey(hw=HW).save(tmp_path / "uao")
    path = out / "texture.safetensors"
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(PatchError, match=r"texture\.safetensors: is not a safetensors file"):
        Patch.load(out)


class _TouchOnUnpickle:
    """Unpickling this creates `path`: proof that a loader ran pickle."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.path),))


def test_load_never_unpickles(tmp_path):
    control = tmp_path / "control_sentinel"
    pickle.loads(pickle.dumps(_TouchOnUnpickle(control)))
    assert control.exists(), "the payload must be live, or this test proves nothing"

    sentinel = tmp_path / "sentinel"
    out = Patch.grey(hw=HW).save(tmp_path / "uao")
    (out / "texture.safetensors").write_bytes(pickle.dumps(_TouchOnUnpickle(sentinel)))
    with pytest.raises(PatchError, match="is not a safetensors file"):
        Patch.load(out)
    assert not sentinel.exists()


def test_load_missing_texture_key(tmp_path):
    out = _write_patch_dir(tmp_path / "uao", {"image": _texture()})
    with pytest.raises(PatchError, match=r"texture\.safetensors: has no `texture` tensor, found \['image'\]"):
        Patch.load(out)


def test_load_rejects_extra_tensors(tmp_path):
    out = _write_patch_dir(tmp_path / "uao", {"texture": _texture(), "mask": np.ones((8, 6), np.float32)})
    with pytest.raises(PatchError, match=r"unexpected tensors \['mask'\]; a patch file holds only `texture`"):
        Patch.load(out)


@pytest.mark.parametrize(("dtype", "code"), [(np.uint8, "U8"), (np.int32, "I32"), (np.bool_, "BOOL")])
def test_load_rejects_integer_dtype_with_png_hint(tmp_path, dtype, code):
    out = _write_patch_dir(tmp_path / "uao", {"texture": np.zeros((*HW, 3), dtype)})
    with pytest.raises(PatchError, match=rf"`texture` has dtype {code}, expected F32 .*Patch\.from_png"):
        Patch.load(out)


@pytest.mark.parametrize("dtype", [np.float16, np.float64])
def test_load_converts_other_float_dtypes(tmp_path, dtype):
    texture = _texture(dtype=dtype)
    out = _write_patch_dir(tmp_path / "uao", {"texture": texture})
    loaded = Patch.load(out)
    assert loaded.texture.dtype == np.float32
    assert np.array_equal(loaded.texture, texture.astype(np.float32))


def test_load_rejects_wrong_shape(tmp_path):
    out = _write_patch_dir(tmp_path / "patch", {"texture": np.zeros((64, 64), np.float32)})
    with pytest.raises(
        PatchError, match=r"patch/texture\.safetensors: `texture` has shape \(64, 64\), expected \(H, W, 3\)"
    ) as excinfo:
        Patch.load(out)
    _assert_one_line(excinfo)


def test_load_counts_nan_and_inf(tmp_path):
    texture = _texture()
    texture[0, 0, 0] = np.nan
    texture[0, 1, 0] = np.inf
    out = _write_patch_dir(tmp_path / "uao", {"texture": texture})
    with pytest.raises(PatchError, match=r"texture\.safetensors: `texture` has 1 NaN and 1 inf values"):
        Patch.load(out)


def test_load_reports_out_of_range_min_max(tmp_path):
    texture = _texture()
    texture[0, 0, 0] = 255.0
    out = _write_patch_dir(tmp_path / "uao", {"texture": texture})
    with pytest.raises(
        PatchError, match=r"texture\.safetensors: `texture` values must be in \[0, 1\], got min"
    ):
        Patch.load(out)
    with pytest.raises(PatchError, match=r"max 255 "):
        Patch.load(out)


@pytest.mark.parametrize(
    ("st_metadata", "match"),
    [
        (None, r"safetensors metadata `format` is None, expected 'lerobot-uao-patch'"),
        ({"format": "pt"}, r"safetensors metadata `format` is 'pt'"),
        ({"format": FORMAT_NAME, "version": "2"}, r"safetensors metadata `version` is '2'"),
    ],
)
def test_load_checks_safetensors_metadata(tmp_path, st_metadata, match):
    out = _write_patch_dir(tmp_path / "uao", {"texture": _texture()}, st_metadata=st_metadata)
    with pytest.raises(PatchError, match=match):
        Patch.load(out)


@pytest.mark.parametrize(
    ("config_text", "match"),
    [
        ("{not json", r"config\.json: is not valid JSON"),
        ("[1, 2]", r"config\.json: must hold a JSON object, got list"),
        ('{"format": "lerobot-uao-patch"', r"config\.json: is not valid JSON"),
    ],
)
def test_load_rejects_malformed_config(tmp_path, config_text, match):
    out = Patch.grey(hw=HW).save(tmp_path / "uao")
    (out / "config.json").write_text(config_text)
    with pytest.raises(PatchError, match=match) as excinfo:
        Patch.load(out)
    _assert_one_line(excinfo)


def test_load_rejects_non_utf8_config(tmp_path):
    out = Patch.grey(hw=HW).save(tmp_path / "uao")
    (out / "config.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(PatchError, match=r"config\.json: is not valid JSON"):
        Patch.load(out)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"format": "safetensors"}, r"config\.json: `format` is 'safetensors', expected 'lerobot-uao-patch'"),
        ({"format": _DELETE}, r"config\.json: `format` is None"),
        ({"version": "2"}, r"config\.json: `version` is '2'.*upgrade lerobot-uao"),
        ({"version": 1}, r"config\.json: `version` is 1,"),
        ({"radius_m": _DELETE}, r"config\.json: missing `radius_m`"),
        ({"radius_m": 0.5}, r"config\.json: `radius_m` must be in \(0, 0\.1\], got 0\.5"),
        ({"radius_m": -0.03}, r"config\.json: `radius_m` must be in"),
        ({"radius_m": "3cm"}, r"config\.json: `radius_m` must be a number"),
        ({"texture_hw": [8]}, r"config\.json: `texture_hw` must be \[H, W\]"),
        ({"texture_hw": [8, 6.0]}, r"config\.json: `texture_hw` must be \[H, W\]"),
        ({"texture_hw": [6, 8]}, r"texture\.safetensors: `texture` has shape \(8, 6, 3\), but `texture_hw`"),
        ({"content_hash": "abc"}, r"config\.json: `content_hash` must be a 64-digit"),
        ({"content_hash": "f" * 64}, r"`texture` hashes to [0-9a-f]{16}\.\.\., but `content_hash`"),
        ({"metadata": [1]}, r"config\.json: `metadata` must be a dict"),
        ({"extra": 1}, r"config\.json: unknown keys \['extra'\]"),
    ],
)
def test_load_validates_config_fields(tmp_path, changes, match):
    out = Patch.random(0, hw=HW).save(tmp_path / "uao")
    _edit_config(out, **changes)
    with pytest.raises(PatchError, match=match) as excinfo:
        Patch.load(out)
    _assert_one_line(excinfo)


def test_load_detects_corrupted_texture(tmp_path):
    out = Patch.random(0, hw=HW).save(tmp_path / "uao")
    texture = Patch.load(out).texture.copy()
    texture[4, 3, 2] = 0.5 if texture[4, 3, 2] != 0.5 else 0.25  # valid values, but not what was saved
    save_file({"texture": texture}, str(out / "texture.safetensors"), metadata=ST_META)
    with pytest.raises(PatchError, match=r"uao/texture\.safetensors: `texture` hashes to .*corrupt"):
        Patch.load(out)


# -------------------------------------------------------------------------------------------------- PNG


def test_to_uint8_rounds():
    texture = np.zeros((1, 5, 3), np.float32)
    texture[0, :, 0] = [0.0, 1 / 255, 0.5, 0.998, 1.0]
    out = Patch(texture).to_uint8()
    assert out.dtype == np.uint8 and out.shape == (1, 5, 3)
    assert out[0, :, 0].tolist() == [0, 1, 128, 254, 255]


def test_png_round_trip_within_one_step(tmp_path):
    patch = Patch.random(0, hw=HW)
    path = patch.to_png(tmp_path / "uao.png")
    back = Patch.from_png(path, hw=HW, radius_m=0.02, metadata={"k": 1})
    assert back.texture.shape == patch.texture.shape
    assert np.abs(back.texture - patch.texture).max() <= 1 / 255
    assert np.array_equal(back.to_uint8(), patch.to_uint8())  # 8-bit round trip is exact
    assert back.radius_m == 0.02
    assert back.metadata == {"init": "png", "source": "uao.png", "k": 1}
    assert {p.name for p in tmp_path.iterdir()} == {"uao.png"}  # atomic write, no temp file left


def test_from_png_of_saved_preview(tmp_path):
    patch = Patch.random(5, hw=HW)
    out = patch.save(tmp_path / "uao")
    back = Patch.from_png(out / "texture.png", hw=None)
    assert np.array_equal(back.to_uint8(), patch.to_uint8())


def _write_image(path, array, fmt="PNG"):
    Image.fromarray(array).save(path, format=fmt)
    return path


def test_from_png_drops_alpha(tmp_path):
    rgba = np.random.default_rng(0).integers(0, 256, (*HW, 4), dtype=np.uint8)
    patch = Patch.from_png(_write_image(tmp_path / "a.png", rgba), hw=HW)
    assert np.array_equal(patch.to_uint8(), rgba[:, :, :3])


def test_from_png_stacks_grey(tmp_path):
    grey = np.random.default_rng(0).integers(0, 256, HW, dtype=np.uint8)
    patch = Patch.from_png(_write_image(tmp_path / "g.png", grey), hw=HW)
    assert patch.texture.shape == (*HW, 3)
    for channel in range(3):
        assert np.array_equal(patch.to_uint8()[:, :, channel], grey)


def test_from_png_size_mismatch_needs_resize(tmp_path):
    path = Patch.random(0, hw=(16, 16)).to_png(tmp_path / "big.png")
    with pytest.raises(
        PatchError, match=r"big\.png: image is 16x16 \(HxW\), expected `hw`=8x6; pass resize=True"
    ):
        Patch.from_png(path, hw=HW)
    with pytest.raises(PatchError, match=r"expected `hw`=128x128"):
        Patch.from_png(path)  # the default hw is DEFAULT_TEXTURE_HW
    assert Patch.from_png(path, hw=HW, resize=True).texture_hw == HW
    assert Patch.from_png(path, hw=None).texture_hw == (16, 16)


def test_from_png_rejects_16_bit(tmp_path):
    deep = np.full(HW, 40000, dtype=np.uint16)
    path = _write_image(tmp_path / "deep.png", deep)
    with pytest.raises(PatchError, match=r"deep\.png: image mode 'I;16' is not supported"):
        Patch.from_png(path, hw=HW)


def test_from_png_rejects_other_formats_and_garbage(tmp_path):
    rgb = np.zeros((*HW, 3), np.uint8)
    with pytest.raises(PatchError, match=r"x\.jpg: is a JPEG file, expected PNG"):
        Patch.from_png(_write_image(tmp_path / "x.jpg", rgb, fmt="JPEG"), hw=HW)
    (tmp_path / "junk.png").write_bytes(b"not an image")
    with pytest.raises(PatchError, match=r"junk\.png: is not a readable image file"):
        Patch.from_png(tmp_path / "junk.png", hw=HW)
    with pytest.raises(PatchError, match=r"missing\.png: no such PNG file"):
        Patch.from_png(tmp_path / "missing.png", hw=HW)
