"""`configs/experiments/`: every study config parses into its command's pipeline config and points at
committed inputs, so the README's "one command per study" keeps working as the configs evolve."""

import json
import re
from pathlib import Path

import draccus
import pytest

from lerobot_uao.scripts.attack import AttackPipelineConfig
from lerobot_uao.scripts.eval import UAOEvalConfig
from lerobot_uao.scripts.export import ExportConfig
from lerobot_uao.victims import SHIPPED_VICTIMS, checkpoint_env_flags

ROOT = Path(__file__).parents[2]
CONFIGS = sorted((ROOT / "configs" / "experiments").glob("*.json"))
COMMANDS = {"attack": AttackPipelineConfig, "eval": UAOEvalConfig, "export": ExportConfig}
# Studies of a committed checkpoint that is not a shipped victim take it on the command line, as the
# README writes them: `lerobot-uao eval --config_path=... --policy.path=<dir>`.
POLICY_PATHS = {
    "insertion_transfer_eval.json": "results/insertion_victim_warm",
    "insertion_long_transfer_eval.json": "results/insertion_victim_long",
    "insertion_colour_attack.json": "results/insertion_victim_long",
    "insertion_colour_eval.json": "results/insertion_victim_long",
    "insertion_colour_export.json": "results/insertion_victim_long",
    "whitebox128_insertion_transfer_eval.json": "results/insertion_victim_long",
    "universal_insertion_eval.json": "results/insertion_victim_long",
    "universal_red_insertion_hard_eval.json": "results/insertion_victim_long",
    **{
        f"hardened_{study}.json": "results/hardened_victim"
        for study in (
            "colour_eval",
            "insertion_colour_eval",
            "random128_eval",
            "adaptive_attack",
            "adaptive_eval",
            "after_colour_export",
            "after_adaptive_export",
        )
    },
}


def _command(path: Path) -> str:
    """The subcommand a study config is for: `main_attack.json` -> attack, `main_eval_expert.json` -> eval."""
    (command,) = [part for part in path.stem.split("_") if part in COMMANDS]
    return command


def test_there_are_studies():
    assert {_command(p) for p in CONFIGS} == set(COMMANDS)


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_config_parses_and_names_committed_inputs(path, monkeypatch):
    policy_path = POLICY_PATHS.get(path.name)
    argv = [] if policy_path is None else [f"--policy.path={ROOT / policy_path}"]
    monkeypatch.setattr("sys.argv", ["lerobot-uao", *argv])  # the README's command line
    monkeypatch.chdir(ROOT)  # the README's commands run at the root: `victims` paths are relative to it
    cfg = draccus.parse(config_class=COMMANDS[_command(path)], config_path=path, args=[])
    raw_victims = json.loads(path.read_text()).get("victims", [])
    for spec in raw_victims:  # a multi-victim attack: shipped victims or committed checkpoints
        assert spec in (*SHIPPED_VICTIMS, "expert") or (
            spec.startswith("results/") and (ROOT / spec / "model.safetensors").is_file()
        ), f"{path.name}: victim {spec!r} is neither shipped nor a committed checkpoint"
    if raw_victims and policy_path is None and cfg.victim.name is None:
        assert [e.label for e in cfg.victim_entries] == [Path(s).name for s in raw_victims]
    elif policy_path is None:
        assert cfg.victim.name in (*SHIPPED_VICTIMS, "expert")  # committed victims only
    else:
        assert cfg.victim.name is None and cfg.policy.pretrained_path == ROOT / policy_path
        assert (ROOT / policy_path / "model.safetensors").is_file()  # a committed checkpoint
    raw = json.loads(path.read_text())
    out = raw.get("output_dir") or raw.get("dataset", {}).get("root")
    assert out.startswith("results/"), "studies write under results/"
    producers = [json.loads(p.read_text()).get("output_dir") for p in CONFIGS]
    # An eval's patch, or an attack's starting patch, is another study's output (or a committed probe):
    # it must be made by a config here.
    for patch in (raw.get("patch", {}).get("path"), raw.get("attack", {}).get("init_patch")):
        if patch is not None:
            assert patch.startswith("results/probes/patches/") or any(
                o and patch == f"{o}/patch" for o in producers
            ), f"{path.name}: no config here produces {patch}"
    if isinstance(cfg, AttackPipelineConfig):
        pool = set(cfg.attack.query.pool)
        # Never optimize on the final evaluation seeds (1000..1049) or the victim's training demos (0..99).
        assert not pool & set(range(1000, 1050)) and not pool & set(range(100))


