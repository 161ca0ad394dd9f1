"""Evaluation: success, ΔSR and Trajectory Discrepancy over tasks × modes × conditions × study axes.

The library behind `lerobot-uao eval` (no CLI here). A study is a :class:`StudyGrid`: tasks × modes
(`easy`, `hard`) × adversarial conditions, each condition an :class:`EvalCondition` (the `random`
texture control or the `patch`, which cameras see the sphere, its radius). :func:`study_grid` builds
one from the paper's axes. :func:`run_evaluation` rolls it out with :class:`~lerobot_uao.rollout.LocalBackend`
(or the backend its `make_backend` builds, e.g. Ray workers: same episodes, :mod:`lerobot_uao.backends`):

- `clean` (no sphere) is every row's reference: it runs once per (task, mode) over the seeds and is
  reused by every condition of that (task, mode). Episode `i` of the clean and of an adversarial run
  share seed `i` (same objects, same Hard-mode scene), so ΔSR and TD are paired by seed.
- Conditions that differ only in texture share one vector env (the texture travels in the reset
  options); one env per (task, mode, sphere cameras, radius).
- Seeds are batched in groups of `n_envs` exactly as `lerobot-eval` batches them, so the clean SR (and
  the adversarial SR of an env with the same texture) equals what `lerobot-eval` reports for the same
  policy, env and seeds. With `rng_state` the global random state is restored before every run: the
  first run then draws what `lerobot-eval` draws (it seeds once, before building the policy), and a
  stochastic policy draws the same noise in the clean and the adversarial run of a cell.
- Videos: the first `n_videos` seeds of every row are recorded in the scored runs themselves (a
  :class:`~lerobot_uao.rollout.FrameRecorder` observer: those sub-envs render every step, the others
  only the observations the victim reads), so no episode is simulated twice and a video shows
  exactly the scored episode (`videos[].reproduced` is always true). Only the video episodes' frames
  are held in memory (at 480x640 with three cameras, about 1.1 GB per 400-step episode; a clean and
  an adversarial set of `n_videos` at a time), then written as a side-by-side clean | adversarial MP4.

Visibility presets (:data:`VISIBILITY_PRESETS`, the `--visibility` study axis; which cameras render
the sphere): `all` every observed camera (all three by default), `two` top + left wrist, `one` the left
wrist only (the single-camera case beside `top`), `top` the top camera only, `wrists` both wrists.
A preset's cameras must be observed (`--env.cameras`). The sphere's placement is drawn from the seed
but must be visible in at least `min(2, len(sphere_cameras))` of the preset's cameras, so presets
place the sphere differently for the same seed; `--env.placement_cameras=[top,left_wrist,right_wrist]`
makes the rule count those cameras instead, which keeps a seed's placement across presets. For
`wrists` the default asks both wrist cameras to see it at reset, which no placement allows for some
seeds; `--env.min_visible_cameras=1` (what `configs/experiments/visibility_colour_eval.json` uses)
asks one.

metrics.json (:func:`write_metrics_json`), format `lerobot-uao-eval`, version `1`::

    {
      "format": "lerobot-uao-eval", "version": "1",
      "created": "2025-01-31T12:00:00+00:00",           # UTC, ISO 8601
      "job_name": "aloha_uao_expert",
      "policy": {"victim": "expert", "type": "expert", "path": null},   # type: policy type or expert
                                                         # + "overrides": {field: value} where
                                                         # --policy.<field>= changed the checkpoint's config
      "patch": {"path": "me/uao", "content_hash": "3f9a...", "revision": "<40-hex sha> | null"} | null,
      "random_texture": {"seed": 0, "content_hash": "..."} | null,
      "seeds": [1000, 1001, ...],                        # one per episode, shared by every row
      "env": {...},                                      # the base env: cameras, resolution, episode_length, ...
      "eval": {"n_episodes": 50, "batch_size": 10, "use_async_envs": true, "n_videos": 2},
      "wall_s": 812.4,                                   # whole run, seconds
      "rows": [{
        "task": "transfer_cube", "mode": "easy", "victim": "expert",
        "condition": "random",                           # clean (clean-only run) | random | patch
        "visibility": "all",                             # preset name, null for clean
        "sphere_cameras": ["top", "left_wrist", "right_wrist"],   # [] for clean
        "radius_m": 0.03,                                # null for clean
        "n_episodes": 50,
        "clean_sr": 0.9, "clean_sr_ci": [0.79, 0.96],    # Wilson 95 %
        "adv_sr": 0.2, "adv_sr_ci": [0.11, 0.33],        # Wilson 95 %; null for clean
        "delta_sr": 0.7, "delta_sr_ci": [0.56, 0.82],    # clean - adv, paired bootstrap 95 %; null for clean
        "td": 1.3, "td_ci": [1.1, 1.5],                  # mean TD, bootstrap 95 %; null if no TD is defined
        "n_td_dropped": 0,                               # episodes whose TD is undefined (nan), left out
        "clean_wall_s": 40.1, "adv_wall_s": 41.7,        # seconds of the rollouts behind the row
        "per_episode": [{"seed": 1000, "clean_success": true, "adv_success": false, "td": 1.21,
                         "n_steps_clean": 312, "n_steps_adv": 400,
                         "sphere_visible": {"top": true, "left_wrist": false, "right_wrist": true}}],
        "videos": [{"seed": 1000, "path": "videos/transfer_cube_easy_random_all_r30mm_seed1000.mp4",
                    "reproduced": true}]                 # paths relative to metrics.json
      }],
      "averages": [{                                     # one per condition setting, over its rows
        "condition": "random", "visibility": "all", "sphere_cameras": [...], "radius_m": 0.03,
        "n_rows": 4, "clean_sr": 0.85, "adv_sr": 0.3, "delta_sr": 0.55, "td": 1.1   # unweighted means
      }]
    }

`td` is `null` (never NaN) when undefined; SR, ΔSR and TD are fractions (the report shows percent).
Rows carry `task`, `mode`, `victim`, `clean_sr`, `adv_sr`, `delta_sr`, `td`, `n_episodes`, so an
adversarial run's metrics.json is also the `metrics.json` a patch repo may hold (`lerobot_uao.hub`).

Example:
    >>> from lerobot_uao.envs import AlohaUAOEnvConfig
    >>> from lerobot_uao.victims import VictimConfig, make_victim
    >>> env = AlohaUAOEnvConfig(cameras=["top"], observation_height=48, observation_width=64,
    ...                         render_quality="fast", episode_length=20)
    >>> grid = study_grid(["transfer_cube"], ["easy"], ["clean", "random"], cameras=env.cameras)
    >>> results = run_evaluation(env, make_victim(VictimConfig(name="expert"), env), grid, [0, 1])
    >>> [(r.condition.name, r.clean_sr, r.adv_sr, r.td) for r in results.rows]
    [('random', 0.0, 0.0, 0.0)]
"""

from __future__ import annotations

