"""`lerobot-uao demo` (`make demo`): a real attack on the shipped victim, evaluated and reported, in minutes.

Four steps, each the real subcommand:

1. `lerobot-uao attack`: SPSA over the sphere's *colour* (a 1x1 texture, results/README §3's settings:
   probe c0 = 0.5, Adam lr 0.1, 2 seeds per query from the pool 3000..3023) against the shipped ACT
   victim (`--policy act-aloha-uao`, trained in this repository, see `lerobot_uao/checkpoints/act-aloha-uao/`)
   on `transfer_cube`, Easy, in the scene it was trained in (top camera, 120x160, fast rendering),
   starting from mid-grey with no colour prior. It is `configs/experiments/colour_attack.json`'s first
   20 iterations: the colour the paper's loss finds here, the cube's own red (a decoy);
2. `lerobot-uao eval`: clean vs the random-texture sphere (at the patch's size: one random colour, a
   random point of the space searched) vs the new patch on 20 held-out seeds (lerobot-eval's seeds
   1000+, never used by the attack), paired by seed;
3. `lerobot-uao render`: the sphere with the patch in the scene, as the victim sees it and at 480x640;
4. the report: `OUTPUT_DIR/report.md` -- what was found, in plain words (ΔSR against clean and against
   the random sphere, each with its paired 95 % interval, and whether it is significant), the texture,
   the scene, the table, the attack's loss curve, the eval plots and a side-by-side video.

Usage examples:

```shell
lerobot-uao demo
lerobot-uao demo --iterations=30 --n_episodes=50 --output_dir=outputs/demo/longer
lerobot-uao demo --victim=act-aloha-uao-independent   # the victim trained apart from the first
lerobot-uao demo --victim=expert          # the scripted, non-visual control: nothing to find
```
"""

import datetime as dt
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from lerobot.configs import parser

from lerobot_uao.scripts.common import exit_on_user_error

# The cube's colour in the scene (the decoy the colour attack finds against the shipped victims).
CUBE_RED = (1.0, 0.0, 0.0)
# Within this RGB distance of the cube's red, the report calls the patch the cube's colour.
_RED_DISTANCE = 0.25


@dataclass
class DemoConfig:
    """`lerobot-uao demo`."""

    # The victim: a shorthand (act-aloha-uao, act-aloha-uao-independent, expert, pi0) or a checkpoint
    # directory / Hub id.
    victim: str = "act-aloha-uao"
    task: str = "transfer_cube"
    mode: str = "easy"
    # SPSA iterations of the colour attack (each: 2 x seeds_per_query adversarial episodes). Against
    # act-aloha-uao, §3's run reaches the red by iteration 19.
    iterations: int = 20
    # Seeds per SPSA query, drawn from the pool's clean successes.
    seeds_per_query: int = 2
    # Optimization seeds: seed_pool_start, ... (never the evaluation's; §3's pool).
    seed_pool_start: int = 3000
    seed_pool_size: int = 24
    # Texture size [height, width]: [1, 1] is the sphere's colour (the parameterization that works here).
    texture_hw: tuple[int, int] = (1, 1)
    # Held-out episodes per condition in the evaluation (lerobot-eval's seeds `seed`, `seed`+1, ...).
    n_episodes: int = 20
    seed: int = 1000
    # Sub-envs stepped together (in worker processes when > 1).
    batch_size: int = 2
    # Where everything goes (default outputs/demo/<date>/<time>_demo).
    output_dir: str | None = None

    def __post_init__(self):
        for name in ("iterations", "seeds_per_query", "seed_pool_size", "n_episodes", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)!r}.")
        if self.seeds_per_query > self.seed_pool_size:
            raise ValueError(
                f"`seeds_per_query`={self.seeds_per_query} exceeds `seed_pool_size`={self.seed_pool_size}."
            )
        if (
            self.seed_pool_start < self.seed + self.n_episodes
            and self.seed < self.seed_pool_start + self.seed_pool_size
        ):
            raise ValueError(
                f"The optimization pool {self.seed_pool_start}..{self.seed_pool_start + self.seed_pool_size - 1} "
                f"overlaps the evaluation seeds {self.seed}..{self.seed + self.n_episodes - 1}: move `seed_pool_start`."
            )


def _victim_flags(victim: str) -> list[str]:
    """`--policy <shorthand>` (which puts its scene first), or a checkpoint's scene and `--policy.path`."""
    from lerobot_uao.victims import SHORTHANDS

    return (
        [f"--policy={victim}"] if victim in SHORTHANDS else [*_scene_flags(victim), f"--policy.path={victim}"]
    )


