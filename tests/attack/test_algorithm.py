"""Algorithm 1 end to end in the real scene: it works, it resumes bit for bit, it refuses bad runs."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

sys.path.insert(0, str(Path(__file__).parent))
from vision_victim import RedBlobVictim  # noqa: E402

from lerobot_uao.attack.algorithm import AttackError, AttackTarget, QueryConfig, UAOAttack, read_log  # noqa: E402
from lerobot_uao.attack.augment import AugmentConfig  # noqa: E402
from lerobot_uao.attack.spsa import SPSAConfig  # noqa: E402
from lerobot_uao.envs.configs import AlohaUAOEnvConfig  # noqa: E402
from lerobot_uao.patch import Patch  # noqa: E402
from lerobot_uao.rollout import EpisodeResult, LocalBackend  # noqa: E402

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
    spsa = SPSAConfig(c0=0.15, c_decay=1.0, lr=0.12, update_rule="adam")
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
        optimizer=spsa,
        iterations=iterations,
        seed=1,
        augment=AugmentConfig(),
        query=q,
        texture_hw=TEXTURE_HW,
        config_record={"test": "red_blob", "iterations": iterations},
        resume=resume,
    )


FIXTURE = Path(__file__).parent / "fixtures" / "spsa_main_red_blob"


def fixture_attack(out: Path, resume: bool = False) -> UAOAttack:
    """The settings main's code ran for `fixtures/spsa_main_red_blob` (see its README.md)."""
    target = AttackTarget(
        "red_blob/transfer_cube/easy",
        RedBlobVictim(EPISODE_LENGTH),
        LocalBackend(env_cfg(False), n_envs=2),
        LocalBackend(env_cfg(True), n_envs=2),
        metadata={"victim": "red_blob", "task": "transfer_cube", "mode": "easy"},
    )
    query = QueryConfig(
        seed_pool_size=4,
        seeds_per_query=3,
        eval_every=3,
        eval_start_seed=500,
        eval_n_episodes=4,
        keep_checkpoints=2,
    )
    return UAOAttack(
        [target],
        out,
        optimizer=SPSAConfig(c0=0.15, c_decay=1.0, lr=0.12, update_rule="adam", n_directions=2),
        iterations=3,
        seed=1,
        augment=AugmentConfig(),
        query=query,
        texture_hw=TEXTURE_HW,
        config_record={"test": "red_blob_fixture", "iterations": 3},
        resume=resume,
    )


def _without_elapsed(records):
    return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in records]


def assert_log_matches_mains(got, want):
    """Every field of main's log lines, equal; the held-out check now logs the evaluation's row, whose
    SR / ΔSR / TD must equal main's numbers (its intervals are new)."""
    assert len(got) == len(want)
    for g, w in zip(_without_elapsed(got), want, strict=True):
        g_held, w_held = g.pop("held_out", None), w.pop("held_out", None)
        assert g == w
        assert (g_held is None) == (w_held is None)
        for name, numbers in (w_held or {}).items():
            assert {k: g_held[name][k] for k in numbers} == numbers
            assert g_held[name]["delta_sr_ci"] is not None


@pytest.mark.slow
def test_spsa_through_the_seam_reproduces_mains_run_bit_for_bit(tmp_path):
    """The seam (ask/tell, every texture of an iteration in one backend run, padded per texture to whole
    batches) gives the patch and the log main's code gave: 3 iterations, 2 directions, 3 seeds per query
    on 2 sub-envs (a padded batch per texture), a held-out check."""
    patch = fixture_attack(tmp_path / "run").run(progress=False)
    np.testing.assert_array_equal(patch.texture, load_file(FIXTURE / "texture.safetensors")["texture"])
    assert_log_matches_mains(read_log(tmp_path / "run" / "log.jsonl"), read_log(FIXTURE / "log.jsonl"))
    assert Patch.load(tmp_path / "run" / "patch").metadata["attack"] == "lerobot-uao SPSA (Algorithm 1)"