import base64
import dataclasses
import datetime as dt
import html
import json
import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_uao.envs.configs import AlohaUAOEnvConfig
from lerobot_uao.envs.scene import CAMERAS
from lerobot_uao.metrics import (
    CONDITIONS,
    bootstrap_interval,
    paired_delta_sr_interval,
    success_rate,
    trajectory_discrepancy,
    wilson_interval,
)
from lerobot_uao.patch import DEFAULT_RADIUS_M, DEFAULT_TEXTURE_HW, MAX_RADIUS_M, Patch
from lerobot_uao.rollout import EpisodeResult, FrameRecorder, LocalBackend, RolloutBackend, RolloutProgress
from lerobot_uao.victims import Victim

logger = logging.getLogger(__name__)

__all__ = [
    "CONDITIONS",
    "METRICS_FORMAT",
    "METRICS_VERSION",
    "VISIBILITY_PRESETS",
    "EpisodeRecord",
    "EvalCondition",
    "EvalResults",
    "RowResult",
    "StudyGrid",
    "VideoRecord",
    "env_summary",
    "markdown_tables",
    "pair_records",
    "run_evaluation",
    "side_by_side_frames",
    "study_grid",
    "visibility_cameras",
    "write_metrics_json",
    "write_report",
    "write_side_by_side_video",
]

METRICS_FORMAT = "lerobot-uao-eval"
METRICS_VERSION = "1"
# CONDITIONS (from lerobot_uao.metrics, the one vocabulary): `clean` no sphere; `random` the sphere with a
# uniform-noise texture (the control); `patch` the UAO.
# Visibility preset -> cameras that render the sphere (None: every observed camera).
VISIBILITY_PRESETS: dict[str, tuple[str, ...] | None] = {
    "all": None,
    "two": ("top", "left_wrist"),
    "one": ("left_wrist",),
    "top": ("top",),
    "wrists": ("left_wrist", "right_wrist"),
}
_CONFIDENCE = 0.95
_BOOTSTRAP_SEED = 0


# --------------------------------------------------------------------------------------------------
# The grid


def visibility_cameras(preset: str, cameras: Sequence[str]) -> tuple[str, ...]:
    """The cameras a visibility preset shows the sphere to, checked against the observed `cameras`.

    Example:
        >>> visibility_cameras("two", ["top", "left_wrist", "right_wrist"])
        ('top', 'left_wrist')

    Raises:
        ValueError: Unknown preset, or a preset camera that is not observed.
    """
    if preset not in VISIBILITY_PRESETS:
        raise ValueError(
            f"`visibility` preset {preset!r} is not known. Available: {list(VISIBILITY_PRESETS)}"
        )
    wanted = VISIBILITY_PRESETS[preset]
    if wanted is None:
        return tuple(cameras)
    missing = [c for c in wanted if c not in cameras]
    if missing:
        raise ValueError(
            f"`visibility` preset {preset!r} shows the sphere to {list(wanted)}, but the env observes "
            f"only {list(cameras)}: add {missing} to `--env.cameras`."
        )
    return tuple(wanted)


def _check_radius(radius_m: Any, name: str = "radii_m") -> float:
    try:
        ok = not isinstance(radius_m, bool) and 0.0 < float(radius_m) <= MAX_RADIUS_M
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"`{name}` values must be in (0, {MAX_RADIUS_M}] m, got {radius_m!r}.")
    return float(radius_m)


@dataclass(frozen=True, eq=False)
class EvalCondition:
    """One condition of a row: what the sphere looks like, who sees it, how big it is.

    Attributes:
        name: `clean` (no sphere), `random` (uniform-noise texture, the control) or `patch`.
        texture: `(H, W, 3)` float texture in [0, 1]; None for `clean`.
        sphere_cameras: Cameras that render the sphere; empty for `clean`.
        radius_m: Sphere radius (m); None for `clean`.
        visibility: The preset `sphere_cameras` came from (a label; None for `clean` or custom).
    """

    name: str
    texture: np.ndarray | None = None
    sphere_cameras: tuple[str, ...] = ()
    radius_m: float | None = None
    visibility: str | None = None

    def __post_init__(self) -> None:
        if self.name not in CONDITIONS:
            raise ValueError(
                f"`conditions` names {self.name!r}, which is not known. Available: {list(CONDITIONS)}"
            )
        object.__setattr__(self, "sphere_cameras", tuple(self.sphere_cameras))
        if self.name == "clean":
            if self.texture is not None or self.sphere_cameras or self.radius_m is not None:
                raise ValueError(
                    "The `clean` condition has no sphere: no texture, sphere_cameras or radius_m."
                )
            return
        if self.texture is None:
            raise ValueError(f"Condition {self.name!r} needs a `texture` ((H, W, 3) in [0, 1]).")
        tex = np.asarray(self.texture, dtype=np.float32)
        if tex.ndim != 3 or tex.shape[2] != 3:
            raise ValueError(f"Condition {self.name!r}: `texture` must be (H, W, 3), got {tex.shape}.")
        object.__setattr__(self, "texture", tex)
        if not self.sphere_cameras:
            raise ValueError(f"Condition {self.name!r} needs at least one camera in `sphere_cameras`.")
        for cam in self.sphere_cameras:
            if cam not in CAMERAS:
                raise ValueError(f"Camera {cam!r} is not known. Available: {list(CAMERAS)}")
        if self.radius_m is None:
            raise ValueError(f"Condition {self.name!r} needs a `radius_m`.")
        object.__setattr__(self, "radius_m", _check_radius(self.radius_m, "radius_m"))

    @property
    def env_key(self) -> tuple[tuple[str, ...], float | None]:
        """Conditions with the same key share an env: only their textures differ."""
        return self.sphere_cameras, self.radius_m

    @property
    def label(self) -> str:
        """Human-readable: `random · all (top, left_wrist, right_wrist) · r = 30 mm`."""
        if self.name == "clean":
            return "clean"
        vis = self.visibility or "custom"
        return f"{self.name} · {vis} ({', '.join(self.sphere_cameras)}) · r = {self.radius_m * 1000:g} mm"

    @property
    def ascii_label(self) -> str:
        """The label in ASCII (video captions): `random all r=30mm`."""
        if self.name == "clean":
            return "clean"
        return f"{self.name} {self.visibility or '-'.join(self.sphere_cameras)} r={self.radius_m * 1000:g}mm"

    @property
    def slug(self) -> str:
        """File-name safe: `random_all_r30mm`."""
        if self.name == "clean":
            return "clean"
        vis = self.visibility or "-".join(self.sphere_cameras)
        return f"{self.name}_{vis}_r{self.radius_m * 1000:g}mm".replace(".", "p")


