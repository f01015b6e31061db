"""Tests for jamrl/Reacher-v0 (jamrl.envs.reacher)."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import jamrl  # noqa: F401  (registers the scenarios)
from jamrl.envs import reference_policy

try:  # reacher.py sets MUJOCO_GL=egl before it imports mujoco, so import it first
    from jamrl.envs.reacher import ReacherEnv, reference_action
except ImportError:  # the optional [mujoco] extra is missing
    pytest.skip("jamrl/Reacher-v0 needs mujoco", allow_module_level=True)

Policy = Callable[[Any], Any]


def _episode_return(env: gym.Env, policy: Policy, seed: int, steps: int) -> float:
    env.reset(seed=seed)
    total = 0.0
    for _ in range(steps):
        _, reward, terminated, truncated, _ = env.step(policy(env))
        total += float(reward)
        if terminated or truncated:
            break
    return total


def _random_policy(seed: int) -> Policy:
    rng = np.random.default_rng(seed)
    return lambda env: rng.uniform(-1.0, 1.0, 4).astype(np.float32)


def test_check_env_passes() -> None:
    env = ReacherEnv()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings count as failures
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_gym_make_spaces_and_time_limit() -> None:
    env = gym.make("jamrl/Reacher-v0")
    assert isinstance(env.unwrapped, ReacherEnv)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    space = env.observation_space
    assert isinstance(space, gym.spaces.Box)
    assert space.shape == (33,) and space.dtype == np.float32
    for quat in (slice(3, 7), slice(16, 20)):
        assert np.all(space.low[quat] == -1.0) and np.all(space.high[quat] == 1.0)
    obs, _ = env.reset(seed=0)
    assert space.contains(obs)
    env.action_space.seed(0)
    for t in range(1, 1001):
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert not terminated
        assert truncated == (t == 1000)
        assert reward in (0.0, 0.1)
    env.close()


def test_seeded_reset_repeats_the_trajectory() -> None:
    actions = np.random.default_rng(1).uniform(-1, 1, (200, 4)).astype(np.float32)

    def rollout(seed: int) -> tuple[np.ndarray, np.ndarray]:
        env = ReacherEnv()
        obs = [env.reset(seed=seed)[0]]
        rewards = []
        for a in actions:
            o, r, *_ = env.step(a)
            obs.append(o)
            rewards.append(r)
        return np.stack(obs), np.array(rewards)

    obs_a, rew_a = rollout(7)
    obs_b, rew_b = rollout(7)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    obs_c, _ = rollout(8)
    assert not np.array_equal(obs_a[0], obs_c[0])


def test_observations_stay_inside_the_space() -> None:
    env = ReacherEnv()
    space = env.observation_space
    policies: list[Policy] = [
        reference_action,
        _random_policy(0),
        lambda e: np.ones(4, np.float32),  # spin every joint as hard as possible
        lambda e: np.array([-1, 1, -1, 1], np.float32),
    ]
    for seed, policy in enumerate(policies):
        obs, _ = env.reset(seed=seed)
        assert space.contains(obs)
        for _ in range(400):
            obs, *_ = env.step(policy(env))
            assert space.contains(obs), (seed, obs)
        quats = obs[[3, 4, 5, 6]], obs[[16, 17, 18, 19]]
        for q in quats:
            assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-5)
        # layout: elbow = 2 x upper-arm centre, hand = elbow + 2 x (forearm centre - elbow)
        elbow = 2.0 * obs[0:3]
        np.testing.assert_allclose(np.linalg.norm(elbow), 0.5, atol=1e-5)
        np.testing.assert_allclose(obs[29:32], 2.0 * obs[13:16] - elbow, atol=1e-5)
        assert obs[32] == np.float32(env.goal_speed)


@pytest.mark.parametrize(("deviation", "low", "high"), [(0.0, 80.0, 98.0), (0.3, 28.0, 42.0)])
def test_reference_controller_scores_far_above_random(
    deviation: float, low: float, high: float
) -> None:
    # Measured at the time of writing over seeds 1000-1009: reference 89.8 +- 4.1 with
    # the default deviation=0, 36.6 +- 6.3 with deviation=0.3; random 0.0 either way.
    env = ReacherEnv(deviation=deviation)
    ref = [_episode_return(env, reference_action, s, 1000) for s in range(10)]
    rnd = [_episode_return(env, _random_policy(s), s, 1000) for s in range(10)]
    assert low <= np.mean(ref) <= high, ref
    assert np.mean(rnd) <= 1.0, rnd
    assert min(ref) > 10.0 * max(max(rnd), 0.1)


def test_deviation_03_is_the_old_bobbing_goal() -> None:
    env = ReacherEnv(deviation=0.3)
    assert env.bob_amplitude_range == (0.28, 0.32)  # exactly the pre-deviation range
    space = env.observation_space
    assert space.low[28] == np.float32(-0.15 - 0.32 - 1e-4)
    assert space.high[28] == np.float32(0.15 + 0.32 + 1e-4)
    amplitudes = []
    for seed in range(50):
        env.reset(seed=seed)
        amplitudes.append(env.bob_amplitude)
        assert 0.28 <= env.bob_amplitude <= 0.32
        # the amplitude is the 9th number the reset draws (after 4 joint angles,
        # radius, height, speed, direction, phase)
        rng = np.random.default_rng(seed)
        rng.uniform(size=9)
        assert env.bob_amplitude == 0.28 + (0.32 - 0.28) * rng.uniform()
    assert max(amplitudes) - min(amplitudes) > 0.03  # it is drawn, not fixed
    zs = []
    for _ in range(100):
        obs, *_ = env.step(np.zeros(4, np.float32))
        zs.append(obs[28])
    assert max(zs) - min(zs) > 0.4  # it bobs


def test_deviation_0_keeps_the_goal_height_constant() -> None:
    env = gym.make("jamrl/Reacher-v0")  # the default
    assert env.unwrapped.deviation == 0.0
    bobbing = gym.make("jamrl/Reacher-v0", deviation=0.3)
    space = env.observation_space
    assert space.high[28] == np.float32(0.15 + 1e-4)
    assert space.low[28] == np.float32(-0.15 - 1e-4)
    env.action_space.seed(0)
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        other, _ = bobbing.reset(seed=seed)
        z0 = obs[28]
        assert env.unwrapped.bob_amplitude == 0.0
        # the same draws otherwise: same arm, same orbit, same bob frequency and phase
        np.testing.assert_array_equal(obs[:26], other[:26])
        np.testing.assert_array_equal(obs[26:28], other[26:28])
        assert env.unwrapped.bob_frequency == bobbing.unwrapped.bob_frequency
        assert env.unwrapped.bob_phase == bobbing.unwrapped.bob_phase
        assert z0 == np.float32(env.unwrapped.goal_height)
        for _ in range(200):
            obs, *_ = env.step(env.action_space.sample())
            assert obs[28] == z0
            assert space.contains(obs)


def test_deviation_through_the_discrete_registry() -> None:
    env = gym.make("jamrl/ReacherDiscrete-v0", deviation=0.3)
    assert env.unwrapped.deviation == 0.3
    assert env.unwrapped.bob_amplitude_range == (0.28, 0.32)
    assert gym.make("jamrl/ReacherDiscrete-v0").unwrapped.deviation == 0.0


@pytest.mark.parametrize("deviation", [-0.1, float("nan"), float("inf")])
def test_deviation_must_be_non_negative(deviation: float) -> None:
    with pytest.raises(ValueError, match="deviation"):
        ReacherEnv(deviation=deviation)


def test_reference_policy_through_the_registry() -> None:
    env = gym.make("jamrl/Reacher-v0")
    act = reference_policy("jamrl/Reacher-v0")
    assert _episode_return(env, act, seed=0, steps=300) > 3.0
    assert env.action_space.contains(act(env))
    env.close()


def _park_goal(env: ReacherEnv, offset: np.ndarray) -> None:
    """Freeze the goal at the (resting) hand's position plus ``offset``."""
    x, y, z = env.hand_position() + offset
    env.orbit_radius = math.hypot(x, y)
    env.goal_phase = math.atan2(y, x)
    env.goal_speed = 0.0
    env.bob_amplitude = 0.0
    env.goal_height = z


