"""Local 1 worker vs Ray 1 and 2 workers on this machine: `eval`, one SPSA iteration, Ray's overhead.

Everything is measured in one run, on a local Ray cluster this script starts (loopback only) and shuts
down, with the scripted expert (no policy cost: the rollouts' physics and rendering are what is timed)
in a small scene (one 48x64 camera, fast rendering, the UAO in view):

- `eval`: :func:`lerobot_uao.evaluate.run_evaluation` of one task, clean + random-texture rows over
  `--episodes` seeds (envs are built per run, as `lerobot-uao eval` does, so their start-up counts);
- one SPSA iteration: :meth:`UAOAttack.step` (2 probes x `--seeds-per-query` episodes, clean runs
  cached), after one warm-up iteration;
- Ray's per-iteration overhead: Ray with 1 worker minus local with 1 worker (same episodes, same
  single process stepping them: what is left is scheduling, shipping textures and results).

Every backend returns the same episodes (checked here too), so the times compare like for like.
On a 2-core machine two workers share the cores with the driver; a speed-up below 2 measures that.

Repetitions are interleaved (local, ray x1, ray x2, local, ...) and medians reported, so a load change
on a shared machine hits every setting alike; the single runs are printed too.

Usage: `python benchmarks/ray_speedup.py [--episodes 8] [--seeds-per-query 4] [--repeats 3]`
"""

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path

# Software OpenGL (Mesa llvmpipe, what CPU-only machines render with): its rasterizer threads cost more
# than they save at 48x64 (measured: 8 episodes 6.4 s with them, 4.4 s without) and make a process's
# speed depend on what else runs. 0 renders in the calling thread, in this process and in the workers
# (they inherit the environment). No effect on GPU (EGL) rendering.
os.environ.setdefault("LP_NUM_THREADS", "0")

import numpy as np  # noqa: E402
import ray  # noqa: E402
import torch  # noqa: E402

import lerobot_uao  # noqa: F401  (MUJOCO_GL=egl)
from lerobot_uao.attack.algorithm import AttackTarget, QueryConfig, UAOAttack  # noqa: E402
from lerobot_uao.attack.augment import AugmentConfig  # noqa: E402
from lerobot_uao.attack.spsa import SPSAConfig  # noqa: E402
from lerobot_uao.backends import VictimSpec  # noqa: E402
from lerobot_uao.backends.ray_backend import RayBackend, RayWorkerPool  # noqa: E402
from lerobot_uao.envs.configs import AlohaUAOEnvConfig  # noqa: E402
from lerobot_uao.evaluate import run_evaluation, study_grid  # noqa: E402
from lerobot_uao.rollout import LocalBackend, seeds_from  # noqa: E402
from lerobot_uao.victims import VictimConfig  # noqa: E402


def env_cfg(args, sphere: bool) -> AlohaUAOEnvConfig:
    return AlohaUAOEnvConfig(
        task="transfer_cube",
        cameras=["top"],
        observation_height=48,
        observation_width=64,
        render_quality="fast",
        episode_length=args.episode_length,
        sphere=sphere,
        min_visible_cameras=1,
    )


def time_eval(args, victim, make_backend):
    grid = study_grid(["transfer_cube"], ["easy"], ["clean", "random"], cameras=["top"], random_seed=0)
    t0 = time.perf_counter()
    results = run_evaluation(
        env_cfg(args, False), victim, grid, seeds_from(1000, args.episodes), make_backend=make_backend
    )
    wall = time.perf_counter() - t0
    return wall, [
        (e.seed, e.clean_success, e.adv_success, repr(e.td)) for r in results.rows for e in r.episodes
    ]


def new_attack(args, victim, make_backend, out: Path) -> UAOAttack:
    """One target; `prepare` (the cached clean rollouts) and one warm-up iteration already run."""
    target = AttackTarget(
        "expert/transfer_cube/easy",
        victim,
        make_backend(env_cfg(args, False), 1, False),
        make_backend(env_cfg(args, True), 1, False),
    )
    query = QueryConfig(
        seed_pool_size=args.seeds_per_query, seeds_per_query=args.seeds_per_query, eval_every=0
    )
    attack = UAOAttack(
        [target], out, optimizer=SPSAConfig(), iterations=args.repeats + 1, seed=0, query=query
    )
    attack.prepare()
    attack.step()  # warm-up: builds the sphere envs
    return attack


def time_short_items(args, victim, make_backend, n_items: int = 32) -> float:
    """Seconds for `n_items` one-step episodes (textures as the attack sends them): mostly dispatch."""
    cfg = dataclasses.replace(env_cfg(args, True), episode_length=1)
    texture = np.random.default_rng(0).random((128, 128, 3))
    augs = AugmentConfig().sample_batch(np.random.default_rng(1), n_items, texture_w=128)
    options = [a.reset_options(texture, deferred=True) for a in augs]
    with make_backend(cfg, 1, False) as backend:
        backend.run(victim, [0])  # builds the env
        t0 = time.perf_counter()
        backend.run(victim, list(range(n_items)), options)
        return time.perf_counter() - t0


def cpu_seconds(pool) -> float:
    """CPU seconds used so far by the rollout processes: this one (local) or the pool's workers."""
    if pool is None:
        return time.process_time()
    return float(sum(ray.get([a.cpu_seconds.remote() for a in pool.actors])))


