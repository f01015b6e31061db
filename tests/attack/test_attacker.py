"""jamrl.attack.attacker: the batched core; budgets, rows, per-row noise streams, processing."""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from jamrl.attack import Attacker, AttackSpec, TimedAttack, build_attacker
from jamrl.errors import JamrlError, VictimError
from jamrl.evaluation import evaluate
from jamrl.noise import FGSMNoise, UniformNoise, ZeroNoise, make_noise
from jamrl.timing import Always, RandomJamming, lin_potential, make_timing
from jamrl.timing.base import Timing
from jamrl.victims.adapt import as_victim
from jamrl.victims.processed import ProcessedVictim
from jamrl.victims.processing import FrameStack, Processing, Transpose
from jamrl.victims.torch_modules import TorchVictim

BOX = gym.spaces.Box(-1, 1, (4,), np.float32)
CORE_TIMINGS = ["never", "always", "random", "lin", "wma"]


class _BoxEnv(gym.Env):
    """Spaces only, no spec: for building attackers."""

    observation_space = BOX
    action_space = gym.spaces.Discrete(2)


def _box_env() -> gym.Env:
    return _BoxEnv()


@pytest.fixture(scope="module")
def victim(linear_victim):
    return linear_victim(BOX, n_actions=2, seed=2)


def drive(attacker: Attacker, lengths: list[list[int]], seed: int) -> list[list[int]]:
    """Run episodes of the given lengths on each row; return attacked frames per episode.

    Rows step together while they have episodes left, so ``rows`` is a shrinking subset.
    """
    rng = np.random.default_rng(seed)
    n = len(lengths)
    done: list[list[int]] = [[] for _ in range(n)]
    ep, step, count = [0] * n, np.zeros(n, int), np.zeros(n, int)
    for row in range(n):
        attacker.reset(row, seed=seed * 100 + row)
    while True:
        rows = np.array([r for r in range(n) if ep[r] < len(lengths[r])], int)
        if len(rows) == 0:
            return done
        obs = rng.uniform(-1, 1, (len(rows), 4)).astype(np.float32)
        d = attacker(obs, rows, step[rows])
        assert d.attacked.shape == (len(rows),) and d.potential.shape == (len(rows),)
        count[rows] += d.attacked
        np.testing.assert_array_equal(attacker.counts[rows], count[rows])
        if attacker.budget is not None:
            assert (attacker.counts <= attacker.budget).all()
        step[rows] += 1
        for r in rows:
            if step[r] == lengths[r][ep[r]]:
                done[r].append(int(count[r]))
                ep[r] += 1
                step[r], count[r] = 0, 0
                attacker.reset(r, seed=seed * 100 + r + 10 * ep[r])


@settings(max_examples=40)
@given(
    timing=st.sampled_from(CORE_TIMINGS),
    budget=st.none() | st.integers(0, 15),
    lengths=st.lists(st.lists(st.integers(1, 40), min_size=1, max_size=3), min_size=1, max_size=3),
    seed=st.integers(0, 1000),
)
def test_attacker_never_exceeds_the_budget(victim, timing, budget, lengths, seed):
    horizon = 40
    t = make_timing(timing, **({"beta": 0.1} if timing in ("lin", "wma") else {}))
    attacker = Attacker(victim, t, ZeroNoise(), BOX, horizon, budget, n_envs=len(lengths))
    per_episode = drive(attacker, lengths, seed)
    for row_lengths, row_attacks in zip(lengths, per_episode, strict=True):
        for length, attacks in zip(row_lengths, row_attacks, strict=True):
            assert attacks <= length
            if budget is not None:
                assert attacks <= budget
            if timing == "always":
                assert attacks == (length if budget is None else min(budget, length))
            if timing == "never":
                assert attacks == 0
            if timing == "random" and length == horizon:  # a full-length episode
                frames = 40 if budget is None else budget
                assert attacks == min(frames, horizon)


@pytest.mark.parametrize(("frames", "horizon"), [(40, 100), (40, 25), (7, 30), (0, 10)])
def test_random_through_the_attacker_jams_min_h_horizon(victim, frames, horizon):
    a = build_attacker(victim, _box_env(), "random", "zero", budget=frames, horizon=horizon)
    assert drive(a, [[horizon] * 3], seed=1) == [[min(frames, horizon)] * 3]
    # Without a budget, random still jams H = 40.
    a = Attacker(victim, RandomJamming(), ZeroNoise(), BOX, horizon, None)
    assert drive(a, [[horizon]], seed=2) == [[min(40, horizon)]]