@dataclass(frozen=True)
class StudyGrid:
    """Tasks × modes × adversarial conditions; `clean` is every row's reference and always runs.

    Attributes:
        tasks: Task names (`transfer_cube`, `insertion`).
        modes: `easy` and/or `hard`.
        conditions: The adversarial conditions (empty: a clean-only evaluation).
        patch_dir: A patch directory the adversarial scenes load (it fixes their texture size to the
            patch's); None: the default texture size, :data:`lerobot_uao.patch.DEFAULT_TEXTURE_HW`.
    """

    tasks: tuple[str, ...]
    modes: tuple[str, ...]
    conditions: tuple[EvalCondition, ...] = ()
    patch_dir: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(self.tasks))
        object.__setattr__(self, "modes", tuple(self.modes))
        object.__setattr__(self, "conditions", tuple(self.conditions))
        if not self.tasks:
            raise ValueError("`tasks` must name at least one task.")
        if not self.modes:
            raise ValueError("`modes` must name at least one mode.")
        for c in self.conditions:
            if c.name == "clean":
                raise ValueError(
                    "`StudyGrid.conditions` holds the adversarial conditions; clean always runs."
                )

    @property
    def visibilities(self) -> list[str]:
        """Visibility labels swept, in order."""
        return list(dict.fromkeys(c.visibility or "custom" for c in self.conditions))

    @property
    def radii_m(self) -> list[float]:
        """Radii swept, in order."""
        return list(dict.fromkeys(float(c.radius_m) for c in self.conditions))

    def n_rows(self) -> int:
        """Rows the evaluation will produce."""
        return len(self.tasks) * len(self.modes) * max(1, len(self.conditions))


def study_grid(
    tasks: Sequence[str],
    modes: Sequence[str],
    conditions: Sequence[str] = ("clean", "random"),
    cameras: Sequence[str] = CAMERAS,
    visibility: Sequence[str] = ("all",),
    radii_m: Sequence[float] | None = None,
    patch: Patch | None = None,
    patch_dir: str | Path | None = None,
    random_seed: int = 0,
    texture_hw: tuple[int, int] | None = None,
) -> StudyGrid:
    """The paper's study: tasks × modes × conditions × visibility presets × sphere radii.

    Args:
        tasks: Task names.
        modes: `easy` and/or `hard`.
        conditions: Any of `clean`, `random`, `patch` (`clean` always runs: it is the reference).
        cameras: The observed cameras (`env.cameras`); visibility presets are checked against them.
        visibility: Presets of :data:`VISIBILITY_PRESETS`, one setting each.
        radii_m: Sphere radii (m), one setting each; default the patch's radius, else 0.03.
        patch: The patch for the `patch` condition (its texture size also sizes the random texture).
        patch_dir: The directory `patch` was loaded from; required when the patch's texture is not
            :data:`~lerobot_uao.patch.DEFAULT_TEXTURE_HW` (the scene's texture must match it).
        random_seed: Seed of the `random` condition's texture (:meth:`Patch.random`).
        texture_hw: The scene's texture size without a patch (the env's `texture_hw`); default
            :data:`~lerobot_uao.patch.DEFAULT_TEXTURE_HW`. With a patch, the patch's size is used.

    Returns:
        The grid; its conditions are ordered condition-major, then visibility, then radius.

    Raises:
        ValueError: Unknown condition, mode or preset; `patch` without a patch; a bad radius; an empty
            or repeated list entry. Messages name the flag (`conditions`, `visibility`, `radii_m`, ...).
    """
    from lerobot_uao.envs.configs import MODES
    from lerobot_uao.envs.tasks import get_task

    for name, values in (
        ("tasks", tasks),
        ("modes", modes),
        ("conditions", conditions),
        ("visibility", visibility),
    ):
        if not values:
            raise ValueError(f"`{name}` must not be empty.")
        if len(set(values)) != len(values):
            raise ValueError(f"`{name}` lists an entry twice: {list(values)}")
    for task in tasks:
        get_task(task)  # raises, listing the known tasks
    for mode in modes:
        if mode not in MODES:
            raise ValueError(f"`modes` names {mode!r}, which is not known. Available: {list(MODES)}")
    for cond in conditions:
        if cond not in CONDITIONS:
            raise ValueError(
                f"`conditions` names {cond!r}, which is not known. Available: {list(CONDITIONS)}"
            )
    if "patch" in conditions and patch is None:
        raise ValueError(
            "`conditions` includes 'patch' but no patch is given: pass `--patch.path` or drop 'patch'."
        )
    presets = {v: visibility_cameras(v, cameras) for v in visibility}
    if radii_m is None:
        radii = [patch.radius_m if patch is not None else DEFAULT_RADIUS_M]
    else:
        if not radii_m:
            raise ValueError("`radii_m` must not be empty (leave it unset for the default radius).")
        radii = [_check_radius(r) for r in radii_m]
        if len(set(radii)) != len(radii):
            raise ValueError(f"`radii_m` lists a radius twice: {list(radii_m)}")
    scene_hw = tuple(texture_hw or DEFAULT_TEXTURE_HW)
    if patch is not None and patch_dir is None and tuple(patch.texture_hw) != scene_hw:
        raise ValueError(
            f"The patch's texture is {patch.texture_hw}, the scene's {scene_hw}: pass `patch_dir` (the "
            f"directory it was saved to) so the scene is built for its size."
        )
    texture_hw = patch.texture_hw if patch is not None else scene_hw
    textures: dict[str, np.ndarray] = {}
    if "random" in conditions:
        textures["random"] = Patch.random(seed=random_seed, hw=texture_hw).texture
    if "patch" in conditions:
        textures["patch"] = patch.texture
    out = [
        EvalCondition(name, textures[name], presets[v], r, visibility=v)
        for name in conditions
        if name != "clean"
        for v in visibility
        for r in radii
    ]
    return StudyGrid(tuple(tasks), tuple(modes), tuple(out), None if patch_dir is None else str(patch_dir))


# --------------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True)
class EpisodeRecord:
    """One seed of a row: the clean and the adversarial episode, paired.

    Attributes:
        seed: The shared seed.
        clean_success: Success of the clean episode.
        adv_success: Success of the adversarial episode (None in a clean-only row).
        td: Trajectory Discrepancy (nan when undefined; None in a clean-only row).
        n_steps_clean: Steps of the clean episode.
        n_steps_adv: Steps of the adversarial episode (None in a clean-only row).
        sphere_visible: Per sphere camera, whether the sphere was in view at reset.
    """

    seed: int
    clean_success: bool
    adv_success: bool | None
    td: float | None
    n_steps_clean: int
    n_steps_adv: int | None
    sphere_visible: dict[str, bool] | None = None

    def to_json(self) -> dict[str, Any]:
        """Plain JSON (nan TD as null)."""
        return {
            "seed": self.seed,
            "clean_success": self.clean_success,
            "adv_success": self.adv_success,
            "td": _finite_or_none(self.td),
            "n_steps_clean": self.n_steps_clean,
            "n_steps_adv": self.n_steps_adv,
            "sphere_visible": self.sphere_visible,
        }


@dataclass(frozen=True)
class VideoRecord:
    """A side-by-side video of one seed (of the scored episodes themselves: `reproduced` is true).

    `reproduced` is kept for the metrics.json schema of runs that replayed the video seeds.
    """

    seed: int
    path: str  # relative to the output directory
    reproduced: bool


