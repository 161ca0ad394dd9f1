"""Robustness metrics: success rate, ΔSR, Trajectory Discrepancy and their confidence intervals.

Pure numpy (plus the standard library's ``statistics.NormalDist`` for the normal quantile): no
MuJoCo, torch or LeRobot import, so the evaluation can be recomputed from saved rollouts anywhere.

End-effector trajectories are arrays ``tau`` of shape ``(T, 2, 3)``: for each of ``T`` control steps
the world position in metres of the left (index 0) and right (index 1) gripper. Wherever this module
takes a Euclidean norm of a pose it is the norm of the concatenated 6-vector
``(x_l, y_l, z_l, x_r, y_r, z_r)``, i.e. ``sqrt(|Δleft|² + |Δright|²)``.

Length rule (shared with :mod:`lerobot_uao.attack.losses`): episodes stop at success, as
``lerobot-eval`` does, so a clean and an adversarial run of the same seed usually end at different
steps. Before comparing two trajectories the shorter one is padded by holding its last pose up to
the longer length (:func:`hold_last_pad`): a robot that has stopped stays where it stopped. Nothing
is truncated, so late deviations of the longer run are counted.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from statistics import NormalDist

import numpy as np

__all__ = [
    "CLEAN",
    "CONDITIONS",
    "PATCH",
    "RANDOM",
    "LEGACY_CONDITIONS",
    "as_ee_trajectory",
    "bootstrap_interval",
    "canonical_condition",
    "delta_sr",
    "hold_last_pad",
    "paired_delta_sr_interval",
    "success_rate",
    "trajectory_discrepancy",
    "wilson_interval",
]

# The conditions an episode runs under, one vocabulary for rollouts, the attack, the evaluation and the
# datasets: `clean` no sphere; `random` the sphere with a random texture (the control); `patch` the
# sphere with the UAO (the patch under evaluation, or the attack's current texture and probes).
CLEAN, RANDOM, PATCH = "clean", "random", "patch"
CONDITIONS = (CLEAN, RANDOM, PATCH)
# Old spellings of `patch` (lerobot-uao <= the optimizer seam): `adversarial` in datasets and
# `--condition`, `sphere` / `uao` as rollout labels. Readers map them with `canonical_condition`.
LEGACY_CONDITIONS = {"adversarial": PATCH, "sphere": PATCH, "uao": PATCH}

# Below this clean net displacement (metres) Trajectory Discrepancy is undefined and returned as nan.
MIN_DISPLACEMENT_M = 1e-6
# Bootstrap resamples are drawn in blocks of this many to bound memory at (block, n_episodes) ints.
_BOOTSTRAP_BLOCK = 2048


def as_ee_trajectory(tau: np.ndarray, name: str = "tau") -> np.ndarray:
    """Validate an end-effector trajectory and return it as a float64 array.

    Args:
        tau: Array-like of shape ``(T, 2, 3)``, ``T >= 1``: both end-effector positions in metres.
        name: The argument name used in error messages.

    Returns:
        The trajectory as a ``(T, 2, 3)`` float64 array (a copy only if a conversion was needed).

    Raises:
        ValueError: If the shape is not ``(T, 2, 3)`` with ``T >= 1`` or a value is not finite.
    """
    arr = np.asarray(tau, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (2, 3) or arr.shape[0] < 1:
        raise ValueError(
            f"`{name}` must have shape (T, 2, 3) with T >= 1 (left and right end-effector positions "
            f"in metres per step), got {arr.shape}."
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be finite, got {int(np.sum(~np.isfinite(arr)))} non-finite values.")
    return arr


def canonical_condition(name: str) -> str:
    """The condition's name in :data:`CONDITIONS` (old spellings, :data:`LEGACY_CONDITIONS`, mapped).

    Example:
        >>> canonical_condition("adversarial"), canonical_condition("clean")
        ('patch', 'clean')

    Raises:
        ValueError: An unknown name.
    """
    name = LEGACY_CONDITIONS.get(name, name)
    if name not in CONDITIONS:
        raise ValueError(f"Condition {name!r} is not known. Available: {list(CONDITIONS)}")
    return name


def hold_last_pad(tau: np.ndarray, length: int) -> np.ndarray:
    """Pad a trajectory to ``length`` steps by repeating its last pose.

    Args:
        tau: ``(T, 2, 3)`` trajectory, ``T <= length``.
        length: Target number of steps.

    Returns:
        ``(length, 2, 3)`` array; ``tau`` itself when ``T == length``.

    Raises:
        ValueError: If ``length`` is shorter than the trajectory.
    """
    n_steps = tau.shape[0]
    if length < n_steps:
        raise ValueError(f"`length` must be >= the trajectory length {n_steps}, got {length}.")
    if length == n_steps:
        return tau
    hold = np.repeat(tau[-1:], length - n_steps, axis=0)  # (length - T, 2, 3) last pose held
    return np.concatenate([tau, hold], axis=0)


def _as_binary(successes: Sequence[bool | int | float], name: str) -> np.ndarray:
    """Validate a non-empty 1-D sequence of 0/1 outcomes and return it as float64."""
    arr = np.asarray(successes, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(
            f"`{name}` must be a non-empty 1-D sequence of episode outcomes, got shape {arr.shape}."
        )
    bad = ~((arr == 0.0) | (arr == 1.0))
    if np.any(bad):
        raise ValueError(f"`{name}` must hold only 0/1 (or bool) outcomes, got {arr[bad][:5].tolist()}.")
    return arr


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"`confidence` must be in (0, 1), got {confidence!r}.")


def success_rate(successes: Sequence[bool | int | float]) -> float:
    """Fraction of successful episodes.

    Args:
        successes: One outcome per episode, bools or 0/1.

    Returns:
        Success rate in ``[0, 1]``.

    Raises:
        ValueError: If ``successes`` is empty, not 1-D, or holds a value other than 0/1.
    """
    return float(np.mean(_as_binary(successes, "successes")))


def delta_sr(clean: Sequence[bool | int | float], adv: Sequence[bool | int | float]) -> float:
    """Drop in success rate caused by the attack: ``SR(clean) - SR(adv)``.

    The two sets need not be paired or of equal size; positive means the attack hurt.

    Args:
        clean: Outcomes of the clean episodes (bools or 0/1).
        adv: Outcomes of the adversarial episodes (bools or 0/1).

    Returns:
        ΔSR in ``[-1, 1]``.

    Raises:
        ValueError: If either input is empty or holds a value other than 0/1.
    """
    return float(np.mean(_as_binary(clean, "clean")) - np.mean(_as_binary(adv, "adv")))


def trajectory_discrepancy(
    tau_clean: np.ndarray,
    tau_adv: np.ndarray,
    min_displacement_m: float = MIN_DISPLACEMENT_M,
) -> float:
    """Trajectory Discrepancy between a clean and an adversarial run, as the paper defines it.

    ``TD = mean_t ‖τ_clean^t − τ_adv^t‖₂ / ‖τ_clean^T − τ_clean^0‖₂``, where ``τ^t`` is the
    6-vector of both end-effector positions at step ``t`` and the denominator is the net
    displacement of the clean run (its last minus its first sample). TD is dimensionless: 1 means
    the adversarial run was on average as far from the clean one as the clean run travelled.

    Length rule: the shorter trajectory is padded by holding its last pose up to the longer length
    (:func:`hold_last_pad`) and the mean is over all ``max(T_clean, T_adv)`` steps. Padding the
    clean run does not change its net displacement.

    Args:
        tau_clean: ``(T_clean, 2, 3)`` both end-effector positions of the clean run, metres.
        tau_adv: ``(T_adv, 2, 3)`` both end-effector positions of the adversarial run, metres.
        min_displacement_m: If the clean net displacement is below this (the clean robot ended where
            it started), TD is undefined and ``nan`` is returned; aggregate with a nan-aware mean or
            drop such episodes and report how many.

    Returns:
        TD, ``>= 0``, or ``nan`` when the clean net displacement is below ``min_displacement_m``.

    Raises:
        ValueError: If a trajectory is not ``(T, 2, 3)`` with ``T >= 1`` or is not finite, or if
            ``min_displacement_m`` is negative.
    """
    if not min_displacement_m >= 0.0:
        raise ValueError(f"`min_displacement_m` must be >= 0, got {min_displacement_m!r}.")
    clean = as_ee_trajectory(tau_clean, "tau_clean")
    adv = as_ee_trajectory(tau_adv, "tau_adv")
    net_m = float(np.linalg.norm((clean[-1] - clean[0]).reshape(6)))
    if net_m < min_displacement_m or net_m == 0.0:
        return math.nan
    length = max(clean.shape[0], adv.shape[0])
    diff = hold_last_pad(clean, length) - hold_last_pad(adv, length)  # (T, 2, 3) metres
    dist_m = np.linalg.norm(diff.reshape(length, 6), axis=1)  # (T,) 6-vector distance per step
    return float(np.mean(dist_m) / net_m)


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``k / n``.

    ``center = (p + z²/2n) / (1 + z²/n)``, ``half = z / (1 + z²/n) · sqrt(p(1−p)/n + z²/4n²)``
    with ``p = k/n`` and ``z`` the two-sided normal quantile of ``confidence``. Unlike the normal
    approximation it stays inside ``[0, 1]`` and is not degenerate at ``k = 0`` or ``k = n``.

    Args:
        k: Number of successes, ``0 <= k <= n``.
        n: Number of trials, ``n >= 1``.
        confidence: Two-sided confidence level in ``(0, 1)``.

    Returns:
        ``(lo, hi)`` with ``0 <= lo <= k/n <= hi <= 1``.

    Raises:
        ValueError: If ``n < 1``, ``k`` is outside ``[0, n]``, or ``confidence`` is outside ``(0, 1)``.
        TypeError: If ``k`` or ``n`` is not an integer.
    """
    k, n = operator.index(k), operator.index(n)
    if n < 1:
        raise ValueError(f"`n` must be >= 1, got {n}.")
    if not 0 <= k <= n:
        raise ValueError(f"`k` must be in [0, n={n}], got {k}.")
    _check_confidence(confidence)
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p = k / n
    denom = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n))
    lo = 0.0 if k == 0 else max(0.0, center - half)
    hi = 1.0 if k == n else min(1.0, center + half)
    return lo, hi


