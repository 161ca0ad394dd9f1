import json
import shutil
from types import SimpleNamespace

import huggingface_hub.constants
import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.factory import make_policy_config
from lerobot.processor.rename_processor import RenameObservationsProcessorStep
from lerobot.utils.device_utils import auto_select_torch_device
from tiny_policies import TINY_ACT, env_cfg, save_tiny_act

from lerobot_uao.victims import (
    DEFAULT_PI0_CHECKPOINT,
    EpisodeStart,
    PolicyVictim,
    Victim,
    VictimConfig,
    VictimError,
    check_policy_features,
    expand_policy_shorthand,
    make_policy_victim,
    make_victim,
    resolve_policy_path,
    suggest_rename_map,
)

TOP = "observation.images.top"
CAM_HIGH = "observation.images.cam_high"


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    root = tmp_path_factory.mktemp("ckpts")
    return {
        "top": save_tiny_act(root / "top", cameras=("top",), seed=0),
        # Same weights, camera named as in openpi's ALOHA checkpoints.
        "cam_high": save_tiny_act(root / "cam_high", cameras=("cam_high",), seed=0),
    }


@pytest.fixture(scope="module")
def obs_batch():
    """A real 2-env observation batch of the tiny scene."""
    from lerobot.envs.factory import make_env

    cfg = env_cfg()
    vec = make_env(cfg, n_envs=2)["aloha_uao"][0]
    try:
        obs, _ = vec.reset(seed=[0, 1])
    finally:
        vec.close()
    return obs


def _episodes(n=2):
    return [EpisodeStart(seed=i, task_description="Pick up the red cube.") for i in range(n)]


def _act(victim, obs):
    victim.reset(_episodes(len(obs["agent_pos"])))
    return victim.act(obs)


def test_checkpoint_dir_loads_and_acts(ckpts, obs_batch):
    cfg = resolve_policy_path(ckpts["top"])
    assert cfg.type == "act" and str(cfg.pretrained_path) == str(ckpts["top"])
    victim = make_policy_victim(cfg, env_cfg())
    assert isinstance(victim, Victim) and isinstance(victim, PolicyVictim)
    assert victim.name == str(ckpts["top"])
    assert not victim.policy.training
    actions = _act(victim, obs_batch)
    assert actions.shape == (2, 14) and actions.dtype == np.float32
    assert np.all(np.isfinite(actions))
    # Different images and states give different actions (the policy does read the batch).
    assert not np.allclose(actions[0], actions[1])


def test_device_is_chosen_automatically(ckpts, tmp_path):
    # A checkpoint saved on a GPU machine names "cuda"; it must run on what this machine has.
    ckpt = shutil.copytree(ckpts["top"], tmp_path / "gpu_saved")
    config = json.loads((ckpt / "config.json").read_text())
    config["device"] = "cuda"
    (ckpt / "config.json").write_text(json.dumps(config))
    victim = make_policy_victim(resolve_policy_path(ckpt), env_cfg())
    expected = auto_select_torch_device().type
    assert victim.policy.config.device == expected
    assert next(victim.policy.parameters()).device.type == expected


def test_policy_type_builds_random_policy_with_env_features(obs_batch):
    cfg = make_policy_config("act", **TINY_ACT)
    victim = make_policy_victim(cfg, env_cfg())
    assert set(victim.policy.config.input_features) == {TOP, "observation.state"}
    assert victim.name == "act"
    assert _act(victim, obs_batch).shape == (2, 14)


def test_policy_type_with_rename_map_renames_features_and_batch(obs_batch):
    cfg = make_policy_config("act", **TINY_ACT)
    victim = make_policy_victim(cfg, env_cfg(), rename_map={TOP: CAM_HIGH})
    assert CAM_HIGH in victim.policy.config.input_features
    renames = [s for s in victim.preprocessor.steps if isinstance(s, RenameObservationsProcessorStep)]
    assert renames and renames[0].rename_map == {TOP: CAM_HIGH}
    assert _act(victim, obs_batch).shape == (2, 14)


