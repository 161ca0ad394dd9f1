"""`red_blob`'s processors: LeRobot's default pipelines (rename, batch, device, identity normalization)."""

from lerobot.processor import make_default_pre_post_processors


def make_red_blob_pre_post_processors(config, dataset_stats=None):
    """The default pre- and post-processors (every feature is IDENTITY-normalized)."""
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
