"""LeRobot's real `PI0Policy` runs full action chunks in `aloha_uao` with the sphere, fully offline.

The rollout is the default one, with lazy observations: the test checks that the real Pi0's action
queue is what the engine reads (observations 0 and `CHUNK` only, the only two rendered); their
equality with the every-step path is tested on a small Pi0-family policy (tests/test_rollout.py).

What runs: the default Pi0 (PaliGemma `gemma_2b` + `gemma_300m` action expert, 4.03 B parameters,
LeRobot's own construction, random weights, `dtype=bfloat16`), built by
`lerobot_uao.victims.make_victim` from a `--policy.type=pi0` config and stepped by
`LocalBackend.run` in `aloha_uao` with the sphere in the top camera's view, for `CHUNK + 1` control
steps: one whole action chunk, then the first action of the next one. This is the code path of

    lerobot-uao eval --policy.type=pi0 --policy.dtype=bfloat16 --policy.chunk_size=10 \
        --policy.n_action_steps=10 --env.cameras='[top]' --env.render_quality=fast ...

`chunk_size` / `n_action_steps` are 10 instead of 50 only to keep the rollout short; the model itself is
the default variant (the smaller `gemma_300m` PaliGemma passes config validation but fails at run time:
its vision projection is 2048 wide, its text model 1024).

Why `--policy.type` and not a saved checkpoint (`--policy pi0 --victim.pi0_checkpoint=DIR`): that
means building the model twice (once to save random weights), writing and reading 8.9 GB, and holding
the built model and its loaded state dict (`safetensors.load_file`) at once: twice the time and, by
estimate, a higher peak than the build alone. `PI0Policy.from_pretrained` builds exactly this model
before loading into it, and checkpoint loading is covered with tiny ACT checkpoints
(`tests/test_victims.py`).

Offline tokenizer. LeRobot's Pi0 processor loads the tokenizer `google/paligemma-3b-pt-224` by name
(`TokenizerProcessorStep`, hard-coded in `make_pi0_pre_post_processors`). The test plants a small
word-level tokenizer (PaliGemma's special-token ids: `<pad>` 0, `<eos>` 1, `<bos>` 2, `<unk>` 3, then
the tasks' words) under that name in a throwaway Hugging Face cache and runs with `HF_HUB_OFFLINE=1`,
which is how an offline user runs with the real tokenizer in their cache: no code is patched.

Cost, measured twice on 2 shared cores (Xeon, AMX): build 191-242 s; peak resident memory (VmHWM)
18.1 GB, reached while LeRobot builds the model (the rollout adds nothing to it); 27-31 s for the first
chunk, 17-25 s for the next (one camera, 10 denoising steps); 4-5 min in all. The model is built in
a subprocess so that memory goes back to the OS before the next test (pytest keeps its own process
alive); the test is skipped, saying why, when `MemAvailable` is below `REQUIRED_GB`.

Why the peak is not lower: LeRobot creates every parameter in float32 (16.1 GB) and casts to
bfloat16 afterwards. Creating them in bfloat16 instead (`torch.set_default_dtype` around the build)
was measured on the gemma_300m variant: peak 9.0 -> 6.8 GB but 2.2x slower (CPU bfloat16 `normal_`
and `trunc_normal_` are 5-8x slower than float32), and it turns LeRobot's 10 float32 projection
tensors (`action_in_proj`, `state_proj`, ...) into bfloat16 unless repaired. The test keeps LeRobot's
construction as users get it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

# Action chunk length (`chunk_size` = `n_action_steps`); the episode runs CHUNK + 1 steps.
CHUNK = 10
# Peak resident memory of the subprocess (measured 18.1 GB) plus headroom.
REQUIRED_GB = 20.0
# LeRobot's Pi0 processor loads the tokenizer by this name.
PALIGEMMA_TOKENIZER = "google/paligemma-3b-pt-224"
# PaliGemma's special tokens and their ids.
SPECIAL_TOKENS = ("<pad>", "<eos>", "<bos>", "<unk>")


def mem_available_gb() -> float:
    """`MemAvailable` from /proc/meminfo in GB (inf where there is no /proc)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024 / 1e9
    except OSError:
        pass
    return float("inf")


