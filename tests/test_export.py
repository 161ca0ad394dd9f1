"""`lerobot_uao.export`: the dataset format, LeRobot's loader on it, and the all-or-nothing commits."""

import dataclasses
import errno
import json
import math
import shutil

import numpy as np
import pytest

from lerobot_uao import export as ex
from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.envs.tasks import get_task
from lerobot_uao.rollout import LocalBackend, seeds_from
from lerobot_uao.victims import VictimConfig, make_victim

TINY = {"observation_height": 48, "observation_width": 64, "render_quality": "fast"}
TASK = get_task("transfer_cube").description
CONST = {
    "uao/task": "transfer_cube",
    "uao/mode": "easy",
    "uao/victim": "expert",
    "uao/patch_id": "",
    "uao/patch_content_hash": "",
    "uao/patch_revision": "",
}


def _envs(cameras=("top", "left_wrist"), episode_length=30):
    kw = {**TINY, "cameras": list(cameras), "episode_length": episode_length}
    return AlohaUAOEnvConfig(**kw, sphere=False), AlohaUAOEnvConfig(**kw, sphere=True)


@pytest.fixture(scope="module")
def rollouts():
    """Clean and adversarial expert episodes of seeds 1000, 1001 (30 steps, two cameras), with frames."""
    clean, adv = _envs()
    victim = make_victim(VictimConfig(name="expert", expert_plan_length=100), clean)
    with LocalBackend(clean) as bc, LocalBackend(adv) as ba:
        return {
            "clean": bc.run(victim, seeds_from(1000, 2), record_frames=True, condition="clean"),
            "patch": ba.run(victim, seeds_from(1000, 2), record_frames=True, condition="patch"),
        }


def _records(rollouts, seed_index):
    out = []
    for c in ex.CONDITIONS:
        r = rollouts[c][seed_index]
        row = {**CONST, "uao/condition": c, "uao/seed": r.seed, "uao/success": r.success, "uao/td": 0.5}
        out.append(
            ex.EpisodeRecord(r, {**row, "uao/sum_reward": r.sum_reward, "uao/max_reward": r.max_reward})
        )
    return out


def _open(root, resume=False, overwrite=False, identity=None, env=None):
    return ex.ExportWriter.open(
        "me/test",
        root,
        ex.dataset_features(env or _envs()[0]),
        50,
        "export",
        identity or {"seed": 1000},
        resume=resume,
        overwrite=overwrite,
    )


def test_features_keep_attack_keys_out_of_policy_inputs():
    from lerobot.utils.feature_utils import dataset_to_policy_features

    clean, _ = _envs()
    features = ex.dataset_features(clean)
    assert features["observation.images.top"]["shape"] == (48, 64, 3)
    assert features["uao.sphere_visible"] == {"dtype": "bool", "shape": (2,), "names": ["top", "left_wrist"]}
    # lerobot-train feeds every observation.* key to the policy: only images and state may be there.
    policy_inputs = dataset_to_policy_features(features)
    assert sorted(policy_inputs) == [
        "action",
        "observation.images.left_wrist",
        "observation.images.top",
        "observation.state",
    ]
    pixels_only = AlohaUAOEnvConfig(**TINY, cameras=["top"], obs_type="pixels")
    assert "observation.state" not in ex.dataset_features(pixels_only)


def test_episode_frames_match_the_rollout(rollouts):
    clean, adv = rollouts["clean"][0], rollouts["patch"][0]
    features = ex.dataset_features(_envs()[0])
    frames = list(ex.episode_frames(adv, features, TASK))
    assert len(frames) == adv.n_steps == 30
    f = frames[3]
    np.testing.assert_array_equal(f["observation.images.left_wrist"], adv.frames["left_wrist"][3])
    np.testing.assert_array_equal(f["action"], adv.actions[3].astype(np.float32))
    np.testing.assert_array_equal(f["next.ee_pos"], adv.ee_pos[3].reshape(6).astype(np.float32))
    assert [bool(fr["next.done"][0]) for fr in frames] == [False] * 29 + [True]
    assert f["uao.sphere_present"].tolist() == [True]
    np.testing.assert_allclose(f["uao.sphere_pos"], adv.sphere_pos_m, atol=1e-6)
    assert f["uao.sphere_visible"].tolist() == [adv.sphere_visible["top"], adv.sphere_visible["left_wrist"]]
    # Without the sphere: zeros and the flag, never NaN (NaN would poison meta/stats.json).
    g = next(ex.episode_frames(clean, features, TASK))
    assert g["uao.sphere_present"].tolist() == [False] and not g["uao.sphere_pos"].any()
    with pytest.raises(ValueError, match="record_frames=True"):
        next(ex.episode_frames(dataclasses.replace(clean, frames=None), features, TASK))