@pytest.mark.parametrize(
    ("offset", "expected"),
    [
        (np.zeros(3), 0.1),
        (np.array([0.0, 0.0, 0.99 * ReacherEnv.goal_radius]), 0.1),
        (np.array([0.0, 0.0, 1.01 * ReacherEnv.goal_radius]), 0.0),
        (np.array([0.6, -0.5, 0.4]), 0.0),
    ],
)
def test_reward_is_exactly_one_tenth_inside_the_goal(offset: np.ndarray, expected: float) -> None:
    env = ReacherEnv()
    env.reset(seed=3)  # the arm starts at rest; zero torque keeps it there (no gravity)
    _park_goal(env, offset)
    still = np.zeros(4, np.float32)
    for _ in range(3):
        obs, reward, *_ = env.step(still)
        assert reward == expected  # exactly 0.1 or 0.0
        np.testing.assert_allclose(obs[26:29] - obs[29:32], offset, atol=1e-6)


def test_render_rgb_array() -> None:
    env = ReacherEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    try:
        frame = env.render()
    except Exception as exc:  # no OpenGL (EGL/OSMesa) on this machine
        pytest.skip(f"MuJoCo cannot render here: {exc!r}")
    assert isinstance(frame, np.ndarray)
    assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank image
    env.close()
    small = ReacherEnv(render_mode="rgb_array", width=64, height=48)
    small.reset(seed=0)
    frame = small.render()
    assert frame is not None and frame.shape == (48, 64, 3)
    small.close()