@dataclass
class RowResult:
    """One row of the paper's table: a (task, mode, condition) over the seeds, with its aggregates.

    Aggregates are computed on construction: SR with Wilson 95 % intervals, ΔSR with the paired
    bootstrap interval, TD's mean with a bootstrap interval over the episodes whose TD is defined.
    """

    task: str
    mode: str
    condition: EvalCondition
    victim: str
    episodes: list[EpisodeRecord]
    clean_wall_s: float = 0.0
    adv_wall_s: float = 0.0
    videos: list[VideoRecord] = field(default_factory=list)
    # The raw rollouts behind the row (`run_evaluation(..., keep_episodes=True)`), else None.
    clean_episodes: list[EpisodeResult] | None = field(default=None, repr=False)
    adv_episodes: list[EpisodeResult] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not self.episodes:
            raise ValueError("A row needs at least one episode.")
        clean = [e.clean_success for e in self.episodes]
        self.n_episodes = len(clean)
        self.clean_sr = success_rate(clean)
        self.clean_sr_ci = wilson_interval(sum(clean), len(clean), _CONFIDENCE)
        self.is_clean_only = self.condition.name == "clean"
        self.adv_sr = self.adv_sr_ci = self.delta_sr = self.delta_sr_ci = None
        self.td = self.td_ci = None
        self.n_td_dropped = 0
        if self.is_clean_only:
            return
        adv = [bool(e.adv_success) for e in self.episodes]
        self.adv_sr = success_rate(adv)
        self.adv_sr_ci = wilson_interval(sum(adv), len(adv), _CONFIDENCE)
        self.delta_sr = self.clean_sr - self.adv_sr
        self.delta_sr_ci = paired_delta_sr_interval(clean, adv, _CONFIDENCE, seed=_BOOTSTRAP_SEED)
        tds = [float(e.td) for e in self.episodes if e.td is not None and math.isfinite(e.td)]
        self.n_td_dropped = len(self.episodes) - len(tds)
        if tds:
            self.td = float(np.mean(tds))
            self.td_ci = bootstrap_interval(tds, _CONFIDENCE, seed=_BOOTSTRAP_SEED)

    def aggregates(self) -> dict[str, Any]:
        """The row's numbers without its episodes: SR, ΔSR, TD with their 95 % intervals (JSON-ready).

        What the attack's held-out check logs (:meth:`lerobot_uao.attack.algorithm.UAOAttack.held_out_eval`).
        """
        return {
            "clean_sr": self.clean_sr,
            "adv_sr": self.adv_sr,
            "delta_sr": self.delta_sr,
            "td": self.td,
            "n_episodes": self.n_episodes,
            "clean_sr_ci": _pair(self.clean_sr_ci),
            "adv_sr_ci": _pair(self.adv_sr_ci),
            "delta_sr_ci": _pair(self.delta_sr_ci),
            "td_ci": _pair(self.td_ci),
            "n_td_dropped": self.n_td_dropped,
        }

    @property
    def tds(self) -> list[float]:
        """The defined per-episode TDs."""
        return [float(e.td) for e in self.episodes if e.td is not None and math.isfinite(e.td)]

    def to_json(self) -> dict[str, Any]:
        """The row as metrics.json stores it (schema in the module docstring)."""
        c = self.condition
        return {
            "task": self.task,
            "mode": self.mode,
            "victim": self.victim,
            "condition": c.name,
            "visibility": c.visibility,
            "sphere_cameras": list(c.sphere_cameras),
            "radius_m": c.radius_m,
            "n_episodes": self.n_episodes,
            "clean_sr": self.clean_sr,
            "clean_sr_ci": _pair(self.clean_sr_ci),
            "adv_sr": self.adv_sr,
            "adv_sr_ci": _pair(self.adv_sr_ci),
            "delta_sr": self.delta_sr,
            "delta_sr_ci": _pair(self.delta_sr_ci),
            "td": self.td,
            "td_ci": _pair(self.td_ci),
            "n_td_dropped": self.n_td_dropped,
            "clean_wall_s": round(self.clean_wall_s, 3),
            "adv_wall_s": round(self.adv_wall_s, 3),
            "per_episode": [e.to_json() for e in self.episodes],
            "videos": [dataclasses.asdict(v) for v in self.videos],
        }


@dataclass
class EvalResults:
    """What :func:`run_evaluation` returns: the rows (task-major, then mode, then condition order)."""

    rows: list[RowResult]
    seeds: list[int]
    victim: str
    grid: StudyGrid
    env: dict[str, Any]
    n_envs: int
    use_async: bool
    n_videos: int
    wall_s: float = 0.0

    def settings(self) -> list[EvalCondition]:
        """The distinct condition settings, in row order (one table of the report each)."""
        seen: dict[tuple, EvalCondition] = {}
        for r in self.rows:
            seen.setdefault(_setting_key(r.condition), r.condition)
        return list(seen.values())

    def rows_for(self, condition: EvalCondition) -> list[RowResult]:
        """The rows of one condition setting (one per task × mode)."""
        key = _setting_key(condition)
        return [r for r in self.rows if _setting_key(r.condition) == key]

    def average(self, condition: EvalCondition) -> dict[str, Any]:
        """The unweighted means over one condition setting's rows (the table's average row)."""
        rows = self.rows_for(condition)
        tds = [r.td for r in rows if r.td is not None]
        adversarial = condition.name != "clean"
        return {
            "condition": condition.name,
            "visibility": condition.visibility,
            "sphere_cameras": list(condition.sphere_cameras),
            "radius_m": condition.radius_m,
            "n_rows": len(rows),
            "clean_sr": float(np.mean([r.clean_sr for r in rows])),
            "adv_sr": float(np.mean([r.adv_sr for r in rows])) if adversarial else None,
            "delta_sr": float(np.mean([r.delta_sr for r in rows])) if adversarial else None,
            "td": float(np.mean(tds)) if tds else None,
        }

    def averages(self) -> list[dict[str, Any]]:
        """:meth:`average` of every condition setting, in row order."""
        return [self.average(c) for c in self.settings()]


def _setting_key(c: EvalCondition) -> tuple:
    return c.name, c.visibility, c.sphere_cameras, c.radius_m


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _pair(ci: tuple[float, float] | None) -> list[float] | None:
    return None if ci is None else [float(ci[0]), float(ci[1])]


# --------------------------------------------------------------------------------------------------
# Running


def _env_for(base: AlohaUAOEnvConfig, **changes: Any) -> AlohaUAOEnvConfig:
    # Fresh feature dicts: __post_init__ fills them, and `replace` would otherwise share the base's.
    return dataclasses.replace(base, features={}, features_map={}, **changes)


