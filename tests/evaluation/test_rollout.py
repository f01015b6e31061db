"""Tests for jamrl.evaluate: budgets, seeding, batch-size invariance, the statistics."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.wrappers import RecordEpisodeStatistics
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_util import make_vec_env

from jamrl.attack import AttackSpec
from jamrl.envs import register_scenarios
from jamrl.errors import VictimError
from jamrl.evaluation import EvalResult, evaluate
from jamrl.victims.adapt import as_victim
from jamrl.victims.sb3 import from_sb3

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
    space = env.observation_space
    return as_victim(net, kind="q", observation_space=space, action_space=env.action_space)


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
    from jamrl.victims.adapt import as_victim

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


# --- finite or an error, a step cap, memory by episodes played ------------------------------


class Broken(gym.Env):
    """Box(4,) and 2 actions; at step ``at`` of an episode it does ``mode``; never ends alone.

    ``mode``: ``nan-obs``, ``inf-obs``, ``nan-reward``, ``raise`` (ZeroDivisionError) or
    ``ok``. The observation is 0.1 everywhere, the reward 1 a step.
    """

    def __init__(self, mode: str = "ok", at: int = 3) -> None:
        self.mode, self.at = mode, at
        self.observation_space = gym.spaces.Box(-1, 1, (4,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(4, np.float32), {}

    def step(self, action):
        self.t += 1
        obs, reward = np.full(4, 0.1, np.float32), 1.0
        if self.t == self.at:
            if self.mode == "raise":
                raise ZeroDivisionError("the physics divided by zero")
            if self.mode.endswith("-obs"):
                obs[2] = np.nan if self.mode == "nan-obs" else np.inf
            if self.mode == "nan-reward":
                reward = float("nan")
        return obs, reward, False, False, {}


@pytest.mark.filterwarnings("ignore:invalid value encountered in dot")
@pytest.mark.parametrize(
    ("mode", "what"),
    [("nan-obs", "observation: nan"), ("inf-obs", "observation: inf"), ("nan-reward", "reward")],
)
@pytest.mark.parametrize("n_envs", [1, 3])
def test_a_non_finite_value_stops_the_run_naming_env_seed_and_step(victim, mode, what, n_envs):
    from jamrl.errors import NonFiniteError

    with pytest.raises(NonFiniteError) as info:
        evaluate(victim, lambda: Broken(mode), episodes=4, seed=7, n_envs=n_envs, horizon=10)
    message = str(info.value)
    assert f"non-finite {what}" in message and "Broken" in message
    assert "episode seed 7, step 3" in message


def test_an_attacked_run_checks_too(victim):
    from jamrl.errors import NonFiniteError

    spec = AttackSpec("random", "zero", budget=2)
    with pytest.raises(NonFiniteError, match="episode seed 0, step 3"):
        evaluate(victim, lambda: Broken("nan-obs"), spec, episodes=1, horizon=10)


def test_a_victim_with_nan_outputs_is_an_error_not_action_0(victim):
    from jamrl.errors import NonFiniteError
    from jamrl.victims.torch_modules import TorchVictim

    net = torch.nn.Linear(4, 2)
    with torch.no_grad():
        net.weight.fill_(float("nan"))
    nan = TorchVictim(net, "q", victim.observation_space, victim.action_space)
    for spec in (None, AttackSpec("lin", "zero")):
        with pytest.raises(NonFiniteError, match=r"Q-values from the victim.*seed 0, step 1"):
            evaluate(nan, lambda: Broken(), spec, episodes=1, horizon=10)


@pytest.mark.parametrize("n_envs", [1, 2])
def test_an_env_that_raises_is_a_rollout_error_with_its_type_seed_and_step(victim, n_envs):
    from jamrl.errors import RolloutError

    with pytest.raises(RolloutError) as info:
        evaluate(victim, lambda: Broken("raise"), episodes=2, seed=5, n_envs=n_envs, horizon=10)
    message = str(info.value)
    assert "the environment raised ZeroDivisionError: the physics divided by zero" in message
    assert "episode seed 5, step 3" in message
    assert isinstance(info.value.__cause__, ZeroDivisionError)


def test_a_victim_that_raises_is_a_rollout_error(victim):
    from jamrl.errors import RolloutError

    class Failing:
        kind = "q"
        observation_space, action_space = victim.observation_space, victim.action_space

        def act(self, obs):
            raise RuntimeError("CUDA went away")

        def preferences(self, obs):
            raise RuntimeError("CUDA went away")

        def torch_preferences(self, obs):
            raise RuntimeError("CUDA went away")

    with pytest.raises(RolloutError, match=r"the victim raised RuntimeError: CUDA went away"):
        evaluate(Failing(), lambda: Broken(), episodes=1, horizon=10)


@pytest.mark.parametrize("spec", [None, AttackSpec("random", "zero", budget=2)])
@pytest.mark.parametrize("n_envs", [1, 3])
def test_an_env_that_never_ends_stops_at_the_horizon(victim, spec, n_envs):
    r = evaluate(victim, lambda: Broken(), spec, episodes=4, n_envs=n_envs, horizon=7)
    np.testing.assert_array_equal(r.lengths, [7, 7, 7, 7])
    np.testing.assert_array_equal(r.returns, [7.0] * 4)
    assert r.extra["horizon"] == 7


def test_a_horizon_given_wins_over_the_spec_and_the_spec_still_ends_longer_ones(balancer):
    limit = {"max_episode_steps": 9}
    r = evaluate(balancer, "CartPole-v1", episodes=2, horizon=3, env_kwargs=limit)
    assert r.lengths.max() == 3 and r.extra["horizon"] is None  # clean: nothing plans over T
    attacked = evaluate(
        balancer, "CartPole-v1", AttackSpec("random", "zero", budget=2), episodes=2,
        horizon=3, env_kwargs=limit,
    )  # fmt: skip
    assert attacked.extra["horizon"] == 3 and attacked.lengths.max() == 3
    longer = evaluate(balancer, "CartPole-v1", episodes=2, horizon=50, env_kwargs=limit)
    assert longer.lengths.max() == 9


def test_a_spec_limit_counted_in_frames_is_warned_about():
    from gymnasium.wrappers import MaxAndSkipObservation

    from jamrl.envs.horizon import StepUnitWarning

    def make():
        return MaxAndSkipObservation(gym.make("CartPole-v1"), skip=4)

    net = torch.nn.Linear(4, 2)
    with pytest.warns(StepUnitWarning, match="125 agent steps"):
        env = make()
        victim = as_victim(
            net, kind="q", observation_space=env.observation_space, action_space=env.action_space
        )
        evaluate(victim, make, episodes=1)


def test_memory_grows_with_the_episodes_played_not_the_seeds_asked(victim):
    """10^15 seeds: preallocating anything per seed would fail at once."""
    from jamrl.evaluation import make_batch, run_episodes

    class Enough(Exception):
        pass

    def stop(done: int, total: int) -> None:
        assert total == 10**15
        if done == 3:
            raise Enough

    batch = make_batch(lambda: Broken(), 2)
    with pytest.raises(Enough):
        run_episodes(victim, batch, None, range(10**15), stop, max_steps=4)
    batch.close()


def test_an_infinite_observation_is_reported_once_without_a_numpy_warning(tmp_path):
    """Outside pytest's warning capture: stderr holds the error and nothing else."""
    import subprocess
    import sys

    script = tmp_path / "inf.py"
    script.write_text(
        "import gymnasium as gym, numpy as np, torch\n"
        "from jamrl.evaluation import evaluate\n"
        "from jamrl.victims import TorchVictim\n"
        "class Inf(gym.Env):\n"
        "    observation_space = gym.spaces.Box(-1, 1, (4,), np.float32)\n"
        "    action_space = gym.spaces.Discrete(2)\n"
        "    def reset(self, *, seed=None, options=None):\n"
        "        return np.zeros(4, np.float32), {}\n"
        "    def step(self, action):\n"
        "        return np.array([np.inf, -np.inf, 0, 0], np.float32), 1.0, False, False, {}\n"
        "v = TorchVictim(torch.nn.Linear(4, 2), 'q', Inf.observation_space, Inf.action_space)\n"
        "try:\n"
        "    evaluate(v, Inf, episodes=1, horizon=5)\n"
        "except ValueError as exc:\n"
        "    print(type(exc).__name__, exc)\n"
    )
    args = [sys.executable, str(script)]
    done = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert done.stdout.startswith("NonFiniteError non-finite observation: -inf, inf"), done
    assert done.stderr == ""


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"episodes": 10**9}, "episodes must be in"),
        ({"seed": -1}, "seed must be in"),
        ({"seed": 2**63}, "seed must be in"),
        ({"seed": 2**63 - 2, "episodes": 3}, "passes the largest seed"),
        ({"n_envs": 10**6}, "n_envs must be in"),
        ({"episodes": 2.5}, "episodes must be a whole number"),
        ({"horizon": 0}, "horizon must be >= 1"),
        ({"horizon": 2.5}, "horizon must be a whole number"),
    ],
)
def test_counts_and_seeds_that_cannot_be_run_are_refused_before_any_work(victim, kwargs, message):
    made = []

    def make():
        made.append(1)
        return Broken()

    with pytest.raises(ValueError, match=message):
        evaluate(victim, make, **{"episodes": 1, "horizon": 5, **kwargs})
    assert made == []


