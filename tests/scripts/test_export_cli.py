"""`lerobot-uao export` end to end: flags, one-line errors, a SIGKILLed export and --resume, push."""

import errno
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fake_hub import serving

from lerobot_uao import export as ex
from lerobot_uao.cli import main
from lerobot_uao.hub import push_patch
from lerobot_uao.patch import Patch

TINY = [
    "--env.cameras=[top]",
    "--env.observation_height=48",
    "--env.observation_width=64",
    "--env.render_quality=fast",
    "--env.episode_length=25",
    "--policy=expert",
    "--victim.expert_plan_length=100",
]


def export(root, *flags, repo="me/uao-test"):
    return main(["export", *TINY, f"--dataset.repo_id={repo}", f"--dataset.root={root}", *flags])


def columns(root, *keys):
    """Per-frame columns of the whole dataset, read back with LeRobot."""
    ds = ex.load_dataset("me/uao-test", root=root)
    return {k: np.stack([np.asarray(v) for v in ds.hf_dataset[k]]) for k in keys}


def summary(root):
    return [
        (r["uao/seed"], r["uao/condition"], r["uao/success"], r["length"]) for r in ex.read_episodes(root)
    ]


def test_bad_input_is_one_line_naming_the_flag(tmp_path, capsys):
    cases = [
        (["--dataset.repo_id=no-namespace", f"--dataset.root={tmp_path / 'a'}"], "`dataset.repo_id` must be"),
        ([f"--dataset.root={tmp_path / 'a'}"], "`dataset.repo_id` is required"),
        (
            ["--dataset.repo_id=me/x", f"--dataset.root={tmp_path}", "--eval.n_episodes=1"],
            "neither empty nor",
        ),
        (["--dataset.repo_id=me/x", "--condition=sphere"], "`condition` must be one of"),
        (["--dataset.repo_id=me/x", "--eval.n_episodes=0"], "`eval.n_episodes` must be >= 1"),
        (["--dataset.repo_id=me/x", "--condition=clean", "--patch.path=p"], "`patch.path` 'p' has no effect"),
    ]
    (tmp_path / "keep.txt").write_text("x")
    for flags, message in cases:
        assert main(["export", *TINY, *flags]) == 2, flags
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and message in err and "\n" not in err, err


def test_killed_export_keeps_its_episodes_and_resume_equals_an_uninterrupted_one(tmp_path, capsys):
    flags = ["--eval.n_episodes=5"]
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "lerobot_uao.cli", "export", *TINY, "--dataset.repo_id=me/uao-test"]
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1"}
    with open(tmp_path / "log.txt", "w") as log:
        proc = subprocess.Popen([*cmd, f"--dataset.root={killed}", *flags], stdout=log, stderr=log, env=env)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            info = killed / "meta" / "info.json"
            if info.exists() and json.loads(info.read_text())["total_episodes"] >= 4:
                break
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, (tmp_path / "log.txt").read_text()[-2000:]

    # What was committed before the kill loads with LeRobot, pairs whole; the rest is missing.
    ds = ex.load_dataset("me/uao-test", root=killed)
    done = ds.num_episodes
    assert 4 <= done < 10 and done % 2 == 0
    assert len(ds) == 25 * done and ds[len(ds) - 1]["observation.images.top"].shape == (3, 48, 64)

    # --resume continues with the missing seeds only (and finishes whatever the kill left half-done).
    assert export(killed, *flags, "--resume=true") == 0
    out = capsys.readouterr().out
    assert f"{done // 2} seeds already there" in out

    fresh = tmp_path / "fresh"
    assert export(fresh, *flags) == 0
    assert summary(killed) == summary(fresh)
    assert [s for s, *_ in summary(fresh)] == [1000, 1000, 1001, 1001, 1002, 1002, 1003, 1003, 1004, 1004]
    keys = ("action", "observation.state", "next.ee_pos", "uao.sphere_pos", "episode_index", "index")
    a, b = columns(killed, *keys), columns(fresh, *keys)
    for k in keys:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not list(tmp_path.glob(".*.uao-work"))
    manifest = json.loads((killed / ex.MANIFEST_PATH).read_text())
    assert len(manifest["runs"]) == 2 and manifest["identity"]["seed"] == 1000


def test_disk_full_stops_with_one_line_and_resume_finishes(tmp_path, capsys, monkeypatch):
    from lerobot.datasets import dataset_writer

    real = dataset_writer.DatasetWriter._save_episode_data
    calls = {"n": 0}

    def fill_up_after_two(self, buffer):
        calls["n"] += 1
        if calls["n"] > 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, buffer)

    monkeypatch.setattr(dataset_writer.DatasetWriter, "_save_episode_data", fill_up_after_two)
    root = tmp_path / "ds"
    assert export(root, "--eval.n_episodes=3") == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(
        "error: Writing episodes 2-3 (seeds [1001]) failed: [Errno 28] No space left on device."
    )
    assert "holds its 2 complete episodes" in err and "--resume=true" in err and "\n" not in err
    assert ex.load_dataset("me/uao-test", root=root).num_episodes == 2
    monkeypatch.undo()
    assert export(root, "--eval.n_episodes=3", "--resume=true") == 0
    assert [s for s, *_ in summary(root)] == [1000, 1000, 1001, 1001, 1002, 1002]