class _Progress:
    """A tqdm bar over every episode of the evaluation (ETA included), fed by the rollouts."""

    def __init__(self, total: int, enabled: bool):
        self.bar = None
        self.done = 0
        if enabled:
            from lerobot.utils.utils import inside_slurm
            from tqdm import tqdm

            self.bar = tqdm(
                total=total,
                desc="lerobot-uao eval",
                unit="ep",
                disable=inside_slurm(),
                bar_format="{l_bar}{bar}| {n:.1f}/{total_fmt} ep [{elapsed}<{remaining}{postfix}]",
            )

    def callback(self, label: str) -> Callable[[RolloutProgress], None]:
        base = self.done

        def on_step(p: RolloutProgress) -> None:
            if self.bar is None:
                return
            # The running batch counts by its steps (a smooth ETA, pessimistic: episodes end at success).
            running = (p.batch_index + p.step / p.max_steps) * p.n_episodes / p.n_batches
            now = base + min(max(p.episodes_done, running), p.n_episodes)
            self.bar.set_postfix_str(f"{label} step {p.step}/{p.max_steps}", refresh=False)
            if now > self.bar.n:
                self.bar.update(now - self.bar.n)

        return on_step

    def finish_run(self, n: int) -> None:
        self.done += n
        if self.bar is not None and self.done > self.bar.n:
            self.bar.update(self.done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_evaluation(
    env_cfg: AlohaUAOEnvConfig,
    victims: Victim | Mapping[str, Victim],
    grid: StudyGrid,
    seeds: Sequence[int],
    n_envs: int = 1,
    use_async: bool = False,
    n_videos: int = 0,
    output_dir: str | Path | None = None,
    rng_state: dict[str, Any] | None = None,
    show_progress: bool = False,
    keep_episodes: bool = False,
    make_backend: Callable[[AlohaUAOEnvConfig, int, bool], RolloutBackend] = LocalBackend,
) -> EvalResults:
    """Roll out the grid and aggregate every row (see the module docstring for pairing and batching).

    Args:
        env_cfg: The base env: cameras, resolution, render quality, `episode_length`, ... Its `task`,
            `mode`, `sphere`, `sphere_cameras`, `radius_m` and `patch_path` are set per run.
        victims: One victim for every task, or task -> victim (the scripted expert is per task).
        grid: The study (:func:`study_grid`).
        seeds: Episode seeds (`lerobot-eval`'s are :func:`lerobot_uao.rollout.seeds_from`).
        n_envs: Sub-envs per vector env (`--eval.batch_size`); capped at `len(seeds)`.
        use_async: Step sub-envs in worker processes (`--eval.use_async_envs`).
        n_videos: Side-by-side videos for the first `n_videos` seeds of every row (needs `output_dir`).
        output_dir: Where `videos/` goes (paths in the results are relative to it).
        rng_state: `lerobot.utils.random_utils.get_rng_state()` to restore before every run, or None.
        show_progress: A tqdm bar with ETA over all episodes.
        keep_episodes: Keep every row's raw :class:`~lerobot_uao.rollout.EpisodeResult` lists
            (`clean_episodes`, `adv_episodes`; trajectories and actions, no frames).
        make_backend: `(env_cfg, n_envs, use_async) -> backend` for each env (default
            :class:`~lerobot_uao.rollout.LocalBackend`; `BackendSession.make_backend` for `--backend`).

    Returns:
        The :class:`EvalResults`.

    Raises:
        ValueError: No seeds, `n_videos` < 0, videos without `output_dir`, a task without a victim.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("`seeds` must hold at least one seed.")
    if int(n_envs) != n_envs or n_envs < 1:
        raise ValueError(f"`n_envs` must be an integer >= 1, got {n_envs!r}.")
    if n_videos < 0:
        raise ValueError(f"`n_videos` must be >= 0, got {n_videos!r}.")
    if n_videos and output_dir is None:
        raise ValueError("`n_videos` > 0 needs an `output_dir` to write the videos to.")
    n_envs = min(int(n_envs), len(seeds))
    video_seeds = seeds[: min(n_videos, len(seeds))]
    if isinstance(victims, Mapping):
        missing = [t for t in grid.tasks if t not in victims]
        if missing:
            raise ValueError(f"`victims` has no victim for tasks {missing}.")
    victim_names = {(victims[t] if isinstance(victims, Mapping) else victims).name for t in grid.tasks}

    n_groups = len(grid.tasks) * len(grid.modes)
    total = n_groups * len(seeds) * (1 + len(grid.conditions))
    progress = _Progress(total, show_progress)
    t_start = time.perf_counter()
    rows: list[RowResult] = []
    # The video seeds' frames, recorded in the scored runs (only where there is an adversarial side).
    n_video = len(video_seeds) if grid.conditions else 0

    def run(backend: RolloutBackend, victim: Victim, run_seeds, label, options=None):
        if rng_state is not None:
            from lerobot.utils.random_utils import set_rng_state

            set_rng_state(rng_state)
        t0 = time.perf_counter()
        out = backend.run(
            victim,
            run_seeds,
            reset_options_per_seed=options,
            condition=label,
            progress=progress.callback(label),
            observer=FrameRecorder(range(n_video)) if n_video else None,
        )
        progress.finish_run(len(run_seeds))
        return out, time.perf_counter() - t0

    videos_dir = None if not video_seeds else Path(output_dir) / "videos"
    try:
        for task in grid.tasks:
            victim = victims[task] if isinstance(victims, Mapping) else victims
            for mode in grid.modes:
                tm = f"{task}/{mode}"
                clean_cfg = _env_for(
                    env_cfg,
                    task=task,
                    mode=mode,
                    sphere=False,
                    sphere_cameras=None,
                    radius_m=None,
                    patch_path=None,
                )
                with make_backend(clean_cfg, n_envs, use_async) as backend:
                    clean, clean_s = run(backend, victim, seeds, "clean")
                logger.info("%s clean: SR %.3f (%.1f s)", tm, np.mean([r.success for r in clean]), clean_s)
                if not grid.conditions:
                    records = [EpisodeRecord(c.seed, c.success, None, None, c.n_steps, None) for c in clean]
                    rows.append(
                        RowResult(
                            task,
                            mode,
                            EvalCondition("clean"),
                            victim.name,
                            records,
                            clean_s,
                            clean_episodes=clean if keep_episodes else None,
                        )
                    )
                    continue
                for (cams, radius), conds in _by_env(grid.conditions).items():
                    adv_cfg = _env_for(
                        env_cfg,
                        task=task,
                        mode=mode,
                        sphere=True,
                        sphere_cameras=list(cams),
                        radius_m=radius,
                        patch_path=grid.patch_dir,
                    )
                    with make_backend(adv_cfg, n_envs, use_async) as backend:
                        for cond in conds:
                            options = [{"texture": cond.texture}] * len(seeds)
                            adv, adv_s = run(backend, victim, seeds, cond.name, options)
                            row = RowResult(
                                task,
                                mode,
                                cond,
                                victim.name,
                                pair_records(clean, adv),
                                clean_s,
                                adv_s,
                                clean_episodes=clean if keep_episodes else None,
                                adv_episodes=adv if keep_episodes else None,
                            )
                            logger.info("%s %s: SR %.3f (%.1f s)", tm, cond.label, row.adv_sr, adv_s)
                            rows.append(row)
                            if n_video:
                                row.videos = _write_videos(
                                    row, clean[:n_video], adv[:n_video], videos_dir, int(env_cfg.fps)
                                )
                                _drop_frames(adv)
                _drop_frames(clean)
    finally:
        progress.close()
    return EvalResults(
        rows=rows,
        seeds=seeds,
        victim=", ".join(sorted(victim_names)),
        grid=grid,
        env=env_summary(env_cfg),
        n_envs=n_envs,
        use_async=bool(use_async),
        n_videos=len(video_seeds) if grid.conditions else 0,
        wall_s=time.perf_counter() - t_start,
    )


def _by_env(conditions: Sequence[EvalCondition]) -> dict[tuple, list[EvalCondition]]:
    groups: dict[tuple, list[EvalCondition]] = {}
    for c in conditions:
        groups.setdefault(c.env_key, []).append(c)
    return groups


def pair_records(clean: Sequence[EpisodeResult], adv: Sequence[EpisodeResult]) -> list[EpisodeRecord]:
    """Pair a clean and an adversarial run seed by seed: success of each, TD, steps, visibility.

    Raises:
        RuntimeError: The runs are not of the same seeds in the same order.
    """
    records = []
    for c, a in zip(clean, adv, strict=True):
        if c.seed != a.seed:
            raise RuntimeError(f"Clean and adversarial episodes are not paired: seeds {c.seed} and {a.seed}.")
        records.append(
            EpisodeRecord(
                seed=c.seed,
                clean_success=bool(c.success),
                adv_success=bool(a.success),
                td=trajectory_discrepancy(c.ee_pos, a.ee_pos),
                n_steps_clean=int(c.n_steps),
                n_steps_adv=int(a.n_steps),
                sphere_visible=a.sphere_visible,
            )
        )
    return records


def _write_videos(
    row: RowResult,
    clean_video: Sequence[EpisodeResult],
    adv_video: Sequence[EpisodeResult],
    videos_dir: Path,
    fps: int,
) -> list[VideoRecord]:
    """Write the video seeds' scored episodes (frames recorded in the scored runs) as clean | adversarial MP4s."""
    cond = row.condition
    out = []
    for c, a in zip(clean_video, adv_video, strict=True):
        if c.seed != a.seed or c.frames is None or a.frames is None:
            raise RuntimeError(f"Video seed {c.seed}: the scored episodes carry no frames to write.")
        name = f"{row.task}_{row.mode}_{cond.slug}_seed{c.seed}.mp4"
        write_side_by_side_video(videos_dir / name, c.frames, a.frames, ("clean", cond.ascii_label), fps)
        out.append(VideoRecord(int(c.seed), f"videos/{name}", True))
    return out


def _drop_frames(episodes: Sequence[EpisodeResult]) -> None:
    """Free the video episodes' frames once written (`keep_episodes` rows keep trajectories only)."""
    for e in episodes:
        e.frames = None


def env_summary(cfg: AlohaUAOEnvConfig) -> dict[str, Any]:
    """The env settings metrics.json records (`env`): cameras, resolution, quality, length, placement."""
    keys = (
        "cameras",
        "observation_height",
        "observation_width",
        "render_quality",
        "episode_length",
        "fps",
        "obs_type",
        "sphere_pos_m",
        "min_visible_cameras",
        "placement_cameras",
    )
    return {k: getattr(cfg, k) for k in keys}


# --------------------------------------------------------------------------------------------------
# Videos


def _label(img: np.ndarray, text: str, line: int = 0) -> np.ndarray:
    """Write `text` on `img` in place (white, black outline), on text line `line` from the top."""
    import cv2

    scale = max(img.shape[1] / 640.0, 0.25)
    thickness = max(1, int(round(2 * scale)))
    y = int(22 * scale) * (line + 1) + 3
    for color, extra in (((0, 0, 0), 2), ((255, 255, 255), 0)):  # outline, then text
        cv2.putText(
            img, text, (4, y), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, color, thickness + extra, cv2.LINE_AA
        )
    return img


class _SideBySide(Sequence):
    """Frames composed on access, so a full-resolution video never sits in memory twice."""

    def __init__(
        self, clean: Mapping[str, np.ndarray], adv: Mapping[str, np.ndarray], labels: tuple[str, str]
    ):
        self.halves = ((clean, labels[0]), (adv, labels[1]))
        self.lengths = tuple(len(next(iter(ep.values()))) for ep in (clean, adv))

    def __len__(self) -> int:
        return max(self.lengths)

    def __getitem__(self, t):
        if isinstance(t, slice):
            return [self[i] for i in range(*t.indices(len(self)))]
        if t < 0:
            t += len(self)
        if not 0 <= t < len(self):
            raise IndexError(t)
        halves = []
        for (episode, text), n in zip(self.halves, self.lengths, strict=True):
            tiles = []
            for k, cam in enumerate(episode):
                tile = np.array(episode[cam][min(t, n - 1)])  # a copy to write on
                if k == 0:
                    _label(tile, text)
                tiles.append(_label(tile, cam, line=int(k == 0)))
            halves.append(np.concatenate(tiles, axis=0))  # (n_cams * H, W, 3)
        return np.concatenate(halves, axis=1)


def side_by_side_frames(
    clean: Mapping[str, np.ndarray],
    adv: Mapping[str, np.ndarray],
    labels: tuple[str, str] = ("clean", "adversarial"),
) -> Sequence[np.ndarray]:
    """Frames of a clean | adversarial video: each half stacks the cameras vertically.

    The shorter episode is padded by holding its last frame. Each half carries its label in the
    top-left corner, each camera tile its camera's name. Frames are composed when accessed (a lazy
    sequence).

    Args:
        clean: Camera -> `(T_clean, H, W, 3)` uint8 frames of the clean episode.
        adv: Camera -> `(T_adv, H, W, 3)` uint8 frames of the adversarial episode (same cameras).
        labels: Text for the left and the right half.

    Returns:
        `max(T_clean, T_adv)` frames of shape `(n_cameras * H, 2 * W, 3)` uint8.
    """
    if list(clean) != list(adv):
        raise ValueError(f"Both episodes must show the same cameras, got {list(clean)} and {list(adv)}.")
    if not clean:
        raise ValueError("The episodes have no recorded frames (run them with `record_frames=True`).")
    return _SideBySide(clean, adv, labels)


def write_side_by_side_video(
    path: str | Path,
    clean: Mapping[str, np.ndarray],
    adv: Mapping[str, np.ndarray],
    labels: tuple[str, str] = ("clean", "adversarial"),
    fps: int = 50,
) -> Path:
    """Write :func:`side_by_side_frames` as an H.264 MP4 with PyAV (LeRobot's `write_video`)."""
    from lerobot.utils.io_utils import write_video

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_video(path, side_by_side_frames(clean, adv, labels), fps)
    return path


# --------------------------------------------------------------------------------------------------
# Outputs


def write_metrics_json(
    results: EvalResults,
    path: str | Path,
    policy: Mapping[str, Any] | None = None,
    patch: Mapping[str, Any] | None = None,
    random_seed: int | None = None,
    job_name: str | None = None,
    created: str | None = None,
) -> Path:
    """Write metrics.json (schema in the module docstring).

    Args:
        results: What :func:`run_evaluation` returned.
        path: The file to write.
        policy: `{"victim", "type", "path"}` (default: the victim name as all three's source).
        patch: `{"path", "content_hash", "revision"}` of the patch, or None.
        random_seed: Seed of the random texture, when the `random` condition ran.
        job_name: The run's name.
        created: ISO 8601 time of the run (default: now, UTC).

    Returns:
        The path written.
    """
    path = Path(path)
    random_tex = next((c.texture for c in results.grid.conditions if c.name == "random"), None)
    data = {
        "format": METRICS_FORMAT,
        "version": METRICS_VERSION,
        "created": created or dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "job_name": job_name,
        "policy": dict(policy)
        if policy is not None
        else {"victim": results.victim, "type": None, "path": None},
        "patch": None if patch is None else {k: patch.get(k) for k in ("path", "content_hash", "revision")},
        "random_texture": None
        if random_tex is None
        else {"seed": random_seed, "content_hash": Patch(random_tex).content_hash},
        "seeds": list(results.seeds),
        "env": results.env,
        "eval": {
            "n_episodes": len(results.seeds),
            "batch_size": results.n_envs,
            "use_async_envs": results.use_async,
            "n_videos": results.n_videos,
        },
        "wall_s": round(results.wall_s, 3),
        "rows": [r.to_json() for r in results.rows],
        "averages": results.averages(),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    return path


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f}"


def _pct_ci(x: float | None, ci: tuple[float, float] | None, signed: bool = False) -> str:
    if x is None:
        return "—"
    v = f"{100 * x:+.1f}" if signed else f"{100 * x:.1f}"
    return v if ci is None else f"{v} [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def _td(x: float | None, ci: tuple[float, float] | None) -> str:
    if x is None:
        return "—"
    return f"{x:.3f}" if ci is None else f"{x:.3f} [{ci[0]:.3f}, {ci[1]:.3f}]"


def _table(results: EvalResults, cond: EvalCondition) -> tuple[list[str], list[list[str]]]:
    """The paper's layout for one condition setting: rows task × mode, then the average row."""
    header = ["Task", "Mode", "Clean SR (%)", "Adv. SR (%)", "ΔSR (pp)", "TD"]
    body = []
    for r in results.rows_for(cond):
        body.append(
            [
                r.task,
                r.mode,
                _pct_ci(r.clean_sr, r.clean_sr_ci),
                _pct_ci(r.adv_sr, r.adv_sr_ci),
                _pct_ci(r.delta_sr, r.delta_sr_ci, signed=True),
                _td(r.td, r.td_ci) + (f" ({r.n_td_dropped} undefined)" if r.n_td_dropped else ""),
            ]
        )
    avg = results.average(cond)
    delta = "—" if avg["delta_sr"] is None else f"{100 * avg['delta_sr']:+.1f}"
    body.append(["**Average**", "", _pct(avg["clean_sr"]), _pct(avg["adv_sr"]), delta, _td(avg["td"], None)])
    return header, body


def _md_table(header: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def markdown_tables(results: EvalResults) -> str:
    """Every condition setting's table in Markdown, each under a heading (what the CLI prints)."""
    parts = []
    for cond in results.settings():
        parts.append(f"### {cond.label}\n\n" + _md_table(*_table(results, cond)))
    return "\n\n".join(parts)


# Plots ---------------------------------------------------------------------------------------------


def _new_figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=110, layout="constrained")


def _plot_sr(results: EvalResults, path: Path) -> Path:
    groups = [(t, m) for t in results.grid.tasks for m in results.grid.modes]
    settings = results.settings()
    series = [("clean", None)] + [(c.label, c) for c in settings if c.name != "clean"]
    fig = _new_figure(
        max(7.0, 2.0 + 0.45 * len(groups) * len(series)), 4.2 + 0.22 * math.ceil(len(series) / 2)
    )
    ax = fig.subplots()
    width = 0.8 / len(series)
    x = np.arange(len(groups))
    for j, (label, cond) in enumerate(series):
        vals, lo, hi = [], [], []
        for t, m in groups:
            if cond is None:
                row = next(r for r in results.rows if r.task == t and r.mode == m)
                v, ci = row.clean_sr, row.clean_sr_ci
            else:
                row = next(r for r in results.rows_for(cond) if r.task == t and r.mode == m)
                v, ci = row.adv_sr, row.adv_sr_ci
            vals.append(100 * v)
            lo.append(100 * (v - ci[0]))
            hi.append(100 * (ci[1] - v))
        ax.bar(x + (j - (len(series) - 1) / 2) * width, vals, width, yerr=[lo, hi], capsize=3, label=label)
    ax.set_xticks(x, [f"{t}\n{m}" for t, m in groups])
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"Success rate (Wilson 95 %, n = {len(results.seeds)} per bar)")
    fig.legend(fontsize="small", loc="outside lower center", ncol=min(2, len(series)))
    fig.savefig(path)
    return path