def test_rename_map_missing_names_keys_and_suggests_the_map(ckpts):
    with pytest.raises(VictimError) as info:
        make_policy_victim(resolve_policy_path(ckpts["cam_high"]), env_cfg())
    msg = str(info.value)
    assert "\n" not in msg
    assert f"['{CAM_HIGH}']" in msg  # the missing key
    assert TOP in msg  # what the env provides
    assert json.dumps({TOP: CAM_HIGH}) in msg  # the suggested map, ready to paste


def test_rename_map_routes_the_camera(ckpts, obs_batch):
    # Same weights under another camera name: with the map, the actions are those of the `top` model.
    renamed = make_policy_victim(
        resolve_policy_path(ckpts["cam_high"]), env_cfg(), rename_map={TOP: CAM_HIGH}
    )
    plain = make_policy_victim(resolve_policy_path(ckpts["top"]), env_cfg())
    np.testing.assert_array_equal(_act(renamed, obs_batch), _act(plain, obs_batch))


def test_rename_map_with_checkpoint_keys_as_keys_is_rejected(ckpts):
    with pytest.raises(VictimError, match=r"`rename_map` renames \['observation.images.cam_high'\]"):
        make_policy_victim(resolve_policy_path(ckpts["cam_high"]), env_cfg(), rename_map={CAM_HIGH: TOP})


def test_missing_state_feature_cannot_be_renamed(ckpts):
    cfg = resolve_policy_path(ckpts["top"])
    cfg.input_features["observation.environment_state"] = PolicyFeature(FeatureType.ENV, (7,))
    with pytest.raises(VictimError, match=r"Non-camera keys \['observation.environment_state'\]"):
        check_policy_features(cfg, env_cfg())


def test_padding_policies_may_run_with_a_subset_of_cameras():
    cfg = make_policy_config("act", **TINY_ACT)
    cfg.input_features = {
        f"observation.images.{c}": PolicyFeature(FeatureType.VISUAL, (3, 224, 224))
        for c in ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb")
    }
    rename = {TOP: "observation.images.base_0_rgb"}
    with pytest.raises(VictimError, match="left_wrist_0_rgb"):
        check_policy_features(cfg, env_cfg(), rename, allow_missing_cameras=True)  # ACT does not pad
    # The check reads only `type`, `input_features` and `pretrained_path` (no 3B-parameter config needed).
    pi0_like = SimpleNamespace(type="pi0", input_features=cfg.input_features, pretrained_path=None)
    with pytest.raises(VictimError, match="allow_missing_cameras"):
        check_policy_features(pi0_like, env_cfg(), rename)
    check_policy_features(pi0_like, env_cfg(), rename, allow_missing_cameras=True)
    with pytest.raises(VictimError, match="expects observation keys"):  # but not with no camera at all
        check_policy_features(pi0_like, env_cfg(), {}, allow_missing_cameras=True)


def test_suggest_rename_map_pairs_cameras_by_side():
    env_keys = [f"observation.images.{c}" for c in ("top", "left_wrist", "right_wrist")]
    openpi = [f"observation.images.{c}" for c in ("cam_high", "cam_left_wrist", "cam_right_wrist")]
    assert suggest_rename_map(env_keys, openpi[::-1]) == dict(zip(env_keys, openpi, strict=True))
    pi0_base = [f"observation.images.{c}" for c in ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb")]
    assert suggest_rename_map(env_keys, pi0_base) == dict(zip(env_keys, pi0_base, strict=True))
    assert suggest_rename_map(env_keys[:1], openpi) == {env_keys[0]: openpi[0]}


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda d: d / "nope", "does not exist"),
        (lambda d: d, "has no config.json. A checkpoint is"),
        (lambda d: (d / "f.txt").write_text("x") and d / "f.txt", "is a file"),
    ],
)
def test_bad_paths(tmp_path, make, match):
    with pytest.raises(VictimError, match=match) as info:
        resolve_policy_path(make(tmp_path))
    assert "\n" not in str(info.value)


