"""The white-box gradient core: collection, the differentiable victim, loss and gradient, the step."""

import json

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file, save_file
from tiny_policies import env_cfg, save_tiny_act

from lerobot_uao.attack.augment import Augmentation, AugmentConfig
from lerobot_uao.attack.compositor import MapBuilder, composite
from lerobot_uao.attack.losses import reg_loss
from lerobot_uao.attack.whitebox import (
    DifferentiableVictim,
    GradientDescent,
    GradientDescentConfig,
    WhiteboxError,
    WhiteboxObjective,
    augment_texture,
    collect,
    load_records,
    loss_and_grad,
    reg_loss_torch,
    restore_state,
    save_records,
    texture_loss_and_grad,
)
from lerobot_uao.envs.aloha_uao import AlohaUAOEnv
from lerobot_uao.rollout import LocalBackend
from lerobot_uao.victims import VictimConfig, make_policy_victim, make_victim, resolve_policy_path

EPISODE = 12  # the tiny ACT reads every 5 steps: at 0, 5, 10
NO_AUG = AugmentConfig(enabled=False)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    ckpt = save_tiny_act(tmp_path_factory.mktemp("ckpt") / "act", cameras=("top",), seed=0)
    cfg = env_cfg(sphere=True, episode_length=EPISODE, min_visible_cameras=1)
    victim = make_policy_victim(resolve_policy_path(ckpt), cfg)
    env = AlohaUAOEnv(**{k: v for k, v in cfg.gym_kwargs.items() if k != "max_episode_steps"})
    builder = MapBuilder(env)
    yield cfg, victim, env, builder
    builder.close()
    env.close()


def texture_of(env, seed=0):
    return np.random.default_rng(seed).random((*env.texture_hw, 3)).astype(np.float32)


def test_collect_reads_what_the_rollout_engine_reads(setup):
    cfg, victim, env, builder = setup
    tex = texture_of(env)
    augs = AugmentConfig().sample_batch(np.random.default_rng(1), 2)
    with LocalBackend(cfg) as backend:
        episodes = backend.run(victim, [3, 4], [a.reset_options(tex) for a in augs])
    records = collect(
        victim, env, [3, 4], texture=tex, augmentations=augs, n_views=2, builder=builder, max_steps=EPISODE
    )
    assert [(r.seed, r.step) for r in records] == [(s, t) for s in (3, 4) for t in (0, 5, 10)]
    for r in records:
        ep = episodes[r.seed - 3]
        np.testing.assert_array_equal(r.agent_pos, ep.states[r.step])  # the same trajectory, bit for bit
        assert len(r.views) == 2 and "top" in r.views[0]
        assert r.view_poses[1] != r.view_poses[0]
    # The chunk the gradient path predicts from the frames read is the one the victim executed.
    dv = DifferentiableVictim(victim)
    for r in records:
        chunk = dv.predict_chunk_numpy(r.frames, r.agent_pos, r.task)
        executed = episodes[r.seed - 3].actions[r.step : r.step + 5]  # the episode may end first
        np.testing.assert_array_equal(chunk[: len(executed)], executed)
        # ... and the compositor redraws the frame the victim read from the (augmented) texture.
        maps = r.views[0]["top"]
        drawn = composite(torch.from_numpy(augs[r.seed - 3].apply_to_texture(tex))[None], [maps])[0]
        err = np.abs(np.round(drawn.numpy() * 255) - r.frames["top"]).max(-1).reshape(-1)
        assert np.mean(err[maps.pixel_index] <= 2) >= 0.99 and err.max() <= 8


def test_collect_clean_sees_no_sphere_and_restores(setup):
    cfg, victim, env, builder = setup
    clean_cfg = env_cfg(sphere=False, episode_length=EPISODE)
    with LocalBackend(clean_cfg) as backend:
        (episode,) = backend.run(victim, [5], record_frames=True)
    records = collect(victim, env, [5], builder=builder, max_steps=EPISODE)
    assert [r.condition for r in records] == ["clean"] * 3
    for r in records:
        np.testing.assert_array_equal(r.frames["top"], episode.frames["top"][r.step])  # no sphere drawn
        np.testing.assert_array_equal(r.agent_pos, episode.states[r.step])
        # The clean chunk is the victim's own on the clean frame.
        executed = episode.actions[r.step : r.step + 5]
        np.testing.assert_array_equal(r.clean_chunk[: len(executed)], executed)
    # The stored physics state puts an env back where the victim read the record.
    r = records[-1]
    restore_state(env, r)
    np.testing.assert_array_equal(env.qpos14(), r.agent_pos)
    np.testing.assert_array_equal(builder.renderer.render_camera(env.data, "top", False), r.frames["top"])


