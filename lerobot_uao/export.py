"""Rollouts as LeRobot datasets: written with LeRobot's own `LeRobotDataset`, crash-safe and resumable.

One dataset holds the episodes of one export (`lerobot-uao export`: clean and/or adversarial rollouts of a
victim on the same seeds) or one set of demonstrations (`lerobot-uao record-demos`: the scripted expert's
successful episodes). It is a plain LeRobot v3.0 dataset: `LeRobotDataset(repo_id, root=...)` loads it,
`lerobot-train` trains on it, `push_to_hub` publishes it.

Frame features (one row per control step `t`: the victim saw the images and the state, chose the action,
the env stepped; `next.*` is the outcome of that step, as in `lerobot-eval --eval.recording`):

    observation.images.<cam>  video (H, W, 3)  one AV1 stream per camera (LeRobot's default encoder)
    observation.state         float32 (14,)    joint positions, grippers normalized (absent for obs_type=pixels)
    action                    float32 (14,)
    next.reward               float32 (1,)
    next.success              bool    (1,)
    next.done                 bool    (1,)     true on the episode's last frame
    next.ee_pos               float32 (6,)     left then right end-effector xyz after the step, m
    uao.sphere_present        bool    (1,)     the UAO is in the scene (the adversarial condition)
    uao.sphere_pos            float32 (3,)     its centre, m (world); zeros when it is absent
    uao.sphere_visible        bool    (n_cams,) per observed camera: the UAO is in view at reset

Why `uao.*` and `next.ee_pos` are not `observation.*`: `lerobot-train` turns every `observation.*` key of a
dataset into a policy input (`dataset_to_policy_features`). A victim trained on our demonstrations would then
expect the sphere's position -- which the env never observes and which would leak the attack into the
policy -- and `lerobot_uao.victims.check_policy_features` would refuse it in `aloha_uao`. Keys outside
`observation.`/`action` are kept in the dataset but never fed to a policy. Absent sphere: zeros plus
`uao.sphere_present=false` rather than NaN, because NaN would poison `meta/stats.json` (LeRobot aggregates
per-feature mean/std over every frame) and with it any normalization computed from the dataset.
Visibility is the env's reset-time ray cast (`sphere_visible` in the reset info); it is not re-computed
per step, so a wrist camera that later turns away still reads true.

Per-episode metadata: extra columns of LeRobot's own `meta/episodes/*.parquet` (the table LeRobot already
keeps one row per episode in), named like LeRobot's `data/...`, `videos/...`, `stats/...` columns:

    uao/condition  "clean" | "patch"            uao/seed          int   the episode's seed
    uao/success    bool                         uao/td            float TD of the seed's clean/adversarial
    uao/sum_reward, uao/max_reward  float                               pair (both rows; NaN if unpaired)
    uao/task, uao/mode, uao/victim  str         uao/patch_id, uao/patch_content_hash, uao/patch_revision
                                                str: the sphere's patch (Hub id or directory, texture hash,
                                                Hub commit sha); "" for clean episodes or a default texture

LeRobot's loader keeps them (`load_episodes` drops only `stats/...`), so they work with LeRobot's own
filter: `LeRobotDataset(repo_id, root=root, episode_filter=lambda ep: ep["uao/condition"] == "clean")`,
and they travel with `push_to_hub`. Chosen over a sidecar file, which LeRobot would neither read nor keep in
step with `meta/episodes`. `meta/uao.json` holds what the whole dataset is (format, kind, the settings
that make episodes comparable, one record per run) and marks the dataset as ours.
With `condition=both`, the clean and the adversarial episode of a seed are adjacent (clean first) and are
always committed together.

Nothing lost. LeRobot's writer keeps parquet files open (no footer) and rewrites `info.json` while an episode
is saved, so a dataset killed mid-save does not load. `ExportWriter` therefore never lets LeRobot write into
the dataset: each batch of episodes is written by `LeRobotDataset.resume` into a staging copy of the
dataset's metadata (a sibling directory `.<name>.uao-work/staging`), finalized there, checked, and then
moved in with `os.replace`, in an order in which every intermediate state is a valid dataset: videos, data
and episode rows first (unreferenced until `info.json` counts them), `info.json` -- the commit point --
last. A commit record written before the moves lets `--resume` finish an interrupted commit; an unfinished
staging directory is discarded. So at every instant the dataset loads with every committed episode, a kill
loses at most the batch in flight, and a write error (disk full, ...) is reported in one line with the
dataset untouched. Each commit adds its own data, video and metadata files (one set per batch of episodes,
`LeRobotDataset.resume` always starts new files).

Frames stream to disk. A rollout's frames never sit in memory as a batch: a :class:`FrameSpool`
observer (:class:`lerobot_uao.rollout.RolloutObserver`) appends each step's frames to one raw file per
episode and camera in the work directory (`.<name>.uao-work/frames-*`, about T x H x W x 3 bytes per
camera and episode), the episodes' `frames` become read-only memory maps of those files, and LeRobot's
writer reads them one frame at a time when the batch is committed; the files go with the batch.

Video decoding: LeRobot decodes videos with torchcodec when it loads, which needs the system FFmpeg
libraries; `default_video_backend` picks `pyav` (bundled with PyAV's wheel) when torchcodec cannot load, and
every reader here passes it explicitly, so nothing in lerobot-uao depends on torchcodec.

Example:
    >>> ds = load_dataset("me/uao-act-transfer", root="outputs/datasets/act")  # doctest: +SKIP
    >>> [(r["episode_index"], r["uao/seed"], r["uao/condition"]) for r in read_episodes(ds.root)][:2]  # doctest: +SKIP
    [(0, 1000, 'clean'), (1, 1000, 'patch')]

Condition names are :data:`lerobot_uao.metrics.CONDITIONS`' (the evaluation's); datasets exported before
that say `adversarial` for `patch`: read both with :func:`lerobot_uao.metrics.canonical_condition`.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import errno
import fcntl
import importlib
import json
import logging
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lerobot_uao.metrics import CLEAN, PATCH, canonical_condition, trajectory_discrepancy

if TYPE_CHECKING:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_uao.rollout import EpisodeResult, RolloutBackend, StepRecord
    from lerobot_uao.victims import Victim

logger = logging.getLogger(__name__)

__all__ = [
    "CONDITIONS",
    "EPISODE_COLUMNS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "JOINT_NAMES",
    "MANIFEST_PATH",
    "DatasetArgs",
    "DatasetExportError",
    "DatasetWriteError",
    "EpisodeRecord",
    "ExportWriter",
    "FrameSpool",
    "dataset_features",
    "default_video_backend",
    "episode_frames",
    "export_rollouts",
    "load_dataset",
    "push_dataset",
    "read_episodes",
    "record_demonstrations",
]

FORMAT_NAME = "lerobot-uao-dataset"
FORMAT_VERSION = "1"
MANIFEST_PATH = "meta/uao.json"
# Episode conditions, in the order a seed's episodes are stored (`adversarial` in older datasets).
CONDITIONS = (CLEAN, PATCH)
KINDS = ("export", "demos")
# In the work directory `.<root name>.uao-work/` next to the dataset: one staging directory per commit
# attempt, holding the commit record once the batch is complete.
STAGING_PREFIX = "staging-"
# In the work directory: one directory per batch of rollouts, holding its frames until the commit.
SPOOL_PREFIX = "frames-"
COMMIT_NAME = "COMMIT.json"
ROBOT_TYPE = "aloha"
# ALOHA's 14 joints (state and action), gym-aloha's and LeRobot's aloha datasets' order.
JOINT_NAMES = [
    f"{side}_{joint}"
    for side in ("left", "right")
    for joint in ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
]
EE_NAMES = [f"{side}_{axis}_m" for side in ("left", "right") for axis in "xyz"]


def _episode_columns() -> dict[str, Any]:
    import pyarrow as pa

    return {
        "uao/condition": pa.string(),
        "uao/seed": pa.int64(),
        "uao/success": pa.bool_(),
        "uao/td": pa.float64(),
        "uao/sum_reward": pa.float64(),
        "uao/max_reward": pa.float64(),
        "uao/task": pa.string(),
        "uao/mode": pa.string(),
        "uao/victim": pa.string(),
        "uao/patch_id": pa.string(),
        "uao/patch_content_hash": pa.string(),
        "uao/patch_revision": pa.string(),
    }


# Per-episode columns added to meta/episodes (name -> meaning); types in `_episode_columns`.
EPISODE_COLUMNS = {
    "uao/condition": "clean or patch (adversarial in datasets exported before lerobot-uao's optimizer seam)",
    "uao/seed": "the episode's seed",
    "uao/success": "the task succeeded (lerobot-eval's per-episode success)",
    "uao/td": "Trajectory Discrepancy of the seed's clean/adversarial pair (NaN if unpaired or undefined)",
    "uao/sum_reward": "sum of the rewards",
    "uao/max_reward": "largest reward",
    "uao/task": "the env task (transfer_cube, insertion)",
    "uao/mode": "easy or hard",
    "uao/victim": "the victim's name (checkpoint path, policy type or expert)",
    "uao/patch_id": "the sphere's patch: Hub repo id or directory, or the per-episode texture generator "
    "(random_colour, random_texture; record-demos --textures.type) ('' if none)",
    "uao/patch_content_hash": "the patch's texture content hash ('' if none)",
    "uao/patch_revision": "the Hub commit sha the patch was downloaded at ('' if local or none)",
}


class DatasetExportError(ValueError):
    """The dataset cannot be written as asked (bad flag, existing root, mismatch); one actionable line."""


class DatasetWriteError(RuntimeError):
    """Writing episodes failed (disk full, I/O error); the dataset on disk is still consistent."""


# ----------------------------------------------------------------------------------------- reading


def default_video_backend() -> str:
    """The backend our readers decode videos with: `torchcodec` when it loads, else `pyav`.

    torchcodec needs the system FFmpeg libraries (`tools/bootstrap.sh` installs Debian's `ffmpeg` when it
    can); PyAV ships its own. LeRobot makes the same choice but logs a long warning each time; we probe
    quietly and pass the result explicitly.
    """
    try:
        importlib.import_module("torchcodec.decoders")
    except (ImportError, OSError, RuntimeError):
        return "pyav"
    return "torchcodec"


def load_dataset(repo_id: str, root: str | os.PathLike[str] | None = None, **kwargs: Any) -> LeRobotDataset:
    """`LeRobotDataset(repo_id, root=root, **kwargs)` with `video_backend` defaulting to a working one."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    kwargs.setdefault("video_backend", default_video_backend())
    return LeRobotDataset(repo_id, root=root, **kwargs)


