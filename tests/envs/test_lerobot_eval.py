"""Stock `lerobot-eval` evaluates a saved LeRobot policy in `aloha_uao` (through the plugin shim)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from tiny_policies import save_tiny_act


@pytest.mark.slow
def test_stock_lerobot_eval_runs_in_aloha_uao(tmp_path):
    ckpt = save_tiny_act(tmp_path / "act")
    out = tmp_path / "eval"
    lerobot_eval = Path(sys.executable).with_name("lerobot-eval")
    cmd = [
        str(lerobot_eval),
        f"--policy.path={ckpt}",
        "--env.type=aloha_uao",
        "--env.task=transfer_cube",
        "--env.cameras=[top]",
        "--env.observation_height=48",
        "--env.observation_width=64",
        "--env.render_quality=fast",
        "--env.episode_length=8",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",
        "--policy.device=cpu",
        f"--output_dir={out}",
    ]
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    (task,) = info["per_task"]
    assert task["task_group"] == "aloha_uao"
    assert len(task["metrics"]["successes"]) == 2
    assert list(out.glob("videos/**/*.mp4")), "lerobot-eval wrote no video of the episodes"
