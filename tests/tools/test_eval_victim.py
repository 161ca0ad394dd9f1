"""`tools/eval_victim.py`: the model card describes the checkpoint's own scene and recipe."""

import json
from pathlib import Path

ROOT = Path(__file__).parents[2]
TOOL = ROOT / "tools" / "eval_victim.py"
SHIPPED = ROOT / "lerobot_uao" / "checkpoints" / "act-aloha-uao"


def _checkpoint(tmp_path: Path, name: str, cameras: list[str]) -> Path:
    """A checkpoint directory holding the shipped victim's card inputs, with `cameras` and a job name."""
    ckpt = tmp_path / name
    ckpt.mkdir()
    train = json.loads((SHIPPED / "train_config.json").read_text())
    train["env"]["cameras"] = cameras
    train["job_name"] = "act_aloha_uao_transfer_cube_3cam"
    train["dataset"]["repo_id"] = "lerobot-uao/aloha-uao-transfer-cube-expert-3cam"
    (ckpt / "train_config.json").write_text(json.dumps(train))
    scene = json.loads((SHIPPED / "uao_env.json").read_text()) | {"cameras": cameras}
    (ckpt / "uao_env.json").write_text(json.dumps(scene))
    (ckpt / "training_log.json").write_text((SHIPPED / "training_log.json").read_text())
    return ckpt


def test_card_of_a_three_camera_victim_names_its_cameras_and_recipe(tool, tmp_path):
    ckpt = _checkpoint(tmp_path, "act-aloha-uao-3cam", ["top", "left_wrist", "right_wrist"])
    summary = json.loads((SHIPPED / "eval_summary.json").read_text())
    summary["headline"] |= {"clean_success_rate": 0.7, "wilson_95": [0.56, 0.81]}
    tool.write_card(ckpt, summary, note="Same recipe, three cameras.")
    card = (ckpt / "README.md").read_text()
    assert "| scene | top + left_wrist + right_wrist cameras 120x160" in card
    assert "**70%** [56%, 81%]" in card
    assert "a shipped victim of `lerobot-uao` (`--policy act-aloha-uao-3cam`)" in card
    assert "--env.cameras=[top,left_wrist,right_wrist] --n_episodes=100" in card
    assert "--dataset.repo_id=lerobot-uao/aloha-uao-transfer-cube-expert-3cam" in card
    assert "configs/train/act_aloha_uao_transfer_cube_3cam.json" in card
    assert (ROOT / "configs" / "train" / "act_aloha_uao_transfer_cube_3cam.json").is_file()
    assert "Same recipe, three cameras." in card


def test_card_of_the_shipped_victim_is_what_it_ships_with(tool, tmp_path):
    """Regenerating the shipped card changes nothing but the note, which the summary does not keep."""
    ckpt = tmp_path / "act-aloha-uao"
    ckpt.mkdir()
    for name in ("train_config.json", "uao_env.json", "training_log.json"):
        (ckpt / name).write_text((SHIPPED / name).read_text())
    summary = json.loads((SHIPPED / "eval_summary.json").read_text())
    shipped = (SHIPPED / "README.md").read_text()
    note = next(line for line in shipped.splitlines() if line.startswith("Notes:"))
    tool.write_card(ckpt, summary, note=note)
    card = (ckpt / "README.md").read_text()
    assert "the default victim of `lerobot-uao`" in card
    assert card.replace(" --name act-aloha-uao\n", "\n") == shipped


def test_card_of_a_warm_started_victim_names_its_source_and_the_widening_step(tool, tmp_path):
    ckpt = _checkpoint(tmp_path, "act-aloha-uao-3cam", ["top", "left_wrist", "right_wrist"])
    train = json.loads((ckpt / "train_config.json").read_text())
    train["job_name"] = "act_aloha_uao_transfer_cube_3cam_warm"
    (ckpt / "train_config.json").write_text(json.dumps(train))
    (ckpt / "warm_start.json").write_text(
        json.dumps(
            {
                "source": "lerobot_uao/checkpoints/act-aloha-uao",
                "added": ["observation.images.left_wrist", "observation.images.right_wrist"],
                "kept": [],
            }
        )
    )
    tool.write_card(ckpt, json.loads((SHIPPED / "eval_summary.json").read_text()))
    card = (ckpt / "README.md").read_text()
    assert "| initialization | the weights of `act-aloha-uao`, widened to left_wrist, right_wrist" in card
    assert "ResNet-18 without ImageNet weights" in card and "from scratch" not in card
    assert (
        "python tools/warm_start.py --source lerobot_uao/checkpoints/act-aloha-uao "
        "--repo_id lerobot-uao/aloha-uao-transfer-cube-expert-3cam --out outputs/warm_start/act-aloha-uao-3cam"
    ) in card
    assert (
        "lerobot-train --config_path=configs/train/act_aloha_uao_transfer_cube_3cam_warm.json "
        "--policy.path=outputs/warm_start/act-aloha-uao-3cam \\" in card
    )
    assert (ROOT / "configs" / "train" / "act_aloha_uao_transfer_cube_3cam_warm.json").is_file()


def test_card_of_a_victim_trained_on_other_demonstrations_gives_their_first_seed(tool, tmp_path):
    ckpt = _checkpoint(tmp_path, "act-aloha-uao-independent", ["top"])
    (ckpt / "demos.json").write_text(
        json.dumps({"repo_id": "x/y", "first_seed": 5000, "last_seed": 5099, "n_episodes": 100})
    )
    tool.write_card(ckpt, json.loads((SHIPPED / "eval_summary.json").read_text()))
    card = (ckpt / "README.md").read_text()
    assert "--env.render_quality=fast --n_episodes=100 --seed=5000\n" in card


def test_card_of_a_victim_of_another_task_names_it_in_the_title_and_the_demo_recipe(tool, tmp_path):
    ckpt = _checkpoint(tmp_path, "act-aloha-uao-insertion", ["top"])
    scene = json.loads((ckpt / "uao_env.json").read_text()) | {"task": "insertion"}
    (ckpt / "uao_env.json").write_text(json.dumps(scene))
    summary = json.loads((SHIPPED / "eval_summary.json").read_text())
    summary["headline"]["task"] = "insertion"
    tool.write_card(ckpt, summary)
    card = (ckpt / "README.md").read_text()
    assert card.startswith("# act-aloha-uao-insertion: ACT on aloha_uao insertion (shipped victim)")
    assert "| clean success, insertion Easy |" in card
    assert "--dataset.repo_id=lerobot-uao/aloha-uao-transfer-cube-expert-3cam --env.task=insertion \\" in card


def test_card_of_a_victim_warm_started_on_the_same_inputs_says_only_the_stats_changed(tool, tmp_path):
    ckpt = _checkpoint(tmp_path, "act-aloha-uao-insertion", ["top"])
    warm = {
        "source": "lerobot_uao/checkpoints/act-aloha-uao",
        "added": [],
        "kept": ["observation.images.top"],
    }
    (ckpt / "warm_start.json").write_text(json.dumps(warm))
    tool.write_card(ckpt, json.loads((SHIPPED / "eval_summary.json").read_text()))
    card = (ckpt / "README.md").read_text()
    assert (
        "| initialization | the weights of `act-aloha-uao`, with its inputs unchanged and this dataset's "
        "normalization stats by `tools/warm_start.py` |"
    ) in card
    assert "widened" not in card