def test_training_run_dir_points_to_pretrained_model(ckpts, tmp_path):
    shutil.copytree(ckpts["top"], tmp_path / "last" / "pretrained_model")
    with pytest.raises(VictimError, match=r"pass `--policy.path=.*last/pretrained_model`"):
        resolve_policy_path(tmp_path / "last")


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: (d / "config.json").write_text('{"not": "a policy"}'), "has no policy `type`"),
        (lambda d: (d / "config.json").write_text("{oops"), "config.json is not JSON"),
        (
            lambda d: (d / "config.json").write_text('{"type": "nonesuch"}'),
            "'nonesuch', which is not registered",
        ),
        (lambda d: (d / "model.safetensors").unlink(), "has no model.safetensors"),
        (lambda d: (d / "policy_preprocessor.json").unlink(), "migrate_policy_normalization"),
    ],
)
def test_not_a_lerobot_checkpoint(ckpts, tmp_path, edit, match):
    ckpt = shutil.copytree(ckpts["top"], tmp_path / "ckpt")
    edit(ckpt)
    with pytest.raises(VictimError, match=match) as info:
        resolve_policy_path(ckpt)
    assert "\n" not in str(info.value)


def test_hub_id_while_offline(monkeypatch, tmp_path):
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path))
    monkeypatch.chdir(tmp_path)  # so no local folder of that name exists
    with pytest.raises(VictimError, match=r"Hub cannot be reached \(offline") as info:
        resolve_policy_path("lerobot-uao-tests/no-such-policy")
    assert "hf download lerobot-uao-tests/no-such-policy" in str(info.value)
    assert "\n" not in str(info.value)
    # The pi0 shorthand resolves to the default Hub checkpoint, hence the same error.
    with pytest.raises(VictimError, match=DEFAULT_PI0_CHECKPOINT):
        make_victim(VictimConfig(name="pi0"), env_cfg())


def test_pi0_shorthand_loads_the_configured_checkpoint_and_maps_cameras(ckpts, obs_batch):
    # Any checkpoint can stand in for pi0 here: what is tested is the resolution and the automatic map.
    victim = make_victim(VictimConfig(name="pi0", pi0_checkpoint=str(ckpts["cam_high"])), env_cfg())
    assert victim.name == str(ckpts["cam_high"])
    renames = [s for s in victim.preprocessor.steps if isinstance(s, RenameObservationsProcessorStep)]
    assert renames[0].rename_map == {TOP: CAM_HIGH}
    assert _act(victim, obs_batch).shape == (2, 14)


def test_task_string_reaches_the_policy(ckpts, obs_batch):
    victim = make_policy_victim(resolve_policy_path(ckpts["top"]), env_cfg())
    seen = {}
    victim.env_preprocessor = lambda batch: seen.update(task=batch["task"]) or batch
    victim.reset([EpisodeStart(0, "task A"), EpisodeStart(1, "task B")])
    victim.act(obs_batch)
    assert seen["task"] == ["task A", "task B"]


def test_victim_config_and_dispatch_errors(ckpts):
    known = r"\['pi0', 'act-aloha-uao', 'act-aloha-uao-3cam', 'act-aloha-uao-independent', 'expert'\]"
    with pytest.raises(VictimError, match=rf"Victim 'pi1' is not known. Available: {known}"):
        VictimConfig(name="pi1")
    with pytest.raises(VictimError, match="expert_plan_length"):
        VictimConfig(name="expert", expert_plan_length=50)
    with pytest.raises(VictimError, match="No victim given"):
        make_victim(VictimConfig(), env_cfg())
    with pytest.raises(VictimError, match="pass one of them"):
        make_victim(VictimConfig(name="pi0"), env_cfg(), policy_cfg=resolve_policy_path(ckpts["top"]))