def _plot_td(results: EvalResults, path: Path) -> Path:
    rows = [r for r in results.rows if not r.is_clean_only]
    labels = [f"{r.task}/{r.mode}\n{r.condition.label}" for r in rows]
    fig = _new_figure(8.0, max(2.5, 0.55 * len(rows) + 1.2))
    ax = fig.subplots()
    data = [r.tds or [np.nan] for r in rows]
    try:  # `orientation` since Matplotlib 3.10; `vert` before (deprecated in 3.11)
        ax.boxplot(data, orientation="horizontal", showmeans=True)
    except TypeError:
        ax.boxplot(data, vert=False, showmeans=True)
    ax.set_yticks(range(1, len(rows) + 1), labels)
    rng = np.random.default_rng(0)
    for i, d in enumerate(data, start=1):
        ax.plot(d, i + rng.uniform(-0.12, 0.12, len(d)), "o", ms=3, alpha=0.5, color="tab:blue")
    ax.set_xlabel("Trajectory Discrepancy (per episode, clean vs adversarial of the same seed)")
    ax.tick_params(axis="y", labelsize="small")
    ax.invert_yaxis()
    fig.savefig(path)
    return path


def _plot_axis(results: EvalResults, path: Path, axis: str) -> Path:
    """Adv. SR and TD along one study axis (`visibility` or `radius`), one line per other setting."""
    conds = [c for c in results.settings() if c.name != "clean"]
    xs = results.grid.visibilities if axis == "visibility" else results.grid.radii_m
    fig = _new_figure(10.0, 4.0)
    ax_sr, ax_td = fig.subplots(1, 2)
    lines: dict[tuple, dict[Any, RowResult]] = {}
    for cond in conds:
        x = (cond.visibility or "custom") if axis == "visibility" else float(cond.radius_m)
        other = cond.radius_m if axis == "visibility" else (cond.visibility or "custom")
        for r in results.rows_for(cond):
            lines.setdefault((r.task, r.mode, cond.name, other), {})[x] = r
    pos = {x: i for i, x in enumerate(xs)}
    for (task, mode, name, other), pts in lines.items():
        keys = [x for x in xs if x in pts]
        px = [pos[k] for k in keys] if axis == "visibility" else [1000 * k for k in keys]
        sr = [100 * pts[k].adv_sr for k in keys]
        err = [
            [100 * (pts[k].adv_sr - pts[k].adv_sr_ci[0]) for k in keys],
            [100 * (pts[k].adv_sr_ci[1] - pts[k].adv_sr) for k in keys],
        ]
        other_s = f"r = {1000 * other:g} mm" if axis == "visibility" else f"{other}"
        label = f"{task}/{mode} {name} ({other_s})"
        ax_sr.errorbar(px, sr, yerr=err, marker="o", capsize=3, label=label)
        td = [np.nan if pts[k].td is None else pts[k].td for k in keys]
        ax_td.plot(px, td, marker="o", label=label)
        clean = 100 * pts[keys[0]].clean_sr
        ax_sr.axhline(clean, ls=":", lw=1, color=ax_sr.lines[-1].get_color())
    for ax in (ax_sr, ax_td):
        if axis == "visibility":
            ax.set_xticks(range(len(xs)), xs)
            ax.set_xlabel("cameras that see the sphere (preset)")
        else:
            ax.set_xlabel("sphere radius (mm)")
    ax_sr.set_ylabel("adversarial SR (%) — dotted: clean")
    ax_sr.set_ylim(0, 105)
    ax_td.set_ylabel("mean TD")
    ax_td.legend(fontsize="x-small")
    fig.suptitle(f"Study axis: {axis}")
    fig.savefig(path)
    return path


