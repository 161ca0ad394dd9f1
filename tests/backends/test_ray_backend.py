"""The Ray backend on a local 2-CPU Ray cluster: same episodes as LocalBackend, dead workers replaced.

One cluster and one 2-worker pool for the module (started here, shut down at the end); tiny scenes.
"""

import json
import os
import sys
import threading
from functools import partial
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")
# One xdist worker runs the whole module: its cluster and pool are module fixtures, started once.
pytestmark = pytest.mark.xdist_group("ray")
TESTS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(TESTS / "attack"))  # vision_victim, as tests/attack/test_algorithm.py does

from ray_helpers import CrashingFactory, unbuildable  # noqa: E402
from tiny_policies import env_cfg, save_tiny_act  # noqa: E402
from vision_victim import RedBlobVictim  # noqa: E402

from lerobot_uao.attack.algorithm import AttackTarget, QueryConfig, UAOAttack, read_log  # noqa: E402
from lerobot_uao.attack.augment import Augmentation, AugmentConfig, AugmentedTexture  # noqa: E402
from lerobot_uao.attack.spsa import SPSAConfig  # noqa: E402
from lerobot_uao.backends import VictimSpec  # noqa: E402
from lerobot_uao.backends.ray_backend import (  # noqa: E402
    RayBackend,
    RayWorkerPool,
    WorkerLostError,
    WorkerStartError,
    _TextureShare,
)
from lerobot_uao.envs.configs import AlohaUAOEnvConfig  # noqa: E402
from lerobot_uao.rollout import FrameRecorder, LocalBackend  # noqa: E402
from lerobot_uao.victims import VictimConfig, VictimError, resolve_policy_path  # noqa: E402

EXPERT_STEPS = 100  # the scripted plan needs >= 100 steps; transfer_cube succeeds at ~step 67
RED_BLOB_STEPS = 150  # the attack test's victim: its plan succeeds at ~step 98 at this length
RED_BLOB_TEXTURE_HW = (4, 4)


@pytest.fixture(scope="module")
def ray_cluster():
    # Workers import the test helpers (ray_helpers, tiny_policies, vision_victim) from here.
    paths = [str(TESTS), str(TESTS / "backends"), str(TESTS / "attack")]
    ray.init(
        num_cpus=2,
        object_store_memory=200 * 1024**2,
        include_dashboard=False,
        runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(paths)}},
    )
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def workers(ray_cluster):
    # Half a CPU each: the eval CLI test starts a second pool of two next to this one.
    pool = RayWorkerPool(n_workers=2, cpus_per_worker=0.5)
    yield pool
    pool.close()


def expert_env(**kw):
    return env_cfg(task="transfer_cube", episode_length=EXPERT_STEPS, sphere=True, **kw)


def expert_spec(cfg):
    return VictimSpec(VictimConfig(name="expert"), cfg)


@pytest.fixture(scope="module")
def expert_local():
    """LocalBackend(n_envs=1) results of the expert on seeds 0..7 (the reference of several tests)."""
    cfg = expert_env()
    with LocalBackend(cfg) as backend:
        return backend.run(expert_spec(cfg)(), list(range(8)))


def assert_same_episodes(local, remote):
    assert [r.seed for r in remote] == [r.seed for r in local]
    for a, b in zip(local, remote, strict=True):
        assert (b.success, b.n_steps, b.condition, b.victim) == (a.success, a.n_steps, a.condition, a.victim)
        np.testing.assert_array_equal(b.actions, a.actions)  # bit for bit
        np.testing.assert_array_equal(b.ee_pos, a.ee_pos)
        np.testing.assert_array_equal(b.states, a.states)
        np.testing.assert_array_equal(b.rewards, a.rewards)
        np.testing.assert_array_equal(b.step_success, a.step_success)
        np.testing.assert_array_equal(b.object_poses, a.object_poses)
        np.testing.assert_array_equal(b.sphere_pos_m, a.sphere_pos_m)
        assert b.sphere_visible == a.sphere_visible