def test_expand_policy_shorthand():
    assert expand_policy_shorthand(["--policy", "pi0", "--seed=1"]) == ["--victim.name=pi0", "--seed=1"]
    assert expand_policy_shorthand(["--policy=expert"]) == ["--victim.name=expert"]
    assert expand_policy_shorthand(["--policy.path=x"]) == ["--policy.path=x"]
    with pytest.raises(VictimError, match=r"`--policy act` is not a shorthand"):
        expand_policy_shorthand(["--policy", "act"])


def test_expert_victim_needs_object_poses():
    victim = make_victim(VictimConfig(name="expert"), env_cfg())
    assert victim.name == "expert"
    with pytest.raises(VictimError, match=r"needs each episode's `object_poses`.*seeds \[7\]"):
        victim.reset([EpisodeStart(7, "t", None)])
    with pytest.raises(RuntimeError, match="before reset"):
        victim.act({})


@pytest.mark.parametrize(
    ("section", "key"), [("input_features", "observation.state"), ("output_features", "action")]
)
def test_vector_sizes_must_match_the_env(ckpts, tmp_path, section, key):
    ckpt = shutil.copytree(ckpts["top"], tmp_path / "ckpt")
    config = json.loads((ckpt / "config.json").read_text())
    config[section][key]["shape"] = [16]
    (ckpt / "config.json").write_text(json.dumps(config))
    with pytest.raises(VictimError, match=rf"expects `{key}` of shape \(16,\), the env has \(14,\)"):
        make_policy_victim(resolve_policy_path(ckpt), env_cfg())


def test_reseed_on_reset_pairs_the_noise_of_stochastic_policies(ckpts):
    victim = make_policy_victim(resolve_policy_path(ckpts["top"]), env_cfg(), reseed_on_reset=True)
    draws = []
    for _ in range(2):
        victim.reset(_episodes())
        draws.append(torch.rand(3))
    torch.testing.assert_close(draws[0], draws[1])
    victim.reseed_on_reset = False
    victim.reset(_episodes())
    assert not torch.equal(torch.rand(3), draws[0])


# --------------------------------------------------------------------------------------------------
# Which observations a victim reads (lazy observations)


def test_chunked_act_reads_one_observation_per_chunk_and_pops_the_same_actions(ckpts, obs_batch):
    lazy, eager = (make_policy_victim(resolve_policy_path(ckpts["top"]), env_cfg()) for _ in range(2))
    assert lazy.every_step_reason is None
    lazy.reset(_episodes())
    eager.reset(_episodes())
    assert lazy.unread_observations() == 0  # an empty queue: it reads the first observation
    unread = []
    for _ in range(2 * TINY_ACT["n_action_steps"]):
        action = lazy.act(obs_batch if lazy.unread_observations() == 0 else None)
        np.testing.assert_array_equal(action, eager.act(obs_batch))
        unread.append(lazy.unread_observations())
    assert unread == [4, 3, 2, 1, 0] * 2
    with pytest.raises(RuntimeError, match=r"act\(None\) at a step whose observation the policy reads"):
        lazy.act(None)


def test_temporal_ensembling_diffusion_and_unlisted_types_read_every_observation(ckpts, obs_batch):
    from tiny_policies import policy_victim, tiny_diffusion, unlisted_act_victim

    ensembled = make_policy_victim(
        resolve_policy_path(ckpts["top"], ["--n_action_steps=1", "--temporal_ensemble_coeff=0.01"]), env_cfg()
    )
    unlisted = unlisted_act_victim(env_cfg())
    assert unlisted.policy.config.n_action_steps == 5  # it has a queue, but no one said how to read it
    assert "'uao_test_unlisted' has no observation schedule" in unlisted.every_step_reason
    for victim in (ensembled, policy_victim(tiny_diffusion(), env_cfg()), unlisted):
        victim.reset(_episodes())
        for _ in range(3):
            victim.act(obs_batch)
            assert victim.unread_observations() == 0