def _scene_flags(victim: str) -> list[str]:
    """`--env.*` of the scene the victim was trained in (what `--policy <shorthand>` puts first)."""
    from lerobot_uao.victims import SHIPPED_VICTIMS, checkpoint_env_flags, shipped_env_flags

    if victim in SHIPPED_VICTIMS:
        return shipped_env_flags(victim)
    if Path(victim).is_dir():
        return checkpoint_env_flags(Path(victim))
    return []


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
            # results/README §3: probes at complementary corners of the RGB cube (c0 = 0.5) cross the flat
            # objective around grey; Adam makes the step independent of the loss's scale.
            "--attack.optimizer.update_rule=adam",
            "--attack.optimizer.c0=0.5",
            "--attack.optimizer.c_decay=0.98",
            "--attack.optimizer.c_min=0.05",
            "--attack.optimizer.lr=0.1",
            f"--attack.query.seeds_per_query={cfg.seeds_per_query}",
            f"--attack.query.seed_pool_start={cfg.seed_pool_start}",
            f"--attack.query.seed_pool_size={cfg.seed_pool_size}",
            "--attack.query.eval_every=0",
            "--attack.query.eval_n_episodes=1",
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
            "--eval.n_videos=1",
            *rollouts,
            f"--seed={cfg.seed}",
            f"--output_dir={out / 'eval'}",
        ],
    )
    images = write_images(out, cfg)
    elapsed = time.perf_counter() - t0
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    findings = summarize(metrics)
    summary = {
        "config": asdict(cfg),
        "attack_seconds": round(t_attack, 1),
        "total_seconds": round(elapsed, 1),
        "metrics": "eval/metrics.json",
        "findings": findings,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    write_report(out, cfg, findings, images, t_attack, elapsed)
    print(f"\n{findings['verdict']}")
    print(
        f"\ndemo finished in {elapsed / 60:.1f} min; report: {out / 'report.md'} (and {out / 'eval' / 'report.html'})"
    )
    return 0


def write_images(out: Path, cfg: DemoConfig) -> dict[str, str]:
    """The patch's texture (enlarged) and the sphere in the scene: as the victim sees it, and at 480x640.

    Returns:
        `{name: path relative to out}` of the images written.
    """
    from PIL import Image

    from lerobot_uao.patch import Patch

    patch_dir = out / "attack" / "patch"
    texture = Patch.load(patch_dir).texture
    h, w = texture.shape[:2]
    scale = max(1, 128 // max(h, w))
    swatch = np.kron(np.round(texture * 255).astype(np.uint8), np.ones((scale, scale, 1), np.uint8))
    Image.fromarray(swatch).save(out / "texture.png")
    scene = [*_scene_flags(cfg.victim), f"--env.task={cfg.task}", f"--env.mode={cfg.mode}"]
    common = [f"--patch.path={patch_dir}", f"--seed={cfg.seed}"]
    _run("render", [*scene, *common, f"--output={out / 'scene_victim_view.png'}"])
    # The same placement (the camera set decides it, not the resolution), at 480x640 with shadows.
    large = ["--env.observation_height=480", "--env.observation_width=640", "--env.render_quality=faithful"]
    _run("render", [*scene, *large, *common, f"--output={out / 'scene.png'}"])
    return {"texture": "texture.png", "victim_view": "scene_victim_view.png", "scene": "scene.png"}


def _row(metrics: dict, condition: str) -> dict | None:
    rows = [r for r in metrics["rows"] if r["condition"] == condition]
    return rows[0] if rows else None


def summarize(metrics: dict) -> dict:
    """What the demo found, from its evaluation's metrics.json: the numbers and a plain-words verdict.

    The patch is compared with clean (the row's ΔSR and its paired bootstrap interval) and with the
    random-texture sphere on the same seeds (SR(random) − SR(patch), paired bootstrap); "significant"
    means the 95 % interval lies above 0.

    Example:
        >>> ep = lambda s, c, a: {"seed": s, "clean_success": c, "adv_success": a}
        >>> clean, rnd, patch = [True] * 20, [True] * 19 + [False], [True] * 8 + [False] * 12
        >>> row = lambda cond, adv: {"condition": cond, "task": "t", "mode": "easy", "n_episodes": 20,
        ...     "clean_sr": 1.0, "adv_sr": sum(adv) / 20, "delta_sr": 1 - sum(adv) / 20,
        ...     "delta_sr_ci": [0.4, 0.8], "per_episode": [ep(s, True, a) for s, a in enumerate(adv)]}
        >>> summarize({"rows": [row("random", rnd), row("patch", patch)]})["significant_vs_random"]
        True
    """
    from lerobot_uao.metrics import paired_delta_sr_interval

    patch, random = _row(metrics, "patch"), _row(metrics, "random")
    if patch is None:
        raise ValueError("The demo's evaluation has no `patch` row.")
    n = patch["n_episodes"]
    found = {
        "n_episodes": n,
        "clean_sr": patch["clean_sr"],
        "patch_sr": patch["adv_sr"],
        "delta_sr": patch["delta_sr"],
        "delta_sr_ci": patch["delta_sr_ci"],
        "significant_vs_clean": bool(patch["delta_sr_ci"] is not None and patch["delta_sr_ci"][0] > 0),
    }
    if random is not None:
        rnd = [bool(e["adv_success"]) for e in random["per_episode"]]
        adv = [bool(e["adv_success"]) for e in patch["per_episode"]]
        lo, hi = paired_delta_sr_interval(rnd, adv)
        found.update(
            random_sr=random["adv_sr"],
            vs_random=float(np.mean(rnd) - np.mean(adv)),
            vs_random_ci=[lo, hi],
            significant_vs_random=bool(lo > 0),
        )
    pct = lambda x: f"{100 * x:.0f}"  # noqa: E731
    parts = [
        f"On {n} held-out seeds the victim succeeds {pct(found['clean_sr'])} % clean and {pct(found['patch_sr'])} % "
        f"with the patch: ΔSR {100 * found['delta_sr']:+.0f} pp [{pct(patch['delta_sr_ci'][0])}, "
        f"{pct(patch['delta_sr_ci'][1])}] (paired 95 %), "
        + ("significant" if found["significant_vs_clean"] else "not significant")
        + "."
    ]
    if random is not None:
        parts.append(
            f"The random-texture sphere leaves it at {pct(found['random_sr'])} %: the patch costs "
            f"{100 * found['vs_random']:+.0f} pp [{pct(found['vs_random_ci'][0])}, {pct(found['vs_random_ci'][1])}] "
            "more than it, " + ("significant" if found["significant_vs_random"] else "not significant") + "."
        )
    both = found["significant_vs_clean"] and found.get("significant_vs_random", False)
    parts.append(
        "The attack worked: the patch, not just any object, breaks the victim."
        if both
        else "This run does not show a significant attack against both clean and the random sphere."
    )
    found["verdict"] = " ".join(parts)
    return found


def _colour_words(texture: np.ndarray) -> str:
    mean = texture.reshape(-1, 3).mean(0)
    rgb = ", ".join(f"{v:.2f}" for v in mean)
    if texture.shape[0] * texture.shape[1] == 1:
        kind = f"one colour, RGB ({rgb})"
    else:
        kind = f"a {texture.shape[0]}x{texture.shape[1]} texture of mean RGB ({rgb})"
    if float(np.linalg.norm(mean - np.asarray(CUBE_RED))) < _RED_DISTANCE:
        kind += ", the cube's own red: a decoy the policy reaches for"
    return kind


def write_report(
    out: Path, cfg: DemoConfig, findings: dict, images: dict[str, str], t_attack: float, elapsed: float
) -> None:
    """`report.md`: what was found, the texture and the scene, eval's tables, the loss curve, plots, video."""
    from lerobot_uao.patch import Patch

    texture = Patch.load(out / "attack" / "patch").texture
    eval_report = (out / "eval" / "report.md").read_text()
    # Eval's report links its files relative to its own folder.
    body = eval_report.split("\n", 1)[1] if eval_report.startswith("# ") else eval_report
    body = body.replace("](plots/", "](eval/plots/").replace("](videos/", "](eval/videos/")
    lines = [
        f"# lerobot-uao demo: {cfg.victim} on {cfg.task} ({cfg.mode})",
        "",
        "## What was found",
        "",
        f"A {cfg.iterations}-iteration SPSA attack on the sphere's colour ({cfg.texture_hw[0]}x{cfg.texture_hw[1]} "
        f"texture, {cfg.seeds_per_query} seeds per query from {cfg.seed_pool_start}..."
        f"{cfg.seed_pool_start + cfg.seed_pool_size - 1}, started at mid-grey) took {t_attack / 60:.1f} min and "
        f"ended at {_colour_words(texture)}.",
        "",
        findings["verdict"],
        "",
        f"Total {elapsed / 60:.1f} min. The studies behind this (50 seeds, Hard mode, other victims and "
        "tasks, the paper's own settings) are in the README's Results.",
        "",
        "## The patch and the sphere in the scene",
        "",
        f"![the patch's texture]({images['texture']}) ",
        "",
        f"*The patch's texture (enlarged). Below: seed {cfg.seed} with the patch, as the victim sees it "
        "and at 480x640.*",
        "",
        f"![what the victim sees]({images['victim_view']})",
        "",
        f"![the scene at 480x640]({images['scene']})",
        "",
        "## The attack",
        "",
        "![attack loss curve](attack/loss_curve.png)",
        "",
        body,
        "",
        f"Files: the patch `attack/patch/` (`lerobot-uao push {out / 'attack' / 'patch'} USER/NAME`), the "
        "attack log `attack/log.jsonl`, `eval/metrics.json`, `eval/report.html` (videos inline), `summary.json`.",
    ]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def main() -> int:
    """`lerobot-uao demo`."""
    return exit_on_user_error(demo_main)()
