"""`lerobot_uao.evaluate`: the study grid, paired rollouts, metrics.json, report, videos, lerobot-eval parity."""

import json
import math

import av
import numpy as np
import pytest
from lerobot.envs.factory import make_env, make_env_pre_post_processors
from lerobot.scripts.lerobot_eval import eval_policy
from tiny_policies import H, W, env_cfg, save_tiny_act

from lerobot_uao.evaluate import (
    METRICS_FORMAT,
    VISIBILITY_PRESETS,
    EpisodeRecord,
    EvalCondition,
    RowResult,
    run_evaluation,
    side_by_side_frames,
    study_grid,
    visibility_cameras,
    write_metrics_json,
    write_report,
)
from lerobot_uao.hub import read_metrics
from lerobot_uao.metrics import bootstrap_interval, paired_delta_sr_interval, wilson_interval
from lerobot_uao.patch import Patch
from lerobot_uao.rollout import LocalBackend, seeds_from
from lerobot_uao.victims import VictimConfig, make_policy_victim, make_victim, resolve_policy_path

# The scripted expert solves transfer_cube in ~67 steps with a 100-step plan (3 of these 4 seeds).
EXPERT_STEPS = 70
ROW_KEYS = {
    "task", "mode", "victim", "condition", "visibility", "sphere_cameras", "radius_m", "n_episodes",
    "clean_sr", "clean_sr_ci", "adv_sr", "adv_sr_ci", "delta_sr", "delta_sr_ci", "td", "td_ci",
    "n_td_dropped", "clean_wall_s", "adv_wall_s", "per_episode", "videos",
}  # fmt: skip
EPISODE_KEYS = {
    "seed",
    "clean_success",
    "adv_success",
    "td",
    "n_steps_clean",
    "n_steps_adv",
    "sphere_visible",
}


@pytest.fixture(scope="module")
def act_ckpt(tmp_path_factory):
    return save_tiny_act(tmp_path_factory.mktemp("ckpt") / "act", cameras=("top",), seed=0)


@pytest.fixture(scope="module")
def patch_dir(tmp_path_factory):
    return Patch.random(seed=5, hw=(32, 32), radius_m=0.04).save(tmp_path_factory.mktemp("patch") / "uao")


def _expert(cfg):
    return make_victim(VictimConfig(name="expert", expert_plan_length=100), cfg)


# --------------------------------------------------------------------------------------------------
# The grid


def test_study_grid_crosses_conditions_visibility_and_radii(patch_dir):
    patch = Patch.load(patch_dir)
    grid = study_grid(
        ["transfer_cube", "insertion"],
        ["easy", "hard"],
        ["clean", "random", "patch"],
        cameras=["top", "left_wrist", "right_wrist"],
        visibility=["all", "two", "one", "top", "wrists"],
        radii_m=[0.02, 0.05],
        patch=patch,
        patch_dir=patch_dir,
        random_seed=7,
    )
    assert len(grid.conditions) == 2 * 5 * 2  # clean is the reference, not a condition
    assert grid.n_rows() == 2 * 2 * 20
    assert grid.visibilities == ["all", "two", "one", "top", "wrists"] and grid.radii_m == [0.02, 0.05]
    first = grid.conditions[0]
    assert (first.name, first.visibility, first.sphere_cameras, first.radius_m) == (
        "random", "all", ("top", "left_wrist", "right_wrist"), 0.02
    )  # fmt: skip
    # The random texture has the patch's size and is Patch.random(seed=random_seed).
    np.testing.assert_array_equal(first.texture, Patch.random(seed=7, hw=(32, 32)).texture)
    patch_conds = [c for c in grid.conditions if c.name == "patch"]
    assert all(np.array_equal(c.texture, patch.texture) for c in patch_conds)
    assert {c.sphere_cameras for c in patch_conds} == {
        ("top", "left_wrist", "right_wrist"), ("top", "left_wrist"), ("left_wrist",), ("top",),
        ("left_wrist", "right_wrist"),
    }  # fmt: skip
    # Default radius: the patch's (0.04 here), else 0.03.
    assert {
        c.radius_m
        for c in study_grid(
            ["transfer_cube"], ["easy"], ["patch"], patch=patch, patch_dir=patch_dir
        ).conditions
    } == {0.04}
    assert study_grid(["transfer_cube"], ["easy"], ["random"]).conditions[0].radius_m == 0.03
    assert study_grid(["transfer_cube"], ["easy"], ["clean"]).conditions == ()
    assert set(VISIBILITY_PRESETS) == {"all", "two", "one", "top", "wrists"}
    assert visibility_cameras("all", ["top"]) == ("top",)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"conditions": ["clean", "adversarial"]}, r"`conditions` names 'adversarial', which is not known\. Available: \['clean', 'random', 'patch'\]"),
        ({"conditions": ["patch"]}, r"`conditions` includes 'patch' but no patch is given"),
        ({"visibility": ["left"]}, r"`visibility` preset 'left' is not known\. Available: \['all', 'two', 'one', 'top', 'wrists'\]"),
        ({"visibility": ["wrists"], "cameras": ["top"]}, r"preset 'wrists' shows the sphere to \['left_wrist', 'right_wrist'\].*`--env.cameras`"),
        ({"radii_m": [0.0]}, r"`radii_m` values must be in \(0, 0.1\] m, got 0.0"),
        ({"radii_m": [0.5]}, r"`radii_m` values must be in \(0, 0.1\] m, got 0.5"),
        ({"radii_m": []}, r"`radii_m` must not be empty"),
        ({"modes": ["medium"]}, r"`modes` names 'medium', which is not known"),
        ({"visibility": ["top", "top"]}, r"`visibility` lists an entry twice"),
    ],
)  # fmt: skip
def test_study_grid_rejects_bad_input(kwargs, match):
    args = {"tasks": ["transfer_cube"], "modes": ["easy"], "conditions": ["random"], **kwargs}
    with pytest.raises(ValueError, match=match):
        study_grid(**args)


