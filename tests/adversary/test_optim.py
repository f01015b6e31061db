"""Tests for jamrl.adversary.optim: PEPG converges, is seeded, keeps sigma in its bounds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jamrl.adversary.optim import PEPG, PEPGConfig, centred_ranks


def quadratic(target: np.ndarray):
    return lambda thetas: -((thetas - target) ** 2).sum(axis=1)


def run(opt: PEPG, f, generations: int) -> PEPG:
    for _ in range(generations):
        opt.tell(f(opt.ask()))
    return opt


@pytest.mark.parametrize("normalise", ["std", "rank"])
def test_pepg_maximises_a_toy_objective(normalise):
    target = np.random.default_rng(1).normal(0, 1, 10)
    config = PEPGConfig(population=16, normalise=normalise)
    opt = run(PEPG(10, config, seed=0), quadratic(target), 250)
    assert np.abs(opt.mu - target).max() < 0.05
    assert opt.generation == 250


def test_sigma_shrinks_near_the_optimum():
    opt = run(PEPG(3, PEPGConfig(population=8), seed=0), quadratic(np.ones(3)), 100)
    assert opt.sigma.max() < 0.1


def test_same_seed_same_search_other_seed_other_search():
    f = quadratic(np.array([1.0, -1.0, 2.0, 0.0]))
    a = run(PEPG(4, seed=5), f, 20)
    b = run(PEPG(4, seed=5), f, 20)
    c = run(PEPG(4, seed=6), f, 20)
    np.testing.assert_array_equal(a.mu, b.mu)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    assert not np.array_equal(a.mu, c.mu)


def test_samples_are_symmetric_about_mu():
    opt = PEPG(5, PEPGConfig(population=4), seed=0)
    thetas = opt.ask()
    assert thetas.shape == (8, 5)
    np.testing.assert_allclose((thetas[:4] + thetas[4:]) / 2, np.broadcast_to(opt.mu, (4, 5)))


def test_mu_step_is_eps_times_half_the_reward_difference():
    config = PEPGConfig(population=2, normalise="none", lr_mu=0.1, lr_sigma=0.0)
    opt = PEPG(3, config, seed=0)
    thetas = opt.ask()
    eps = thetas[:2] - opt.mu
    rewards = np.array([3.0, 1.0, -1.0, 2.0])  # r+ = (3, 1), r- = (-1, 2)
    opt.tell(rewards)
    expected = 0.1 * (eps[0] * (3 - -1) / 2 + eps[1] * (1 - 2) / 2) / 2
    np.testing.assert_allclose(opt.mu, expected)


def test_sigma_step_and_baseline_follow_sehnke():
    config = PEPGConfig(population=2, normalise="none", lr_mu=0.0, lr_sigma=0.01)
    opt = PEPG(2, config, seed=1)
    opt.baseline = 1.0
    eps = opt.ask()[:2] - opt.mu
    opt.tell(np.array([4.0, 0.0, 2.0, 0.0]))  # pair means (3, 0), baseline 1
    s = (eps**2 - 0.25) / 0.5
    np.testing.assert_allclose(opt.sigma, 0.5 + 0.01 * (s[0] * 2 + s[1] * -1) / 2)
    assert opt.baseline == pytest.approx(0.9 * 1.0 + 0.1 * 1.5)


@settings(max_examples=30)
@given(
    seed=st.integers(0, 2**16),
    scale=st.floats(1e-3, 1e4),
    lr_sigma=st.floats(0.0, 5.0),
    normalise=st.sampled_from(["std", "rank", "none"]),
)
def test_sigma_stays_in_bounds(seed, scale, lr_sigma, normalise):
    config = PEPGConfig(
        population=4, sigma_min=0.05, sigma_init=0.3, sigma_max=0.8, lr_sigma=lr_sigma,
        normalise=normalise,
    )  # fmt: skip
    opt = PEPG(6, config, seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(15):
        opt.ask()
        opt.tell(rng.normal(0, scale, 8))
        assert (opt.sigma >= 0.05).all() and (opt.sigma <= 0.8).all()
        assert np.isfinite(opt.mu).all()


def test_equal_rewards_teach_nothing():
    opt = PEPG(3, seed=0)
    mu, sigma = opt.mu.copy(), opt.sigma.copy()
    opt.ask()
    opt.tell(np.full(32, 7.0))
    np.testing.assert_array_equal(opt.mu, mu)
    np.testing.assert_array_equal(opt.sigma, sigma)


def test_reward_scale_does_not_matter_with_std_normalisation():
    f = quadratic(np.array([0.5, -0.5]))
    a = run(PEPG(2, seed=0), f, 10)
    b = run(PEPG(2, seed=0), lambda t: 1000.0 * f(t) + 3.0, 10)
    np.testing.assert_allclose(a.mu, b.mu)


def test_centred_ranks():
    np.testing.assert_allclose(centred_ranks(np.array([10.0, -1.0, 3.0])), [0.5, -0.5, 0.0])
    np.testing.assert_array_equal(centred_ranks(np.array([2.0])), [0.0])


def test_misuse_is_reported():
    opt = PEPG(2, PEPGConfig(population=2), seed=0)
    with pytest.raises(RuntimeError, match="ask"):
        opt.tell(np.zeros(4))
    opt.ask()
    with pytest.raises(ValueError, match="4 rewards"):
        opt.tell(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        opt.tell(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="dim"):
        PEPG(0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"population": 0}, "population"),
        ({"sigma_min": 0.0}, "sigma"),
        ({"sigma_init": 3.0}, "sigma"),
        ({"lr_mu": -1.0}, "learning"),
        ({"baseline_decay": 1.0}, "baseline"),
        ({"normalise": "z"}, "normalise"),
    ],
)
def test_config_is_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PEPGConfig(**kwargs)
