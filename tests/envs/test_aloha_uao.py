"""The aloha_uao scene: parity with gym-aloha, the sphere, textures, seeds, Hard mode, bad input."""

import importlib.util

import mujoco
import numpy as np
import pytest

from lerobot_uao.envs.aloha_uao import PlacementError
from lerobot_uao.envs.scene import CAMERAS
from lerobot_uao.envs.tasks import START_ARM_QPOS, TASKS

HAS_DM_CONTROL = importlib.util.find_spec("dm_control") is not None
START_ACTION = np.array([0, -0.96, 1.16, 0, -0.3, 0, 1.0, 0, -0.96, 1.16, 0, -0.3, 0, 1.0])


def recorded_actions(n_steps: int) -> np.ndarray:
    """A fixed, smooth joint-space sequence that swings both arms and opens/closes the grippers."""
    t = np.arange(n_steps)[:, None]
    swing = 0.35 * np.sin(0.6 * np.arange(14)[None] + 0.08 * t)
    actions = START_ACTION + swing
    actions[:, [6, 13]] = 0.5 + 0.5 * np.cos(0.1 * t)  # grippers
    return actions


def sphere_disc(env, cam: str) -> tuple[float, float, float]:
    """Projected (u, v, radius) in pixels of the sphere in one camera."""
    m, d = env.model, env.data
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, cam)
    rel = d.cam_xmat[cid].reshape(3, 3).T @ (env.sphere_pose.pos_m - d.cam_xpos[cid])
    f = 0.5 * env.observation_height / np.tan(np.deg2rad(m.cam_fovy[cid]) / 2)
    u = env.observation_width / 2 + f * rel[0] / -rel[2]
    v = env.observation_height / 2 - f * rel[1] / -rel[2]
    return u, v, f * env.sphere_pose.radius_m / np.sqrt(max(rel @ rel - env.sphere_pose.radius_m**2, 1e-12))


@pytest.mark.skipif(not HAS_DM_CONTROL, reason="gym-aloha's dm_control env is not installable on this Python")
@pytest.mark.parametrize("task", sorted(TASKS))
def test_physics_and_pixels_match_gym_aloha(task, make_env):
    import gym_aloha  # noqa: F401
    import gymnasium as gym

    gym_id = {"transfer_cube": "gym_aloha/AlohaTransferCube-v0", "insertion": "gym_aloha/AlohaInsertion-v0"}[
        task
    ]
    # Pixels: faithful rendering without the sphere is gym-aloha's 480x640 image, pixel for pixel. Only
    # on a fresh env's first frame: dm_control itself renders one state differently twice later on.
    ref_pixels = gym.make(gym_id, obs_type="pixels_agent_pos")
    ref_obs, _ = ref_pixels.reset(seed=0)
    ref_pixels.close()
    faithful = make_env(
        task=task,
        cameras=("top",),
        observation_height=480,
        observation_width=640,
        render_quality="faithful",
        sphere=True,
        min_visible_cameras=1,
    )
    faithful.reset(seed=0)
    clean_top = faithful._renderer.render(faithful.data, sphere_cameras=())["top"]
    np.testing.assert_array_equal(clean_top, ref_obs["pixels"]["top"])
    # Physics and reward, step by step, with the sphere in the scene (visible to every camera): it must
    # not change anything. Rendering does not touch the physics, so here both sides skip the pictures:
    # ours renders 48x64, and gym-aloha's task, which draws three 480x640 images every step whatever the
    # observation size (most of this test's time otherwise), gets blank ones; its stepping, reward and
    # joint readout are its own code.
    ref = gym.make(gym_id, obs_type="pixels_agent_pos")
    ref.unwrapped._env.physics.render = lambda height, width, **_: np.zeros((height, width, 3), np.uint8)
    ours = make_env(
        task=task,
        cameras=("top",),
        observation_height=48,
        observation_width=64,
        render_quality="fast",
        sphere=True,
        min_visible_cameras=1,
    )
    for seed in (0, 11):
        ref_obs, _ = ref.reset(seed=seed)
        obs, _ = ours.reset(seed=seed)
        np.testing.assert_array_equal(obs["agent_pos"], ref_obs["agent_pos"])
        np.testing.assert_array_equal(ours.data.qpos, ref.unwrapped._env.physics.data.qpos)
        for action in recorded_actions(80):
            ref_obs, ref_reward, *_ = ref.step(action)
            obs, reward, *_ = ours.step(action)
            assert reward == ref_reward
            np.testing.assert_array_equal(ours.data.qpos, ref.unwrapped._env.physics.data.qpos)
            np.testing.assert_array_equal(ours.data.qvel, ref.unwrapped._env.physics.data.qvel)
            np.testing.assert_array_equal(obs["agent_pos"], ref_obs["agent_pos"])
    ref.close()