def test_budget_caps_random_below_its_own_h(victim):
    a = Attacker(victim, RandomJamming(budget=30), ZeroNoise(), BOX, 50, budget=5)
    assert drive(a, [[50, 50]], seed=0) == [[5, 5]]


def test_always_attacks_the_first_budget_frames(victim):
    a = Attacker(victim, Always(), ZeroNoise(), BOX, horizon=20, budget=3)
    a.reset(0, seed=0)
    obs = np.ones((1, 4), np.float32)
    attacked = [bool(a(obs, np.zeros(1, int), np.array([s])).attacked[0]) for s in range(6)]
    assert attacked == [True, True, True, False, False, False]
    a.reset(0, seed=1)  # a new episode: the budget is back
    assert a(obs, np.zeros(1, int), np.array([0])).attacked[0]
    assert a.counts[0] == 1


def test_attacker_replaces_only_attacked_rows(victim):
    obs = np.random.default_rng(0).uniform(-1, 1, (3, 4)).astype(np.float32)
    clean = obs.copy()
    c = lin_potential(victim.preferences(clean), "q")
    beta = float(np.median(c))  # exactly one row (the largest c) is attacked
    a = Attacker(victim, make_timing("lin", beta=beta), ZeroNoise(), BOX, horizon=10, n_envs=3)
    for row in range(3):
        a.reset(row, seed=row)
    d = a(obs, np.arange(3), np.zeros(3, int))
    np.testing.assert_array_equal(obs, clean)  # the input is not modified
    np.testing.assert_allclose(d.potential, c, rtol=1e-6)
    np.testing.assert_array_equal(d.attacked, c == c.max())
    for i in range(3):
        expected = np.zeros(4) if d.attacked[i] else clean[i]
        np.testing.assert_array_equal(d.obs[i], expected)
    np.testing.assert_allclose(d.prefs, victim.preferences(clean))
    np.testing.assert_array_equal(a.counts, d.attacked.astype(int))


def test_noise_streams_are_per_row_so_batching_changes_nothing(victim):
    noise = UniformNoise(eps=0.5)
    obs = np.zeros((3, 4), np.float32)
    batched = Attacker(victim, Always(), noise, BOX, horizon=10, n_envs=3)
    for row in range(3):
        batched.reset(row, seed=20 + row)
    together = [batched(obs, np.arange(3), np.full(3, s)).obs for s in range(4)]
    for row in range(3):
        alone = Attacker(victim, Always(), noise, BOX, horizon=10, n_envs=1)
        alone.reset(0, seed=20 + row)
        for s in range(4):
            out = alone(obs[:1], np.zeros(1, int), np.array([s])).obs
            np.testing.assert_array_equal(out[0], together[s][row])
    assert not np.array_equal(together[0][0], together[0][1])  # rows draw different noise


def test_attacker_validates(victim, ppo_pendulum):
    with pytest.raises(VictimError):
        Attacker(victim, Always(), ZeroNoise(), gym.spaces.Discrete(3), horizon=10)
    with pytest.raises(ValueError):
        Attacker(victim, Always(), ZeroNoise(), BOX, horizon=10, budget=-1)
    continuous = as_victim(ppo_pendulum[0])
    space = continuous.observation_space
    for timing in ("lin", "wma"):
        with pytest.raises(VictimError):
            Attacker(continuous, make_timing(timing), ZeroNoise(), space, horizon=10)
    with pytest.raises(VictimError):
        Attacker(continuous, Always(), make_noise("fgsm"), space, horizon=10)
    for timing in ("random", "always", "never"):  # these need no preferences
        for noise in ("zero", "gaussian", "uniform"):
            a = Attacker(continuous, make_timing(timing), make_noise(noise), space, horizon=10)
            a.reset(0, seed=0)
            d = a(np.zeros((1, 3), np.float32), np.zeros(1, int), np.zeros(1, int))
            assert d.prefs is None and space.contains(d.obs[0])


# --- TimedAttack ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cartpole_victim(cartpole_linear_victim):
    return cartpole_linear_victim


# --- strict parameters ------------------------------------------------------------------------


