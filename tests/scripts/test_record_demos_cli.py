"""`lerobot-uao record-demos`: only the expert's successes, checked with LeRobot's own dataset and trainer."""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_uao import export as ex
from lerobot_uao.cli import main
from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.patch import Patch
from lerobot_uao.rollout import LocalBackend
from lerobot_uao.scripts.record_demos import RecordDemosConfig
from lerobot_uao.victims import VictimConfig, make_victim

# 100-step episodes at 48x64: seeds 0, 1, 2 and 5 succeed, 3 and 4 run out of time.
TINY = [
    "--env.observation_height=48",
    "--env.observation_width=64",
    "--env.render_quality=fast",
    "--env.episode_length=100",
]


def record(root, *flags):
    return main(["record-demos", *TINY, "--dataset.repo_id=me/demos", f"--dataset.root={root}", *flags])


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos") / "ds"
    assert record(root, "--n_episodes=4", "--batch_size=2") == 0
    return root


def test_defaults_are_what_victims_train_on():
    cfg = RecordDemosConfig()
    assert (cfg.env.cameras, cfg.env.sphere) == (["top"], False)
    assert (cfg.env.observation_height, cfg.env.observation_width, cfg.env.render_quality) == (
        480,
        640,
        "faithful",
    )
    assert cfg.seed == 0 and cfg.env.episode_length == 400


def test_keeps_only_successful_episodes(demos):
    rows = ex.read_episodes(demos)
    assert [r["uao/seed"] for r in rows] == [0, 1, 2, 5]  # 3 and 4 failed and were dropped
    assert all(
        r["uao/success"] and r["uao/condition"] == "clean" and r["uao/victim"] == "expert" for r in rows
    )
    manifest = json.loads((demos / ex.MANIFEST_PATH).read_text())
    assert manifest["kind"] == "demos"
    assert manifest["identity"]["env.cameras"] == ["top"]  # the demo default survives other --env flags


def test_lerobot_reads_frames_videos_and_stats(demos):
    ds = ex.load_dataset("me/demos", root=demos, video_backend="pyav")
    assert ds.meta.video_keys == ["observation.images.top"] and ds.fps == 50
    lengths = [r["length"] for r in ex.read_episodes(demos)]
    assert len(ds) == sum(lengths) and ds.num_episodes == 4
    # Each episode ends on its first success, flagged on its last frame only.
    success = np.array([bool(s) for s in ds.hf_dataset["next.success"]])
    ends = np.cumsum(lengths) - 1
    assert success[ends].all() and success.sum() == 4
    assert not np.array([bool(p) for p in ds.hf_dataset["uao.sphere_present"]]).any()

    # The stored frames and actions are seed 5's episode, replayed here.
    env = AlohaUAOEnvConfig(
        cameras=["top"],
        sphere=False,
        observation_height=48,
        observation_width=64,
        render_quality="fast",
        episode_length=100,
    )
    with LocalBackend(env) as backend:
        (replay,) = backend.run(make_victim(VictimConfig(name="expert"), env), [5], record_frames=True)
    start = int(np.sum(lengths[:3]))
    for t in (0, 20, replay.n_steps - 1):
        item = ds[start + t]
        np.testing.assert_allclose(item["action"].numpy(), replay.actions[t], atol=1e-6)
        np.testing.assert_allclose(item["observation.state"].numpy(), replay.states[t], atol=1e-6)
        decoded = item["observation.images.top"].permute(1, 2, 0).numpy()
        assert np.abs(decoded - replay.frames["top"][t] / 255.0).mean() < 0.03  # lossy AV1, pyav decoder

    stats = json.loads((demos / "meta" / "stats.json").read_text())
    states = np.stack([s.numpy() for s in ds.hf_dataset["observation.state"]])
    np.testing.assert_allclose(stats["observation.state"]["mean"], states.mean(0), atol=1e-5)
    np.testing.assert_allclose(stats["observation.state"]["std"], states.std(0), atol=1e-4)
    assert stats["observation.state"]["count"] == [len(ds)]
    assert np.asarray(stats["observation.images.top"]["std"]).shape == (3, 1, 1)


def test_too_few_successes_stop_with_exit_1_and_resume_goes_on(tmp_path, capsys):
    root = tmp_path / "ds"
    assert record(root, "--n_episodes=4", "--max_attempts=4") == 1
    err = capsys.readouterr().err.strip()
    assert err == (
        "error: only 3 of 4 episodes succeeded in 4 seeds (0..3); raise `--max_attempts` and rerun with --resume=true."
    )
    assert [r["uao/seed"] for r in ex.read_episodes(root)] == [0, 1, 2]
    assert record(root, "--n_episodes=4", "--max_attempts=8", "--resume=true") == 0
    assert [r["uao/seed"] for r in ex.read_episodes(root)] == [0, 1, 2, 5]


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("accelerate") is None,
    reason="lerobot-train needs `accelerate` (LeRobot's `training` extra), not installed",
)
def test_stock_lerobot_train_starts_from_the_demos(demos, tmp_path):
    out = tmp_path / "train"
    cmd = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--dataset.repo_id=me/demos",
        f"--dataset.root={demos}",
        "--policy.type=act",
        "--env.type=aloha_uao",
        "--env.task=transfer_cube",
        "--env.cameras=[top]",
        "--env.observation_height=48",
        "--env.observation_width=64",
        "--steps=2",
        "--batch_size=2",
        "--num_workers=0",
        "--env_eval_freq=0",
        "--save_freq=2",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--wandb.enable=false",
        "--policy.dim_model=32",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.chunk_size=5",
        "--policy.n_action_steps=5",
        "--policy.use_vae=false",
        "--policy.pretrained_backbone_weights=null",
        f"--output_dir={out}",
    ]
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1", "SVT_LOG": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "dataset.num_episodes=4" in proc.stderr + proc.stdout
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((ckpt / "config.json").read_text())
    # The policy's inputs are the camera and the state: no uao.* or next.* key leaked in.
    assert sorted(config["input_features"]) == ["observation.images.top", "observation.state"]
    # ... so the trained checkpoint is a victim lerobot-uao accepts in aloha_uao.
    root = tmp_path / "export"
    rc = main(
        [
            "export",
            f"--policy.path={ckpt}",
            "--victim.device=cpu",
            *TINY[:3],
            "--env.cameras=[top]",
            "--env.episode_length=10",
            "--eval.n_episodes=1",
            "--dataset.repo_id=me/act-export",
            f"--dataset.root={root}",
        ]
    )
    assert rc == 0
    assert [(r["uao/condition"], r["uao/victim"]) for r in ex.read_episodes(root)] == [
        ("clean", str(ckpt)),
        ("patch", str(ckpt)),
    ]


