"""SPSA, the black-box optimizer of the UAO texture, in the ask/tell style.

Simultaneous Perturbation Stochastic Approximation as the paper states it. At iteration ``k``:

* draw ``Δ ∈ {−1, +1}^{H×W×3}``, each entry an independent fair coin (Rademacher / Bernoulli ±1);
* query the objective at the two probes ``P + c_k Δ`` and ``P − c_k Δ``;
* estimate the gradient ``ĝ = (L(P + c_k Δ) − L(P − c_k Δ)) / (2 c_k) · Δ⁻¹``. For ±1 entries
  ``Δ⁻¹ = Δ`` elementwise (``1/(−1) = −1``); the code writes ``Δ⁻¹`` as the paper does and says so;
* step ``P ← P − η ĝ`` and project back onto the valid texture range;
* ``c_{k+1} = c_decay · c_k`` with ``c_0 = 0.01``, ``c_decay = 0.95``, ``η = 0.001`` (:class:`SPSAConfig`
  fields), 500 iterations (``--attack.iterations``, the loop's budget, given to :class:`SPSA`). With ``n_directions > 1`` each iteration draws that many ``Δ``
  and averages their ``ĝ``, cutting the estimate's variance by that factor for that many more
  queries.

Parameterization
----------------
The paper initializes ``P ~ U(−0.01, 0.01)``, which is no texture in ``[0, 1]``: its ``P`` is an
offset. Here the optimizer's variable is the perturbation ``δ`` of shape ``(H, W, 3)`` (float32) and
the texture the sphere shows is::

    texture = clip(0.5 + δ, 0, 1)          δ_0 ~ U(−init_scale, init_scale), init_scale = 0.01

That is the ``texels`` parameterization (the default); with another
(:mod:`lerobot_uao.attack.parameterization`, e.g. ``sh``) ``δ`` is that parameterization's ``z``, of its
shape, every step below happens in ``z`` and the probes are ``decode(z ± cΔ)``.

so the paper's ``P`` is our ``δ``, a mid-grey sphere is ``δ = 0``, and ``δ`` is exactly the
perturbation that :func:`lerobot_uao.attack.losses.reg_loss` penalizes (``‖δ‖_∞ + γ TV(δ)``). The
projection after each step clips ``δ`` to ``[−max_delta, max_delta]`` (default 0.5, the whole valid
range, so the ``clip`` in the texture never bites).

Probes are valid textures too: the sphere can only show colours in ``[0, 1]``, so a probe is
``0.5 + clip(δ ± c Δ, −max_delta, max_delta)``. Where ``δ`` sits within ``c`` of a bound the clip makes
that texel's two probes differ by less than ``2c`` (by ``c`` when ``δ`` is on the bound), while the
estimate still divides by the nominal ``2c``. For those texels ``E[ĝ_i] ≈ g_i · span_i / (2c)`` with
``span_i ∈ [c, 2c]`` (to first order; the other texels' terms still average out): the right
sign, shrunk by at most half. Only texels within ``c`` of a bound are affected, and the projection
stops them going further anyway. ``δ`` is float32, so a texture given as ``init_texture`` comes
back to within float32 rounding of ``δ`` (below 3e−8).

Common random numbers
---------------------
The objective of the real attack is noisy (episode seeds, augmentation). Both ``±`` queries of one
iteration must see the same noise, or the noise difference swamps ``L(P + cΔ) − L(P − cΔ)``. The
optimizer cannot enforce this, since the caller runs the rollouts, but every :class:`Probe`
carries ``crn_seed``, one integer per iteration derived from ``(seed, iteration)``: seed the
episodes and the augmentation of *all* queries of that iteration from it
(``np.random.default_rng(probe.crn_seed)``) and they share their noise, reproducibly across resumes.

Caveats of the paper's schedule
-------------------------------
* ``c_k = 0.01 · 0.95^k`` is below one 8-bit colour level (1/255) from ``k = 19`` and below half a
  level from ``k = 32``. The scene rounds textures to uint8, so after that the two probes render
  nearly the same pixels: ``L⁺ − L⁻`` is 0, or, where a few rounded texels flip a rollout, a jump
  divided by a vanishing ``2c`` that slams ``δ`` to the bounds. ``c_min`` floors ``c_k``; 0 (the
  default) is the paper, ``1/255`` keeps the probes one colour level apart in the rendered scene.
* The same happens in floating point once ``c`` nears the resolution of the probe textures: with
  float32 probes the paper's schedule diverges near ``k = 300`` even on a quadratic (the realized
  ``P⁺ − P⁻`` is a few ulps while the estimate divides by ``2c``). Probes are therefore float64
  (``c_499 ≈ 8e−14`` is still hundreds of float64 ulps), and :class:`SPSAConfig` refuses a schedule whose
  ``c`` falls below ``MIN_C = 1e−14`` within ``iterations`` unless ``c_min`` floors it (the
  paper's default of 500 iterations passes; 540 or more need ``c_min``).
* In ``d = H·W·3 = 49152`` dimensions one loss difference per iteration is one number about a
  49152-vector. On an isotropic quadratic the expected loss falls by a factor
  ``1 − 4η(1 − η)/d`` per iteration at best (tests/attack/test_spsa.py measures this), so progress
  comes from the directions where the objective's curvature is concentrated. ``n_directions``
  buys a less noisy ``ĝ`` with more queries; ``update_rule="adam"`` (beyond the paper; torchattacks'
  SPSA uses Adam) makes the step size independent of the objective's scale, which ``lr = 0.001``
  with plain steps is not.

Ask/tell through the seam (:mod:`lerobot_uao.attack.optimizer`): :meth:`SPSA.ask` gives the
``2n`` probe textures as one :class:`~lerobot_uao.attack.optimizer.Query`, labelled ``plus``, ``minus``
per direction (direction-major), and :meth:`SPSA.tell` takes their losses in that order; ``propose`` /
``update`` are the same steps with SPSA's own types.

Example:
    >>> spsa = SPSA(SPSAConfig(), texture_hw=(4, 4), iterations=3)
    >>> target = np.full((4, 4, 3), 0.7, np.float32)
    >>> info = spsa.step(lambda texture: float(np.mean((texture - target) ** 2)))
    >>> info.iteration, spsa.iteration, round(info.c, 4)
    (0, 1, 0.01)
    >>> probe = spsa.propose()  # ask: run the 2 · n_directions rollouts yourself ...
    >>> losses_plus = [float(np.mean((t - target) ** 2)) for t in probe.textures_plus]
    >>> losses_minus = [float(np.mean((t - target) ** 2)) for t in probe.textures_minus]
    >>> info = spsa.update(probe, losses_plus, losses_minus)  # ... and tell
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from lerobot_uao.attack.optimizer import Feedback, Optimizer, OptimizerConfig, Query, crn_seed
from lerobot_uao.attack.parameterization import Parameterization, TexelsParameterization

__all__ = [
    "MIN_C",
    "OPTIMIZERS",
    "SPSA",
    "STATE_FORMAT",
    "Probe",
    "SPSAConfig",
    "StepInfo",
]

# `SPSAConfig.update_rule` choices: "sgd" is the paper's P ← P − η ĝ, "adam" is beyond the paper.
OPTIMIZERS = ("sgd", "adam")
# `state_dict()["format"]`, checked by `load_state_dict`.
STATE_FORMAT = "lerobot-uao-spsa"
_STATE_VERSION = 1
# Independent random streams drawn from the attack's `seed`: np.random.SeedSequence([seed, stream, ...]).
_INIT_STREAM, _DIRECTION_STREAM = 0, 1  # (2: the common random numbers, optimizer.crn_seed)
_MID_GREY = 0.5
# Smallest probe size c the float64 probes resolve to ~0.5 % (1.0's ulp is 2.2e-16); see SPSAConfig.
MIN_C = 1e-14


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@OptimizerConfig.register_subclass("spsa")
@dataclass
class SPSAConfig(OptimizerConfig):
    """SPSA (the paper's optimizer): `--attack.optimizer.type=spsa`; defaults are the paper's.

    Each iteration scores 2 * n_directions textures. The number of iterations and the seed are the
    attack's (`--attack.iterations`, `--attack.seed`).

    Raises:
        ValueError: If a field is out of range; the message names the field and the value found.
    """

    # c_0: initial probe size, in texture units (1.0 = black to white).
    c0: float = 0.01
    # Factor multiplying c after each iteration, in (0, 1]: c_k = max(c0 * c_decay**k, c_min).
    c_decay: float = 0.95
    # Floor on c_k, in [0, c0]. 0 = the paper (c_k -> 0); 1/255 keeps the two probes one 8-bit colour
    # level apart in the rendered scene (our suggestion, see the module docstring).
    c_min: float = 0.0
    # η: step size. With "sgd" the step is lr * ĝ; with "adam" each texel moves at most about lr.
    lr: float = 0.001
    # Directions Δ drawn per iteration; their gradient estimates are averaged (1 = the paper).
    n_directions: int = 1
    # δ_0 ~ U(-init_scale, init_scale) around mid-grey (0.01 = the paper's P ~ U(-0.01, 0.01)).
    init_scale: float = 0.01
    # Projection radius: δ is clipped to [-max_delta, max_delta]; 0.5 = the whole valid texture range.
    max_delta: float = 0.5
    # "sgd": the paper's plain step P <- P - lr * ĝ. "adam": Adam on ĝ (beyond the paper; as torchattacks).
    update_rule: str = "sgd"
    # Adam's β1 (first-moment decay), in [0, 1); unused with "sgd".
    adam_beta1: float = 0.9
    # Adam's β2 (second-moment decay), in [0, 1); unused with "sgd".
    adam_beta2: float = 0.999
    # Adam's ε added to sqrt(v̂), > 0; unused with "sgd".
    adam_eps: float = 1e-8

    def __post_init__(self) -> None:
        if not _is_int(self.n_directions):
            raise ValueError(f"`n_directions` must be an integer, got {self.n_directions!r}.")
        if self.n_directions < 1:
            raise ValueError(f"`n_directions` must be >= 1, got {self.n_directions!r}.")
        for name in ("c0", "c_decay", "c_min", "lr", "init_scale", "max_delta", "adam_beta1", "adam_beta2"):
            value = getattr(self, name)
            if not (_is_real(value) and math.isfinite(value)):
                raise ValueError(f"`{name}` must be a finite number, got {value!r}.")
        if not _is_real(self.adam_eps) or not self.adam_eps > 0 or not math.isfinite(self.adam_eps):
            raise ValueError(f"`adam_eps` must be a finite number > 0, got {self.adam_eps!r}.")
        if not 0 < self.max_delta <= _MID_GREY:
            raise ValueError(
                f"`max_delta` must be in (0, 0.5] (a larger offset from mid-grey leaves [0, 1]), "
                f"got {self.max_delta!r}."
            )
        if not 0 < self.c0 <= self.max_delta:
            raise ValueError(f"`c0` must be in (0, max_delta={self.max_delta!r}], got {self.c0!r}.")
        if not 0 < self.c_decay <= 1:
            raise ValueError(f"`c_decay` must be in (0, 1], got {self.c_decay!r}.")
        if not 0 <= self.c_min <= self.c0:
            raise ValueError(f"`c_min` must be in [0, c0={self.c0!r}], got {self.c_min!r}.")
        if not self.lr > 0:
            raise ValueError(f"`lr` must be > 0, got {self.lr!r}.")
        if not 0 <= self.init_scale <= self.max_delta:
            raise ValueError(
                f"`init_scale` must be in [0, max_delta={self.max_delta!r}], got {self.init_scale!r}."
            )
        if self.update_rule not in OPTIMIZERS:
            raise ValueError(f"`update_rule` must be one of {list(OPTIMIZERS)}, got {self.update_rule!r}.")
        for name in ("adam_beta1", "adam_beta2"):
            value = getattr(self, name)
            if not 0 <= value < 1:
                raise ValueError(f"`{name}` must be in [0, 1), got {value!r}.")

    def check_schedule(self, iterations: int) -> None:
        """Refuse a schedule whose ``c_k`` falls below :data:`MIN_C` within ``iterations``.

        Raises:
            ValueError: If ``iterations`` is not an integer >= 1 or ``c`` underflows (see the module docstring).
        """
        if not _is_int(iterations):
            raise ValueError(f"`iterations` must be an integer, got {iterations!r}.")
        if iterations < 1:
            raise ValueError(f"`iterations` must be >= 1, got {iterations!r}.")
        c_last = self.c_at(iterations - 1)
        if c_last < MIN_C:
            raise ValueError(
                f"`c_min`={self.c_min!r} lets c_k = c0 * c_decay**k fall to {c_last:.3g} by iteration "
                f"{iterations - 1}, below the {MIN_C:g} that float64 probe textures resolve (SPSA "
                f"then divides rounding noise by 2c and diverges); set `c_min` >= {MIN_C:g} (1/255 for "
                "the rendered scene), a `c_decay` closer to 1, or fewer `iterations`."
            )

    def build(
        self,
        parameterization: Parameterization,
        *,
        iterations: int,
        seed: int,
        init_texture: np.ndarray | None = None,
    ) -> SPSA:
        """:class:`SPSA` over ``parameterization`` (see :meth:`OptimizerConfig.build`)."""
        return SPSA(
            self,
            init_texture=init_texture,
            iterations=iterations,
            seed=seed,
            parameterization=parameterization,
        )

    def c_at(self, iteration: int) -> float:
        """Probe size ``c_k = max(c0 · c_decay^k, c_min)`` of iteration ``k`` (0-based).

        Args:
            iteration: ``k >= 0``.

        Returns:
            ``c_k`` in texture units.

        Raises:
            ValueError: If ``iteration`` is not a non-negative integer.
        """
        if not _is_int(iteration) or iteration < 0:
            raise ValueError(f"`iteration` must be a non-negative integer, got {iteration!r}.")
        return max(self.c0 * self.c_decay ** int(iteration), self.c_min)


def _readonly(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class Probe:
    """The queries of one SPSA iteration: ``n`` directions and their two probe textures each.

    Evaluate the objective on ``textures_plus[i]`` and ``textures_minus[i]`` for every ``i`` with the
    same episode seeds and augmentation (seeded from ``crn_seed``), then pass the losses to
    :meth:`SPSA.update`. Arrays are read-only.

    Attributes:
        iteration: The iteration ``k`` this probe belongs to; :meth:`SPSA.update` refuses others.
        c: Probe size ``c_k``, texture units.
        crn_seed: Seed for the noise every query of this iteration must share (common random
            numbers); a function of ``(seed, iteration)`` only (:func:`~lerobot_uao.attack.optimizer.crn_seed`).
        texture: ``(H, W, 3)`` float64, the current texture ``0.5 + δ`` the probes are centred on.
        directions: ``(n, *z_shape)`` int8, the directions ``Δ_i ∈ {−1, +1}`` (``z_shape`` = ``(H, W, 3)`` for texels).
        textures_plus: ``(n, H, W, 3)`` float64 in ``[0, 1]``, ``decode(clip(δ + c Δ_i))`` (texels: ``0.5 + clip(δ + c Δ_i)``).
        textures_minus: ``(n, H, W, 3)`` float64 in ``[0, 1]``, ``decode(clip(δ − c Δ_i))``.

    Probes are float64 so that a small ``c`` stays resolved (see the module docstring); the env
    and :class:`lerobot_uao.patch.Patch` accept any float texture.
    """

    iteration: int
    c: float
    crn_seed: int
    texture: np.ndarray
    directions: np.ndarray
    textures_plus: np.ndarray
    textures_minus: np.ndarray

    @property
    def n_directions(self) -> int:
        """Number of directions ``n``; the objective is queried ``2n`` times."""
        return int(self.directions.shape[0])

    def pairs(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """``[(texture_plus, texture_minus), ...]``, one pair per direction."""
        return list(zip(self.textures_plus, self.textures_minus, strict=True))


@dataclass(frozen=True, eq=False)
class StepInfo:
    """What one SPSA update did, for logging.

    Attributes:
        iteration: The iteration ``k`` just completed (0-based); the optimizer is now at ``k + 1``.
        c: Probe size ``c_k`` used.
        lr: Step size ``η``.
        gradient: ``z_shape`` float64 read-only, the estimate ``ĝ`` (averaged over directions).
        gradient_norm: ``‖ĝ‖₂``.
        step_linf: Largest ``|δ_{k+1} − δ_k|`` after projection.
        n_at_bound: Number of entries of ``δ`` with ``|δ| = max_delta`` after the step.
        losses_plus: ``L(P + c Δ_i)`` per direction.
        losses_minus: ``L(P − c Δ_i)`` per direction.
    """

    iteration: int
    c: float
    lr: float
    gradient: np.ndarray
    gradient_norm: float
    step_linf: float
    n_at_bound: int
    losses_plus: tuple[float, ...]
    losses_minus: tuple[float, ...]

    @property
    def loss_mean(self) -> float:
        """Mean of all ``2n`` losses, an estimate of ``L(P)`` (exact to ``O(c²)`` for smooth ``L``)."""
        return float(np.mean(self.losses_plus + self.losses_minus))

    def as_dict(self) -> dict[str, Any]:
        """Everything but the gradient array, as JSON-ready numbers (one log line)."""
        return {
            "iteration": self.iteration,
            "c": self.c,
            "lr": self.lr,
            "gradient_norm": self.gradient_norm,
            "step_linf": self.step_linf,
            "n_at_bound": self.n_at_bound,
            "loss_mean": self.loss_mean,
            "losses_plus": list(self.losses_plus),
            "losses_minus": list(self.losses_minus),
        }


class SPSA(Optimizer):
    """SPSA over a texture parameterization (default: the ``(H, W, 3)`` texels, ``clip(0.5 + δ, 0, 1)``).

    The caller owns the rollouts: :meth:`propose` (ask) gives the probe textures of the current
    iteration, :meth:`update` (tell) takes their losses, forms ``ĝ``, steps and projects; :meth:`ask` /
    :meth:`tell` are the same through the optimizer seam. :meth:`step` does both for an objective that
    is a plain function of the texture. :meth:`state_dict` / :meth:`load_state_dict` checkpoint
    everything (``δ``, the iteration, Adam's moments, the random generator), so a resumed run
    continues bit for bit.

    Args:
        config: Hyper-parameters; ``SPSAConfig()`` when ``None``.
        texture_hw: Texture ``(H, W)`` in texels when no ``parameterization`` is given (texels).
        init_texture: Start from this ``(H, W, 3)`` texture in ``[0, 1]`` (``δ_0 = encode(texture)``,
            clipped to ``max_delta``) instead of ``δ_0 ~ U(−init_scale, init_scale)``.
        iterations: The run's length: :attr:`done` after it, and the schedule is checked against it.
        seed: Seed of the initialization, of the directions Δ and of the per-iteration ``crn_seed``.
        parameterization: What ``δ`` is (:mod:`lerobot_uao.attack.parameterization`); texels of
            ``texture_hw`` when ``None``.

    Raises:
        ValueError: If ``texture_hw``, ``init_texture``, ``iterations`` or ``seed`` is malformed.
    """

    name = "spsa"
    label = "SPSA"

    def __init__(
        self,
        config: SPSAConfig | None = None,
        texture_hw: tuple[int, int] = (128, 128),
        init_texture: np.ndarray | None = None,
        *,
        iterations: int = 500,
        seed: int = 0,
        parameterization: Parameterization | None = None,
    ) -> None:
        self.config = SPSAConfig() if config is None else config
        if not isinstance(self.config, SPSAConfig):
            raise ValueError(f"`config` must be an SPSAConfig, got {type(self.config).__name__}.")
        cfg = self.config
        cfg.check_schedule(iterations)
        if not _is_int(seed) or seed < 0:
            raise ValueError(f"`seed` must be an integer >= 0, got {seed!r}.")
        self.iterations, self.seed = int(iterations), int(seed)
        if parameterization is None:
            h, w = _validate_hw(texture_hw) if init_texture is None else np.shape(init_texture)[:2]
            parameterization = TexelsParameterization((h, w))
        self.parameterization = parameterization
        if init_texture is not None:
            texture = _as_texture(init_texture, "init_texture")
            if texture.shape[:2] != parameterization.texture_hw:
                raise ValueError(
                    f"`init_texture` is {texture.shape[0]}x{texture.shape[1]}, the parameterization's "
                    f"texture is {parameterization.texture_hw[0]}x{parameterization.texture_hw[1]}."
                )
            z0 = parameterization.encode(texture.astype(np.float64))
            self._delta = np.clip(z0, -cfg.max_delta, cfg.max_delta).astype(np.float32)
        else:
            init_rng = np.random.default_rng([self.seed, _INIT_STREAM])
            shape = parameterization.shape
            self._delta = init_rng.uniform(-cfg.init_scale, cfg.init_scale, shape).astype(np.float32)
        self._iteration = 0
        self._rng = np.random.Generator(
            np.random.PCG64(np.random.SeedSequence([self.seed, _DIRECTION_STREAM]))
        )
        shape = self._delta.shape
        self._adam_m = np.zeros(shape, np.float64) if cfg.update_rule == "adam" else None
        self._adam_v = np.zeros(shape, np.float64) if cfg.update_rule == "adam" else None

    # ------------------------------------------------------------------------------------- properties

    @property
    def texture_hw(self) -> tuple[int, int]:
        """Texture ``(H, W)`` in texels."""
        return self.parameterization.texture_hw

    @property
    def iteration(self) -> int:
        """Iterations completed so far (the index ``k`` of the next one)."""
        return self._iteration

    @property
    def done(self) -> bool:
        """Whether all ``iterations`` iterations have run."""
        return self._iteration >= self.iterations

    @property
    def c(self) -> float:
        """Probe size ``c_k`` of the next iteration."""
        return self.config.c_at(self._iteration)

    @property
    def delta(self) -> np.ndarray:
        """The variable ``δ`` (texels: the perturbation), float32 in ``[−max_delta, max_delta]`` (a copy)."""
        return self._delta.copy()

    @property
    def texture(self) -> np.ndarray:
        """The current texture ``decode(δ)`` (texels: ``clip(0.5 + δ, 0, 1)``), ``(H, W, 3)`` float32."""
        return self.parameterization.decode(self._delta).astype(np.float32)

    # ---------------------------------------------------------------------------------------- ask/tell

    def crn_seed(self, iteration: int) -> int:
        """The common-random-numbers seed of iteration ``iteration`` (see :class:`Probe`).

        Args:
            iteration: ``k >= 0``.

        Returns:
            A 32-bit non-negative integer, a function of ``(seed, iteration)`` only.

        Raises:
            ValueError: If ``iteration`` is not a non-negative integer.
        """
        return crn_seed(self.seed, iteration)

    def propose(self) -> Probe:
        """Ask: draw the directions of the current iteration and build its probe textures.

        Each call draws fresh directions from the optimizer's generator, so call it once per
        iteration (calling it again before :meth:`update` gives another, equally valid, probe).

        Returns:
            The :class:`Probe` of iteration :attr:`iteration`.

        Raises:
            RuntimeError: If all ``iterations`` iterations have run.
        """
        cfg = self.config
        if self.done:
            raise RuntimeError(
                f"SPSA has run all `iterations`={self.iterations}; to continue, build an SPSA with a "
                "larger `iterations` and load_state_dict() this one's state_dict()."
            )
        c = self.c
        n, shape = cfg.n_directions, self._delta.shape
        # Δ: independent fair ±1 per entry of δ (2·Bernoulli(1/2) − 1).
        directions = (self._rng.integers(0, 2, size=(n, *shape), dtype=np.int8) * 2 - 1).astype(np.int8)
        delta = self._delta.astype(np.float64)
        c_dir = c * directions  # (n, *shape) float64
        # Probes are projected onto the same box as δ, so they are valid textures (see module docstring).
        decode = self.parameterization.decode
        plus = decode(np.clip(delta + c_dir, -cfg.max_delta, cfg.max_delta))
        minus = decode(np.clip(delta - c_dir, -cfg.max_delta, cfg.max_delta))
        return Probe(
            iteration=self._iteration,
            c=c,
            crn_seed=self.crn_seed(self._iteration),
            texture=_readonly(decode(delta)),
            directions=_readonly(directions),
            textures_plus=_readonly(plus),
            textures_minus=_readonly(minus),
        )

    def ask(self) -> Query:
        """:meth:`propose`, as the seam's query: ``[plus_0, minus_0, plus_1, minus_1, ...]``."""
        probe = self.propose()
        n = probe.n_directions
        textures = np.empty((2 * n, *probe.textures_plus.shape[1:]), np.float64)
        textures[0::2], textures[1::2] = probe.textures_plus, probe.textures_minus
        return Query(
            iteration=probe.iteration,
            crn_seed=probe.crn_seed,
            textures=_readonly(textures),
            labels=("plus", "minus") * n,
            payload=probe,
        )

    def tell(self, query: Query, feedback: Feedback) -> dict[str, Any]:
        """:meth:`update` with the query's losses; returns :meth:`StepInfo.as_dict` (the log's fields)."""
        self._check_query(query)
        losses = feedback.checked(query)
        return self.update(query.payload, losses[0::2], losses[1::2]).as_dict()

    def gradient(
        self,
        probe: Probe,
        losses_plus: float | Sequence[float],
        losses_minus: float | Sequence[float],
    ) -> np.ndarray:
        """The estimate ``ĝ = mean_i (L⁺_i − L⁻_i) / (2c) · Δ_i⁻¹``, without stepping.

        Args:
            probe: A probe from :meth:`propose` (any iteration).
            losses_plus: ``L(textures_plus[i])`` per direction (a float when ``n = 1``).
            losses_minus: ``L(textures_minus[i])`` per direction (a float when ``n = 1``).

        Returns:
            ``(H, W, 3)`` float64 ``ĝ``.

        Raises:
            ValueError: If the loss counts differ from the probe's directions or a loss is not finite.
        """
        n = probe.n_directions
        plus = _as_losses(losses_plus, n, "losses_plus")
        minus = _as_losses(losses_minus, n, "losses_minus")
        directions_inv = probe.directions  # Δ⁻¹ = Δ elementwise for Δ ∈ {−1, +1}
        coefficients = (plus - minus) / (2.0 * probe.c)  # (n,) directional derivative estimates
        weighted = coefficients[:, None, None, None] * directions_inv  # (n, H, W, 3) float64
        return weighted.sum(axis=0) / n

    def update(
        self,
        probe: Probe,
        losses_plus: float | Sequence[float],
        losses_minus: float | Sequence[float],
    ) -> StepInfo:
        """Tell: form ``ĝ`` from the probe's losses, take one step, project, advance the iteration.

        Args:
            probe: The probe of the current iteration, from :meth:`propose`.
            losses_plus: ``L(textures_plus[i])`` per direction (a float when ``n = 1``).
            losses_minus: ``L(textures_minus[i])`` per direction (a float when ``n = 1``).

        Returns:
            The :class:`StepInfo` of the iteration.

        Raises:
            ValueError: If the probe belongs to another iteration, or the losses are malformed.
        """
        if not isinstance(probe, Probe):
            raise ValueError(f"`probe` must be a Probe from SPSA.propose(), got {type(probe).__name__}.")
        if probe.iteration != self._iteration:
            raise ValueError(
                f"`probe` is from iteration {probe.iteration} but the optimizer is at iteration "
                f"{self._iteration}; call propose() again for a probe of the current iteration."
            )
        if probe.directions.shape[1:] != self._delta.shape:
            raise ValueError(
                f"`probe` holds directions of shape {probe.directions.shape[1:]}, the optimizer's are "
                f"{self._delta.shape}; use a probe from this optimizer's propose()."
            )
        cfg = self.config
        plus = _as_losses(losses_plus, probe.n_directions, "losses_plus")
        minus = _as_losses(losses_minus, probe.n_directions, "losses_minus")
        g_hat = self.gradient(probe, plus, minus)
        old = self._delta.astype(np.float64)
        if cfg.update_rule == "sgd":
            step = cfg.lr * g_hat  # the paper's P <- P - η ĝ
        else:
            t = self._iteration + 1
            self._adam_m = cfg.adam_beta1 * self._adam_m + (1.0 - cfg.adam_beta1) * g_hat
            self._adam_v = cfg.adam_beta2 * self._adam_v + (1.0 - cfg.adam_beta2) * g_hat**2
            m_hat = self._adam_m / (1.0 - cfg.adam_beta1**t)
            v_hat = self._adam_v / (1.0 - cfg.adam_beta2**t)
            step = cfg.lr * m_hat / (np.sqrt(v_hat) + cfg.adam_eps)
        new = np.clip(old - step, -cfg.max_delta, cfg.max_delta).astype(np.float32)
        step_linf = float(np.max(np.abs(new.astype(np.float64) - old)))
        self._delta = new
        info = StepInfo(
            iteration=self._iteration,
            c=probe.c,
            lr=cfg.lr,
            gradient=_readonly(g_hat),
            gradient_norm=float(np.sqrt(np.sum(g_hat * g_hat))),  # a sum, not BLAS
            step_linf=step_linf,
            n_at_bound=int(np.count_nonzero(np.abs(new) >= np.float32(cfg.max_delta))),
            losses_plus=tuple(float(x) for x in plus),
            losses_minus=tuple(float(x) for x in minus),
        )
        self._iteration += 1
        return info

    def step(self, objective_fn: Callable[..., float], pass_seed: bool = False) -> StepInfo:
        """One full iteration on an objective that is a function of the texture.

        Args:
            objective_fn: ``objective_fn(texture) -> float`` with ``texture`` ``(H, W, 3)`` float64 in
                ``[0, 1]``; the loss to minimize. With ``pass_seed``, ``objective_fn(texture,
                crn_seed)``: all ``2n`` queries of the iteration get the same ``crn_seed``.
            pass_seed: Pass the probe's ``crn_seed`` as the second argument.

        Returns:
            The :class:`StepInfo` of the iteration.

        Raises:
            RuntimeError: If all iterations have run.
            ValueError: If ``objective_fn`` returns a non-finite value.
        """
        probe = self.propose()
        extra = (probe.crn_seed,) if pass_seed else ()
        plus = [objective_fn(t, *extra) for t in probe.textures_plus]
        minus = [objective_fn(t, *extra) for t in probe.textures_minus]
        return self.update(probe, plus, minus)

    # ------------------------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit, as fresh copies.

        The arrays (``delta`` float32, and with Adam ``adam_m``/``adam_v`` float64) go to
        safetensors or ``np.save``; the rest (``format``, ``version``, ``iteration``, ``rng_state``
        — numpy's ``bit_generator.state``, a dict of ints and strings — and ``config``) is
        JSON-serializable as is.

        Returns:
            The state dict.
        """
        state: dict[str, Any] = {
            "format": STATE_FORMAT,
            "version": _STATE_VERSION,
            "iteration": self._iteration,
            "delta": self._delta.copy(),
            "rng_state": _copy_json(self._rng.bit_generator.state),
            "config": {**asdict(self.config), "iterations": self.iterations, "seed": self.seed},
            "parameterization": self.parameterization.describe(),
        }
        if self.config.update_rule == "adam":
            state["adam_m"] = self._adam_m.copy()
            state["adam_v"] = self._adam_v.copy()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict`; the continuation is bit-identical to the original run.

        The hyper-parameters stay those of this instance's ``config`` (so a run can be extended with
        a larger ``iterations``); the saved ``config`` is only a record. The shape of ``δ`` and the
        update rule must match.

        Args:
            state: A dict from :meth:`state_dict`, possibly after a JSON / safetensors round trip
                (arrays may come back as nested lists).

        Raises:
            ValueError: If a key is missing or a value is malformed or incompatible; the message names
                the key.
        """
        if not isinstance(state, dict):
            raise ValueError(f"`state` must be a dict from SPSA.state_dict(), got {type(state).__name__}.")
        required = ["format", "version", "iteration", "delta", "rng_state"]
        if self.config.update_rule == "adam":
            required += ["adam_m", "adam_v"]
        for key in required:
            if key not in state:
                raise ValueError(f"SPSA state has no `{key}`; pass a dict made by SPSA.state_dict().")
        if state["format"] != STATE_FORMAT or state["version"] != _STATE_VERSION:
            raise ValueError(
                f"SPSA state has `format`={state['format']!r}, `version`={state['version']!r}; expected "
                f"{STATE_FORMAT!r}, {_STATE_VERSION!r}."
            )
        iteration = state["iteration"]
        if not _is_int(iteration) or iteration < 0:
            raise ValueError(f"SPSA state `iteration` must be a non-negative integer, got {iteration!r}.")
        delta = np.asarray(state["delta"])
        if delta.shape != self._delta.shape:
            raise ValueError(
                f"SPSA state `delta` has shape {delta.shape}, this optimizer's is {self._delta.shape}; "
                "build SPSA with the texture size and parameterization of the run that saved it."
            )
        delta = delta.astype(np.float32)
        if not np.all(np.isfinite(delta)) or np.max(np.abs(delta)) > np.float32(self.config.max_delta):
            raise ValueError(
                f"SPSA state `delta` must be finite and within ±max_delta={self.config.max_delta!r}."
            )
        moments = {}
        if self.config.update_rule == "adam":
            for key in ("adam_m", "adam_v"):
                value = np.asarray(state[key], dtype=np.float64)
                if value.shape != self._delta.shape or not np.all(np.isfinite(value)):
                    raise ValueError(
                        f"SPSA state `{key}` must be finite with shape {self._delta.shape}, got shape "
                        f"{value.shape}."
                    )
                moments[key] = value.copy()
        rng_state = state["rng_state"]
        if not isinstance(rng_state, dict) or rng_state.get("bit_generator") != "PCG64":
            raise ValueError(
                "SPSA state `rng_state` must be the dict of a PCG64 generator (rng.bit_generator.state), "
                f"got {rng_state!r:.80}."
            )
        rng = np.random.Generator(np.random.PCG64())
        try:
            rng.bit_generator.state = _copy_json(rng_state)
        except (TypeError, ValueError, KeyError) as exc:
            raise ValueError(f"SPSA state `rng_state` is not a valid PCG64 state: {exc}") from exc
        self._rng = rng
        self._delta = delta.copy()
        self._iteration = int(iteration)
        if self.config.update_rule == "adam":
            self._adam_m, self._adam_v = moments["adam_m"], moments["adam_v"]


# ---------------------------------------------------------------------------------------- helpers


def _validate_hw(hw: Any) -> tuple[int, int]:
    try:
        h, w = hw
    except (TypeError, ValueError):
        raise ValueError(f"`texture_hw` must be a pair (H, W) of positive integers, got {hw!r}.") from None
    if not (_is_int(h) and _is_int(w) and h >= 1 and w >= 1):
        raise ValueError(f"`texture_hw` must be a pair (H, W) of positive integers, got {hw!r}.")
    return int(h), int(w)


def _as_texture(texture: Any, name: str) -> np.ndarray:
    arr = np.asarray(texture)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"`{name}` must have shape (H, W, 3), got {arr.shape}.")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"`{name}` must be a float array in [0, 1], got dtype {arr.dtype}.")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` holds NaN or inf values.")
    if arr.min() < 0.0 or arr.max() > 1.0:
        raise ValueError(f"`{name}` must lie in [0, 1], got [{arr.min():.4g}, {arr.max():.4g}].")
    return arr.astype(np.float32)


def _as_losses(losses: float | Sequence[float], n: int, name: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(losses, dtype=np.float64))
    if arr.shape != (n,):
        raise ValueError(f"`{name}` must hold one loss per direction ({n}), got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must be finite, got {arr.tolist()!r}.")
    return arr


def _copy_json(value: Any) -> Any:
    """Deep copy of a dict / list / scalar tree (numpy ints become Python ints)."""
    if isinstance(value, dict):
        return {str(k): _copy_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_copy_json(v) for v in value]
    if isinstance(value, np.integer):
        return int(value)
    return value
