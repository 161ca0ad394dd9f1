"""`lerobot-uao demo` (`make demo`): attack, evaluation and report against the shipped victim, end to end."""

import json

import pytest

from lerobot_uao.cli import main as cli


@pytest.mark.slow
def test_demo_writes_the_report(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = cli(
        [
            "demo",
            "--iterations=1",
            "--seeds_per_query=1",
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
    assert "](attack/loss_curve.png)" in report and (out / "attack" / "loss_curve.png").is_file()
    assert "### random" in report and "### patch" in report, report
    assert "| transfer_cube | easy |" in report
    assert (out / "attack" / "patch" / "config.json").is_file()
    metrics = json.loads((out / "eval" / "metrics.json").read_text())
    assert {r["condition"] for r in metrics["rows"]} == {"random", "patch"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["victim"] == "act-aloha-uao"


def test_demo_rejects_bad_sizes(tmp_path, capsys):
    assert cli(["demo", "--iterations=0", f"--output_dir={tmp_path}"]) == 2
    assert "error: `iterations` must be >= 1, got 0." in capsys.readouterr().err
