"""`tools/package_victim.py`: the training curve of a run that is not shipped; the demonstrations' record."""

import json
from pathlib import Path

ROOT = Path(__file__).parents[2]
TOOL = ROOT / "tools" / "package_victim.py"
SHIPPED = ROOT / "lerobot_uao" / "checkpoints" / "act-aloha-uao"

# What lerobot-train prints (tqdm's counter, then the rounded step in the log line), two steps and an eval.
LOG = """{'steps': 6000, 'batch_size': 8}
Training:   2%|| 100/6000 [01:40<1:38:20,  1.00s/step]
INFO ot_train.py:641 step:100 smpl:800 ep:3 epch:0.03 loss:27.83 grdn:54.8 lr:1.7e-05 updt_s:1.1 l1_loss:0.684 kld_loss:2.715
Training:  42%|| 2500/6000 [41:40<58:20,  1.00s/step]
INFO ot_train.py:641 step:2K smpl:20K ep:78 epch:0.78 loss:0.092 grdn:1.2 lr:7.3e-05 updt_s:1.0 l1_loss:0.078 kld_loss:0.001
INFO ot_train.py:738 Suite overall aggregated: {'avg_sum_reward': 4.2, 'pc_success': 0.0, 'n_episodes': 10}
"""


def test_curve_only_writes_the_parsed_log_and_a_plot_beside_a_reference(tool, tmp_path):
    log = tmp_path / "train.log"
    log.write_text(LOG)
    out = tmp_path / "three_camera_victim"
    assert tool.write_curve([log], out, reference=SHIPPED) == 2500  # the last logged step
    written = json.loads((out / "training_log.json").read_text())
    assert written["train"] == [
        {"step": 100, "loss": 27.83, "lr": 1.7e-05, "l1_loss": 0.684, "kld_loss": 2.715},
        {"step": 2500, "loss": 0.092, "lr": 7.3e-05, "l1_loss": 0.078, "kld_loss": 0.001},
    ]
    assert written["eval"] == [{"step": 2500, "pc_success": 0.0, "n_episodes": 10}]
    assert (out / "training_curve.png").stat().st_size > 10_000


# Diffusion Policy logs one loss (noise-prediction MSE), no l1_loss / kld_loss.
DIFFUSION_LOG = """{'steps': 6000, 'batch_size': 8}
Training:   2%|| 100/6000 [01:00<59:00,  0.60s/step]
INFO ot_train.py:641 step:100 smpl:800 ep:3 epch:0.03 loss:1.035 grdn:1.215 lr:1.7e-05 updt_s:0.603 data_s:0.020
Training:  50%|| 3000/6000 [30:00<30:00,  0.60s/step]
INFO ot_train.py:641 step:3K smpl:24K ep:94 epch:0.94 loss:0.041 grdn:0.312 lr:6.1e-05 updt_s:0.598 data_s:0.018
"""


def test_a_diffusion_log_keeps_its_one_loss_and_its_curve_draws_it_not_acts_l1(tool, tmp_path):
    log = tmp_path / "train.log"
    log.write_text(DIFFUSION_LOG)
    out = tmp_path / "diffusion"
    assert tool.write_curve([log], out, reference=SHIPPED) == 3000
    written = json.loads((out / "training_log.json").read_text())
    assert written["train"] == [
        {"step": 100, "loss": 1.035, "lr": 1.7e-05},
        {"step": 3000, "loss": 0.041, "lr": 6.1e-05},
    ]
    assert written["eval"] == []
    assert tool.action_loss_key(written) == "loss"
    assert tool.action_loss_key(json.loads((SHIPPED / "training_log.json").read_text())) == "l1_loss"
    assert (out / "training_curve.png").stat().st_size > 10_000


def test_demos_record_reads_the_datasets_episode_seeds(tool, tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    assert tool.demos_record(str(tmp_path), "x/y") is None  # not a dataset here
    episodes = tmp_path / "meta" / "episodes" / "chunk-000"
    episodes.mkdir(parents=True)
    (tmp_path / "meta" / "uao.json").write_text(json.dumps({"kind": "demos"}))
    # A commit in progress wrote episode 3 (seed 5004) but not yet `total_episodes`: it is left out.
    (tmp_path / "meta" / "info.json").write_text(json.dumps({"total_episodes": 3}))
    # Seed 5001 failed and record-demos skipped it: 3 episodes from seeds 5000..5003.
    pq.write_table(
        pa.table({"episode_index": [0, 1], "uao/seed": [5000, 5002]}), episodes / "file-000.parquet"
    )
    pq.write_table(
        pa.table({"episode_index": [2, 3], "uao/seed": [5003, 5004]}), episodes / "file-001.parquet"
    )
    assert tool.demos_record(str(tmp_path), "x/y") == {
        "repo_id": "x/y",
        "first_seed": 5000,
        "last_seed": 5003,
        "n_episodes": 3,
    }


def test_initialization_records_a_path_free_of_this_machine(tool, tmp_path):
    """A fine-tuned committed checkpoint is recorded by its path in the repository, a warm start by the
    recipe's output, and anything else as given."""
    assert tool.initialization(str(SHIPPED), "hardened_victim") == "lerobot_uao/checkpoints/act-aloha-uao"
    warm = tmp_path / "warm"
    warm.mkdir()
    (warm / "warm_start.json").write_text("{}")
    assert tool.initialization(str(warm), "act-aloha-uao-3cam") == "outputs/warm_start/act-aloha-uao-3cam"
    assert tool.initialization("me/some-hub-policy", "x") == "me/some-hub-policy"
