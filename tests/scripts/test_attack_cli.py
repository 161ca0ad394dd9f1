"""`lerobot-uao attack` with several victims (`--victims=[...]`): each in the scene it was trained in,
one target per (victim, task, mode), one-line errors, and a multi-target run end to end."""

import json
from pathlib import Path

import draccus
import pytest
from draccus.utils import ParsingError
from tiny_policies import H, W, save_tiny_act

from lerobot_uao.attack.algorithm import read_log
from lerobot_uao.cli import main
from lerobot_uao.patch import Patch
from lerobot_uao.scripts.attack import AttackPipelineConfig, build_targets
from lerobot_uao.victims import VictimError

THREE = ["top", "left_wrist", "right_wrist"]


def _scene(task: str, cameras: list[str]) -> dict:
    return {
        "task": task,
        "cameras": cameras,
        "observation_height": H,
        "observation_width": W,
        "render_quality": "fast",
    }


def _victim(root: Path, name: str, task: str, cameras: list[str], seed: int) -> Path:
    """A tiny ACT checkpoint with the `uao_env.json` a packaged victim carries."""
    directory = save_tiny_act(root / name, cameras=tuple(cameras), seed=seed)
    (directory / "uao_env.json").write_text(json.dumps(_scene(task, cameras)))
    return directory


@pytest.fixture(scope="module")
def victims(tmp_path_factory):
    root = tmp_path_factory.mktemp("victims")
    return {
        "top": _victim(root, "tiny_top", "transfer_cube", ["top"], 0),
        "three": _victim(root, "tiny_3cam", "transfer_cube", THREE, 1),
        "insertion": _victim(root, "tiny_insertion", "insertion", ["top"], 2),
    }


def parse(*args: str) -> AttackPipelineConfig:
    """The config the CLI builds; a config's own error is raised as itself (as the CLI reports it)."""
    try:
        return draccus.parse(AttackPipelineConfig, args=["--env.episode_length=20", *args])
    except ParsingError as err:
        while isinstance(err, ParsingError) and err.__cause__ is not None:
            err = err.__cause__
        raise err from None


def test_each_victim_runs_in_its_own_scene_on_its_own_task(victims, tmp_path):
    cfg = parse(
        f"--victims=[{victims['top']},{victims['three']},{victims['insertion']},expert]",
        "--modes=[easy,hard]",
        "--attack.texture_hw=[2,2]",
        "--env.radius_m=0.04",
    )
    targets = build_targets(cfg)
    assert [t.name for t in targets] == [
        "tiny_top/transfer_cube/easy",
        "tiny_top/transfer_cube/hard",
        "tiny_3cam/transfer_cube/easy",
        "tiny_3cam/transfer_cube/hard",
        "tiny_insertion/insertion/easy",
        "tiny_insertion/insertion/hard",
        "expert/transfer_cube/easy",  # no uao_env.json: the run's env.task
        "expert/transfer_cube/hard",
    ]
    for t in targets:
        adv, clean = t.adversarial.env_cfg, t.clean.env_cfg
        victim, task, mode = t.name.split("/")
        assert t.metadata == {"victim": victim, "task": task, "mode": mode}
        assert (adv.task, adv.mode, clean.task, clean.mode) == (task, mode, task, mode)
        want = ["top"] if victim in ("tiny_top", "tiny_insertion") else THREE  # expert: the run's env
        assert adv.cameras == clean.cameras == want
        # The features follow each scene's own cameras (never another victim's).
        assert sorted(k for k in adv.features if k.startswith("pixels/")) == sorted(
            f"pixels/{c}" for c in want
        )
        # What the run's env sets and the checkpoints do not: shared by every target.
        assert adv.episode_length == 20 and adv.radius_m == 0.04 and adv.sphere and not clean.sphere
        assert list(adv.texture_hw) == [2, 2]
    # A policy is loaded once for its targets; the scripted expert plans per task; victims differ.
    by_victim = {}
    for t in targets:
        by_victim.setdefault(t.metadata["victim"], set()).add(id(t.victim))
    assert all(len(ids) == 1 for ids in by_victim.values())
    assert len(set.union(*by_victim.values())) == 4
    assert "victims" in cfg.record() and cfg.record()["victims"][3] == "expert"


def test_explicit_tasks_apply_to_every_victim(victims):
    cfg = parse(
        "--policy.type=act",  # `--policy` is the first victim, in the run's env
        "--env.cameras=[top]",
        f"--env.observation_height={H}",
        f"--env.observation_width={W}",
        f"--victims=[{victims['insertion']}]",
        "--tasks=[transfer_cube,insertion]",
    )
    assert [(e.label, e.tasks) for e in cfg.victim_entries] == [
        ("act", ("transfer_cube", "insertion")),
        ("tiny_insertion", ("transfer_cube", "insertion")),
    ]