def test_eval_condition_validates():
    with pytest.raises(ValueError, match="clean` condition has no sphere"):
        EvalCondition("clean", radius_m=0.03)
    with pytest.raises(ValueError, match="needs a `texture`"):
        EvalCondition("random", None, ("top",), 0.03)
    with pytest.raises(ValueError, match="at least one camera"):
        EvalCondition("random", np.zeros((4, 4, 3)), (), 0.03)
    with pytest.raises(ValueError, match="Camera 'side' is not known"):
        EvalCondition("random", np.zeros((4, 4, 3)), ("side",), 0.03)


def test_side_by_side_frames_hold_the_shorter_episode():
    clean = {"top": np.stack([np.full((40, 30, 3), 7 * t, np.uint8) for t in range(3)])}
    adv = {"top": np.stack([np.full((40, 30, 3), 50 * t, np.uint8) for t in range(5)])}
    frames = side_by_side_frames(clean, adv, ("a", "b"))
    assert len(frames) == 5 and frames[0].shape == (40, 60, 3)
    np.testing.assert_array_equal(frames[4][20:, 30:], adv["top"][4][20:])  # below the label
    np.testing.assert_array_equal(frames[4][20:, :30], clean["top"][2][20:])  # last clean frame held
    assert not np.array_equal(frames[0][:12, :30], clean["top"][0][:12])  # the label
    with pytest.raises(ValueError, match="same cameras"):
        side_by_side_frames(clean, {"left_wrist": adv["top"]})


def test_row_intervals_on_a_row_with_a_real_difference():
    """The intervals where the sphere changes outcomes (the expert's rows cannot show it: its clean and
    sphere runs are identical, so any interval of ΔSR is (0, 0)). Ten seeds: clean 9/10, sphere 3/10,
    seed 9 failing in both; TDs defined on nine seeds."""
    clean = [True] * 9 + [False]
    adv = [True] * 3 + [False] * 7
    tds = [0.1, 0.2, 0.05, 0.4, 0.3, 0.25, 0.15, 0.35, 0.5, math.nan]
    records = [
        EpisodeRecord(1000 + i, c, a, td, 100, 120) for i, (c, a, td) in enumerate(zip(clean, adv, tds, strict=True))
    ]
    cond = EvalCondition("patch", np.full((1, 1, 3), 0.9), ("top",), 0.03, visibility="all")
    row = RowResult("transfer_cube", "easy", cond, "v", records)
    # Wilson 95 %, checked against the closed form with scipy's normal quantile (1.959964).
    assert row.clean_sr == 0.9 and row.clean_sr_ci == pytest.approx((0.5958500, 0.9821238), abs=1e-7)
    assert row.adv_sr == 0.3 and row.adv_sr_ci == pytest.approx((0.1077913, 0.6032219), abs=1e-7)
    # ΔSR: the paired bootstrap (seed 0). Resampling clean and sphere runs independently gives [0.2, 0.9]:
    # pairing by seed (seed 9 fails in both) is what tightens the lower end.
    assert row.delta_sr == pytest.approx(0.6) and row.delta_sr_ci == pytest.approx((0.3, 0.9))
    assert row.delta_sr_ci == paired_delta_sr_interval(clean, adv, seed=0)
    # TD: mean and bootstrap over the nine defined values; the undefined one is counted, not averaged.
    assert row.n_td_dropped == 1 and row.td == pytest.approx(0.2555556, abs=1e-7)
    assert row.td_ci == pytest.approx((0.1666667, 0.3444444), abs=1e-7)
    assert row.td_ci == bootstrap_interval(tds[:9], seed=0)
    assert row.aggregates()["delta_sr_ci"] == [row.delta_sr_ci[0], row.delta_sr_ci[1]]


