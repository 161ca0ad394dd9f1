"""`lerobot-uao demo` (`make demo`): attack, evaluation, scene images and a report that says what was found."""

import json

import pytest

from lerobot_uao.cli import main as cli
from lerobot_uao.scripts.demo import summarize


@pytest.mark.slow
def test_demo_writes_the_report(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = cli(
        [
            "demo",
            "--iterations=1",
            "--seeds_per_query=1",
            "--seed_pool_size=2",  # 3000, 3001: clean successes of the shipped victim
            "--n_episodes=1",
            "--batch_size=1",
            f"--output_dir={out}",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert f"report: {out / 'report.md'}" in printed
    report = (out / "report.md").read_text()
    assert "act-aloha-uao on transfer_cube" in report
    assert "## What was found" in report and "A 1-iteration SPSA attack on the sphere's colour (1x1" in report
    assert "On 1 held-out seeds the victim succeeds" in report
    for image in ("texture.png", "scene_victim_view.png", "scene.png", "attack/loss_curve.png"):
        assert f"]({image})" in report and (out / image).is_file(), image
    from PIL import Image

    assert Image.open(out / "texture.png").size == (128, 128)  # the 1x1 colour, enlarged
    assert Image.open(out / "scene_victim_view.png").size == (160, 120)  # the victim's camera
    assert Image.open(out / "scene.png").size == (640, 480)
    assert "### random" in report and "### patch" in report, report
    assert "| transfer_cube | easy |" in report
    assert (out / "attack" / "patch" / "config.json").is_file()
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    assert {r["condition"] for r in metrics["rows"]} == {"random", "patch"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["victim"] == "act-aloha-uao"
    assert summary["findings"]["verdict"] in report
    assert set(summary["findings"]) >= {"significant_vs_clean", "significant_vs_random", "vs_random_ci"}


def test_demo_rejects_bad_sizes(tmp_path, capsys):
    assert cli(["demo", "--iterations=0", f"--output_dir={tmp_path}"]) == 2
    assert "error: `iterations` must be >= 1, got 0." in capsys.readouterr().err
    assert cli(["demo", "--seed_pool_start=1000", f"--output_dir={tmp_path}"]) == 2
    assert "overlaps the evaluation seeds 1000..1019: move `seed_pool_start`" in capsys.readouterr().err


def _episodes(clean, adv):
    return [
        {"seed": i, "clean_success": c, "adv_success": a}
        for i, (c, a) in enumerate(zip(clean, adv, strict=True))
    ]


def _row(condition, clean, adv, ci):
    n = len(clean)
    return {"condition": condition, "task": "transfer_cube", "mode": "easy", "n_episodes": n,
            "clean_sr": sum(clean) / n, "adv_sr": sum(adv) / n, "delta_sr": (sum(clean) - sum(adv)) / n,
            "delta_sr_ci": ci, "per_episode": _episodes(clean, adv)}  # fmt: skip


def test_the_verdict_says_plainly_whether_the_attack_is_significant_against_both():
    clean = [True] * 18 + [False] * 2
    strong = [True] * 9 + [False] * 11
    metrics = {"rows": [_row("random", clean, [True] * 17 + [False] * 3, [0.0, 0.15]), _row("patch", clean, strong, [0.25, 0.65])]}  # fmt: skip
    found = summarize(metrics)
    assert found["significant_vs_clean"] and found["significant_vs_random"]
    assert found["vs_random"] == pytest.approx(0.4) and found["vs_random_ci"][0] > 0
    assert (
        "succeeds 90 % clean and 45 % with the patch: ΔSR +45 pp [25, 65] (paired 95 %), significant."
        in found["verdict"]
    )
    assert found["verdict"].endswith("The attack worked: the patch, not just any object, breaks the victim.")
    # A patch no worse than the random sphere: significant against clean, not against random, and said so.
    weak = [True] * 14 + [False] * 6
    metrics = {"rows": [_row("random", clean, weak, [0.1, 0.4]), _row("patch", clean, weak, [0.1, 0.4])]}
    found = summarize(metrics)
    assert found["significant_vs_clean"] and not found["significant_vs_random"]
    assert "more than it, not significant." in found["verdict"]
    assert found["verdict"].endswith(
        "does not show a significant attack against both clean and the random sphere."
    )