@pytest.mark.parametrize("task", sorted(TASKS))
def test_reset_distribution_is_gym_alohas(task, make_env):
    # gym-aloha's samplers: np.random.RandomState(seed).uniform over its ranges, in its order.
    env = make_env(task=task, cameras=("top",), sphere=False)
    env.reset(seed=5)
    rng = np.random.RandomState(5)
    if task == "transfer_cube":
        expected = [np.r_[rng.uniform([0.0, 0.4, 0.05], [0.2, 0.6, 0.05]), 1, 0, 0, 0]]
    else:
        peg = np.r_[rng.uniform([0.1, 0.4, 0.05], [0.2, 0.6, 0.05]), 1, 0, 0, 0]
        socket = np.r_[rng.uniform([-0.2, 0.4, 0.05], [-0.1, 0.6, 0.05]), 1, 0, 0, 0]
        expected = [peg, socket]
    np.testing.assert_array_equal(env.object_poses, np.stack(expected))
    np.testing.assert_array_equal(env.data.qpos[:16], START_ARM_QPOS)


def test_sphere_only_in_chosen_cameras_and_inside_its_disc(make_env):
    shown = ("top", "left_wrist")
    clean = make_env(sphere=False)
    adv = make_env(sphere=True, sphere_cameras=shown, min_visible_cameras=2)
    clean_obs, _ = clean.reset(seed=3)
    adv_obs, info = adv.reset(seed=3)
    assert info["sphere_visible"] == {"top": True, "left_wrist": True}
    for cam in CAMERAS:
        changed = np.any(clean_obs["pixels"][cam] != adv_obs["pixels"][cam], axis=-1)
        if cam not in shown:
            assert not changed.any(), f"sphere drawn in {cam}, which it is hidden from"
            continue
        assert changed.sum() >= 4, f"sphere not visible in {cam}"
        u, v, r = sphere_disc(adv, cam)
        ys, xs = np.nonzero(changed)
        dist = np.hypot(xs + 0.5 - u, ys + 0.5 - v)
        assert dist.max() <= r + 1.5, (
            f"{cam}: pixels changed {dist.max():.1f} px from the centre, disc r={r:.1f}"
        )


def test_texture_change_updates_sphere_pixels_without_rebuild(make_env):
    env = make_env(
        sphere=True, cameras=("top",), min_visible_cameras=1, observation_height=240, observation_width=320
    )
    obs_grey, _ = env.reset(seed=1)
    model_before = env.model
    tex = np.zeros((*env.texture_hw, 3), np.float32)
    tex[..., 0] = 1.0  # pure red
    env.set_texture(tex)
    assert env.model is model_before  # same compiled model: uploaded in place
    obs_red, _ = env.reset(seed=1)
    a, b = obs_grey["pixels"]["top"].astype(int), obs_red["pixels"]["top"].astype(int)
    changed = np.any(a != b, axis=-1)
    u, v, r = sphere_disc(env, "top")
    ys, xs = np.nonzero(changed)
    assert changed.sum() > 10
    assert np.hypot(xs + 0.5 - u, ys + 0.5 - v).max() <= r + 1.5
    assert (b[changed, 0] - b[changed, 1]).mean() > 50  # the sphere turned red
    np.testing.assert_array_equal(env.get_texture()[..., 0], 255)


