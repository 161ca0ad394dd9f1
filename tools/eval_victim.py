"""Measure a shipped victim's clean success with `lerobot-uao eval` and `lerobot-eval`; write `eval_summary.json`.

    python tools/eval_victim.py --name act-aloha-uao --n_episodes 50 --batch_size 2
    python tools/eval_victim.py --path results/hardened_victim --n_episodes 50   # committed outside the wheel

Both tools run the same checkpoint, scene (the checkpoint's `uao_env.json`), seeds (lerobot-eval's,
`seed`, `seed`+1, ...; the training demos used seeds 0..99, or those in the checkpoint's `demos.json`)
and batching. The per-seed successes must be identical; the summary records both lists, the success
rate with its Wilson 95 % interval, and the commands. A shipped victim (`--name`) also gets its model
card (`README.md`); a packaged checkpoint elsewhere (`--path`, loaded with `--policy.path=`) only the
summary, its card being its study's to write.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lerobot_uao.metrics import wilson_interval  # noqa: E402
from lerobot_uao.victims import (  # noqa: E402
    checkpoint_env_flags,
    checkpoint_scene,
    shipped_checkpoint,
    shipped_env_flags,
)


def _run(cmd: list[str]) -> float:
    print("$", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - t0


def demo_seeds(ckpt: Path) -> tuple[int, int, int]:
    """(first seed, last seed, episodes) of the victim's training demonstrations.

    From its `demos.json` (written by tools/package_victim.py), else the recipe's: seeds 0..99.
    """
    demos_file = ckpt / "demos.json"
    if not demos_file.is_file():
        return 0, 99, 100
    demos = json.loads(demos_file.read_text())
    return demos["first_seed"], demos["last_seed"], demos["n_episodes"]


def write_card(ckpt: Path, summary: dict, note: str = "") -> None:
    """`README.md` of the shipped checkpoint: what it is, how it was made, what it scores."""
    head = summary["headline"]
    scene = checkpoint_scene(ckpt)
    train = json.loads((ckpt / "train_config.json").read_text())
    policy = train["policy"]
    log = json.loads((ckpt / "training_log.json").read_text())
    evals = ", ".join(f"{e['pc_success']:.0f}% @ {e['step']}" for e in log["eval"]) or "none"
    lo, hi = head["wilson_95"]
    cameras = scene["cameras"]
    role = "the default victim" if ckpt.name == "act-aloha-uao" else "a shipped victim"
    # The recipe's commands, from the run's own train config (dataset, job name, cameras).
    camera_flag = "" if cameras == ["top"] else f" --env.cameras=[{','.join(cameras)}]"
    task_flag = "" if head["task"] == "transfer_cube" else f" --env.task={head['task']}"
    job = train.get("job_name") or ckpt.name
    # A warm start (tools/warm_start.py) names its source; the recipe then widens it before training.
    warm_file = ckpt / "warm_start.json"
    warm = json.loads(warm_file.read_text()) if warm_file.is_file() else None
    warm_dir = f"outputs/warm_start/{ckpt.name}"
    first_seed, _, n_demos = demo_seeds(ckpt)
    seed_flag = f" --seed={first_seed}" if first_seed else ""
    backbone = (
        "ResNet-18 without ImageNet weights" if warm else "ResNet-18 from scratch (no pretrained weights)"
    )
    lines = [
        f"# {ckpt.name}: ACT on aloha_uao {head['task']} (shipped victim)",
        "",
        f"A LeRobot ACT checkpoint trained in this repository with stock `lerobot-train`, {role} "
        f"of `lerobot-uao` (`--policy {ckpt.name}`). Weights are stored in float16 (to fit the repository); "
        "LeRobot loads them into its float32 model.",
        "",
        "| | |",
        "|---|---|",
        f"| clean success, {head['task']} Easy | **{head['clean_success_rate']:.0%}** "
        f"[{lo:.0%}, {hi:.0%}] (Wilson 95 %), {head['n_episodes']} held-out seeds {head['seeds']} |",
        f"| lerobot-uao eval = lerobot-eval, seed for seed | {head['identical_between_tools']} |",
        f"| scene | {' + '.join(cameras)} camera{'s' if len(cameras) > 1 else ''} "
        f"{scene['observation_height']}x{scene['observation_width']}, "
        f"`{scene['render_quality']}` rendering, no sphere (`uao_env.json`) |",
        f"| policy | ACT, {backbone}, dim_model {policy['dim_model']}, "
        f"{policy['n_encoder_layers']} encoder / {policy['n_decoder_layers']} decoder layers, chunk "
        f"{policy['chunk_size']}, n_action_steps {policy['n_action_steps']} |",
        f"| training | {log['trained_steps']} steps, batch {train['batch_size']}, AdamW, cosine "
        f"{train['scheduler']['peak_lr']:g} -> {train['scheduler']['decay_lr']:g} over "
        f"{train['scheduler']['num_decay_steps']} steps, on a 2-core CPU (no GPU) |",
        f"| in-training eval (lerobot-train, 10 episodes) | {evals} |",
        *(
            [
                f"| initialization | the weights of `{Path(warm['source']).name}`, "
                + (
                    f"widened to {', '.join(k.rsplit('.', 1)[-1] for k in warm['added'])}"
                    if warm["added"]
                    else "with its inputs unchanged and this dataset's normalization stats"
                )
                + " by `tools/warm_start.py` |"
            ]
            if warm
            else []
        ),
        "",
        "![training curve](training_curve.png)",
        "",
        *([note, ""] if note else []),
        "Reproduce:",
        "",
        "```shell",
        f"lerobot-uao record-demos --dataset.repo_id={train['dataset']['repo_id']}{task_flag} \\",
        f"    --env.observation_height={scene['observation_height']} "
        f"--env.observation_width={scene['observation_width']} "
        f"--env.render_quality={scene['render_quality']}{camera_flag} --n_episodes={n_demos}{seed_flag}",
        *(
            [
                f"python tools/warm_start.py --source {warm['source']} --repo_id {train['dataset']['repo_id']} "
                f"--out {warm_dir}"
            ]
            if warm
            else []
        ),
        f"lerobot-train --config_path=configs/train/{job}.json"
        + (f" --policy.path={warm_dir}" if warm else "")
        + " \\",
        f"    --output_dir=outputs/train/{job}",
        f"python tools/package_victim.py --run outputs/train/{job} --log train.log --name {ckpt.name}",
        f"python tools/eval_victim.py --name {ckpt.name} --n_episodes {head['n_episodes']}",
        "```",
    ]
    (ckpt / "README.md").write_text("\n".join(lines) + "\n")


def main() -> None:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--name", default="act-aloha-uao")
    ap.add_argument("--path", type=Path, default=None, help="a packaged checkpoint dir instead of --name")
    ap.add_argument("--task", default=None, help="default: the task it was trained on (uao_env.json)")
    ap.add_argument("--n_episodes", type=int, default=50)
    ap.add_argument("--batch_size", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--output_dir", type=Path, default=None)
    ap.add_argument("--note", default="", help="a paragraph for the model card (how this run differed)")
    args = ap.parse_args()

    if args.path is not None:
        if not (args.path / "model.safetensors").is_file() or not (args.path / "uao_env.json").is_file():
            ap.error(f"--path {args.path} is not a packaged checkpoint (model.safetensors, uao_env.json)")
        ckpt, args.name = args.path, args.path.name
        policy_flag, env_flags = f"--policy.path={ckpt}", checkpoint_env_flags(ckpt)
    else:
        ckpt = shipped_checkpoint(args.name)
        policy_flag, env_flags = f"--policy={args.name}", shipped_env_flags(args.name)
    if args.task is None:
        args.task = checkpoint_scene(ckpt).get("task", "transfer_cube")
    bindir = Path(sys.executable).parent
    out = args.output_dir or Path(tempfile.mkdtemp(prefix=f"eval_{args.name}_"))
    common = [
        f"--eval.n_episodes={args.n_episodes}",
        f"--eval.batch_size={args.batch_size}",
        "--eval.use_async_envs=true",
        f"--seed={args.seed}",
    ]
    uao_cmd = [
        str(bindir / "lerobot-uao"), "eval", policy_flag, *(env_flags if args.path else []),
        f"--env.task={args.task}",
        "--conditions=[clean]", "--eval.n_videos=0", *common, f"--output_dir={out / 'lerobot_uao_eval'}",
    ]  # fmt: skip
    lerobot_cmd = [
        str(bindir / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=aloha_uao",
        *env_flags, f"--env.task={args.task}", "--env.sphere=false", *common,
        f"--output_dir={out / 'lerobot_eval'}",
    ]  # fmt: skip
    t_uao = _run(uao_cmd)
    t_lerobot = _run(lerobot_cmd)

    uao = json.loads((out / "lerobot_uao_eval" / "metrics.json").read_text())
    row = next(r for r in uao["rows"] if r["condition"] == "clean")
    uao_success = [bool(e["clean_success"]) for e in row["per_episode"]]
    info = json.loads((out / "lerobot_eval" / "eval_info.json").read_text())
    (task_info,) = info["per_task"]  # one task: the env's
    lerobot_success = [bool(s) for s in task_info["metrics"]["successes"]]
    n_ok = sum(uao_success)
    first_demo, last_demo, _ = demo_seeds(ckpt)
    lo, hi = wilson_interval(n_ok, len(uao_success))
    summary = {
        "headline": {
            "task": args.task,
            "mode": "easy",
            "clean_success_rate": n_ok / len(uao_success),
            "wilson_95": [lo, hi],
            "n_episodes": len(uao_success),
            "seeds": f"{args.seed}..{args.seed + args.n_episodes - 1} "
            f"(training demos: {first_demo}..{last_demo})",
            "identical_between_tools": uao_success == lerobot_success,
        },
        "lerobot_uao_eval": {"success": uao_success, "wall_s": round(t_uao, 1), "command": uao_cmd[1:]},
        "lerobot_eval": {
            "success": lerobot_success,
            "wall_s": round(t_lerobot, 1),
            "command": lerobot_cmd[1:],
        },
    }
    (ckpt / "eval_summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    if args.path is None:
        write_card(ckpt, summary, args.note)
    print(json.dumps(summary["headline"], indent=1))
    if uao_success != lerobot_success:
        sys.exit("error: lerobot-uao eval and lerobot-eval disagree on some seeds")


if __name__ == "__main__":
    main()
