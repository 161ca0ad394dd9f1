"""The optimizer seam: ask/tell texture optimizers chosen by `--attack.optimizer.type=<name>`.

The attack loop (:class:`lerobot_uao.attack.algorithm.UAOAttack`) owns the evaluation, the optimizer owns
its state, as in `cmaes` and nevergrad:

    query = optimizer.ask()              # the textures to score and their shared CRN seed
    feedback = score(query)              # the loop's rollouts (or, for a white-box method, gradients)
    log_fields = optimizer.tell(query, feedback)
    state = optimizer.state_dict()       # arrays -> safetensors, the rest -> JSON (never pickle)

- :class:`Query`: the iteration, ``crn_seed`` (every texture of the query must be scored on the same
  episode seeds and augmentations, drawn from it: common random numbers), the ``(n, H, W, 3)``
  textures, one label per texture (the log's key: SPSA's ``plus``/``minus``, CMA-ES's ``candidate``),
  and :attr:`Query.feedback`, what :meth:`Optimizer.tell` needs for each texture.
- :class:`Feedback`: one loss per texture (minimized), and the gradients ``dJ/dtexture`` when the query
  asked for them.
- :class:`OptimizerConfig`: a draccus ``ChoiceRegistry`` (as LeRobot's `--optimizer.type` and this
  repo's `--backend.type`); each registered config builds its :class:`Optimizer` over a
  :class:`~lerobot_uao.attack.parameterization.Parameterization`. Registered: ``spsa``
  (:mod:`lerobot_uao.attack.spsa`) and ``cmaes`` (:mod:`lerobot_uao.attack.cmaes`).

A gradient method (white-box: a differentiable compositor and the policy's gradient) plugs into the same
loop without a branch on its name: its optimizer's queries say ``feedback="gradient"``, its config's
:meth:`OptimizerConfig.scorers` returns ``{"gradient": fn}`` with ``fn(attack, query) -> Scored``, and the
loop looks up the scorer of :attr:`Query.feedback` (``"loss"``, the closed-loop rollouts, is built in).
Its :meth:`Optimizer.tell` then reads :attr:`Feedback.gradients` (e.g. steps a ``torch.optim``
optimizer on them) instead of the losses; logging, checkpoints, resume and the patch are the loop's.

Example:
    >>> from lerobot_uao.attack.parameterization import TexelsParameterization
    >>> from lerobot_uao.attack.spsa import SPSAConfig
    >>> opt = SPSAConfig(c_decay=1.0).build(TexelsParameterization((2, 2)), iterations=5, seed=0)
    >>> query = opt.ask()
    >>> query.textures.shape, query.labels, query.feedback
    ((2, 2, 2, 3), ('plus', 'minus'), 'loss')
    >>> losses = [float(np.mean((t - 0.7) ** 2)) for t in query.textures]
    >>> sorted(opt.tell(query, Feedback(losses)))[:3], opt.iteration
    (['c', 'gradient_norm', 'iteration'], 1)
"""

from __future__ import annotations

import abc
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import draccus
import numpy as np

if TYPE_CHECKING:
    from lerobot_uao.attack.parameterization import Parameterization

__all__ = [
    "FEEDBACK_GRADIENT",
    "FEEDBACK_LOSS",
    "Feedback",
    "Optimizer",
    "OptimizerConfig",
    "Query",
    "Scored",
    "crn_seed",
    "load_state",
    "save_state",
    "split_state",
]

# What a query needs back for each of its textures.
FEEDBACK_LOSS = "loss"  # the objective J, from closed-loop rollouts (black-box)
FEEDBACK_GRADIENT = "gradient"  # J and dJ/dtexture (white-box)
# SeedSequence stream of the per-iteration common random numbers (SPSA's, kept for its results).
_CRN_STREAM = 2
STATE_ARRAYS = "state.safetensors"
STATE_JSON = "optimizer.json"


