"""`tools/visibility_table.py`: one line per preset, copied from metrics.json."""

import json
from pathlib import Path

import pytest

TOOL = Path(__file__).parents[2] / "tools" / "visibility_table.py"


def _row(condition, visibility, cameras, adv_sr, seen=None):
    row = {"condition": condition, "visibility": visibility, "sphere_cameras": cameras, "n_episodes": 2,
           "clean_sr": 1.0, "adv_sr": adv_sr, "delta_sr": 1.0 - adv_sr, "delta_sr_ci": [-0.05, 0.5], "td": 0.1234}  # fmt: skip
    row["per_episode"] = [{"sphere_visible": s} for s in (seen or [dict.fromkeys(cameras, True)] * 2)]
    return row


def test_lines_pair_patch_with_random_and_count_what_saw_the_sphere(tool, tmp_path):
    metrics = {"rows": [
        {"condition": "clean", "visibility": None},
        _row("random", "all", ["top", "left_wrist"], 1.0),
        _row("patch", "all", ["top", "left_wrist"], 0.5, [{"top": True, "left_wrist": False}] * 2),
        _row("patch", "top", ["top"], 1.5),
    ]}  # fmt: skip
    out = tool.lines(metrics, "placed")
    assert out[0] == (
        "| all (placed) | top, left_wrist | top 2/2, left_wrist 0/2 | 100 | 100 | 50 | **+50 [−5, 50]** | 0.123 |"
    )
    assert out[1].startswith("| top (placed) | top | top 2/2 | 100 | – | 150 | **−50 [")
    (tmp_path / "metrics.json").write_text(json.dumps(metrics))
    tool.main([str(tmp_path), "--out", str(tmp_path / "t.md")])
    assert (tmp_path / "t.md").read_text().startswith(tool.HEADER)


def test_a_missing_evaluation_names_the_file(tool, tmp_path):
    with pytest.raises(SystemExit, match="metrics.json does not exist"):
        tool.main([str(tmp_path / "nope")])