def _episode_files(root: Path) -> list[Path]:
    return sorted((root / "meta" / "episodes").glob("*/*.parquet"))


def read_episodes(root: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The committed episodes' rows: `episode_index`, `length`, the `uao/...` columns; in episode order.

    Reads `meta/episodes` with pyarrow (no video, no Hugging Face datasets cache). Rows beyond
    `info.json`'s `total_episodes` (a commit in progress) are left out.
    """
    import pyarrow.parquet as pq

    root = Path(root)
    total = int(json.loads((root / "meta" / "info.json").read_text())["total_episodes"])
    rows: list[dict[str, Any]] = []
    names = ["episode_index", "length", *_episode_columns()]
    for path in _episode_files(root):
        table = pq.read_table(path)
        present = [n for n in names if n in table.column_names]
        rows += table.select(present).to_pylist()
    rows = sorted((r for r in rows if r["episode_index"] < total), key=lambda r: r["episode_index"])
    return rows


# ----------------------------------------------------------------------------------------- features


def dataset_features(env_cfg: Any) -> dict[str, dict[str, Any]]:
    """The LeRobot features of a dataset recorded in `env_cfg` (an `AlohaUAOEnvConfig`).

    Videos use `lerobot-eval --eval.recording`'s layout (`names=["height", "width", "channel"]`); see the
    module docstring for every key.
    """
    h, w = int(env_cfg.observation_height), int(env_cfg.observation_width)
    cams = list(env_cfg.cameras)
    features: dict[str, dict[str, Any]] = {
        f"observation.images.{cam}": {
            "dtype": "video",
            "shape": (h, w, 3),
            "names": ["height", "width", "channel"],
        }
        for cam in cams
    }
    if env_cfg.obs_type == "pixels_agent_pos":
        features["observation.state"] = {"dtype": "float32", "shape": (14,), "names": list(JOINT_NAMES)}
    features["action"] = {"dtype": "float32", "shape": (14,), "names": list(JOINT_NAMES)}
    features["next.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
    features["next.success"] = {"dtype": "bool", "shape": (1,), "names": None}
    features["next.done"] = {"dtype": "bool", "shape": (1,), "names": None}
    features["next.ee_pos"] = {"dtype": "float32", "shape": (6,), "names": list(EE_NAMES)}
    features["uao.sphere_present"] = {"dtype": "bool", "shape": (1,), "names": None}
    features["uao.sphere_pos"] = {"dtype": "float32", "shape": (3,), "names": ["x_m", "y_m", "z_m"]}
    features["uao.sphere_visible"] = {"dtype": "bool", "shape": (len(cams),), "names": cams}
    return features


def episode_frames(
    result: EpisodeResult, features: Mapping[str, Mapping[str, Any]], task: str
) -> Iterator[dict[str, Any]]:
    """The frames of one recorded episode, as `LeRobotDataset.add_frame` takes them.

    Args:
        result: An episode recorded with `record_frames=True`.
        features: The dataset's features (:func:`dataset_features`).
        task: The language instruction stored as the frame's `task`.

    Raises:
        ValueError: The episode has no frames, or lacks the state the features ask for.
    """
    if result.frames is None:
        raise ValueError(f"Episode of seed {result.seed} has no frames: run it with `record_frames=True`.")
    image_keys = [k for k, ft in features.items() if ft["dtype"] == "video"]
    cams = [k.removeprefix("observation.images.") for k in image_keys]
    missing = [c for c in cams if c not in result.frames]
    if missing:
        raise ValueError(f"Episode of seed {result.seed} has no frames of cameras {missing}.")
    has_state = "observation.state" in features
    if has_state and result.states is None:
        raise ValueError(f"Episode of seed {result.seed} has no states; the dataset has `observation.state`.")
    present = result.sphere_pos_m is not None
    sphere_pos = np.zeros(3, np.float32) if not present else np.asarray(result.sphere_pos_m, np.float32)
    visible_map = result.sphere_visible or {}
    visible = np.array([bool(visible_map.get(c, False)) for c in cams], dtype=bool)
    n = int(result.n_steps)
    for t in range(n):
        frame: dict[str, Any] = {
            key: result.frames[cam][t] for key, cam in zip(image_keys, cams, strict=True)
        }
        if has_state:
            frame["observation.state"] = np.asarray(result.states[t], np.float32)
        frame["action"] = np.asarray(result.actions[t], np.float32)
        frame["next.reward"] = np.array([result.rewards[t]], np.float32)
        frame["next.success"] = np.array([bool(result.step_success[t])])
        frame["next.done"] = np.array([t == n - 1])
        frame["next.ee_pos"] = np.asarray(result.ee_pos[t], np.float32).reshape(6)
        frame["uao.sphere_present"] = np.array([present])
        frame["uao.sphere_pos"] = sphere_pos.copy()
        frame["uao.sphere_visible"] = visible.copy()
        frame["task"] = task
        yield frame


@dataclass
class EpisodeRecord:
    """One episode to store: the rollout and its `uao/...` metadata row (see `EPISODE_COLUMNS`)."""

    result: EpisodeResult
    metadata: dict[str, Any]


# ------------------------------------------------------------------------------------------ writing


@dataclass
class DatasetArgs:
    """Where the dataset goes (`--dataset.*`)."""

    # Hub repo id `namespace/name`: the dataset's name, and where `push_to_hub` publishes it.
    repo_id: str | None = None
    # Local directory of the dataset (default: $HF_LEROBOT_HOME/<repo_id>, LeRobot's default).
    root: str | None = None
    # Publish the finished dataset on the Hugging Face Hub (LeRobot's `push_to_hub`, tag v3.0).
    push_to_hub: bool = False
    # Create the Hub repo as private.
    private: bool = False
    # Extra tags for the Hub dataset card.
    tags: list[str] | None = None

    def resolved_root(self) -> Path:
        """`root`, or LeRobot's default `$HF_LEROBOT_HOME/<repo_id>`."""
        if self.root:
            return Path(self.root).expanduser()
        from lerobot.utils.constants import HF_LEROBOT_HOME

        return Path(HF_LEROBOT_HOME) / str(self.repo_id)

    def check(self) -> str:
        """Validate `repo_id` (required, `namespace/name`) and return it; one-line errors name the flag."""
        from lerobot_uao.hub import check_repo_id

        if self.repo_id is None:
            raise DatasetExportError(
                "`dataset.repo_id` is required: pass `--dataset.repo_id=namespace/name` (the dataset's name "
                "and Hub repo)."
            )
        return check_repo_id(self.repo_id, field="dataset.repo_id")


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_json_atomic(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(obj, handle, indent=2, default=str)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
    _fsync_dir(path.parent)


@contextlib.contextmanager
def _scoped_datasets_cache(directory: Path) -> Iterator[None]:
    """Point the Hugging Face `datasets` cache into `directory` for the duration of the block.

    `LeRobotDataset.resume` loads `meta/episodes` with `Dataset.from_parquet`, which caches an Arrow copy
    under `HF_DATASETS_CACHE` (about 45 kB per call): one call per commit would litter the user's cache.
    The staging directory holding `directory` is deleted after each commit, and the setting is restored
    on exit. `datasets` reads `config.HF_DATASETS_CACHE` at call time.
    """
    import datasets.config

    saved = datasets.config.HF_DATASETS_CACHE
    datasets.config.HF_DATASETS_CACHE = directory
    try:
        yield
    finally:
        datasets.config.HF_DATASETS_CACHE = saved


@contextlib.contextmanager
def _quiet_datasets() -> Iterator[None]:
    """No `datasets` "Map" bar per saved episode; the previous setting is restored on exit.

    (LeRobot's `SuppressProgressBars` re-enables bars on exit whatever they were, and `resume` nests one.)
    """
    from datasets.utils.logging import disable_progress_bar, enable_progress_bar, is_progress_bar_enabled

    was_enabled = is_progress_bar_enabled()
    disable_progress_bar()
    try:
        yield
    finally:
        if was_enabled:
            enable_progress_bar()


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split())


def _describe_range(indices: Sequence[int]) -> str:
    return f"episode {indices[0]}" if len(indices) == 1 else f"episodes {indices[0]}-{indices[-1]}"


class ExportWriter:
    """A LeRobot dataset that grows by whole, crash-safe commits of episodes; see the module docstring.

    Open it with :meth:`open`, add batches with :meth:`append`, :meth:`close` it (or use `with`). Only one
    writer per dataset at a time (an advisory lock in the work directory).

    Attributes:
        repo_id: The dataset's repo id.
        root: The dataset directory.
        manifest: The contents of `meta/uao.json`.
        episodes: The committed episodes' rows (:func:`read_episodes`).
    """

    def __init__(self, repo_id: str, root: Path, work: Path, lock_fd: int, features: dict[str, dict]):
        self.repo_id = repo_id
        self.root = root
        self.work = work
        self._lock_fd: int | None = lock_fd
        self.features = features
        self.manifest: dict[str, Any] = json.loads((root / MANIFEST_PATH).read_text())
        self.episodes: list[dict[str, Any]] = read_episodes(root)

    # ------------------------------------------------------------------------------------------ open
    @classmethod
    def open(
        cls,
        repo_id: str,
        root: str | os.PathLike[str],
        features: dict[str, dict[str, Any]],
        fps: int,
        kind: str,
        identity: dict[str, Any],
        resume: bool = False,
        overwrite: bool = False,
        run_info: dict[str, Any] | None = None,
    ) -> ExportWriter:
        """Create the dataset at `root`, or reopen ours with `resume`, or replace one with `overwrite`.

        Args:
            repo_id: The dataset's repo id.
            root: The dataset directory.
            features: Its LeRobot features (:func:`dataset_features`).
            fps: Frames per second.
            kind: `export` or `demos`.
            identity: The settings that must not change across `--resume` (env, seeds, victim, patch ...).
            resume: Continue the dataset at `root` if it is one of ours (a missing root starts afresh).
            overwrite: Delete the LeRobot dataset at `root` first.
            run_info: Appended to the manifest's `runs` (command line, requested episodes, ...).

        Raises:
            DatasetExportError: `root` holds something else, or ours with other settings, or both flags
                are set, or another writer holds the dataset. One line, naming the flag to use.
        """
        if kind not in KINDS:
            raise ValueError(f"`kind` must be one of {list(KINDS)}, got {kind!r}.")
        if resume and overwrite:
            raise DatasetExportError(
                "Pass one of `--resume` (continue the dataset) and `--overwrite` (replace it)."
            )
        root = Path(root).expanduser()
        work = root.parent / f".{root.name}.uao-work"
        try:
            work.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise DatasetExportError(
                f"`dataset.root` {str(root)!r} cannot be created: {_one_line(err)}"
            ) from err
        lock_fd = _lock(work / "lock", root)
        try:
            _recover(work, root)
            state = _inspect(root)
            shown = str(root)
            if state == "ours":
                theirs = json.loads((root / MANIFEST_PATH).read_text())
                if overwrite:
                    _remove_dataset(root, work)
                    state = "missing"
                elif not resume:
                    raise DatasetExportError(
                        f"`dataset.root` {shown!r} already holds a lerobot-uao dataset "
                        f"({_count(root)} episodes): pass `--resume=true` to continue it or "
                        f"`--overwrite=true` to replace it."
                    )
                else:
                    _check_same(theirs, kind, identity, features, root)
            elif state == "lerobot":
                if not overwrite:
                    raise DatasetExportError(
                        f"`dataset.root` {shown!r} holds a LeRobot dataset that lerobot-uao did not write "
                        f"(no {MANIFEST_PATH}); it cannot be resumed. Pass `--overwrite=true` to replace it, "
                        f"or choose another `--dataset.root`."
                    )
                _remove_dataset(root, work)
                state = "missing"
            elif state == "foreign":
                raise DatasetExportError(
                    f"`dataset.root` {shown!r} exists and is neither empty nor a LeRobot dataset; refusing "
                    f"to write into it (even with `--overwrite`). Choose a new or empty directory."
                )
            if state in ("missing", "empty"):
                if resume:
                    logger.info("--resume: %s does not exist yet; starting a new dataset.", root)
                _create(repo_id, root, work, features, fps, kind, identity)
            writer = cls(repo_id, root, work, lock_fd, features)
            if run_info is not None:
                writer.manifest.setdefault("runs", []).append(run_info)
                _write_json_atomic(root / MANIFEST_PATH, writer.manifest)
            return writer
        except BaseException:
            _release_work(work, lock_fd)  # a refused open leaves nothing behind
            raise

    def close(self) -> None:
        """Release the lock and remove the work directory (unless a commit is left to finish)."""
        if self._lock_fd is None:
            return
        _release_work(self.work, self._lock_fd)
        self._lock_fd = None

    def __enter__(self) -> ExportWriter:
        """Use as a context manager that closes the writer."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the writer."""
        self.close()

    @property
    def total_episodes(self) -> int:
        """Committed episodes."""
        return len(self.episodes)

    # ---------------------------------------------------------------------------------------- append
    def append(self, records: Sequence[EpisodeRecord], task: str) -> list[int]:
        """Write `records` as the next episodes, all or nothing; return their episode indices.

        Args:
            records: Episodes in storage order, each with its `uao/...` metadata.
            task: The language instruction of every frame.

        Raises:
            DatasetWriteError: A write failed; the dataset still holds exactly its previous episodes (or,
                if the failure hit the final moves, `--resume` completes the commit). One line.
        """
        if self._lock_fd is None:
            raise RuntimeError("ExportWriter.append called after close().")
        if not records:
            return []
        first = self.total_episodes
        indices = list(range(first, first + len(records)))
        what = f"{_describe_range(indices)} (seeds {sorted({int(r.result.seed) for r in records})})"
        # A fresh directory per attempt: a failed attempt's LeRobot writer may still flush into its own
        # directory when garbage-collected (`DatasetWriter.__del__`), never into the next attempt's.
        staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=self.work))
        try:
            moves = self._stage(records, task, staging)
        except DatasetWriteError:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        except Exception as err:  # disk full, I/O, encoder: whatever LeRobot's writer raised
            shutil.rmtree(staging, ignore_errors=True)
            reason = _one_line(err) if isinstance(err, OSError) else f"{type(err).__name__}: {_one_line(err)}"
            hint = "Free some space" if getattr(err, "errno", None) == errno.ENOSPC else "Fix the cause"
            raise DatasetWriteError(
                f"Writing {what} failed: {reason}. {self._state_line()} {hint} and rerun with --resume=true."
            ) from err
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        try:
            _apply_moves(staging, self.root, moves)
        except OSError as err:
            raise DatasetWriteError(
                f"Committing {what} into {str(self.root)!r} failed part-way: {_one_line(err)}. The dataset "
                f"is still readable with its previous episodes; rerun with --resume=true to finish the commit."
            ) from err
        shutil.rmtree(staging, ignore_errors=True)
        self.episodes = read_episodes(self.root)
        return indices

    def _state_line(self) -> str:
        return f"The dataset at {str(self.root)!r} is unchanged and holds its {self.total_episodes} complete episodes."

    def _stage(self, records: Sequence[EpisodeRecord], task: str, staging: Path) -> list[str]:
        """Write `records` with LeRobot into `staging`; return the commit's moves (relative paths, in order)."""
        import pyarrow.parquet as pq
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        meta = staging / "meta"
        meta.mkdir()
        for name in ("info.json", "stats.json", "tasks.parquet"):
            if (self.root / "meta" / name).exists():
                shutil.copy2(self.root / "meta" / name, meta / name)
        # LeRobot's resume needs only the last episode's row (where the next files start); copying just
        # the last episodes file keeps a commit O(1) in the dataset's size. `_check_staged` verifies the
        # writer continued exactly where the dataset ends.
        copied: set[str] = set()
        episode_files = _episode_files(self.root)
        if episode_files:
            rel = episode_files[-1].relative_to(self.root).as_posix()
            (staging / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(self.root / rel, staging / rel)
            copied.add(rel)
        old_info = json.loads((self.root / "meta" / "info.json").read_text())

        with _scoped_datasets_cache(staging / ".hf-datasets-cache"):
            dataset = LeRobotDataset.resume(self.repo_id, root=staging, video_backend=default_video_backend())
        with _quiet_datasets():
            try:
                for record in records:
                    for frame in episode_frames(record.result, self.features, task):
                        dataset.add_frame(frame)
                    # Cameras one after the other: LeRobot's parallel mode forks a process pool from this
                    # multi-threaded process (torch, EGL; Python warns of deadlocks), and SVT-AV1 already
                    # uses every core per stream (3 x 150 frames at 480x640: 11.9 s serial, 12.6 s parallel).
                    dataset.save_episode(parallel_encoding=False)
                dataset.finalize()
            except BaseException:
                with contextlib.suppress(Exception):
                    dataset.finalize()  # settle LeRobot's open writers now, inside the discarded staging
                raise
        shutil.rmtree(staging / ".hf-datasets-cache", ignore_errors=True)
        shutil.rmtree(staging / "images", ignore_errors=True)

        new_files = sorted(
            p.relative_to(staging).as_posix()
            for top in ("videos", "data", "meta/episodes")
            for p in (staging / top).rglob("*")
            if p.is_file()
        )
        new_files = [f for f in new_files if f not in copied]
        new_episode_files = [f for f in new_files if f.startswith("meta/episodes/")]
        _check_staged(staging, self.root, old_info, records, new_files, new_episode_files)
        columns = _episode_columns()
        by_index = {
            old_info["total_episodes"] + i: r.metadata for i, r in enumerate(records)
        }  # episode_index -> uao row
        for rel in new_episode_files:
            _add_episode_columns(staging / rel, columns, by_index, pq)
        for rel in new_files:
            _fsync_file(staging / rel)
        order = {"videos": 0, "data": 1, "meta": 2}
        moves = sorted(new_files, key=lambda f: (order[f.split("/")[0]], f))
        moves += [f"meta/{name}" for name in ("tasks.parquet", "stats.json") if (meta / name).exists()]
        moves.append("meta/info.json")  # the commit point: LeRobot counts episodes from info.json
        _write_json_atomic(staging / COMMIT_NAME, {"moves": moves})
        return moves


def _add_episode_columns(
    path: Path, columns: dict[str, Any], by_index: dict[int, dict[str, Any]], pq: Any
) -> None:
    import pyarrow as pa

    table = pq.read_table(path)
    indices = table.column("episode_index").to_pylist()
    for name, type_ in columns.items():
        values = [by_index[i].get(name) for i in indices]
        table = table.append_column(pa.field(name, type_), pa.array(values, type=type_))
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp, compression="snappy", use_dictionary=True)
    os.replace(tmp, path)


