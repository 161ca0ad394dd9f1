import numpy as np
import pytest
import torch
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


# --------------------------------------------------------------------------------------------------
# Lazy observations: same episodes as the every-step path and as LeRobot's eval_policy

TASKS = ("transfer_cube", "insertion")
MATRIX_STEPS = 12  # the chunked victims (chunks of 5) read observations 0, 5 and 10
# Each victim in two scenes that differ in every factor (task, mode, async workers, sphere); the
# victims cross the factors differently, so every pair of levels meets somewhere.
MATRIX = [
    ("act", "transfer_cube", "easy", False, True),
    ("act", "insertion", "hard", True, False),
    ("act_ensembled", "transfer_cube", "hard", False, False),
    ("act_ensembled", "insertion", "easy", True, True),
    ("pi0", "transfer_cube", "easy", True, False),
    ("pi0", "insertion", "hard", False, True),
    ("diffusion", "transfer_cube", "hard", True, True),
    ("diffusion", "insertion", "easy", False, False),
    ("expert", "transfer_cube", "easy", False, False),
    ("expert", "insertion", "hard", True, True),
]
# Observations rendered per sub-env and batch of MATRIX_STEPS steps (the reset's included).
LAZY_RENDERS = {"act": 3, "pi0": 3, "act_ensembled": 13, "diffusion": 13, "expert": 0}


@pytest.fixture(scope="module")
def paligemma_tokenizer(tmp_path_factory):
    """LeRobot's pi0 processors load the PaliGemma tokenizer by name: plant a small one, offline."""
    import huggingface_hub.constants
    from test_pi0_real import plant_paligemma_tokenizer

    from lerobot_uao.envs.tasks import get_task

    cache = tmp_path_factory.mktemp("hf_hub")
    plant_paligemma_tokenizer(cache, [get_task(t).description for t in TASKS])
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(cache))
        mp.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
        yield


def _matrix_victim(kind, cfg, act_ckpt):
    from tiny_policies import policy_victim, tiny_diffusion, tiny_pi0

    if kind == "act":
        return _act_victim(act_ckpt, cfg)
    if kind == "act_ensembled":
        overrides = ["--n_action_steps=1", "--temporal_ensemble_coeff=0.01"]
        return make_policy_victim(resolve_policy_path(act_ckpt, overrides), cfg)
    if kind == "pi0":
        return policy_victim(tiny_pi0(), cfg)
    if kind == "diffusion":
        return policy_victim(tiny_diffusion(), cfg)
    return make_victim(VictimConfig(name="expert"), cfg)


def _assert_same_episodes(ours, theirs):
    assert [(r.seed, r.success, r.n_steps) for r in ours] == [(r.seed, r.success, r.n_steps) for r in theirs]
    for a, b in zip(ours, theirs, strict=True):
        for field in (
            "actions",
            "ee_pos",
            "states",
            "rewards",
            "step_success",
            "object_poses",
            "sphere_pos_m",
        ):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        assert a.sphere_visible == b.sphere_visible


def _renders(backend):
    return np.asarray(backend.env.get_attr("render_count"))


@pytest.mark.parametrize(("kind", "task", "mode", "use_async", "sphere"), MATRIX)
def test_lazy_observations_give_the_every_step_episodes_and_lerobots(
    kind, task, mode, use_async, sphere, act_ckpt, paligemma_tokenizer
):
    cfg = env_cfg(task=task, mode=mode, sphere=sphere, episode_length=MATRIX_STEPS)
    victim = _matrix_victim(kind, cfg, act_ckpt)
    seeds = seeds_from(1000 + MATRIX.index((kind, task, mode, use_async, sphere)), 3)  # 2 batches, padded
    runs, renders = {}, {}
    for lazy in (True, False):
        torch.manual_seed(0)  # Diffusion draws its noise from torch's generator
        with LocalBackend(cfg, n_envs=2, use_async=use_async and lazy, lazy_observations=lazy) as backend:
            runs[lazy] = backend.run(victim, seeds)
            renders[lazy] = _renders(backend)
    _assert_same_episodes(runs[True], runs[False])
    np.testing.assert_array_equal(renders[False], [2 * (MATRIX_STEPS + 1)] * 2)
    np.testing.assert_array_equal(renders[True], [2 * LAZY_RENDERS[kind]] * 2)
    if kind != "expert":
        torch.manual_seed(0)
        _assert_same_as_lerobot(runs[True], *_lerobot_eval(victim, cfg, 2, 3, seeds[0]))


