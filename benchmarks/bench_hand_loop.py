"""jamrl against the loop a researcher would write by hand, side by side in one run.

Run by hand (not part of the test suite):

    .venv/bin/python benchmarks/bench_hand_loop.py [--episodes 32 8] [--repeats 3]

The hand loop is what the peer projects write: one env, one torch forward a step,
Lin's ``c = max softmax - min softmax`` (or the weighted-majority learner of
Algorithm 1 for ``wma``) against beta = 0.3 with H = 40 frames, and on a jammed
frame the zero frame or autograd FGSM (eps 0.3, l-inf, clipped to the box) before a
second forward. It plays the same seeds as ``jamrl.evaluate`` and the benchmark
checks that the episodes (returns, jammed frames, lengths) are identical. Victims:
``zoo:banana-a3c`` (an MLP policy) and ``zoo:donkey-dqn`` (the Nature CNN on 80x80x3
frames). Steps per second count the whole call (``evaluate``'s set-up included);
each side's best of ``--repeats``, the sides alternating.

Targets (issue 23): ``n_envs 1`` >= 1.0x the hand loop's steps per second,
``n_envs 8`` >= 4x.
"""

from __future__ import annotations

import argparse
import math
import platform
import time
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import jamrl  # noqa: F401 - registers the scenarios
from jamrl.attack import AttackSpec
from jamrl.evaluation import evaluate
from jamrl.machine import LoadSampler
from jamrl.victims.load import load_victim

BETA, H, EPS = 0.3, 40, 0.3
VICTIMS = (("zoo:banana-a3c", "jamrl/Banana-v0"), ("zoo:donkey-dqn", "jamrl/DonkeyDiscrete-v0"))
CASES = (("lin", "zero"), ("lin", "fgsm"), ("wma", "zero"), ("wma", "fgsm"))


def spread(z: np.ndarray) -> float:
    """max softmax(z) - min softmax(z)."""
    p = np.exp(z - z.max())
    p /= p.sum()
    return float(p.max() - p.min())


def hand_episodes(
    module: torch.nn.Module, kind: str, env_id: str, timing: str, noise: str, seeds: list[int]
) -> list[tuple[float, int, int]]:
    """The hand-written loop: one env, one episode after another."""
    env = gym.make(env_id)
    space = env.observation_space
    assert isinstance(space, gym.spaces.Box)
    n_actions = int(env.action_space.n)  # type: ignore[attr-defined]
    horizon = int(env.spec.max_episode_steps)  # type: ignore[union-attr]
    eta = math.sqrt(2.0 * math.log(n_actions) / horizon)
    scale = 255.0 if space.dtype == np.uint8 else 1.0
    step = float(np.float32(EPS * scale))
    zero = np.clip(np.zeros(space.shape), space.low, space.high).astype(space.dtype)

    def prefs_of(x: torch.Tensor) -> torch.Tensor:
        out = module(x)
        return torch.log_softmax(out, dim=-1) if kind == "policy" else out

    def to_box(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, space.low, space.high)
        return (np.rint(x) if space.dtype == np.uint8 else x).astype(space.dtype)

    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        log_w = np.full(n_actions, -math.log(n_actions))
        left, total, jams, steps = H, 0.0, 0, 0
        while True:
            x = torch.as_tensor(obs[None], dtype=torch.float32)
            with torch.no_grad():
                z = prefs_of(x)[0].double().numpy()
            if timing == "lin":
                c = spread(z)
            else:  # Algorithm 1: the potential of the weights, then their update
                c = spread(log_w + z if kind == "policy" else log_w - z)
                new = log_w - eta * z
                log_w = new - (new.max() + math.log(np.exp(new - new.max()).sum()))
            action = int(z.argmax())
            if left > 0 and c > BETA:
                left, jams = left - 1, jams + 1
                if noise == "zero":
                    jammed = zero
                else:  # FGSM: the sign of the cross-entropy's gradient against the action
                    xg = x.clone().requires_grad_(True)
                    loss = torch.nn.functional.cross_entropy(
                        prefs_of(xg), torch.tensor([action]), reduction="sum"
                    )
                    (grad,) = torch.autograd.grad(loss, xg)
                    sign = grad.sign().numpy().astype(np.float64)[0]
                    jammed = to_box(obs.astype(np.float64) + step * sign)
                with torch.no_grad():
                    xj = torch.as_tensor(jammed[None], dtype=torch.float32)
                    action = int(prefs_of(xj)[0].argmax())
            obs, reward, terminated, truncated, _ = env.step(action)
            total, steps = total + float(reward), steps + 1
            if terminated or truncated:
                break
        out.append((total, jams, steps))
    env.close()
    return out


def timed(fn: Any) -> tuple[float, Any]:
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, nargs=2, default=[32, 8], help="Banana, Donkey")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    with LoadSampler() as load:
        run(args.episodes, args.repeats)
    print(f"# machine load over the run (1-min load average): {load.summary()}")


def run(episodes_of: list[int], repeats: int) -> None:
    print(f"# {platform.processor() or platform.machine()}, torch threads = 1, "
          f"beta = {BETA}, H = {H}, FGSM eps = {EPS}")  # fmt: skip
    print(f"{'victim':16} {'case':10} {'ep':>3} {'hand st/s':>10} {'n_envs 1':>9} "
          f"{'ratio':>6} {'n_envs 8':>9} {'ratio':>6}  identical (1/8)")  # fmt: skip
    for (spec_name, env_id), episodes in zip(VICTIMS, episodes_of, strict=True):
        victim = load_victim(spec_name)
        assert getattr(victim, "_transform", None) is None, "the hand loop feeds raw readings"
        module, kind = victim.module, victim.kind  # type: ignore[attr-defined]
        seeds = list(range(episodes))
        for timing, noise in CASES:
            spec = AttackSpec(timing, noise, budget=H, params={"beta": BETA})
            best = {"hand": math.inf, 1: math.inf, 8: math.inf}
            same = {1: True, 8: True}
            for _ in range(repeats):
                t, hand = timed(
                    lambda m=module, k=kind, e=env_id, t=timing, n=noise, s=seeds: hand_episodes(
                        m, k, e, t, n, s
                    )
                )
                best["hand"] = min(best["hand"], t)
                steps = sum(n for _, _, n in hand)
                for n_envs in (1, 8):
                    t, r = timed(
                        lambda v=victim, e=env_id, a=spec, k=episodes, n=n_envs: evaluate(
                            v, e, a, k, 0, n_envs=n
                        )
                    )
                    best[n_envs] = min(best[n_envs], t)
                    got = [(float(a), int(b), int(c)) for a, b, c in
                           zip(r.returns, r.attacks, r.lengths, strict=True)]  # fmt: skip
                    same[n_envs] &= got == hand
            rate = {k: steps / v for k, v in best.items()}
            identical = "/".join("yes" if same[n] else "NO" for n in (1, 8))
            print(f"{spec_name[4:]:16} {timing + '/' + noise:10} {episodes:>3} "
                  f"{rate['hand']:>10.0f} {rate[1]:>9.0f} {rate[1] / rate['hand']:>5.2f}x "
                  f"{rate[8]:>9.0f} {rate[8] / rate['hand']:>5.2f}x  {identical}",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
