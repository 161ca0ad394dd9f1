"""`tools/seed_agreement.py`: per-seed agreement of two victims' adversarial outcomes, by hand."""

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
TOOL = ROOT / "tools" / "seed_agreement.py"


def _eval_dir(tmp_path: Path, name: str, clean: list[bool], adv: list[bool]) -> Path:
    """An eval output dir whose `patch` row has these per-seed successes (seeds 1000..); its `random`
    row succeeds everywhere, so reading the wrong row changes every result."""
    episodes = [
        {"seed": 1000 + i, "clean_success": c, "adv_success": a}
        for i, (c, a) in enumerate(zip(clean, adv, strict=True))
    ]
    unmoved = [e | {"adv_success": True} for e in episodes]
    rows = [{"condition": "random", "mode": "easy", "per_episode": unmoved},
            {"condition": "patch", "mode": "easy", "per_episode": episodes}]  # fmt: skip
    out = tmp_path / name
    out.mkdir()
    (out / "metrics.json").write_text(json.dumps({"rows": rows}))
    return out


def test_agreement_against_chance_by_hand(tool, tmp_path):
    a = tool.outcomes(_eval_dir(tmp_path, "a", [True] * 4, [False, False, False, True]), "patch", "easy")
    b = tool.outcomes(_eval_dir(tmp_path, "b", [True, True, False, True], [False, True, False, True]),
                      "patch", "easy")  # fmt: skip
    result = tool.agreement(a, b)
    # Broken: solved clean, failed with the sphere. Seed 1002 fails clean on b, so it is not broken there.
    assert result["broken"] == {"a": [1000, 1001, 1002], "b": [1000], "both": [1000]}
    # Failure rates 3/4 and 2/4; outcomes agree on 1000, 1002, 1003 -> 0.75, against chance
    # 0.75*0.5 + 0.25*0.5 = 0.5; kappa (0.75 - 0.5) / (1 - 0.5) = 0.5.
    assert result["adv_failure_rate"] == {"a": 0.75, "b": 0.5}
    assert result["agreement"]["observed"] == 0.75
    assert result["agreement"]["if_independent"] == 0.5
    assert result["agreement"]["cohen_kappa"] == 0.5
    # Clean: a solves all, b fails 1002 -> agree on 3/4; chance 1*0.75 + 0 = 0.75; kappa 0.
    assert result["clean_agreement"] == {"observed": 0.75, "if_independent": 0.75, "cohen_kappa": 0.0}


def test_identical_failures_give_kappa_one_and_the_markdown_says_so(tool, tmp_path):
    adv = [False, True, False, True]
    a = tool.outcomes(_eval_dir(tmp_path, "a", [True] * 4, adv), "patch", "easy")
    b = tool.outcomes(_eval_dir(tmp_path, "b", [True] * 4, adv), "patch", "easy")
    result = tool.agreement(a, b)
    assert result["agreement"]["cohen_kappa"] == 1.0
    md = tool.to_markdown(("A", "B"), result, "patch")
    assert "| broken (clean success, failure with the sphere) | 2 | 2 | 2 |" in md
    assert "agree on 100% of seeds; independent failures would agree on 50%" in md


def test_refuses_unpaired_or_missing_rows(tool, tmp_path):
    a = tool.outcomes(_eval_dir(tmp_path, "a", [True] * 3, [True] * 3), "patch", "easy")
    b = tool.outcomes(_eval_dir(tmp_path, "b", [True] * 2, [True] * 2), "patch", "easy")
    with pytest.raises(SystemExit, match="different seeds"):
        tool.agreement(a, b)
    with pytest.raises(SystemExit, match="expected one 'patch' row in mode 'hard'"):
        tool.outcomes(tmp_path / "a", "patch", "hard")
