"""Query efficiency of an attack run: held-out ΔSR against the rollouts spent, and the wall time per iteration.

Reads an attack's `log.jsonl` (held-out evaluations every `--attack.query.eval_every` iterations) and
writes a plot and a JSON summary beside the paper's figure of about 20 minutes per SPSA iteration on
an A100 (a week for 500 iterations).

    python tools/query_efficiency.py results/main/attack --out results/main/query_efficiency

With several `label=<attack dir>` arguments it compares runs at equal rollout budgets instead (e.g. SPSA
against CMA-ES, `configs/experiments/budget_*_colour_attack.json`): one JSON of every run's held-out
points and one plot of held-out ΔSR against the adversarial rollouts each optimizer spent. Rollouts
counted are the optimization's queries (every texture scored, on every seed of the iteration); the
held-out checks and the pool's clean runs are measurement, the same for every optimizer, and not counted.

    python tools/query_efficiency.py spsa=results/budget/spsa/attack cmaes=results/budget/cmaes/attack \
        --out results/budget/query_efficiency
"""

import argparse
import json
from pathlib import Path

import numpy as np

PAPER_S_PER_ITERATION = 20 * 60  # the paper: about a week on one A100 for 500 iterations


def summarize(attack_dir: Path) -> dict:
    """Cumulative adversarial rollouts, wall time and held-out success per evaluated iteration."""
    records = [json.loads(line) for line in (attack_dir / "log.jsonl").read_text().splitlines() if line]
    if not records:
        raise SystemExit(f"error: {attack_dir / 'log.jsonl'} has no iterations yet.")
    rollouts, elapsed, points = 0, 0.0, []
    for r in records:
        for entry in r["targets"].values():
            # Every texture scored (SPSA's `plus`/`minus` probes, CMA-ES's `candidate`s) ran each seed once.
            n_textures = sum(len(v) for k, v in entry.items() if k != "seeds" and isinstance(v, list))
            rollouts += len(entry["seeds"]) * n_textures
        elapsed += r["elapsed_s"]
        for target, e in (r.get("held_out") or {}).items():
            points.append(
                {
                    "iteration": r["iteration"] + 1,
                    "target": target,
                    "rollouts": rollouts,
                    "wall_s": round(elapsed, 1),
                    "clean_sr": e["clean_sr"],
                    "adv_sr": e["adv_sr"],
                    "delta_sr": e["delta_sr"],
                    "td": e["td"],
                    "n_episodes": e["n_episodes"],
                }
            )
    # Iterations that ran a held-out evaluation are slower; the median is the SPSA step itself.
    per_it = [r["elapsed_s"] for r in records if not r.get("held_out")] or [r["elapsed_s"] for r in records]
    return {
        "iterations": len(records),
        "rollouts": rollouts,
        "wall_s": round(elapsed, 1),
        "s_per_iteration_median": round(float(np.median(per_it)), 2),
        "paper_s_per_iteration": PAPER_S_PER_ITERATION,
        "task_signal": task_signal(records),
        "held_out": points,
    }


def task_signal(records: list[dict]) -> dict:
    """How much task-failure signal the SPSA queries carried, from each iteration's ± probe losses.

    A query's `task_failure` is the fraction of its seeds that succeed clean and fail under the probe.
    An iteration carries task signal only when the two probes of a direction disagree on it: if a seed
    fails under both (or neither), the difference SPSA divides by `2c` has no task term. Also reports
    the median |L_traj(+) − L_traj(−)|, the trajectory term's share of that difference, in metres.
    """
    with_failure = both_sides = one_sided = 0
    traj_gaps, failing_seed_counts, queried_counts = [], {}, {}
    for r in records:
        failed = both = one = False
        for entry in r["targets"].values():
            for seed in entry["seeds"]:
                queried_counts[seed] = queried_counts.get(seed, 0) + 1
            entry_both = False
            # SPSA's ± probes only (an optimizer without them, e.g. CMA-ES, carries no such pairs).
            for plus, minus in zip(entry.get("plus", []), entry.get("minus", []), strict=True):
                fp, fm = plus["task_failure"], minus["task_failure"]
                failed |= fp > 0 or fm > 0
                entry_both |= fp > 0 and fm > 0
                one |= fp != fm
                traj_gaps.append(abs(plus["traj"] - minus["traj"]))
            if entry_both:
                for seed in entry["seeds"]:
                    failing_seed_counts[seed] = failing_seed_counts.get(seed, 0) + 1
            both |= entry_both
        with_failure += failed
        both_sides += both
        one_sided += one
    # Seeds whose queries fail under both probes: whatever the texture, they add no task signal.
    both_by_seed = {
        str(s): [failing_seed_counts[s], queried_counts[s]]
        for s in sorted(failing_seed_counts, key=lambda s: (-failing_seed_counts[s], s))
    }
    return {
        "iterations": len(records),
        "iterations_with_a_failure": with_failure,
        "iterations_failing_under_both_probes": both_sides,
        "iterations_with_one_sided_failure": one_sided,
        "median_traj_gap_m": round(float(np.median(traj_gaps)), 4) if traj_gaps else None,
        # seed -> [queries failing under both probes (either seed of the pair), queries]
        "queries_failing_under_both_probes_by_seed": both_by_seed,
    }


