"""Algorithm 1 end to end in the real scene: it works, it resumes bit for bit, it refuses bad runs."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from vision_victim import RedBlobVictim  # noqa: E402

from lerobot_uao.attack.algorithm import AttackError, AttackTarget, QueryConfig, UAOAttack, read_log  # noqa: E402
from lerobot_uao.attack.augment import AugmentConfig  # noqa: E402
from lerobot_uao.attack.spsa import SPSAConfig  # noqa: E402
from lerobot_uao.envs.configs import AlohaUAOEnvConfig  # noqa: E402
from lerobot_uao.patch import Patch  # noqa: E402
from lerobot_uao.rollout import LocalBackend  # noqa: E402

EPISODE_LENGTH = 150  # the scripted plan succeeds at ~step 98 at this length
TEXTURE_HW = (4, 4)  # a coarse texture: SPSA's progress per query grows as 1/d


def env_cfg(sphere: bool) -> AlohaUAOEnvConfig:
    return AlohaUAOEnvConfig(
        task="transfer_cube",
        cameras=["top"],
        observation_height=96,
        observation_width=128,
        render_quality="fast",
        episode_length=EPISODE_LENGTH,
        sphere=sphere,
        min_visible_cameras=1,
        texture_hw=list(TEXTURE_HW),
    )


def red_blob_target(victim=None) -> AttackTarget:
    victim = victim or RedBlobVictim(EPISODE_LENGTH)
    return AttackTarget(
        "red_blob/transfer_cube/easy",
        victim,
        LocalBackend(env_cfg(False)),
        LocalBackend(env_cfg(True)),
        metadata={"victim": "red_blob", "task": "transfer_cube", "mode": "easy"},
    )


def make_attack(out: Path, iterations: int, resume: bool = False, victim=None, **query) -> UAOAttack:
    spsa = SPSAConfig(iterations=iterations, c0=0.15, c_decay=1.0, lr=0.12, optimizer="adam", seed=1)
    q = QueryConfig(
        **{
            "seed_pool_size": 4,
            "seeds_per_query": 2,
            "eval_every": 0,
            "eval_start_seed": 500,
            "eval_n_episodes": 6,
            **query,
        }
    )
    return UAOAttack(
        [red_blob_target(victim)],
        out,
        spsa=spsa,
        augment=AugmentConfig(),
        query=q,
        texture_hw=TEXTURE_HW,
        config_record={"test": "red_blob", "iterations": iterations},
        resume=resume,
    )


@pytest.mark.slow
def test_optimized_sphere_beats_a_random_texture_sphere(tmp_path):
    attack = make_attack(tmp_path / "run", iterations=12)
    patch = attack.run(progress=False)
    # Compare with the paper's random-texture control (128x128 uniform noise) in one 128x128 scene,
    # the optimized 4x4 texture shown at that size (nearest-neighbour upsampling), same held-out seeds.
    victim = attack.targets[0].victim
    scene_128 = AttackTarget(
        "t", victim, LocalBackend(env_cfg(False)), LocalBackend(replace(env_cfg(True), texture_hw=[128, 128]))
    )
    judge = UAOAttack([scene_128], tmp_path / "judge", query=attack.query, texture_hw=(128, 128))
    optimized = judge.held_out_eval(np.kron(patch.texture, np.ones((32, 32, 1))))["t"]
    random_control = judge.held_out_eval(Patch.random(seed=0).texture)["t"]
    assert optimized["clean_sr"] == 1.0  # the victim is competent on the held-out seeds
    assert random_control["adv_sr"] >= 0.75  # an arbitrary object barely hurts it
    # The UAO breaks it clearly more than the random-texture sphere does (measured: 0.375 vs 1.0).
    assert optimized["adv_sr"] <= random_control["adv_sr"] - 0.4, (optimized, random_control)
    records = read_log(attack.log_path)
    assert [r["iteration"] for r in records] == list(range(12))
    assert (tmp_path / "run" / "loss_curve.png").is_file()
    assert Patch.load(tmp_path / "run" / "patch").metadata["tasks"] == ["transfer_cube"]


@pytest.mark.slow
def test_resume_continues_to_the_same_patch_bit_for_bit(tmp_path):
    straight = make_attack(tmp_path / "straight", iterations=3).run(progress=False)
    make_attack(tmp_path / "resumed", iterations=2).run(progress=False)
    resumed = make_attack(tmp_path / "resumed", iterations=3, resume=True).run(progress=False)
    np.testing.assert_array_equal(straight.texture, resumed.texture)
    # The run's record follows the resume's longer budget.
    assert json.loads((tmp_path / "resumed" / "attack_config.json").read_text())["iterations"] == 3
    strip = lambda rs: [{k: v for k, v in r.items() if k != "elapsed_s"} for r in rs]  # noqa: E731
    assert strip(read_log(tmp_path / "straight" / "log.jsonl")) == strip(
        read_log(tmp_path / "resumed" / "log.jsonl")
    )


class StandStill:
    """A victim that never moves: it fails every clean episode."""

    name = "stand_still"

    def reset(self, episodes):
        self.n = len(episodes)

    def act(self, observation):
        return np.tile([0, -0.96, 1.16, 0, -0.3, 0, 1.0, 0, -0.96, 1.16, 0, -0.3, 0, 1.0], (self.n, 1))


def test_victim_that_fails_every_clean_episode_is_refused(tmp_path):
    attack = make_attack(
        tmp_path / "run", iterations=1, victim=StandStill(), seed_pool_size=2, seeds_per_query=1
    )
    with pytest.raises(AttackError, match="fails all 2 clean episodes.*nothing to attack"):
        attack.run(progress=False)


def test_fresh_run_into_a_used_directory_and_mismatched_resume_are_refused(tmp_path):
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "latest").write_text("000001")
    with pytest.raises(AttackError, match="already holds an attack run.*--resume=true"):
        make_attack(out, iterations=1)
    with pytest.raises(AttackError, match="Nothing to resume"):
        make_attack(tmp_path / "empty", iterations=1, resume=True)


@pytest.mark.slow
def test_resume_with_another_config_is_refused(tmp_path):
    make_attack(tmp_path / "run", iterations=1, seed_pool_size=2, seeds_per_query=1).run(progress=False)
    with pytest.raises(AttackError, match=r"different config \(differs in \['test'\]\)"):
        UAOAttack(
            [red_blob_target()],
            tmp_path / "run",
            spsa=SPSAConfig(iterations=2),
            texture_hw=TEXTURE_HW,
            config_record={"test": "other", "iterations": 2},
            resume=True,
        )


CLI = [
    "--policy",
    "expert",
    "--env.cameras=[top]",
    "--env.observation_height=48",
    "--env.observation_width=64",
    "--env.render_quality=fast",
    "--env.episode_length=120",
    "--attack.texture_hw=[8,8]",
    "--attack.query.seed_pool_size=2",
    "--attack.query.seeds_per_query=1",
    "--attack.query.eval_n_episodes=1",
    "--attack.query.eval_every=0",
]


def _attack_cmd(out: Path, iterations: int, resume: bool = False, extra: tuple[str, ...] = ()) -> list[str]:
    exe = Path(sys.executable).with_name("lerobot-uao")
    return [
        str(exe),
        "attack",
        *CLI,
        f"--attack.iterations={iterations}",
        f"--output_dir={out}",
        f"--resume={str(resume).lower()}",
        *extra,
    ]


@pytest.mark.slow
def test_cli_attack_killed_then_resumed_gives_the_uninterrupted_patch(tmp_path):
    env = {**os.environ, "MUJOCO_GL": "egl"}
    subprocess.run(
        _attack_cmd(tmp_path / "straight", 4), check=True, env=env, capture_output=True, timeout=600
    )
    # Kill the second run with SIGKILL as soon as its second checkpoint exists.
    proc = subprocess.Popen(
        _attack_cmd(tmp_path / "killed", 4), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    latest = tmp_path / "killed" / "checkpoints" / "latest"
    deadline = time.time() + 300
    while time.time() < deadline and not (latest.exists() and latest.read_text().strip() >= "000002"):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert latest.read_text().strip() in ("000002", "000003")  # killed mid-run, not after it
    # Resumed on the every-step path: how rollouts run is not part of the run's identity, nor of its results.
    every_step = ("--eval.lazy_observations=false",)
    done = subprocess.run(
        _attack_cmd(tmp_path / "killed", 4, resume=True, extra=every_step),
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    a, b = Patch.load(tmp_path / "straight" / "patch"), Patch.load(tmp_path / "killed" / "patch")
    np.testing.assert_array_equal(a.texture, b.texture)
    assert [r["iteration"] for r in read_log(tmp_path / "killed" / "log.jsonl")] == [0, 1, 2, 3]
    metrics = json.loads((tmp_path / "killed" / "patch" / "metrics.json").read_text())
    assert metrics["rows"][0]["victim"] == "expert"


def test_cli_attack_bad_input_is_one_line(tmp_path, capsys):
    from lerobot_uao.cli import main

    out = str(tmp_path / "x")
    assert (
        main(
            [
                "attack",
                *CLI,
                "--attack.weights.traj=0",
                "--attack.weights.task=0",
                "--attack.weights.shake=0",
                "--attack.weights.reg=0",
                f"--output_dir={out}",
            ]
        )
        == 2
    )
    assert "nothing to optimize" in capsys.readouterr().err
    assert main(["attack", *CLI, "--env.radius_m=-0.01", f"--output_dir={out}"]) == 2
    assert "radius_m" in capsys.readouterr().err
    assert main(["attack", "--env.cameras=[top]", f"--output_dir={out}"]) == 2
    assert "No victim given" in capsys.readouterr().err


def test_cli_attack_starts_from_init_patch_resized_to_the_texture(tmp_path):
    """Coarse to fine: a 1x1 patch seeds an 8x8 run. The expert never looks at the pixels and L_reg is
    off, so both probes score the same, ĝ = 0, and plain SGD leaves the start exactly in place."""
    from lerobot_uao.cli import main

    # Dyadic colours: 0.5 + (c - 0.5) is exact in float32, so the start survives δ's round trip bit for bit.
    coarse = Patch(np.array([[[0.875, 0.125, 0.25]]], np.float32)).save(tmp_path / "coarse")
    out = tmp_path / "fine"
    rc = main(
        [
            "attack",
            *CLI,
            "--attack.iterations=1",
            "--attack.optimizer=sgd",
            "--attack.weights.reg=0",
            f"--attack.init_patch={coarse}",
            f"--output_dir={out}",
        ]
    )
    assert rc == 0
    patch = Patch.load(out / "patch")
    assert patch.texture_hw == (8, 8)
    np.testing.assert_array_equal(
        patch.texture, np.broadcast_to([0.875, 0.125, 0.25], (8, 8, 3)).astype(np.float32)
    )
    assert json.loads((out / "attack_config.json").read_text())["attack"]["init_patch"] == str(coarse)


def test_cli_attack_bad_init_patch_names_the_flag(tmp_path, capsys):
    from lerobot_uao.cli import main

    missing = tmp_path / "nope"
    assert main(["attack", *CLI, f"--attack.init_patch={missing}", f"--output_dir={tmp_path / 'x'}"]) == 2
    assert f"`--attack.init_patch={missing}` is not a patch directory" in capsys.readouterr().err


def test_init_texture_of_another_size_is_refused(tmp_path):
    with pytest.raises(AttackError, match=r"`init_texture` is 2x2, but `texture_hw` is 4x4: resize it first"):
        UAOAttack(
            [red_blob_target()], tmp_path, texture_hw=(4, 4), init_texture=np.zeros((2, 2, 3), np.float32)
        )
