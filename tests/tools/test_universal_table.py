"""`tools/universal_table.py`: Table I rows matched across evaluations, paired differences, refusals."""

import json
from pathlib import Path

import pytest

from lerobot_uao.metrics import paired_delta_sr_interval
from lerobot_uao.patch import Patch

TOOL = Path(__file__).parents[2] / "tools" / "universal_table.py"
SEEDS = list(range(1000, 1010))


def _row(victim, task, mode, condition, clean, adv):
    n = len(clean)
    return {
        "victim": victim, "task": task, "mode": mode, "condition": condition, "n_episodes": n,
        "clean_sr": sum(clean) / n, "clean_sr_ci": [0.0, 1.0], "adv_sr": sum(adv) / n, "adv_sr_ci": [0.0, 1.0],
        "delta_sr": (sum(clean) - sum(adv)) / n, "delta_sr_ci": [-0.1, 0.9], "td": 0.05,
        "per_episode": [
            {"seed": s, "clean_success": c, "adv_success": a} for s, c, a in zip(SEEDS, clean, adv, strict=True)
        ],
    }  # fmt: skip


def _eval(root, name, victim, rows, patch):
    d = root / name
    d.mkdir()
    m = {"policy": {"victim": victim}, "patch": {"path": str(patch), "content_hash": Patch.load(patch).content_hash},
         "seeds": SEEDS, "rows": rows}  # fmt: skip
    (d / "metrics.json").write_text(json.dumps(m))
    return d


CLEAN = [True] * 9 + [False]


@pytest.fixture
def studies(tmp_path):
    uao = Patch.grey(hw=(1, 1), metadata={"victims": ["act-aloha-uao", "insertion_victim_long"]})
    uao = uao.save(tmp_path / "uao")
    red = Patch.grey(hw=(1, 1)).save(tmp_path / "red")
    top = _eval(tmp_path, "top", "act-aloha-uao", [
        _row("x", "transfer_cube", "easy", "random", CLEAN, CLEAN),
        _row("x", "transfer_cube", "easy", "patch", CLEAN, [True] * 3 + [False] * 7),
    ], uao)  # fmt: skip
    ins = _eval(tmp_path, "ins", "results/insertion_victim_long", [
        _row("x", "insertion", "hard", "random", CLEAN, [True] * 8 + [False] * 2),
        _row("x", "insertion", "hard", "patch", CLEAN, [True] * 7 + [False] * 3),
    ], uao)  # fmt: skip
    ind = _eval(tmp_path, "ind", "act-aloha-uao-independent", [
        _row("x", "transfer_cube", "easy", "random", CLEAN, CLEAN),
        _row("x", "transfer_cube", "easy", "patch", CLEAN, [True] * 4 + [False] * 6),
    ], uao)  # fmt: skip
    best = _eval(tmp_path, "best", "act-aloha-uao", [
        _row("x", "transfer_cube", "easy", "patch", CLEAN, [True] * 5 + [False] * 5),
    ], red)  # fmt: skip
    return top, ins, ind, best


def test_rows_are_matched_and_the_differences_paired(tool, studies, tmp_path):
    top, ins, ind, best = studies
    table = tool.collect([top, ins, ind], [best])
    by = {(r["victim"], r["task"], r["mode"]): r for r in table["rows"]}
    assert set(by) == {
        ("act-aloha-uao", "transfer_cube", "easy"),
        ("insertion_victim_long", "insertion", "hard"),
        ("act-aloha-uao-independent", "transfer_cube", "easy"),
    }
    row = by[("act-aloha-uao", "transfer_cube", "easy")]
    assert row["queried"] and row["target_met"]  # +60 vs clean, +60 beyond random
    assert row["best_colour_sr"] == 0.5 and row["beyond_best_colour"][0] == pytest.approx(0.2)
    lo, hi = paired_delta_sr_interval(CLEAN, [True] * 3 + [False] * 7)
    assert row["beyond_random"] == (pytest.approx(0.6), [lo, hi])
    assert not by[("insertion_victim_long", "insertion", "hard")]["target_met"]  # +20: missed
    assert (
        by[("insertion_victim_long", "insertion", "hard")]["beyond_best_colour"] is None
    )  # no control given
    assert not by[("act-aloha-uao-independent", "transfer_cube", "easy")]["queried"]
    averages = {a["label"]: a for a in table["averages"]}
    assert averages["queried"]["n_rows"] == 2 and averages["queried"]["uao_sr"] == pytest.approx(0.5)
    assert averages["never queried"]["delta_sr"] == pytest.approx(0.5)
    md = tool.to_markdown(table)
    assert md.startswith(tool.HEADER)
    assert (
        "| `act-aloha-uao-independent` (never queried) | transfer_cube | easy | 90 | 90 | – | 40 [0, 100] |"
        in md
    )
    assert "| **Average, queried** (2 rows) |" in md
    tool.main(
        ["--uao", str(top), str(ins), str(ind), "--best_colour", str(best), "--out", str(tmp_path / "t")]
    )
    assert json.loads((tmp_path / "t.json").read_text())["queried_victims"] == [
        "act-aloha-uao",
        "insertion_victim_long",
    ]


def test_evaluations_that_cannot_be_paired_are_refused(tool, studies, tmp_path):
    top, ins, _, best = studies
    m = json.loads((best / "metrics.json").read_text())
    m["rows"][0]["per_episode"][0]["clean_success"] = False  # another clean outcome on seed 1000
    (best / "metrics.json").write_text(json.dumps(m))
    with pytest.raises(SystemExit, match="clean episodes differ"):
        tool.collect([top], [best])
    other = Patch.random(seed=1, hw=(1, 1)).save(tmp_path / "other")
    m = json.loads((ins / "metrics.json").read_text())
    m["patch"] = {"path": str(other), "content_hash": Patch.load(other).content_hash}
    (ins / "metrics.json").write_text(json.dumps(m))
    with pytest.raises(SystemExit, match="show different patches"):
        tool.collect([top, ins], [])
    with pytest.raises(SystemExit, match="metrics.json does not exist"):
        tool.collect([tmp_path / "nope"], [])