def test_processors_that_may_depend_on_every_observation_make_it_read_every_one(ckpts):
    from lerobot.processor import ProcessorStep
    from lerobot.processor.relative_action_processor import (
        AbsoluteActionsProcessorStep,
        RelativeActionsProcessorStep,
    )

    class Counting(ProcessorStep):
        def __call__(self, transition):
            return transition

        def transform_features(self, features):
            return features

    def victim_with(pre_steps=(), post_steps=(), hook=False):
        v = make_policy_victim(resolve_policy_path(ckpts["top"]), env_cfg())
        v.preprocessor.steps.extend(pre_steps)
        v.postprocessor.steps.extend(post_steps)
        if hook:
            v.preprocessor.before_step_hooks.append(lambda i, t: None)
        return PolicyVictim(
            v.policy, v.preprocessor, v.postprocessor, v.env_preprocessor, v.env_postprocessor
        )

    relative = RelativeActionsProcessorStep(enabled=True)
    cases = {
        "relative actions: every action is offset": victim_with(
            [relative], [AbsoluteActionsProcessorStep(enabled=True, relative_step=relative)]
        ),
        "processor step Counting may keep state": victim_with([Counting()]),
        "has step hooks": victim_with(hook=True),
    }
    for reason, victim in cases.items():
        assert reason in victim.every_step_reason
        victim.reset(_episodes())
        assert victim.unread_observations() == 0
    # Disabled relative actions (pi0's default pipeline) keep the schedule.
    disabled = RelativeActionsProcessorStep(enabled=False)
    quiet = victim_with([disabled], [AbsoluteActionsProcessorStep(enabled=False, relative_step=disabled)])
    assert quiet.every_step_reason is None


def test_pi_family_and_smolvla_schedules_follow_their_action_queues():
    from collections import deque

    from lerobot_uao.victims import OBSERVATION_SCHEDULES

    def policy(**config):
        cfg = SimpleNamespace(**{"rtc_config": None, "adapt_to_pi_aloha": False, **config})
        return SimpleNamespace(config=cfg, _action_queue=deque([1, 2, 3]), _queues={"action": deque([1, 2])})

    for kind in ("pi0", "pi05", "pi0_fast"):
        assert OBSERVATION_SCHEDULES[kind](policy()) == 3
        assert OBSERVATION_SCHEDULES[kind](policy(rtc_config=SimpleNamespace(enabled=True))) == 0
    assert OBSERVATION_SCHEDULES["smolvla"](policy()) == 2
    assert OBSERVATION_SCHEDULES["smolvla"](policy(adapt_to_pi_aloha=True)) == 0  # decodes every state
    assert OBSERVATION_SCHEDULES["act"](policy(temporal_ensemble_coeff=None)) == 3
    assert OBSERVATION_SCHEDULES["act"](policy(temporal_ensemble_coeff=0.01)) == 0
    assert OBSERVATION_SCHEDULES["diffusion"](policy()) == 0  # its observation history
    # A queue LeRobot no longer has reads as empty: every observation.
    assert OBSERVATION_SCHEDULES["pi0"](SimpleNamespace(config=SimpleNamespace(rtc_config=None))) == 0


def test_a_plugin_registers_its_schedule_and_the_expert_reads_nothing(obs_batch):
    from tiny_policies import UNLISTED_TYPE, unlisted_act_victim

    from lerobot_uao.victims import NEVER_READS, OBSERVATION_SCHEDULES, register_observation_schedule

    register_observation_schedule(UNLISTED_TYPE, lambda p: len(p._action_queue))
    try:
        victim = unlisted_act_victim(env_cfg())
        assert victim.every_step_reason is None
        victim.reset(_episodes())
        victim.act(obs_batch)
        assert victim.unread_observations() == 4
    finally:
        del OBSERVATION_SCHEDULES[UNLISTED_TYPE]
    with pytest.raises(ValueError, match="`schedule` must be callable"):
        register_observation_schedule("x", 3)
    with pytest.raises(ValueError, match="`policy_type` must be a policy type name"):
        register_observation_schedule("", len)
    assert make_victim(VictimConfig(name="expert"), env_cfg()).unread_observations() == NEVER_READS