def test_gradient_is_the_finite_difference_through_the_policy(setup):
    cfg, victim, env, builder = setup
    # A large sphere (2.5x: ~29 px at 48x64), so that the loss moves well above float32 noise.
    big = [Augmentation(scale=2.5)]
    with LocalBackend(cfg) as backend:
        (before,) = backend.run(victim, [6], [{"texture": texture_of(env, 1), "sphere_scale": 2.5}])
    records = collect(
        victim, env, [6], texture=texture_of(env, 1), augmentations=big, builder=builder, max_steps=6
    )
    dv = DifferentiableVictim(victim)
    objective = WhiteboxObjective(reg=0.0)
    delta = np.random.default_rng(2).uniform(-0.3, 0.3, (*env.texture_hw, 3)).astype(np.float32)
    lg = loss_and_grad(delta, records, dv, objective, augment=NO_AUG, quantize=False)
    assert lg.terms["n_records_with_sphere"] == len(records) and lg.terms["deviation"] > 0
    g = lg.grad
    assert np.isfinite(g).all() and np.abs(g).max() > 0
    # Directional derivatives (a single texel moves the loss less than float32 noise): along the
    # gradient, and along its red channel only.
    red = np.zeros_like(g)
    red[..., 0] = g[..., 0]
    h = 2e-2
    for direction in (g, red):
        u = direction / np.linalg.norm(direction)
        up = loss_and_grad(delta + h * u, records, dv, objective, augment=NO_AUG, quantize=False).loss
        down = loss_and_grad(delta - h * u, records, dv, objective, augment=NO_AUG, quantize=False).loss
        assert (up - down) / (2 * h) == pytest.approx(float(np.sum(g * u)), rel=0.03)
    # Straight-through: the rounded forward has the smooth map's gradient (same draws, same records).
    lg_q = loss_and_grad(delta, records, dv, objective, augment=NO_AUG)
    assert np.corrcoef(lg_q.grad.reshape(-1), lg.grad.reshape(-1))[0, 1] > 0.9
    # The gradient path leaves the victim alone: no weight gradients, the black-box actions unchanged.
    assert all(p.grad is None for p in victim.policy.parameters())
    with LocalBackend(cfg) as backend:
        (after,) = backend.run(victim, [6], [{"texture": texture_of(env, 1), "sphere_scale": 2.5}])
    np.testing.assert_array_equal(after.actions, before.actions)


def test_records_survive_a_round_trip_without_pickle(setup, tmp_path):
    cfg, victim, env, builder = setup
    records = collect(victim, env, [9], texture=texture_of(env), n_views=2, builder=builder, max_steps=6)
    back = load_records(save_records(records, tmp_path / "records"))
    dv = DifferentiableVictim(victim)
    delta = np.random.default_rng(3).uniform(-0.1, 0.1, (*env.texture_hw, 3)).astype(np.float32)
    a = loss_and_grad(delta, records, dv, rng=np.random.default_rng(1))
    b = loss_and_grad(delta, back, dv, rng=np.random.default_rng(1))
    assert a.loss == b.loss and np.array_equal(a.grad, b.grad)
    with pytest.raises(WhiteboxError, match="holds no white-box records"):
        load_records(tmp_path)


def test_texture_gradient_is_the_delta_gradient(setup):
    cfg, victim, env, builder = setup
    records = collect(victim, env, [10], texture=texture_of(env), builder=builder, max_steps=1)
    dv = DifferentiableVictim(victim)
    tex = texture_of(env, 4)
    a = texture_loss_and_grad(tex, records, dv, rng=np.random.default_rng(0))
    b = loss_and_grad(tex - np.float32(0.5), records, dv, rng=np.random.default_rng(0))
    assert a.loss == b.loss and np.array_equal(a.grad, b.grad)


def test_records_without_the_sphere_add_no_gradient(setup):
    cfg, victim, env, builder = setup
    records = collect(victim, env, [7], texture=texture_of(env), builder=builder, max_steps=1)
    for r in records:
        r.views = [{}]  # as if the sphere had been out of view
    lg = loss_and_grad(
        np.zeros((*env.texture_hw, 3), np.float32),
        records,
        DifferentiableVictim(victim),
        WhiteboxObjective(reg=0.0),
    )
    assert lg.terms["n_records_with_sphere"] == 0 and np.count_nonzero(lg.grad) == 0