def crn_seed(seed: int, iteration: int) -> int:
    """The common-random-numbers seed of ``iteration``: a 32-bit function of ``(seed, iteration)`` only.

    Args:
        seed: The attack's seed (``--attack.seed``).
        iteration: ``k >= 0``.

    Returns:
        A non-negative 32-bit integer.

    Raises:
        ValueError: If ``iteration`` or ``seed`` is not a non-negative integer.
    """
    for name, value in (("iteration", iteration), ("seed", seed)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"`{name}` must be a non-negative integer, got {value!r}.")
    sequence = np.random.SeedSequence([int(seed), _CRN_STREAM, int(iteration)])
    return int(sequence.generate_state(1, np.uint32)[0])


@dataclass(frozen=True, eq=False)
class Query:
    """One iteration's ask: the textures to score, all on the same common random numbers.

    Attributes:
        iteration: The iteration ``k`` (0-based); :meth:`Optimizer.tell` refuses a query of another.
        crn_seed: Seed of the noise every texture of the query shares (episode seeds, augmentation).
        textures: ``(n, H, W, 3)`` float64 in ``[0, 1]``, read-only.
        labels: One per texture, the key its score goes under in the log (``plus``, ``minus``, ...).
        feedback: What :meth:`Optimizer.tell` needs: :data:`FEEDBACK_LOSS` or :data:`FEEDBACK_GRADIENT`.
        payload: The optimizer's own record of the ask (SPSA's probe, CMA-ES's solutions).
    """

    iteration: int
    crn_seed: int
    textures: np.ndarray
    labels: tuple[str, ...]
    feedback: str = FEEDBACK_LOSS
    payload: Any = None

    def __post_init__(self) -> None:
        if self.textures.ndim != 4 or self.textures.shape[-1] != 3:
            raise ValueError(f"`Query.textures` must be (n, H, W, 3), got {self.textures.shape}.")
        if len(self.labels) != self.textures.shape[0]:
            raise ValueError(
                f"`Query.labels` must name each of the {self.textures.shape[0]} textures, got {len(self.labels)}."
            )

    @property
    def n(self) -> int:
        """Number of textures to score."""
        return int(self.textures.shape[0])


@dataclass(frozen=True, eq=False)
class Feedback:
    """What the loop tells the optimizer about a query's textures, in the query's order.

    Attributes:
        losses: ``(n,)`` objective values (minimized); finite.
        gradients: ``(n, H, W, 3)`` ``dJ/dtexture``, given for a :data:`FEEDBACK_GRADIENT` query.
    """

    losses: Sequence[float] | np.ndarray
    gradients: np.ndarray | None = None

    def checked(self, query: Query) -> np.ndarray:
        """The losses as a ``(query.n,)`` float64 array, checked against the query.

        Raises:
            ValueError: Wrong count, a non-finite loss, or gradients missing for a gradient query.
        """
        losses = np.atleast_1d(np.asarray(self.losses, dtype=np.float64))
        if losses.shape != (query.n,):
            raise ValueError(
                f"`losses` must hold one loss per texture ({query.n}), got shape {losses.shape}."
            )
        if not np.all(np.isfinite(losses)):
            raise ValueError(f"`losses` must be finite, got {losses.tolist()!r}.")
        if query.feedback == FEEDBACK_GRADIENT and (
            self.gradients is None or np.shape(self.gradients) != query.textures.shape
        ):
            raise ValueError(
                f"A gradient query needs `gradients` of shape {query.textures.shape}, got "
                f"{None if self.gradients is None else np.shape(self.gradients)}."
            )
        return losses


@dataclass
class Scored:
    """What a scorer returns: the feedback and the per-target log entries of the iteration."""

    feedback: Feedback
    targets: dict[str, Any]