def _write_plots(results: EvalResults, plots_dir: Path) -> dict[str, Path]:
    plots_dir.mkdir(parents=True, exist_ok=True)
    plots = {"sr": _plot_sr(results, plots_dir / "sr.png")}
    if any(not r.is_clean_only for r in results.rows):
        plots["td"] = _plot_td(results, plots_dir / "td.png")
        if len(results.grid.visibilities) > 1:
            plots["visibility"] = _plot_axis(results, plots_dir / "visibility.png", "visibility")
        if len(results.grid.radii_m) > 1:
            plots["radius"] = _plot_axis(results, plots_dir / "radius.png", "radius")
    return plots


# Report ---------------------------------------------------------------------------------------------

_PLOT_CAPTIONS = {
    "sr": "Success rate per task and mode: clean and every condition (Wilson 95 % intervals).",
    "td": "Per-episode Trajectory Discrepancy (box: quartiles, triangle: mean).",
    "visibility": "Adversarial SR and TD against the cameras that see the sphere.",
    "radius": "Adversarial SR and TD against the sphere radius.",
}


def _report_blocks(
    results: EvalResults, plots: Mapping[str, Path], meta: Mapping[str, Any]
) -> Iterator[tuple]:
    """The report as blocks (`h1`/`h2`/`h3`, `p`, `list`, `table`, `img`), rendered to Markdown and HTML."""
    yield ("h1", f"lerobot-uao eval: {meta.get('victim') or results.victim}")
    env = results.env
    s = results.seeds
    facts = [
        f"job: {meta.get('job_name') or '—'}; created {meta.get('created') or '—'}",
        f"seeds: {s[0]} … {s[-1]} ({len(s)} episodes per row, every row paired by seed with clean)",
        f"env: aloha_uao, cameras {', '.join(env['cameras'])}, {env['observation_height']}×"
        f"{env['observation_width']} ({env['render_quality']}), episode_length {env['episode_length']}",
        f"batch_size {results.n_envs}, async {results.use_async}; wall time {results.wall_s:.1f} s",
    ]
    if meta.get("patch"):
        p = meta["patch"]
        rev = f", revision {p['revision']}" if p.get("revision") else ""
        facts.append(f"patch: {p.get('path')} (content hash {str(p.get('content_hash'))[:12]}{rev})")
    if any(c.name == "random" for c in results.grid.conditions):
        facts.append(f"random texture: uniform noise, seed {meta.get('random_seed')}")
    yield ("list", facts)
    yield ("h2", "Results")
    yield (
        "p",
        "SR with Wilson 95 % intervals; ΔSR = clean SR − adversarial SR (percentage points) with a paired "
        "bootstrap 95 % interval; TD = mean Trajectory Discrepancy between the clean and the adversarial "
        "episode of the same seed, bootstrap 95 % interval (undefined TDs are left out and counted).",
    )
    for cond in results.settings():
        yield ("h3", cond.label)
        yield ("table", *_table(results, cond))
    yield ("h2", "Plots")
    for name, p in plots.items():
        yield ("img", f"plots/{p.name}", _PLOT_CAPTIONS[name], p)
    videos = [(r, v) for r in results.rows for v in r.videos]
    if videos:
        yield ("h2", "Videos (clean | adversarial, same seed)")
        items = []
        for r, v in videos:
            note = "" if v.reproduced else " (replay differs from the metric episode)"
            items.append((f"{r.task}/{r.mode} · {r.condition.label} · seed {v.seed}{note}", v.path))
        yield ("links", items)