# --------------------------------------------------------------------------------------------------
# End to end


def test_expert_control_metrics_report_and_videos(tmp_path, patch_dir):
    """The non-visual expert: sphere SR == clean SR, TD == 0; numbers equal a direct LocalBackend run."""
    cfg = env_cfg(episode_length=EXPERT_STEPS)
    patch = Patch.load(patch_dir)
    grid = study_grid(
        ["transfer_cube"],
        ["easy"],
        ["clean", "random", "patch"],
        cameras=cfg.cameras,
        patch=patch,
        patch_dir=patch_dir,
    )
    seeds = seeds_from(0, 4)
    results = run_evaluation(cfg, _expert(cfg), grid, seeds, n_envs=2, n_videos=2, output_dir=tmp_path)
    with LocalBackend(cfg, n_envs=2) as backend:
        direct = backend.run(_expert(cfg), seeds)
    direct_success = [r.success for r in direct]
    assert sum(direct_success) == 3  # a control with successes and a failure

    assert [r.condition.name for r in results.rows] == ["random", "patch"]
    for row in results.rows:
        assert [e.clean_success for e in row.episodes] == direct_success
        assert [e.adv_success for e in row.episodes] == direct_success  # the sphere changes nothing
        assert [e.n_steps_clean for e in row.episodes] == [r.n_steps for r in direct]
        assert row.clean_sr == row.adv_sr == 0.75 and row.delta_sr == 0.0 and row.delta_sr_ci == (0.0, 0.0)
        assert row.td == 0.0 and row.n_td_dropped == 0
        assert row.clean_sr_ci == wilson_interval(3, 4)
        assert all(set(e.sphere_visible) == {"top"} for e in row.episodes)
        assert row.condition.radius_m == 0.04  # the patch's radius, also for the random control

    path = write_metrics_json(
        results,
        tmp_path / "metrics.json",
        patch={"path": str(patch_dir), "content_hash": patch.content_hash, "revision": None},
    )
    data = json.loads(path.read_text())
    assert data["format"] == METRICS_FORMAT and data["version"] == "1"
    assert {
        "created",
        "policy",
        "patch",
        "seeds",
        "rows",
        "averages",
        "env",
        "eval",
        "random_texture",
    } <= set(data)
    assert data["seeds"] == seeds and data["patch"]["content_hash"] == patch.content_hash
    assert data["random_texture"]["content_hash"] == Patch(grid.conditions[0].texture).content_hash
    for row in data["rows"]:
        assert set(row) == ROW_KEYS
        assert row["clean_sr"] == row["adv_sr"] == 0.75 and row["n_episodes"] == 4
        assert row["sphere_cameras"] == ["top"] and row["visibility"] == "all" and row["radius_m"] == 0.04
        assert [set(e) for e in row["per_episode"]] == [EPISODE_KEYS] * 4
        assert [e["clean_success"] for e in row["per_episode"]] == direct_success
    assert [a["condition"] for a in data["averages"]] == ["random", "patch"]
    assert data["averages"][0]["clean_sr"] == 0.75 and data["averages"][0]["n_rows"] == 1
    # A patch repo accepts it as its metrics.json.
    assert [r["adv_sr"] for r in read_metrics(path)] == [0.75, 0.75]

    md, page = write_report(results, tmp_path, {"job_name": "t", "random_seed": 0})
    text, html = md.read_text(), page.read_text()
    header = "| Task | Mode | Clean SR (%) | Adv. SR (%) | ΔSR (pp) | TD |"
    assert text.count(header) == 2
    assert (
        "| transfer_cube | easy | 75.0 [30.1, 95.4] | 75.0 [30.1, 95.4] | +0.0 [0.0, 0.0] | 0.000 [0.000, 0.000] |"
        in text
    )
    assert "| **Average** |  | 75.0 | 75.0 | +0.0 | 0.000 |" in text
    assert "<th>Adv. SR (%)</th>" in html and "<td>75.0 [30.1, 95.4]</td>" in html
    assert html.count("data:image/png;base64,") == 2 and "<strong>Average</strong>" in html
    assert (tmp_path / "plots" / "sr.png").stat().st_size > 0 and (tmp_path / "plots" / "td.png").is_file()
    assert not (tmp_path / "plots" / "visibility.png").exists()  # not swept

    for row in results.rows:
        assert [v.seed for v in row.videos] == seeds[:2] and all(v.reproduced for v in row.videos)
        for v, ep in zip(row.videos, row.episodes, strict=False):
            assert v.path in text
            with av.open(str(tmp_path / v.path)) as container:
                frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
            assert len(frames) == max(ep.n_steps_clean, ep.n_steps_adv)
            assert frames[0].shape == (H, 2 * W, 3)  # clean | adversarial, one camera