def test_expert_equals_local_seed_for_seed_with_per_seed_options(workers):
    cfg = expert_env()
    rng = np.random.default_rng(0)
    tex_a, tex_b = rng.random((128, 128, 3)), rng.random((128, 128, 3))
    augs = AugmentConfig().sample_batch(rng, 2, texture_w=128)
    seeds = [3, 4, 3, 5, 6]  # a repeated seed, under another texture
    options = [
        augs[0].reset_options(tex_a, deferred=True),
        {"texture": tex_a},
        None,
        {"texture": tex_b, "sphere_scale": 1.1},
        augs[1].reset_options(tex_a, deferred=True),
    ]
    with LocalBackend(cfg) as backend:
        local = backend.run(expert_spec(cfg)(), seeds, options, condition="uao")
    with RayBackend(cfg, workers=workers) as backend:
        remote = backend.run(workers.remote_victim(expert_spec(cfg)), seeds, options, condition="uao")
    assert_same_episodes(local, remote)
    assert all(r.sphere_pos_m is not None for r in remote) and any(r.success for r in remote)


def test_tiny_act_equals_local_bit_for_bit_in_padded_batches(workers, tmp_path):
    # A vision policy (the texture changes its actions), 2 sub-envs per work item, a padded last item.
    ckpt = save_tiny_act(tmp_path / "act", cameras=("top",), seed=0)
    cfg = env_cfg(sphere=True)
    spec = VictimSpec(VictimConfig(), cfg, resolve_policy_path(ckpt))
    rng = np.random.default_rng(1)
    tex = rng.random((128, 128, 3))
    aug = AugmentConfig().sample(rng, texture_w=128)
    seeds = [10, 11, 12]
    options = [{"texture": tex}, aug.reset_options(tex, deferred=True), None]  # seed 12: the base texture
    black = np.zeros((128, 128, 3))
    # Locally every observation rendered and preprocessed; on the workers lazily, with an observer
    # replayed here that wants the frames of episode 1 only.
    with LocalBackend(cfg, n_envs=2, lazy_observations=False) as backend:
        backend.set_texture(black)
        local = backend.run(spec(), seeds, options, record_frames=True)
    steps = []

    class Observer(FrameRecorder):
        def on_step(self, record):
            steps.append((record.episode, record.step, record.frames is not None))
            super().on_step(record)

    with RayBackend(cfg, spec, n_envs=2, workers=workers) as backend:
        assert backend.lazy_observations
        backend.set_texture(black)
        remote = backend.run(None, seeds, options, observer=Observer(episodes=[1]))
        assert backend.victim.name == local[0].victim
    assert_same_episodes(local, remote)
    assert not np.array_equal(remote[0].actions, remote[2].actions)  # the textures mattered
    assert sorted(steps) == [(e, t, e == 1) for e in range(3) for t in range(local[e].n_steps)]
    np.testing.assert_array_equal(remote[1].frames["top"], local[1].frames["top"])
    assert remote[0].frames is None and remote[2].frames is None


def test_worker_that_dies_mid_episode_is_replaced_and_its_item_rerun(workers, expert_local, tmp_path):
    cfg = expert_env()
    restarts, reruns = workers.restarts, workers.reruns
    factory = CrashingFactory(expert_spec(cfg), str(tmp_path), crashes=1, at_step=10)
    with RayBackend(cfg, workers=workers) as backend:
        remote = backend.run(workers.remote_victim(factory), list(range(8)))
    assert len(list(tmp_path.glob("crash-*"))) == 1  # one worker process did die
    assert (workers.restarts - restarts, workers.reruns - reruns) == (1, 1)
    assert_same_episodes(expert_local, remote)  # no seed lost, none counted twice


def test_worker_killed_from_outside_mid_run_loses_no_query(workers, expert_local):
    cfg = expert_env()
    restarts, reruns = workers.restarts, workers.reruns
    victim = workers.remote_victim(expert_spec(cfg))
    killer = threading.Timer(0.8, lambda: ray.kill(workers.actors[0], no_restart=True))
    with RayBackend(cfg, workers=workers) as backend:
        killer.start()
        remote = backend.run(victim, list(range(8)))
    killer.join()
    assert (workers.restarts - restarts, workers.reruns - reruns) == (1, 1)
    assert_same_episodes(expert_local, remote)