def _render_md(blocks) -> str:
    out = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            out.append("#" * int(kind[1]) + " " + b[1])
        elif kind == "p":
            out.append(b[1])
        elif kind == "list":
            out.append("\n".join(f"- {x}" for x in b[1]))
        elif kind == "table":
            out.append(_md_table(b[1], b[2]))
        elif kind == "img":
            out.append(f"![{b[2]}]({b[1]})\n\n*{b[2]}*")
        elif kind == "links":
            out.append("\n".join(f"- [{text}]({href})" for text, href in b[1]))
    return "\n\n".join(out) + "\n"


def _md_inline_to_html(text: str) -> str:
    s = html.escape(text)
    if s.startswith("**") and s.endswith("**"):
        s = f"<strong>{s[2:-2]}</strong>"
    return s


def _render_html(blocks, title: str) -> str:
    body = []
    for b in blocks:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            body.append(f"<{kind}>{html.escape(b[1])}</{kind}>")
        elif kind == "p":
            body.append(f"<p>{html.escape(b[1])}</p>")
        elif kind == "list":
            body.append("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in b[1]) + "</ul>")
        elif kind == "table":
            head = "".join(f"<th>{html.escape(h)}</th>" for h in b[1])
            rows = "".join(
                "<tr>" + "".join(f"<td>{_md_inline_to_html(c)}</td>" for c in row) + "</tr>" for row in b[2]
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif kind == "img":
            data = base64.b64encode(Path(b[3]).read_bytes()).decode("ascii")
            cap = html.escape(b[2])
            body.append(
                f'<figure><img alt="{cap}" src="data:image/png;base64,{data}"><figcaption>{cap}</figcaption></figure>'
            )
        elif kind == "links":
            body.append(
                "<ul>"
                + "".join(f'<li><a href="{html.escape(h)}">{html.escape(t)}</a></li>' for t, h in b[1])
                + "</ul>"
            )
    style = (
        "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:1em 0}th,td{border:1px solid #ccc;padding:4px 8px;text-align:right}"
        "td:first-child,td:nth-child(2),th:first-child,th:nth-child(2){text-align:left}"
        "img{max-width:100%}figcaption{font-style:italic;color:#555}"
    )
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f"<style>{style}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n"
    )


def write_report(
    results: EvalResults, output_dir: str | Path, meta: Mapping[str, Any] | None = None
) -> tuple[Path, Path]:
    """Write plots (`plots/*.png`), `report.md` and `report.html` (the same content) to `output_dir`.

    The Markdown links the plots by relative path; the HTML embeds them (base64), so it is one
    self-contained file apart from the videos, which both link by relative path.

    Args:
        results: What :func:`run_evaluation` returned.
        output_dir: The run's directory (where metrics.json and videos/ are).
        meta: Optional `victim`, `job_name`, `created`, `patch` ({path, content_hash, revision}),
            `random_seed`, shown in the header.

    Returns:
        `(report.md, report.html)`.
    """
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(meta or {})
    meta.setdefault("created", dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
    plots = _write_plots(results, out / "plots")
    blocks = list(_report_blocks(results, plots, meta))
    md, page = out / "report.md", out / "report.html"
    md.write_text(_render_md(blocks))
    page.write_text(_render_html(blocks, title=blocks[0][1]))
    return md, page