@pytest.mark.parametrize("doc", ["README.md", "results/README.md"])
def test_documents_name_only_configs_and_files_that_exist(doc):
    """Every study config, results file and image a Results page points to is committed."""
    text = (ROOT / doc).read_text()
    base = (ROOT / doc).parent
    configs = set(re.findall(r"configs/experiments/([\w.-]+\.json)", text))
    assert configs, f"{doc} names no study config"
    for name in configs:
        assert (ROOT / "configs" / "experiments" / name).is_file(), f"{doc} names a missing config {name}"
    # Markdown images and links to local files, relative to the document.
    for target in re.findall(r"\]\(([\w./-]+\.(?:png|md|json))\)", text):
        assert (base / target).is_file(), f"{doc} links to a missing file {target}"


# Committed checkpoints outside the wheel (loaded with `--policy.path=`): the inference mode their config
# carries, and the study whose clean episodes they must give.
REPRODUCED = {
    "results/insertion_victim_warm": (
        {"n_action_steps": 1, "temporal_ensemble_coeff": 0.01},
        "results/insertion_victim_warm/transfer_eval",
    ),
    "results/insertion_victim_long": (
        {"n_action_steps": 100, "temporal_ensemble_coeff": None},
        "results/insertion_victim_long/transfer_eval",
    ),
    "results/hardened_victim": (
        {"n_action_steps": 100, "temporal_ensemble_coeff": None},
        "results/hardened/colour_eval",
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize(
    ("ckpt", "inference", "study_dir"),
    [(c, *v) for c, v in REPRODUCED.items()],
    ids=[Path(c).name for c in REPRODUCED],
)
def test_a_committed_checkpoint_reproduces_its_committed_clean_episodes(ckpt, inference, study_dir, tmp_path):
    """A committed victim (weights and inference mode in its config) gives its study's clean episodes on
    the first seeds, outcome and length alike, so the rows built on it rest on these files."""
    from lerobot_uao.cli import main as cli

    ckpt = ROOT / ckpt
    config = json.loads((ckpt / "config.json").read_text())
    assert {k: config[k] for k in inference} == inference
    study = json.loads((ROOT / study_dir / "metrics.json").read_text())
    n = 4
    rc = cli(
        [
            "eval",
            f"--policy.path={ckpt}",
            "--env.type=aloha_uao",
            *checkpoint_env_flags(ckpt),  # its uao_env.json: task, top camera, 120x160, fast
            "--conditions=[clean]",
            f"--eval.n_episodes={n}",
            "--eval.batch_size=2",  # the study's batches: its first two
            "--eval.use_async_envs=false",
            "--eval.n_videos=0",
            "--seed=1000",
            f"--output_dir={tmp_path}",
        ]
    )
    assert rc == 0
    (row,) = json.loads((tmp_path / "metrics.json").read_text())["rows"]
    keys = ("seed", "clean_success", "n_steps_clean")
    committed = [tuple(e[k] for k in keys) for e in study["rows"][0]["per_episode"][:n]]
    assert [tuple(e[k] for k in keys) for e in row["per_episode"]] == committed
    # Not vacuous: the episodes differ in outcome or, for a victim that solves them all, in length.
    assert len({c[1:] for c in committed}) > 1