def _check_staged(
    staging: Path,
    root: Path,
    old_info: dict[str, Any],
    records: Sequence[EpisodeRecord],
    new_files: list[str],
    new_episode_files: list[str],
) -> None:
    """Refuse to commit unless LeRobot continued the dataset exactly where it ends, in new files only."""
    import pyarrow.parquet as pq

    info = json.loads((staging / "meta" / "info.json").read_text())
    n_old, frames_old = int(old_info["total_episodes"]), int(old_info["total_frames"])
    lengths = [int(r.result.n_steps) for r in records]
    problems = []
    if info["total_episodes"] != n_old + len(records) or info["total_frames"] != frames_old + sum(lengths):
        problems.append(
            f"info.json counts {info['total_episodes']} episodes / {info['total_frames']} frames, expected "
            f"{n_old + len(records)} / {frames_old + sum(lengths)}"
        )
    rows = []
    for rel in new_episode_files:
        rows += pq.read_table(
            staging / rel, columns=["episode_index", "length", "dataset_from_index"]
        ).to_pylist()
    rows.sort(key=lambda r: r["episode_index"])
    if [r["episode_index"] for r in rows] != list(range(n_old, n_old + len(records))):
        problems.append(f"new episode rows {[r['episode_index'] for r in rows]}, expected from {n_old}")
    elif [r["length"] for r in rows] != lengths or (rows and rows[0]["dataset_from_index"] != frames_old):
        problems.append("new episode rows do not continue the dataset's frames")
    clashes = [f for f in new_files if (root / f).exists()]
    if clashes:
        problems.append(f"new files would replace existing ones: {clashes[:3]}")
    if problems:
        raise DatasetWriteError(
            "LeRobot's writer did not continue the dataset as expected ("
            + "; ".join(problems)
            + "); nothing "
            "was committed. This lerobot-uao version expects LeRobot 0.6's `LeRobotDataset.resume` behaviour."
        )


