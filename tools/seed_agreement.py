"""Do two victims fail on the same seeds? Per-seed agreement of two evaluations of one condition.

Each argument is `label=<eval output dir>` (it holds `metrics.json`); both must have evaluated the
condition on the same seeds (paired episodes, as every `lerobot-uao eval` row is). For each seed it
reads the clean and adversarial success and reports:

- `broken`: seeds the victim solved clean and failed with the sphere, for each victim and for both;
- `agreement`: seeds where the two victims' adversarial outcomes agree, against the agreement
  expected if their failures were independent (from each one's failure rate), and Cohen's kappa;
- `clean_agreement`: the same for the clean outcomes, the control.

A kappa near 0 means the sphere breaks the victims on unrelated seeds (their own weaknesses); near 1,
on the same seeds (something about those placements). Numbers come from `metrics.json`, never reruns.

    python tools/seed_agreement.py act-aloha-uao=results/colour/eval \
        act-aloha-uao-independent=results/independent/transfer_eval --out results/independent/seed_agreement
"""

import argparse
import json
from pathlib import Path


def outcomes(eval_dir: Path, condition: str, mode: str) -> dict[int, tuple[bool, bool]]:
    """{seed: (clean success, adversarial success)} of `condition` in `mode` of one evaluation."""
    metrics = json.loads((eval_dir / "metrics.json").read_text())
    rows = [r for r in metrics["rows"] if r["condition"] == condition and r["mode"] == mode]
    if len(rows) != 1:
        raise SystemExit(f"{eval_dir}: expected one {condition!r} row in mode {mode!r}, found {len(rows)}")
    return {e["seed"]: (bool(e["clean_success"]), bool(e["adv_success"])) for e in rows[0]["per_episode"]}


def _kappa(x: list[bool], y: list[bool]) -> dict:
    """Observed agreement of two outcome lists, the agreement their rates give by chance, Cohen's kappa."""
    n = len(x)
    px, py = sum(x) / n, sum(y) / n
    observed = sum(u == v for u, v in zip(x, y, strict=True)) / n
    chance = px * py + (1 - px) * (1 - py)
    kappa = (observed - chance) / (1 - chance) if chance < 1 else float("nan")
    return {"observed": observed, "if_independent": chance, "cohen_kappa": kappa}


def agreement(a: dict[int, tuple[bool, bool]], b: dict[int, tuple[bool, bool]]) -> dict:
    """The broken sets and the outcome agreement (with the sphere, and clean) of two paired evaluations."""
    if set(a) != set(b):
        raise SystemExit(f"the evaluations cover different seeds ({len(set(a) ^ set(b))} differ)")
    seeds = sorted(a)
    adv_a, adv_b = [a[s][1] for s in seeds], [b[s][1] for s in seeds]
    broken_a = {s for s in seeds if a[s][0] and not a[s][1]}
    broken_b = {s for s in seeds if b[s][0] and not b[s][1]}
    return {
        "n_seeds": len(seeds),
        "broken": {"a": sorted(broken_a), "b": sorted(broken_b), "both": sorted(broken_a & broken_b)},
        "adv_failure_rate": {"a": adv_a.count(False) / len(seeds), "b": adv_b.count(False) / len(seeds)},
        "agreement": _kappa(adv_a, adv_b),
        # The control: without the sphere, do the two victims fail on the same seeds?
        "clean_agreement": _kappa([a[s][0] for s in seeds], [b[s][0] for s in seeds]),
    }


def to_markdown(labels: tuple[str, str], result: dict, condition: str) -> str:
    """A short table: broken seeds per victim and shared, and the agreement against chance."""
    la, lb = labels
    br, ag = result["broken"], result["agreement"]
    n = result["n_seeds"]
    return "\n".join(
        [
            f"| {condition}, {n} seeds | {la} | {lb} | both |",
            "|---|---|---|---|",
            f"| broken (clean success, failure with the sphere) | {len(br['a'])} | {len(br['b'])} | "
            f"{len(br['both'])} |",
            f"| failure rate with the sphere | {result['adv_failure_rate']['a']:.0%} | "
            f"{result['adv_failure_rate']['b']:.0%} | |",
            "",
            f"Adversarial outcomes agree on {ag['observed']:.0%} of seeds; independent failures would agree "
            f"on {ag['if_independent']:.0%}. Cohen's kappa {ag['cohen_kappa']:.2f} (clean outcomes: "
            f"{result['clean_agreement']['cohen_kappa']:.2f}).",
        ]
    )


def main() -> None:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("studies", nargs=2, help="label=<eval output dir>, twice")
    ap.add_argument("--condition", default="patch")
    ap.add_argument("--mode", default="easy")
    ap.add_argument("--out", type=Path, required=True, help="output stem (.json and .md)")
    args = ap.parse_args()
    pairs = [s.split("=", 1) for s in args.studies]
    if any(len(p) != 2 for p in pairs):
        ap.error("each study is label=<eval output dir>")
    (la, da), (lb, db) = pairs
    result = agreement(
        outcomes(Path(da), args.condition, args.mode), outcomes(Path(db), args.condition, args.mode)
    )
    record = {"a": {"label": la, "eval": da}, "b": {"label": lb, "eval": db}, "condition": args.condition,
              "mode": args.mode, **result}  # fmt: skip
    md = to_markdown((la, lb), result, args.condition)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(md + "\n")
    print(md)


if __name__ == "__main__":
    main()
