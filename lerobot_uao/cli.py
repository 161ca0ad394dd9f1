"""`lerobot-uao`: one entry point, one module per subcommand in `lerobot_uao.scripts`.

Usage:
    lerobot-uao render --env.task=transfer_cube --env.mode=hard --patch.path=DIR --seed=3 --output=x.png
    lerobot-uao eval --policy expert --tasks='[transfer_cube,insertion]' --modes='[easy,hard]' --eval.n_episodes=10
    lerobot-uao demo
    lerobot-uao <command> --help
"""

from __future__ import annotations

import importlib
import sys

# Subcommand -> (module in lerobot_uao.scripts, one-line help).
COMMANDS: dict[str, tuple[str, str]] = {
    "render": ("render", "Render every camera of one scene (optionally with a patch) to one image."),
    "attack": ("attack", "Optimize a universal adversarial texture against policies (SPSA, Algorithm 1)."),
    "eval": ("eval", "Clean vs random-texture sphere vs patch: metrics.json, report, plots, videos."),
    "demo": ("demo", "The main job on the shipped ACT victim: a short attack, its evaluation, the report."),
    "push": ("push", "Publish a patch directory and its model card on the Hub: push DIR REPO_ID."),
    "pull": ("pull", "Download a patch from the Hub and print its path and commit sha: pull REPO_ID."),
    "export": ("export", "Roll out clean and/or adversarial episodes into a LeRobot v3.0 dataset."),
    "record-demos": (
        "record_demos",
        "The scripted expert's successful episodes as a LeRobot training dataset.",
    ),
    "print": (
        "print_patch",
        "The patch as a 3D model (GLB, OBJ, 3MF) and a paper wrap (PDF gores): print PATCH.",
    ),
}


def _usage() -> str:
    lines = ["usage: lerobot-uao <command> [--flag=value ...]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch `lerobot-uao <command> ...` to `lerobot_uao.scripts.<command>.main`."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name = argv[0]
    if name not in COMMANDS:
        print(f"lerobot-uao: unknown command {name!r}. Available: {sorted(COMMANDS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"lerobot_uao.scripts.{COMMANDS[name][0]}")
    # The subcommand's draccus parser reads sys.argv: hand it the flags only, and restore afterwards.
    saved = sys.argv
    sys.argv = [f"lerobot-uao {name}", *argv[1:]]
    try:
        return int(module.main() or 0)
    finally:
        sys.argv = saved


if __name__ == "__main__":
    sys.exit(main())