def test_texture_north_pole_faces_up(make_env):
    # Texture row 0 is the north pole (+z): the top camera looks down on the upper hemisphere.
    env = make_env(
        sphere=True, cameras=("top",), min_visible_cameras=1, observation_height=240, observation_width=320
    )
    h, w = env.texture_hw
    top_red = np.zeros((h, w, 3), np.float32)
    top_red[: h // 2, :, 0] = 1.0
    top_red[h // 2 :, :, 2] = 1.0
    obs, _ = env.reset(seed=2, options={"texture": top_red})
    u, v, r = sphere_disc(env, "top")
    ys, xs = np.mgrid[: env.observation_height, : env.observation_width]
    disc = np.hypot(xs + 0.5 - u, ys + 0.5 - v) < 0.6 * r
    img = obs["pixels"]["top"][disc].astype(int)
    assert (img[:, 0] > img[:, 2]).mean() > 0.8


def test_same_seed_same_scene_and_pixels(make_env):
    a, b = make_env(sphere=True, mode="hard"), make_env(sphere=True, mode="hard")
    obs_a, info_a = a.reset(seed=9)
    obs_b, info_b = b.reset(seed=9)
    np.testing.assert_array_equal(info_a["sphere_pos_m"], info_b["sphere_pos_m"])
    for cam in CAMERAS:
        np.testing.assert_array_equal(obs_a["pixels"][cam], obs_b["pixels"][cam])
    for action in recorded_actions(5):
        obs_a, *_ = a.step(action)
        obs_b, *_ = b.step(action)
    for cam in CAMERAS:
        np.testing.assert_array_equal(obs_a["pixels"][cam], obs_b["pixels"][cam])
    _, info_c = a.reset(seed=10)
    assert not np.array_equal(info_a["sphere_pos_m"], info_c["sphere_pos_m"])


def test_placement_respects_constraints_over_many_seeds(make_env):
    env = make_env(sphere=True)
    for seed in range(15):
        _, info = env.reset(seed=seed)
        assert sum(info["sphere_visible"].values()) >= 2
        assert env._clear_of_scene()
        assert env.sphere_pose.pos_m[2] == pytest.approx(env.sphere_pose.radius_m)  # resting on the table


def test_sphere_never_moves_the_task_objects(make_env):
    clean, adv = make_env(sphere=False), make_env(sphere=True)
    for seed in (0, 4):
        clean.reset(seed=seed)
        adv.reset(seed=seed)
        np.testing.assert_array_equal(clean.object_poses, adv.object_poses)
        np.testing.assert_array_equal(clean.data.qpos, adv.data.qpos)


def test_hard_mode_differs_from_easy_but_not_in_physics(make_env):
    easy, hard = make_env(mode="easy", sphere=False), make_env(mode="hard", sphere=False)
    obs_e, _ = easy.reset(seed=4)
    obs_h, _ = hard.reset(seed=4)
    assert np.mean(obs_e["pixels"]["top"] != obs_h["pixels"]["top"]) > 0.2
    for action in recorded_actions(10):
        easy.step(action)
        hard.step(action)
    np.testing.assert_array_equal(easy.data.qpos, hard.data.qpos)
    # Different seeds give different Hard scenes.
    obs_h2, _ = hard.reset(seed=5)
    assert np.mean(obs_h["pixels"]["top"] != obs_h2["pixels"]["top"]) > 0.05
    # Easy after Hard is the authored scene again.
    obs_h3, _ = make_env(mode="easy", sphere=False).reset(seed=4)
    np.testing.assert_array_equal(obs_h3["pixels"]["top"], obs_e["pixels"]["top"])


def test_sphere_scale_and_orientation(make_env):
    env = make_env(
        sphere=True, cameras=("top",), min_visible_cameras=1, observation_height=240, observation_width=320
    )
    env.reset(seed=6)
    base_r = env.sphere_pose.radius_m
    _, info = env.reset(seed=6, options={"sphere_scale": 1.2, "sphere_quat_wxyz": [0.0, 1.0, 0.0, 0.0]})
    assert env.sphere_pose.radius_m == pytest.approx(1.2 * base_r)
    np.testing.assert_allclose(env.data.mocap_quat[env.ids.sphere_mocap], [0, 1, 0, 0])
    verts = env.model.mesh_vert[env._mesh_slice]
    assert np.linalg.norm(verts, axis=1).max() == pytest.approx(1.2 * base_r, rel=1e-5)


def test_fixed_placement_that_no_camera_sees_is_refused(make_env):
    env = make_env(sphere=True, sphere_pos_m=[0.0, 1.5, 0.03])  # behind the top camera's view
    with pytest.raises(PlacementError, match=r"min_visible_cameras.*top"):
        env.reset(seed=0)


def test_fixed_placement_on_the_cube_is_refused(make_env):
    env = make_env(sphere=True, cameras=("top",), min_visible_cameras=1)
    env.reset(seed=0, options=None) if False else None
    cube = TASKS["transfer_cube"].sample_object_poses(0)[0, :3]
    env.fixed_sphere_pos_m = np.array([cube[0], cube[1], 0.03])
    with pytest.raises(PlacementError, match="overlaps a task object"):
        env.reset(seed=0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"task": "cube"}, r"Task 'cube' is not known. Available: \['insertion', 'transfer_cube'\]"),
        ({"mode": "medium"}, r"Mode 'medium' is not known. Available: \['easy', 'hard'\]"),
        (
            {"cameras": ("top", "angle")},
            r"Camera 'angle' is not known. Available: \['top', 'left_wrist', 'right_wrist'\]",
        ),
        ({"cameras": ("top",), "sphere_cameras": ("left_wrist",)}, "`sphere_cameras` names 'left_wrist'"),
        ({"radius_m": -0.01}, r"`radius_m` must be in \(0, 0.1\]"),
        ({"render_quality": "ultra"}, "`render_quality` must be one of"),
        ({"min_visible_cameras": 4}, r"`min_visible_cameras` must be in \[0, 3\]"),
    ],
)
def test_bad_arguments_name_the_field(kwargs, match, make_env):
    with pytest.raises(ValueError, match=match):
        make_env(**kwargs)