def test_render_modes_are_checked() -> None:
    with pytest.raises(ValueError, match="rgb_array"):
        ReacherEnv(render_mode="human")
    env = ReacherEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_import_jamrl_does_not_import_mujoco() -> None:
    code = "import sys, jamrl, jamrl.envs; sys.exit('mujoco' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def _replays_bit_for_bit(env_id: str, actions: list, seed: int = 3) -> None:
    """Step ``actions`` from a snapshot, disturb the env, restore, step them again."""
    from jamrl.envs.snapshot import restore_env, snapshot_env

    env = gym.make(env_id)
    env.reset(seed=seed)
    for a in actions[:20]:
        env.step(a)
    snap = snapshot_env(env)
    first = [env.step(a)[:4] for a in actions[20:]]
    env.reset(seed=seed + 1)
    env.step(actions[0])
    for _ in range(2):  # a snapshot can be restored more than once
        restore_env(env, snap)
        again = [env.step(a)[:4] for a in actions[20:]]
        for (o1, r1, t1, u1), (o2, r2, t2, u2) in zip(first, again, strict=True):
            assert np.array_equal(o1, o2) and r1 == r2 and (t1, u1) == (t2, u2)


def test_restore_replays_the_same_steps_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    _replays_bit_for_bit(
        "jamrl/Reacher-v0", [rng.uniform(-1, 1, 4).astype(np.float32) for _ in range(60)]
    )


def test_discrete_variant_restores_bit_for_bit() -> None:
    rng = np.random.default_rng(1)
    _replays_bit_for_bit("jamrl/ReacherDiscrete-v0", [int(rng.integers(81)) for _ in range(60)])


def test_the_env_alone_snapshots_goal_steps_and_rng() -> None:
    from jamrl.envs.reacher import ReacherEnv

    env = ReacherEnv(deviation=0.3)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.ones(4, np.float32))
    state = env.snapshot()
    hand, draw = env.hand_position(), env.np_random.random()
    obs = [env.step(np.full(4, -1.0, np.float32))[0] for _ in range(5)]
    env.reset(seed=1)
    env.restore(state)
    assert np.array_equal(env.hand_position(), hand) and env.np_random.random() == draw
    env.restore(state)
    assert env.steps == 5
    assert all(np.array_equal(o, env.step(np.full(4, -1.0, np.float32))[0]) for o in obs)
