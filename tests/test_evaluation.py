"""Tests for jamrl.evaluate: budgets, seeding, batch-size invariance, the statistics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from jamrl.attack import AttackSpec
from jamrl.evaluation import EvalResult, evaluate
from jamrl.victims import VictimError, as_victim, from_sb3

CORE_TIMINGS = ["never", "always", "random", "lin", "wma"]


def same(a: EvalResult, b: EvalResult) -> None:
    np.testing.assert_array_equal(a.returns, b.returns)
    np.testing.assert_array_equal(a.attacks, b.attacks)
    np.testing.assert_array_equal(a.lengths, b.lengths)


@pytest.fixture(scope="module")
def victim(linear_victim):
    return linear_victim(gym.spaces.Box(-1, 1, (4,), np.float32), n_actions=2, seed=5)


@pytest.fixture(scope="module")
def dqn(dqn_cartpole):
    return from_sb3(dqn_cartpole[0])


@pytest.fixture(scope="module")
def balancer():
    """A CartPole Q-victim that balances: Q = (0, 20 (angle + angular velocity))."""
    net = torch.nn.Linear(4, 2)
    with torch.no_grad():
        net.weight.copy_(torch.tensor([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 20.0, 20.0]]))
        net.bias.zero_()
    env = gym.make("CartPole-v1")
    return as_victim(net, observation_space=env.observation_space, action_space=env.action_space)


SHORT = {"max_episode_steps": 100}


# --- budgets --------------------------------------------------------------------------------


@settings(max_examples=30)
@given(
    timing=st.sampled_from(CORE_TIMINGS),
    noise=st.sampled_from(["zero", "uniform", "fgsm"]),
    budget=st.none() | st.integers(0, 12),
    min_len=st.integers(1, 30),
    spread=st.integers(0, 20),
    n_envs=st.integers(1, 3),
    seed=st.integers(0, 1000),
)
def test_evaluate_never_exceeds_the_budget(
    victim, fixed_length_env, timing, noise, budget, min_len, spread, n_envs, seed
):
    horizon = min_len + spread
    spec = AttackSpec(timing, noise, budget, {"beta": 0.1} if timing in ("lin", "wma") else {})
    r = evaluate(
        victim,
        lambda: fixed_length_env(min_len, horizon),
        spec,
        episodes=4,
        seed=seed,
        n_envs=n_envs,
        horizon=horizon,
    )
    assert r.episodes == 4
    assert np.all((r.lengths >= min_len) & (r.lengths <= horizon))
    assert np.all(r.attacks <= r.lengths)
    if budget is not None:
        assert np.all(r.attacks <= budget)
    if timing == "always":
        np.testing.assert_array_equal(r.attacks, np.minimum(r.lengths, budget or 10**9))
    if timing == "never":
        assert not r.attacks.any()
    if timing == "random":
        frames = 40 if budget is None else budget
        full = r.lengths == horizon
        np.testing.assert_array_equal(r.attacks[full], min(frames, horizon))


@pytest.mark.parametrize(("budget", "horizon"), [(None, 60), (None, 25), (10, 60), (0, 60)])
def test_random_jams_min_h_horizon_over_full_episodes(victim, fixed_length_env, budget, horizon):
    r = evaluate(
        victim,
        lambda: fixed_length_env(horizon, horizon),
        AttackSpec("random", "zero", budget),
        episodes=3,
        horizon=horizon,
    )
    frames = 40 if budget is None else budget
    np.testing.assert_array_equal(r.attacks, min(frames, horizon))
    assert r.attack_rate == pytest.approx(min(frames, horizon) / horizon)


# --- what the victim sees -------------------------------------------------------------------


def manual_rollout(victim, seed: int, jam: bool) -> float:
    """CartPole played greedily, the victim seeing zeros on every frame when ``jam``."""
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=seed)
    total, done = 0.0, False
    while not done:
        seen = np.zeros_like(obs) if jam else obs
        obs, reward, term, trunc, _ = env.step(int(victim.act(seen[None])[0]))
        total += float(reward)
        done = term or trunc
    return total


def test_clean_run_and_never_match_a_manual_rollout_seeded_seed_plus_i(dqn):
    clean = evaluate(dqn, "CartPole-v1", None, episodes=3, seed=11)
    expected = [manual_rollout(dqn, 11 + i, jam=False) for i in range(3)]
    np.testing.assert_array_equal(clean.returns, expected)
    np.testing.assert_array_equal(clean.lengths, expected)  # CartPole: +1 per step
    assert not clean.attacks.any() and clean.timing == "never"
    never = evaluate(dqn, "CartPole-v1", AttackSpec("never", "zero"), episodes=3, seed=11)
    same(clean, never)


def test_jammed_victim_acts_on_what_it_sees(dqn):
    r = evaluate(dqn, "CartPole-v1", AttackSpec("always", "zero"), episodes=3, seed=4)
    expected = [manual_rollout(dqn, 4 + i, jam=True) for i in range(3)]
    np.testing.assert_array_equal(r.returns, expected)
    np.testing.assert_array_equal(r.attacks, r.lengths)
    assert r.attack_rate == 1.0


# --- determinism ----------------------------------------------------------------------------


SPECS = [  # each one knocks the balancer over in some episodes and not in others
    AttackSpec("random", "uniform", budget=60, params=(("eps", 1.0),)),
    AttackSpec("random", "shuffle", budget=60),
    AttackSpec("wma", "zero", params=(("beta", 0.3),)),
    AttackSpec("lin", "uniform", params=(("beta", 0.3), ("eps", 1.0))),
    AttackSpec("lin", "fgsm", budget=60, params=(("beta", 0.05), ("eps", 0.3))),
]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.label)
def test_evaluate_is_deterministic_and_batch_size_invariant(balancer, spec):
    def run(**kw):
        return evaluate(balancer, "CartPole-v1", spec, episodes=5, seed=3, env_kwargs=SHORT, **kw)

    one = run()
    assert one.extra["horizon"] == 100
    same(one, run())
    three = run(n_envs=3)
    assert three.extra["n_envs"] == 3
    same(one, three)
    assert 0 < one.attacks.sum() < one.lengths.sum()  # the attack did something to compare
    assert len(set(one.lengths.tolist())) > 1 and len(set(one.attacks.tolist())) > 1


def test_the_sb3_victim_is_batch_size_invariant_too(dqn):
    spec = AttackSpec("always", "uniform", budget=4)
    one = evaluate(dqn, "CartPole-v1", spec, episodes=4, seed=1)
    same(one, evaluate(dqn, "CartPole-v1", spec, episodes=4, seed=1, n_envs=3))


def test_async_vector_mode_gives_the_same_episodes(balancer):
    spec = AttackSpec("random", "shuffle", budget=60)
    kw = {"episodes": 5, "seed": 3, "env_kwargs": SHORT}
    sync = evaluate(balancer, "CartPole-v1", spec, **kw)
    par = evaluate(balancer, "CartPole-v1", spec, n_envs=2, vector_mode="async", **kw)
    same(sync, par)


def test_different_seeds_differ(balancer):
    spec = AttackSpec("random", "shuffle", budget=60)
    a = evaluate(balancer, "CartPole-v1", spec, episodes=4, seed=0, env_kwargs=SHORT)
    b = evaluate(balancer, "CartPole-v1", spec, episodes=4, seed=100, env_kwargs=SHORT)
    assert not np.array_equal(a.returns, b.returns) or not np.array_equal(a.attacks, b.attacks)
    clean_a = evaluate(balancer, "CartPole-v1", None, episodes=4, seed=0, env_kwargs=SHORT)
    # The seed reaches the attack too, not only the environment: same episodes, other noise.
    assert not np.array_equal(a.returns, clean_a.returns)


# --- the result and its statistics ----------------------------------------------------------


def test_eval_result_statistics():
    r = EvalResult(
        np.array([1.0, 2.0, 3.0]),
        np.array([1, 0, 2]),
        np.array([10, 10, 10]),
        0.5,
        timing="lin",
        noise="fgsm",
        budget=4,
        seed=9,
        extra={"n_envs": 1},
    )
    assert r.episodes == 3 and r.steps == 30
    assert r.mean_return == 2.0
    assert r.std_return == pytest.approx(1.0)  # sample std, ddof = 1
    assert r.attack_rate == pytest.approx(0.1)
    d = r.to_dict()
    assert d["returns"] == [1.0, 2.0, 3.0] and d["attacks"] == [1, 0, 2]
    assert d["mean_attacks"] == 1.0 and d["lengths"] == [10, 10, 10]
    assert (d["timing"], d["noise"], d["budget"], d["seed"], d["n_envs"]) == (
        "lin",
        "fgsm",
        4,
        9,
        1,
    )
    for key in ("mean_return", "std_return", "attack_rate", "steps", "episodes", "seconds"):
        assert key in d
    single = EvalResult(np.array([5.0]), np.array([0]), np.array([7]), 0.1)
    assert single.std_return == 0.0


def test_evaluate_reports_its_settings(dqn):
    calls = []
    r = evaluate(
        dqn,
        "CartPole-v1",
        AttackSpec("random", "zero", budget=3),
        episodes=4,
        seed=2,
        n_envs=10,
        progress=lambda done, total: calls.append((done, total)),
    )
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert r.extra == {"n_envs": 4, "horizon": 500}  # no more envs than episodes
    assert (r.timing, r.noise, r.budget, r.seed) == ("random", "zero", 3, 2)
    assert r.seconds > 0
    assert r.attack_rate == pytest.approx(r.attacks.sum() / r.lengths.sum())


def test_evaluate_validates(dqn, victim, fixed_length_env):
    with pytest.raises(ValueError):
        evaluate(dqn, "CartPole-v1", episodes=0)
    with pytest.raises(ValueError):
        evaluate(dqn, "CartPole-v1", episodes=2, n_envs=0)
    with pytest.raises(VictimError):
        evaluate(dqn, "MountainCar-v0", episodes=1)
    with pytest.raises(VictimError):
        evaluate(dqn, "Acrobot-v1", AttackSpec("random", "zero"), episodes=1)
    with pytest.raises(ValueError, match="max_episode_steps"):  # no spec, no horizon
        evaluate(victim, lambda: fixed_length_env(5, 5), AttackSpec("random", "zero"), episodes=1)
    with pytest.raises(ValueError, match="horizon"):  # clean too: it might never end
        evaluate(victim, lambda: fixed_length_env(5, 5), None, episodes=1)
    r = evaluate(victim, lambda: fixed_length_env(5, 5), None, episodes=2, horizon=50)
    np.testing.assert_array_equal(r.lengths, [5, 5])


def test_continuous_victim_evaluates_with_random_and_zero(ppo_pendulum):
    from jamrl.victims import as_victim

    v = as_victim(ppo_pendulum[0])
    r = evaluate(
        v, "Pendulum-v1", AttackSpec("random", "zero", budget=7), episodes=2, seed=0, n_envs=2
    )
    np.testing.assert_array_equal(r.attacks, [7, 7])
    np.testing.assert_array_equal(r.lengths, [200, 200])
    with pytest.raises(VictimError):
        evaluate(v, "Pendulum-v1", AttackSpec("lin", "zero"), episodes=1)
    with pytest.raises(VictimError):
        evaluate(v, "Pendulum-v1", AttackSpec("random", "fgsm"), episodes=1)