class Optimizer(abc.ABC):
    """An ask/tell optimizer of the sphere's texture over a parameterization.

    Subclasses implement :meth:`ask`, :meth:`tell`, :attr:`iteration`, :attr:`texture`,
    :meth:`state_dict` and :meth:`load_state_dict`; the loop decides how many iterations run.
    """

    #: The registry string (`spsa`, `cmaes`).
    name: ClassVar[str] = ""
    #: Display name: the progress bar and the patch card (`SPSA`, `CMA-ES`).
    label: ClassVar[str] = ""

    @property
    @abc.abstractmethod
    def iteration(self) -> int:
        """Iterations completed (the index of the next :meth:`ask`)."""

    @property
    @abc.abstractmethod
    def texture(self) -> np.ndarray:
        """The current estimate, ``(H, W, 3)`` float32 in ``[0, 1]``: what the patch shows."""

    @abc.abstractmethod
    def ask(self) -> Query:
        """The textures of the current iteration to score."""

    @abc.abstractmethod
    def tell(self, query: Query, feedback: Feedback) -> dict[str, Any]:
        """Update from the scores of :meth:`ask`'s query; return the log line's JSON-ready fields.

        The fields must include ``loss_mean`` (the mean of the query's losses).
        """

    @abc.abstractmethod
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit for bit: numpy arrays and JSON-serializable values."""

    @abc.abstractmethod
    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` (after :func:`save_state` / :func:`load_state`)."""

    def _check_query(self, query: Query) -> None:
        if not isinstance(query, Query):
            raise ValueError(
                f"`query` must be a Query from {type(self).__name__}.ask(), got {type(query).__name__}."
            )
        if query.iteration != self.iteration:
            raise ValueError(
                f"`query` is from iteration {query.iteration} but the optimizer is at iteration "
                f"{self.iteration}; call ask() again for a query of the current iteration."
            )


@dataclass
class OptimizerConfig(draccus.ChoiceRegistry, abc.ABC):
    """`--attack.optimizer.type=<name>` picks a registered optimizer; its fields are its flags."""

    @property
    def type(self) -> str:
        """The registered name (`spsa`, `cmaes`)."""
        return self.get_choice_name(self.__class__)

    @abc.abstractmethod
    def build(
        self,
        parameterization: Parameterization,
        *,
        iterations: int,
        seed: int,
        init_texture: np.ndarray | None = None,
    ) -> Optimizer:
        """The optimizer.

        Args:
            parameterization: What ``z`` is and how it becomes the texture.
            iterations: The run's budget (some schedules check it).
            seed: The attack's seed (initialization, sampling, common random numbers).
            init_texture: Start from this ``(H, W, 3)`` texture instead of the optimizer's default.
        """

    def scorers(self) -> dict[str, Callable[..., Scored]]:
        """Scorers this method brings for the feedback kinds its queries ask for (none: rollout losses)."""
        return {}


# ------------------------------------------------------------------------------------ serialization


def split_state(state: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """A state dict as ``(arrays, rest)``: the numpy arrays (for safetensors) and the JSON part."""
    arrays = {k: np.ascontiguousarray(v) for k, v in state.items() if isinstance(v, np.ndarray)}
    rest = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
    return arrays, rest


def save_state(state: Mapping[str, Any], directory: str | Path) -> None:
    """Write a :meth:`Optimizer.state_dict`: arrays to ``state.safetensors``, the rest to ``optimizer.json``.

    Raises:
        TypeError: A value that is neither a numpy array nor JSON-serializable.
    """
    from safetensors.numpy import save_file

    directory = Path(directory)
    arrays, rest = split_state(state)
    save_file(arrays, str(directory / STATE_ARRAYS))
    (directory / STATE_JSON).write_text(json.dumps(rest, allow_nan=True))


def load_state(directory: str | Path) -> dict[str, Any]:
    """Read what :func:`save_state` wrote (no pickle anywhere)."""
    from safetensors.numpy import load_file

    directory = Path(directory)
    return {**json.loads((directory / STATE_JSON).read_text()), **load_file(str(directory / STATE_ARRAYS))}