# --- the env as the caller has it (jamrl.envs.source) ---------------------------------------


def _factory(env_id: str) -> Callable[[], gym.Env]:
    return lambda: gym.make(env_id)


FORMS: dict[str, Callable[[str], object]] = {
    "factory": _factory,
    "env": gym.make,
    "wrapped env": lambda env_id: RecordEpisodeStatistics(gym.make(env_id)),
    "SyncVectorEnv": lambda env_id: gym.vector.SyncVectorEnv([_factory(env_id)] * 3),
    "make_vec": lambda env_id: gym.make_vec(env_id, 2, vectorization_mode="sync"),
    "make_vec_env": lambda env_id: make_vec_env(env_id, 3),
}
"""Every form of an env id that ``evaluate`` takes besides the id, made from the id."""


@pytest.fixture(scope="module")
def banana_dqn():
    from jamrl.victims.load import load_victim

    return load_victim("zoo:banana-dqn")


def _case(env_id, balancer, banana_dqn):
    """The victim, an attack that does something to it, and a horizon that keeps it short."""
    if env_id == "CartPole-v1":
        return balancer, AttackSpec("random", "shuffle", budget=60), 100
    return banana_dqn, AttackSpec("lin", "uniform", params=(("beta", 0.05), ("eps", 1.0))), 120


