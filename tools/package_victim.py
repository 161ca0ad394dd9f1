"""Package a `lerobot-train` run as the shipped victim `lerobot_uao/checkpoints/<name>/`.

    python tools/package_victim.py --run outputs/train/act_aloha_uao_transfer_cube \
        --log outputs/train/act_aloha_uao_transfer_cube.log --name act-aloha-uao

Copies the run's last `pretrained_model/` (config, processors and their normalization stats, the
train config), stores the weights in float16 so the checkpoint fits the repository's 40 MB budget
(LeRobot's `from_pretrained` loads them into the float32 model: safetensors' `load_model` copies into
the existing parameters, which casts), writes `uao_env.json` (the task and scene it was trained in, read by the
`--policy act-aloha-uao` shorthand), and the training curve (`training_log.json`, `training_curve.png`)
parsed from lerobot-train's log, and `demos.json` (the training demonstrations' seeds, read from the
dataset `lerobot-uao record-demos` wrote, when it is on this machine). A run started from
`--policy.path=` a `tools/warm_start.py` output keeps that output's `warm_start.json` (source and
added inputs) for the model card; a run that fine-tuned a committed checkpoint (a hardened victim,
`--policy.path=lerobot_uao/checkpoints/act-aloha-uao`) records that checkpoint's path in the repository.
The evaluation summary (`eval_summary.json`) is added by `tools/eval_victim.py`.

A checkpoint committed outside the wheel (under `results/`, loaded with `--policy.path=`) takes `--dest`:

    python tools/package_victim.py --run outputs/train/act_aloha_uao_transfer_cube_hardened \
        --log train_hardened.log --name hardened_victim --dest results

`--curve_only DIR` writes only the training curve (`training_log.json`, `training_curve.png`) of a
run that is not shipped, e.g. one stopped early:

    python tools/package_victim.py --log train3cam.log --curve_only results/three_camera_victim \
        --reference lerobot_uao/checkpoints/act-aloha-uao
"""

import argparse
import json
import re
import shutil
from pathlib import Path

from safetensors.torch import load_file, save_file

# Fields of the training env config that define what the victim does and sees.
SCENE_FIELDS = ("task", "cameras", "observation_height", "observation_width", "render_quality")
STEP_RE = re.compile(r"step:\S+ .*?\bloss:([0-9.]+).*?\blr:([0-9.e+-]+)")
# Policy-specific terms a training line may add (ACT logs both; Diffusion Policy logs neither).
EXTRA_LOSS_RE = {key: re.compile(rf"\b{key}:([0-9.]+)") for key in ("l1_loss", "kld_loss")}
EVAL_RE = re.compile(r"Suite overall aggregated: .*?'pc_success': ([0-9.]+), 'n_episodes': (\d+)")
TQDM_RE = re.compile(r"Training:.*?\| *(\d+)/(\d+) \[")
TOTAL_RE = re.compile(r"'steps': (\d+)")


def parse_log(text: str) -> dict:
    """Training loss per logged step and in-training eval success from one lerobot-train log.

    LeRobot prints the step rounded (`step:6K`), so the exact step is tqdm's counter plus the
    resume offset (the run's `steps` minus tqdm's total).
    """
    total = TOTAL_RE.search(text)
    text = text.replace("\r", "\n")
    steps, evals = [], []
    step, offset = 0, None
    for line in text.splitlines():
        if m := TQDM_RE.search(line):
            if offset is None:
                offset = (int(total.group(1)) if total else int(m.group(2))) - int(m.group(2))
            step = int(m.group(1)) + offset
        if m := STEP_RE.search(line):
            row = {"step": step, "loss": float(m.group(1)), "lr": float(m.group(2))}
            for key, regex in EXTRA_LOSS_RE.items():
                if extra := regex.search(line):
                    row[key] = float(extra.group(1))
            steps.append(row)
        elif m := EVAL_RE.search(line):
            evals.append({"step": step, "pc_success": float(m.group(1)), "n_episodes": int(m.group(2))})
    return {"train": steps, "eval": evals}