def _apply_moves(staging: Path, root: Path, moves: Sequence[str]) -> None:
    for rel in moves:
        src = staging / rel
        if not src.exists():  # moved already (finishing an interrupted commit)
            continue
        dst = root / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)
    for directory in {(root / rel).parent for rel in moves}:
        _fsync_dir(directory)


def _recover(work: Path, root: Path) -> None:
    """Finish a commit whose record was written, discard unfinished staging, remove leftovers."""
    for staging in sorted(work.glob(f"{STAGING_PREFIX}*")):
        commit = staging / COMMIT_NAME
        if commit.exists():  # at most one: commits are sequential and each removes its staging
            moves = json.loads(commit.read_text())["moves"]
            logger.warning("Finishing an interrupted commit into %s (%d files).", root, len(moves))
            _apply_moves(staging, root, moves)
        shutil.rmtree(staging, ignore_errors=True)
    for leftover in ("trash", "new", *work.glob(f"{SPOOL_PREFIX}*")):
        shutil.rmtree(work / leftover, ignore_errors=True)


def _lock(path: Path, root: Path) -> int:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise DatasetExportError(
            f"Another lerobot-uao process is writing the dataset at {str(root)!r} (lock {str(path)!r} is held); "
            f"wait for it or stop it."
        ) from None
    return fd