@pytest.mark.parametrize("form", list(FORMS))
@pytest.mark.parametrize("env_id", ["CartPole-v1", "jamrl/Banana-v0"])
def test_every_form_of_the_env_gives_the_episodes_of_its_id(env_id, form, balancer, banana_dqn):
    victim, spec, horizon = _case(env_id, balancer, banana_dqn)
    kw = {"episodes": 5, "seed": 3, "horizon": horizon}
    by_id = evaluate(victim, env_id, spec, **kw)
    register_scenarios()  # for gym.make
    env = FORMS[form](env_id)
    r = evaluate(victim, env, spec, **kw)
    same(by_id, r)
    assert 0 < by_id.attacks.sum() < by_id.lengths.sum()  # the attack did something to compare
    assert len(set(by_id.returns.tolist())) > 1 or len(set(by_id.attacks.tolist())) > 1
    rows = getattr(env, "num_envs", 1)
    units = {"eps_units": "observation"} if spec.noise_name == "uniform" else {}
    assert r.extra == {"n_envs": rows, "horizon": horizon} | units
    if form != "factory":  # the caller's: left open, and reset with each episode's seed again
        same(by_id, evaluate(victim, env, spec, **kw))
    assert evaluate(victim, env, spec, **{**kw, "episodes": 1}).extra["n_envs"] == 1


def test_an_env_with_the_victims_processing_is_split_as_a_factory_is(balancer):
    from gymnasium.wrappers import FrameStackObservation

    env = FrameStackObservation(gym.make("CartPole-v1"), 3)
    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(12, 2))
    v = as_victim(
        net, kind="q", observation_space=env.observation_space, action_space=env.action_space
    )
    spec = AttackSpec("random", "uniform", budget=20, params=(("eps", 1.0),))
    kw = {"episodes": 4, "seed": 1, "horizon": 100}
    factory = evaluate(v, lambda: FrameStackObservation(gym.make("CartPole-v1"), 3), spec, **kw)
    same(factory, evaluate(v, env, spec, **kw))
    assert factory.extra["attack_at"] == "sensor"