def test_existing_dataset_needs_resume_or_overwrite(tmp_path, capsys):
    root = tmp_path / "ds"
    assert export(root, "--eval.n_episodes=1", "--condition=clean") == 0
    assert export(root, "--eval.n_episodes=1", "--condition=clean") == 2
    assert "pass `--resume=true` to continue it or `--overwrite=true`" in capsys.readouterr().err
    assert export(root, "--eval.n_episodes=1", "--condition=both", "--resume=true") == 2
    err = capsys.readouterr().err
    assert "condition='clean' there, 'both' now" in err and "\n" not in err.strip()
    assert export(root, "--eval.n_episodes=1", "--condition=both", "--overwrite=true") == 0
    assert [c for _, c, *_ in summary(root)] == ["clean", "patch"]


def test_adversarial_episodes_name_the_hub_patch_and_its_revision(tmp_path, monkeypatch):
    with serving(monkeypatch, tmp_path):
        patch = Patch.random(seed=3)
        patch.save(tmp_path / "patch")
        pushed = push_patch(tmp_path / "patch", "me/uao-patch")
        root = tmp_path / "ds"
        assert export(root, "--eval.n_episodes=1", "--patch.path=me/uao-patch") == 0
    clean, adv = ex.read_episodes(root)
    assert (clean["uao/patch_id"], clean["uao/patch_content_hash"]) == ("", "")
    assert adv["uao/patch_id"] == "me/uao-patch"
    assert adv["uao/patch_content_hash"] == patch.content_hash
    assert adv["uao/patch_revision"] == pushed.commit_sha
    manifest = json.loads((root / ex.MANIFEST_PATH).read_text())
    assert manifest["identity"]["patch_content_hash"] == patch.content_hash


class RecordingHfApi:
    """Stands in for huggingface_hub.HfApi inside LeRobot's push_to_hub (no network here)."""

    calls: list = []

    def __getattr__(self, name):
        def record(*args, **kwargs):
            RecordingHfApi.calls.append((name, kwargs))

        return record


def test_push_to_hub_uses_lerobots_push(tmp_path, capsys, monkeypatch):
    from huggingface_hub import DatasetCard
    from lerobot.datasets import lerobot_dataset

    cards = []
    RecordingHfApi.calls = []
    monkeypatch.setattr(lerobot_dataset, "HfApi", RecordingHfApi)
    monkeypatch.setattr(DatasetCard, "push_to_hub", lambda self, **kw: cards.append((self, kw)))
    root = tmp_path / "ds"
    flags = [
        "--eval.n_episodes=1",
        "--dataset.push_to_hub=true",
        "--dataset.private=true",
        "--dataset.tags=[mine]",
    ]
    assert export(root, *flags) == 0
    assert "pushed: https://huggingface.co/datasets/me/uao-test" in capsys.readouterr().out
    names = [name for name, _ in RecordingHfApi.calls]
    assert names == ["create_repo", "upload_folder", "delete_tag", "create_tag"]
    create, upload = RecordingHfApi.calls[0][1], RecordingHfApi.calls[1][1]
    assert create == {"repo_id": "me/uao-test", "private": True, "repo_type": "dataset", "exist_ok": True}
    assert upload["folder_path"] == root and upload["repo_type"] == "dataset"
    assert RecordingHfApi.calls[3][1]["tag"] == "v3.0"
    ((card, kw),) = cards
    assert kw["repo_id"] == "me/uao-test" and "lerobot-uao" in card.data.tags and "mine" in card.data.tags
    assert "uao/" in card.text  # the card says where the per-episode metadata is

    # An unreachable Hub: one line, exit 1, the dataset stays complete.
    def offline(self, **kwargs):
        raise OSError("Connection refused")

    monkeypatch.setattr(lerobot_dataset.LeRobotDataset, "push_to_hub", offline)
    assert export(root, *flags, "--resume=true") == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: Pushing") and "Connection refused" in err and "--resume=true" in err
    assert ex.load_dataset("me/uao-test", root=root).num_episodes == 2


@pytest.mark.parametrize("flag", ["--resume=true", "--overwrite=true"])
def test_resume_or_overwrite_of_a_missing_root_starts_afresh(tmp_path, flag):
    root = tmp_path / "new" / "ds"
    assert export(root, "--eval.n_episodes=1", "--condition=adversarial", flag) == 0
    assert [c for _, c, *_ in summary(root)] == ["patch"]  # the old spelling of the flag still works


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("rerun") is None,
    reason="lerobot-dataset-viz needs rerun-sdk (LeRobot's `viz` extra)",
)
def test_lerobots_dataset_viewer_opens_an_export(tmp_path):
    root = tmp_path / "ds"
    assert export(root, "--eval.n_episodes=1") == 0
    viz = Path(sys.executable).with_name("lerobot-dataset-viz")
    cmd = [str(viz), "--repo-id=me/uao-test", f"--root={root}", "--episode-index=1", "--save=1"]
    cmd += [f"--output-dir={tmp_path / 'viz'}", "--num-workers=0"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (rrd,) = (tmp_path / "viz").glob("*.rrd")
    assert rrd.name == "me_uao-test_episode_1.rrd" and rrd.stat().st_size > 10_000