def test_visibility_and_radius_axes_give_one_row_per_setting(tmp_path):
    cfg = env_cfg(cameras=["top", "left_wrist"], episode_length=20)
    grid = study_grid(
        ["transfer_cube"],
        ["easy"],
        ["random"],
        cameras=cfg.cameras,
        visibility=["top", "one", "two"],
        radii_m=[0.02, 0.04],
    )
    results = run_evaluation(cfg, _expert(cfg), grid, [0, 1], n_envs=2)
    settings = [
        (r.condition.visibility, r.condition.sphere_cameras, r.condition.radius_m) for r in results.rows
    ]
    assert settings == [
        ("top", ("top",), 0.02), ("top", ("top",), 0.04),
        ("one", ("left_wrist",), 0.02), ("one", ("left_wrist",), 0.04),
        ("two", ("top", "left_wrist"), 0.02), ("two", ("top", "left_wrist"), 0.04),
    ]  # fmt: skip
    for row in results.rows:
        # The sphere is rendered for the preset's cameras only, and placed where they see it.
        assert all(set(e.sphere_visible) == set(row.condition.sphere_cameras) for e in row.episodes)
        assert all(any(e.sphere_visible.values()) for e in row.episodes)
    data = json.loads(write_metrics_json(results, tmp_path / "metrics.json").read_text())
    assert [(r["visibility"], r["radius_m"]) for r in data["rows"]] == [(v, r) for v, _, r in settings]
    assert len(data["averages"]) == 6
    md, _ = write_report(results, tmp_path)
    assert (tmp_path / "plots" / "visibility.png").is_file() and (tmp_path / "plots" / "radius.png").is_file()
    assert md.read_text().count("| **Average** |") == 6


def test_clean_only_rows():
    cfg = env_cfg(episode_length=20)
    results = run_evaluation(
        cfg, _expert(cfg), study_grid(["transfer_cube"], ["easy", "hard"], ["clean"]), [3, 4]
    )
    assert [(r.mode, r.condition.name, r.adv_sr, r.td) for r in results.rows] == [
        ("easy", "clean", None, None), ("hard", "clean", None, None)
    ]  # fmt: skip
    row = results.rows[0].to_json()
    assert row["adv_sr"] is None and row["per_episode"][0]["adv_success"] is None


def _lerobot_eval_policy(victim, cfg, n_envs, seeds):
    """LeRobot's own eval_policy on LeRobot's own make_env."""
    vec = make_env(cfg, n_envs=n_envs)[cfg.type][0]
    env_pre, env_post = make_env_pre_post_processors(cfg, victim.policy.config)
    try:
        info = eval_policy(
            vec, victim.policy, env_pre, env_post, victim.preprocessor, victim.postprocessor,
            n_episodes=len(seeds), start_seed=seeds[0], return_episode_data=True,
        )  # fmt: skip
    finally:
        vec.close()
    episodes = info["episodes"]
    actions = [episodes["action"][episodes["episode_index"] == i].numpy()[:-1] for i in range(len(seeds))]
    return info["per_episode"], actions


