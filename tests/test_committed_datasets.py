"""The datasets committed under results/: they load with LeRobot and hold what their cards say."""

import json
from pathlib import Path

import pytest

from lerobot_uao.export import read_episodes
from lerobot_uao.patch import Patch

ROOT = Path(__file__).resolve().parents[1]
DATASETS = sorted(p.parents[1] for p in (ROOT / "results").glob("**/meta/info.json"))
# The hardening datasets: (root, victim, patch) as results/hardened/dataset/README.md states them.
HARDENING = {
    "act-aloha-uao-colour": "act-aloha-uao",
    "hardened-victim-colour": "results/hardened_victim",
}


def test_the_hardening_datasets_are_committed():
    names = {p.name for p in DATASETS if p.parent.name == "dataset" and p.parent.parent.name == "hardened"}
    assert names == set(HARDENING)


@pytest.mark.parametrize("root", DATASETS, ids=[str(p.relative_to(ROOT / "results")) for p in DATASETS])
def test_a_committed_dataset_loads_and_pairs_each_seed(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = json.loads((root / "meta" / "uao.json").read_text())
    info = LeRobotDatasetMetadata(meta["repo_id"], root=root)
    rows = read_episodes(root)
    assert info.total_episodes == len(rows) > 0
    assert sum(r["length"] for r in rows) == info.total_frames
    # Each seed's clean episode is followed by its twin under the patch, with the pair's TD on both.
    for clean, adv in zip(rows[::2], rows[1::2], strict=True):
        assert clean["uao/condition"] == "clean" and adv["uao/condition"] in ("patch", "adversarial")
        assert clean["uao/seed"] == adv["uao/seed"] and clean["uao/td"] == adv["uao/td"]
    if root.name in HARDENING:
        assert meta["identity"]["victim"].endswith(HARDENING[root.name])
        red = Patch.load(ROOT / "results" / "colour" / "attack" / "patch")
        assert meta["identity"]["patch_content_hash"] == red.content_hash
        assert [r["uao/seed"] for r in rows[::2]] == list(range(1000, 1008))
