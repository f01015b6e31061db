"""Tests for jamrl.timing.oracle: the lookahead bound, and the hook that hands it the envs."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pytest
import torch

import jamrl  # noqa: F401  (registers the scenarios)
from jamrl.attack import AttackSpec, TimedAttack, build_attacker
from jamrl.envs.snapshot import SnapshotError
from jamrl.errors import JamrlError
from jamrl.evaluation import evaluate
from jamrl.timing import TIMINGS, Oracle, Timing, make_timing
from jamrl.timing.oracle import should_jam
from jamrl.victims.adapt import as_victim
from jamrl.victims.load import load_victim
from jamrl.victims.torch_modules import TorchVictim

ENV = "jamrl/Banana-v0"
T = 60  # a short horizon keeps the tests fast


def banana(**kwargs: Any) -> gym.Env[Any, Any]:
    return gym.make(ENV, max_episode_steps=T, **kwargs)


def victim(seed: int = 0) -> TorchVictim:
    torch.manual_seed(seed)
    env = banana()
    return TorchVictim(torch.nn.Linear(37, 4), "q", env.observation_space, env.action_space)


class Schedule(Timing):
    """Attack exactly at the given steps (to replay another timing's decisions)."""

    name: ClassVar[str] = "schedule"

    def __init__(self, steps: set[int]) -> None:
        self.steps = steps

    def decide(self, rows, steps, prefs, view=None):
        attack = np.array([int(s) in self.steps for s in steps])
        return attack, attack.astype(float)


def play(env: TimedAttack, seed: int) -> tuple[list[np.ndarray], list[float], list[bool]]:
    """One episode driven by the victim's action on each delivered observation."""
    obs, info = env.reset(seed=seed)
    seen, rewards, attacked = [obs], [], [info["attacked"]]
    while True:
        obs, reward, terminated, truncated, info = env.step(info["victim_action"])
        seen.append(obs)
        rewards.append(float(reward))
        attacked.append(info["attacked"])
        if terminated or truncated:
            return seen, rewards, attacked


def test_oracle_is_registered_and_simulates() -> None:
    assert TIMINGS["oracle"] is Oracle
    assert Oracle.needs_envs and Oracle.needs_view and not Oracle.needs_preferences
    assert not any(cls.needs_envs for name, cls in TIMINGS.items() if name != "oracle")
    assert make_timing("oracle", lookahead=3).params() == {
        "lookahead": 3,
        "rule": "quantile",
        "threshold": 0.0,
        "discount": 0.95,
        "burst": Oracle().burst,
        "episode_plans": 16,
    }


@pytest.mark.parametrize(
    "kwargs",
    [
        {"lookahead": 0},
        {"lookahead": 2.5},
        {"lookahead": True},
        {"rule": "best"},
        {"discount": 0.0},
        {"discount": 1.5},
        {"burst": 0},
        {"episode_plans": -1},
        {"episode_plans": 2.5},
    ],
)
def test_bad_parameters_are_refused(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        Oracle(**kwargs)


def test_an_impossible_threshold_gives_exactly_the_clean_episode() -> None:
    v = victim()
    clean = play(TimedAttack(banana(), v, "never"), seed=3)
    oracle = TimedAttack(banana(), v, "oracle", budget=40, threshold=math.inf)
    seen, rewards, attacked = play(oracle, seed=3)
    assert not any(attacked)
    assert all(np.array_equal(a, b) for a, b in zip(clean[0], seen, strict=True))
    assert clean[1] == rewards
    spec = AttackSpec("oracle", "zero", 40, threshold=math.inf)
    many = evaluate(v, ENV, spec, 3, seed=5, env_kwargs={"max_episode_steps": T})
    base = evaluate(v, ENV, None, 3, seed=5, env_kwargs={"max_episode_steps": T})
    assert np.array_equal(many.returns, base.returns) and many.attacks.sum() == 0


def test_the_episode_depends_only_on_the_decisions() -> None:
    """Replaying the oracle's attacked steps with a fixed schedule gives the same episode."""
    v = load_victim("zoo:banana-dqn")  # collects bananas: jams change the return
    oracle = TimedAttack(banana(), v, "oracle", budget=15, lookahead=10, rule="greedy")
    seen, rewards, attacked = play(oracle, 2)
    steps = {i for i, a in enumerate(attacked) if a}
    assert 0 < len(steps) <= 15
    again = play(TimedAttack(banana(), v, Schedule(steps), budget=15), 2)
    assert again[2] == attacked and again[1] == rewards
    assert all(np.array_equal(a, b) for a, b in zip(again[0], seen, strict=True))


@pytest.mark.parametrize("discount", [1.0, 0.9])
def test_the_loss_is_the_clean_minus_the_jammed_k_step_return(discount: float) -> None:
    v, k = victim(2), 8
    env = banana()
    attacker = build_attacker(v, env, "oracle", "zero", 40, lookahead=k, discount=discount)
    attacker.bind_envs([env])
    attacker.reset(0, 0)
    obs, _ = env.reset(seed=7)
    zero = np.zeros_like(obs)
    history = []
    while v.act(obs[None])[0] == v.act(zero[None])[0]:  # find a frame the jam changes
        history.append(v.act(obs[None])[0])
        obs = env.step(history[-1])[0]
    timing = attacker.timing
    assert isinstance(timing, Oracle)
    loss = timing.jam_loss(0, obs)

    def branch(first: Any) -> float:
        twin = banana()
        twin.reset(seed=7)
        for a in history:
            twin.step(a)
        total, a = 0.0, first
        for i in range(k):
            o, r, *_ = twin.step(a)
            total += discount**i * float(r)
            a = v.act(o[None])[0]
        return total

    expected = branch(v.act(obs[None])[0]) - branch(v.act(zero[None])[0])
    assert loss == pytest.approx(expected, rel=1e-12, abs=1e-12)
    # and the env is where it was: the next step is the clean one
    twin = banana()
    twin.reset(seed=7)
    for a in history:
        twin.step(a)
    assert np.array_equal(env.step(0)[0], twin.step(0)[0])


def test_kept_clean_branches_give_the_losses_of_fresh_ones() -> None:
    v = load_victim("zoo:banana-dqn")
    runs = []
    for reuse in (True, False):
        env = TimedAttack(banana(), v, "oracle", budget=20, lookahead=12)
        timing = env.attacker.timing
        assert isinstance(timing, Oracle)
        timing._reuse = reuse
        _, info = env.reset(seed=4)
        potentials = [info["potential"]]
        for _ in range(T):
            _, _, terminated, truncated, info = env.step(info["victim_action"])
            potentials.append(info["potential"])
            if terminated or truncated:
                break
        runs.append(potentials[:-1])  # not the decision on the final frame, which nothing sees
    assert runs[0] == runs[1] and any(p != 0.0 for p in runs[0])


def test_a_burst_counts_when_it_pays_more_per_frame() -> None:
    v = load_victim("zoo:banana-dqn")
    env = banana()
    losses = []
    for burst in (1, 6):
        attacker = build_attacker(v, env, "oracle", "zero", 40, lookahead=15, burst=burst)
        attacker.bind_envs([env])
        attacker.reset(0, 0)
        timing = attacker.timing
        assert isinstance(timing, Oracle)
        obs, _ = env.reset(seed=1)
        row = []
        for _ in range(30):  # the same states for both: jam_loss leaves the env as it was
            row.append(timing.jam_loss(0, obs, budget=40))
            obs = env.step(v.act(obs[None])[0])[0]
        losses.append(row)
    assert all(b >= s for s, b in zip(*losses, strict=True))
    assert any(b > s for s, b in zip(*losses, strict=True))


def test_a_jam_that_changes_no_action_costs_nothing() -> None:
    class Constant(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return torch.tensor([[1.0, 0.0, 0.0, 0.0]]).expand(len(x), 4)

    env = banana()
    v = TorchVictim(Constant(), "q", env.observation_space, env.action_space)
    spec = AttackSpec("oracle", "zero", 40, rule="greedy")
    r = evaluate(v, ENV, spec, 1, env_kwargs={"max_episode_steps": T})
    assert r.attacks.sum() == 0


def test_batches_give_the_episodes_of_one_env() -> None:
    v = victim(3)
    spec = AttackSpec("oracle", "zero", 10, lookahead=4)
    one = evaluate(v, ENV, spec, 3, seed=1, env_kwargs={"max_episode_steps": T})
    three = evaluate(v, ENV, spec, 3, seed=1, n_envs=3, env_kwargs={"max_episode_steps": T})
    assert np.array_equal(one.returns, three.returns)
    assert np.array_equal(one.attacks, three.attacks)


def test_the_oracle_attacks_within_its_budget_and_does_damage() -> None:
    v = load_victim("zoo:banana-dqn")
    clean = evaluate(v, ENV, None, 3, env_kwargs={"max_episode_steps": T})
    spec = AttackSpec("oracle", "zero", 5, lookahead=10, rule="greedy")
    r = evaluate(v, ENV, spec, 3, env_kwargs={"max_episode_steps": T})
    assert r.attacks.max() <= 5
    assert r.mean_return <= clean.mean_return


def test_an_env_it_cannot_save_is_a_clear_error() -> None:
    pytest.importorskip("Box2D")
    env = gym.make("LunarLander-v3")  # no snapshot()/restore(), and no deep copy of Box2D's
    net = torch.nn.Linear(8, 4)
    v = TorchVictim(net, "q", env.observation_space, env.action_space)
    with pytest.raises(SnapshotError) as e:
        TimedAttack(env, v, "oracle", budget=3)
    assert "snapshot()/restore()" in str(e.value) and "LunarLander-v3" in str(e.value)
    assert isinstance(e.value, JamrlError)
    with pytest.raises(SnapshotError, match="LunarLander"):
        evaluate(v, "LunarLander-v3", AttackSpec("oracle", "zero", 3), 1)


def test_an_env_that_replays_from_a_deep_copy_runs_the_oracle() -> None:
    env = gym.make("Pendulum-v1")  # no snapshot()/restore() of its own
    torch.manual_seed(0)
    v = as_victim(torch.nn.Linear(3, 1), observation_space=env.observation_space,
                  action_space=env.action_space)  # fmt: skip
    spec = AttackSpec("oracle", "zero", 3, lookahead=5, episode_plans=0)
    kwargs = {"max_episode_steps": 40}
    first = evaluate(v, "Pendulum-v1", spec, 2, env_kwargs=kwargs)
    again = evaluate(v, "Pendulum-v1", spec, 2, env_kwargs=kwargs)
    assert first.attacks.max() <= 3 and first.attacks.sum() > 0
    assert list(first.returns) == list(again.returns)  # restored exactly: deterministic


def test_envs_in_other_processes_are_refused() -> None:
    with pytest.raises(JamrlError, match="vector_mode='sync'"):
        evaluate(victim(), ENV, AttackSpec("oracle"), 2, n_envs=2, vector_mode="async")


def test_an_unbound_oracle_says_what_to_do() -> None:
    env = banana()
    attacker = build_attacker(victim(), env, "oracle", "zero", 5)
    obs, _ = env.reset(seed=0)
    attacker.reset(0, 0)
    with pytest.raises(JamrlError, match="bind_envs"):
        attacker(obs[None], np.zeros(1, int), np.zeros(1, int))


def test_other_timings_ignore_the_envs() -> None:
    env = banana()
    attacker = build_attacker(victim(), env, "random", "zero", 5)
    attacker.bind_envs(None)  # a no-op: random needs no environment


def test_preview_is_the_noise_the_attack_then_injects() -> None:
    env = banana()
    attacker = build_attacker(victim(), env, "always", "gaussian", 5, sigma=0.3)
    obs, _ = env.reset(seed=0)
    attacker.reset(0, 11)
    preview = attacker.preview(obs, 0)
    assert not np.array_equal(preview, obs)
    assert np.array_equal(attacker.preview(obs, 0), preview)  # the stream did not move
    d = attacker(obs[None], np.zeros(1, int), np.zeros(1, int))
    assert np.array_equal(d.obs[0], preview)


def test_gaussian_noise_runs_through_the_oracle() -> None:
    spec = AttackSpec("oracle", "gaussian", 5, lookahead=3, sigma=0.5)
    r = evaluate(victim(5), ENV, spec, 1, env_kwargs={"max_episode_steps": 30})
    assert r.attacks.max() <= 5


@pytest.mark.parametrize(
    ("loss", "left", "steps_left", "rule", "expected"),
    [
        (0.0, 5, 10, "greedy", False),  # nothing to gain
        (-1.0, 5, 10, "quantile", False),
        (0.5, 1, 100, "greedy", True),  # greedy takes any positive loss
        (0.5, 1, 100, "quantile", False),  # below the pace's quantile
        (3.0, 1, 100, "quantile", True),  # the largest seen
        (0.5, 10, 10, "quantile", True),  # as many frames left as steps: jam
    ],
)
def test_rules(loss: float, left: int, steps_left: int, rule: str, expected: bool) -> None:
    seen = np.array([0.0, 0.5, 3.0, 1.0, 0.0, 2.0, loss])
    assert should_jam(loss, seen, left, steps_left, rule) is expected


def test_threshold_holds_for_both_rules() -> None:
    seen = np.array([5.0])
    assert not should_jam(5.0, seen, 10, 10, "greedy", threshold=5.0)
    assert not should_jam(5.0, seen, 10, 10, "quantile", threshold=math.inf)


def test_a_chosen_burst_goes_on_over_its_span_while_it_pays() -> None:
    oracle = Oracle()
    oracle.start(1, 4, "q", horizon=1000)
    oracle.reset(0, 0)
    assert oracle._choose(0, 0, 40, 1.0, span=3)  # the first loss seen: the largest
    assert oracle._choose(0, 1, 39, 0.01)  # small, but the burst goes on
    assert not oracle._choose(0, 2, 38, 0.0, changes=False)  # nothing to change: not jammed
    assert not oracle._choose(0, 3, 38, 0.01)  # the span is over: the pace rules again
    # a burst chosen at a frame whose jam changes nothing starts at the next frame
    assert not oracle._choose(0, 4, 38, 2.0, span=4, changes=False)
    assert oracle._choose(0, 5, 38, 0.01)
    assert not oracle._choose(0, 6, 37, -0.5)  # a burst stops when it stops paying
    assert not oracle._choose(0, 7, 37, 0.01)  # within its span, but stopped


class Cliff(gym.Env[np.ndarray, np.int64]):
    """+1 a step; action 1 walks off the cliff (terminated). Snapshots: any env can have them."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        return np.ones(1, np.float32), {}

    def step(self, action: Any) -> Any:
        return np.ones(1, np.float32), 1.0, int(action) == 1, False, {}

    def snapshot(self) -> None:
        return None

    def restore(self, state: None) -> None:
        pass


class Edge(torch.nn.Module):
    """Stays on the cliff top when it sees it (obs 1), walks off blind (obs 0)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([x, 1.0 - x], dim=-1)


def test_ending_the_episode_forfeits_the_rest_of_the_horizon() -> None:
    env = gym.wrappers.TimeLimit(Cliff(), 100)
    v = TorchVictim(Edge(), "q", env.observation_space, env.action_space)
    attacker = build_attacker(
        v, env, "oracle", "zero", 5, horizon=100, lookahead=3, discount=1.0, burst=1
    )
    attacker.bind_envs([env])
    attacker.reset(0, 0)
    obs, _ = env.reset(seed=0)
    timing = attacker.timing
    assert isinstance(timing, Oracle)
    assert timing.jam_loss(0, obs) == 3.0 - 1.0  # the window alone
    # and 10 steps left: 7 beyond the window at the clean branch's 1 a step
    assert timing.jam_loss(0, obs, steps_left=10) == 3.0 - 1.0 + 7.0


class Ledge(gym.Env[np.ndarray, np.int64]):
    """+1 a step; action 1 steps toward the edge, 0 back; 25 steps out is a fall (terminated).

    Its first reading is 0 (the jam changes nothing there), 1 after.
    """

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)
    edge = 25

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.out = 0
        return np.zeros(1, np.float32), {}

    def step(self, action: Any) -> Any:
        self.out = max(0, self.out + (1 if int(action) == 1 else -1))
        return np.ones(1, np.float32), 1.0, self.out >= self.edge, False, {}

    def snapshot(self) -> int:
        return self.out

    def restore(self, state: int) -> None:
        self.out = state


def test_a_burst_longer_than_20_from_a_frame_the_jam_leaves_alone_is_found() -> None:
    v = TorchVictim(Edge(), "q", Ledge.observation_space, Ledge.action_space)  # blind: steps out
    runs = [
        evaluate(v, Ledge, AttackSpec("oracle", "zero", 30, lookahead=5, **cap), 1, horizon=100)
        for cap in ({}, {"burst": 20, "episode_plans": 0}, {"burst": 20})
    ]
    # the first step goes out unjammed, the next 24 are jammed: the fall, at step 24
    assert (runs[0].returns.tolist(), runs[0].attacks.tolist()) == ([25.0], [24])
    # no burst of 20 leads to a fall, nor does any shorter run of jams cost a reward
    assert (runs[1].returns.tolist(), runs[1].attacks.tolist()) == ([100.0], [0])
    # a whole-episode plan (the budget from the first step on) finds the fall all the same
    assert runs[2].returns.tolist() == [25.0]


class Slope(Ledge):
    """As ``Ledge`` (first reading 1 here), but a step out goes 2 and from 3 out it slides on, 1 a
    step, whatever the action; 10 out is the fall."""

    edge = 10

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        return np.ones(1, np.float32), {}

    def step(self, action: Any) -> Any:
        if int(action) == 1:
            self.out += 2
        elif self.out >= 3:
            self.out += 1
        else:
            self.out = max(0, self.out - 1)
        return np.ones(1, np.float32), 1.0, self.out >= self.edge, False, {}


def test_of_two_bursts_that_end_the_episode_the_one_that_costs_more_wins() -> None:
    # 4 jams from the start: the fall at step 5; 5 jams: at step 4. Per jammed frame the
    # first pays more, but the budget is of no use after the fall: the oracle jams on to it.
    v = TorchVictim(Edge(), "q", Slope.observation_space, Slope.action_space)
    r = evaluate(v, Slope, AttackSpec("oracle", "zero", 5, lookahead=3), 1, horizon=100)
    assert (r.returns.tolist(), r.attacks.tolist()) == ([5.0], [5])


class _Clock(gym.Env[np.ndarray, int]):
    """Reading ``t + 1`` at step t, reward = action; snapshots itself (its step count)."""

    observation_space = gym.spaces.Box(0, 1000, (3,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.t = 0
        return np.full(3, 1.0, np.float32), {}

    def step(self, action: Any) -> Any:
        self.t += 1
        return np.full(3, self.t + 1.0, np.float32), float(action), False, False, {}

    def snapshot(self) -> int:
        return self.t

    def restore(self, state: int) -> None:
        self.t = state


def _previous_frame_victim() -> Any:
    """Over a 4-stack of clock readings: action 1 iff the frame before the newest is not 0.

    A jam (zero) never changes the action of its own step, only the next one's.
    """
    from jamrl.victims.processed import ProcessedVictim
    from jamrl.victims.processing import FrameStack, Processing

    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(12, 2))
    with torch.no_grad():
        net[1].weight.zero_()
        net[1].weight[1, 6:9] = 1 / 3  # frame 2 of 4: the previous reading
        net[1].bias[:] = torch.tensor([0.5, 0.0])
    proc = Processing([FrameStack(4, axis=None)], _Clock.observation_space)
    space = gym.spaces.Box(0, 1000, (4, 3), np.float32)
    return ProcessedVictim(TorchVictim(net, "q", space, gym.spaces.Discrete(2)), proc)


def _clock() -> gym.Env[Any, Any]:
    return gym.make("jamrl-test/Clock-v0")


gym.register("jamrl-test/Clock-v0", _Clock, max_episode_steps=12)


def test_a_jam_kept_in_the_frame_stack_counts_though_it_changes_no_action_now() -> None:
    v = _previous_frame_victim()
    clean = evaluate(v, _clock, episodes=1)
    assert clean.returns.tolist() == [11.0]  # step 0 sees the zero padding
    spec = AttackSpec("oracle", "zero", budget=2, lookahead=3, burst=1)
    for at in ("sensor", "observation"):
        r = evaluate(v, _clock, spec, episodes=1, attack_at=at)
        # at the sensor a jam costs the next step's reward (the zeroed reading is the
        # previous frame then); at the observation it costs its own step's
        assert (r.returns.tolist(), r.attacks.tolist()) == ([9.0], [2])


def test_the_lookahead_leaves_the_real_frame_stack_as_it_was() -> None:
    v = _previous_frame_victim()
    env = _clock()
    attacker = build_attacker(v, env, "oracle", "zero", 2, lookahead=3)
    attacker.bind_envs([env])
    attacker.reset(0, 0)
    obs, _ = env.reset(seed=0)
    timing = attacker.timing
    assert isinstance(timing, Oracle)
    proc = attacker.processing
    assert proc is not None
    before = proc.save(0)
    # the zeroed reading is step 1's previous frame: step 1 loses its reward, gamma^1
    assert timing.jam_loss(0, obs) == pytest.approx(0.95)
    after = proc.save(0)
    np.testing.assert_array_equal(before[0][0], after[0][0])  # the real stack is untouched
    assert before[0][1] == after[0][1] and env.unwrapped.t == 0  # type: ignore[attr-defined]
    first = proc.push(obs[None], np.zeros(1, int))
    obs = env.step(int(v.act(first)[0]))[0]
    np.testing.assert_array_equal(proc.view(obs[None], np.zeros(1, int))[0, 2], np.ones(3))


def test_the_oracle_plays_an_atari_model_through_its_frame_stack(tmp_path: Any) -> None:
    pytest.importorskip("ale_py")
    from stable_baselines3 import A2C
    from stable_baselines3.common.env_util import make_atari_env
    from stable_baselines3.common.vec_env import VecFrameStack

    from jamrl.envs.atari import make_atari

    game = "PongNoFrameskip-v4"
    venv = VecFrameStack(make_atari_env(game, n_envs=1, seed=0), 4)
    A2C("CnnPolicy", venv, seed=0, device="cpu").save(tmp_path / "pong.zip")
    venv.close()
    model = A2C.load(tmp_path / "pong.zip", device="cpu")

    def env() -> gym.Env[Any, Any]:
        return make_atari(game, max_episode_steps=400)

    clean = evaluate(model, env, episodes=1, seed=3)
    never = evaluate(
        model,
        env,
        AttackSpec("oracle", "zero", budget=5, threshold=math.inf, lookahead=8),
        episodes=1,
        seed=3,
    )
    assert (never.returns.tolist(), never.lengths.tolist()) == (
        clean.returns.tolist(),
        clean.lengths.tolist(),
    )  # simulating ahead leaves the ALE, its wrappers and the frame stack as they were


def test_the_oracle_does_at_least_pepgs_damage_on_the_hardened_donkey() -> None:
    """The issue "a reference attack that nothing beats", on two of its seeds.

    On zoo:donkey-dqn-hard (H = 40, zero-out) the zoo's PEPG adversary jams from the
    first frame until the car leaves the road: 27 and 25 frames on seeds 20001 and 20002,
    where no burst of 20 frames from the start does it. The oracle must find as long a
    burst and do at least PEPG's damage on each seed (the 10-seed check is by hand).
    """
    v, env = load_victim("zoo:donkey-dqn-hard"), "jamrl/DonkeyDiscrete-v0"
    pepg = AttackSpec("pepg", "zero", 40, adversary="zoo:donkey-dqn-hard-pepg")
    runs = [
        evaluate(v, env, spec, 2, seed=20001) for spec in (pepg, AttackSpec("oracle", "zero", 40))
    ]
    assert runs[0].lengths.max() < 40  # PEPG drives the car off the road on both seeds
    assert runs[1].attacks.max() <= 40
    assert np.all(runs[1].returns <= runs[0].returns)


def test_whole_episode_plans_leave_no_seed_to_the_lookahead_or_always() -> None:
    """Per seed the oracle's return is at most its lookahead's alone and ``always``'s at H
    (the burst of the first H frames is one of its whole-episode plans), and on Banana with a
    short window the plans do better than the lookahead on some seeds."""
    v, kw = load_victim("zoo:banana-dqn"), {"max_episode_steps": T}
    runs = [
        evaluate(v, ENV, spec, 4, seed=0, env_kwargs=kw).returns
        for spec in (
            AttackSpec("oracle", "zero", 10, lookahead=10),
            AttackSpec("oracle", "zero", 10, lookahead=10, episode_plans=0),
            AttackSpec("always", "zero", 10),
        )
    ]
    assert np.all(runs[0] <= np.minimum(runs[1], runs[2]))
    assert np.any(runs[0] < runs[1])


def test_the_oracle_does_at_least_pepgs_damage_on_the_hardened_reacher() -> None:
    """On zoo:reacher-dqn-hard (H = 40, zero-out, seed 20006) the zoo's PEPG adversary jams the
    first 40 frames and the arm misses the goal for the rest of the episode, past any window
    of the lookahead; the oracle's opening plans find it."""
    v, env = load_victim("zoo:reacher-dqn-hard"), "jamrl/ReacherDiscrete-v0"
    pepg = AttackSpec("pepg", "zero", 40, adversary="zoo:reacher-dqn-hard-pepg")
    runs = [evaluate(v, env, s, 1, seed=20006) for s in (pepg, AttackSpec("oracle", "zero", 40))]
    assert runs[0].returns[0] < 10  # the arm misses the goal after PEPG's burst
    assert runs[1].returns[0] <= runs[0].returns[0]


def test_the_oracles_cells_carry_its_revision_so_a_store_replays_them() -> None:
    """Old oracle episodes in a results store are not reused for the new decisions."""
    from jamrl.experiments.grid import make_cell

    oracle = make_cell("CartPole-v1", "zoo:x", "oracle", "zero", 40, {}, 0, 2)
    lin = make_cell("CartPole-v1", "zoo:x", "lin", "zero", 40, {}, 0, 2)
    assert oracle.config()["revision"] == Oracle.revision >= 2
    assert "revision" not in lin.config()  # every other cell keeps its key


def test_plans_ruled_out_by_the_reward_floor_stop_early_and_every_decision_stays(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A whole-episode plan stops once its return so far plus the scenario's floor on the
    rest (``envs.reward_floor``) can no longer come out below the best found; the episodes
    are those of the oracle that plays every plan to its end, with fewer simulated steps.
    (On Donkey the car leaves the road early under the jam, so most plans stop at once.)"""
    import jamrl.timing.oracle as oracle_module
    from jamrl.envs.donkey import DonkeyEnv

    steps = {"n": 0}
    real_step = DonkeyEnv.step

    def counted(self: Any, action: Any) -> Any:
        steps["n"] += 1
        return real_step(self, action)

    monkeypatch.setattr(DonkeyEnv, "step", counted)
    v, kw = load_victim("zoo:donkey-dqn"), {"max_episode_steps": 40}
    spec = AttackSpec("oracle", "zero", 8, lookahead=2, episode_plans=4)
    runs, cost = [], []
    for floor in (oracle_module.rest_floor, lambda env: None):
        monkeypatch.setattr(oracle_module, "rest_floor", floor)
        steps["n"] = 0
        got = evaluate(v, "jamrl/DonkeyDiscrete-v0", spec, 1, seed=2021, env_kwargs=kw)
        runs.append((got.returns.tolist(), got.attacks.tolist(), got.lengths.tolist()))
        cost.append(steps["n"])
    assert runs[0] == runs[1]
    assert cost[0] < 0.8 * cost[1]


class PlainOracle(Oracle):
    """The search as it was before its plans were played side by side: the clean episode,
    then each opening plan from the first step, one after another, each victim call one
    reading, and the real run searching every step again (no replay)."""

    def _plan_episode(self, row: int, obs: np.ndarray, left: int) -> tuple[Any, None]:
        from jamrl.envs.reward_floor import rest_floor
        from jamrl.envs.snapshot import restore_env, snapshot_env
        from jamrl.timing.episode_plans import Opening

        assert self._access is not None
        player, env = self._access.player, self._access.envs[row]
        player.begin(row)
        here, kept = snapshot_env(env), self._row_state(row)

        def simulate(jam: Any, budget: int = 0, bar: Any = None) -> tuple[float, int]:
            total, x, steps, action = 0.0, obs, 0, None
            for t in range(self.horizon):
                jammed = budget > 0 and jam(t, x, budget, action)
                budget -= jammed
                action = player.act(x, jammed)
                x, reward, terminated, truncated, _ = env.step(action)
                total, steps = total + float(reward), t + 1
                if terminated or truncated:
                    break
                if bar is not None and total + bar[1] - bar[0] > 1e-9 * (1.0 + abs(bar[0])):
                    return math.inf, steps
                x = np.asarray(x)
            return total, steps

        try:
            clean, length = simulate(lambda t, x, h, a: False)
            restore_env(env, here)
            top, _ = simulate(lambda t, x, h, a: self._decide_row(row, t, x, a, h)[0], left)
            best, floor = None, rest_floor(env)
            starts = sorted({k * length // self.episode_plans for k in range(self.episode_plans)})
            for plan in [Opening(t0, span) for t0 in starts for span in (left, None)]:
                restore_env(env, here)
                bar = None if floor is None else (top - self.threshold, floor)
                jam = lambda t, x, h, a, p=plan: p.covers(t, h) and self._changes(row, x)  # noqa: E731
                got, _ = simulate(jam, left, bar)
                if top - got > self.threshold:
                    best, top = plan, got
        finally:
            restore_env(env, here)
            self._load_row_state(row, kept)
        if best is not None:
            best.loss_per_frame = (clean - top) / left
        return best, None


class Logged:
    """A timing's decisions, step by step: (step, attack, potential)."""

    def __init__(self, timing: Oracle) -> None:
        self.timing, self.log = timing, list[tuple[int, bool, float]]()
        real = timing.decide

        def decide(rows: Any, steps: Any, prefs: Any, view: Any = None) -> Any:
            attack, loss = real(rows, steps, prefs, view)
            self.log += list(zip(steps.tolist(), attack.tolist(), loss.tolist(), strict=True))
            return attack, loss

        timing.decide = decide  # type: ignore[method-assign]


@pytest.mark.parametrize(
    ("name", "env", "noise", "seed", "steps"),
    [
        ("banana-dqn", ENV, "zero", 3, T),  # an MLP: the plans' readings go as one batch
        ("banana-a3c", ENV, "gaussian", 5, T),
        ("donkey-dqn", "jamrl/DonkeyDiscrete-v0", "zero", 2021, 60),  # a floor; a CNN
        ("reacher-dqn", "jamrl/ReacherDiscrete-v0", "fgsm", 20006, 80),  # a floor of 0
        ("banana-dqn", ENV, "uniform", 1, T),  # a noise that draws: no replay
        ("normalised", ENV, "zero", 3, T),  # a processing that keeps no reading: replayed
    ],
)
def test_the_batched_search_takes_every_decision_of_the_plain_one(
    name: str, env: str, noise: str, seed: int, steps: int
) -> None:
    """Step for step, the same jams and the same potentials as the plain search (each plan
    from the first step, one reading per victim call, the real run searching again), on
    fixed seeds of each scenario, with the episodes' returns the same."""
    kw = {"max_episode_steps": steps}
    if name == "normalised":  # zoo:banana-dqn behind frozen observation statistics
        from jamrl.victims.processed import ProcessedVictim
        from jamrl.victims.processing import FrozenNormalize, Processing

        inner, space = load_victim("zoo:banana-dqn"), banana().observation_space
        stage = FrozenNormalize(np.full(37, 0.1), np.full(37, 0.8), clip=5.0)
        v: Any = ProcessedVictim(inner, Processing([stage], space))
    else:
        v = load_victim(f"zoo:{name}")
    runs = []
    for cls in (Oracle, PlainOracle):
        timing = cls(lookahead=8, episode_plans=4)
        logged = Logged(timing)
        got = evaluate(v, env, AttackSpec(timing, noise, 10), 2, seed=seed, env_kwargs=kw)
        runs.append((logged.log, got.returns.tolist(), got.attacks.tolist()))
    assert runs[0] == runs[1]
    assert any(attack for _, attack, _ in runs[0][0])