def test_an_item_that_keeps_losing_its_worker_fails_after_max_retries(workers, tmp_path):
    cfg = expert_env()
    saved = workers.max_retries
    workers.max_retries = 1
    try:
        victim = workers.remote_victim(CrashingFactory(expert_spec(cfg), str(tmp_path), crashes=99))
        with (
            RayBackend(cfg, workers=workers) as backend,
            pytest.raises(WorkerLostError, match="lost its worker 2 times"),
        ):
            backend.run(victim, [0])
    finally:
        workers.max_retries = saved
    assert len(list(tmp_path.glob("crash-*"))) == 2
    assert len(set(ray.get([a.pid.remote() for a in workers.actors]))) == 2  # both workers alive again


def test_errors_inside_a_worker_are_raised_as_they_are_not_retried(workers):
    restarts = workers.restarts
    with pytest.raises(VictimError, match="raised on a worker"):
        workers.remote_victim(unbuildable)
    cfg = expert_env()
    with RayBackend(cfg, expert_spec(cfg), workers=workers) as backend:
        with pytest.raises(ValueError, match="texture"):
            backend.run(None, [0], [{"texture": np.ones((4, 4, 3))}])  # wrong size: the env refuses it
        with pytest.raises(ValueError, match=r"reset_options_per_seed\[0\]` has unknown keys \['colour'\]"):
            backend.run(None, [0], [{"colour": 1}])  # checked here, before any worker
        with pytest.raises(ValueError, match="builds 'expert'"):
            backend.run(type("V", (), {"name": "someone_else"})(), [0])
    with RayBackend(cfg, workers=workers) as backend, pytest.raises(ValueError, match="live victim"):
        backend.run(expert_spec(cfg)(), [0])
    assert workers.restarts == restarts


def test_each_texture_is_put_once_per_run(ray_cluster):
    rng = np.random.default_rng(2)
    tex, other = rng.random((8, 8, 3)), rng.random((8, 8, 3))
    augs = [Augmentation(shift_cols=k) for k in range(4)]
    share = _TextureShare()
    shipped = [share.swap(a.reset_options(tex, deferred=True)) for a in augs]
    shipped += [
        share.swap({"texture": tex}),
        share.swap({"texture": tex.copy()}),
        share.swap({"texture": other}),
    ]
    assert len(share.refs) == 2  # tex (by identity, then by content) and other
    assert {s["texture"].base_texture.index for s in shipped[:4]} == {0}
    assert [s["texture"].index for s in shipped[4:]] == [0, 0, 1]
    np.testing.assert_array_equal(ray.get(share.refs[0]), tex)
    assert (
        isinstance(shipped[0]["texture"], AugmentedTexture) and shipped[0]["texture"].augmentation == augs[0]
    )


def _red_blob_attack(out: Path, victim, clean, adversarial) -> UAOAttack:
    """tests/attack/test_algorithm.py's attack (a vision victim in the real scene), 2 iterations."""
    target = AttackTarget("red_blob/transfer_cube/easy", victim, clean, adversarial)
    spsa = SPSAConfig(c0=0.15, c_decay=1.0, lr=0.12, update_rule="adam")
    query = QueryConfig(
        seed_pool_size=4, seeds_per_query=2, eval_every=0, eval_start_seed=500, eval_n_episodes=6
    )
    return UAOAttack(
        [target],
        out,
        optimizer=spsa,
        iterations=2,
        seed=1,
        augment=AugmentConfig(),
        query=query,
        texture_hw=RED_BLOB_TEXTURE_HW,
    )


def red_blob_env(sphere: bool) -> AlohaUAOEnvConfig:
    return AlohaUAOEnvConfig(
        task="transfer_cube",
        cameras=["top"],
        observation_height=96,  # the red-blob perception is calibrated at 96x128
        observation_width=128,
        render_quality="fast",
        episode_length=RED_BLOB_STEPS,
        sphere=sphere,
        min_visible_cameras=1,
        texture_hw=list(RED_BLOB_TEXTURE_HW),
    )