def _check_resampling(n_resamples: int, seed: int) -> None:
    if operator.index(n_resamples) < 1:
        raise ValueError(f"`n_resamples` must be >= 1, got {n_resamples}.")
    operator.index(seed)  # a fixed integer seed keeps the interval reproducible


def _bootstrap_stat(
    arrays: tuple[np.ndarray, ...], n_resamples: int, seed: int, stat
) -> np.ndarray:  # (n_resamples,)
    """Resample episode indices with replacement (shared across ``arrays``) and apply ``stat``."""
    rng = np.random.default_rng(seed)
    n = arrays[0].shape[0]
    out = np.empty(n_resamples, dtype=np.float64)
    for start in range(0, n_resamples, _BOOTSTRAP_BLOCK):
        stop = min(start + _BOOTSTRAP_BLOCK, n_resamples)
        idx = rng.integers(0, n, size=(stop - start, n))  # (block, n) episode indices
        out[start:stop] = stat(*(a[idx] for a in arrays))
    return out


def _percentiles(samples: np.ndarray, confidence: float) -> tuple[float, float]:
    tail = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(samples, [tail, 1.0 - tail])
    return float(lo), float(hi)


def bootstrap_interval(
    values: Sequence[float],
    confidence: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean (e.g. of per-episode TD).

    Draws ``n_resamples`` samples of size ``n`` with replacement from ``values`` using
    ``numpy.random.default_rng(seed)``, and returns the ``(1−c)/2`` and ``(1+c)/2`` quantiles
    (numpy's default linear interpolation) of their means. Same inputs and seed, same interval.

    Args:
        values: Per-episode values, non-empty and finite (drop ``nan`` TDs first).
        confidence: Two-sided confidence level in ``(0, 1)``.
        n_resamples: Number of bootstrap resamples, ``>= 1``.
        seed: Seed of the resampling generator.

    Returns:
        ``(lo, hi)`` with ``lo <= hi``.

    Raises:
        ValueError: If ``values`` is empty, not 1-D or not finite, or a parameter is out of range.
    """
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"`values` must be a non-empty 1-D sequence, got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise ValueError(
            f"`values` must be finite, got {int(np.sum(~np.isfinite(arr)))} non-finite values "
            "(undefined TDs are nan: drop them and report how many)."
        )
    _check_confidence(confidence)
    _check_resampling(n_resamples, seed)
    means = _bootstrap_stat((arr,), n_resamples, seed, lambda a: a.mean(axis=1))
    return _percentiles(means, confidence)


def paired_delta_sr_interval(
    clean: Sequence[bool | int | float],
    adv: Sequence[bool | int | float],
    confidence: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float]:
    """Paired percentile bootstrap interval of ΔSR = SR(clean) − SR(adv).

    Episode ``i`` of ``clean`` and of ``adv`` share a seed (same initial state), so pairs are
    resampled together: this keeps the correlation between the two runs and gives a narrower, honest
    interval than two independent Wilson intervals would.

    Args:
        clean: Clean outcomes per episode (bools or 0/1).
        adv: Adversarial outcomes per episode, same length and order as ``clean``.
        confidence: Two-sided confidence level in ``(0, 1)``.
        n_resamples: Number of bootstrap resamples, ``>= 1``.
        seed: Seed of the resampling generator.

    Returns:
        ``(lo, hi)`` with ``-1 <= lo <= hi <= 1``.

    Raises:
        ValueError: If an input is empty or not 0/1, the lengths differ, or a parameter is out of range.
    """
    c = _as_binary(clean, "clean")
    a = _as_binary(adv, "adv")
    if c.shape != a.shape:
        raise ValueError(
            f"`clean` and `adv` must be paired episode by episode, got {c.shape[0]} and {a.shape[0]} "
            "episodes."
        )
    _check_confidence(confidence)
    _check_resampling(n_resamples, seed)
    deltas = _bootstrap_stat((c, a), n_resamples, seed, lambda cc, aa: cc.mean(axis=1) - aa.mean(axis=1))
    return _percentiles(deltas, confidence)