def _release_work(work: Path, lock_fd: int) -> None:
    """Remove the work directory, then release the lock.

    A staging directory holding a commit record stays (with the directory), for `--resume` to finish.
    """
    with contextlib.suppress(OSError):
        for staging in work.glob(f"{STAGING_PREFIX}*"):
            if not (staging / COMMIT_NAME).exists():
                shutil.rmtree(staging, ignore_errors=True)
        for leftover in ("trash", "new", *work.glob(f"{SPOOL_PREFIX}*")):
            shutil.rmtree(work / leftover, ignore_errors=True)
        if not any(p.name != "lock" for p in work.iterdir()):
            (work / "lock").unlink(missing_ok=True)
            work.rmdir()
    _unlock(lock_fd)


def _unlock(fd: int) -> None:
    with contextlib.suppress(OSError):
        fcntl.flock(fd, fcntl.LOCK_UN)
    with contextlib.suppress(OSError):
        os.close(fd)


def _inspect(root: Path) -> str:
    if not root.exists():
        return "missing"
    if not root.is_dir():
        return "foreign"
    if not any(root.iterdir()):
        return "empty"
    manifest = root / MANIFEST_PATH
    if manifest.is_file():
        try:
            ours = json.loads(manifest.read_text()).get("format") == FORMAT_NAME
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
            ours = False
        if ours and (root / "meta" / "info.json").is_file():
            return "ours"
    if (root / "meta" / "info.json").is_file():
        return "lerobot"
    return "foreign"


