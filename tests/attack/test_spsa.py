"""SPSA: convergence against theory, unbiasedness, variance, schedule, projection, resume."""

import io
import json
import math

import numpy as np
import pytest

from lerobot_uao.attack.spsa import SPSA, STATE_FORMAT, Probe, SPSAConfig


def quadratic(target):
    """J(T) = mean((T − T*)²) over all texel channels, in float64."""
    target = np.asarray(target, np.float64)

    def f(texture):
        return float(np.mean((texture.astype(np.float64) - target) ** 2))

    return f


def random_target(hw, seed, low=0.0, high=1.0):
    return np.random.default_rng(seed).uniform(low, high, (*hw, 3)).astype(np.float32)


def window_means(values, n_windows):
    return [float(np.mean(w)) for w in np.array_split(np.asarray(values), n_windows)]


# --- convergence on quadratics, against theory ------------------------------------------------------
#
# For J(x) = (1/d)‖x − x*‖² the SPSA step x' = x − η Δ Δᵀ g (central differences are exact on a
# quadratic, whatever c) gives exactly E[J(x')] = J(x) (1 − 4 η (1 − η) / d): the best rate, at
# η = 0.5, is a factor 1 − 1/d per iteration. c stays constant (c_decay = 1) here: with the paper's
# decay c underflows float32 resolution near 0.5 after ~300 iterations and the probes coincide.


def test_full_texture_quadratic_decreases_at_the_theoretical_rate():
    hw, iterations, lr = (128, 128), 1500, 0.5
    d = hw[0] * hw[1] * 3
    f = quadratic(random_target(hw, seed=1, low=0.2, high=0.8))  # no texel reaches the bound
    spsa = SPSA(SPSAConfig(lr=lr, c_decay=1.0), texture_hw=hw, iterations=iterations, seed=3)
    losses = [f(spsa.texture)]
    for _ in range(iterations):
        spsa.step(f)
        losses.append(f(spsa.texture))
    measured = losses[-1] / losses[0]
    predicted = (1.0 - 4.0 * lr * (1.0 - lr) / d) ** iterations  # 0.9699
    # Measured 0.9687 (decrease 3.13 % vs 3.01 % predicted); over seeds the decrease varies by ~4 %.
    assert (1.0 - measured) == pytest.approx(1.0 - predicted, rel=0.2)
    means = window_means(losses, 5)
    assert all(a > b for a, b in zip(means, means[1:], strict=False)), means  # monotone on average
    assert np.all((spsa.texture >= 0) & (spsa.texture <= 1))


def test_small_texture_quadratic_reaches_one_percent():
    hw, iterations, lr = (8, 8), 1500, 0.5
    d = hw[0] * hw[1] * 3  # 192
    f = quadratic(random_target(hw, seed=2))
    spsa = SPSA(SPSAConfig(lr=lr, c_decay=1.0), texture_hw=hw, iterations=iterations, seed=0)
    losses = [f(spsa.texture)]
    for _ in range(iterations):
        spsa.step(f)
        losses.append(f(spsa.texture))
    predicted = (1.0 - 1.0 / d) ** iterations  # 4.0e-4; measured 4.3e-4
    assert losses[-1] / losses[0] < 0.01, (losses[-1] / losses[0], predicted)
    # log-ratio within a factor 1.5 of the theoretical rate (targets near 0 or 1 clip some probes)
    assert math.log(losses[-1] / losses[0]) == pytest.approx(math.log(predicted), rel=0.2)
    means = window_means(losses, 10)
    assert all(a > b for a, b in zip(means, means[1:], strict=False)), means


def test_paper_defaults_converge_on_a_quadratic():
    # All of SPSAConfig()'s defaults (lr = 0.001, c_k = 0.01 · 0.95^k down to 7e-14, 500 iterations)
    # on J = mean(·)/(2η): the scale where η = 0.001 is the best step, a factor 1 − 1/d per iteration.
    # With float32 probes this run diverged at k ≈ 300 (J × 20) once c neared float32 resolution.
    hw = (8, 8)
    d = hw[0] * hw[1] * 3
    f_mean = quadratic(random_target(hw, seed=5, low=0.3, high=0.7))
    spsa = SPSA(SPSAConfig(), texture_hw=hw)
    f0, losses = f_mean(spsa.texture), []
    while not spsa.done:
        spsa.step(lambda t: f_mean(t) / (2 * 0.001))
        losses.append(f_mean(spsa.texture) / f0)
    assert spsa.iteration == 500
    predicted = (1.0 - 1.0 / d) ** 500  # 0.073; measured 0.068
    assert losses[-1] < 1.5 * predicted
    assert max(losses[300:]) < losses[299] * 1.2  # no blow-up as c vanishes