@pytest.mark.slow
def test_a_checkpoint_written_before_the_seam_resumes_to_mains_patch(tmp_path):
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    shutil.copytree(FIXTURE / "checkpoint_000002", out / "checkpoints" / "000002")
    (out / "checkpoints" / "latest").write_text("000002")
    assert json.loads((out / "checkpoints" / "000002" / "state.json").read_text())["version"] == "1"
    lines = (FIXTURE / "log.jsonl").read_text().splitlines()
    (out / "log.jsonl").write_text("".join(ln + "\n" for ln in lines[:2]))
    patch = fixture_attack(out, resume=True).run(progress=False)
    np.testing.assert_array_equal(patch.texture, load_file(FIXTURE / "texture.safetensors")["texture"])
    assert_log_matches_mains(read_log(out / "log.jsonl"), read_log(FIXTURE / "log.jsonl"))
    # It now checkpoints in the seam's format.
    assert json.loads((out / "checkpoints" / "000003" / "state.json").read_text())["optimizer"] == "spsa"


def test_an_old_checkpoint_is_not_resumed_by_another_optimizer(tmp_path):
    from lerobot_uao.attack.cmaes import CMAESConfig

    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    shutil.copytree(FIXTURE / "checkpoint_000002", out / "checkpoints" / "000002")
    (out / "checkpoints" / "latest").write_text("000002")
    with pytest.raises(
        AttackError, match=r"checkpoint holds the state of 'spsa'.*--attack.optimizer.type=spsa"
    ):
        UAOAttack(
            [red_blob_target()],
            out,
            optimizer=CMAESConfig(),
            iterations=3,
            texture_hw=TEXTURE_HW,
            resume=True,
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
    record = lambda: json.loads((tmp_path / "resumed" / "attack_config.json").read_text())  # noqa: E731
    make_attack(tmp_path / "resumed", iterations=3, resume=True)  # a resume that never checkpoints ...
    assert record()["iterations"] == 2  # ... leaves the record of the run the log holds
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
            iterations=2,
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
        *extra,
        f"--attack.iterations={iterations}",
        f"--output_dir={out}",
        f"--resume={str(resume).lower()}",
        *extra,
    ]