def test_tiny_act_matches_lerobot_eval_clean_and_patch(act_ckpt, patch_dir):
    """SR, per-episode success and every action equal LeRobot's eval_policy, clean and with the patch."""
    cfg = env_cfg(episode_length=20)
    victim = make_policy_victim(resolve_policy_path(act_ckpt), cfg)
    patch = Patch.load(patch_dir)
    grid = study_grid(
        ["transfer_cube"], ["easy"], ["patch"], cameras=cfg.cameras, patch=patch, patch_dir=patch_dir
    )
    seeds = seeds_from(1000, 3)  # 3 episodes on 2 envs: a short, padded last batch
    results = run_evaluation(cfg, victim, grid, seeds, n_envs=2, keep_episodes=True)
    (row,) = results.rows

    clean_info, clean_actions = _lerobot_eval_policy(victim, cfg, 2, seeds)
    adv_cfg = env_cfg(episode_length=20, sphere=True, patch_path=str(patch_dir))  # the patch's radius
    adv_info, adv_actions = _lerobot_eval_policy(victim, adv_cfg, 2, seeds)

    assert [e["seed"] for e in clean_info] == seeds
    assert [e.clean_success for e in row.episodes] == [e["success"] for e in clean_info]
    assert [e.adv_success for e in row.episodes] == [e["success"] for e in adv_info]
    assert row.clean_sr == np.mean([e["success"] for e in clean_info])
    assert row.adv_sr == np.mean([e["success"] for e in adv_info])
    for ours, theirs in ((row.clean_episodes, clean_actions), (row.adv_episodes, adv_actions)):
        for r, a in zip(ours, theirs, strict=True):
            np.testing.assert_array_equal(r.actions, a)
    # The patch changes what ACT sees, hence what it does: a real TD, paired by seed.
    assert not np.array_equal(row.clean_episodes[0].actions, row.adv_episodes[0].actions)
    assert row.td is not None and row.td > 0 and all(math.isfinite(e.td) for e in row.episodes)


def test_bad_run_arguments():
    cfg = env_cfg()
    grid = study_grid(["transfer_cube"], ["easy"], ["random"])
    victim = _expert(cfg)
    with pytest.raises(ValueError, match="`seeds` must hold at least one seed"):
        run_evaluation(cfg, victim, grid, [])
    with pytest.raises(ValueError, match="`n_videos` > 0 needs an `output_dir`"):
        run_evaluation(cfg, victim, grid, [0], n_videos=1)
    with pytest.raises(ValueError, match=r"`victims` has no victim for tasks \['transfer_cube'\]"):
        run_evaluation(cfg, {"insertion": victim}, grid, [0])


def test_videos_come_from_the_scored_runs_and_lazy_observations_change_no_record(act_ckpt, tmp_path):
    cfg = env_cfg(episode_length=8)
    victim = make_policy_victim(resolve_policy_path(act_ckpt), cfg)
    grid = study_grid(["transfer_cube"], ["easy"], ["clean", "random"], cameras=cfg.cameras)
    simulated, rows = [], {}

    def counting(lazy):
        def make(env, n_envs, use_async):
            backend = LocalBackend(env, n_envs, use_async, lazy_observations=lazy)
            run = backend.run
            backend.run = lambda victim, seeds, *a, **k: (
                simulated.append(len(seeds)) or run(victim, seeds, *a, **k)
            )
            return backend

        return make

    for lazy in (True, False):
        simulated.clear()
        out = tmp_path / f"lazy_{lazy}"
        results = run_evaluation(
            cfg, victim, grid, [0, 1, 2], n_envs=2, n_videos=2, output_dir=out, make_backend=counting(lazy)
        )
        assert simulated == [3, 3]  # clean, random: each episode once, the videos' included
        (row,) = results.rows
        assert [(v.seed, v.reproduced) for v in row.videos] == [(0, True), (1, True)]
        assert all((out / v.path).stat().st_size > 0 for v in row.videos)
        rows[lazy] = {k: v for k, v in row.to_json().items() if not k.endswith("wall_s")}
    assert rows[True] == rows[False]