def test_commits_load_with_lerobot_and_filter_by_condition(tmp_path, rollouts):
    root = tmp_path / "ds"
    with _open(root) as writer:
        assert writer.append(_records(rollouts, 0), TASK) == [0, 1]
        assert writer.append(_records(rollouts, 1), TASK) == [2, 3]
        assert writer.total_episodes == 4
    # The work directory (lock, staging) is gone once the writer is closed.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]

    ds = ex.load_dataset("me/test", root=root)
    assert ds.num_episodes == 4 and len(ds) == 4 * 30
    item = ds[30 + 7]  # episode 1 (adversarial, seed 1000), frame 7
    assert item["observation.images.top"].shape == (3, 48, 64)
    assert item["task"] == TASK
    np.testing.assert_allclose(item["action"].numpy(), rollouts["patch"][0].actions[7], atol=1e-6)
    assert bool(item["uao.sphere_present"]) and not bool(ds[7]["uao.sphere_present"])
    # Video frames decode (pyav here unless torchcodec loads) close to what the victim saw.
    seen = rollouts["patch"][0].frames["top"][7].astype(np.float32) / 255
    decoded = item["observation.images.top"].permute(1, 2, 0).numpy()
    assert np.abs(decoded - seen).mean() < 0.03

    rows = ex.read_episodes(root)
    assert [(r["uao/seed"], r["uao/condition"]) for r in rows] == [
        (1000, "clean"),
        (1000, "patch"),
        (1001, "clean"),
        (1001, "patch"),
    ]
    assert rows[1]["uao/td"] == 0.5 and rows[0]["uao/patch_id"] == ""
    # The uao/ columns are LeRobot episode metadata: its own episode_filter selects by them.
    adv = ex.load_dataset("me/test", root=root, episode_filter=lambda ep: ep["uao/condition"] == "patch")
    assert adv.episodes == [1, 3] and len(adv) == 60

    # LeRobot's stats are the dataset's: actions over every frame, images per channel in [0, 1].
    stats = json.loads((root / "meta" / "stats.json").read_text())
    actions = np.stack([ds.hf_dataset[i]["action"].numpy() for i in range(len(ds))])
    np.testing.assert_allclose(stats["action"]["mean"], actions.mean(0), atol=1e-5)
    assert stats["action"]["count"] == [120]
    img = np.asarray(stats["observation.images.top"]["mean"])
    assert img.shape == (3, 1, 1) and (img >= 0).all() and (img <= 1).all()
    manifest = json.loads((root / ex.MANIFEST_PATH).read_text())
    assert manifest["format"] == ex.FORMAT_NAME and manifest["kind"] == "export"


def test_every_intermediate_state_of_a_commit_is_a_valid_dataset(tmp_path, rollouts):
    root = tmp_path / "ds"
    with _open(root) as writer:
        writer.append(_records(rollouts, 0), TASK)
        staging = tmp_path / "staging-test"
        staging.mkdir()
        moves = writer._stage(_records(rollouts, 1), TASK, staging)
    assert moves[-1] == "meta/info.json" and moves[0].startswith("videos/")
    # Stop the commit after each of its moves (as a kill would): LeRobot loads 2 or, at the end, 4 episodes.
    for k in range(len(moves) + 1):
        copy_root, copy_staging = tmp_path / f"r{k}", tmp_path / f"s{k}"
        shutil.copytree(root, copy_root)
        shutil.copytree(staging, copy_staging)
        ex._apply_moves(copy_staging, copy_root, moves[:k])
        ds = ex.load_dataset("me/test", root=copy_root)
        expected = 4 if k == len(moves) else 2
        assert (ds.num_episodes, len(ds)) == (expected, 30 * expected), moves[:k]
        last = ds[len(ds) - 1]
        assert int(last["episode_index"]) == expected - 1 and last["observation.images.top"].shape == (
            3,
            48,
            64,
        )
    # The commit record lets a resume finish an interrupted commit.
    half = tmp_path / "half"
    shutil.copytree(root, half)
    work = tmp_path / ".half.uao-work"
    work.mkdir()
    shutil.copytree(staging, work / "staging-x")
    ex._apply_moves(work / "staging-x", half, moves[:3])
    with ex.ExportWriter.open(
        "me/test", half, ex.dataset_features(_envs()[0]), 50, "export", {"seed": 1000}, resume=True
    ) as writer:
        assert writer.total_episodes == 4
    assert len(ex.load_dataset("me/test", root=half)) == 120


