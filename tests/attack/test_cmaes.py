"""CMA-ES through the seam: it optimizes, its state is written explicitly (safetensors + JSON) and a
restored optimizer continues bit for bit, for the full and the diagonal covariance."""

import json

import numpy as np
import pytest

from lerobot_uao.attack.cmaes import MAX_FULL_DIM, CMAESConfig
from lerobot_uao.attack.optimizer import STATE_ARRAYS, STATE_JSON, Feedback, load_state, save_state
from lerobot_uao.attack.parameterization import ShParameterization, TexelsParameterization


def quadratic(target: float):
    return lambda texture: float(np.mean((texture - target) ** 2))


def run(opt, f, n):
    out = []
    for _ in range(n):
        query = opt.ask()
        info = opt.tell(query, Feedback([f(t) for t in query.textures]))
        out.append((np.array(query.textures), info))
    return out


def test_finds_a_colour():
    opt = CMAESConfig(population_size=6).build(TexelsParameterization((1, 1)), iterations=40, seed=0)
    f = quadratic(0.85)
    start = f(opt.texture)
    run(opt, f, 40)
    assert f(opt.texture) < 1e-3 * start
    np.testing.assert_allclose(opt.texture.reshape(3), 0.85, atol=0.02)


@pytest.mark.parametrize(
    ("config", "parameterization"),
    [
        (CMAESConfig(population_size=5), TexelsParameterization((1, 1))),
        (CMAESConfig(population_size=8, lr_adapt=True), TexelsParameterization((4, 4))),
        (CMAESConfig(), ShParameterization((16, 32), degree=2)),
        (CMAESConfig(diagonal=True, population_size=6), TexelsParameterization((32, 32))),
    ],
    ids=["colour", "4x4-lr_adapt", "sh2", "32x32-diagonal"],
)
def test_resume_from_disk_is_bit_identical(config, parameterization, tmp_path):
    f = quadratic(0.8)
    straight = config.build(parameterization, iterations=8, seed=3)
    expected = run(straight, f, 8)
    first = config.build(parameterization, iterations=8, seed=3)
    run(first, f, 3)
    save_state(first.state_dict(), tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([STATE_ARRAYS, STATE_JSON])  # no pickle
    json.loads((tmp_path / STATE_JSON).read_text())  # plain JSON
    resumed = config.build(parameterization, iterations=8, seed=3)
    resumed.load_state_dict(load_state(tmp_path))
    got = run(resumed, f, 5)
    for (tex_a, info_a), (tex_b, info_b) in zip(expected[3:], got, strict=True):
        np.testing.assert_array_equal(tex_a, tex_b)
        assert info_a == info_b
    np.testing.assert_array_equal(straight.texture, resumed.texture)
    assert straight.sigma == resumed.sigma and resumed.iteration == 8


def test_all_candidates_of_a_generation_share_the_seed_and_labels():
    opt = CMAESConfig(population_size=4).build(TexelsParameterization((2, 2)), iterations=2, seed=7)
    query = opt.ask()
    assert query.labels == ("candidate",) * 4 and query.n == 4 and query.iteration == 0
    assert np.all((query.textures >= 0) & (query.textures <= 1))
    with pytest.raises(ValueError, match=r"one loss per texture \(4\)"):
        opt.tell(query, Feedback([1.0, 2.0]))
    opt.tell(query, Feedback([1.0, 2.0, 3.0, 4.0]))
    with pytest.raises(ValueError, match="`query` is from iteration 0 but the optimizer is at iteration 1"):
        opt.tell(query, Feedback([1.0, 2.0, 3.0, 4.0]))


def test_bad_configs_and_states_are_refused():
    with pytest.raises(ValueError, match=r"`sigma0` must be a finite number > 0, got 0"):
        CMAESConfig(sigma0=0)
    with pytest.raises(ValueError, match=r"`population_size` must be an integer >= 2"):
        CMAESConfig(population_size=1)
    with pytest.raises(ValueError, match="`lr_adapt` needs the full covariance"):
        CMAESConfig(diagonal=True, lr_adapt=True)
    big = TexelsParameterization((32, 32))  # d = 3072 > MAX_FULL_DIM
    assert big.dim > MAX_FULL_DIM
    with pytest.raises(ValueError, match=r"set `--attack.optimizer.diagonal=true`"):
        CMAESConfig().build(big, iterations=1, seed=0)
    full = CMAESConfig().build(TexelsParameterization((1, 1)), iterations=1, seed=0)
    state = full.state_dict()
    with pytest.raises(ValueError, match="resume with the same `diagonal` setting"):
        CMAESConfig(diagonal=True).build(
            TexelsParameterization((1, 1)), iterations=1, seed=0
        ).load_state_dict(state)
    with pytest.raises(ValueError, match="over 3 dimensions, this parameterization has 12"):
        CMAESConfig().build(TexelsParameterization((2, 2)), iterations=1, seed=0).load_state_dict(state)
    with pytest.raises(ValueError, match="`format`='other'"):
        full.load_state_dict({**state, "format": "other"})