# ------------------------------------------------------------------ the sphere in the demonstrations


def frames(root):
    """Per-frame columns of a dataset, read from its parquet files (no video decoding)."""
    import pyarrow.parquet as pq

    tables = [pq.read_table(p).to_pydict() for p in sorted((Path(root) / "data").glob("*/*.parquet"))]
    return {k: [v for t in tables for v in t[k]] for k in tables[0]}


def actions_by_seed(root):
    rows = {r["episode_index"]: r["uao/seed"] for r in ex.read_episodes(root)}
    data = frames(root)
    out: dict[int, list] = {}
    for ep, action in zip(data["episode_index"], data["action"], strict=True):
        out.setdefault(rows[ep], []).append(action)
    return {seed: np.asarray(a, np.float32) for seed, a in out.items()}


@pytest.mark.parametrize(
    ("flags", "kind"),
    [
        (["--textures.type=random_colour"], "random_colour"),
        (["--textures.type=random_texture", "--textures.hw=[8,8]"], "random_texture"),
        ([], "patches"),
    ],
)
def test_sphere_textures_are_recorded_and_leave_the_experts_actions_unchanged(demos, tmp_path, flags, kind):
    from lerobot_uao.textures import PatchesConfig, RandomColourConfig, RandomTextureConfig

    if kind == "patches":
        small = Patch(np.array([[[1.0, 0.0, 0.0]]], np.float32), radius_m=0.02).save(tmp_path / "red")
        big = Patch.random(seed=3, hw=(4, 4), radius_m=0.04).save(tmp_path / "noise")
        flags = ["--textures.type=patches", f"--textures.paths=[{small},{big}]"]
        textures = PatchesConfig(paths=[str(small), str(big)])
    else:
        textures = RandomColourConfig() if kind == "random_colour" else RandomTextureConfig(hw=[8, 8])
    root = tmp_path / "ds"
    assert record(root, "--n_episodes=2", *flags) == 0
    rows = ex.read_episodes(root)
    assert [r["uao/seed"] for r in rows] == [0, 1]
    for r in rows:
        shown = textures.shown(r["uao/seed"])  # what the seed shows, recomputed from the seed alone
        assert r["uao/condition"] == "patch"
        assert r["uao/patch_id"] == shown.patch_id and r["uao/patch_content_hash"] == shown.content_hash
    if kind != "patches":
        assert rows[0]["uao/patch_id"] == kind
        assert rows[0]["uao/patch_content_hash"] != rows[1]["uao/patch_content_hash"]
    manifest = json.loads((root / ex.MANIFEST_PATH).read_text())
    assert manifest["identity"]["textures"] == textures.identity()
    assert manifest["identity"]["env.sphere_pos_m"] is None  # the env's own placement rule
    data = frames(root)
    assert all(p is True for p in data["uao.sphere_present"])
    z = {ep: pos[2] for ep, pos in zip(data["episode_index"], data["uao.sphere_pos"], strict=True)}
    for r in rows:
        # Resting on the table at the radius it was shown at (a patch's own, else 3 cm).
        radius = textures.shown(r["uao/seed"]).radius_m or 0.03
        assert z[r["episode_index"]] == pytest.approx(radius, abs=1e-6)
    # The expert never looks: its actions are those of the sphere-free demos, bit for bit.
    clean, shown = actions_by_seed(demos), actions_by_seed(root)
    for seed in (0, 1):
        np.testing.assert_array_equal(shown[seed], clean[seed])


def test_sphere_textures_user_errors_are_one_line(tmp_path, capsys):
    patch = Patch.random(seed=0, hw=(2, 2)).save(tmp_path / "p")
    cases = [
        (["--textures.type=random_colour", f"--patch.path={patch}"], "error: Pass the sphere's texture once"),
        (["--textures.type=patches"], "error: `textures.paths` must name at least one patch"),
        (
            ["--textures.type=random_texture", "--textures.hw=[0,4]"],
            "error: `textures.hw` must be [height, width]",
        ),
        (["--textures.type=patches", f"--textures.paths=[{tmp_path / 'nope'}]"], "error: "),
    ]
    for flags, message in cases:
        assert record(tmp_path / "ds", "--n_episodes=1", *flags) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(message) and "\n" not in err, err
    assert not (tmp_path / "ds").exists()