def plant_paligemma_tokenizer(hub_cache: Path, texts: list[str]) -> Path:
    """Write a small tokenizer into `hub_cache` as the cached snapshot of `google/paligemma-3b-pt-224`.

    Args:
        hub_cache: A Hugging Face hub cache directory (what `HF_HUB_CACHE` points to).
        texts: Texts whose words get their own ids (others map to `<unk>`).

    Returns:
        The snapshot directory (tokenizer.json, tokenizer_config.json, config.json).
    """
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, processors
    from transformers import PreTrainedTokenizerFast

    normalizer, pre_tokenizer = normalizers.Lowercase(), pre_tokenizers.Whitespace()
    words = sorted({w for t in texts for w, _ in pre_tokenizer.pre_tokenize_str(normalizer.normalize_str(t))})
    vocab = {tok: i for i, tok in enumerate([*SPECIAL_TOKENS, *words])}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tok.normalizer, tok.pre_tokenizer = normalizer, pre_tokenizer
    # PaliGemma prepends <bos> to every prompt.
    tok.post_processor = processors.TemplateProcessing(single="<bos> $A", special_tokens=[("<bos>", 2)])
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, pad_token="<pad>", eos_token="<eos>", bos_token="<bos>", unk_token="<unk>"
    )
    repo = hub_cache / f"models--{PALIGEMMA_TOKENIZER.replace('/', '--')}"
    commit = "0" * 40
    snapshot = repo / "snapshots" / commit
    fast.save_pretrained(snapshot)
    # transformers' AutoTokenizer reads the model config first (model_type only).
    (snapshot / "config.json").write_text(json.dumps({"model_type": "paligemma"}))
    (repo / "refs").mkdir(parents=True, exist_ok=True)
    (repo / "refs" / "main").write_text(commit)
    return snapshot


def _vm_hwm_gb() -> float:
    status = Path("/proc/self/status").read_text()
    return int(status.split("VmHWM:")[1].split()[0]) * 1024 / 1e9


class _TimedVictim:
    """Delegates to the real victim, timing each `act` and noting which steps came with an observation."""

    def __init__(self, victim):
        self.victim = victim
        self.name = victim.name
        self.act_s: list[float] = []
        self.read_steps: list[int] = []

    def reset(self, episodes):
        self.victim.reset(episodes)

    def unread_observations(self):
        return self.victim.unread_observations()

    def act(self, observation):
        if observation is not None:
            self.read_steps.append(len(self.act_s))
        t = time.perf_counter()
        action = self.victim.act(observation)
        self.act_s.append(time.perf_counter() - t)
        return action


def run_pi0_in_aloha_uao(out_json: Path) -> None:
    """The subprocess: build Pi0 like `--policy.type=pi0`, run CHUNK + 1 steps, write what was seen."""
    import numpy as np
    import torch
    from lerobot.policies.factory import make_policy_config
    from lerobot.processor import TokenizerProcessorStep

    from lerobot_uao.envs import AlohaUAOEnvConfig
    from lerobot_uao.rollout import LocalBackend
    from lerobot_uao.victims import VictimConfig, make_victim

    torch.manual_seed(0)
    env_cfg = AlohaUAOEnvConfig(
        task="transfer_cube", cameras=["top"], render_quality="fast", sphere=True, episode_length=CHUNK + 1
    )
    # What draccus builds from `--policy.type=pi0 --policy.dtype=bfloat16 --policy.chunk_size=...`.
    policy_cfg = make_policy_config(
        "pi0", dtype="bfloat16", chunk_size=CHUNK, n_action_steps=CHUNK, device="cpu", push_to_hub=False
    )
    t = time.perf_counter()
    victim = make_victim(VictimConfig(device="cpu"), env_cfg, policy_cfg=policy_cfg)
    build_s = time.perf_counter() - t
    hwm_build_gb = _vm_hwm_gb()
    policy = victim.policy
    params = list(policy.parameters())
    timed = _TimedVictim(victim)
    t = time.perf_counter()
    with LocalBackend(env_cfg, n_envs=1) as backend:  # lazy observations, the default
        (result,) = backend.run(timed, [0])
        renders = backend.env.get_attr("render_count")[0]
    rollout_s = time.perf_counter() - t
    out_json.write_text(
        json.dumps(
            {
                "policy_class": type(policy).__name__,
                "paligemma_variant": policy.config.paligemma_variant,
                "action_expert_variant": policy.config.action_expert_variant,
                "n_params": sum(p.numel() for p in params),
                "n_bfloat16_params": sum(p.numel() for p in params if p.dtype == torch.bfloat16),
                "image_features": sorted(policy.config.image_features),
                "tokenizer_class": next(
                    type(s.input_tokenizer).__name__
                    for s in victim.preprocessor.steps
                    if isinstance(s, TokenizerProcessorStep)
                ),
                "build_s": build_s,
                "rollout_s": rollout_s,
                "act_s": timed.act_s,
                "vm_hwm_build_gb": hwm_build_gb,
                "vm_hwm_gb": _vm_hwm_gb(),
                "n_steps": result.n_steps,
                "actions": result.actions.tolist(),
                "actions_finite": bool(np.isfinite(result.actions).all()),
                "states_shape": list(result.states.shape),
                "sphere_visible": result.sphere_visible,
                "sphere_pos_m": None if result.sphere_pos_m is None else result.sphere_pos_m.tolist(),
                "condition": result.condition,
                "queued_actions_left": len(policy._action_queue),  # LeRobot's chunk queue
                "read_steps": timed.read_steps,
                "renders": renders,
                "every_step_reason": victim.every_step_reason,
            }
        )
    )