def test_a_one_victim_run_records_no_victims_field():
    """A resume compares the config record: one-victim runs read as they did before `victims` existed."""
    record = parse("--victim.name=expert").record()
    assert "victims" not in record and record["extra_policy_paths"] == []
    assert record["tasks"] == ["transfer_cube"] and record["victim"]["name"] == "expert"


def test_bad_victims_are_one_line_errors_naming_the_entry(victims, tmp_path):
    missing = tmp_path / "no" / "such_ckpt"
    with pytest.raises(
        VictimError, match=r"`victims\[1\]` '.*such_ckpt' is not a shorthand .*does not exist"
    ):
        parse(f"--victims=[expert,{missing}]")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(VictimError, match=r"`victims\[0\]` .*empty_dir.*has no config.json"):
        parse(f"--victims=[{tmp_path / 'empty_dir'}]")
    twin = save_tiny_act(tmp_path / "elsewhere" / "tiny_top")
    with pytest.raises(VictimError, match=r"Victims \['tiny_top'\] are given twice"):
        parse(f"--victims=[{victims['top']},{twin}]")
    with pytest.raises(VictimError, match=r"Victims \['expert'\] are given twice"):
        parse("--victim.name=expert", "--victims=[expert]")
    bad = save_tiny_act(tmp_path / "bad_scene")
    (bad / "uao_env.json").write_text(json.dumps({"colour": "red"}))
    with pytest.raises(
        VictimError, match=r"`victims\[0\]` .*bad_scene.*uao_env.json.*not an `aloha_uao` env"
    ):
        parse(f"--victims=[{bad}]")


def test_cli_reports_a_victim_that_fails_every_clean_episode_by_its_target(victims, tmp_path, capsys):
    rc = main(
        [
            "attack",
            f"--victims=[{victims['top']},expert]",
            "--env.episode_length=20",
            "--attack.iterations=1",
            "--attack.texture_hw=[1,1]",
            "--attack.query.seed_pool_size=2",
            "--attack.query.seeds_per_query=1",
            "--attack.query.eval_every=0",
            "--attack.query.eval_n_episodes=1",
            f"--output_dir={tmp_path / 'run'}",
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert "error: Victim of target 'tiny_top/transfer_cube/easy' fails all 2 clean episodes" in err


@pytest.mark.slow
def test_cli_multi_target_attack_end_to_end(tmp_path, capsys):
    """`--victims=[expert]` on both tasks: one patch, a log entry and a held-out row per target, the card's
    fields; the scripted expert succeeds clean, so both targets are attacked."""
    out = tmp_path / "run"
    rc = main(
        [
            "attack",
            "--victims=[expert]",
            "--tasks=[transfer_cube,insertion]",
            "--env.cameras=[top]",
            f"--env.observation_height={H}",
            f"--env.observation_width={W}",
            "--env.render_quality=fast",
            "--env.episode_length=400",  # the expert inserts the peg at about step 300
            "--attack.iterations=2",
            "--attack.texture_hw=[1,1]",
            "--attack.optimizer.c0=0.5",
            "--attack.query.seed_pool_size=2",
            "--attack.query.seeds_per_query=1",
            "--attack.query.eval_every=0",
            "--attack.query.eval_n_episodes=1",
            f"--output_dir={out}",
        ]
    )
    assert rc == 0, capsys.readouterr().err[-2000:]
    names = ["expert/transfer_cube/easy", "expert/insertion/easy"]
    records = read_log(out / "log.jsonl")
    assert [sorted(r["targets"]) for r in records] == [sorted(names)] * 2
    for r in records:
        objectives = [r["targets"][n]["plus"][0]["objective"] for n in names]
        assert r["losses_plus"] == [sum(objectives) / 2]
    metrics = json.loads((out / "patch" / "metrics.json").read_text())
    assert [(row["victim"], row["task"]) for row in metrics["rows"]] == [
        ("expert", "transfer_cube"),
        ("expert", "insertion"),
    ]
    meta = Patch.load(out / "patch").metadata
    assert (meta["victims"], meta["tasks"], meta["modes"]) == (
        ["expert"],
        ["insertion", "transfer_cube"],
        ["easy"],
    )
    assert json.loads((out / "attack_config.json").read_text())["victims"] == ["expert"]
