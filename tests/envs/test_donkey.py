"""Tests for ``jamrl/Donkey-v0`` (jamrl.envs.donkey)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import jamrl  # noqa: F401  (registers the scenarios)
from jamrl.envs import reference_policy
from jamrl.envs.donkey import DonkeyEnv, reference_action


def _episode(env: DonkeyEnv, policy, seed: int) -> tuple[float, int]:
    env.reset(seed=seed)
    total, steps = 0.0, 0
    while True:
        _, reward, terminated, truncated, _ = env.step(policy(env))
        total += float(reward)
        steps += 1
        if terminated or truncated:
            return total, steps


@pytest.mark.filterwarnings("ignore:.*alternative render modes")
def test_check_env_passes() -> None:
    env = gym.make("jamrl/Donkey-v0", render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    check_env(DonkeyEnv(throttle=True, render_mode="rgb_array"))


def test_make_gives_the_camera_image() -> None:
    env = gym.make("jamrl/Donkey-v0")
    obs, info = env.reset(seed=0)
    assert obs.shape == (80, 80, 3) and obs.dtype == np.uint8
    assert env.action_space.shape == (1,)
    assert {"cte", "progress", "lap", "track_position", "speed"} <= set(info)
    act = reference_policy("jamrl/Donkey-v0")
    obs, reward, terminated, truncated, _ = env.step(act(env))
    assert 0.0 < reward <= 1e-3 and not terminated and not truncated


def test_seeded_reset_repeats_the_trajectory() -> None:
    def rollout(seed: int) -> tuple[list[np.ndarray], list[float]]:
        env = DonkeyEnv()
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(123)
        frames, rewards = [obs], []
        for _ in range(60):
            obs, reward, terminated, truncated, _ = env.step(
                rng.uniform(-0.3, 0.3, 1).astype(np.float32)
            )
            frames.append(obs)
            rewards.append(reward)
            if terminated or truncated:
                break
        return frames, rewards

    f1, r1 = rollout(5)
    f2, r2 = rollout(5)
    assert r1 == r2
    assert all(np.array_equal(a, b) for a, b in zip(f1, f2, strict=True))


def test_different_seeds_give_different_tracks() -> None:
    env = DonkeyEnv()
    env.reset(seed=1)
    assert env.track is not None
    track1 = env.track.points.copy()
    env.reset(seed=2)
    assert env.track.points.shape != track1.shape or not np.allclose(env.track.points, track1)
    # An unseeded reset keeps the track (as the simulator does); a new_track option redraws it.
    points = env.track.points
    env.reset()
    assert env.track.points is points
    env.reset(options={"new_track": True})
    assert env.track.points is not points
    # track_seed pins one track whatever the reset seed.
    pinned = DonkeyEnv(track_seed=3)
    pinned.reset(seed=10)
    assert pinned.track is not None
    first = pinned.track.points
    pinned.reset(seed=11)
    assert pinned.track.points is first


def test_observations_stay_in_the_space() -> None:
    env = DonkeyEnv(throttle=True)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    for _ in range(300):
        assert env.observation_space.contains(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()


def test_the_image_shows_sky_above_and_road_ahead() -> None:
    env = DonkeyEnv(render_mode="rgb_array", render_size=160)
    obs, _ = env.reset(seed=0)
    top, bottom = obs[0].astype(int), obs[-1].astype(int)
    assert np.all(top[:, 2] > top[:, 1])  # blue sky
    road = np.all(np.abs(bottom - [92, 92, 96]) <= 2, axis=1)
    assert road.mean() > 0.6  # asphalt right in front of the car
    frame = env.render()
    assert frame is not None and frame.shape == (160, 160, 3) and frame.dtype == np.uint8


def test_reference_driver_scores_about_1_2_and_random_far_less() -> None:
    env = DonkeyEnv()
    ref = [_episode(env, reference_action, seed) for seed in range(3)]
    assert all(steps == env.max_episode_steps for _, steps in ref)
    ref_mean = float(np.mean([r for r, _ in ref]))
    # Measured: 1.195 +- 0.012 over seeds 0-19.
    assert 1.15 < ref_mean < 1.25

    rng = np.random.default_rng(0)
    rand = [_episode(env, lambda e: rng.uniform(-1, 1, 1).astype(np.float32), s) for s in range(5)]
    rand_mean = float(np.mean([r for r, _ in rand]))
    # Measured: 0.026 +- 0.016 over seeds 0-19 (the car leaves the road in ~45 steps).
    assert rand_mean < 0.1
    assert ref_mean > 10 * rand_mean


def test_reference_driver_laps_the_track() -> None:
    env = DonkeyEnv()
    env.reset(seed=4)
    info: dict = {}
    for _ in range(env.max_episode_steps):
        _, _, terminated, truncated, info = env.step(reference_action(env))
        assert not terminated
        assert abs(info["cte"]) < 0.5
    assert truncated
    driven = env.fixed_speed * env.dt * env.max_episode_steps
    assert info["progress"] == pytest.approx(driven / info["track_length"], rel=0.05)
    assert info["lap"] == int(info["progress"]) >= 1


def test_throttle_adds_a_second_action_dimension() -> None:
    env = gym.make("jamrl/Donkey-v0", throttle=True)
    assert env.action_space.shape == (2,)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    assert isinstance(unwrapped, DonkeyEnv)
    assert unwrapped.speed == 0.0
    rewards = []
    for _ in range(40):
        steer = reference_action(unwrapped)[0]
        _, reward, _, _, info = env.step(np.array([steer, 1.0], np.float32))
        rewards.append(reward)
    assert info["speed"] > 3.0
    assert rewards[-1] > rewards[0] > 0.0  # the reward grows with speed
    total, steps = _episode(unwrapped, reference_action, 0)
    assert steps == unwrapped.max_episode_steps and total > 1.0


def test_cte_is_zero_on_the_centre_line_and_the_offset_beside_it() -> None:
    env = DonkeyEnv()
    env.reset(seed=7)
    track = env.track
    assert track is not None
    for i in range(0, len(track.points), 97):
        p, n = track.points[i], track.normals[i]
        assert env.cross_track_error(*p) == pytest.approx(0.0, abs=1e-9)
        mid = 0.5 * (p + track.points[(i + 1) % len(track.points)])
        assert env.cross_track_error(*mid) == pytest.approx(0.0, abs=1e-9)
        for offset in (-1.1, -0.4, 0.25, 0.9):
            q = p + offset * n
            assert env.cross_track_error(*q) == pytest.approx(offset, abs=1e-3)
    # The episode's own cte agrees after a step from a displaced pose.
    p, t, n = track.points[50], track.tangents[50], track.normals[50]
    env.set_pose(*(p + 0.5 * n), np.arctan2(t[1], t[0]))
    _, reward, _, _, info = env.step(np.zeros(1, np.float32))
    assert info["cte"] == pytest.approx(env.cross_track_error(env.x, env.y), abs=1e-12)
    assert info["cte"] == pytest.approx(0.5, abs=0.02)
    assert reward == pytest.approx((1 - abs(info["cte"]) / env.max_cte) * 1e-3)


def test_leaving_the_track_terminates_with_minus_one() -> None:
    env = DonkeyEnv()
    env.reset(seed=3)
    track = env.track
    assert track is not None
    p, n = track.points[10], track.normals[10]
    env.set_pose(*p, np.arctan2(n[1], n[0]))  # pointing off the road, to the left
    steps = 0
    while True:
        _, reward, terminated, truncated, info = env.step(np.zeros(1, np.float32))
        steps += 1
        if terminated or steps == 100:
            break
        assert reward > 0.0
    assert terminated and not truncated
    assert abs(info["cte"]) > env.max_cte
    assert reward == -1e-3
    # Straight off the road at 0.15 m a step: out after max_cte / 0.15 steps.
    assert (steps - 1) * env.fixed_speed * env.dt == pytest.approx(env.max_cte, abs=0.2)


def test_truncates_at_its_step_limit() -> None:
    env = DonkeyEnv(max_episode_steps=25)
    env.reset(seed=0)
    for _ in range(24):
        _, _, terminated, truncated, _ = env.step(reference_action(env))
        assert not (terminated or truncated)
    _, _, terminated, truncated, _ = env.step(reference_action(env))
    assert truncated and not terminated


def _replays_bit_for_bit(env_id: str, actions: list, seed: int = 2) -> list:
    """Step ``actions`` from a snapshot, disturb the env (new track), restore, step them again."""
    from jamrl.envs.snapshot import restore_env, snapshot_env

    env = gym.make(env_id)
    env.reset(seed=seed)
    for a in actions[:20]:
        env.step(a)
    snap = snapshot_env(env)
    first = [env.step(a)[:4] for a in actions[20:]]
    env.reset(seed=seed + 1)  # a new track, RNG and step limit
    env.step(actions[0])
    for _ in range(2):  # a snapshot can be restored more than once
        restore_env(env, snap)
        again = [env.step(a)[:4] for a in actions[20:]]
        for (o1, r1, t1, u1), (o2, r2, t2, u2) in zip(first, again, strict=True):
            assert np.array_equal(o1, o2) and r1 == r2 and (t1, u1) == (t2, u2)
    return first


def test_restore_replays_the_same_steps_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-0.3, 0.3, 1).astype(np.float32) for _ in range(60)]
    actions += [np.ones(1, np.float32)] * 40  # steer off the road: the crash replays too
    first = _replays_bit_for_bit("jamrl/Donkey-v0", actions)
    assert any(t for _, _, t, _ in first)


def test_discrete_variant_restores_bit_for_bit() -> None:
    rng = np.random.default_rng(1)
    _replays_bit_for_bit("jamrl/DonkeyDiscrete-v0", [int(rng.integers(3, 6)) for _ in range(70)])


def test_the_env_alone_snapshots_and_restores() -> None:
    env = DonkeyEnv()
    env.reset(seed=0)
    state = env.snapshot()
    track = env.track
    obs = [env.step(reference_action(env))[0] for _ in range(5)]
    env.reset(seed=1)
    assert env.track is not track
    env.restore(state)
    assert env.track is track
    assert all(np.array_equal(o, env.step(reference_action(env))[0]) for o in obs)


def _plain_frame(env: DonkeyEnv) -> np.ndarray:
    """The camera frame computed the straightforward way (np.clip, a strided copy)."""
    cam, m = env._camera, env._map
    lk = env._lookups[cam.size]
    c, s = np.cos(env.heading), np.sin(env.heading)
    wx = (env.x - m.origin[0]) + c * cam.fwd - s * cam.left
    wy = (env.y - m.origin[1]) + s * cam.fwd + c * cam.left
    ix = np.clip((wx * lk.inv_cell).astype(np.intp), 0, lk.xmax)
    iy = np.clip((wy * lk.inv_cell).astype(np.intp), 0, lk.ymax)
    image = cam.sky.copy()
    image[cam.ground_pixels] = m.colours[lk.offset + iy * lk.width + ix]
    return np.ascontiguousarray(image.view(np.uint8).reshape(cam.size, cam.size, 4)[..., :3])


def test_fast_paths_give_the_plain_frames_and_steps() -> None:
    # The step's clips and the renderer's byte gather are written for speed; over
    # 300 random steps (resets included) they give what the plain numpy calls give.
    env = DonkeyEnv()
    obs, _ = env.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(300):
        assert np.array_equal(obs, _plain_frame(env))
        action = rng.uniform(-1.5, 1.5, size=1).astype(np.float32)  # out of range too
        before = (env.x, env.y, env.heading, env.speed)
        obs, _, terminated, truncated, info = env.step(action)
        steer = float(np.clip(action[0], -1.0, 1.0))
        heading = before[2] + before[3] / env.wheelbase * np.tan(steer * env.max_steer) * env.dt
        assert env.heading == (heading + np.pi) % (2.0 * np.pi) - np.pi
        cte, _, _ = env.track.project(env.x, env.y)
        assert info["cte"] == pytest.approx(cte, abs=1e-12)
        if terminated or truncated:
            obs, _ = env.reset()
