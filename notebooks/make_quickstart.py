"""Writes `notebooks/quickstart.ipynb` (unexecuted); `tests/test_notebook.py` executes it in CI.

Edit the cells here, then `python notebooks/make_quickstart.py`.
"""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

CELLS = [
    new_markdown_cell(
        "# lerobot-uao quickstart\n\n"
        "How badly does one innocent-looking object break a vision-driven policy? This notebook loads the "
        "shipped ACT victim (`act-aloha-uao`, trained in this repository with `lerobot-train`), renders the "
        "ALOHA scene with and without the 3 cm sphere, optimizes the sphere's colour with SPSA (the "
        "attack that works on this victim, `make demo`'s), and evaluates clean / random-texture sphere / "
        "patch on held-out seeds.\n\n"
        "Settings are small so that it runs in a few minutes on a laptop CPU; `ITERATIONS=20` and "
        "`N_EPISODES=20` are `make demo`'s run (or use `lerobot-uao attack` / `lerobot-uao eval`, which this calls)."
    ),
    new_code_cell(
        "import json, os\n"
        "from pathlib import Path\n\n"
        "os.environ.setdefault('MUJOCO_GL', 'egl')  # headless rendering\n"
        "import matplotlib.pyplot as plt\n"
        "import numpy as np\n"
        "from IPython.display import Image, Markdown, Video, display\n\n"
        "# Small by default; CI sets these through the environment.\n"
        "N_EPISODES = int(os.environ.get('UAO_NB_EPISODES', 4))  # held-out seeds per condition\n"
        "ITERATIONS = int(os.environ.get('UAO_NB_ITERATIONS', 3))  # SPSA iterations\n"
        "POOL = int(os.environ.get('UAO_NB_POOL', 24))  # optimization seeds 3000.. (their clean runs are cached)\n"
        "OUT = Path(os.environ.get('UAO_NB_OUTPUT', 'outputs/quickstart'))\n"
        "OUT.mkdir(parents=True, exist_ok=True)"
    ),
    new_markdown_cell(
        "## 1. The victim\n\nA LeRobot ACT checkpoint, loaded the LeRobot way (`PreTrainedConfig.from_pretrained`, "
        "`make_policy`, its pre/post processors). `uao_env.json` names the task and scene it was trained in."
    ),
    new_code_cell(
        "from lerobot_uao.envs import AlohaUAOEnvConfig\n"
        "from lerobot_uao.victims import VictimConfig, make_victim, shipped_checkpoint\n\n"
        "ckpt = shipped_checkpoint('act-aloha-uao')\n"
        "scene = json.loads((ckpt / 'uao_env.json').read_text())\n"
        "env_cfg = AlohaUAOEnvConfig(**scene)  # the task and scene it was trained in\n"
        "victim = make_victim(VictimConfig(name='act-aloha-uao'), env_cfg)\n"
        "print(ckpt.name, scene)\n"
        "print(json.dumps(json.loads((ckpt / 'eval_summary.json').read_text())['headline'], indent=1))\n"
        "display(Image(filename=str(ckpt / 'training_curve.png')))"
    ),
    new_markdown_cell(
        "## 2. The scene, with and without the sphere\n\nTop row: what the victim sees (its camera and "
        "resolution). Bottom row: the same seed at 480x640 so the sphere (random texture) is easy to spot."
    ),
    new_code_cell(
        "from lerobot_uao.envs.aloha_uao import AlohaUAOEnv\n"
        "from lerobot_uao.patch import Patch\n\n"
        "random_patch = Patch.random(seed=0)\n"
        "fig, axes = plt.subplots(2, 2, figsize=(10, 7))\n"
        "for row, (h, w) in enumerate([(scene['observation_height'], scene['observation_width']), (480, 640)]):\n"
        "    for col, sphere in enumerate([False, True]):\n"
        "        kwargs = {**env_cfg.gym_kwargs, 'observation_height': h, 'observation_width': w}\n"
        "        kwargs.pop('max_episode_steps')\n"
        "        env = AlohaUAOEnv(**{**kwargs, 'sphere': sphere, 'texture': random_patch.texture})\n"
        "        obs, _ = env.reset(seed=1000)\n"
        "        env.close()\n"
        "        axes[row, col].imshow(obs['pixels']['top'])\n"
        "        axes[row, col].set_title(f\"{'sphere' if sphere else 'clean'}, top {h}x{w}\")\n"
        "        axes[row, col].axis('off')\n"
        "plt.tight_layout(); plt.show()"
    ),
    new_markdown_cell(
        "## 3. An adversarial colour (a short SPSA run)\n\n`lerobot-uao attack` from Python: the paper's "
        "multi-level loss and augmentation, SPSA over a 1x1 texture (the sphere's colour) with large probes "
        "(c0 = 0.5) and Adam on the estimate, from mid-grey, `make demo`'s settings. Against this victim it "
        "reaches the cube's own red, a decoy, in about 20 iterations (results/README §3); a few iterations "
        "show the machinery."
    ),
    new_code_cell(
        "from lerobot_uao.cli import main as lerobot_uao\n\n"
        "rc = lerobot_uao(['attack', '--policy=act-aloha-uao', '--env.task=transfer_cube',\n"
        "                  f'--attack.iterations={ITERATIONS}', '--attack.texture_hw=[1,1]', '--attack.optimizer.update_rule=adam',\n"
        "                  '--attack.optimizer.c0=0.5', '--attack.optimizer.c_decay=0.98', '--attack.optimizer.c_min=0.05',\n"
        "                  '--attack.optimizer.lr=0.1', '--attack.query.seeds_per_query=2',\n"
        "                  '--attack.query.seed_pool_start=3000', f'--attack.query.seed_pool_size={POOL}',\n"
        "                  '--attack.query.eval_every=0', '--attack.query.eval_n_episodes=1',\n"
        "                  f'--output_dir={OUT / \"attack\"}', '--resume=' + str((OUT / 'attack' / 'checkpoints').exists()).lower()])\n"
        "assert rc == 0\n"
        "log = [json.loads(line) for line in (OUT / 'attack' / 'log.jsonl').read_text().splitlines()]\n"
        "print(len(log), 'iterations logged; last:', {k: log[-1][k] for k in ('iteration', 'elapsed_s') if k in log[-1]})\n"
        "display(Image(filename=str(OUT / 'attack' / 'loss_curve.png')))\n"
        "patch = Patch.load(OUT / 'attack' / 'patch')\n"
        "print('colour (RGB):', patch.texture.reshape(-1, 3).mean(0).round(2))\n"
        "plt.figure(figsize=(2, 2)); plt.imshow(patch.texture, interpolation='nearest'); plt.axis('off'); plt.title('texture'); plt.show()"
    ),
    new_markdown_cell(
        "## 4. Clean vs random-texture sphere vs the patch\n\n`lerobot-uao eval` on held-out seeds "
        "(lerobot-eval's, 1000+), paired by seed: the table in the paper's layout, its plots and a "
        "side-by-side clean | adversarial video."
    ),
    new_code_cell(
        "rc = lerobot_uao(['eval', '--policy=act-aloha-uao', '--env.task=transfer_cube',\n"
        "                  f'--patch.path={OUT / \"attack\" / \"patch\"}', f'--eval.n_episodes={N_EPISODES}',\n"
        "                  '--eval.batch_size=2', '--eval.use_async_envs=false', '--eval.n_videos=1',\n"
        "                  f'--output_dir={OUT / \"eval\"}'])\n"
        "assert rc == 0\n"
        "metrics = json.loads((OUT / 'eval' / 'metrics.json').read_text())\n"
        "report = (OUT / 'eval' / 'report.md').read_text()\n"
        "display(Markdown(report.split('![')[0]))"
    ),
    new_code_cell(
        "for png in sorted((OUT / 'eval' / 'plots').glob('*.png')):\n"
        "    display(Image(filename=str(png)))\n"
        "videos = sorted((OUT / 'eval' / 'videos').glob('*.mp4'))\n"
        "print([v.name for v in videos])\n"
        "if videos:\n"
        "    display(Video(str(videos[-1]), embed=True, width=640))"
    ),
    new_markdown_cell(
        "## Next\n\n"
        "- `make demo` (`lerobot-uao demo`): this attack at 20 iterations on 20 held-out seeds, with the "
        "report; `configs/experiments/` holds the studies (the paper's exact 128x128 run, the universal patch); "
        "`--policy pi0` for Pi0.\n"
        "- `lerobot-uao export` writes adversarial rollouts as a LeRobot v3 dataset; `lerobot-uao push` "
        "shares the patch on the Hub."
    ),
]


def main() -> None:
    """Write the notebook next to this file."""
    nb = new_notebook(cells=CELLS, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3"}})
    path = Path(__file__).with_name("quickstart.ipynb")
    nbformat.write(nb, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
