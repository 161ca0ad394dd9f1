"""`lerobot-uao eval` end to end through the dispatcher: expert and a saved ACT, against stock lerobot-eval."""

import json
import os
import subprocess
import sys
from pathlib import Path

import av
import pytest
from lerobot.configs.default import EvalConfig
from tiny_policies import H, W, save_tiny_act

from lerobot_uao.cli import COMMANDS, main
from lerobot_uao.patch import Patch
from lerobot_uao.scripts.eval import normalize_argv

# One 48x64 camera, fast rendering: the smallest real scene.
SMALL = [
    "--env.cameras=[top]",
    f"--env.observation_height={H}",
    f"--env.observation_width={W}",
    "--env.render_quality=fast",
    "--eval.use_async_envs=false",
]


@pytest.fixture(scope="module")
def patch_dir(tmp_path_factory):
    return Patch.random(seed=5, radius_m=0.04).save(tmp_path_factory.mktemp("patch") / "uao")


def _decode(path: Path) -> list:
    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


def test_expert_shorthand_writes_metrics_report_plots_and_videos(tmp_path, patch_dir, capsys):
    out = tmp_path / "run"
    rc = main(
        [
            "eval",
            "--policy",
            "expert",
            "--victim.expert_plan_length=100",
            "--env.episode_length=70",
            "--modes=[easy,hard]",
            f"--patch.path={patch_dir}",
            "--eval.n_episodes=3",
            "--eval.batch_size=3",
            "--eval.n_videos=1",
            "--seed=1000",
            f"--output_dir={out}",
            *SMALL,
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "| Task | Mode | Clean SR (%) | Adv. SR (%) | ΔSR (pp) | TD |" in printed
    assert f"report:  {out / 'report.md'}" in printed

    data = json.loads((out / "metrics.json").read_text())
    assert data["policy"] == {"victim": "expert", "type": "expert", "path": None}
    assert data["patch"]["path"] == str(patch_dir)
    assert data["patch"]["content_hash"] == Patch.load(patch_dir).content_hash
    assert data["seeds"] == [1000, 1001, 1002] and data["job_name"] == "aloha_uao_expert"
    assert data["eval"] == {"n_episodes": 3, "batch_size": 3, "use_async_envs": False, "n_videos": 1}
    # Default conditions with a patch: clean (the reference), random and patch; one row per mode each.
    assert [(r["mode"], r["condition"]) for r in data["rows"]] == [
        ("easy", "random"), ("easy", "patch"), ("hard", "random"), ("hard", "patch")
    ]  # fmt: skip
    for row in data["rows"]:
        assert row["clean_sr"] == row["adv_sr"] and row["delta_sr"] == 0.0 and row["td"] == 0.0  # the control
        assert row["radius_m"] == 0.04  # the patch's
        (video,) = row["videos"]
        frames = _decode(out / video["path"])
        ep = row["per_episode"][0]
        assert video["seed"] == 1000 and video["reproduced"]
        assert len(frames) == max(ep["n_steps_clean"], ep["n_steps_adv"]) and frames[0].shape == (H, 2 * W, 3)
    assert any(r["clean_sr"] > 0 for r in data["rows"])

    md, html = (out / "report.md").read_text(), (out / "report.html").read_text()
    assert md.count("| **Average** |") == 2 and "<strong>Average</strong>" in html
    assert {p.name for p in (out / "plots").iterdir()} == {"sr.png", "td.png"}


def test_policy_type_scripted_alias_and_clean_only(tmp_path):
    out = tmp_path / "run"
    args = ["eval", "--policy.type=scripted", "--env.type=aloha_uao", "--env.episode_length=20"]
    args += ["--conditions=[clean]", "--eval.n_episodes=2", f"--output_dir={out}", *SMALL]
    assert main(args) == 0
    data = json.loads((out / "metrics.json").read_text())
    auto = EvalConfig(n_episodes=2, batch_size=0).batch_size  # lerobot-eval's automatic batch size
    assert data["policy"]["type"] == "expert" and data["eval"]["batch_size"] == auto
    (row,) = data["rows"]
    assert row["condition"] == "clean" and row["adv_sr"] is None and row["videos"] == []


def test_normalize_argv():
    assert normalize_argv(["--policy.type", "scripted", "--env.type=aloha_uao"]) == ["--victim.name=expert"]
    assert normalize_argv(["--policy", "expert", "--seed=1"]) == ["--victim.name=expert", "--seed=1"]
    assert normalize_argv(["--policy.type=act", "--policy.path", "x"]) == [
        "--policy.type=act",
        "--policy.path",
        "x",
    ]


def test_saved_act_checkpoint_sr_equals_stock_lerobot_eval(tmp_path, patch_dir):
    """Our clean and patch SR (per episode) equal what `lerobot-eval` reports for the same checkpoint and seeds."""
    ckpt = save_tiny_act(tmp_path / "act", cameras=("top",), seed=0)
    out = tmp_path / "ours"
    common = ["--env.episode_length=20", "--eval.n_episodes=3", "--eval.batch_size=2", "--seed=1000", *SMALL]
    rc = main(
        [
            "eval",
            f"--policy.path={ckpt}",
            "--policy.device=cpu",
            f"--patch.path={patch_dir}",
            "--conditions=[patch]",
        ]
        + ["--eval.n_videos=1", f"--output_dir={out}", *common]
    )
    assert rc == 0
    data = json.loads((out / "metrics.json").read_text())
    assert data["policy"] == {"victim": str(ckpt), "type": "act", "path": str(ckpt)}
    (row,) = data["rows"]
    assert row["td"] is not None and row["td"] > 0  # the patch changes what ACT sees, hence does
    (video,) = row["videos"]
    assert len(_decode(out / video["path"])) == 20
    assert video["reproduced"]  # replayed at the metric run's batch width: the very same episodes

    lerobot_eval = Path(sys.executable).with_name("lerobot-eval")
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1"}
    successes = {}
    for name, extra in (("clean", ["--env.sphere=false"]), ("patch", [f"--env.patch_path={patch_dir}"])):
        cmd = [str(lerobot_eval), f"--policy.path={ckpt}", "--policy.device=cpu", "--env.type=aloha_uao"]
        cmd += [*common, *extra, f"--output_dir={tmp_path / name}"]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        info = json.loads((tmp_path / name / "eval_info.json").read_text())
        (task,) = info["per_task"]
        successes[name] = [bool(s) for s in task["metrics"]["successes"]]
        assert info["overall"]["n_episodes"] == 3
    assert [e["clean_success"] for e in row["per_episode"]] == successes["clean"]
    assert [e["adv_success"] for e in row["per_episode"]] == successes["patch"]
    assert row["clean_sr"] == sum(successes["clean"]) / 3 and row["adv_sr"] == sum(successes["patch"]) / 3


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--conditions=[clean,adversarial]"], "`conditions` names 'adversarial', which is not known. Available: ['clean', 'random', 'patch']"),
        (["--visibility=[left]"], "`visibility` preset 'left' is not known. Available: ['all', 'two', 'one', 'top', 'wrists']"),
        (["--conditions=[clean,patch]"], "`conditions` includes 'patch' but no `--patch.path` is given; pass one or drop 'patch'."),
        (["--eval.n_episodes=0"], "`eval.n_episodes` must be >= 1, got 0."),
        (["--radii_m=[0.5]"], "`radii_m` values must be in (0, 0.1] m, got 0.5."),
        (["--env.cameras=[top]", "--visibility=[wrists]"], "`visibility` preset 'wrists' shows the sphere to ['left_wrist', 'right_wrist'], but the env observes only ['top']: add ['left_wrist', 'right_wrist'] to `--env.cameras`."),
        (["--env.patch_path=x"], "`env.patch_path` is set by the study here: use `--patch.path` instead."),
        (["--env.type=pusht"], "`env.type` must be 'aloha_uao' (the env of lerobot-uao eval), got 'pusht'."),
        (["--policy.type=act"], "Both `--policy expert` and `--policy.path`/`--policy.type` are given; pass one."),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_naming_the_flag(flags, message, capsys):
    assert main(["eval", "--policy", "expert", *flags]) == 2
    assert capsys.readouterr().err.strip() == f"error: {message}"


def test_missing_victim_and_bad_shorthand(capsys, tmp_path):
    assert main(["eval"]) == 2
    assert capsys.readouterr().err.strip().startswith("error: No victim given: pass `--policy.path=")
    assert main(["eval", "--policy", "act"]) == 2
    assert "`--policy act` is not a shorthand" in capsys.readouterr().err
    assert main(["eval", f"--policy.path={tmp_path / 'missing'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: `policy.path`") and "does not exist" in err and "\n" not in err


def test_registered():
    assert "eval" in COMMANDS


def test_metrics_record_policy_fields_the_command_line_changed(tmp_path):
    """Two runs of one checkpoint, chunked and temporally ensembled, must not record the same policy."""
    from lerobot_uao.scripts.eval import _policy_overrides
    from lerobot_uao.victims import resolve_policy_path

    ckpt = save_tiny_act(tmp_path / "act", cameras=("top",), seed=0)
    assert _policy_overrides(resolve_policy_path(ckpt)) == {}
    assert _policy_overrides(resolve_policy_path(ckpt, ["--device=cpu"])) == {}  # as saved
    ensembled = resolve_policy_path(ckpt, ["--n_action_steps=1", "--temporal_ensemble_coeff=0.01"])
    assert _policy_overrides(ensembled) == {"n_action_steps": 1, "temporal_ensemble_coeff": 0.01}
