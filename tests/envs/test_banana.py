"""Tests for jamrl/Banana-v0 (jamrl.envs.banana)."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import jamrl  # noqa: F401  (registers the scenarios)
from jamrl.envs import reference_policy
from jamrl.envs.banana import BLUE, WALL, YELLOW, BananaEnv, reference_action

UP = math.pi / 2  # heading that faces +y
RAY_90, RAY_160, RAY_135 = 1, 2, 4  # positions of those rays in the observation


def ray(obs: np.ndarray, i: int) -> np.ndarray:
    return obs[5 * i : 5 * i + 5]


def one_hot(slot: int, frac: float) -> list[float]:
    out = [0.0, 0.0, 0.0, 0.0, frac]
    out[slot] = 1.0
    return out


@pytest.fixture
def env() -> BananaEnv:
    e = BananaEnv()
    e.reset(seed=0)
    return e


def test_check_env_passes_without_warnings() -> None:
    for mode in (None, "rgb_array"):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(gym.make("jamrl/Banana-v0", render_mode=mode).unwrapped)
        assert [str(w.message) for w in caught] == []


def test_make_registers_spaces_and_truncates_at_300() -> None:
    env = gym.make("jamrl/Banana-v0")
    assert env.observation_space.shape == (37,)
    assert np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))
    assert env.action_space == gym.spaces.Discrete(4)
    env.reset(seed=1)
    for t in range(1, 301):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == 300)


def test_seeded_reset_repeats_the_trajectory() -> None:
    def rollout() -> tuple[np.ndarray, np.ndarray]:
        env = gym.make("jamrl/Banana-v0")
        obs, _ = env.reset(seed=42)
        rng = np.random.default_rng(7)
        observations, rewards = [obs], []
        for _ in range(300):
            obs, r, _, _, _ = env.step(int(rng.integers(4)))
            observations.append(obs)
            rewards.append(r)
        return np.array(observations), np.array(rewards)

    (o1, r1), (o2, r2) = rollout(), rollout()
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)


def test_observations_stay_in_space(env: BananaEnv) -> None:
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=3)
    for _ in range(1500):
        assert env.observation_space.contains(obs)
        rays = obs[:35].reshape(7, 5)
        assert set(rays[:, :4].sum(axis=1).tolist()) <= {0.0, 1.0}  # at most one class
        assert np.all(rays[:, 3] == 0.0)  # no other agents
        assert np.all((rays[:, :4].sum(axis=1) == 0.0) == (rays[:, 4] == 1.0))
        obs, _, _, truncated, _ = env.step(int(rng.integers(4)))
        if truncated:
            obs, _ = env.reset()
        assert max(abs(env.x), abs(env.y)) <= env.half - env.agent_radius


def test_yellow_banana_dead_ahead(env: BananaEnv) -> None:
    obs = env.place_scene((0.0, 0.0), UP, yellow=[(0.0, 4.0)])
    # The ray meets the banana's disc at 4 - radius.
    np.testing.assert_allclose(ray(obs, RAY_90), one_hot(YELLOW, 3.5 / 8.0), atol=1e-6)
    for i in set(range(7)) - {RAY_90}:  # walls are 10 away, rays reach 8
        np.testing.assert_array_equal(ray(obs, i), [0, 0, 0, 0, 1])


def test_wall_to_the_left(env: BananaEnv) -> None:
    obs = env.place_scene((-7.0, 0.0), UP)
    # The 160-degree ray points 70 degrees left of ahead, i.e. 20 degrees off the -x axis.
    np.testing.assert_allclose(
        ray(obs, RAY_160), one_hot(WALL, 3.0 / math.cos(math.radians(20)) / 8.0), atol=1e-6
    )
    np.testing.assert_allclose(
        ray(obs, RAY_135), one_hot(WALL, 3.0 / math.cos(math.radians(45)) / 8.0), atol=1e-6
    )
    np.testing.assert_array_equal(ray(obs, RAY_90), [0, 0, 0, 0, 1])


def test_nothing_in_range(env: BananaEnv) -> None:
    obs = env.place_scene((0.0, 0.0), 0.3, yellow=[(-3.0, 0.0)])  # banana behind: unseen
    np.testing.assert_array_equal(obs, [0, 0, 0, 0, 1] * 7 + [0, 0])


def test_nearest_hit_wins_and_blue_is_seen(env: BananaEnv) -> None:
    obs = env.place_scene((0.0, 0.0), UP, yellow=[(0.0, 6.0)], blue=[(0.0, 3.0)])
    np.testing.assert_allclose(ray(obs, RAY_90), one_hot(BLUE, 2.5 / 8.0), atol=1e-6)
    # A banana nearer than the wall hides it, and a grazing hit is shorter than a central one.
    obs = env.place_scene((0.0, 9.0), UP, yellow=[(0.3, 9.0 + 0.5)])
    expected = (0.5 - math.sqrt(0.5**2 - 0.3**2)) / 8.0
    np.testing.assert_allclose(ray(obs, RAY_90), one_hot(YELLOW, expected), atol=1e-6)


def test_velocity_features(env: BananaEnv) -> None:
    env.place_scene((0.0, 0.0), UP)
    obs, *_ = env.step(0)
    assert obs[35] == pytest.approx(env.accel / env.max_speed) and obs[35] > 0
    assert env.y == pytest.approx(env.accel)
    obs, *_ = env.step(2)  # turn left: positive turn rate, heading grows
    assert obs[36] > 0 and env.heading > UP
    obs, *_ = env.step(3)
    obs, *_ = env.step(3)
    assert obs[36] < 0
    env.place_scene((0.0, 0.0), UP)
    for _ in range(30):
        obs, *_ = env.step(1)
    assert obs[35] == pytest.approx(-1.0, abs=1e-4)  # top speed, backward
    for _ in range(20):
        obs, *_ = env.step(1)
    assert env.y == env.agent_radius - env.half and obs[35] == 0.0  # stopped by the wall


def test_reward_and_respawn_keep_counts(env: BananaEnv) -> None:
    far_yellow = [(-8.0 + 2.0 * i, -8.0) for i in range(7)]
    far_blue = [(-8.0 + 2.0 * i, 8.0) for i in range(6)]
    env.place_scene((0.0, 0.0), UP, yellow=[(0.0, 1.05), *far_yellow], blue=far_blue)
    _, reward, _, _, info = env.step(0)
    assert reward == 1.0 and info == {"yellow": 1, "blue": 0}
    assert (env.kinds == YELLOW).sum() == 8 and (env.kinds == BLUE).sum() == 6
    assert np.hypot(*(env.bananas[0] - (env.x, env.y))) >= env.spawn_clearance

    env.place_scene((0.0, 0.0), UP, yellow=far_yellow, blue=[(0.0, 1.05), *far_blue[1:]])
    _, reward, _, _, info = env.step(0)
    assert reward == -1.0 and info["blue"] == 1
    assert (env.kinds == YELLOW).sum() == 7 and (env.kinds == BLUE).sum() == 6
    assert np.all(np.hypot(*(env.bananas - (env.x, env.y)).T) > env.collect_radius)


def _score(policy: str, seed: int) -> float:
    env = gym.make("jamrl/Banana-v0")
    act = reference_policy("jamrl/Banana-v0")
    env.reset(seed=seed)
    env.action_space.seed(seed)
    total, done = 0.0, False
    while not done:
        a = act(env) if policy == "reference" else env.action_space.sample()
        _, r, terminated, truncated, _ = env.step(a)
        total += float(r)
        done = terminated or truncated
    return total


def test_reference_controller_beats_random_by_far() -> None:
    ref = [_score("reference", s) for s in range(5)]
    rnd = [_score("random", s) for s in range(5)]
    print(f"reference {np.mean(ref):.1f} ± {np.std(ref):.1f}, random {np.mean(rnd):.1f}")
    assert np.mean(ref) >= 12.0  # around Unity's "solved" level of 13
    assert abs(np.mean(rnd)) <= 2.0
    assert min(ref) > max(rnd) + 5.0


def test_reference_action_accepts_wrappers_and_is_valid() -> None:
    env = gym.make("jamrl/Banana-v0")
    env.reset(seed=0)
    assert env.action_space.contains(reference_action(env))  # type: ignore[arg-type]


def test_render() -> None:
    env = BananaEnv(render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img is not None and img.shape == (128, 128, 3) and img.dtype == np.uint8
    colours = {tuple(c) for c in img.reshape(-1, 3).tolist()}
    assert {(245, 215, 40), (50, 90, 235), (235, 235, 235), (220, 30, 30)} <= colours
    assert BananaEnv().render() is None
    with pytest.raises(ValueError, match="render_mode"):
        BananaEnv(render_mode="human")


def test_bad_inputs_are_rejected(env: BananaEnv) -> None:
    with pytest.raises(ValueError, match="action"):
        env.step(4)
    with pytest.raises(ValueError, match="outside the arena"):
        env.place_scene((10.0, 0.0), 0.0)


def test_restore_replays_the_same_steps_bit_for_bit() -> None:
    from jamrl.envs.snapshot import restore_env, snapshot_env

    env = gym.make("jamrl/Banana-v0")
    act = reference_policy("jamrl/Banana-v0")
    env.reset(seed=4)
    for _ in range(30):
        env.step(act(env))
    snap = snapshot_env(env)
    actions, first = [], []
    for _ in range(80):
        actions.append(act(env))
        first.append(env.step(actions[-1])[:4])
    assert any(r != 0.0 for _, r, *_ in first)  # bananas respawn: the RNG is exercised
    env.reset(seed=5)  # disturb everything, the RNG and the step limit included
    env.step(0)
    for _ in range(2):  # a snapshot can be restored more than once
        restore_env(env, snap)
        again = [env.step(a)[:4] for a in actions]
        for (o1, r1, t1, u1), (o2, r2, t2, u2) in zip(first, again, strict=True):
            assert np.array_equal(o1, o2) and r1 == r2 and (t1, u1) == (t2, u2)


def test_snapshot_covers_the_time_limit() -> None:
    from jamrl.envs.snapshot import restore_env, snapshot_env

    env = gym.make("jamrl/Banana-v0", max_episode_steps=5)
    env.reset(seed=0)
    for _ in range(3):
        env.step(0)
    snap = snapshot_env(env)
    for _ in range(2):
        truncated = env.step(0)[3]
    assert truncated
    restore_env(env, snap)
    assert not env.step(0)[3] and env.step(0)[3]


def test_the_env_alone_snapshots_and_restores(env: BananaEnv) -> None:
    for _ in range(10):
        env.step(reference_action(env))
    state = env.snapshot()
    rng_draw = env.np_random.random()
    obs = [env.step(a)[0] for a in (0, 0, 2, 0)]
    env.reset(seed=9)
    env.restore(state)
    assert env.np_random.random() == rng_draw
    env.restore(state)
    assert all(np.array_equal(o, env.step(a)[0]) for o, a in zip(obs, (0, 0, 2, 0), strict=True))
