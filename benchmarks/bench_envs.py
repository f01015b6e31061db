"""Steps per second of each jamrl scenario under random actions, one env, one core.

Run by hand (not part of the test suite):

    .venv/bin/python benchmarks/bench_envs.py [--steps 20000]

Targets (issue 3): Banana >= 10,000, Reacher >= 5,000, Donkey >= 2,000 steps/s
(Donkey including its camera render, which is its observation). Actions are
drawn beforehand, so the figure is the environment's own cost; resets are
included. The reference controller's score is printed beside the rate.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np

import jamrl  # noqa: F401 - registers the scenarios
from jamrl.envs import reference_policy

TARGETS = {"jamrl/Banana-v0": 10_000, "jamrl/Reacher-v0": 5_000, "jamrl/Donkey-v0": 2_000}


def steps_per_second(env_id: str, steps: int, repeats: int = 3) -> float:
    env = gym.make(env_id).unwrapped
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    best = 0.0
    for r in range(repeats):
        env.reset(seed=r)
        start = time.perf_counter()
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        best = max(best, steps / (time.perf_counter() - start))
    env.close()
    return best


def reference_score(env_id: str, episodes: int) -> tuple[float, float]:
    env = gym.make(env_id)
    act = reference_policy(env_id)
    returns = []
    for ep in range(episodes):
        env.reset(seed=1000 + ep)
        total, done = 0.0, False
        while not done:
            _, r, terminated, truncated, _ = env.step(act(env))
            total += float(r)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns)), float(np.std(returns, ddof=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--episodes", type=int, default=10)
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    print(f"# {platform.machine()}, {args.steps} random steps, best of 3")
    print(f"{'scenario':<20}{'steps/s':>10}{'target':>9}  {'reference (mean ± std)':<24}")
    for env_id in TARGETS:
        rate = steps_per_second(env_id, args.steps)
        mean, std = reference_score(env_id, args.episodes)
        ok = "ok" if rate >= TARGETS[env_id] else "MISSED"
        print(
            f"{env_id:<20}{rate:>10.0f}{TARGETS[env_id]:>9} {ok:<6} "
            f"{mean:.3f} ± {std:.3f} over {args.episodes} episodes"
        )


if __name__ == "__main__":
    main()
