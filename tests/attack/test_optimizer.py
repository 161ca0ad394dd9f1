"""The optimizer seam: queries and feedback are checked, the CRN seed is SPSA's, the configs parse
from flags, and a method that tells gradients runs in the attack loop through its own scorer."""

from dataclasses import dataclass, field

import draccus
import numpy as np
import pytest

from lerobot_uao.attack.algorithm import AttackError, AttackTarget, QueryConfig, UAOAttack, read_log
from lerobot_uao.attack.cmaes import CMAESConfig
from lerobot_uao.attack.optimizer import (
    FEEDBACK_GRADIENT,
    Feedback,
    Optimizer,
    OptimizerConfig,
    Query,
    Scored,
    crn_seed,
)
from lerobot_uao.attack.parameterization import TexelsParameterization
from lerobot_uao.attack.spsa import SPSAConfig
from lerobot_uao.rollout import EpisodeResult


def test_crn_seed_is_a_function_of_seed_and_iteration():
    assert crn_seed(0, 3) == crn_seed(0, 3) != crn_seed(1, 3)
    ss = np.random.SeedSequence([5, 2, 7])  # SPSA's stream before the seam
    assert crn_seed(5, 7) == int(ss.generate_state(1, np.uint32)[0])
    with pytest.raises(ValueError, match="`iteration` must be a non-negative integer, got -1"):
        crn_seed(0, -1)


def test_query_and_feedback_are_checked():
    textures = np.zeros((2, 1, 1, 3))
    with pytest.raises(ValueError, match=r"`Query.labels` must name each of the 2 textures, got 1"):
        Query(0, 1, textures, ("a",))
    query = Query(0, 1, textures, ("a", "b"), feedback=FEEDBACK_GRADIENT)
    with pytest.raises(ValueError, match="`losses` must be finite"):
        Feedback([1.0, float("nan")]).checked(query)
    with pytest.raises(
        ValueError, match=r"A gradient query needs `gradients` of shape \(2, 1, 1, 3\), got None"
    ):
        Feedback([1.0, 2.0]).checked(query)


@dataclass
class Cmd:
    optimizer: OptimizerConfig = field(default_factory=SPSAConfig)


def test_optimizer_configs_parse_from_flags():
    args = ["--optimizer.type=spsa", "--optimizer.update_rule=adam", "--optimizer.lr=0.1"]
    spsa = draccus.parse(Cmd, args=args).optimizer
    assert isinstance(spsa, SPSAConfig) and spsa.update_rule == "adam" and spsa.type == "spsa"
    cma = draccus.parse(Cmd, args=["--optimizer.type=cmaes", "--optimizer.population_size=4"]).optimizer
    assert isinstance(cma, CMAESConfig) and cma.population_size == 4
    assert {"spsa", "cmaes"} <= set(OptimizerConfig.get_known_choices())


# ---------------------------------------------------------------------------------------------------
# A gradient method in the same loop: no rollouts for the gradient, its own scorer, the loop unchanged.


class FakeBackend:
    """Episodes that always succeed clean (what `prepare` needs), counting the adversarial runs."""

    n_envs = 1

    def __init__(self):
        self.runs = 0

    def run(self, victim, seeds, reset_options_per_seed=None, condition=None, **_):
        self.runs += 1
        ee = np.zeros((2, 2, 3))
        ee[1] += 0.1
        return [
            EpisodeResult(
                int(s), True, 2, ee, np.zeros((2, 14)), None, np.zeros(2), np.ones(2, bool), condition
            )
            for s in seeds
        ]


TARGET = 0.8


class GradientDescent(Optimizer):
    """Plain gradient descent on the texture, asking for `gradient` feedback."""

    name = "test_gd"

    def __init__(self, parameterization, lr):
        self.p, self.lr, self._z, self._k = parameterization, lr, np.zeros(parameterization.shape), 0

    @property
    def iteration(self):
        return self._k

    @property
    def texture(self):
        return self.p.decode(self._z).astype(np.float32)

    def ask(self):
        return Query(
            self._k, crn_seed(0, self._k), self.p.decode(self._z)[None], ("current",), FEEDBACK_GRADIENT
        )

    def tell(self, query, feedback):
        self._check_query(query)
        losses = feedback.checked(query)
        self._z = self._z - self.lr * feedback.gradients[0]  # texels: d texture / d z = 1
        self._k += 1
        return {"iteration": query.iteration, "loss_mean": float(losses.mean())}

    def state_dict(self):
        return {"z": self._z.copy(), "iteration": self._k}

    def load_state_dict(self, state):
        self._z, self._k = np.array(state["z"]), int(state["iteration"])


def score_quadratic(attack, query):
    """A stand-in for a white-box scorer: J = mean((texture - TARGET)^2) and its exact gradient."""
    diff = query.textures - TARGET
    losses = [float(np.mean(d**2)) for d in diff]
    return Scored(Feedback(losses, gradients=2 * diff / diff[0].size), {"analytic": {"seeds": []}})


@dataclass
class GradientDescentConfig(OptimizerConfig):  # not registered: passed to UAOAttack directly
    lr: float = 1.2  # the quadratic contracts by 1 - lr * 2 / 3 per step

    def build(self, parameterization, *, iterations, seed, init_texture=None):
        return GradientDescent(parameterization, self.lr)

    def scorers(self):
        return {FEEDBACK_GRADIENT: score_quadratic}


def _attack(out, config, iterations, resume=False, scorers=None):
    backend = FakeBackend()
    target = AttackTarget("fake", object(), FakeBackend(), backend)
    query = QueryConfig(seed_pool_size=2, seeds_per_query=1, eval_every=0, eval_n_episodes=1)
    attack = UAOAttack(
        [target],
        out,
        optimizer=config,
        iterations=iterations,
        query=query,
        texture_hw=(1, 1),
        resume=resume,
        scorers=scorers,
    )
    return attack, backend


def test_a_gradient_method_runs_and_resumes_in_the_same_loop(tmp_path):
    config = GradientDescentConfig()
    attack, backend = _attack(tmp_path / "straight", config, 6, scorers=config.scorers())
    patch = attack.run(progress=False)
    assert backend.runs == 0  # no rollout scored the gradient queries
    np.testing.assert_allclose(patch.texture, TARGET, atol=1e-3)
    assert [r["iteration"] for r in read_log(tmp_path / "straight" / "log.jsonl")] == list(range(6))
    _attack(tmp_path / "resumed", config, 3, scorers=config.scorers())[0].run(progress=False)
    resumed = _attack(tmp_path / "resumed", config, 6, resume=True, scorers=config.scorers())[0].run(
        progress=False
    )
    np.testing.assert_array_equal(resumed.texture, patch.texture)


def test_a_query_no_scorer_answers_is_refused(tmp_path):
    @dataclass
    class NoScorer(GradientDescentConfig):
        def scorers(self):
            return {}

    attack, _ = _attack(tmp_path / "run", NoScorer(), 1)
    with pytest.raises(
        AttackError, match=r"asks for 'gradient' feedback, which no scorer gives\. Available: \['loss'\]"
    ):
        attack.run(progress=False)


def test_parameterization_of_another_texture_size_is_refused(tmp_path):
    with pytest.raises(
        AttackError, match=r"parameterization is of a \(2, 2\) texture, `texture_hw` is \(1, 1\)"
    ):
        UAOAttack(
            [AttackTarget("fake", object(), FakeBackend(), FakeBackend())],
            tmp_path,
            parameterization=TexelsParameterization((2, 2)),
            texture_hw=(1, 1),
        )
