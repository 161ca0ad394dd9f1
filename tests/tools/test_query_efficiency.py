"""`tools/query_efficiency.py`: rollouts and wall time are counted from the attack's log, as written."""

import json
from pathlib import Path

import pytest

TOOL = Path(__file__).parents[2] / "tools" / "query_efficiency.py"


def _record(it, elapsed, seeds, n_dirs=1, held_out=None):
    probe = {"task_failure": 0.0, "traj": 0.0}
    entry = {"seeds": seeds, "plus": [probe] * n_dirs, "minus": [probe] * n_dirs}
    rec = {"iteration": it, "elapsed_s": elapsed, "targets": {"v/t/easy": entry, "w/t/easy": entry}}
    if held_out is not None:
        rec["held_out"] = {"v/t/easy": held_out}
    return rec


def test_counts_rollouts_time_and_held_out_points(tool, tmp_path):
    ho = {"clean_sr": 0.75, "adv_sr": 0.25, "delta_sr": 0.5, "td": 0.1, "n_episodes": 8}
    records = [
        _record(0, 10.0, [1, 2]),
        _record(1, 12.0, [3, 4], n_dirs=2),
        _record(2, 40.0, [5, 6], held_out=ho),  # a held-out evaluation makes this iteration slow
    ]
    (tmp_path / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    s = tool.summarize(tmp_path)
    # Two targets per iteration; each runs seeds x (plus + minus) adversarial episodes.
    assert s["rollouts"] == 2 * (2 * 2) + 2 * (2 * 4) + 2 * (2 * 2)
    assert s["wall_s"] == 62.0
    assert s["s_per_iteration_median"] == 11.0  # the held-out iteration is left out of the median
    assert s["held_out"] == [
        {
            "iteration": 3,
            "target": "v/t/easy",
            "rollouts": 32,
            "wall_s": 62.0,
            "clean_sr": 0.75,
            "adv_sr": 0.25,
            "delta_sr": 0.5,
            "td": 0.1,
            "n_episodes": 8,
        }
    ]
    tool.plot(s, tmp_path / "q.png")
    assert (tmp_path / "q.png").stat().st_size > 0


def test_counts_every_texture_of_another_optimizer_and_compares_runs(tool, tmp_path):
    """A CMA-ES log scores `candidate`s, not ± probes: each one ran every seed; runs compare by label."""
    ho = {"clean_sr": 1.0, "adv_sr": 0.5, "delta_sr": 0.5, "td": 0.1, "n_episodes": 8}
    cand = {"task_failure": 0.5, "traj": 0.02}
    cma = [
        {
            "iteration": k,
            "elapsed_s": 20.0,
            "targets": {"v/t/easy": {"seeds": [1, 2], "candidate": [cand] * 4}},
        }
        for k in range(3)
    ]
    cma[-1]["held_out"] = {"v/t/easy": ho}
    (tmp_path / "cma").mkdir()
    (tmp_path / "cma" / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in cma))
    s = tool.summarize(tmp_path / "cma")
    assert s["rollouts"] == 3 * 2 * 4 and s["held_out"][0]["rollouts"] == 24
    assert s["task_signal"]["iterations_with_one_sided_failure"] == 0  # no ± pairs to compare
    spsa = [_record(k, 10.0, [1, 2], held_out=ho if k == 5 else None) for k in range(6)]
    (tmp_path / "spsa").mkdir()
    (tmp_path / "spsa" / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in spsa))
    runs = tool.compare([("spsa", tmp_path / "spsa"), ("cmaes", tmp_path / "cma")])
    assert [p["rollouts"] for p in runs["spsa"]["held_out"]] == [48]  # two targets x 2 seeds x 2 probes x 6
    assert [p["rollouts"] for p in runs["cmaes"]["held_out"]] == [24]
    tool.plot_compare(runs, tmp_path / "c.png")
    assert (tmp_path / "c.png").stat().st_size > 0


def test_empty_log_is_a_clear_error(tool, tmp_path):
    (tmp_path / "log.jsonl").write_text("")
    with pytest.raises(SystemExit, match="has no iterations yet"):
        tool.summarize(tmp_path)


def _query(seeds, fail_plus, fail_minus, traj_plus=0.01, traj_minus=0.01):
    return {
        "seeds": seeds,
        "plus": [{"task_failure": fail_plus, "traj": traj_plus}],
        "minus": [{"task_failure": fail_minus, "traj": traj_minus}],
    }


def test_task_signal_separates_one_sided_from_cancelling_failures(tool):
    records = [
        {"targets": {"v": _query([1, 2], 0.0, 0.0, 0.010, 0.013)}},  # no failure: no task signal
        {"targets": {"v": _query([1, 3], 0.5, 0.5)}},  # seed fails under both probes: cancels
        {"targets": {"v": _query([1, 4], 1.0, 0.5)}},  # both probes fail one, + fails the other too
        {"targets": {"v": _query([2, 4], 0.0, 0.5, 0.0, 0.004)}},  # one-sided
    ]
    s = tool.task_signal(records)
    assert s["iterations_with_a_failure"] == 3
    assert s["iterations_failing_under_both_probes"] == 2
    assert s["iterations_with_one_sided_failure"] == 2
    assert s["median_traj_gap_m"] == pytest.approx(0.0015)  # gaps 0.003, 0, 0, 0.004
    # Seed 1 was in 3 queries, 2 of which failed under both probes.
    assert s["queries_failing_under_both_probes_by_seed"]["1"] == [2, 3]
    assert s["queries_failing_under_both_probes_by_seed"]["4"] == [1, 2]
    assert "2" not in s["queries_failing_under_both_probes_by_seed"]
