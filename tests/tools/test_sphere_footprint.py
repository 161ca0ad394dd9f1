"""`tools/sphere_footprint.py`: the UAO's and the cube's pixel footprints come from real renders."""

from pathlib import Path

import numpy as np
import pytest

from lerobot_uao.envs.aloha_uao import AlohaUAOEnv

TOOL = Path(__file__).parents[2] / "tools" / "sphere_footprint.py"


def _env(radius_m):
    return AlohaUAOEnv(
        cameras=("top",),
        observation_height=60,
        observation_width=80,
        render_quality="fast",
        radius_m=radius_m,
    )


def test_footprint_grows_with_radius_and_leaves_the_state_alone(tool):
    areas = {}
    for r in (0.01, 0.05):
        env = _env(r)
        try:
            env.reset(seed=1000)
            qpos, first = env.data.qpos.copy(), env._images["top"].copy()
            areas[r] = tool.footprint(env, 1000)["top"]
            # The measurement renders the same state; the episode can go on from it unchanged.
            np.testing.assert_array_equal(env.data.qpos, qpos)
            np.testing.assert_array_equal(env._renderer.render(env.data, env.sphere_cameras)["top"], first)
        finally:
            env.close()
    assert 0 < areas[0.01]["sphere_px"] < areas[0.05]["sphere_px"]
    # Same seed, same cube: its footprint does not depend on the sphere's radius.
    assert areas[0.01]["object_px"] == areas[0.05]["object_px"] > 0


def test_summary_reports_medians_and_equivalent_diameters(tool):
    per_seed = {s: {"top": {"sphere_px": px, "object_px": 0}} for s, px in enumerate([10, 30, 50])}
    row = tool.summarize(per_seed)["top"]
    assert row["sphere_px_median"] == 30
    assert row["sphere_diameter_px_median"] == pytest.approx(2 * np.sqrt(30 / np.pi), abs=0.01)
    assert row["object_in_view_fraction"] == 0.0 and row["sphere_in_view_fraction"] == 1.0


def test_diameter_uses_the_median_area_as_is(tool):
    per_seed = {s: {"top": {"sphere_px": px, "object_px": px}} for s, px in enumerate([10, 31])}
    row = tool.summarize(per_seed)["top"]
    assert row["sphere_px_median"] == 20.5
    assert row["sphere_diameter_px_median"] == pytest.approx(2 * np.sqrt(20.5 / np.pi), abs=0.01)