def _count(root: Path) -> int:
    return int(json.loads((root / "meta" / "info.json").read_text())["total_episodes"])


def _remove_dataset(root: Path, work: Path) -> None:
    # Rename first (atomic), delete after: a kill mid-delete never leaves half a dataset at `root`.
    trash = work / "trash"
    shutil.rmtree(trash, ignore_errors=True)
    os.replace(root, trash)
    shutil.rmtree(trash, ignore_errors=True)


def _create(
    repo_id: str,
    root: Path,
    work: Path,
    features: dict[str, dict[str, Any]],
    fps: int,
    kind: str,
    identity: dict[str, Any],
) -> None:
    """Build the empty dataset (LeRobot's info.json + our manifest) next to `root`, then rename it in."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    new = work / "new"
    shutil.rmtree(new, ignore_errors=True)
    LeRobotDatasetMetadata.create(
        repo_id=repo_id, fps=fps, features=features, robot_type=ROBOT_TYPE, root=new, use_videos=True
    )
    import lerobot

    import lerobot_uao

    manifest = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "kind": kind,
        "repo_id": repo_id,
        "created_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "lerobot_uao_version": lerobot_uao.__version__,
        "lerobot_version": getattr(lerobot, "__version__", "unknown"),
        "identity": identity,
        "episode_columns": EPISODE_COLUMNS,
        "runs": [],
    }
    _write_json_atomic(new / MANIFEST_PATH, manifest)
    if root.exists():
        root.rmdir()  # an empty directory (checked by the caller)
    os.replace(new, root)
    _fsync_dir(root.parent)


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str))


def _check_same(
    theirs: dict[str, Any], kind: str, identity: dict[str, Any], features: dict[str, dict], root: Path
) -> None:
    shown = str(root)
    if theirs.get("version") != FORMAT_VERSION:
        raise DatasetExportError(
            f"`dataset.root` {shown!r} was written by lerobot-uao dataset format {theirs.get('version')!r}; "
            f"this version writes {FORMAT_VERSION!r} and cannot resume it (`--overwrite=true` replaces it)."
        )
    if theirs.get("kind") != kind:
        raise DatasetExportError(
            f"`dataset.root` {shown!r} holds a `{theirs.get('kind')}` dataset, not `{kind}`: --resume needs "
            f"the command that wrote it."
        )
    old, new = theirs.get("identity", {}), _jsonable(identity)
    diffs = [
        f"{key}={old.get(key)!r} there, {new.get(key)!r} now"
        for key in sorted(set(old) | set(new))
        if old.get(key) != new.get(key)
    ]
    info = json.loads((root / "meta" / "info.json").read_text())
    stored = {k: v for k, v in info["features"].items() if k in features}
    if not diffs and set(stored) != set(features):
        diffs.append(f"features {sorted(info['features'])} there, {sorted(features)} now")
    if diffs:
        raise DatasetExportError(
            f"--resume: the dataset at {shown!r} was written with other settings ({'; '.join(diffs[:3])}"
            + (f"; {len(diffs) - 3} more" if len(diffs) > 3 else "")
            + "); rerun with the same flags, or pass `--overwrite=true` to start over."
        )


# ------------------------------------------------------------------------------------------ running


@dataclass
class ExportSummary:
    """What a run added and what the dataset holds."""

    added: int = 0  # episodes committed by this run
    total: int = 0  # episodes in the dataset
    skipped_seeds: list[int] = field(default_factory=list)  # already in the dataset (resume)
    attempts: int = 0  # seeds tried (record-demos)


def _chunks(items: Sequence[int], size: int) -> Iterator[list[int]]:
    for start in range(0, len(items), size):
        yield list(items[start : start + size])


class FrameSpool:
    """A rollout observer that streams every frame of its run's episodes to raw files on disk.

    One file per (episode, camera) under `directory`, each step's `(H, W, 3)` uint8 frame appended as
    it comes; when an episode ends, its result's `frames` become read-only `np.memmap`s
    `(T, H, W, 3)` of those files. Memory stays one frame deep whatever the batch; the files live
    until `directory` is removed.

    Args:
        directory: Where the files go (created; one spool per run, since episode indices restart).
    """

    def __init__(self, directory: str | os.PathLike[str]):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._files: dict[tuple[int, str], Any] = {}
        self._shapes: dict[tuple[int, str], tuple[int, ...]] = {}

    def wants_frames(self, episode: int) -> bool:
        """Every episode."""
        return True

    def _path(self, episode: int, cam: str) -> Path:
        return self.directory / f"episode{episode:06d}-{cam}.u8"

    def on_step(self, record: StepRecord) -> None:
        """Append the step's frames."""
        if record.frames is None:
            raise RuntimeError(
                f"FrameSpool: step {record.step} of episode {record.episode} came without frames."
            )
        for cam, frame in record.frames.items():
            key = (record.episode, cam)
            handle = self._files.get(key)
            if handle is None:
                handle = self._files[key] = open(self._path(*key), "wb")  # noqa: SIM115  (closed at episode end)
                self._shapes[key] = tuple(frame.shape)
            handle.write(np.ascontiguousarray(frame, dtype=np.uint8).tobytes())

    def on_episode_end(self, episode: int, result: EpisodeResult) -> None:
        """Close the episode's files and map them as `result.frames`."""
        frames = {}
        for key in [k for k in self._files if k[0] == episode]:
            self._files.pop(key).close()
            shape = (int(result.n_steps), *self._shapes.pop(key))
            frames[key[1]] = np.memmap(self._path(*key), dtype=np.uint8, mode="r", shape=shape)
        result.frames = frames or None

    def close(self) -> None:
        """Close what is still open (an interrupted run)."""
        for handle in self._files.values():
            handle.close()
        self._files.clear()