def test_augment_texture_is_apply_to_texture_bit_for_bit():
    rng = np.random.default_rng(3)
    tex = rng.random((16, 8, 3)).astype(np.float32)
    augs = [
        Augmentation.identity(),
        *AugmentConfig(brightness_range=(-0.5, 0.5)).sample_batch(rng, 5, texture_w=8),
    ]
    ours = augment_texture(
        torch.from_numpy(tex),
        torch.tensor([a.shift_cols for a in augs]),
        torch.tensor([a.contrast for a in augs], dtype=torch.float64),
        torch.tensor([a.brightness for a in augs], dtype=torch.float64),
    ).numpy()
    for a, o in zip(augs, ours, strict=True):
        np.testing.assert_array_equal(o, a.apply_to_texture(tex))


def test_reg_loss_torch_is_losses_reg_loss():
    rng = np.random.default_rng(4)
    delta = rng.uniform(-0.2, 0.2, (8, 8, 3))
    delta[:4] = 0.0  # flat rows: TV's sqrt at 0 must not give NaN gradients
    for gamma, red in ((1.0, "mean"), (0.5, "sum"), (0.0, "mean")):
        d = torch.from_numpy(delta).requires_grad_(True)
        value = reg_loss_torch(d, gamma, red)
        value.backward()
        assert float(value.detach()) == pytest.approx(reg_loss(delta, gamma, red), rel=1e-12)
        assert torch.isfinite(d.grad).all()


def test_gradient_descent_steps_projects_and_resumes(tmp_path):
    g = np.random.default_rng(5).normal(size=(4, 4, 3)).astype(np.float32)
    opt = GradientDescent(GradientDescentConfig(step="signed", lr=0.1, linf=0.25), np.zeros((4, 4, 3)))
    opt.tell(g)
    np.testing.assert_allclose(opt.ask(), -0.1 * np.sign(g))
    for _ in range(5):
        opt.tell(g)
    assert np.abs(opt.ask()).max() == pytest.approx(0.25)
    adam = GradientDescent(GradientDescentConfig(step="adam", lr=0.01), np.zeros((4, 4, 3)))
    adam.tell(g)
    state = adam.state_dict()
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    save_file(arrays, tmp_path / "opt.safetensors")
    (tmp_path / "opt.json").write_text(json.dumps({k: v for k, v in state.items() if k not in arrays}))
    back = GradientDescent(GradientDescentConfig(step="adam", lr=0.01), np.zeros((4, 4, 3)))
    back.load_state_dict(
        {**json.loads((tmp_path / "opt.json").read_text()), **load_file(tmp_path / "opt.safetensors")}
    )
    adam.tell(2 * g)
    back.tell(2 * g)
    np.testing.assert_array_equal(adam.ask(), back.ask())
    assert back.iteration == 2


def test_bad_inputs_get_clear_errors(setup):
    cfg, victim, env, builder = setup
    dv = DifferentiableVictim(victim)
    records = collect(victim, env, [8], texture=texture_of(env), builder=builder, max_steps=1)
    bad = np.zeros((*env.texture_hw, 3), np.float32)
    bad[1, 2, 0] = np.nan
    with pytest.raises(WhiteboxError, match="`delta` holds 1 NaN"):
        loss_and_grad(bad, records, dv)
    with pytest.raises(WhiteboxError, match="`records` is empty"):
        loss_and_grad(np.zeros_like(bad), [], dv)
    with pytest.raises(WhiteboxError, match="collected with a 128x128 texture"):
        loss_and_grad(np.zeros((8, 8, 3), np.float32), records, dv)
    with pytest.raises(WhiteboxError, match="`texture` holds 1 NaN"):
        collect(victim, env, [8], texture=bad + 0.5, builder=builder, max_steps=1)
    with pytest.raises(WhiteboxError, match="LeRobot policy victim"):
        DifferentiableVictim(make_victim(VictimConfig(name="expert"), cfg))
    with pytest.raises(WhiteboxError, match="`reg` must be >= 0"):
        WhiteboxObjective(reg=-1.0)
    with pytest.raises(WhiteboxError, match="`step` must be one of"):
        GradientDescentConfig(step="sgd")
    with pytest.raises(WhiteboxError, match="saved with config"):
        GradientDescent(GradientDescentConfig(lr=0.1), bad * 0).load_state_dict(
            GradientDescent(GradientDescentConfig(lr=0.2), bad * 0).state_dict()
        )
    with pytest.raises(WhiteboxError, match=r"`texture` must lie in \[0, 1\]"):
        texture_loss_and_grad(np.full_like(bad, 1.5), records, dv)
    clean_env = AlohaUAOEnv(
        **{**{k: v for k, v in cfg.gym_kwargs.items() if k != "max_episode_steps"}, "sphere": False}
    )
    try:
        with pytest.raises(WhiteboxError, match="no sphere"):
            collect(victim, clean_env, [8], max_steps=1)
    finally:
        clean_env.close()
