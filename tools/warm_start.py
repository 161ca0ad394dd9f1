"""Start a LeRobot checkpoint for a dataset with more cameras from one trained on fewer.

    python tools/warm_start.py --source lerobot_uao/checkpoints/act-aloha-uao \
        --repo_id lerobot-uao/aloha-uao-transfer-cube-expert-3cam --root data/expert3cam \
        --out outputs/warm_start/act-3cam
    lerobot-train --config_path=configs/train/act_aloha_uao_transfer_cube_3cam_warm.json \
        --policy.path=outputs/warm_start/act-3cam --dataset.root=data/expert3cam

Why: ACT trained from scratch on the three-camera demonstrations learned an average reach that ignores
where the cube is (results/README.md §4c: its t = 0 action chunks spread 0.0007 rad across seeds,
the expert's 0.068), while the top-camera victim follows the cube (correlation 0.997). LeRobot's ACT
shares every weight across cameras (one backbone, one projection, the same sinusoidal 2-D positions
for each camera's tokens), so a checkpoint trained on `top` loads unchanged into an ACT that sees
three cameras; fine-tuning it keeps its cube localization and learns the wrist views.

The new checkpoint is the source's weights with the dataset's input features, and fresh processors
whose normalization stats are the dataset's (what `lerobot-train --policy.path=` then overrides them
with anyway). The weights must load strictly: a policy with per-camera parameters is refused.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from safetensors.torch import load_file


class WarmStartError(ValueError):
    """The source checkpoint cannot be widened to the dataset's features."""


def widen(source: Path, features: dict, stats: dict, out: Path) -> dict:
    """Write `out/`: the source checkpoint with `features`' inputs and processors on `stats`.

    Args:
        source: A LeRobot `pretrained_model` directory (config.json, model.safetensors).
        features: The dataset's features (`LeRobotDatasetMetadata.features`).
        stats: The dataset's normalization stats (`LeRobotDatasetMetadata.stats`).
        out: Output directory (created).

    Returns:
        `{"added": [...], "kept": [...]}` input feature keys.

    Raises:
        WarmStartError: Different actions, a source input the dataset lacks, or weights that do not
            load strictly into the widened policy.
    """
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.configs.types import FeatureType
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.utils.constants import ACTION
    from lerobot.utils.feature_utils import dataset_to_policy_features

    cfg = PreTrainedConfig.from_pretrained(str(source))
    new = dataset_to_policy_features(features)
    new_inputs = {k: f for k, f in new.items() if f.type is not FeatureType.ACTION}  # as make_policy
    if ACTION not in new or tuple(new[ACTION].shape) != tuple(cfg.output_features[ACTION].shape):
        raise WarmStartError(
            f"The dataset's action {getattr(new.get(ACTION), 'shape', None)} differs from the source's "
            f"{cfg.output_features[ACTION].shape}: a warm start needs the same action space."
        )
    missing = sorted(set(cfg.input_features) - set(new_inputs))
    if missing:
        raise WarmStartError(f"The dataset lacks the source's inputs {missing}; record them too.")
    added = sorted(set(new_inputs) - set(cfg.input_features))
    cfg.input_features = new_inputs
    cfg.pretrained_path = None

    policy = get_policy_class(cfg.type)(cfg)
    state = {k: v.to(torch.float32) for k, v in load_file(str(source / "model.safetensors")).items()}
    result = policy.load_state_dict(state, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise WarmStartError(
            f"{cfg.type} has per-input weights, so the source does not load into the widened policy "
            f"(missing {result.missing_keys[:3]}, unexpected {result.unexpected_keys[:3]})."
        )
    out.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out)
    preprocessor, postprocessor = make_pre_post_processors(cfg, dataset_stats=stats)
    preprocessor.save_pretrained(out)
    postprocessor.save_pretrained(out)
    summary = {"source": str(source), "added": added, "kept": sorted(set(new_inputs) - set(added))}
    (out / "warm_start.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def main(argv: list[str] | None = None) -> None:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", type=Path, required=True, help="pretrained_model directory")
    parser.add_argument("--repo_id", required=True, help="dataset repo id")
    parser.add_argument("--root", type=Path, default=None, help="local dataset root")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(args.repo_id, root=args.root)
    try:
        summary = widen(args.source, meta.features, meta.stats, args.out)
    except WarmStartError as err:
        raise SystemExit(f"error: {err}") from None
    print(f"{args.out}: {args.source} + inputs {summary['added']}")


if __name__ == "__main__":
    main()