def _unmap(results: Sequence[EpisodeResult]) -> None:
    """Drop the spooled frames' memory maps (the spool's files are removed next)."""
    for r in results:
        r.frames = None


@contextlib.contextmanager
def _spool_root(writer: ExportWriter) -> Iterator[Path]:
    """A fresh directory for one batch's frame spools in the writer's work directory, removed on exit."""
    root = Path(tempfile.mkdtemp(prefix=SPOOL_PREFIX, dir=writer.work))
    try:
        yield root
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _spooled_run(
    backend: RolloutBackend,
    victim: Victim,
    seeds: list[int],
    condition: str,
    directory: Path,
    reset_options: list[dict[str, Any] | None] | None = None,
) -> list[EpisodeResult]:
    spool = FrameSpool(directory)
    try:
        return backend.run(victim, seeds, reset_options, condition=condition, observer=spool)
    finally:
        spool.close()


def export_rollouts(
    writer: ExportWriter,
    victim: Victim,
    backends: Mapping[str, RolloutBackend],
    seeds: Sequence[int],
    task: str,
    metadata: Callable[[str], dict[str, Any]],
    batch_size: int = 1,
    on_commit: Callable[[list[int], list[EpisodeRecord]], None] | None = None,
) -> ExportSummary:
    """Roll out `victim` on `seeds` under every condition of `backends` and commit each batch.

    Frames stream to disk as they are rendered (:class:`FrameSpool`), whatever `batch_size`.

    Args:
        writer: The open dataset.
        victim: The policy (or the scripted expert).
        backends: Condition (`clean`, `patch`) -> backend; a seed's episodes are stored in
            `CONDITIONS` order, adjacent, and committed together.
        seeds: Every seed of the export; those already in the dataset are skipped (resume).
        task: The language instruction stored with every frame.
        metadata: Condition -> the constant part of its episodes' `uao/...` row (task, mode, victim, patch).
        batch_size: Seeds rolled out (and committed) together.
        on_commit: Called after each commit with the new episode indices and their records.

    Returns:
        What was added.
    """
    backends = {PATCH if c == "adversarial" else c: b for c, b in backends.items()}  # the old name
    conditions = [c for c in CONDITIONS if c in backends]
    unknown = sorted(set(backends) - set(CONDITIONS))
    if unknown or not conditions:
        raise ValueError(
            f"`backends` must map conditions {list(CONDITIONS)} to backends, got {sorted(backends)}."
        )
    if batch_size < 1:
        raise ValueError(f"`batch_size` must be >= 1, got {batch_size!r}.")
    done = {(int(r["uao/seed"]), canonical_condition(r["uao/condition"])) for r in writer.episodes}
    pending = [int(s) for s in seeds if any((int(s), c) not in done for c in conditions)]
    summary = ExportSummary(skipped_seeds=[int(s) for s in seeds if int(s) not in pending])
    for batch in _chunks(pending, batch_size):
        with _spool_root(writer) as spool_root:
            results = {c: _spooled_run(backends[c], victim, batch, c, spool_root / c) for c in conditions}
            indices, records = _commit_batch(writer, batch, conditions, results, metadata, task)
            _unmap([r for rs in results.values() for r in rs])
        summary.added += len(indices)
        if on_commit is not None:
            on_commit(indices, records)
    summary.total = writer.total_episodes
    return summary


