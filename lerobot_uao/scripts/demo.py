"""`lerobot-uao demo` (`make demo`): the main job on the embedded defaults, in about 10 minutes on a 2-core CPU.

Three steps, each the real subcommand with small settings:

1. `lerobot-uao attack`: a short SPSA run against the shipped ACT victim (`--policy act-aloha-uao`,
   trained in this repository, see `lerobot_uao/checkpoints/act-aloha-uao/`) on `transfer_cube`, Easy,
   in the scene it was trained in (top camera, 120x160, fast rendering);
2. `lerobot-uao eval`: clean vs random-texture sphere vs the new patch on held-out seeds (lerobot-eval's
   seeds 1000+, never used by the attack), paired by seed;
3. the report: `OUTPUT_DIR/report.md` -- the table, the attack's loss curve, the eval plots and the
   side-by-side clean | adversarial videos (eval's `report.html` shows them inline).

The demo's attack is short (a few iterations, an 8x8 texture, Adam on the SPSA estimate): it shows the
pipeline end to end, not the attack's strength; `configs/experiments/` and `results/` hold the studies.

Usage examples:

```shell
lerobot-uao demo
lerobot-uao demo --iterations=20 --n_episodes=20 --output_dir=outputs/demo/longer
lerobot-uao demo --victim=expert          # the scripted, non-visual control instead
```
"""

import datetime as dt
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from lerobot.configs import parser

from lerobot_uao.scripts.common import exit_on_user_error


@dataclass
class DemoConfig:
    """`lerobot-uao demo`."""

    # The victim: a shorthand (act-aloha-uao, expert, pi0) or a checkpoint directory / Hub id.
    victim: str = "act-aloha-uao"
    task: str = "transfer_cube"
    mode: str = "easy"
    # SPSA iterations of the short attack.
    iterations: int = 10
    # Seeds per SPSA query (each iteration rolls out 2 x this many adversarial episodes).
    seeds_per_query: int = 2
    # Texture size [height, width]: small, so that a few SPSA iterations move it.
    texture_hw: tuple[int, int] = (8, 8)
    # Held-out episodes per condition in the evaluation (lerobot-eval's seeds `seed`, `seed`+1, ...).
    n_episodes: int = 10
    seed: int = 1000
    # Sub-envs stepped together (in worker processes when > 1).
    batch_size: int = 2
    # Where everything goes (default outputs/demo/<date>/<time>_demo).
    output_dir: str | None = None

    def __post_init__(self):
        for name in ("iterations", "seeds_per_query", "n_episodes", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)!r}.")


def _victim_flags(victim: str) -> list[str]:
    from lerobot_uao.victims import SHORTHANDS

    return [f"--policy={victim}"] if victim in SHORTHANDS else [f"--policy.path={victim}"]


def _run(command: str, argv: list[str]) -> None:
    from lerobot_uao.cli import main as cli_main

    print(f"\n$ lerobot-uao {command} {' '.join(argv)}", flush=True)
    rc = cli_main([command, *argv])
    if rc:
        raise SystemExit(f"error: `lerobot-uao {command}` failed (exit code {rc}); see its output above.")


@parser.wrap()
def demo_main(cfg: DemoConfig) -> int:
    """Entry point of `lerobot-uao demo`."""
    now = dt.datetime.now()
    out = Path(cfg.output_dir or f"outputs/demo/{now:%Y-%m-%d}/{now:%H-%M-%S}_demo")
    out.mkdir(parents=True, exist_ok=True)
    victim = _victim_flags(cfg.victim)
    scene = [f"--env.task={cfg.task}", f"--env.mode={cfg.mode}"]
    rollouts = [
        f"--eval.batch_size={cfg.batch_size}",
        f"--eval.use_async_envs={str(cfg.batch_size > 1).lower()}",
    ]
    t0 = time.perf_counter()
    _run(
        "attack",
        [
            *victim,
            *scene,
            f"--attack.iterations={cfg.iterations}",
            f"--attack.texture_hw=[{cfg.texture_hw[0]},{cfg.texture_hw[1]}]",
            # Adam on the SPSA estimate with a large probe: moves an 8x8 texture in a few iterations
            # (the paper's SGD, c0 = 0.01, needs hundreds).
            "--attack.optimizer.update_rule=adam",
            "--attack.optimizer.c0=0.3",
            "--attack.optimizer.c_min=0.05",
            "--attack.optimizer.lr=0.1",
            f"--attack.query.seeds_per_query={cfg.seeds_per_query}",
            f"--attack.query.seed_pool_size={4 * cfg.seeds_per_query}",
            "--attack.query.eval_every=0",
            "--attack.query.eval_n_episodes=2",
            *rollouts,
            f"--output_dir={out / 'attack'}",
        ],
    )
    t_attack = time.perf_counter() - t0
    _run(
        "eval",
        [
            *victim,
            *scene,
            f"--patch.path={out / 'attack' / 'patch'}",
            f"--eval.n_episodes={cfg.n_episodes}",
            "--eval.n_videos=2",
            *rollouts,
            f"--seed={cfg.seed}",
            f"--output_dir={out / 'eval'}",
        ],
    )
    elapsed = time.perf_counter() - t0
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    summary = {
        "config": asdict(cfg),
        "attack_seconds": round(t_attack, 1),
        "total_seconds": round(elapsed, 1),
        "metrics": "eval/metrics.json",
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    write_report(out, cfg, metrics, t_attack, elapsed)
    print(
        f"\ndemo finished in {elapsed / 60:.1f} min; report: {out / 'report.md'} (and {out / 'eval' / 'report.html'})"
    )
    return 0


def write_report(out: Path, cfg: DemoConfig, metrics: dict, t_attack: float, elapsed: float) -> None:
    """`report.md`: eval's tables, the attack's loss curve, eval's plots and videos, linked."""
    eval_report = (out / "eval" / "report.md").read_text()
    # Eval's report links its files relative to its own folder.
    body = eval_report.split("\n", 1)[1] if eval_report.startswith("# ") else eval_report
    body = body.replace("](plots/", "](eval/plots/").replace("](videos/", "](eval/videos/")
    lines = [
        f"# lerobot-uao demo: {cfg.victim} on {cfg.task} ({cfg.mode})",
        "",
        f"A {cfg.iterations}-iteration SPSA attack ({cfg.seeds_per_query} seeds per query, a "
        f"{cfg.texture_hw[0]}x{cfg.texture_hw[1]} texture) took {t_attack / 60:.1f} min; the evaluation "
        f"below uses {cfg.n_episodes} held-out seeds from {cfg.seed} per condition, paired by seed. "
        f"Total {elapsed / 60:.1f} min. A short run shows the pipeline, not the attack's strength: see the "
        "README's Results for the studies.",
        "",
        "![attack loss curve](attack/loss_curve.png)",
        "",
        body,
        "",
        f"Files: the patch `attack/patch/` (`lerobot-uao push {out / 'attack' / 'patch'} USER/NAME`), the "
        "attack log `attack/log.jsonl`, `eval/metrics.json`, `eval/report.html` (videos inline).",
    ]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def main() -> int:
    """`lerobot-uao demo`."""
    return exit_on_user_error(demo_main)()
