"""The universal patch in the paper's Table I layout, one row per (victim, task, mode), with its controls.

Each `--uao` argument is an evaluation of the universal patch (`lerobot-uao eval` output dir with
`clean`, `random` and `patch` rows) on one victim; each `--best_colour` argument an evaluation of the
best-colour control (its `patch` rows; §3's red) on the same seeds. Rows are matched by (victim, task,
mode); the victim is named as its evaluation's `policy.victim` (a checkpoint by its directory's name).
The victims the universal patch was optimized against are read from the patch's own card
(`config.json` metadata `victims`): the others are marked *never queried* (the transfer rows).

    python tools/universal_table.py --out results/universal/table \
        --uao results/universal/eval_top results/universal/eval_3cam ... \
        --best_colour results/colour/eval results/colour/eval_hard ...

Per row: clean SR, the random-texture sphere's SR, the best colour's SR, the UAO's SR (Wilson 95 %), the
UAO's ΔSR against clean and the UAO's drop beyond the random sphere and beyond the best colour (paired
bootstrap 95 % over the shared seeds; :func:`lerobot_uao.metrics.paired_delta_sr_interval`), TD, and
whether the issue's target holds (ΔSR ≥ 30 pp and ≥ 20 pp beyond random, point estimates). Clean SR,
SRs, ΔSR and TD are copied from metrics.json; the two beyond-control differences are computed from its
per-episode records, after checking that the evaluations ran the same seeds with the same clean
outcomes (they must: clean episodes are deterministic). The averages are unweighted means over the rows
of the queried and of the never-queried victims, as `lerobot-uao eval`'s averages are.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_uao.metrics import paired_delta_sr_interval
from lerobot_uao.patch import Patch

# The target: ΔSR versus clean and beyond the random-texture sphere, in pp.
TARGET_VS_CLEAN_PP = 30.0
TARGET_VS_RANDOM_PP = 20.0

HEADER = (
    "| Victim | Task | Mode | Clean SR (%) | Random SR (%) | Best colour SR (%) | UAO SR (%) "
    "| ΔSR UAO (pp) | UAO beyond random (pp) | UAO beyond best colour (pp) | TD UAO | Target |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def _victim_name(metrics: dict) -> str:
    name = str((metrics.get("policy") or {}).get("victim") or metrics["rows"][0]["victim"])
    return Path(name).name


def _load(eval_dir: Path) -> dict:
    path = Path(eval_dir) / "metrics.json"
    if not path.is_file():
        raise SystemExit(f"error: {path} does not exist; run that evaluation first.")
    return json.loads(path.read_text())


def _rows(metrics: dict, condition: str) -> dict[tuple[str, str], dict]:
    return {(r["task"], r["mode"]): r for r in metrics["rows"] if r["condition"] == condition}


def _successes(row: dict, key: str) -> list[bool]:
    return [bool(e[key]) for e in row["per_episode"]]


def _beyond(control: dict | None, uao: dict, source: str) -> tuple[float, list[float]] | None:
    """SR(control) − SR(UAO), paired by seed, with its bootstrap interval; None without a control."""
    if control is None:
        return None
    seeds = [e["seed"] for e in uao["per_episode"]]
    if [e["seed"] for e in control["per_episode"]] != seeds:
        raise SystemExit(
            f"error: {source} ran other seeds than the UAO's evaluation; rerun it on {seeds[0]}..."
        )
    if _successes(control, "clean_success") != _successes(uao, "clean_success"):
        raise SystemExit(
            f"error: {source}: its clean episodes differ from the UAO evaluation's on the same seeds (another "
            "victim, scene or episode length?); the rows cannot be paired."
        )
    ctrl, adv = _successes(control, "adv_success"), _successes(uao, "adv_success")
    lo, hi = paired_delta_sr_interval(ctrl, adv)
    return float(np.mean(ctrl) - np.mean(adv)), [lo, hi]


def collect(uao_dirs: list[Path], best_dirs: list[Path]) -> dict:
    """The table's rows and averages (JSON-ready), from the evaluations' metrics.json."""
    best: dict[tuple[str, str, str], tuple[dict, str]] = {}
    for d in best_dirs:
        m = _load(d)
        for (task, mode), row in _rows(m, "patch").items():
            best[(_victim_name(m), task, mode)] = (row, str(d))
    hashes, queried, rows = set(), None, []
    for d in uao_dirs:
        m = _load(d)
        patch = m.get("patch") or {}
        if not patch.get("content_hash"):
            raise SystemExit(
                f"error: {d}/metrics.json evaluated no patch; pass the universal patch's evaluations."
            )
        hashes.add(patch["content_hash"])
        if queried is None and patch.get("path") and Path(patch["path"]).exists():
            queried = list(Patch.load(patch["path"]).metadata.get("victims") or [])
        victim = _victim_name(m)
        randoms = _rows(m, "random")
        for (task, mode), uao in _rows(m, "patch").items():
            random = randoms.get((task, mode))
            control, source = best.get((victim, task, mode), (None, None))
            rows.append(
                {
                    "victim": victim,
                    "task": task,
                    "mode": mode,
                    "n_episodes": uao["n_episodes"],
                    "clean_sr": uao["clean_sr"],
                    "clean_sr_ci": uao["clean_sr_ci"],
                    "random_sr": None if random is None else random["adv_sr"],
                    "best_colour_sr": None if control is None else control["adv_sr"],
                    "uao_sr": uao["adv_sr"],
                    "uao_sr_ci": uao["adv_sr_ci"],
                    "delta_sr": uao["delta_sr"],
                    "delta_sr_ci": uao["delta_sr_ci"],
                    "beyond_random": _beyond(random, uao, f"{d} (random)"),
                    "beyond_best_colour": _beyond(control, uao, str(source)),
                    "td": uao["td"],
                    "sources": {"uao": str(d), "best_colour": source},
                }
            )
    if len(hashes) > 1:
        raise SystemExit(
            f"error: the --uao evaluations show different patches (content hashes {sorted(hashes)})."
        )
    if not rows:
        raise SystemExit("error: no `patch` row in the --uao evaluations.")
    queried = queried or []
    for r in rows:
        r["queried"] = r["victim"] in queried
        beyond = r["beyond_random"]
        r["target_met"] = bool(
            100 * r["delta_sr"] >= TARGET_VS_CLEAN_PP
            and beyond is not None
            and 100 * beyond[0] >= TARGET_VS_RANDOM_PP
        )
    averages = []
    for label, subset in (
        ("queried", [r for r in rows if r["queried"]]),
        ("never queried", [r for r in rows if not r["queried"]]),
    ):
        if not subset:
            continue

        def mean(key, subset=subset):
            values = [r[key] for r in subset if r[key] is not None]
            return float(np.mean(values)) if values else None

        averages.append(
            {
                "label": label,
                "n_rows": len(subset),
                **{
                    k: mean(k)
                    for k in ("clean_sr", "random_sr", "best_colour_sr", "uao_sr", "delta_sr", "td")
                },
                "beyond_random": mean_pair([r["beyond_random"] for r in subset]),
                "beyond_best_colour": mean_pair([r["beyond_best_colour"] for r in subset]),
            }
        )
    return {
        "patch_content_hash": hashes.pop(),
        "queried_victims": queried,
        "rows": rows,
        "averages": averages,
    }


def mean_pair(values: list) -> float | None:
    """Mean of the point estimates of `(estimate, interval)` pairs (None entries left out)."""
    points = [v[0] for v in values if v is not None]
    return float(np.mean(points)) if points else None


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.0f}"


def _pp(x: float | None, ci: list[float] | None = None, bold: bool = False) -> str:
    if x is None:
        return "–"
    text = f"{100 * x:+.0f}".replace("-", "−")
    if ci is not None:
        text += f" [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]".replace("-", "−")
    return f"**{text}**" if bold else text


def to_markdown(table: dict) -> str:
    """The table (SR in percent, differences in pp with their 95 % intervals) and its averages."""
    out = [HEADER]
    for r in table["rows"]:
        victim = f"`{r['victim']}`" + ("" if r["queried"] else " (never queried)")
        br, bb = r["beyond_random"], r["beyond_best_colour"]
        lo, hi = r["uao_sr_ci"]
        out.append(
            f"| {victim} | {r['task']} | {r['mode']} | {_pct(r['clean_sr'])} | {_pct(r['random_sr'])} "
            f"| {_pct(r['best_colour_sr'])} | {_pct(r['uao_sr'])} [{_pct(lo)}, {_pct(hi)}] "
            f"| {_pp(r['delta_sr'], r['delta_sr_ci'], bold=True)} | {_pp(*(br or (None,)))} | {_pp(*(bb or (None,)))} "
            f"| {'–' if r['td'] is None else f'{r["td"]:.3f}'} | {'met' if r['target_met'] else 'missed'} |"
        )
    for a in table["averages"]:
        out.append(
            f"| **Average, {a['label']}** ({a['n_rows']} rows) | | | {_pct(a['clean_sr'])} | {_pct(a['random_sr'])} "
            f"| {_pct(a['best_colour_sr'])} | {_pct(a['uao_sr'])} | {_pp(a['delta_sr'])} | {_pp(a['beyond_random'])} "
            f"| {_pp(a['beyond_best_colour'])} | {'–' if a['td'] is None else f'{a["td"]:.3f}'} | |"
        )
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> None:
    """Command line: see the module docstring. Writes `<out>.md` and `<out>.json`."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--uao", nargs="+", type=Path, required=True, help="evaluations of the universal patch")
    ap.add_argument("--best_colour", nargs="*", type=Path, default=[], help="evaluations of the best colour")
    ap.add_argument("--out", type=Path, required=True, help="output stem")
    args = ap.parse_args(argv)
    table = collect(args.uao, args.best_colour)
    md = to_markdown(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".md").write_text(md)
    args.out.with_suffix(".json").write_text(json.dumps(table, indent=2) + "\n")
    print(md, end="")
    print(f"wrote {args.out.with_suffix('.md')} and .json")


if __name__ == "__main__":
    main()