class ScheduledVictim:
    """The scripted expert's actions, read the way a policy with chunks of `period` reads: observation
    `t` when `t % period == 0` (it keeps those), None for the others. Its queue is the test's."""

    def __init__(self, task, period, plan_length=100):
        from lerobot_uao.victims import ExpertVictim

        self.expert, self.period, self.name = ExpertVictim(task, plan_length), period, "scheduled"
        self.strict = False  # fail if an unread step comes with its observation (the every-step path)
        self.t = 0

    def reset(self, episodes):
        self.expert.reset(episodes)
        self.t, self.read, self.unread = 0, {}, []

    def unread_observations(self):
        return (-self.t) % self.period

    def act(self, observation):
        if self.t % self.period:
            self.unread.append(self.t)
            assert observation is None or not self.strict, f"step {self.t} came with its observation"
        else:
            assert observation is not None, f"step {self.t} is a read step"
            self.read[self.t] = {c: img.copy() for c, img in observation["pixels"].items()}
        self.t += 1
        return self.expert.act(None)


# Two seeds whose expert episodes end (succeed) at different steps: the first sub-env to finish
# replays its last observation to the victim while the other one runs on.
STAGGERED = [1, 2]


def test_env_renders_exactly_what_the_victim_reads_and_never_feeds_it_a_placeholder():
    cfg = env_cfg(sphere=True, episode_length=100)
    period = 4
    runs, victims, renders = {}, {}, {}
    for lazy in (True, False):
        victims[lazy] = ScheduledVictim("transfer_cube", period)
        with LocalBackend(cfg, n_envs=2, lazy_observations=lazy) as backend:
            runs[lazy] = backend.run(victims[lazy], STAGGERED)
            renders[lazy] = _renders(backend)
    _assert_same_episodes(runs[True], runs[False])
    steps = [r.n_steps for r in runs[True]]
    assert all(r.success for r in runs[True]) and steps[0] != steps[1], steps
    # Rendered: the reset, every read step of the episode, and its last (successful) step.
    expected = [1 + len({t for t in range(1, n + 1) if t % period == 0} | {n}) for n in steps]
    np.testing.assert_array_equal(renders[True], expected)
    np.testing.assert_array_equal(renders[False], [1 + n for n in steps])
    lazy, eager = victims[True], victims[False]
    # The victim read the same observations (real frames, the finished sub-env's last one included)
    # and was handed None for every other step.
    assert sorted(lazy.read) == sorted(eager.read) == list(range(0, max(steps), period))
    for t, frames in lazy.read.items():
        for cam, img in frames.items():
            np.testing.assert_array_equal(img, eager.read[t][cam])
            assert img.reshape(2, -1).any(axis=1).all(), f"step {t}: a black (placeholder) frame was fed"
    assert lazy.unread == [t for t in range(max(steps)) if t % period]
    assert eager.unread == lazy.unread  # the every-step path hands it the observations, it ignores them


def test_a_placeholder_never_reaches_a_victim_that_reads_it():
    # Someone else tells the env to skip renders while the victim reads every observation: stopped.
    cfg = env_cfg(episode_length=10)
    victim = ScheduledVictim("transfer_cube", period=1)
    with LocalBackend(cfg, n_envs=2) as backend:

        def meddle(progress):
            if progress.step == 3:
                backend.env.set_attr("render_skips", [0, 5])

        with pytest.raises(
            RuntimeError, match=r"reads the observation of step 4.*sub-envs \[1\] did not render it"
        ):
            backend.run(victim, [0, 1], progress=meddle)