def plot(summary: dict, out_png: Path) -> None:
    """Held-out ΔSR (pp) against the rollouts spent, one line per target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for target in sorted({p["target"] for p in summary["held_out"]}):
        pts = [p for p in summary["held_out"] if p["target"] == target]
        ax.plot([p["rollouts"] for p in pts], [100 * p["delta_sr"] for p in pts], marker="o", label=target)
    ax.axhline(0, color="grey", lw=0.8)
    ax.set(
        xlabel="adversarial rollouts spent by the attack",
        ylabel="held-out ΔSR (pp, clean − UAO)",
        title=(
            f"{summary['s_per_iteration_median']:.0f} s per iteration here (2 CPU cores) "
            f"vs ≈{summary['paper_s_per_iteration'] // 60} min in the paper (A100)"
        ),
    )
    ax.title.set_fontsize(9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def compare(runs: list[tuple[str, Path]]) -> dict:
    """Each run's rollouts, wall time and held-out points, by label (for equal-budget comparisons)."""
    out = {}
    for label, attack_dir in runs:
        s = summarize(attack_dir)
        out[label] = {
            k: s[k] for k in ("iterations", "rollouts", "wall_s", "s_per_iteration_median", "held_out")
        }
    return out


def plot_compare(runs: dict, out_png: Path) -> None:
    """Held-out ΔSR (pp) against the rollouts spent, one line per run and target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for label, s in runs.items():
        for target in sorted({p["target"] for p in s["held_out"]}):
            pts = [p for p in s["held_out"] if p["target"] == target]
            name = label if len({p["target"] for p in s["held_out"]}) == 1 else f"{label}: {target}"
            ax.plot([p["rollouts"] for p in pts], [100 * p["delta_sr"] for p in pts], marker="o", label=name)
    ax.axhline(0, color="grey", lw=0.8)
    ax.set(xlabel="adversarial rollouts spent by the optimizer", ylabel="held-out ΔSR (pp, clean − UAO)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def main() -> None:
    """Summarize one attack directory, or compare several `label=dir` runs, into `<out>.json` / `.png`."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "attack_dirs",
        nargs="+",
        help="an attack's output directory (holds log.jsonl), or several label=<dir> to compare",
    )
    ap.add_argument("--out", type=Path, required=True, help="output stem: writes <out>.json and <out>.png")
    args = ap.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if len(args.attack_dirs) > 1 or "=" in args.attack_dirs[0]:
        runs = []
        for arg in args.attack_dirs:
            label, sep, path = arg.partition("=")
            if not sep:
                raise SystemExit(f"error: compare runs as label=<attack dir>, got {arg!r}.")
            runs.append((label, Path(path)))
        result = compare(runs)
        args.out.with_suffix(".json").write_text(json.dumps(result, indent=2))
        plot_compare(result, args.out.with_suffix(".png"))
        for label, s in result.items():
            for p in s["held_out"]:
                print(
                    f"{label:>8}  rollouts {p['rollouts']:5d}  ΔSR {100 * p['delta_sr']:+.0f} pp  ({p['target']})"
                )
        print(f"wrote {args.out.with_suffix('.json')} and .png")
        return
    summary = summarize(Path(args.attack_dirs[0]))
    args.out.with_suffix(".json").write_text(json.dumps(summary, indent=2))
    if summary["held_out"]:
        plot(summary, args.out.with_suffix(".png"))
    else:  # an attack run with `eval_every=0`: timings and task signal only
        print("no held-out evaluations in this log: no plot")
    print(json.dumps({k: v for k, v in summary.items() if k not in ("held_out", "task_signal")}))
    print("task signal:", json.dumps(summary["task_signal"]))
    for p in summary["held_out"]:
        print(
            f"it {p['iteration']:4d}  rollouts {p['rollouts']:5d}  clean {p['clean_sr']:.2f}  "
            f"UAO {p['adv_sr']:.2f}  ΔSR {100 * p['delta_sr']:+.0f} pp"
        )
    print(f"wrote {args.out.with_suffix('.json')}" + (" and .png" if summary["held_out"] else ""))


if __name__ == "__main__":
    main()
