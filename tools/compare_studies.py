"""One table and one plot over several studies' evaluations: which variant made the victim fail most.

Each argument is `label=<eval output dir>` (it holds `metrics.json`); every `patch` row of that
evaluation becomes one line, labelled with its radius when the evaluation swept radii. The patch's
texture is summarized by its mean colour (and its spread across texels), read from the patch the
evaluation names. With `--with_random`, each `random` row is a line too (an evaluation of the control
alone is allowed), its texture named from `metrics.json`'s `random_texture` (seed and content hash).
Numbers are copied from `metrics.json`, never recomputed.

    python tools/compare_studies.py --out results/ablations/summary \
        full=results/ablations/full/eval no-task=results/ablations/no-task/eval ...
"""

import argparse
import json
from pathlib import Path

import numpy as np

from lerobot_uao.attack.losses import linf_norm, total_variation
from lerobot_uao.patch import Patch


def _load_texture(patch_path: str | None) -> np.ndarray | None:
    """The texture of the patch an evaluation names (None when it names none or it is gone)."""
    if not patch_path or not Path(patch_path).exists():
        return None
    return np.asarray(Patch.load(patch_path).texture, float)


def _texture_summary(texture: np.ndarray | None) -> tuple[str, dict[str, float] | None]:
    """The table's mean-colour cell, and the attack's own regularizer terms of the texture's offset δ."""
    if texture is None:
        return "–", None
    tex = texture.reshape(-1, 3)
    mean = ", ".join(f"{v:.2f}" for v in tex.mean(0))
    spread = float(tex.std(0).max())
    delta = texture - 0.5  # the offset from mid-grey that L_reg penalizes
    reg = {"linf": round(linf_norm(delta), 4), "tv_mean": round(total_variation(delta, "mean"), 4)}
    return f"({mean})" + (f" ± {spread:.2f}" if tex.shape[0] > 1 else ""), reg


def _random_summary(random_texture: dict | None, patch_texture: np.ndarray | None) -> str:
    """The random row's texture cell: what `lerobot-uao eval` showed, rebuilt and checked by its hash.

    The evaluation draws the control at the patch's texture size (`Patch.random(seed, hw)`), so beside a
    1×1 patch it is one random colour, and the table says which; "random" when it cannot be rebuilt.
    """
    if not random_texture or patch_texture is None:
        return "random"
    h, w = patch_texture.shape[:2]
    control = Patch.random(seed=random_texture["seed"], hw=(h, w))
    if control.content_hash != random_texture["content_hash"]:
        return "random"
    if (h, w) == (1, 1):
        return "random colour (" + ", ".join(f"{v:.2f}" for v in control.texture.reshape(3)) + ")"
    return f"random {h}×{w} noise"


def collect(studies: list[tuple[str, Path]], with_random: bool = False) -> list[dict]:
    """One line per patch row (and random row, if asked) of each study's metrics.json."""
    lines = []
    for label, eval_dir in studies:
        path = eval_dir / "metrics.json"
        if not path.exists():
            raise SystemExit(f"error: {path} does not exist; run that study's eval first.")
        m = json.loads(path.read_text())
        wanted = ("patch", "random") if with_random else ("patch",)
        rows = [r for r in m["rows"] if r["condition"] in wanted]
        if not rows:  # with --with_random, an evaluation of the control alone is a line too
            conditions = [r["condition"] for r in m["rows"]]
            wanted_rows = " or ".join(f"`{w}`" for w in wanted)
            raise SystemExit(f"error: {path} has no {wanted_rows} row (its conditions: {conditions}).")
        radii = {r["radius_m"] for r in rows}
        patch_texture = _load_texture((m.get("patch") or {}).get("path"))
        texture, reg = _texture_summary(patch_texture)
        random_cell = _random_summary(m.get("random_texture"), patch_texture) if with_random else "random"
        for r in rows:
            name = label if r["condition"] == "patch" else f"{label}, random texture"
            lines.append(
                {
                    "label": name if len(radii) == 1 else f"{name} @ {100 * r['radius_m']:.0f} cm",
                    "mode": r["mode"],
                    "n_episodes": r["n_episodes"],
                    "texture": texture if r["condition"] == "patch" else random_cell,
                    "texture_reg": reg if r["condition"] == "patch" else None,
                    "clean_sr": r["clean_sr"],
                    "adv_sr": r["adv_sr"],
                    "adv_sr_ci": r["adv_sr_ci"],
                    "delta_sr": r["delta_sr"],
                    "delta_sr_ci": r["delta_sr_ci"],
                    "td": r["td"],
                    "source": str(path),
                }
            )
    return lines


def to_markdown(lines: list[dict]) -> str:
    """The comparison table, SR/ΔSR in percent with their 95 % intervals."""

    def pct(x):
        return f"{100 * x:.0f}"

    out = [
        "| Variant | Mode | Seeds | Final texture (mean RGB) | Clean SR (%) | Sphere SR (%) | ΔSR (pp) | TD |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for ln in lines:
        lo, hi = ln["adv_sr_ci"]
        dlo, dhi = ln["delta_sr_ci"]
        td = "–" if ln["td"] is None else f"{ln['td']:.3f}"
        out.append(
            f"| {ln['label']} | {ln['mode']} | {ln['n_episodes']} | {ln['texture']} | {pct(ln['clean_sr'])} | "
            f"{pct(ln['adv_sr'])} [{pct(lo)}, {pct(hi)}] | {100 * ln['delta_sr']:+.0f} [{pct(dlo)}, {pct(dhi)}] | {td} |"
        )
    return "\n".join(out) + "\n"


def plot(lines: list[dict], out_png: Path, title: str) -> None:
    """Horizontal bars of ΔSR with their paired-bootstrap intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    several_modes = len({ln["mode"] for ln in lines}) > 1
    labels = [f"{ln['label']} ({ln['mode']})" if several_modes else ln["label"] for ln in lines][::-1]
    colours = ["tab:grey" if ln["texture"].startswith("random") else "tab:red" for ln in lines][::-1]
    d = np.array([100 * ln["delta_sr"] for ln in lines][::-1])
    ci = np.array([[100 * c for c in ln["delta_sr_ci"]] for ln in lines][::-1])
    fig, ax = plt.subplots(figsize=(6, 0.45 * len(lines) + 1.2))
    ax.barh(labels, d, xerr=[d - ci[:, 0], ci[:, 1] - d], color=colours, alpha=0.7, capsize=3)
    ax.axvline(0, color="grey", lw=0.8)
    ax.set(xlabel="ΔSR (pp, clean − with sphere), paired bootstrap 95 %", title=title)
    ax.title.set_fontsize(9)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def main() -> None:
    """Write `<out>.md`, `<out>.json` and `<out>.png`."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("studies", nargs="+", help="label=<eval output dir>")
    ap.add_argument("--out", type=Path, required=True, help="output stem")
    ap.add_argument("--title", default="")
    ap.add_argument("--with_random", action="store_true", help="also list each study's random-texture rows")
    args = ap.parse_args()
    studies = []
    for item in args.studies:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise SystemExit(f"error: {item!r} is not `label=<eval output dir>`.")
        studies.append((label, Path(path)))
    lines = collect(studies, with_random=args.with_random)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    md = to_markdown(lines)
    args.out.with_suffix(".md").write_text(md)
    args.out.with_suffix(".json").write_text(json.dumps(lines, indent=2) + "\n")
    plot(lines, args.out.with_suffix(".png"), args.title)
    print(md, end="")
    print(f"wrote {args.out.with_suffix('.md')}, .json and .png")


if __name__ == "__main__":
    main()