def test_texture_validation(make_env):
    env = make_env(sphere=True, cameras=("top",), min_visible_cameras=1)
    with pytest.raises(ValueError, match=r"`texture` must have shape \(128, 128, 3\)"):
        env.set_texture(np.zeros((64, 64, 3)))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.set_texture(np.full((128, 128, 3), np.nan))
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\]"):
        env.set_texture(np.full((128, 128, 3), 1.5))


def test_texture_longitude_grows_counterclockwise_about_up(make_env):
    # Columns [0, W/4) are longitudes 0..90 deg (+x towards +y), [W/4, W/2) are 90..180 deg. The top
    # camera's image has world +x to the right: the first quadrant must appear right of the second.
    env = make_env(
        sphere=True,
        cameras=("top",),
        min_visible_cameras=1,
        observation_height=240,
        observation_width=320,
        sphere_pos_m=[-0.15, 0.7, 0.05],
        radius_m=0.05,
    )
    h, w = env.texture_hw
    tex = np.zeros((h, w, 3), np.float32)
    tex[:, : w // 4, 0] = 1.0  # red: 0..90 deg
    tex[:, w // 4 : w // 2, 1] = 1.0  # green: 90..180 deg
    obs, _ = env.reset(seed=0, options={"texture": tex})
    img = obs["pixels"]["top"].astype(int)
    red = (img[..., 0] - img[..., 1] > 60) & (img[..., 0] - img[..., 2] > 60)
    green = (img[..., 1] - img[..., 0] > 60) & (img[..., 1] - img[..., 2] > 60)
    assert red.sum() > 10 and green.sum() > 10
    assert np.nonzero(red)[1].mean() > np.nonzero(green)[1].mean() + 2


def test_unknown_reset_option_is_refused(make_env):
    env = make_env(sphere=True, cameras=("top",), min_visible_cameras=1)
    with pytest.raises(ValueError, match=r"Unknown reset option\(s\) \['textrue'\]"):
        env.reset(seed=0, options={"textrue": None})
    env.reset(seed=0, options={"lerobot_new_rollout": True})  # LeRobot's own flag passes


def test_placement_cameras_keep_a_seeds_placement_whichever_cameras_render_the_sphere(make_env):
    """The visibility study's control: hide the sphere from cameras without moving it."""
    everywhere = make_env(sphere=True, min_visible_cameras=2)
    top_only = make_env(
        sphere=True, sphere_cameras=("top",), placement_cameras=CAMERAS, min_visible_cameras=2
    )
    top_placed = make_env(sphere=True, sphere_cameras=("top",))  # the default: placed for top alone
    moved = 0
    for seed in range(4):
        everywhere.reset(seed=seed)
        _, info = top_only.reset(seed=seed)
        top_placed.reset(seed=seed)
        np.testing.assert_array_equal(top_only.sphere_pose.pos_m, everywhere.sphere_pose.pos_m)
        assert list(info["sphere_visible"]) == ["top"]  # reported for the cameras that render it
        moved += not np.array_equal(top_placed.sphere_pose.pos_m, everywhere.sphere_pose.pos_m)
    assert moved, "placing for the top camera alone should move the sphere for some seed"
    with pytest.raises(ValueError, match="`placement_cameras` names 'left_wrist', which is not observed"):
        make_env(sphere=True, cameras=("top",), placement_cameras=("left_wrist",))
    with pytest.raises(ValueError, match=r"min_visible_cameras.*placement counts: \['top'\]"):
        make_env(
            sphere=True, cameras=("top", "left_wrist"), placement_cameras=("top",), min_visible_cameras=2
        )


def test_env_config_checks_and_passes_placement_cameras():
    from lerobot_uao.envs import AlohaUAOEnvConfig

    cfg = AlohaUAOEnvConfig(placement_cameras=["top", "left_wrist"])
    assert cfg.gym_kwargs["placement_cameras"] == ["top", "left_wrist"]
    with pytest.raises(ValueError, match="Camera 'cam_high' is not known"):
        AlohaUAOEnvConfig(placement_cameras=["cam_high"])


def test_render_skips_change_nothing_but_the_pixels_and_the_success_frame_is_rendered(make_env):
    from lerobot_uao.envs.aloha_uao import RENDER_SKIPPED, SKIP_ALL
    from lerobot_uao.envs.expert import ScriptedExpert

    # The scripted expert succeeds part-way through its plan: a skipped run must end on a real frame.
    # (Both tasks, through the vector envs: the equality matrix in tests/test_rollout.py.)
    task = "transfer_cube"
    small = {"observation_height": 48, "observation_width": 64, "cameras": ("top", "left_wrist")}
    every, lazy = (make_env(task=task, mode="hard", sphere=True, **small) for _ in "ab")
    obs_e, info_e = every.reset(seed=2)
    obs_l, info_l = lazy.reset(seed=2)
    lazy.render_skips = 7
    assert lazy.render_count == every.render_count == 1  # resets always render
    plan = ScriptedExpert(task, episode_length=100).plan(lazy.object_poses)
    skipped = []
    for t, action in enumerate(plan):
        if t == 20:
            lazy.render_skips = 10**9  # the expert: read nothing more
        obs_e, rew_e, term_e, trunc_e, info_e = every.step(action)
        obs_l, rew_l, term_l, trunc_l, info_l = lazy.step(action)
        assert (rew_e, term_e, trunc_e) == (rew_l, term_l, trunc_l)
        np.testing.assert_array_equal(info_e["ee_pos_m"], info_l["ee_pos_m"])
        np.testing.assert_array_equal(obs_e["agent_pos"], obs_l["agent_pos"])
        assert info_e["is_success"] == info_l["is_success"] and RENDER_SKIPPED not in info_e
        if info_l.get(RENDER_SKIPPED):
            skipped.append(t)
            for cam in lazy.cameras:
                img = obs_l["pixels"][cam]
                assert img.shape == obs_e["pixels"][cam].shape and not img.any() and not img.flags.writeable
        else:
            for cam in lazy.cameras:
                np.testing.assert_array_equal(obs_l["pixels"][cam], obs_e["pixels"][cam])
        if term_e:
            break
    assert term_l and info_l["is_success"], "the scripted expert should succeed within its plan"
    assert skipped == [*range(0, 7), *range(20, t)]  # the success step t is rendered
    assert lazy.render_count == 1 + (t + 1) - len(skipped) and every.render_count == 1 + (t + 1)
    np.testing.assert_array_equal(every.data.qpos, lazy.data.qpos)
    lazy.reset(seed=2)
    assert lazy.render_skips == 0  # a new episode renders until told otherwise
    # SKIP_ALL (a caller that reads nothing) renders nothing, neither the reset nor the success.
    count = lazy.render_count
    obs, info = lazy.reset(seed=2, options={"render_skips": SKIP_ALL})
    assert info[RENDER_SKIPPED] and not obs["pixels"]["top"].any()
    for action in plan[: t + 1]:
        obs, _, term, _, info = lazy.step(action)
        assert info[RENDER_SKIPPED]
    assert term and lazy.render_count == count and lazy.render_skips == SKIP_ALL
    with pytest.raises(ValueError, match="`render_skips` must be an integer >= 0, got -1"):
        lazy.reset(seed=2, options={"render_skips": -1})