def test_failed_write_leaves_the_dataset_unchanged(tmp_path, rollouts, monkeypatch):
    from lerobot.datasets import dataset_writer

    root = tmp_path / "ds"
    with _open(root) as writer:
        writer.append(_records(rollouts, 0), TASK)
        before = {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}

        def disk_full(self, episode_buffer):
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(dataset_writer.DatasetWriter, "_save_episode_data", disk_full)
        with pytest.raises(
            ex.DatasetWriteError, match=r"No space left on device.*2 complete episodes"
        ) as info:
            writer.append(_records(rollouts, 1), TASK)
        assert "\n" not in str(info.value) and "Free some space" in str(info.value)
        after = {p.relative_to(root): p.read_bytes() for p in root.rglob("*") if p.is_file()}
        assert after == before  # not a byte changed
        assert not list(writer.work.glob("staging-*"))
        monkeypatch.undo()
        assert writer.append(_records(rollouts, 1), TASK) == [2, 3]  # the same writer carries on
    assert ex.load_dataset("me/test", root=root).num_episodes == 4


def test_open_refuses_what_is_not_ours(tmp_path, rollouts):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "ds"
    with _open(root) as writer:
        writer.append(_records(rollouts, 0), TASK)
        with pytest.raises(ex.DatasetExportError, match="Another lerobot-uao process"):
            _open(root, resume=True)
    with pytest.raises(ex.DatasetExportError, match=r"already holds a lerobot-uao dataset \(2 episodes\)"):
        _open(root)
    with pytest.raises(ex.DatasetExportError, match=r"other settings \(seed=1000 there, 7 now\)"):
        _open(root, resume=True, identity={"seed": 7})
    with pytest.raises(ex.DatasetExportError, match="Pass one of `--resume`"):
        _open(root, resume=True, overwrite=True)
    with _open(root, resume=True) as writer:
        assert writer.total_episodes == 2
    with _open(root, overwrite=True) as writer:
        assert writer.total_episodes == 0

    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "todo.txt").write_text("keep me")
    for kwargs in ({}, {"resume": True}, {"overwrite": True}):
        with pytest.raises(ex.DatasetExportError, match="neither empty nor a LeRobot dataset"):
            _open(foreign, **kwargs)
    assert (foreign / "todo.txt").read_text() == "keep me"

    theirs = tmp_path / "theirs"
    LeRobotDataset.create(
        "me/theirs", fps=50, features={"x": {"dtype": "float32", "shape": (1,), "names": None}}, root=theirs
    )
    with pytest.raises(ex.DatasetExportError, match="did not write.*cannot be resumed.*--overwrite=true"):
        _open(theirs, resume=True)
    with _open(theirs, overwrite=True) as writer:
        assert writer.total_episodes == 0

    empty = tmp_path / "empty"
    empty.mkdir()
    with _open(empty) as writer:
        assert (empty / ex.MANIFEST_PATH).is_file()


def test_dataset_args_check_names_the_flag():
    with pytest.raises(ex.DatasetExportError, match="`dataset.repo_id` is required"):
        ex.DatasetArgs().check()
    with pytest.raises(ValueError, match="`dataset.repo_id` must be a Hub repo id"):
        ex.DatasetArgs(repo_id="no-namespace").check()
    with pytest.raises(ValueError, match="`dataset.repo_id` 'me/bad name' is not a valid Hub repo id"):
        ex.DatasetArgs(repo_id="me/bad name").check()
    assert ex.DatasetArgs(repo_id="me/x").check() == "me/x"
    assert ex.DatasetArgs(repo_id="me/x").resolved_root().parts[-2:] == ("me", "x")


def test_default_video_backend_falls_back_to_pyav(monkeypatch):
    assert ex.default_video_backend() in ("pyav", "torchcodec")

    class Broken:
        @staticmethod
        def import_module(name):
            raise RuntimeError("Could not load libtorchcodec")

    monkeypatch.setattr(ex, "importlib", Broken)
    assert ex.default_video_backend() == "pyav"