def paper_scene_step_seconds(steps: int) -> float:
    """Seconds per control step of the paper's scene (3 cameras, 480x640, faithful, the UAO), expert."""
    cfg = AlohaUAOEnvConfig(task="transfer_cube", episode_length=steps, sphere=True)
    victim = VictimSpec(VictimConfig(name="expert", expert_plan_length=400), cfg)()
    with LocalBackend(cfg) as backend:
        _ = backend.env  # built outside the timing
        t0 = time.perf_counter()
        (result,) = backend.run(victim, [0])
        return (time.perf_counter() - t0) / result.n_steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=8, help="eval seeds (per row)")
    ap.add_argument("--seeds-per-query", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repetitions; medians are reported")
    ap.add_argument("--episode-length", type=int, default=100, help=">= 100: the scripted plan's length")
    ap.add_argument("--paper-steps", type=int, default=40, help="steps timed in the paper's scene (0: skip)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(
        f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start, "
        f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}"
    )
    # 3 logical CPUs: the 1- and 2-worker pools live side by side (used one at a time, on 2 cores).
    # Ray nices its workers (15) by default; 0 here, like the local baseline, for a fair comparison.
    ray.init(
        num_cpus=3,
        object_store_memory=200 * 1024**2,
        include_dashboard=False,
        log_to_driver=False,
        _system_config={"worker_niceness": 0},
    )
    spec = VictimSpec(
        VictimConfig(name="expert", expert_plan_length=args.episode_length), env_cfg(args, True)
    )
    names = ("local x1", "ray x1", "ray x2")
    evals: dict[str, list[float]] = {n: [] for n in names}
    iters: dict[str, list[float]] = {n: [] for n in names}
    short: dict[str, list[float]] = {n: [] for n in names[:2]}
    answers: dict[tuple[str, str], list] = {}
    cores: dict[tuple[str, str], list[float]] = {(k, n): [] for k in ("eval", "spsa") for n in names}
    try:
        with tempfile.TemporaryDirectory() as tmp, RayWorkerPool(1) as pool1, RayWorkerPool(2) as pool2:
            setups = {"local x1": (spec(), LocalBackend)}
            for name, pool in (("ray x1", pool1), ("ray x2", pool2)):
                setups[name] = (
                    pool.remote_victim(spec),
                    lambda cfg, n_envs, use_async, pool=pool: RayBackend(cfg, n_envs=n_envs, workers=pool),
                )
            attacks = {
                n: new_attack(args, v, make, Path(tmp) / n.replace(" ", ""))
                for n, (v, make) in setups.items()
            }
            pools = {"local x1": None, "ray x1": pool1, "ray x2": pool2}
            for _ in range(args.repeats):
                for name, (victim, make) in setups.items():
                    cpu0 = cpu_seconds(pools[name])
                    wall, answer = time_eval(args, victim, make)
                    evals[name].append(wall)
                    cores[("eval", name)].append((cpu_seconds(pools[name]) - cpu0) / wall)
                    answers[("eval", name)] = answer
                for name in short:
                    short[name].append(time_short_items(args, *setups[name]))
                for name, attack in attacks.items():
                    cpu0, t0 = cpu_seconds(pools[name]), time.perf_counter()
                    record = attack.step()
                    iters[name].append(time.perf_counter() - t0)
                    cores[("spsa", name)].append((cpu_seconds(pools[name]) - cpu0) / iters[name][-1])
                    answers.setdefault(("spsa", name), []).append(
                        record.step["losses_plus"] + record.step["losses_minus"]
                    )
    finally:
        ray.shutdown()
    paper_step_s = paper_scene_step_seconds(args.paper_steps) if args.paper_steps else None
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    for kind in ("eval", "spsa"):
        same = all(answers[(kind, n)] == answers[(kind, "local x1")] for n in names)
        print(f"{kind}: Ray results equal the local ones: {same}")
    ev = {n: float(np.median(v)) for n, v in evals.items()}
    it = {n: float(np.median(v)) for n, v in iters.items()}
    n_eval, n_iter = 2 * args.episodes, 2 * args.seeds_per_query
    print(
        f"\neval: {n_eval} episodes (clean + random texture x {args.episodes} seeds, <= {args.episode_length} steps), median of {args.repeats}"
    )
    for n in names:
        print(
            f"  {n:<9} {ev[n]:7.2f} s   {ev[n] / n_eval:6.3f} s/episode   cores used "
            f"{np.median(cores[('eval', n)]):.2f}   runs {[round(x, 2) for x in evals[n]]}"
        )
    print(
        f"  speed-up local x1 -> ray x2: {ev['local x1'] / ev['ray x2']:.2f}x (envs are built per eval row, on every worker)"
    )
    print(
        f"\none SPSA iteration: {n_iter} episodes (2 probes x {args.seeds_per_query} seeds), median of {args.repeats}"
    )
    for n in names:
        print(
            f"  {n:<9} {it[n]:7.2f} s   {it[n] / n_iter:6.3f} s/episode   cores used "
            f"{np.median(cores[('spsa', n)]):.2f}   runs {[round(x, 2) for x in iters[n]]}"
        )
    print(f"  speed-up local x1 -> ray x2: {it['local x1'] / it['ray x2']:.2f}x")
    overhead = it["ray x1"] - it["local x1"]
    print(
        f"  Ray overhead per iteration (ray x1 - local x1): {overhead:+.3f} s = {overhead / it['local x1']:+.1%} "
        f"of the local iteration ({overhead / n_iter * 1e3:+.0f} ms per episode)"
    )
    per_item = (np.median(short["ray x1"]) - np.median(short["local x1"])) / 32
    print(
        f"  Ray overhead per work item, from 32 one-step episodes (ray x1 - local x1): {per_item * 1e3:+.1f} ms "
        f"-> {per_item * n_iter:+.3f} s per iteration of {n_iter} items"
    )
    if paper_step_s is not None:
        print(
            f"\nthe paper's scene (3 cameras 480x640 faithful, expert) on this CPU: {paper_step_s * 1e3:.0f} ms/step, "
            f"{paper_step_s * 400:.0f} s per 400-step episode"
        )


if __name__ == "__main__":
    main()