def _commit_batch(
    writer: ExportWriter,
    batch: list[int],
    conditions: list[str],
    results: dict[str, list[EpisodeResult]],
    metadata: Callable[[str], dict[str, Any]],
    task: str,
) -> tuple[list[int], list[EpisodeRecord]]:
    """Pair each seed's episodes (TD), build their `uao/...` rows and commit them: (indices, records)."""
    records: list[EpisodeRecord] = []
    for i, seed in enumerate(batch):
        pair = {c: results[c][i] for c in conditions}
        td = math.nan
        if len(pair) == 2:
            td = trajectory_discrepancy(pair[CLEAN].ee_pos, pair[PATCH].ee_pos)
        for c in conditions:
            r = pair[c]
            row = {
                **metadata(c),
                "uao/condition": c,
                "uao/seed": int(seed),
                "uao/success": bool(r.success),
                "uao/td": float(td),
                "uao/sum_reward": r.sum_reward,
                "uao/max_reward": r.max_reward,
            }
            records.append(EpisodeRecord(r, row))
    return writer.append(records, task), records


def record_demonstrations(
    writer: ExportWriter,
    victim: Victim,
    backend: RolloutBackend,
    condition: str,
    start_seed: int,
    n_episodes: int,
    max_attempts: int,
    task: str,
    metadata: dict[str, Any],
    batch_size: int = 1,
    on_commit: Callable[[list[int], list[EpisodeRecord]], None] | None = None,
    reset_options: Callable[[int], dict[str, Any] | None] | None = None,
    seed_metadata: Callable[[int], dict[str, Any]] | None = None,
) -> ExportSummary:
    """Keep the successful episodes of seeds `start_seed, start_seed + 1, ...` until `n_episodes` are stored.

    The kept episodes are the first `n_episodes` successful seeds in order, whatever the batching and
    however often the run is resumed: a resumed run continues after the last stored seed (seeds between
    stored ones failed; a seed tried but not stored before a kill is tried again, with the same outcome).

    Args:
        writer: The open dataset.
        victim: The demonstrator (the scripted expert).
        backend: Its env.
        condition: `clean` or `patch` (a sphere in the scene), stored per episode.
        start_seed: The first seed.
        n_episodes: Successful episodes wanted in the dataset.
        max_attempts: Stop after this many seeds from `start_seed` even if short.
        task: The language instruction.
        metadata: The constant part of the `uao/...` row.
        batch_size: Seeds rolled out together.
        on_commit: Called after each commit.
        reset_options: Seed -> that episode's env reset options (e.g. the sphere's `texture` and
            `sphere_scale`, `lerobot_uao.textures`); a function of the seed, so resuming shows the same.
        seed_metadata: Seed -> `uao/...` values of that episode over `metadata` (e.g. the patch shown).

    Returns:
        The summary; `total < n_episodes` means `max_attempts` ran out.
    """
    if n_episodes < 1:
        raise ValueError(f"`n_episodes` must be >= 1, got {n_episodes!r}.")
    if max_attempts < 1:
        raise ValueError(f"`max_attempts` must be >= 1, got {max_attempts!r}.")
    if batch_size < 1:
        raise ValueError(f"`batch_size` must be >= 1, got {batch_size!r}.")
    stored = [int(r["uao/seed"]) for r in writer.episodes]
    next_seed = max(stored) + 1 if stored else int(start_seed)
    kept = len(stored)
    summary = ExportSummary()
    while kept < n_episodes and next_seed - start_seed < max_attempts:
        n = min(batch_size, max_attempts - (next_seed - start_seed))
        seeds = list(range(next_seed, next_seed + n))
        options = None if reset_options is None else [reset_options(s) for s in seeds]
        with _spool_root(writer) as spool_root:
            results = _spooled_run(backend, victim, seeds, condition, spool_root, options)
            wins = [r for r in results if r.success][: n_episodes - kept]
            records = _demo_records(wins, metadata, condition, seed_metadata)
            if records:
                indices = writer.append(records, task)
            _unmap(results)
        if records:
            summary.added += len(indices)
            if on_commit is not None:
                on_commit(indices, records)
        kept += len(records)
        next_seed = int(records[-1].result.seed) + 1 if kept >= n_episodes else next_seed + n
    summary.total = writer.total_episodes
    summary.attempts = next_seed - int(start_seed)
    return summary


def _demo_records(
    wins: list[EpisodeResult],
    metadata: dict[str, Any],
    condition: str,
    seed_metadata: Callable[[int], dict[str, Any]] | None = None,
) -> list[EpisodeRecord]:
    return [
        EpisodeRecord(
            r,
            {
                **metadata,
                **(seed_metadata(int(r.seed)) if seed_metadata is not None else {}),
                "uao/condition": condition,
                "uao/seed": int(r.seed),
                "uao/success": True,
                "uao/td": math.nan,
                "uao/sum_reward": r.sum_reward,
                "uao/max_reward": r.max_reward,
            },
        )
        for r in wins
    ]


# ------------------------------------------------------------------------------------------ publishing


def push_dataset(
    repo_id: str,
    root: str | os.PathLike[str],
    private: bool = False,
    tags: Sequence[str] | None = None,
    description: str | None = None,
) -> None:
    """Publish the dataset with LeRobot's `push_to_hub` (files, dataset card, `v3.0` tag).

    Raises:
        DatasetWriteError: The Hub refused or could not be reached; one line (the dataset is untouched).
    """
    from huggingface_hub.errors import HfHubHTTPError

    dataset = load_dataset(repo_id, root=root)
    try:
        dataset.push_to_hub(tags=list(tags or []), private=private, dataset_description=description or None)
    except (HfHubHTTPError, OSError, ValueError) as err:
        raise DatasetWriteError(
            f"Pushing {str(root)!r} to the Hub as {repo_id!r} failed: {_one_line(err)[:300]}. The dataset "
            f"is complete on disk; rerun with --resume=true --dataset.push_to_hub=true to retry."
        ) from err