def test_adam_converges_on_a_small_quadratic():
    hw = (8, 8)
    f = quadratic(random_target(hw, seed=4, low=0.1, high=0.9))
    spsa = SPSA(SPSAConfig(lr=0.01, c_decay=1.0, update_rule="adam"), texture_hw=hw, iterations=800)
    f0 = f(spsa.texture)
    for _ in range(800):
        spsa.step(f)
    assert f(spsa.texture) < 0.1 * f0


# --- the estimate --------------------------------------------------------------------------------


def test_gradient_estimate_is_unbiased_as_c_goes_to_zero():
    hw, n_samples = (4, 4), 4000  # d = 48
    weights = np.random.default_rng(7).normal(size=(*hw, 3))

    def f(t):  # smooth, not quadratic
        return float(np.sum(weights * np.sin(3.0 * t.astype(np.float64))))

    spsa = SPSA(SPSAConfig(c0=1e-3), texture_hw=hw, iterations=1, seed=1)
    true_g = 3.0 * weights * np.cos(3.0 * spsa.texture.astype(np.float64))
    mean_g = np.zeros(true_g.shape)
    for _ in range(n_samples):
        probe = spsa.propose()
        (plus,), (minus,) = [f(t) for t in probe.textures_plus], [f(t) for t in probe.textures_minus]
        mean_g += spsa.gradient(probe, plus, minus) / n_samples
    cosine = float(np.sum(mean_g * true_g) / np.sqrt(np.sum(mean_g**2) * np.sum(true_g**2)))
    # Theory: ‖mean ĝ − g‖ / ‖g‖ ≈ sqrt((d − 1) / N) = 0.108, i.e. cosine ≈ 0.994.
    assert cosine > 0.98
    rel_err = float(np.sqrt(np.sum((mean_g - true_g) ** 2) / np.sum(true_g**2)))
    assert rel_err < 1.5 * math.sqrt(47 / n_samples)
    assert spsa.iteration == 0  # propose/gradient never step


def test_averaging_directions_divides_the_variance():
    hw, n_samples = (4, 4), 2000
    d = hw[0] * hw[1] * 3
    w = np.random.default_rng(8).normal(size=(*hw, 3))

    def f(t):  # linear: ĝ − g = (ΔΔᵀ − I) w, E‖ĝ − g‖² = (d − 1)‖w‖² / n exactly
        return float(np.sum(w * t.astype(np.float64)))

    variances = {}
    for n in (1, 4):
        spsa = SPSA(SPSAConfig(n_directions=n), texture_hw=hw, seed=n)
        errors = []
        for _ in range(n_samples):
            probe = spsa.propose()
            g = spsa.gradient(
                probe, [f(t) for t in probe.textures_plus], [f(t) for t in probe.textures_minus]
            )
            errors.append(np.sum((g - w) ** 2))
        variances[n] = float(np.mean(errors))
    theory = (d - 1) * float(np.sum(w**2))
    assert variances[1] == pytest.approx(theory, rel=0.1)
    assert variances[4] == pytest.approx(theory / 4, rel=0.1)
    assert 3.2 < variances[1] / variances[4] < 4.8


# --- schedule, probes, projection ----------------------------------------------------------------


def test_c_decays_geometrically_and_respects_the_floor():
    spsa = SPSA(SPSAConfig(), texture_hw=(2, 2), iterations=40)
    for k in range(40):
        probe = spsa.propose()
        assert probe.iteration == k
        assert probe.c == pytest.approx(0.01 * 0.95**k, rel=1e-12)
        info = spsa.update(probe, 1.0, 1.0)
        assert info.c == probe.c and info.iteration == k
    floored = SPSAConfig(c_min=1 / 255)
    assert floored.c_at(0) == 0.01
    assert floored.c_at(18) == pytest.approx(0.01 * 0.95**18)  # 0.00397 > 1/255
    assert floored.c_at(19) == 1 / 255
    assert floored.c_at(499) == 1 / 255


