"""`tools/hardening_table.py`: before / after a defence under one sphere, paired by seed."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TOOL = Path(__file__).parents[2] / "tools" / "hardening_table.py"
SEEDS = list(range(1000, 1010))


def _eval(root, name, clean, adv, condition="patch", mode="easy", seeds=SEEDS):
    n = len(clean)
    row = {
        "condition": condition, "mode": mode, "n_episodes": n, "clean_sr": sum(clean) / n, "adv_sr": sum(adv) / n,
        "delta_sr": (sum(clean) - sum(adv)) / n, "delta_sr_ci": [0.0, 0.5], "td": 0.1, "victim": name,
        "per_episode": [{"seed": s, "clean_success": c, "adv_success": a} for s, c, a in zip(seeds, clean, adv, strict=True)],
    }  # fmt: skip
    d = root / name
    d.mkdir()
    (d / "metrics.json").write_text(json.dumps({"rows": [row]}))
    return d


def test_the_changes_are_paired_by_seed_and_the_table_says_them(tool, tmp_path):
    # Before: 9/10 clean, 4/10 with the sphere. After: 10/10 clean, 8/10 with it.
    before = _eval(tmp_path, "before", [True] * 9 + [False], [True] * 4 + [False] * 6)
    after = _eval(tmp_path, "after", [True] * 10, [True] * 8 + [False] * 2)
    change = tool.compare(tool.sphere_row(before, "easy"), tool.sphere_row(after, "easy"))
    assert change["n_seeds"] == 10
    assert change["clean_change"]["value"] == pytest.approx(0.1)
    assert change["sphere_change"]["value"] == pytest.approx(0.4)
    # ΔSR 50 pp before, 20 pp after: the defence took back 30 pp, seed for seed.
    assert change["delta_sr_reduction"]["value"] == pytest.approx(0.3)
    lo, hi = change["delta_sr_reduction"]["ci"]
    assert lo <= 0.3 <= hi and hi - lo > 0
    assert change["broken"] == {"before": [1004, 1005, 1006, 1007, 1008], "after": [1008, 1009]}
    out = tmp_path / "table"
    proc = subprocess.run(
        [sys.executable, str(TOOL), "--out", str(out), f"red={before},{after}"], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    md = out.with_suffix(".md").read_text()
    assert "| red | 10 | 90 → 100 | 40 → 80 | +50 [+0, +50] | +20 [+0, +50] | +30 [" in md
    assert "(m)" not in md  # TD is dimensionless
    assert json.loads(out.with_suffix(".json").read_text())["studies"][0]["change"]["n_seeds"] == 10


def test_a_random_only_evaluation_is_read_and_mismatched_seeds_are_refused(tool, tmp_path):
    before = _eval(tmp_path, "b", [True] * 10, [True] * 10, condition="random")
    assert tool.sphere_row(before, "easy")["condition"] == "random"
    with pytest.raises(SystemExit, match="no 'patch' or 'random' row in mode 'hard'"):
        tool.sphere_row(before, "hard")
    other = _eval(tmp_path, "o", [True] * 10, [True] * 10, seeds=list(np.arange(2000, 2010).tolist()))
    with pytest.raises(SystemExit, match="different seeds"):
        tool.compare(tool.sphere_row(before, "easy"), tool.sphere_row(other, "easy"))