def test_uao_attack_two_iterations_same_log_and_patch_as_local(workers, tmp_path):
    local_backends = (LocalBackend(red_blob_env(False)), LocalBackend(red_blob_env(True)))
    local = _red_blob_attack(tmp_path / "local", RedBlobVictim(RED_BLOB_STEPS), *local_backends)
    local_patch = local.run(progress=False)
    victim = workers.remote_victim(partial(RedBlobVictim, RED_BLOB_STEPS))
    ray_backends = (
        RayBackend(red_blob_env(False), workers=workers),
        RayBackend(red_blob_env(True), workers=workers),
    )
    remote_patch = _red_blob_attack(tmp_path / "ray", victim, *ray_backends).run(progress=False)
    for backend in (*local_backends, *ray_backends):
        backend.close()
    np.testing.assert_array_equal(remote_patch.texture, local_patch.texture)
    strip = lambda rs: [{k: v for k, v in r.items() if k != "elapsed_s"} for r in rs]  # noqa: E731
    log_local, log_ray = read_log(tmp_path / "local" / "log.jsonl"), read_log(tmp_path / "ray" / "log.jsonl")
    assert [r["iteration"] for r in log_ray] == [0, 1]
    assert strip(log_ray) == strip(log_local)
    assert len({r["losses_plus"][0] for r in log_ray} | {r["losses_minus"][0] for r in log_ray}) > 1


def test_eval_cli_on_ray_writes_the_local_metrics(ray_cluster, tmp_path):
    from tiny_policies import H, W

    from lerobot_uao.cli import main

    ckpt = save_tiny_act(tmp_path / "act", cameras=("top",), seed=0)
    common = [
        "eval",
        f"--policy.path={ckpt}",
        "--env.cameras=[top]",
        f"--env.observation_height={H}",
        f"--env.observation_width={W}",
        "--env.render_quality=fast",
        "--env.episode_length=20",
        "--conditions=[clean,random]",
        "--eval.n_episodes=3",
        "--eval.batch_size=1",
        "--eval.n_videos=0",
    ]
    assert main([*common, f"--output_dir={tmp_path / 'local'}"]) == 0
    # Its own pool of 2 workers, next to the module's on the 2-CPU cluster: half a CPU each.
    ray_flags = ["--backend=ray", "--backend.n_workers=2", "--backend.cpus_per_worker=0.5"]
    assert main([*common, f"--output_dir={tmp_path / 'ray'}", *ray_flags]) == 0
    untimed = lambda rows: [{k: v for k, v in r.items() if not k.endswith("_s")} for r in rows]  # noqa: E731
    local, remote = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("local", "ray"))
    assert untimed(remote["rows"]) == untimed(local["rows"])
    assert remote["averages"] == local["averages"]
    assert remote["rows"][0]["td"] is not None and remote["rows"][0]["td"] > 0  # the sphere moved ACT


def test_workers_the_cluster_has_no_room_for_fail_fast_naming_the_flags(ray_cluster):
    with pytest.raises(
        WorkerStartError, match=r"did not start within 2 s: each asks for 8 CPU.*backend.cpus_per_worker"
    ):
        RayWorkerPool(n_workers=1, cpus_per_worker=8, start_timeout_s=2)


def test_export_cli_on_ray_writes_the_local_dataset(ray_cluster, tmp_path):
    from lerobot_uao import export as ex
    from lerobot_uao.cli import main

    flags = [
        "export",
        "--policy=expert",
        "--victim.expert_plan_length=100",
        "--env.cameras=[top]",
        "--env.observation_height=48",
        "--env.observation_width=64",
        "--env.render_quality=fast",
        "--env.episode_length=25",
        "--dataset.repo_id=me/uao-test",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",
    ]
    ray_flags = ["--backend=ray", "--backend.n_workers=2", "--backend.cpus_per_worker=0.5"]
    assert main([*flags, f"--dataset.root={tmp_path / 'local'}"]) == 0
    assert main([*flags, f"--dataset.root={tmp_path / 'ray'}", *ray_flags]) == 0
    keys = ("uao/seed", "uao/condition", "uao/success", "uao/td", "uao/sum_reward", "length")
    rows = {d: [[r[k] for k in keys] for r in ex.read_episodes(tmp_path / d)] for d in ("local", "ray")}
    assert rows["ray"] == rows["local"] and len(rows["ray"]) == 4
    actions = {
        d: np.stack(ex.load_dataset("me/uao-test", root=tmp_path / d).hf_dataset["action"])
        for d in ("local", "ray")
    }
    np.testing.assert_array_equal(actions["ray"], actions["local"])