def test_recorded_frames_and_observed_episodes_render_every_step():
    from lerobot_uao.rollout import FrameRecorder

    cfg = env_cfg(sphere=True, episode_length=9)
    period = 4
    with LocalBackend(cfg, n_envs=2, lazy_observations=False) as backend:
        (eager, eager_b) = backend.run(ScheduledVictim("transfer_cube", period), [5, 6], record_frames=True)
    steps = []

    class Steps(FrameRecorder):
        def on_step(self, record):
            steps.append((record.episode, record.step, record.frames is None))
            super().on_step(record)

    with LocalBackend(cfg, n_envs=2) as backend:
        victim = ScheduledVictim("transfer_cube", period)
        (frames, _) = backend.run(victim, [5, 6], record_frames=True)
        assert victim.unread == [1, 2, 3, 5, 6, 7]  # frames are recorded, yet still not preprocessed
        np.testing.assert_array_equal(_renders(backend), [1 + 9] * 2)
        observed, plain = backend.run(victim, [5, 6], observer=Steps(episodes=[0]))
        np.testing.assert_array_equal(_renders(backend), [1 + 9 + 1 + 9, 1 + 9 + 1 + 2])  # reset, steps 4, 8
    np.testing.assert_array_equal(frames.frames["top"], eager.frames["top"])
    np.testing.assert_array_equal(observed.frames["top"], eager.frames["top"])
    assert plain.frames is None
    assert steps == [(e, t, e == 1) for t in range(9) for e in (0, 1)]  # every step of every episode
    _assert_same_episodes([observed, plain], [eager, eager_b])


def test_flag_off_and_victims_without_a_schedule_take_the_every_step_path():
    from tiny_policies import unlisted_act_victim

    cfg = env_cfg(episode_length=6)
    strict = ScheduledVictim("transfer_cube", period=3)
    strict.strict = True
    with LocalBackend(cfg, n_envs=1, lazy_observations=False) as backend:
        with pytest.raises(AssertionError, match="step 1 came with its observation"):
            backend.run(strict, [0])
        np.testing.assert_array_equal(_renders(backend), [1 + 1])  # it stopped at step 1
    with LocalBackend(cfg, n_envs=1) as backend:
        backend.run(strict, [0])  # lazy: None at every unread step
        np.testing.assert_array_equal(_renders(backend), [1 + 1])  # reset, step 3
        unlisted = unlisted_act_victim(cfg)
        backend.run(unlisted, [0])  # a chunked policy of a type without a schedule
        np.testing.assert_array_equal(_renders(backend), [2 + 7])


def test_a_backend_written_to_the_protocol_serves_evaluation_and_export(tmp_path):
    from lerobot_uao.evaluate import run_evaluation, study_grid
    from lerobot_uao.export import ExportWriter, dataset_features, export_rollouts, read_episodes

    class Minimal:
        """Only what RolloutBackend declares, delegating to a LocalBackend it hides."""

        def __init__(self, env_cfg, n_envs=1, use_async=False):
            self._inner = LocalBackend(env_cfg, n_envs)
            self.n_envs, self.condition = self._inner.n_envs, self._inner.condition

        def run(self, victim, seeds, reset_options_per_seed=None, record_frames=False, condition=None,
                progress=None, observer=None):  # fmt: skip
            return self._inner.run(
                victim, seeds, reset_options_per_seed, record_frames, condition, progress, observer
            )

        def set_texture(self, texture):
            self._inner.set_texture(texture)

        def close(self):
            self._inner.close()

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.close()

    assert isinstance(Minimal(env_cfg()), RolloutBackend)
    cfg = env_cfg(episode_length=5)
    victim = make_victim(VictimConfig(name="expert"), cfg)
    grid = study_grid(["transfer_cube"], ["easy"], ["clean", "random"], cameras=cfg.cameras)
    results = run_evaluation(cfg, victim, grid, [0, 1], n_videos=1, output_dir=tmp_path, make_backend=Minimal)
    assert [v.seed for v in results.rows[0].videos] == [0]
    writer = ExportWriter.open("me/minimal", tmp_path / "ds", dataset_features(cfg), cfg.fps, "export", {})
    meta = {"uao/task": "transfer_cube", "uao/mode": "easy", "uao/victim": "expert"}
    with writer, Minimal(cfg) as clean, Minimal(env_cfg(episode_length=5, sphere=True)) as adv:
        export_rollouts(writer, victim, {"clean": clean, "patch": adv}, [0], "t", lambda c: meta)
        assert [r["uao/condition"] for r in read_episodes(writer.root)] == ["clean", "patch"]
        assert not list(writer.work.glob("frames-*"))  # the streamed frames went with the commit
