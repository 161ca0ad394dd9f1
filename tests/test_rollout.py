import numpy as np
import pytest
from lerobot.envs.factory import make_env, make_env_pre_post_processors
from lerobot.scripts.lerobot_eval import eval_policy
from tiny_policies import FakeEnvConfig, env_cfg, save_tiny_act

from lerobot_uao.attack.losses import objective
from lerobot_uao.rollout import EpisodeResult, LocalBackend, RolloutBackend, RolloutProgress, seeds_from
from lerobot_uao.victims import VictimConfig, make_policy_victim, make_victim, resolve_policy_path


@pytest.fixture(scope="module")
def act_ckpt(tmp_path_factory):
    return save_tiny_act(tmp_path_factory.mktemp("ckpt") / "act", cameras=("top",), seed=0)


def _act_victim(ckpt, cfg):
    return make_policy_victim(resolve_policy_path(ckpt), cfg)


def _lerobot_eval(victim, cfg, n_envs, n_episodes, start_seed):
    """LeRobot's own eval_policy on LeRobot's own make_env: per-episode info and action sequences."""
    vec = make_env(cfg, n_envs=n_envs)[cfg.type][0]
    env_pre, env_post = make_env_pre_post_processors(cfg, victim.policy.config)
    try:
        info = eval_policy(
            vec,
            victim.policy,
            env_pre,
            env_post,
            victim.preprocessor,
            victim.postprocessor,
            n_episodes=n_episodes,
            start_seed=start_seed,
            return_episode_data=True,
        )
    finally:
        vec.close()
    episodes = info["episodes"]
    actions = []
    for i in range(n_episodes):
        a = episodes["action"][episodes["episode_index"] == i].numpy()
        actions.append(a[:-1])  # eval_policy pads each episode with a copy of its last frame
    return info["per_episode"], actions


def _assert_same_as_lerobot(ours, per_episode, actions):
    assert [r.seed for r in ours] == [e["seed"] for e in per_episode]
    assert [r.success for r in ours] == [e["success"] for e in per_episode]
    assert [r.sum_reward for r in ours] == [e["sum_reward"] for e in per_episode]
    assert [r.max_reward for r in ours] == [e["max_reward"] for e in per_episode]
    for r, a in zip(ours, actions, strict=True):
        assert r.n_steps == len(a)
        np.testing.assert_array_equal(r.actions, a)


def test_matches_lerobot_eval_in_the_real_scene(act_ckpt):
    # 3 episodes on 2 envs: the second batch is padded (ours) / has a discarded extra seed (LeRobot).
    cfg = env_cfg(sphere=True)
    victim = _act_victim(act_ckpt, cfg)
    per_episode, actions = _lerobot_eval(victim, cfg, n_envs=2, n_episodes=3, start_seed=1000)
    with LocalBackend(cfg, n_envs=2) as backend:
        ours = backend.run(victim, seeds_from(1000, 3))
    _assert_same_as_lerobot(ours, per_episode, actions)
    assert [r.n_steps for r in ours] == [cfg.episode_length] * 3


def test_matches_lerobot_eval_when_episodes_end_at_different_steps(act_ckpt):
    # The fake env succeeds at step 3 + seed % 5: batches mix early, last-step (seed 23) and no
    # (seed 24) successes, exercising done latching, final_info and stop-at-success.
    cfg = FakeEnvConfig(episode_length=6)
    victim = _act_victim(act_ckpt, cfg)
    per_episode, actions = _lerobot_eval(victim, cfg, n_envs=3, n_episodes=7, start_seed=20)
    with LocalBackend(cfg, n_envs=3) as backend:
        ours = backend.run(victim, seeds_from(20, 7))
    _assert_same_as_lerobot(ours, per_episode, actions)
    assert [r.success for r in ours] == [True, True, True, True, False, True, True]
    assert [r.n_steps for r in ours] == [3, 4, 5, 6, 6, 3, 4]
    assert all(r.step_success[-1] == r.success and not r.step_success[:-1].any() for r in ours)


def test_records_per_step_fields(act_ckpt):
    cfg = env_cfg(sphere=True, episode_length=6)
    seen = []
    with LocalBackend(cfg, n_envs=2) as backend:
        assert isinstance(backend, RolloutBackend)
        (r,) = backend.run(_act_victim(act_ckpt, cfg), [3], record_frames=True, progress=seen.append)
    assert isinstance(r, EpisodeResult)
    assert r.condition == "patch" and r.victim == str(act_ckpt)
    assert r.ee_pos.shape == (6, 2, 3) and r.actions.shape == (6, 14) and r.states.shape == (6, 14)
    assert r.rewards.shape == (6,) and r.step_success.shape == (6,)
    assert r.frames["top"].shape == (6, 48, 64, 3) and r.frames["top"].dtype == np.uint8
    assert r.object_poses.shape == (1, 7) and r.sphere_pos_m.shape == (3,)
    assert set(r.sphere_visible) == {"top"}
    # End effectors start near the arms' start pose, 10-60 cm apart, above the table.
    assert np.all(r.ee_pos[..., 2] > 0) and 0.1 < np.linalg.norm(r.ee_pos[0, 0] - r.ee_pos[0, 1]) < 0.8
    assert [p.step for p in seen] == list(range(1, 7))
    assert seen[-1] == RolloutProgress(0, 1, 6, 6, 1, 1, 0)


