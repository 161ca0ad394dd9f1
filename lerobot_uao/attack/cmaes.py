"""CMA-ES over the texture parameterization, from the maintained `cmaes` library (`--attack.optimizer.type=cmaes`).

Each iteration is one CMA-ES generation: :meth:`CMAES.ask` samples ``population_size`` candidates
``z_i ~ N(m, σ² C)`` inside the box ``|z| <= max_delta`` (``cmaes.CMA`` resamples, then repairs by
clipping), decodes them to textures and asks for their losses on one set of common random numbers
(the same episode seeds and augmentations for every candidate, from ``crn_seed``); :meth:`CMAES.tell`
hands the ``(z_i, loss_i)`` pairs to the library, which ranks them and updates ``m``, ``σ`` and ``C``.
Ranking is what CMA-ES uses, so the objective's scale does not matter (unlike SPSA's plain step), and
the common random numbers make the ranks compare candidates, not episode draws.

The patch shows the distribution's mean ``m``: with a noisy objective the best sample of a generation
is mostly its luckiest draw, while ``m`` averages the ``μ`` best with the recombination weights.

- ``diagonal=false`` (default): ``cmaes.CMA``, full covariance, ``O(d²)`` memory and ``O(d³)`` per
  eigendecomposition: colour (d = 3), 8x8 (d = 192), spherical harmonics. Refused above
  :data:`MAX_FULL_DIM`.
- ``diagonal=true``: ``cmaes.SepCMA``, a diagonal covariance, linear in ``d``: the 128x128 texture
  (d = 49 152).

Resume, bit for bit: every attribute of the library's optimizer (its ``vars()``: mean, σ, the full
covariance as it is in memory, evolution paths, cached eigendecomposition, ...) is written explicitly,
arrays to safetensors and scalars to JSON with their numpy types, and its ``numpy.random.RandomState``
(MT19937 key, position, cached Gaussian) beside it; nothing is pickled. (The library's own
``__getstate__`` stores the covariance's upper triangle, but the live ``C`` is symmetric only to
rounding, so restoring that changed later generations in the last bits.)
A restored optimizer asks exactly the candidates the uninterrupted one asks (tests/attack/test_cmaes.py).

Example:
    >>> from lerobot_uao.attack.parameterization import TexelsParameterization
    >>> opt = CMAESConfig(population_size=4).build(TexelsParameterization((1, 1)), iterations=3, seed=0)
    >>> query = opt.ask()
    >>> query.textures.shape, query.labels
    ((4, 1, 1, 3), ('candidate', 'candidate', 'candidate', 'candidate'))
    >>> info = opt.tell(query, Feedback([float(np.sum((t - 0.9) ** 2)) for t in query.textures]))
    >>> opt.iteration, sorted(info)[:3]
    (1, ['iteration', 'loss_best', 'loss_mean'])
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lerobot_uao.attack.optimizer import Feedback, Optimizer, OptimizerConfig, Query, crn_seed
from lerobot_uao.attack.parameterization import Parameterization

__all__ = ["MAX_FULL_DIM", "CMAES", "CMAESConfig", "STATE_FORMAT"]

STATE_FORMAT = "lerobot-uao-cmaes"
_STATE_VERSION = 1
# Full covariance above this many dimensions: C and the learning-rate buffers are d x d float64 each.
MAX_FULL_DIM = 2048
# SeedSequence stream of CMA-ES's sampling generator (SPSA uses 0, 1; the CRN 2).
_SAMPLING_STREAM = 3
_SCALAR_TYPES: dict[str, type] = {
    "float": float,
    "int": int,
    "bool": bool,
    "float64": np.float64,
    "int64": np.int64,
    "bool_": np.bool_,
}


@OptimizerConfig.register_subclass("cmaes")
@dataclass
class CMAESConfig(OptimizerConfig):
    """CMA-ES (the `cmaes` library): `--attack.optimizer.type=cmaes`; one generation per iteration.

    Each iteration scores `population_size` textures.

    Raises:
        ValueError: If a field is out of range; the message names the field and the value found.
    """

    # σ_0: initial step size, in the parameterization's units (texels: 1.0 = black to white).
    sigma0: float = 0.2
    # Candidates per generation; unset: the library's default 4 + floor(3 ln d) (7 for a colour, 19 for 8x8).
    population_size: int | None = None
    # Box on z: candidates are kept in [-max_delta, max_delta] (0.5 = the whole texture range for texels).
    max_delta: float = 0.5
    # Resamples of a candidate outside the box before it is clipped into it (the library's repair); its
    # default of 100 makes an 8x8 generation near the bounds cost seconds of d x d products.
    max_resampling: int = 10
    # Diagonal covariance (cmaes.SepCMA): linear in the dimension, for the 128x128 texture.
    diagonal: bool = False
    # Learning-rate adaptation for noisy objectives (Nomura et al. 2023; full covariance only).
    lr_adapt: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.sigma0, (int, float)) and math.isfinite(self.sigma0) and self.sigma0 > 0):
            raise ValueError(f"`sigma0` must be a finite number > 0, got {self.sigma0!r}.")
        if self.population_size is not None and (
            isinstance(self.population_size, bool)
            or not isinstance(self.population_size, int)
            or self.population_size < 2
        ):
            raise ValueError(
                f"`population_size` must be an integer >= 2 (or unset), got {self.population_size!r}."
            )
        if (
            isinstance(self.max_resampling, bool)
            or not isinstance(self.max_resampling, int)
            or self.max_resampling < 0
        ):
            raise ValueError(f"`max_resampling` must be an integer >= 0, got {self.max_resampling!r}.")
        if not (isinstance(self.max_delta, (int, float)) and 0 < self.max_delta <= 0.5):
            raise ValueError(f"`max_delta` must be in (0, 0.5], got {self.max_delta!r}.")
        if self.lr_adapt and self.diagonal:
            raise ValueError(
                "`lr_adapt` needs the full covariance: set `diagonal=false` or `lr_adapt=false`."
            )

    def build(
        self,
        parameterization: Parameterization,
        *,
        iterations: int,
        seed: int,
        init_texture: np.ndarray | None = None,
    ) -> CMAES:
        """:class:`CMAES` over ``parameterization`` (see :meth:`OptimizerConfig.build`)."""
        return CMAES(self, parameterization, seed=seed, init_texture=init_texture)


def _library():
    try:
        import cmaes
    except ImportError as err:  # pragma: no cover - a dependency of the package
        raise ImportError("CMA-ES needs the `cmaes` package: pip install cmaes") from err
    return cmaes


class CMAES(Optimizer):
    """CMA-ES over ``z`` of a parameterization; :attr:`texture` is the decoded mean.

    Args:
        config: Hyper-parameters.
        parameterization: What ``z`` is.
        seed: The attack's seed (sampling generator and common random numbers).
        init_texture: Start the mean at ``encode(init_texture)`` (clipped to the box) instead of grey.

    Raises:
        ValueError: A full covariance above :data:`MAX_FULL_DIM`, a bad seed or start texture.
    """

    name = "cmaes"
    label = "CMA-ES"

    def __init__(
        self,
        config: CMAESConfig,
        parameterization: Parameterization,
        seed: int = 0,
        init_texture: np.ndarray | None = None,
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"`seed` must be an integer >= 0, got {seed!r}.")
        self.config, self.parameterization, self.seed = config, parameterization, int(seed)
        d = parameterization.dim
        if not config.diagonal and d > MAX_FULL_DIM:
            raise ValueError(
                f"CMA-ES with a full covariance in d={d} dimensions needs {8 * d * d / 2**30:.1f} GiB per "
                f"d x d matrix; set `--attack.optimizer.diagonal=true` (SepCMA) or use a smaller "
                f"parameterization (at most {MAX_FULL_DIM} dimensions)."
            )
        mean = np.zeros(d, np.float64)
        if init_texture is not None:
            texture = np.asarray(init_texture, dtype=np.float64)
            if texture.shape != (*parameterization.texture_hw, 3) or not np.all(np.isfinite(texture)):
                raise ValueError(
                    f"`init_texture` must be a finite {(*parameterization.texture_hw, 3)} texture, got {texture.shape}."
                )
            mean = np.clip(parameterization.encode(texture).reshape(d), -config.max_delta, config.max_delta)
        self._cma = self._new_library_optimizer(mean)
        self._iteration = 0

    def _new_library_optimizer(self, mean: np.ndarray):
        cmaes = _library()
        cfg, d = self.config, mean.size
        bounds = np.tile([-cfg.max_delta, cfg.max_delta], (d, 1)).astype(np.float64)
        sampling_seed = int(
            np.random.SeedSequence([self.seed, _SAMPLING_STREAM]).generate_state(1, np.uint32)[0]
        )
        kwargs = {
            "bounds": bounds,
            "seed": sampling_seed,
            "population_size": cfg.population_size,
            "n_max_resampling": cfg.max_resampling,
        }
        if cfg.diagonal:
            return cmaes.SepCMA(mean.copy(), float(cfg.sigma0), **kwargs)
        return cmaes.CMA(mean.copy(), float(cfg.sigma0), lr_adapt=cfg.lr_adapt, **kwargs)

    # ------------------------------------------------------------------------------------- properties

    @property
    def iteration(self) -> int:
        """Generations completed."""
        return self._iteration

    @property
    def population_size(self) -> int:
        """Candidates per generation."""
        return int(self._cma.population_size)

    @property
    def sigma(self) -> float:
        """The current step size σ."""
        return float(self._cma._sigma)

    @property
    def mean(self) -> np.ndarray:
        """The distribution's mean ``m`` as ``z`` (a copy)."""
        return np.array(self._cma.mean, dtype=np.float64).reshape(self.parameterization.shape)

    @property
    def texture(self) -> np.ndarray:
        """``decode(m)``, ``(H, W, 3)`` float32."""
        return self.parameterization.decode(self.mean).astype(np.float32)

    # ---------------------------------------------------------------------------------------- ask/tell

    def ask(self) -> Query:
        """Sample one generation; its textures share the iteration's ``crn_seed``."""
        xs = np.stack([self._cma.ask() for _ in range(self.population_size)])  # (λ, d) float64
        textures = self.parameterization.decode(xs.reshape(len(xs), *self.parameterization.shape))
        textures.flags.writeable = False
        xs.flags.writeable = False
        return Query(
            iteration=self._iteration,
            crn_seed=crn_seed(self.seed, self._iteration),
            textures=textures,
            labels=("candidate",) * len(xs),
            payload=xs,
        )

    def tell(self, query: Query, feedback: Feedback) -> dict[str, Any]:
        """Rank the candidates by loss and update the distribution (one generation)."""
        self._check_query(query)
        losses = feedback.checked(query)
        old = self.mean
        self._cma.tell([(np.array(x), float(v)) for x, v in zip(query.payload, losses, strict=True)])
        self._iteration += 1
        new = self.mean
        return {
            "iteration": query.iteration,
            "sigma": self.sigma,
            "loss_mean": float(np.mean(losses)),
            "loss_best": float(np.min(losses)),
            "losses": [float(v) for v in losses],
            "step_linf": float(np.max(np.abs(new - old))),
            "n_at_bound": int(np.count_nonzero(np.abs(new) >= self.config.max_delta)),
        }

    # ------------------------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict[str, Any]:
        """Every attribute of the library's optimizer: arrays as ``cma.<name>``, typed scalars in ``cma_scalars``."""
        state: dict[str, Any] = {
            "format": STATE_FORMAT,
            "version": _STATE_VERSION,
            "iteration": self._iteration,
            "library": {"class": type(self._cma).__name__, "version": _library().__version__},
            "parameterization": self.parameterization.describe(),
        }
        scalars: dict[str, Any] = {}
        for name, value in vars(self._cma).items():
            if name == "_rng":
                continue  # below, as its MT19937 state
            if isinstance(value, np.ndarray):
                state[f"cma.{name}"] = value.copy()
            elif value is None:
                scalars[name] = ["none", None]
            elif type(value).__name__ in _SCALAR_TYPES:
                python_value = value.item() if isinstance(value, np.generic) else value
                scalars[name] = [type(value).__name__, python_value]
            else:
                raise TypeError(
                    f"CMA-ES attribute `{name}` is a {type(value).__name__}: no explicit serialization."
                )
        state["cma_scalars"] = scalars
        kind, keys, pos, has_gauss, cached = self._cma._rng.get_state()
        state["cma_rng_keys"] = np.asarray(keys, dtype=np.uint32).copy()
        state["cma_rng"] = {
            "kind": kind,
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        }
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; the continuation is bit-identical.

        Raises:
            ValueError: Another format, library class or dimension, or missing attributes.
        """
        if state.get("format") != STATE_FORMAT or state.get("version") != _STATE_VERSION:
            raise ValueError(
                f"CMA-ES state has `format`={state.get('format')!r}, `version`={state.get('version')!r}; "
                f"expected {STATE_FORMAT!r}, {_STATE_VERSION!r}."
            )
        fresh = self._new_library_optimizer(np.zeros(self.parameterization.dim))
        library = state.get("library", {})
        if library.get("class") != type(fresh).__name__:
            raise ValueError(
                f"CMA-ES state is of `{library.get('class')}`, this run builds `{type(fresh).__name__}`: "
                "resume with the same `diagonal` setting."
            )
        attrs: dict[str, Any] = {}
        for name, (kind, value) in state["cma_scalars"].items():
            attrs[name] = None if kind == "none" else _SCALAR_TYPES[kind](value)
        for key, value in state.items():
            if key.startswith("cma."):
                attrs[key[len("cma.") :]] = np.array(value)
        expected = set(vars(fresh)) - {"_rng"}
        if set(attrs) != expected:
            raise ValueError(
                f"CMA-ES state does not match cmaes {_library().__version__}'s {type(fresh).__name__}: "
                f"missing {sorted(expected - set(attrs))}, unexpected {sorted(set(attrs) - expected)}."
            )
        if int(attrs["_n_dim"]) != self.parameterization.dim:
            raise ValueError(
                f"CMA-ES state is over {attrs['_n_dim']} dimensions, this parameterization has "
                f"{self.parameterization.dim}: resume with the same texture size and parameterization."
            )
        vars(fresh).update(attrs)
        rng = state["cma_rng"]
        fresh._rng.set_state(
            (
                rng["kind"],
                np.asarray(state["cma_rng_keys"], np.uint32),
                rng["pos"],
                rng["has_gauss"],
                rng["cached_gaussian"],
            )
        )
        self._cma = fresh
        self._iteration = int(state["iteration"])