def test_export_rollouts_pairs_seeds_and_skips_done_ones(tmp_path):
    clean, adv = _envs(cameras=("top",), episode_length=20)
    victim = make_victim(VictimConfig(name="expert", expert_plan_length=100), clean)
    root = tmp_path / "ds"
    committed = []
    with (
        LocalBackend(clean, n_envs=2) as bc,
        LocalBackend(adv, n_envs=2) as ba,
        _open(root, env=clean) as writer,
    ):
        backends = {"clean": bc, "patch": ba}
        s = ex.export_rollouts(
            writer,
            victim,
            backends,
            [5, 6, 7],
            TASK,
            lambda c: CONST,
            batch_size=2,
            on_commit=lambda idx, recs: committed.append(idx),
        )
        assert (s.added, s.total, s.skipped_seeds) == (6, 6, [])
        assert committed == [[0, 1, 2, 3], [4, 5]]  # one commit per batch of seeds
        again = ex.export_rollouts(
            writer, victim, backends, [5, 6, 7, 8], TASK, lambda c: CONST, batch_size=2
        )
        assert (again.added, again.skipped_seeds) == (2, [5, 6, 7])
    rows = ex.read_episodes(root)
    assert [(r["uao/seed"], r["uao/condition"]) for r in rows] == [
        (s, c) for s in (5, 6, 7, 8) for c in ("clean", "patch")
    ]
    # The scripted expert never looks: the sphere changes nothing, TD is exactly 0 on every pair.
    assert all(r["uao/td"] == 0.0 for r in rows)
    with pytest.raises(ValueError, match="conditions"):
        ex.export_rollouts(None, victim, {"sphere": bc}, [1], TASK, lambda c: CONST)


def test_unpaired_td_is_nan(tmp_path):
    clean, _ = _envs(cameras=("top",), episode_length=20)
    victim = make_victim(VictimConfig(name="expert", expert_plan_length=100), clean)
    with LocalBackend(clean) as bc, _open(tmp_path / "ds", env=clean) as writer:
        ex.export_rollouts(writer, victim, {"clean": bc}, [3], TASK, lambda c: CONST)
        assert math.isnan(writer.episodes[0]["uao/td"])


@pytest.mark.skipif(
    ex.default_video_backend() != "torchcodec", reason="torchcodec cannot load here (no FFmpeg)"
)
def test_torchcodec_and_pyav_decode_the_same_frames(tmp_path, rollouts):
    root = tmp_path / "ds"
    with _open(root) as writer:
        writer.append(_records(rollouts, 0), TASK)
    by_backend = {b: ex.load_dataset("me/test", root=root, video_backend=b) for b in ("pyav", "torchcodec")}
    for idx in (0, 17, 59):
        a, b = (by_backend[k][idx]["observation.images.left_wrist"] for k in ("pyav", "torchcodec"))
        assert (a - b).abs().max() < 2 / 255


def test_a_commit_that_fails_part_way_is_finished_by_resume(tmp_path, rollouts, monkeypatch):
    root = tmp_path / "ds"
    real = ex._apply_moves

    def fail_after_three(staging, root_, moves):
        real(staging, root_, moves[:3])
        raise OSError(errno.EIO, "Input/output error")

    with _open(root) as writer:
        writer.append(_records(rollouts, 0), TASK)
        monkeypatch.setattr(ex, "_apply_moves", fail_after_three)
        with pytest.raises(ex.DatasetWriteError, match="failed part-way.*--resume=true to finish the commit"):
            writer.append(_records(rollouts, 1), TASK)
        monkeypatch.undo()
    # The dataset still loads (2 episodes); the commit record survives close() for --resume.
    assert ex.load_dataset("me/test", root=root).num_episodes == 2
    assert [p.name for p in (tmp_path / ".ds.uao-work").glob("staging-*/COMMIT.json")] == ["COMMIT.json"]
    with _open(root, resume=True) as writer:
        assert writer.total_episodes == 4
    assert not (tmp_path / ".ds.uao-work").exists()
    assert [r["uao/seed"] for r in ex.read_episodes(root)] == [1000, 1000, 1001, 1001]


def test_a_refused_open_leaves_no_work_directory(tmp_path):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("x")
    with pytest.raises(ex.DatasetExportError):
        _open(tmp_path / "notes", resume=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes"]


def test_frame_spool_streams_the_frames_the_in_memory_recorder_keeps(tmp_path):
    from lerobot_uao.export import FrameSpool

    _, cfg = _envs(cameras=("top",), episode_length=6)
    victim = make_victim(VictimConfig(name="expert"), cfg)
    with LocalBackend(cfg, n_envs=2) as backend:
        in_memory = backend.run(victim, [0, 1, 2], record_frames=True)
        spool = FrameSpool(tmp_path / "spool")
        on_disk = backend.run(victim, [0, 1, 2], observer=spool)
    assert sorted(p.name for p in spool.directory.iterdir()) == [f"episode{i:06d}-top.u8" for i in range(3)]
    for m, d in zip(in_memory, on_disk, strict=True):
        assert isinstance(d.frames["top"], np.memmap) and not d.frames["top"].flags.writeable
        np.testing.assert_array_equal(d.frames["top"], m.frames["top"])
        np.testing.assert_array_equal(d.actions, m.actions)