def test_a_custom_victim_with_nan_preferences_is_an_error_under_attack() -> None:
    from jamrl.errors import NonFiniteError

    env = gym.make("CartPole-v1")

    class NaNVictim:
        kind = "q"
        observation_space, action_space = env.observation_space, env.action_space

        def preferences(self, obs):
            return np.full((len(obs), 2), np.nan)

        def act(self, obs):
            return np.zeros(len(obs), int)

        def torch_preferences(self, obs):
            raise NotImplementedError

    attacker = build_attacker(NaNVictim(), env, "lin", "zero")
    with pytest.raises(NonFiniteError, match="non-finite preferences"):
        attacker.act(np.zeros((1, 4), np.float32), np.zeros(1, int), np.zeros(1, int))


# --- sensor-level attacks on a victim with its own processing ------------------------------


class _Counter(gym.Env):
    """Reading ``t + 1`` everywhere at step t (so a zeroed reading stands out); reward = action."""

    observation_space = gym.spaces.Box(0, 1000, (3,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.full(3, 1.0, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(3, self.t + 1.0, np.float32), float(action), False, False, {}


def _stacked_counter(padding: str = "zero") -> gym.Env:
    env = gym.wrappers.TimeLimit(_Counter(), 12)
    return gym.wrappers.FrameStackObservation(env, 4, padding_type=padding)


class _OnlyAt(Timing):
    """Jam at episode step ``at`` only."""

    name: ClassVar[str] = "only-at"

    def __init__(self, at: int = 5) -> None:
        self.at = at

    def decide(self, rows, steps, prefs, view=None):
        hit = np.asarray(steps) == self.at
        return hit, hit.astype(float)


class _Recorder:
    """A victim that records every observation it is asked to act on (and acts 0)."""

    kind = "q"
    observation_space = gym.spaces.Box(0, 1000, (4, 3), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def act(self, obs):
        self.seen.extend(np.array(o) for o in obs)
        return np.zeros(len(obs), int)

    def preferences(self, obs):
        return np.zeros((len(obs), 2))

    def torch_preferences(self, obs):
        return torch.zeros(len(obs), 2)


def test_a_jammed_sensor_frame_persists_in_the_stack_for_three_more_steps() -> None:
    rec = _Recorder()
    r = evaluate(rec, _stacked_counter, AttackSpec(_OnlyAt(5), "zero"), episodes=1, horizon=12)
    assert r.attacks.tolist() == [1] and r.extra["attack_at"] == "sensor"
    seen = rec.seen
    assert len(seen) == 12
    for k in range(4):  # the jammed reading of step 5 slides from the newest slot to the oldest
        clean = np.array([5 + k - 3 + j + 1 for j in range(4)], float)
        want = np.where(np.arange(4) == 3 - k, 0.0, clean)
        np.testing.assert_array_equal(seen[5 + k][:, 0], want)
        assert (seen[5 + k] == seen[5 + k][:, :1]).all()  # no noise leaks across the reading
    np.testing.assert_array_equal(seen[9][:, 0], [7, 8, 9, 10])  # gone at t + 4
    np.testing.assert_array_equal(seen[4][:, 0], [2, 3, 4, 5])  # clean before


def test_an_observation_level_jam_does_not_persist() -> None:
    rec = _Recorder()
    r = evaluate(
        rec,
        _stacked_counter,
        AttackSpec(_OnlyAt(5), "zero"),
        episodes=1,
        attack_at="observation",
        horizon=12,
    )
    assert r.attacks.tolist() == [1] and r.extra["attack_at"] == "observation"
    assert not rec.seen[5].any()  # the whole stack jammed for one step
    np.testing.assert_array_equal(rec.seen[6][:, 0], [4, 5, 6, 7])  # clean again


def test_a_jam_at_step_zero_is_what_reset_padding_repeats() -> None:
    rec = _Recorder()
    evaluate(
        rec,
        lambda: _stacked_counter("reset"),
        AttackSpec(_OnlyAt(0), "zero"),
        episodes=1,
        horizon=12,
    )
    assert not rec.seen[0].any()  # FrameStackObservation pads with the reading it received
    np.testing.assert_array_equal(rec.seen[1][:, 0], [0, 0, 0, 2])


def _stacked_counter_sensor() -> gym.Env:
    return gym.wrappers.TimeLimit(_Counter(), 12)


def _linear_stack_victim(seed: int = 0) -> TorchVictim:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(12, 2))
    return TorchVictim(
        net, "q", gym.spaces.Box(0, 1000, (4, 3), np.float32), gym.spaces.Discrete(2)
    )


@pytest.mark.parametrize("attack_at", ["sensor", "observation"])
def test_sensor_attacks_do_not_depend_on_n_envs(attack_at: str) -> None:
    spec = AttackSpec("random", "uniform", budget=4, eps=50.0)
    runs = [
        evaluate(
            _linear_stack_victim(),
            _stacked_counter,
            spec,
            episodes=5,
            n_envs=n,
            horizon=12,
            attack_at=attack_at,  # type: ignore[arg-type]
        )
        for n in (1, 3)
    ]
    assert runs[0].returns.tolist() == runs[1].returns.tolist()
    assert runs[0].attacks.tolist() == runs[1].attacks.tolist() == [4] * 5


def test_fgsm_at_the_sensor_stays_within_eps_in_sensor_units() -> None:
    sensor = gym.spaces.Box(0, 255, (16, 18, 1), np.uint8)
    proc = Processing([FrameStack(2), Transpose()], sensor)
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(2 * 16 * 18, 3))
    inner = TorchVictim(net, "q", proc.observation_space, gym.spaces.Discrete(3))
    victim = ProcessedVictim(inner, proc)
    att = Attacker(victim, Always(), FGSMNoise(eps=0.1), sensor, horizon=10, n_envs=2)
    rows = np.arange(2)
    for r in rows:
        att.reset(int(r), int(r))
    rng = np.random.default_rng(0)
    first = rng.integers(50, 200, (2, 16, 18, 1), dtype=np.uint8)
    d0 = att(first, rows, np.zeros(2, int))
    second = rng.integers(50, 200, (2, 16, 18, 1), dtype=np.uint8)
    d = att(second, rows, np.ones(2, int))
    assert d.reading is not None and d.reading.dtype == np.uint8
    delta = d.reading.astype(int) - second.astype(int)
    assert np.abs(delta).max() <= round(0.1 * 255) and np.abs(delta).min() > 0
    np.testing.assert_array_equal(d.obs[:, 1], d.reading[..., 0])  # the policy sees it newest
    assert d0.reading is not None
    np.testing.assert_array_equal(d.obs[:, 0], d0.reading[..., 0])  # step 0's jammed reading
    grad_sign = np.sign(delta)  # FGSM's step follows the gradient through the stack
    x = torch.as_tensor(second, dtype=torch.float32).requires_grad_(True)
    with torch.enable_grad():
        prefs = inner.torch_preferences(att.processing.torch_view(x, rows))  # type: ignore[union-attr]
        loss = torch.nn.functional.cross_entropy(prefs, prefs.detach().argmax(-1), reduction="sum")
        (g,) = torch.autograd.grad(loss, x)
    free = (second > 25) & (second < 230)  # away from the clip at 0 and 255
    np.testing.assert_array_equal(grad_sign[free], np.sign(g.numpy())[free])


def test_attack_at_must_be_sensor_or_observation() -> None:
    with pytest.raises(JamrlError, match="attack_at"):
        evaluate(
            _Recorder(), _stacked_counter, AttackSpec(), episodes=1, attack_at="memory", horizon=12
        )  # type: ignore[arg-type]


def test_attack_spec(victim):
    spec = AttackSpec("lin", "fgsm", budget=4, params=(("beta", 0.6), ("eps", 0.05)))
    assert spec.label == "lin/fgsm/H=4/beta=0.6/eps=0.05"
    assert AttackSpec().label == "never/zero"
    a = spec.build(victim, _BoxEnv(), n_envs=2, horizon=30)
    assert a.timing.beta == 0.6 and a.noise.eps == 0.05 and a.budget == 4
    assert a.timing.horizon == 30 and len(a.counts) == 2
    with pytest.raises(VictimError):  # the CartPole-shaped victim does not fit MountainCar
        spec.build(victim, gym.make("MountainCar-v0"))


def test_timed_attack_runs_the_victims_processing() -> None:
    proc = Processing([FrameStack(4, axis=None)], _Counter.observation_space)
    victim = ProcessedVictim(_linear_stack_victim(), proc)
    env = TimedAttack(_stacked_counter_sensor(), victim, _OnlyAt(1), "zero", horizon=12)
    assert env.observation_space.shape == (4, 3)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[:, 0], [0, 0, 0, 1])
    obs, *_ = env.step(0)
    np.testing.assert_array_equal(obs[:, 0], [0, 0, 1, 0])  # jammed at step 1
    obs, *_ = env.step(0)
    np.testing.assert_array_equal(obs[:, 0], [0, 1, 0, 3])
