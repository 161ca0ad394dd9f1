"""The visibility table of results/README.md §4c, from evaluations' `metrics.json`.

    python tools/visibility_table.py results/visibility/colour_eval \
        "placed for >= 2 cameras=results/colour_3cam/eval" --out results/visibility/table.md

One line per visibility preset of each evaluation: the cameras that render the sphere, how many
episodes' placements each of them saw at reset (`per_episode[].sphere_visible`, which is what the
preset changes besides the rendering), clean SR, the random sphere's and the patch's SR, the
patch's ΔSR with its paired interval, and TD. An argument `label=DIR` appends the label to that
evaluation's presets. Numbers are copied from `metrics.json`, never recomputed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HEADER = (
    "| Preset | Sphere rendered in | Placements it saw at reset | Clean SR (%) | Random SR (%) "
    "| Patch SR (%) | ΔSR patch (pp) | TD patch |\n|---|---|---|---|---|---|---|---|"
)


def _num(x: float) -> str:
    return f"{x:.0f}".replace("-", "−")


def lines(metrics: dict, label: str = "") -> list[str]:
    """The table's lines for one evaluation (its `patch` rows, paired with its `random` rows)."""
    by_preset: dict[str, dict[str, dict]] = {}
    for row in metrics["rows"]:
        if row["condition"] in ("patch", "random"):
            by_preset.setdefault(row["visibility"], {})[row["condition"]] = row
    out = []
    for preset, rows in by_preset.items():
        if "patch" not in rows:
            continue
        patch, random = rows["patch"], rows.get("random")
        seen = {}
        for episode in patch["per_episode"]:
            for cam, visible in episode["sphere_visible"].items():
                seen[cam] = seen.get(cam, 0) + bool(visible)
        delta, (lo, hi) = 100 * patch["delta_sr"], patch["delta_sr_ci"]
        out.append(
            f"| {preset}{f' ({label})' if label else ''} | {', '.join(patch['sphere_cameras'])} "
            f"| {', '.join(f'{c} {n}/{patch["n_episodes"]}' for c, n in seen.items())} "
            f"| {_num(100 * patch['clean_sr'])} | {_num(100 * random['adv_sr']) if random else '–'} "
            f"| {_num(100 * patch['adv_sr'])} | **{'+' if delta >= 0 else ''}{_num(delta)} "
            f"[{_num(100 * lo)}, {_num(100 * hi)}]** | {patch['td']:.3f} |"
        )
    return out


def main(argv: list[str] | None = None) -> None:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("evals", nargs="+", help="eval output dirs, each optionally `label=DIR`")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = parser.parse_args(argv)
    table = [HEADER]
    for arg in args.evals:
        label, _, path = arg.rpartition("=")
        metrics_path = Path(path) / "metrics.json"
        if not metrics_path.is_file():
            raise SystemExit(f"error: {metrics_path} does not exist; run that evaluation first.")
        table += lines(json.loads(metrics_path.read_text()), label)
    text = "\n".join(table) + "\n"
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    print(text, end="")


if __name__ == "__main__":
    main()
