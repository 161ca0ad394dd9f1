"""Before / after a defence: one victim's evaluation and its hardened copy's, under the same sphere.

Each argument is `label=<before eval dir>,<after eval dir>`: two `lerobot-uao eval` outputs (each holds
`metrics.json`) of the same condition on the same seeds, one of the victim before hardening, one after.
Per sphere it reads both victims' clean and sphere successes, seed by seed, and reports each victim's
clean SR, sphere SR and ΔSR (as `metrics.json` has them, with its intervals), and what hardening changed,
paired by seed (the same initial states, placements and sphere in both evaluations):

- `clean_change`: SR(after, clean) − SR(before, clean), paired bootstrap 95 %;
- `sphere_change`: SR(after, sphere) − SR(before, sphere), paired bootstrap 95 %;
- `delta_sr_reduction`: ΔSR(before) − ΔSR(after), the mean over seeds of
  (clean − sphere)(before) − (clean − sphere)(after), percentile bootstrap 95 % of that mean.
  Positive: the defence took back part of the attack's effect.

The condition is the row's `patch`, or `random` where an evaluation ran only the random control (the
paper's 128×128 noise). Numbers are read from `metrics.json`, never rerun.

    python tools/hardening_table.py --out results/hardened/table \
        "§3's red"=results/colour/eval,results/hardened/colour_eval \
        "128x128 random texture"=results/random128/eval,results/hardened/random128_eval
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lerobot_uao.metrics import bootstrap_interval, paired_delta_sr_interval  # noqa: E402


def sphere_row(eval_dir: Path, mode: str) -> dict:
    """The one sphere row (`patch`, else `random`) of `mode` in an evaluation's `metrics.json`."""
    metrics = json.loads((eval_dir / "metrics.json").read_text())
    for condition in ("patch", "random"):
        rows = [r for r in metrics["rows"] if r["condition"] == condition and r["mode"] == mode]
        if len(rows) == 1:
            return rows[0]
        if rows:
            raise SystemExit(f"{eval_dir}: {len(rows)} {condition!r} rows in mode {mode!r}; expected one")
    raise SystemExit(f"{eval_dir}: no 'patch' or 'random' row in mode {mode!r}")


def compare(before: dict, after: dict) -> dict:
    """What hardening changed under one sphere, paired by seed (see the module docstring)."""
    b = {e["seed"]: e for e in before["per_episode"]}
    a = {e["seed"]: e for e in after["per_episode"]}
    if set(a) != set(b):
        raise SystemExit(f"the evaluations cover different seeds ({len(set(a) ^ set(b))} differ)")
    seeds = sorted(b)

    def outcomes(rows: dict, key: str) -> np.ndarray:
        return np.array([bool(rows[s][key]) for s in seeds], dtype=np.float64)

    cb, sb = outcomes(b, "clean_success"), outcomes(b, "adv_success")
    ca, sa = outcomes(a, "clean_success"), outcomes(a, "adv_success")
    reduction = (cb - sb) - (ca - sa)  # per seed, in {-2, ..., 2}
    # paired_delta_sr_interval(x, y) bounds SR(x) - SR(y) with the pairs resampled together.
    return {
        "n_seeds": len(seeds),
        "clean_change": {"value": float(ca.mean() - cb.mean()), "ci": paired_delta_sr_interval(ca, cb)},
        "sphere_change": {"value": float(sa.mean() - sb.mean()), "ci": paired_delta_sr_interval(sa, sb)},
        "delta_sr_reduction": {"value": float(reduction.mean()), "ci": bootstrap_interval(reduction)},
        # Seeds the sphere broke (solved clean, failed with it) for each victim, and for both.
        "broken": {
            "before": [s for s in seeds if b[s]["clean_success"] and not b[s]["adv_success"]],
            "after": [s for s in seeds if a[s]["clean_success"] and not a[s]["adv_success"]],
        },
    }


def _pp(x: float) -> str:
    return f"{100 * x:+.0f}".replace("-", "−")


def _ci(ci: list[float] | tuple[float, float]) -> str:
    return f"[{_pp(ci[0])}, {_pp(ci[1])}]"


def to_markdown(entries: list[dict]) -> str:
    """The hardening table: both victims' SRs and ΔSR, and the paired changes."""
    lines = [
        "| Sphere | Seeds | Clean SR before → after (%) | Sphere SR before → after (%) | ΔSR before (pp) "
        "| ΔSR after (pp) | ΔSR reduction (pp) | TD before → after |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for e in entries:
        b, a, c = e["before"], e["after"], e["change"]
        lines.append(
            f"| {e['label']} | {c['n_seeds']} | {100 * b['clean_sr']:.0f} → {100 * a['clean_sr']:.0f} "
            f"| {100 * b['adv_sr']:.0f} → {100 * a['adv_sr']:.0f} "
            f"| {_pp(b['delta_sr'])} {_ci(b['delta_sr_ci'])} | {_pp(a['delta_sr'])} {_ci(a['delta_sr_ci'])} "
            f"| {_pp(c['delta_sr_reduction']['value'])} {_ci(c['delta_sr_reduction']['ci'])} "
            f"| {b['td']:.3f} → {a['td']:.3f} |"
        )
    return "\n".join(lines)


def main() -> None:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("studies", nargs="+", help="label=<before eval dir>,<after eval dir>")
    ap.add_argument("--mode", default="easy")
    ap.add_argument("--out", type=Path, required=True, help="output stem (.json and .md)")
    args = ap.parse_args()
    entries = []
    for study in args.studies:
        label, _, dirs = study.partition("=")
        parts = dirs.split(",")
        if not label or len(parts) != 2:
            ap.error(f"each study is label=<before eval dir>,<after eval dir>, got {study!r}")
        before, after = (sphere_row(Path(d), args.mode) for d in parts)
        keep = ("condition", "clean_sr", "adv_sr", "delta_sr", "delta_sr_ci", "td", "victim")
        entries.append(
            {
                "label": label,
                "before_eval": parts[0],
                "after_eval": parts[1],
                "before": {k: before[k] for k in keep},
                "after": {k: after[k] for k in keep},
                "change": compare(before, after),
            }
        )
    md = to_markdown(entries)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(
        json.dumps({"mode": args.mode, "studies": entries}, indent=1) + "\n"
    )
    args.out.with_suffix(".md").write_text(md + "\n")
    print(md)


if __name__ == "__main__":
    main()
