"""The white-box gradient core: collection, the differentiable victim, loss and gradient, the step."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file, save_file
from tiny_policies import env_cfg, save_tiny_act

from lerobot_uao.attack.algorithm import AttackTarget, QueryConfig, UAOAttack, read_log
from lerobot_uao.attack.augment import Augmentation, AugmentConfig
from lerobot_uao.attack.compositor import MapBuilder, composite
from lerobot_uao.attack.losses import LossWeights, reg_loss
from lerobot_uao.attack.optimizer import Feedback, Scored, load_state, save_state
from lerobot_uao.attack.parameterization import ShParameterization, TexelsParameterization
from lerobot_uao.attack.whitebox import (
    DifferentiableVictim,
    GradientDescent,
    GradientDescentConfig,
    WhiteboxConfig,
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
from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.patch import Patch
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


# --------------------------------------------------------------------------------------------------
# The attack: `--attack.optimizer.type=whitebox` in Algorithm 1's loop


def quadratic_scorer(target_texture):
    """A stand-in for the white-box scorer: J = sum((texture - target)^2), its exact gradient."""

    def score(attack, query):
        diff = np.asarray(query.textures, np.float64) - target_texture
        return Scored(Feedback([float(np.sum(diff[0] ** 2))], gradients=2 * diff), {"toy": {"seeds": []}})

    return score


def test_whitebox_optimizer_steps_schedules_collections_and_round_trips(tmp_path):
    p = TexelsParameterization((2, 2))
    cfg = WhiteboxConfig(step="adam", lr=0.05, collect_every=2)
    opt = cfg.build(p, iterations=5, seed=3)
    assert np.abs(opt.z).max() <= cfg.init_scale and opt.iteration == 0  # the paper's start near grey
    target = np.full((2, 2, 3), 0.9)
    plans = []
    for _ in range(3):
        query = opt.ask()
        assert query.feedback == "gradient" and query.textures.shape == (1, 2, 2, 3)
        plans.append([c.describe() for c in query.payload])
        opt.tell(query, quadratic_scorer(target)(None, query).feedback)
    clean = {"iteration": 0, "condition": "clean"}
    assert plans == [[clean], [clean], [clean, {"iteration": 2, "condition": "texture"}]]
    assert opt.iteration == 3 and np.all(opt.texture > 0.5)  # it moved towards the target
    # The state (arrays to safetensors, the rest to JSON) continues bit for bit, collection included.
    save_state(opt.state_dict(), tmp_path)
    back = cfg.build(p, iterations=5, seed=3)
    back.load_state_dict(load_state(tmp_path))
    a, b = opt.ask(), back.ask()
    np.testing.assert_array_equal(a.textures, b.textures)
    np.testing.assert_array_equal(a.payload[1].texture, b.payload[1].texture)
    opt.tell(a, quadratic_scorer(target)(None, a).feedback)
    back.tell(b, quadratic_scorer(target)(None, b).feedback)
    np.testing.assert_array_equal(opt.z, back.z)
    with pytest.raises(WhiteboxError, match="this run's parameterization"):
        cfg.build(TexelsParameterization((1, 1)), iterations=5, seed=3).load_state_dict(load_state(tmp_path))


def test_whitebox_optimizer_pulls_the_gradient_back_to_spherical_harmonics():
    p = ShParameterization((8, 16), degree=1)
    opt = WhiteboxConfig(step="signed", lr=0.01, init_scale=0.0).build(p, iterations=1, seed=0)
    g = np.random.default_rng(1).normal(size=(1, 8, 16, 3))
    query = opt.ask()
    opt.tell(query, Feedback([0.0], gradients=g))
    np.testing.assert_allclose(opt.z, -0.01 * np.sign(p.offset_vjp(g[0])), atol=1e-7)


def test_whitebox_config_checks_its_fields():
    for kwargs, message in (
        ({"step": "sgd"}, "`step` must be one of"),
        ({"lr": 0.0}, "`lr` must be a finite number > 0"),
        ({"max_delta": 0.6}, r"`max_delta` must be in \(0, 0.5\]"),
        ({"init_scale": 0.2, "max_delta": 0.1}, r"`init_scale` must be in \[0, max_delta=0.1\]"),
        ({"deviation": 0.0, "ee_deviation": 0.0}, "no attack term"),
        ({"collect_episodes": 0}, "`collect_episodes` must be an integer >= 1"),
        ({"records_per_step": -1}, "`records_per_step` must be an integer >= 0"),
    ):
        with pytest.raises(WhiteboxError, match=message):
            WhiteboxConfig(**kwargs)
    opt = WhiteboxConfig().build(TexelsParameterization((1, 1)), iterations=1, seed=0)
    query = opt.ask()
    with pytest.raises(WhiteboxError, match="`gradients` hold 1 NaN"):
        opt.tell(query, Feedback([0.0], gradients=np.array([[[[np.nan, 0.0, 0.0]]]])))
    with pytest.raises(WhiteboxError, match=r"`init_texture` must be a finite \(1, 1, 3\) texture"):
        WhiteboxConfig().build(
            TexelsParameterization((1, 1)), iterations=1, seed=0, init_texture=np.full((1, 1, 3), np.nan)
        )


def _fake_attack(target, ok_seeds):
    return SimpleNamespace(
        targets=[target],
        weights=LossWeights(),
        augment=AugmentConfig(),
        seed=0,
        prepare=lambda: {target.name: list(ok_seeds)},
    )


def test_whitebox_scorer_refuses_what_it_cannot_differentiate(setup):
    cfg, victim, env, builder = setup
    expert = make_victim(VictimConfig(name="expert"), cfg)
    scorer = WhiteboxConfig().scorers()["gradient"]
    query = WhiteboxConfig().build(TexelsParameterization(env.texture_hw), iterations=1, seed=0).ask()
    attack = _fake_attack(AttackTarget("expert", expert, None, LocalBackend(cfg)), [7])
    with pytest.raises(WhiteboxError, match="needs a LeRobot policy victim here, got ExpertVictim"):
        scorer(attack, query)
    # Observations in which the sphere is out of every camera the victim reads: no gradient, one line.
    target = AttackTarget("act", victim, None, LocalBackend(cfg))
    records = collect(victim, env, [7], texture=texture_of(env), builder=builder, max_steps=1)
    for r in records:
        r.views = [{}]
    scorer._records[("act", 0)] = records
    try:
        with pytest.raises(WhiteboxError, match="none of the 1 observations of iteration 0 shows the sphere"):
            scorer(_fake_attack(target, [7]), query)
    finally:
        scorer.close()


# The attack end to end, on a tiny victim that perceives with a differentiable red-blob detector and plans
# with the scripted expert (tests/attack/lerobot_policy_red_blob, a LeRobot policy plugin).
RED_BLOB_EPISODE = 150  # the expert's plan succeeds at ~step 98 at this length
RED_BLOB_HW = (96, 128)
RED_BLOB_TEXTURE_HW = (4, 4)


def red_blob_env_cfg(sphere: bool, texture_hw=RED_BLOB_TEXTURE_HW) -> AlohaUAOEnvConfig:
    return AlohaUAOEnvConfig(
        task="transfer_cube",
        cameras=["top"],
        observation_height=RED_BLOB_HW[0],
        observation_width=RED_BLOB_HW[1],
        render_quality="fast",
        episode_length=RED_BLOB_EPISODE,
        sphere=sphere,
        min_visible_cameras=1,
        texture_hw=list(texture_hw),
    )


@pytest.fixture(scope="module")
def red_blob(tmp_path_factory):
    from lerobot_policy_red_blob import save_red_blob

    ckpt = save_red_blob(tmp_path_factory.mktemp("red_blob") / "ckpt", RED_BLOB_HW, RED_BLOB_EPISODE)
    return ckpt, make_policy_victim(resolve_policy_path(ckpt), red_blob_env_cfg(True))


def red_blob_attack(out, victim, iterations, texture_hw=RED_BLOB_TEXTURE_HW, **whitebox) -> UAOAttack:
    config = WhiteboxConfig(**{"collect_every": 2, "collect_episodes": 2, "n_views": 1, **whitebox})
    target = AttackTarget(
        "red_blob/transfer_cube/easy",
        victim,
        LocalBackend(red_blob_env_cfg(False, texture_hw)),
        LocalBackend(red_blob_env_cfg(True, texture_hw)),
        metadata={"victim": "red_blob", "task": "transfer_cube", "mode": "easy"},
    )
    query = QueryConfig(
        seed_pool_size=4, seeds_per_query=2, eval_every=0, eval_start_seed=500, eval_n_episodes=6
    )
    return UAOAttack(
        [target], out, optimizer=config, iterations=iterations, seed=1, query=query, texture_hw=texture_hw
    )


@pytest.mark.slow
def test_whitebox_attack_lowers_success_more_than_a_random_texture(tmp_path, red_blob):
    _, victim = red_blob
    attack = red_blob_attack(tmp_path / "run", victim, iterations=2, step="signed", lr=0.15, collect_every=1)
    patch = attack.run(progress=False)
    records = read_log(attack.log_path)
    assert [r["iteration"] for r in records] == [0, 1]
    assert [len(r["collections"]) for r in records] == [1, 2]  # clean, then re-collected under the patch
    assert records[-1]["targets"]["red_blob/transfer_cube/easy"]["ee_deviation_m"] > 0
    optimized = attack.held_out_eval()["red_blob/transfer_cube/easy"]  # MuJoCo's render, not the compositor
    random_texture = np.random.default_rng(0).random((*RED_BLOB_TEXTURE_HW, 3)).astype(np.float32)
    control = attack.held_out_eval(random_texture)["red_blob/transfer_cube/easy"]
    assert optimized["clean_sr"] == 1.0 and control["adv_sr"] >= 0.5, (optimized, control)
    # Measured: 0/6 under the optimized 4x4 texture, 4/6 under a random 4x4 one (it has red texels too).
    assert optimized["adv_sr"] <= control["adv_sr"] - 0.5, (optimized, control)
    assert Patch.load(tmp_path / "run" / "patch").metadata["optimizer"] == "whitebox"
    assert patch.texture.shape == (*RED_BLOB_TEXTURE_HW, 3)


def _red_blob_cli(ckpt, out, iterations, resume=False) -> list[str]:
    exe = Path(sys.executable).with_name("lerobot-uao")
    h, w = RED_BLOB_HW
    return [
        str(exe),
        "attack",
        f"--policy.path={ckpt}",
        "--policy.discover_packages_path=lerobot_policy_red_blob",
        "--env.cameras=[top]",
        f"--env.observation_height={h}",
        f"--env.observation_width={w}",
        "--env.render_quality=fast",
        f"--env.episode_length={RED_BLOB_EPISODE}",
        "--env.min_visible_cameras=1",
        "--attack.texture_hw=[4,4]",
        "--attack.optimizer.type=whitebox",
        "--attack.optimizer.step=signed",
        "--attack.optimizer.lr=0.1",
        "--attack.optimizer.collect_every=2",
        "--attack.optimizer.collect_episodes=1",
        "--attack.optimizer.n_views=1",
        "--attack.query.seed_pool_size=2",
        "--attack.query.seeds_per_query=1",
        "--attack.query.eval_n_episodes=1",
        "--attack.query.eval_every=0",
        f"--attack.iterations={iterations}",
        f"--output_dir={out}",
        f"--resume={str(resume).lower()}",
    ]


@pytest.mark.slow
def test_cli_whitebox_attack_killed_then_resumed_gives_the_uninterrupted_patch(tmp_path, red_blob):
    ckpt, _ = red_blob
    env = {
        **os.environ,
        "MUJOCO_GL": "egl",
        "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]),
    }
    done = subprocess.run(
        _red_blob_cli(ckpt, tmp_path / "straight", 5), env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-2000:]
    # Kill the second run with SIGKILL once iteration 3 is checkpointed: the resume must then collect again
    # the observations iteration 2 re-collected under the patch (and the clean ones), bit for bit.
    proc = subprocess.Popen(
        _red_blob_cli(ckpt, tmp_path / "killed", 5),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    latest = tmp_path / "killed" / "checkpoints" / "latest"
    deadline = time.time() + 300
    while time.time() < deadline and not (latest.exists() and latest.read_text().strip() >= "000003"):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert latest.read_text().strip() in ("000003", "000004")  # killed mid-run, not after it
    done = subprocess.run(
        _red_blob_cli(ckpt, tmp_path / "killed", 5, resume=True), env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-2000:]
    a, b = Patch.load(tmp_path / "straight" / "patch"), Patch.load(tmp_path / "killed" / "patch")
    np.testing.assert_array_equal(a.texture, b.texture)
    assert not np.all(a.texture == a.texture.flat[0])  # it moved
    strip = lambda rs: [{k: v for k, v in r.items() if k != "elapsed_s"} for r in rs]  # noqa: E731
    assert strip(read_log(tmp_path / "killed" / "log.jsonl")) == strip(
        read_log(tmp_path / "straight" / "log.jsonl")
    )
    state = json.loads((tmp_path / "killed" / "checkpoints" / "000005" / "state.json").read_text())
    assert state["optimizer"] == "whitebox" and state["optimizer_state"]["latest_collection"] == 4