def action_loss_key(log: dict) -> str:
    """The loss a curve draws: `l1_loss` (ACT's action term) where every row has it, else `loss`."""
    return "l1_loss" if log["train"] and all("l1_loss" in r for r in log["train"]) else "loss"


def plot_curve(
    log: dict, path: Path, reference: dict | None = None, labels: tuple[str, str] = ("", "")
) -> None:
    """Action loss (log scale) and in-training eval success against the step.

    The action loss is ACT's L1 term where the log has it, else the logged loss (Diffusion Policy's
    noise-prediction MSE). `reference`, another run's `training_log.json`, is drawn dashed beside it
    (`labels`: this run's and the reference's names) when it logs the same loss.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    xs = [r["step"] for r in log["train"]]
    mine, theirs = (f" {name}" if name else "" for name in labels)
    key = action_loss_key(log)
    name, legend = ("L1 loss", "L1 loss (actions)") if key == "l1_loss" else ("loss", "training loss")
    ax.plot(xs, [r[key] for r in log["train"]], label=f"{legend}{mine}")
    # Another policy's loss is another quantity (ACT's L1 against Diffusion's MSE): not drawn.
    if reference is not None and action_loss_key(reference) == key:
        ref_xs = [r["step"] for r in reference["train"]]
        ax.plot(ref_xs, [r[key] for r in reference["train"]], "--", color="C0", alpha=0.6,
                label=f"{name}{theirs}")  # fmt: skip
    ax.set_yscale("log")
    ax.set_xlabel("training step (batch 8)")
    ax.set_ylabel(name)
    if log["eval"]:
        ax2 = ax.twinx()
        ax2.plot(
            [r["step"] for r in log["eval"]],
            [r["pc_success"] for r in log["eval"]],
            "o-",
            color="C1",
            label=f"in-training eval success (%){mine}",
        )
        if reference is not None and reference["eval"]:
            ax2.plot([r["step"] for r in reference["eval"]], [r["pc_success"] for r in reference["eval"]],
                     "s--", color="C1", alpha=0.6, label=f"eval success (%){theirs}")  # fmt: skip
        ax2.set_ylim(0, 100)
        ax2.set_ylabel("success (%)")
        fig.legend(loc="upper center", ncol=2, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_curve(
    logs: list[Path], dest: Path, trained_steps: int | None = None, reference: Path | None = None
) -> int:
    """`training_log.json` and `training_curve.png` in `dest` from lerobot-train's log(s), in order.

    `trained_steps` defaults to the last logged step; `reference` is another run's checkpoint
    directory (its `training_log.json`), drawn beside this run. Returns `trained_steps`.
    """
    parts = [parse_log(p.read_text(errors="replace")) for p in logs]
    log = {key: [row for part in parts for row in part[key]] for key in ("train", "eval")}
    if trained_steps is None:
        trained_steps = log["train"][-1]["step"] if log["train"] else 0
    log["trained_steps"] = trained_steps
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "training_log.json").write_text(json.dumps(log, indent=1) + "\n")
    if reference is None:
        plot_curve(log, dest / "training_curve.png")
    else:
        ref = json.loads((reference / "training_log.json").read_text())
        plot_curve(log, dest / "training_curve.png", ref, labels=(dest.name, reference.name))
    return trained_steps


def demos_record(root: str | None, repo_id: str) -> dict | None:
    """Which demonstrations a victim was trained on, for its model card.

    `{repo_id, first_seed, last_seed, n_episodes}` from the dataset's per-episode `uao/seed` (in
    `meta/episodes/`, read by `lerobot_uao.export.read_episodes`); None if the dataset is not on this
    machine or was not written by `lerobot-uao`.
    """
    from lerobot.utils.constants import HF_LEROBOT_HOME

    from lerobot_uao.export import read_episodes

    dataset = Path(root) if root else HF_LEROBOT_HOME / repo_id
    if not (dataset / "meta" / "uao.json").is_file() or not (dataset / "meta" / "info.json").is_file():
        return None
    seeds = [int(row["uao/seed"]) for row in read_episodes(dataset)]
    if not seeds:
        return None
    return {"repo_id": repo_id, "first_seed": min(seeds), "last_seed": max(seeds), "n_episodes": len(seeds)}


def initialization(init: str, name: str) -> str:
    """The `policy.pretrained_path` a packaged run records, free of this machine's paths.

    A `tools/warm_start.py` output is recorded as the recipe's `outputs/warm_start/<name>`; a committed
    checkpoint of this repository that a run fine-tuned (a hardened victim starts from
    `lerobot_uao/checkpoints/act-aloha-uao`) as its path in the repository; anything else unchanged.
    """
    if (Path(init) / "warm_start.json").is_file():
        return f"outputs/warm_start/{name}"
    repo = Path(__file__).resolve().parents[1]
    if Path(init).is_dir() and Path(init).resolve().is_relative_to(repo):
        return Path(init).resolve().relative_to(repo).as_posix()
    return init


def main() -> None:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, help="lerobot-train output_dir")
    ap.add_argument(
        "--log", type=Path, nargs="+", required=True, help="lerobot-train's stdout/stderr log(s), in order"
    )
    ap.add_argument("--name", default="act-aloha-uao")
    ap.add_argument(
        "--dest", type=Path, default=Path(__file__).resolve().parents[1] / "lerobot_uao" / "checkpoints"
    )
    ap.add_argument("--curve_only", type=Path, help="write only the training curve, into this directory")
    ap.add_argument("--reference", type=Path, help="with --curve_only: a checkpoint dir to plot beside it")
    args = ap.parse_args()
    if args.curve_only is not None:
        write_curve(args.log, args.curve_only, reference=args.reference)
        return
    if args.run is None:
        ap.error("--run is required (or --curve_only DIR)")

    src = args.run / "checkpoints" / "last" / "pretrained_model"
    dest = args.dest / args.name
    dest.mkdir(parents=True, exist_ok=True)
    for f in src.iterdir():
        if f.name != "model.safetensors":
            shutil.copy2(f, dest / f.name)
    weights = load_file(src / "model.safetensors")
    half = {k: (v.half() if v.is_floating_point() else v).contiguous() for k, v in weights.items()}
    save_file(half, dest / "model.safetensors", metadata={"format": "pt", "stored_dtype": "float16"})
    worst = max(
        float((half[k].float() - v.float()).abs().max()) for k, v in weights.items() if v.is_floating_point()
    )
    train_cfg = json.loads((src / "train_config.json").read_text())
    src_dataset_root = train_cfg["dataset"].get("root")
    # Machine-specific paths of the run: the recipe reads the dataset from $HF_LEROBOT_HOME/<repo_id>.
    train_cfg["dataset"]["root"] = None
    train_cfg["output_dir"] = f"outputs/train/{train_cfg.get('job_name') or args.name}"
    init = train_cfg["policy"].get("pretrained_path")
    if init:
        train_cfg["policy"]["pretrained_path"] = initialization(init, args.name)
        if (Path(init) / "warm_start.json").is_file():
            # A warm start: keep what it widened (its source and the added inputs) for the model card.
            shutil.copy2(Path(init) / "warm_start.json", dest / "warm_start.json")
    (dest / "train_config.json").write_text(json.dumps(train_cfg, indent=4) + "\n")
    demos = demos_record(src_dataset_root, train_cfg["dataset"]["repo_id"])
    if demos is not None:
        (dest / "demos.json").write_text(json.dumps(demos, indent=2) + "\n")
    state = args.run / "checkpoints" / "last" / "training_state" / "training_step.json"
    env = train_cfg["env"]
    (dest / "uao_env.json").write_text(json.dumps({k: env[k] for k in SCENE_FIELDS}, indent=2) + "\n")
    step = write_curve(args.log, dest, trained_steps=json.loads(state.read_text())["step"])
    size = sum(f.stat().st_size for f in dest.iterdir()) / 2**20
    print(
        f"{dest}: step {step}, {len(weights)} tensors in float16 (max abs rounding {worst:.2e}), {size:.1f} MiB"
    )


if __name__ == "__main__":
    main()