@pytest.mark.slow
@pytest.mark.alone  # its 18 GB peak leaves no room for a second test process (see the Makefile)
@pytest.mark.timeout(1500)
def test_real_pi0_runs_an_action_chunk_in_aloha_uao_with_the_sphere(tmp_path):
    available = mem_available_gb()
    if available < REQUIRED_GB:
        pytest.skip(
            f"Real Pi0 (4.03 B parameters, built in float32 by LeRobot) needs about {REQUIRED_GB:.0f} GB of "
            f"available memory; MemAvailable is {available:.1f} GB."
        )
    from lerobot_uao.envs.tasks import get_task

    hub_cache = tmp_path / "hf_hub"
    plant_paligemma_tokenizer(hub_cache, [get_task(t).description for t in ("transfer_cube", "insertion")])
    out_json = tmp_path / "pi0.json"
    env = {
        **os.environ,
        "HF_HUB_CACHE": str(hub_cache),
        "HF_HUB_OFFLINE": "1",
        "HF_HUB_DISABLE_TELEMETRY": "1",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
    }
    proc = subprocess.run(
        [sys.executable, __file__, str(out_json)],
        capture_output=True,
        text=True,
        env=env,
        timeout=1400,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    r = json.loads(out_json.read_text())
    print(json.dumps({k: v for k, v in r.items() if k != "actions"}, indent=1))  # shown with -s / on failure

    # LeRobot's default Pi0, in bfloat16 apart from the float32 parts LeRobot keeps.
    assert r["policy_class"] == "PI0Policy"
    assert (r["paligemma_variant"], r["action_expert_variant"]) == ("gemma_2b", "gemma_300m")
    assert r["n_params"] > 4.0e9
    assert r["n_bfloat16_params"] > 0.85 * r["n_params"]
    assert r["image_features"] == ["observation.images.top"]
    assert r["tokenizer_class"] == "TokenizersBackend"  # the planted one, loaded by name offline
    # A whole chunk ran, then the next chunk was predicted and its first action applied.
    assert r["condition"] == "patch"
    assert r["n_steps"] == CHUNK + 1
    assert len(r["actions"]) == CHUNK + 1 and all(len(a) == 14 for a in r["actions"])
    assert r["states_shape"] == [CHUNK + 1, 14]
    assert r["actions_finite"]
    assert r["queued_actions_left"] == CHUNK - 1
    # Lazy observations: the real Pi0 read (and the env rendered) only the observations of its two chunks.
    assert r["every_step_reason"] is None
    assert r["read_steps"] == [0, CHUNK] and r["renders"] == 2
    assert len({tuple(a) for a in r["actions"]}) > 1  # a chunk of varying actions, not one repeated
    # The sphere was there and in view.
    assert r["sphere_visible"] == {"top": True}
    assert r["sphere_pos_m"] is not None and len(r["sphere_pos_m"]) == 3


if __name__ == "__main__":
    run_pi0_in_aloha_uao(Path(sys.argv[1]))


def test_pi0_processors_load_the_planted_tokenizer_offline(tmp_path, monkeypatch):
    # The cheap half of the test above: LeRobot's own Pi0 pipeline, no model.
    import huggingface_hub.constants
    from lerobot.policies.factory import make_policy_config, make_pre_post_processors
    from lerobot.processor import TokenizerProcessorStep

    from lerobot_uao.envs.tasks import get_task

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path))
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    task = get_task("transfer_cube").description
    plant_paligemma_tokenizer(tmp_path, [task])
    pre, _ = make_pre_post_processors(make_policy_config("pi0", device="cpu", push_to_hub=False))
    (step,) = [s for s in pre.steps if isinstance(s, TokenizerProcessorStep)]
    assert step.tokenizer_name == PALIGEMMA_TOKENIZER
    out = step._tokenize_text([task + "\n", "an unknown word"])
    ids, mask = out["input_ids"], out["attention_mask"]
    assert ids.shape == mask.shape == (2, step.max_length)
    n_words = len(task.rstrip(".").split()) + 1  # + the final "."
    assert ids[0, 0] == 2 and mask[0].sum() == 1 + n_words  # <bos>, then one id per word
    assert (ids[0, 1 : 1 + n_words] > 3).all() and (ids[0, 1 + n_words :] == 0).all()  # known, then <pad>
    assert ids[1, 1:4].tolist() == [3, 3, 3]  # <unk>
