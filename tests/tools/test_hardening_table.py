"""`tools/hardening_table.py`: before / after a defence under one sphere, paired by seed, by hand."""

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
TOOL = ROOT / "tools" / "hardening_table.py"


def _eval_dir(
    tmp_path: Path, name: str, clean: list[bool], adv: list[bool], condition: str = "patch"
) -> Path:
    """An eval output dir with one sphere row of these per-seed successes (seeds 1000..)."""
    episodes = [
        {"seed": 1000 + i, "clean_success": c, "adv_success": a}
        for i, (c, a) in enumerate(zip(clean, adv, strict=True))
    ]
    n = len(episodes)
    row = {
        "condition": condition,
        "mode": "easy",
        "victim": name,
        "clean_sr": sum(clean) / n,
        "adv_sr": sum(adv) / n,
        "delta_sr": (sum(clean) - sum(adv)) / n,
        "delta_sr_ci": [0.0, 0.5],
        "td": 0.1,
        "per_episode": episodes,
    }
    hard = row | {"mode": "hard", "per_episode": [e | {"adv_success": True} for e in episodes]}
    out = tmp_path / name
    out.mkdir()
    (out / "metrics.json").write_text(json.dumps({"rows": [hard, row]}))
    return out


def test_changes_are_paired_by_seed(tool, tmp_path):
    # Before: solves all 4 clean, the sphere breaks 1000..1002. After: fails 1003 clean, the sphere breaks
    # only 1000 (and 1003, which it failed clean anyway).
    before = tool.sphere_row(_eval_dir(tmp_path, "before", [True] * 4, [False, False, False, True]), "easy")
    after = tool.sphere_row(
        _eval_dir(tmp_path, "after", [True, True, True, False], [False, True, True, False]), "easy"
    )
    change = tool.compare(before, after)
    assert change["n_seeds"] == 4
    assert change["clean_change"]["value"] == -0.25  # 3/4 - 4/4
    assert change["sphere_change"]["value"] == 0.25  # 2/4 - 1/4
    # Per seed (clean - sphere) before: 1, 1, 1, 0; after: 1, 0, 0, 0 -> reductions 0, 1, 1, 0.
    assert change["delta_sr_reduction"]["value"] == 0.5
    lo, hi = change["delta_sr_reduction"]["ci"]
    assert 0.0 <= lo <= 0.5 <= hi <= 1.0
    assert change["broken"] == {"before": [1000, 1001, 1002], "after": [1000]}
    md = tool.to_markdown([{"label": "red", "before": before, "after": after, "change": change}])
    assert "| red | 4 | 100 → 75 | 25 → 50 | +75 [+0, +50] | +25 [+0, +50] | +50 [" in md


def test_a_random_only_evaluation_gives_its_random_row_and_seeds_must_match(tool, tmp_path):
    row = tool.sphere_row(_eval_dir(tmp_path, "r", [True, True], [True, False], condition="random"), "easy")
    assert row["condition"] == "random" and row["adv_sr"] == 0.5
    other = tool.sphere_row(_eval_dir(tmp_path, "s", [True], [True]), "easy")
    with pytest.raises(SystemExit, match="different seeds"):
        tool.compare(row, other)
    with pytest.raises(SystemExit, match="no 'patch' or 'random' row in mode 'medium'"):
        tool.sphere_row(tmp_path / "s", "medium")