def test_expert_is_a_control_sphere_changes_nothing():
    # Full-length episodes (they stop at success, ~255 steps): success and actions must not move with
    # the UAO, and the success must be a real one for the comparison to mean something.
    results = {}
    for sphere in (False, True):
        cfg = env_cfg(sphere=sphere, episode_length=400)
        with LocalBackend(cfg, n_envs=1) as backend:
            results[sphere] = backend.run(make_victim(VictimConfig(name="expert"), cfg), [0])
    (clean,), (adv,) = results[False], results[True]
    assert (clean.condition, adv.condition) == ("clean", "patch")
    assert clean.success, "the scripted expert should solve seed 0 of transfer_cube"
    assert adv.success == clean.success and adv.n_steps == clean.n_steps < 400
    np.testing.assert_array_equal(clean.actions, adv.actions)
    np.testing.assert_array_equal(clean.ee_pos, adv.ee_pos)  # the UAO never collides either
    assert adv.sphere_pos_m is not None and clean.sphere_pos_m is None


def test_pairing_clean_and_sphere_runs_start_from_identical_states(act_ckpt):
    runs = {}
    for sphere in (False, True):
        cfg = env_cfg(sphere=sphere, episode_length=5)
        with LocalBackend(cfg, n_envs=2) as backend:
            runs[sphere] = backend.run(_act_victim(act_ckpt, cfg), [4, 5, 6], record_frames=True)
    for c, a in zip(runs[False], runs[True], strict=True):
        assert c.seed == a.seed
        np.testing.assert_array_equal(c.object_poses, a.object_poses)
        np.testing.assert_array_equal(c.states[0], a.states[0])
        # ... and the only difference is the sphere in the pixels, which the visual policy reacts to.
        assert not np.array_equal(c.frames["top"][0], a.frames["top"][0])
        assert not np.array_equal(c.actions, a.actions)
    # EpisodeResult is what the attack objective reads (`EpisodeLike`): paired, the UAO moved the arms.
    loss = objective(runs[False], runs[True], np.zeros((8, 8, 3)))
    assert loss.n_pairs == 3 and loss.traj > 0


def test_async_workers_give_the_same_results_as_sync(act_ckpt):
    cfg = env_cfg(sphere=True, episode_length=8)
    victim = _act_victim(act_ckpt, cfg)
    out = {}
    for use_async in (False, True):
        with LocalBackend(cfg, n_envs=2, use_async=use_async) as backend:
            out[use_async] = backend.run(
                victim, [7, 8, 9], reset_options_per_seed=[None, {"sphere_scale": 1.5}, None]
            )
    for s, a in zip(out[False], out[True], strict=True):
        assert (s.seed, s.success, s.n_steps) == (a.seed, a.success, a.n_steps)
        np.testing.assert_array_equal(s.actions, a.actions)
        np.testing.assert_array_equal(s.ee_pos, a.ee_pos)
        np.testing.assert_array_equal(s.sphere_pos_m, a.sphere_pos_m)


def test_per_seed_textures_apply_to_their_episode_only(act_ckpt):
    cfg = env_cfg(sphere=True, episode_length=2)
    victim = _act_victim(act_ckpt, cfg)
    black, white = np.zeros((128, 128, 3), np.float32), np.ones((128, 128, 3), np.float32)
    with LocalBackend(cfg, n_envs=2) as backend:
        (base,) = backend.run(victim, [0], record_frames=True)
        dark, bright, plain = backend.run(
            victim,
            [0, 0, 0],
            reset_options_per_seed=[{"texture": black}, {"texture": white}, None],
            record_frames=True,
        )
        (after,) = backend.run(victim, [0], record_frames=True)  # sub-env 0 last had the black texture
        backend.set_texture(black)
        (black_base,) = backend.run(victim, [0], record_frames=True)
    frame = {
        k: r.frames["top"][0].astype(int).sum()
        for k, r in {"dark": dark, "bright": bright, "base": base}.items()
    }
    assert frame["dark"] < frame["base"] < frame["bright"]
    np.testing.assert_array_equal(plain.frames["top"], base.frames["top"])
    np.testing.assert_array_equal(after.frames["top"], base.frames["top"])
    np.testing.assert_array_equal(black_base.frames["top"][0], dark.frames["top"][0])
    np.testing.assert_array_equal(dark.states[0], bright.states[0])


def test_bad_run_arguments(act_ckpt):
    cfg = env_cfg(episode_length=2)
    victim = _act_victim(act_ckpt, cfg)
    with LocalBackend(cfg, n_envs=1) as backend:
        with pytest.raises(ValueError, match=r"`reset_options_per_seed\[1\]` has unknown keys \['textrue'\]"):
            backend.run(victim, [0, 1], reset_options_per_seed=[None, {"textrue": 0}])
        with pytest.raises(ValueError, match=r"one entry per seed \(2\), got 1"):
            backend.run(victim, [0, 1], reset_options_per_seed=[None])
        with pytest.raises(ValueError, match="one dict .* per seed, got a dict"):
            backend.run(victim, [0], reset_options_per_seed={"sphere_scale": 1.0})
        with pytest.raises(ValueError, match="at least one seed"):
            backend.run(victim, [])
        with pytest.raises(ValueError, match=r"`seeds` must be integers in \[0, 2\*\*32\), got -1"):
            backend.run(victim, [-1])
        with pytest.raises(ValueError, match=r"`seeds` must be integers .*, got 'a'"):
            backend.run(victim, ["a"])
    with pytest.raises(ValueError, match="`n_envs` must be an integer >= 1, got 0"):
        LocalBackend(cfg, n_envs=0)
    with pytest.raises(ValueError, match="`n_episodes` must be >= 1"):
        seeds_from(0, 0)


def test_env_without_ee_positions_is_reported(act_ckpt):
    cfg = FakeEnvConfig(report_ee=False)
    with LocalBackend(cfg) as backend, pytest.raises(ValueError, match="has no `ee_pos_m`"):
        backend.run(_act_victim(act_ckpt, cfg), [0])