def test_an_sb3_vec_frame_stack_is_the_victims_processing_and_jams_land_on_the_sensor():
    from stable_baselines3.common.vec_env import VecFrameStack

    from jamrl.victims import FrameStack, ProcessedVictim, Processing

    venv = VecFrameStack(make_vec_env("CartPole-v1", 2), 3)
    torch.manual_seed(0)
    net = torch.nn.Linear(12, 2)
    space, actions = venv.observation_space, venv.action_space
    inner = as_victim(net, kind="q", observation_space=space, action_space=actions)
    sensor = gym.make("CartPole-v1").observation_space
    stacked = ProcessedVictim(inner, Processing([FrameStack(3, axis=-1)], sensor))
    spec = AttackSpec("random", "uniform", budget=8, params=(("eps", 1.0),))
    kw = {"episodes": 4, "seed": 2, "horizon": 100}
    r = evaluate(inner, venv, spec, **kw)
    same(evaluate(stacked, "CartPole-v1", spec, **kw), r)
    assert r.extra["attack_at"] == "sensor" and r.extra["n_envs"] == 2
    clean = evaluate(inner, venv, None, **kw)
    assert not np.array_equal(clean.returns, r.returns)


def test_what_an_env_passed_cannot_do_is_refused_before_any_episode(balancer):
    from jamrl.errors import JamrlError

    env = gym.make("CartPole-v1")
    with pytest.raises(JamrlError, match="plays one episode at a time"):
        evaluate(balancer, env, episodes=2, n_envs=2)
    with pytest.raises(JamrlError, match=r"env_kwargs are gym\.make.s"):
        evaluate(balancer, env, episodes=2, env_kwargs=SHORT)
    with pytest.raises(JamrlError, match="conflicts with the vector env passed, which holds 3"):
        evaluate(balancer, make_vec_env("CartPole-v1", 3), episodes=2, n_envs=2)
    venv = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)
    with pytest.raises(JamrlError, match="vector_mode='async' takes an env id or a factory"):
        evaluate(balancer, venv, episodes=2, vector_mode="async")
    with pytest.raises(JamrlError, match="vector_mode must be 'sync' or 'async'"):
        evaluate(balancer, "CartPole-v1", episodes=2, vector_mode="threads")  # type: ignore[arg-type]
    with pytest.raises(JamrlError, match="steps its envs as one array"):
        evaluate(balancer, gym.make_vec("CartPole-v1", 2), episodes=2)


# --- eps's units in the result --------------------------------------------------------------


def test_a_sized_noise_records_the_units_of_its_eps(balancer, linear_victim):
    spec = AttackSpec("random", "fgsm", budget=3, eps=0.1)
    r = evaluate(balancer, "CartPole-v1", spec, episodes=1, horizon=10)
    assert r.extra["eps_units"] == "observation" and r.to_dict()["eps_units"] == "observation"
    zero = evaluate(balancer, "CartPole-v1", AttackSpec("random", "zero", budget=3), episodes=1)
    assert "eps_units" not in zero.extra  # no size, no units

    class Frames(gym.Env):
        observation_space = gym.spaces.Box(0, 255, (16, 16), np.uint8)
        action_space = gym.spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, False, {}

    pixels = linear_victim(Frames.observation_space, n_actions=2, scale=1 / 255)
    r = evaluate(pixels, Frames, AttackSpec("always", "uniform", eps=0.1), episodes=1, horizon=3)
    assert r.extra["eps_units"] == "pixel"


# --- episodes are whole games: a life lost is not an episode --------------------------------