def test_probes_are_symmetric_where_not_clipped_and_always_valid():
    texture = np.random.default_rng(0).uniform(0.0, 1.0, (16, 16, 3)).astype(np.float32)
    texture[0, :, :] = 0.0
    texture[1, :, :] = 1.0
    texture[2, :, :] = 0.004  # within c of the bound
    spsa = SPSA(SPSAConfig(n_directions=3, c0=0.01), init_texture=texture)
    probe = spsa.propose()
    base = probe.texture
    assert base.dtype == np.float64
    np.testing.assert_allclose(base, texture, atol=1e-7)  # δ = texture − 0.5 is stored as float32
    for plus, minus, direction in zip(
        probe.textures_plus, probe.textures_minus, probe.directions, strict=True
    ):
        assert set(np.unique(direction)) == {-1, 1}
        assert plus.min() >= 0 and plus.max() <= 1 and minus.min() >= 0 and minus.max() <= 1
        inside = (base >= 0.01) & (base <= 0.99)
        assert inside.sum() > 0.9 * (13 * 16 * 3)
        np.testing.assert_allclose((plus - base)[inside], (base - minus)[inside], rtol=0, atol=1e-15)
        np.testing.assert_allclose((plus - base)[inside], 0.01 * direction[inside], rtol=0, atol=1e-15)
        # on the bound one probe equals the texture, the other moves inwards by c
        np.testing.assert_allclose(np.maximum(plus[0], minus[0]), 0.01, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(np.minimum(plus[0], minus[0]), 0.0)
        np.testing.assert_array_equal(np.maximum(plus[1], minus[1]), 1.0)
        np.testing.assert_array_equal(np.minimum(plus[2], minus[2]), 0.0)  # 0.004 − 0.01, clipped
        np.testing.assert_allclose(np.maximum(plus[2], minus[2]), 0.014, atol=1e-7)
    assert not probe.textures_plus.flags.writeable


def test_projection_keeps_texture_and_delta_in_range():
    spsa = SPSA(SPSAConfig(lr=1e3), texture_hw=(8, 8), iterations=5)
    target = random_target((8, 8), seed=0)
    for _ in range(5):
        info = spsa.step(lambda t: float(np.sum((t - target) * 7.0)))  # pushes every texel to a bound
    assert spsa.delta.min() >= -0.5 and spsa.delta.max() <= 0.5
    assert spsa.texture.min() >= 0.0 and spsa.texture.max() <= 1.0
    assert info.n_at_bound == 8 * 8 * 3
    assert set(np.unique(spsa.texture)) <= {0.0, 1.0}
    boxed = SPSA(SPSAConfig(lr=1e3, max_delta=0.1), texture_hw=(8, 8))
    boxed.step(lambda t: float(np.sum(t)))
    assert np.abs(boxed.delta).max() <= np.float32(0.1)
    probe = boxed.propose()
    assert np.abs(probe.textures_plus - 0.5).max() <= 0.1 + 1e-7


def test_sgd_step_is_the_paper_formula():
    spsa = SPSA(SPSAConfig(lr=0.001), texture_hw=(4, 4))
    delta_before = spsa.delta.astype(np.float64)
    probe = spsa.propose()
    info = spsa.update(probe, 2.0, 1.5)
    expected_g = (2.0 - 1.5) / (2 * 0.01) * probe.directions[0]  # Δ⁻¹ = Δ
    np.testing.assert_allclose(info.gradient, expected_g)
    np.testing.assert_allclose(spsa.delta, delta_before - 0.001 * expected_g, atol=1e-7)
    assert info.gradient_norm == pytest.approx(25.0 * math.sqrt(48))
    assert json.loads(json.dumps(info.as_dict()))["iteration"] == 0


def test_initialization_is_the_papers_offset_around_mid_grey():
    spsa = SPSA(SPSAConfig(), seed=11)
    assert spsa.delta.shape == (128, 128, 3) and spsa.delta.dtype == np.float32
    assert np.abs(spsa.delta).max() <= 0.01
    assert np.abs(spsa.delta).max() > 0.0099  # spans U(−0.01, 0.01)
    np.testing.assert_array_equal(spsa.texture, np.float32(0.5) + spsa.delta)
    np.testing.assert_array_equal(SPSA(SPSAConfig(), seed=11).delta, spsa.delta)
    assert not np.array_equal(SPSA(SPSAConfig(), seed=12).delta, spsa.delta)
    assert np.all(SPSA(SPSAConfig(init_scale=0.0), texture_hw=(2, 2)).texture == 0.5)


# --- common random numbers -------------------------------------------------------------------------


def test_all_queries_of_an_iteration_share_one_crn_seed():
    spsa = SPSA(SPSAConfig(n_directions=3), texture_hw=(4, 4), iterations=4)
    seen = []

    def noisy(texture, seed):
        seen.append(seed)
        return float(np.mean(texture)) + np.random.default_rng(seed).normal()

    for _ in range(4):
        spsa.step(noisy, pass_seed=True)
    per_iteration = [set(seen[i : i + 6]) for i in range(0, 24, 6)]
    assert all(len(s) == 1 for s in per_iteration)
    assert len(set.union(*per_iteration)) == 4
    # a function of (seed, iteration) only
    other = SPSA(SPSAConfig(n_directions=3), texture_hw=(4, 4))
    other.propose()
    assert other.propose().crn_seed == spsa.crn_seed(0) == seen[0]


def test_common_random_numbers_cancel_the_noise():
    # A loss with a seed-dependent offset: with one seed per iteration the offset cancels in L⁺ − L⁻.
    spsa = SPSA(SPSAConfig(), texture_hw=(4, 4))
    probe = spsa.propose()

    def loss(texture, seed):
        return float(np.sum(texture)) + float(np.random.default_rng(seed).normal(0, 10))

    (plus,), (minus,) = probe.textures_plus, probe.textures_minus
    direction = probe.directions[0].astype(float)
    noiseless = float(np.sum(direction)) * direction  # ĝ = (Δᵀ 1) Δ for L = sum(T)
    shared = spsa.gradient(probe, loss(plus, probe.crn_seed), loss(minus, probe.crn_seed))
    np.testing.assert_allclose(shared, noiseless, atol=1e-9)
    independent = spsa.gradient(probe, loss(plus, 1), loss(minus, 2))
    assert np.abs(independent - noiseless).max() > 10.0  # 10 / (2c) · noise: swamps the signal


# --- checkpoints -------------------------------------------------------------------------------------


def roundtrip(state):
    """JSON for everything but the arrays, np.save / np.load for the arrays."""
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    rest = json.loads(json.dumps({k: v for k, v in state.items() if k not in arrays}))
    for key, value in arrays.items():
        buffer = io.BytesIO()
        np.save(buffer, value)
        buffer.seek(0)
        rest[key] = np.load(buffer)
    return rest


@pytest.mark.parametrize("update_rule", ["sgd", "adam"])
def test_resume_is_bit_identical(update_rule):
    config = SPSAConfig(n_directions=2, lr=0.05, update_rule=update_rule)
    f = quadratic(random_target((16, 16), seed=9))

    straight = SPSA(config, texture_hw=(16, 16), iterations=10, seed=4)
    infos = [straight.step(f) for _ in range(10)]

    first = SPSA(config, texture_hw=(16, 16), iterations=10, seed=4)
    for _ in range(5):
        first.step(f)
    state = roundtrip(first.state_dict())
    assert state["format"] == STATE_FORMAT and state["iteration"] == 5
    resumed = SPSA(config, texture_hw=(16, 16), iterations=10, seed=4)
    resumed.load_state_dict(state)
    resumed_infos = [resumed.step(f) for _ in range(5)]

    assert resumed.iteration == straight.iteration == 10
    np.testing.assert_array_equal(resumed.delta, straight.delta)
    for a, b in zip(infos[5:], resumed_infos, strict=True):
        np.testing.assert_array_equal(a.gradient, b.gradient)
        assert a.c == b.c
    if update_rule == "adam":
        np.testing.assert_array_equal(resumed.state_dict()["adam_m"], straight.state_dict()["adam_m"])
        np.testing.assert_array_equal(resumed.state_dict()["adam_v"], straight.state_dict()["adam_v"])
    assert resumed.state_dict()["rng_state"] == straight.state_dict()["rng_state"]


def test_state_dict_is_a_copy():
    spsa = SPSA(SPSAConfig(), texture_hw=(2, 2))
    state = spsa.state_dict()
    state["delta"][:] = 0.3
    assert np.abs(spsa.delta).max() <= 0.01


def test_load_state_dict_errors_name_the_key():
    spsa = SPSA(SPSAConfig(), texture_hw=(4, 4))
    state = spsa.state_dict()
    with pytest.raises(ValueError, match="no `rng_state`"):
        SPSA(SPSAConfig(), texture_hw=(4, 4)).load_state_dict(
            {k: v for k, v in state.items() if k != "rng_state"}
        )
    with pytest.raises(ValueError, match=r"`delta` has shape \(4, 4, 3\), this optimizer.s is \(8, 8, 3\)"):
        SPSA(SPSAConfig(), texture_hw=(8, 8)).load_state_dict(state)
    with pytest.raises(ValueError, match="no `adam_m`"):
        SPSA(SPSAConfig(update_rule="adam"), texture_hw=(4, 4)).load_state_dict(state)
    with pytest.raises(ValueError, match="`iteration` must be a non-negative integer"):
        spsa.load_state_dict({**state, "iteration": -1})
    with pytest.raises(ValueError, match="`format`"):
        spsa.load_state_dict({**state, "format": "other"})
    with pytest.raises(ValueError, match="`rng_state`"):
        spsa.load_state_dict({**state, "rng_state": {"bit_generator": "MT19937"}})
    with pytest.raises(ValueError, match="`delta` must be finite and within"):
        spsa.load_state_dict({**state, "delta": np.full((4, 4, 3), 0.7, np.float32)})


# --- ask/tell misuse and config validation ---------------------------------------------------------


def test_update_refuses_stale_probes_and_bad_losses():
    spsa = SPSA(SPSAConfig(n_directions=2), texture_hw=(4, 4), iterations=2)
    probe = spsa.propose()
    with pytest.raises(ValueError, match=r"`losses_plus` must hold one loss per direction \(2\)"):
        spsa.update(probe, [1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="`losses_minus` must be finite"):
        spsa.update(probe, [1.0, 1.0], [1.0, float("nan")])
    spsa.update(probe, [1.0, 1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="`probe` is from iteration 0 but the optimizer is at iteration 1"):
        spsa.update(probe, [1.0, 1.0], [1.0, 2.0])
    spsa.step(lambda t: 0.0)
    assert spsa.done
    with pytest.raises(RuntimeError, match="`iterations`=2"):
        spsa.propose()
    assert isinstance(probe, Probe) and probe.n_directions == 2 and len(probe.pairs()) == 2


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("c0", 0.0, r"`c0` must be in \(0, max_delta=0.5\], got 0.0\."),
        ("c0", float("nan"), "`c0` must be a finite number"),
        ("c_decay", 1.5, r"`c_decay` must be in \(0, 1\], got 1.5\."),
        ("c_decay", 0.0, r"`c_decay` must be in \(0, 1\]"),
        ("c_min", 0.02, r"`c_min` must be in \[0, c0=0.01\], got 0.02\."),
        ("lr", -0.001, r"`lr` must be > 0, got -0.001\."),
        ("n_directions", 0, "`n_directions` must be >= 1"),
        ("init_scale", 0.6, r"`init_scale` must be in \[0, max_delta=0.5\]"),
        ("max_delta", 0.7, r"`max_delta` must be in \(0, 0.5\]"),
        ("update_rule", "rmsprop", r"`update_rule` must be one of \['sgd', 'adam'\], got 'rmsprop'\."),
        ("adam_beta1", 1.0, r"`adam_beta1` must be in \[0, 1\)"),
        ("adam_eps", 0.0, "`adam_eps` must be a finite number > 0"),
    ],
)
def test_config_validation(field, value, match):
    with pytest.raises(ValueError, match=match):
        SPSAConfig(**{field: value})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"iterations": 0}, r"`iterations` must be >= 1, got 0\."),
        ({"iterations": 2.5}, "`iterations` must be an integer"),
        ({"iterations": 540}, r"fall to 9.84e-15 by iteration 539.*set `c_min` >= 1e-14"),
        ({"seed": -1}, r"`seed` must be an integer >= 0, got -1\."),
        ({"seed": True}, r"`seed` must be an integer >= 0, got True\."),
    ],
)
def test_run_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SPSA(SPSAConfig(), texture_hw=(2, 2), **kwargs)


def test_long_schedules_are_valid_with_a_floor_or_slower_decay():
    SPSAConfig().check_schedule(539)
    assert SPSAConfig().c_at(538) >= 1e-14
    SPSAConfig(c_min=1 / 255).check_schedule(5000)
    assert SPSAConfig(c_min=1 / 255).c_at(4999) == 1 / 255
    SPSAConfig(c_decay=1.0).check_schedule(5000)
    assert SPSAConfig(c_decay=1.0).c_at(4999) == 0.01


def test_constructor_validation():
    with pytest.raises(ValueError, match="`texture_hw` must be a pair"):
        SPSA(texture_hw=(0, 4))
    with pytest.raises(ValueError, match=r"`init_texture` must lie in \[0, 1\]"):
        SPSA(init_texture=np.full((4, 4, 3), 1.5, np.float32))
    with pytest.raises(ValueError, match=r"`init_texture` must have shape \(H, W, 3\)"):
        SPSA(init_texture=np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match="`config` must be an SPSAConfig"):
        SPSA(config={"lr": 0.1})
