"""The differentiable compositor against MuJoCo's own render: pixels, gradients, occlusion, bad input."""

import mujoco
import numpy as np
import pytest
import torch

from lerobot_uao.attack.compositor import (
    CompositorError,
    MapBuilder,
    SphereMaps,
    SphereNotVisibleError,
    composite,
    level_offsets,
    mip_pyramid,
)

# The stated tolerance: in `fast` mode at least 99 % of the sphere's pixels within 2/255 in every
# channel, and every other pixel exactly the render's.
FAST_WITHIN_2 = 0.99


def random_textures(rng: np.random.Generator, hw: tuple[int, int]) -> list[np.ndarray]:
    """Texel noise, and 8x8 blocks of colour (sharp edges survive the mipmaps: the harder case)."""
    h, w = hw
    noise = rng.random((h, w, 3)).astype(np.float32)
    bh, bw = max(1, h // 8), max(1, w // 8)
    blocks = np.repeat(np.repeat(rng.random((h // bh, w // bw, 3)), bh, 0), bw, 1).astype(np.float32)
    return [noise, blocks]


def compare(env, builder, camera: str, texture: np.ndarray) -> tuple[np.ndarray, np.ndarray, SphereMaps]:
    """|composite - MuJoCo| in 8-bit levels (max over channels) on the sphere's and the other pixels."""
    maps = builder.build(camera)
    env.set_texture(texture)
    ref = env._observation()["pixels"][camera].astype(np.int64)
    img = composite(torch.from_numpy(texture)[None], [maps])[0].numpy()
    err = np.abs(np.round(img * 255).astype(np.int64) - ref).max(-1).reshape(-1)
    inside = np.zeros(err.size, bool)
    inside[maps.pixel_index] = True
    return err[inside], err[~inside], maps


def random_pose(rng: np.random.Generator) -> dict:
    q = rng.normal(size=4)
    return {"sphere_quat_wxyz": q / np.linalg.norm(q), "sphere_scale": float(rng.uniform(0.8, 1.2))}


@pytest.mark.parametrize(
    ("kwargs", "camera"),
    [
        ({"observation_height": 120, "observation_width": 160}, "top"),
        ({"observation_height": 120, "observation_width": 160, "mode": "hard"}, "top"),
        ({"observation_height": 96, "observation_width": 96, "texture_hw": (8, 8)}, "left_wrist"),
        ({"observation_height": 64, "observation_width": 64, "texture_hw": (1, 1)}, "right_wrist"),
    ],
    ids=["top-120x160", "top-hard", "wrist-8x8-texture", "wrist-colour"],
)
def test_fast_mode_equals_mujoco(kwargs, camera, make_env):
    env = make_env(cameras=(camera,), min_visible_cameras=1, **kwargs)
    rng = np.random.default_rng(0)
    errs, n_outside_wrong = [], 0
    with MapBuilder(env) as builder:
        for seed in range(3):
            env.reset(seed=seed, options=random_pose(rng))  # random placement, orientation and scale
            for tex in random_textures(rng, env.texture_hw):
                inside, outside, maps = compare(env, builder, camera, tex)
                assert maps.n_pixels > 0
                errs.append(inside)
                n_outside_wrong += int((outside != 0).sum())
    errs = np.concatenate(errs)
    assert n_outside_wrong == 0
    assert np.mean(errs <= 2) >= FAST_WITHIN_2, np.bincount(errs)
    assert errs.max() <= 8


def test_faithful_mode_msaa(make_env):
    """Faithful: shadows and 4x MSAA. Interior pixels stay close; edges mix fragments (measured bound)."""
    env = make_env(cameras=("left_wrist",), min_visible_cameras=1, render_quality="faithful")
    rng = np.random.default_rng(1)
    errs = []
    with MapBuilder(env) as builder:
        assert len(builder.sample_positions) == 4
        for seed in range(2):
            env.reset(seed=seed)
            for tex in random_textures(rng, env.texture_hw):
                inside, outside, maps = compare(env, builder, "left_wrist", tex)
                assert (outside == 0).all()
                assert maps.n_pixels > maps.segmentation_pixels  # partly covered edge pixels are included
                errs.append(inside)
    errs = np.concatenate(errs)
    assert np.mean(errs <= 2) >= 0.95, np.bincount(errs)


def occluded_state(env):
    """The sphere behind the left gripper as the top camera sees it, partly hidden."""
    env.reset(seed=0)
    m, d = env.model, env.data
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    cam, rot = d.cam_xpos[cid], d.cam_xmat[cid].reshape(3, 3)
    grip = env.ee_positions()[0]
    env.set_sphere_pose(grip + 0.08 * (grip - cam) / np.linalg.norm(grip - cam) + 0.06 * rot[:, 0])
    return cid, cam, rot


def sphere_footprint(env, cid, cam, rot) -> np.ndarray:
    """Pixels whose centre ray meets the sphere, whatever is in front (MuJoCo's `mj_ray`, sphere group only)."""
    m, d = env.model, env.data
    h, w = env.observation_height, env.observation_width
    t = np.tan(np.deg2rad(m.cam_fovy[cid]) / 2)
    groups = np.zeros(6, np.uint8)
    groups[3] = 1
    gid = np.zeros(1, np.int32)
    out = np.zeros((h, w), bool)
    for r in range(h):
        for c in range(w):
            ray = rot @ np.array([(2 * (c + 0.5) / w - 1) * t * w / h, (1 - 2 * (r + 0.5) / h) * t, -1.0])
            out[r, c] = mujoco.mj_ray(m, d, cam, ray, groups, 1, -1, gid) >= 0
    return out


def test_occluded_sphere_equals_mujoco_and_gets_no_gradient_through_the_occluder(make_env):
    env = make_env(cameras=("top",), min_visible_cameras=1)
    cid, cam, rot = occluded_state(env)
    footprint = sphere_footprint(env, cid, cam, rot)
    with MapBuilder(env) as builder:
        tex = random_textures(np.random.default_rng(2), env.texture_hw)[0]
        inside, outside, maps = compare(env, builder, "top", tex)
    visible = maps.mask()
    occluded = footprint & ~visible
    assert visible.sum() >= 5 and occluded.sum() >= 10  # partly hidden by the gripper
    assert (outside == 0).all() and np.mean(inside <= 2) >= FAST_WITHIN_2
    texture = torch.from_numpy(tex).requires_grad_(True)
    image = composite(texture[None], [maps])[0]
    (grad_occ,) = torch.autograd.grad(
        image[torch.from_numpy(occluded)].sum(), texture, allow_unused=True, retain_graph=True
    )
    assert grad_occ is None or torch.count_nonzero(grad_occ) == 0
    (grad_vis,) = torch.autograd.grad(image[torch.from_numpy(visible)].sum(), texture)
    assert torch.count_nonzero(grad_vis) > 0


def test_gradient_is_the_finite_difference_of_the_unrounded_map(make_env):
    env = make_env(cameras=("top",), min_visible_cameras=1)
    env.reset(seed=3)
    with MapBuilder(env) as builder:
        maps = builder.build("top")
    rng = np.random.default_rng(4)
    tex = torch.from_numpy(rng.uniform(0.2, 0.8, (*env.texture_hw, 3))).double().requires_grad_(True)
    weights = torch.from_numpy(rng.normal(size=(*maps.image_hw, 3)))

    def loss(t, quantize):
        return (composite(t[None], [maps], quantize=quantize)[0].double() * weights).sum()

    (g_st,) = torch.autograd.grad(loss(tex, True), tex)  # straight-through, what the attack uses
    (g_smooth,) = torch.autograd.grad(loss(tex, False), tex)
    assert torch.allclose(g_st, g_smooth)
    # Finite differences on the texels with the largest gradient (every texel has one here: the
    # coarsest mipmap levels average them all), and on a random one.
    flat = g_smooth.abs().reshape(-1)
    picks = torch.topk(flat, 4).indices.tolist() + [int(rng.integers(flat.numel()))]
    for k in picks:
        e = torch.zeros_like(tex).reshape(-1)
        e[k] = 1e-3
        e = e.reshape(tex.shape)
        with torch.no_grad():
            fd = (loss(tex + e, False) - loss(tex - e, False)) / 2e-3
        assert float(fd) == pytest.approx(float(g_smooth.reshape(-1)[k]), rel=1e-4, abs=1e-9)
    # No pixel outside the sphere depends on the texture.
    outside = torch.from_numpy(~maps.mask())
    (g_out,) = torch.autograd.grad(composite(tex[None], [maps])[0][outside].sum(), tex, allow_unused=True)
    assert g_out is None or torch.count_nonzero(g_out) == 0


def test_batched_over_states_cameras_and_textures(make_env):
    env = make_env(cameras=("top", "left_wrist"), min_visible_cameras=2)
    maps = []
    with MapBuilder(env) as builder:
        for seed in range(2):
            env.reset(seed=seed)
            maps += [builder.build("top")]
    rng = np.random.default_rng(5)
    textures = torch.from_numpy(rng.random((3, *env.texture_hw, 3)).astype(np.float32))
    batch = composite(textures, maps, texture_of_map=[2, 0])
    for i, t in enumerate([2, 0]):
        assert torch.equal(batch[i], composite(textures[t : t + 1], [maps[i]])[0])


def test_mip_pyramid_is_the_gls(make_env):
    env = make_env(cameras=("top",))
    with MapBuilder(env) as builder:
        if builder.mip_rule == "mean":
            pytest.skip("this GL rounds its mipmaps by no rule in MIP_RULES (llvmpipe: 'pairwise_round')")
        tex = np.random.default_rng(6).integers(0, 256, (*env.texture_hw, 3), dtype=np.uint8)
        builder.renderer.upload_texture_image(env.ids.sphere_texture, tex)
        levels = builder.renderer.read_texture_levels(env.ids.sphere_texture)
        builder.renderer.upload_texture(env.ids.sphere_texture)
    ours = mip_pyramid(torch.from_numpy(tex.astype(np.float32))[None], builder.mip_rule)[0].numpy()
    offsets = level_offsets(*env.texture_hw)
    for lv, level in enumerate(levels):
        h, w = level.shape[:2]
        assert np.array_equal(ours[offsets[lv] : offsets[lv] + h * w].reshape(h, w, 3), level), lv


def test_maps_survive_a_safetensors_round_trip(make_env, tmp_path):
    from safetensors.numpy import load_file, save_file

    env = make_env(cameras=("top",))
    env.reset(seed=0)
    with MapBuilder(env) as builder:
        maps = builder.build("top")
    save_file(maps.arrays(), tmp_path / "maps.safetensors")
    back = SphereMaps.from_parts(maps.header(), load_file(tmp_path / "maps.safetensors"))
    tex = torch.rand(1, *env.texture_hw, 3)
    assert torch.equal(composite(tex, [back]), composite(tex, [maps]))


def test_bad_inputs_get_clear_errors(make_env):
    env = make_env(cameras=("top", "left_wrist"), sphere_cameras=("top",), min_visible_cameras=1)
    env.reset(seed=0)
    with MapBuilder(env) as builder:
        maps = builder.build("top")
        with pytest.raises(CompositorError, match="does not show the sphere"):
            builder.build("left_wrist")
        env.set_sphere_pose([0.0, 0.6, -1.0])  # under the floor
        with pytest.raises(SphereNotVisibleError, match="shows no pixel in camera 'top'"):
            builder.build("top")
        _, cam, _ = occluded_state(env)
        grip = env.ee_positions()[0]
        env.set_sphere_pose(
            grip + 0.08 * (grip - cam) / np.linalg.norm(grip - cam)
        )  # right behind the gripper
        with pytest.raises(SphereNotVisibleError, match="hidden behind"):
            builder.build("top")
    tex = torch.full((1, *env.texture_hw, 3), 0.5)
    tex[0, 3, 4, 1] = float("nan")
    with pytest.raises(CompositorError, match="1 NaN or inf"):
        composite(tex, [maps])
    with pytest.raises(CompositorError, match=r"must lie in \[0, 1\]"):
        composite(torch.full((1, *env.texture_hw, 3), 1.5), [maps])
    with pytest.raises(CompositorError, match="samples a 128x128 texture"):
        composite(torch.full((1, 8, 8, 3), 0.5), [maps])
    with pytest.raises(CompositorError, match="texture_of_map"):
        composite(torch.full((2, *env.texture_hw, 3), 0.5), [maps] * 3)
    odd = make_env(cameras=("top",), texture_hw=(6, 6))
    with pytest.raises(CompositorError, match="power of two"):
        MapBuilder(odd)