class Lives(gym.Env):
    """A game of 3 lives, each 2-6 steps long (drawn at reset): reward 1 per step, the step's
    life in ``info``; ``ale.lives()`` as ALE's, for SB3's ``EpisodicLifeEnv``."""

    observation_space = gym.spaces.Box(0, 10, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self) -> None:
        self.ale = self  # EpisodicLifeEnv reads env.unwrapped.ale.lives()
        self.left: list[int] = []

    def lives(self) -> int:
        return len(self.left)

    def _obs(self) -> np.ndarray:
        return np.array([len(self.left), self.left[0] if self.left else 0], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.left = [int(n) for n in self.np_random.integers(2, 7, 3)]
        return self._obs(), {}

    def step(self, action):
        self.left[0] -= 1
        if self.left[0] == 0:
            self.left.pop(0)
        return self._obs(), 1.0, not self.left, False, {}


def _games(seeds, horizon=100) -> list[int]:
    """Each seed's whole game in agent steps, capped at ``horizon``: its lives' steps less
    the no-op step EpisodicLifeEnv's reset plays after each life lost but the last."""
    out = []
    for s in seeds:
        env = Lives()
        env.reset(seed=s)
        out.append(min(sum(env.left) - (len(env.left) - 1), horizon))
    return out


@pytest.mark.parametrize("spec", [None, AttackSpec("always", "zero", budget=4)])
@pytest.mark.parametrize("horizon", [100, 9])
def test_an_episodic_life_env_plays_whole_games_whatever_n_envs(spec, horizon, linear_victim):
    from stable_baselines3.common.atari_wrappers import EpisodicLifeEnv

    victim = linear_victim(Lives.observation_space, n_actions=2, seed=1)
    kw = {"episodes": 5, "seed": 3, "horizon": horizon}
    runs = [
        evaluate(victim, lambda: EpisodicLifeEnv(Lives()), spec, n_envs=n, **kw) for n in (1, 3)
    ]
    same(*runs)
    want = _games(range(3, 8), horizon)  # each seed's own game, to its end or the horizon
    assert runs[0].lengths.tolist() == want and runs[0].returns.tolist() == want
    assert any(w > 6 for w in want)  # games of several lives, or the test shows nothing
    if spec is not None:
        assert runs[0].attacks.tolist() == [min(4, w) for w in want]  # the budget is per game


def test_an_episodic_life_env_in_subprocesses_plays_whole_games_too(linear_victim):
    from stable_baselines3.common.atari_wrappers import EpisodicLifeEnv

    victim = linear_victim(Lives.observation_space, n_actions=2, seed=1)
    kw = {"episodes": 4, "seed": 3, "horizon": 9}
    r = evaluate(victim, lambda: EpisodicLifeEnv(Lives()), n_envs=2, vector_mode="async", **kw)
    assert r.lengths.tolist() == _games(range(3, 7), 9)


def test_a_cleanrl_atari_env_counts_whole_games_whatever_n_envs():
    """CleanRL's Atari thunk (EpisodicLifeEnv and all) with the victim's FrameStack split off:
    at n_envs 1 an "episode" used to be one life, the next seed's reset a no-op step."""
    ale_py = pytest.importorskip("ale_py")
    from stable_baselines3.common.atari_wrappers import (
        ClipRewardEnv,
        EpisodicLifeEnv,
        FireResetEnv,
        MaxAndSkipEnv,
        NoopResetEnv,
    )

    gym.register_envs(ale_py)

    def thunk() -> gym.Env:  # cleanrl/ppo_atari.py's make_env, gymnasium 1.x spelling
        env = gym.make("BreakoutNoFrameskip-v4")
        env = RecordEpisodeStatistics(env)
        env = NoopResetEnv(env, noop_max=30)
        env = MaxAndSkipEnv(env, skip=4)
        env = EpisodicLifeEnv(env)
        env = FireResetEnv(env)
        env = ClipRewardEnv(env)
        env = gym.wrappers.ResizeObservation(env, (84, 84))
        env = gym.wrappers.GrayscaleObservation(env)
        return gym.wrappers.FrameStackObservation(env, 4)

    class PixelSum:
        """Acts on its stack's pixel sum: exact integers, so a batch never changes an action."""

        kind = "policy"
        observation_space = gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
        action_space = gym.spaces.Discrete(4)

        def act(self, obs):
            return (obs.reshape(len(obs), -1).astype(np.int64).sum(1) // 3) % 4

        def preferences(self, obs):
            return np.log(np.eye(4)[self.act(obs)] * 0.9 + 0.025)

        def torch_preferences(self, obs):
            raise NotImplementedError

    spec = AttackSpec("random", "zero", budget=10)
    kw = {"episodes": 3, "seed": 0, "horizon": 150}
    runs = [evaluate(PixelSum(), thunk, a, n_envs=n, **kw) for a in (None, spec) for n in (1, 3)]
    same(runs[0], runs[1])
    same(runs[2], runs[3])
    assert runs[0].lengths.min() > 60  # whole games (or the horizon), not one life (~25 steps)


def test_an_attack_on_an_env_that_observes_no_box_is_one_error_saying_what_to_do():
    import warnings

    from stable_baselines3 import DQN

    from jamrl.errors import JamrlError

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = DQN("MlpPolicy", "FrozenLake-v1", device="cpu")
    assert evaluate(model, "FrozenLake-v1", episodes=1).episodes == 1  # clean: nothing to jam
    with pytest.raises(JamrlError, match=r"observes Discrete\(16\) \(a category\): jamrl jams Box"):
        evaluate(model, "FrozenLake-v1", AttackSpec("random", "zero", budget=2), episodes=1)