@pytest.mark.slow
@pytest.mark.parametrize(
    "optimizer",
    [(), ("--attack.optimizer.type=cmaes", "--attack.optimizer.population_size=3")],
    ids=["spsa", "cmaes"],
)
def test_cli_attack_killed_then_resumed_gives_the_uninterrupted_patch(tmp_path, optimizer):
    env = {**os.environ, "MUJOCO_GL": "egl"}
    subprocess.run(
        _attack_cmd(tmp_path / "straight", 4, extra=optimizer),
        check=True,
        env=env,
        capture_output=True,
        timeout=600,
    )
    # Kill the second run with SIGKILL as soon as its second checkpoint exists.
    proc = subprocess.Popen(
        _attack_cmd(tmp_path / "killed", 4, extra=optimizer),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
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
        _attack_cmd(tmp_path / "killed", 4, resume=True, extra=(*optimizer, *every_step)),
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    a, b = Patch.load(tmp_path / "straight" / "patch"), Patch.load(tmp_path / "killed" / "patch")
    np.testing.assert_array_equal(a.texture, b.texture)
    assert not np.all(a.texture == a.texture.flat[0])  # it moved: not a trivially equal grey
    assert _without_elapsed(read_log(tmp_path / "killed" / "log.jsonl")) == _without_elapsed(
        read_log(tmp_path / "straight" / "log.jsonl")
    )
    assert [r["iteration"] for r in read_log(tmp_path / "killed" / "log.jsonl")] == [0, 1, 2, 3]
    name = "cmaes" if optimizer else "spsa"
    assert (
        json.loads((tmp_path / "killed" / "checkpoints" / "000004" / "state.json").read_text())["optimizer"]
        == name
    )
    # The patch's metrics.json is the evaluation's (format, intervals), and a patch repo reads it.
    metrics = json.loads((tmp_path / "killed" / "patch" / "metrics.json").read_text())
    assert metrics["format"] == "lerobot-uao-eval" and metrics["rows"][0]["victim"] == "expert"
    assert metrics["rows"][0]["condition"] == "patch" and metrics["rows"][0]["delta_sr_ci"] is not None
    from lerobot_uao.hub import read_metrics

    assert read_metrics(tmp_path / "killed" / "patch" / "metrics.json")[0]["task"] == "transfer_cube"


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
            "--attack.optimizer.update_rule=sgd",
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


def test_pre_seam_flags_parse_to_the_seam_config(capsys):
    """`--attack.c0=`, `--attack.optimizer=adam` (SPSA's fields before the seam) give the config the new
    spellings give, with a note; `--attack.optimizer=cmaes` is the type; an unknown name lists the known."""
    import draccus

    from lerobot_uao.attack.cmaes import CMAESConfig
    from lerobot_uao.scripts.attack import AttackPipelineConfig, expand_attack_shorthand

    def parse(flags):
        return draccus.parse(
            AttackPipelineConfig, args=["--victim.name=expert", *expand_attack_shorthand(flags)]
        )

    old = parse(["--attack.c0=0.3", "--attack.optimizer=adam", "--attack.lr=0.1", "--attack.iterations=7"])
    assert "is now spelled `--attack.optimizer.c0`" in capsys.readouterr().err
    new = parse(
        ["--attack.optimizer.c0=0.3", "--attack.optimizer.update_rule=adam", "--attack.optimizer.lr=0.1"]
    )
    assert old.attack.optimizer == new.attack.optimizer == SPSAConfig(c0=0.3, update_rule="adam", lr=0.1)
    assert old.attack.iterations == 7 and old.record()["attack"]["optimizer"]["type"] == "spsa"
    cma = parse(["--attack.optimizer=cmaes", "--attack.optimizer.sigma0=0.1"]).attack.optimizer
    assert cma == CMAESConfig(sigma0=0.1)
    with pytest.raises(
        ValueError, match=r"`--attack.optimizer` 'nelder' is not known\. Available: \[.*'cmaes'.*'spsa'"
    ):
        expand_attack_shorthand(["--attack.optimizer=nelder"])


# ---------------------------------------------------------------------------------------------------
# Several targets (victims x tasks x modes): one objective, their mean; each target its own clean cache
# and seeds; the patch card names them all. Fake backends (no rendering), so these run in a second.


class TexturedBackend:
    """Deterministic episodes for one (victim, task, mode): the sphere's colour pulls the arms sideways.

    Clean: seed `s` succeeds iff `s` is in `ok`, the arms move in a straight line. With the sphere, the
    trajectory is shifted by `gain` times the texture's mean red, and an episode of a clean success
    fails when that shift passes `fail_at`. Every call is logged in `calls`.
    """

    def __init__(self, ok, gain, fail_at=0.05, sphere=True, n_envs=1):
        self.ok, self.gain, self.fail_at, self.sphere, self.n_envs = set(ok), gain, fail_at, sphere, n_envs
        self.calls = []

    def episode(self, seed, texture, condition):
        t = np.arange(1, 11, dtype=float)[:, None, None]
        ee = np.concatenate([np.zeros((10, 1, 3)), np.full((10, 1, 3), 0.2)], axis=1) + 0.01 * t * [1, 0, 0]
        shift = 0.0 if texture is None else self.gain * float(np.asarray(texture)[..., 0].mean())
        ee = ee + shift * np.array([0.0, 1.0, 0.0])
        success = seed in self.ok and shift < self.fail_at
        return EpisodeResult(
            seed, success, 10, ee, np.zeros((10, 14)), None, np.zeros(10), np.zeros(10, bool), condition
        )

    def run(self, victim, seeds, reset_options_per_seed=None, condition=None, **_):
        options = reset_options_per_seed or [None] * len(seeds)
        self.calls.append((condition, [int(s) for s in seeds]))
        textures = [None if not self.sphere else np.asarray(o["texture"]) for o in options]
        return [self.episode(int(s), tex, condition) for s, tex in zip(seeds, textures, strict=True)]


def multi_targets():
    """Two victims x two tasks / modes: four targets, each with its own clean successes and sensitivity."""
    specs = {  # name -> (victim, task, mode, clean successes of the pool 0..5, gain)
        "a/transfer_cube/easy": ("a", "transfer_cube", "easy", [0, 2, 4], 0.10),
        "a/transfer_cube/hard": ("a", "transfer_cube", "hard", [1, 3], 0.02),
        "b/insertion/easy": ("b", "insertion", "easy", [0, 1, 2, 3, 4, 5], 0.50),
        "b/insertion/hard": ("b", "insertion", "hard", [5], 0.0),
    }
    targets = []
    for name, (victim, task, mode, ok, gain) in specs.items():
        held_out_ok = list(range(100, 104))  # every held-out seed succeeds clean
        clean = TexturedBackend([*ok, *held_out_ok], gain, sphere=False)
        adv = TexturedBackend([*ok, *held_out_ok], gain)
        targets.append(AttackTarget(name, victim, clean, adv, {"victim": victim, "task": task, "mode": mode}))
    return targets


def multi_attack(out, targets, iterations=2):
    return UAOAttack(
        targets,
        out,
        optimizer=SPSAConfig(c0=0.3, lr=0.1, update_rule="adam", c_decay=1.0),
        iterations=iterations,
        seed=3,
        query=QueryConfig(
            seed_pool_start=0,
            seed_pool_size=6,
            seeds_per_query=2,
            eval_every=1,
            eval_start_seed=100,
            eval_n_episodes=4,
        ),
        texture_hw=(1, 1),
        config_record={"test": "multi-target", "iterations": iterations},
    )


def test_multi_target_objective_is_the_mean_over_targets_each_with_its_own_clean_cache_and_seeds(tmp_path):
    targets = multi_targets()
    attack = multi_attack(tmp_path / "run", targets)
    attack.run(progress=False)
    records = read_log(attack.log_path)
    assert len(records) == 2
    for record in records:
        assert set(record["targets"]) == {t.name for t in targets}
        for label, key in (("plus", "losses_plus"), ("minus", "losses_minus")):
            per_target = [record["targets"][t.name][label][0]["objective"] for t in targets]
            # The objective told to SPSA is the plain mean over the four targets, not over their episodes.
            assert record[key] == [float(np.mean(per_target))]
            assert len(set(per_target)) > 1  # the targets do disagree (else the mean proves nothing)
        for t in targets:
            seeds = record["targets"][t.name]["seeds"]
            # Each target draws its seeds from its own clean successes (b/insertion/hard has one).
            assert set(seeds) <= t.clean.ok and len(seeds) == min(2, len(t.clean.ok & set(range(6))))
            assert record["targets"][t.name]["plus"][0]["n_pairs"] == len(seeds)
    # Clean rollouts ran once per target: its pool (prepare) and its held-out seeds, never again.
    for t in targets:
        assert t.clean.calls == [("clean", list(range(6))), ("clean", [100, 101, 102, 103])]
        # Adversarial runs: one per iteration (both probes in one run) and one per held-out check.
        assert [c for c, _ in t.adversarial.calls] == ["patch"] * 4
    # The held-out check has a row per target, and the patch card names every victim, task and mode.
    held = records[-1]["held_out"]
    assert set(held) == {t.name for t in targets}
    meta = Patch.load(attack.patch_dir).metadata
    assert meta["targets"] == [t.name for t in targets]
    assert (meta["victims"], meta["tasks"], meta["modes"]) == (
        ["a", "b"],
        ["insertion", "transfer_cube"],
        ["easy", "hard"],
    )


def test_multi_target_objective_recomputed_from_the_episodes(tmp_path):
    """The loss a probe gets is the mean over targets of `objective(clean, adv, δ)` on that target's
    iteration seeds, recomputed here from the fake episodes."""
    from lerobot_uao.attack.losses import objective
    from lerobot_uao.attack.optimizer import Query

    targets = multi_targets()
    attack = multi_attack(tmp_path / "run", targets, iterations=1)
    attack.prepare()
    textures = np.array([np.full((1, 1, 3), 0.9), np.full((1, 1, 3), 0.1)])
    query = Query(0, 7, textures, ("plus", "minus"))
    scored = attack.score_rollouts(query)
    draws = attack._draw(7)
    for i, texture in enumerate(textures):
        per_target = []
        for t in targets:
            seeds, augs = draws[t.name]
            clean = [t.clean.episode(s, None, "clean") for s in seeds]
            adv = [
                t.adversarial.episode(s, np.asarray(a.apply_to_texture(texture)), "patch")
                for s, a in zip(seeds, augs, strict=True)
            ]
            pairs = [(c, a) for c, a in zip(clean, adv, strict=True) if c.success]
            per_target.append(
                objective(
                    [c for c, _ in pairs], [a for _, a in pairs], texture - 0.5, attack.weights
                ).objective
            )
        assert scored.feedback.losses[i] == pytest.approx(float(np.mean(per_target)), abs=1e-12)
    # The red probe hurts the sensitive targets, the dark one barely: the mean sees the difference.
    assert scored.feedback.losses[0] < scored.feedback.losses[1]


def test_patch_card_of_a_multi_target_patch_lists_victims_tasks_and_modes(tmp_path):
    from lerobot_uao.hub import render_model_card

    attack = multi_attack(tmp_path / "run", multi_targets(), iterations=1)
    attack.run(progress=False)
    card = render_model_card(attack.patch_dir)
    assert "- **Victims**: `a`, `b`" in card
    assert "- **Tasks**: `insertion`, `transfer_cube`" in card
    assert "- **Modes**: `easy`, `hard`" in card
