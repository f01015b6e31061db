"""The oracle's cost per step, this search beside the one of an earlier revision, same episodes.

For each victim: the oracle at H = 40, zero-out (its defaults: K = 40, 16 opening plans),
on the same seeds, as of ``--before`` (default 5936a49: each opening plan replayed from the
first step, one after another, one reading per victim call, and the real run searching
every step again) and as it is now (``jamrl.timing.episode_plans``: plans side by side from
the clean episode's states, their readings batched where the batch is bitwise the rows,
the lookahead's simulated episode replayed). It prints CPU milliseconds per step for both,
their ratio, and whether every episode's return and jam count are the same. The two run
alternately, ``--repeats`` times each, and the fastest of each is kept. Targets (issue 23):
at most 5 ms a step on Banana, 50 ms on Donkey.

    .venv/bin/python benchmarks/bench_oracle_batched.py
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_oracle import env_of, oracle_at
from jamrl.attack import AttackSpec
from jamrl.evaluation import evaluate
from jamrl.victims.load import load_victim

TARGETS = {"banana": 5.0, "donkey": 50.0}
EPISODES = {"banana": 2, "reacher": 1, "donkey": 4}
SEED = 20000


def timed(victim: object, env: str, spec: AttackSpec, episodes: int) -> tuple[float, tuple]:
    cpu = time.process_time()
    r = evaluate(victim, env, spec, episodes=episodes, seed=SEED)
    ms = 1000 * (time.process_time() - cpu) / max(1, r.steps)
    return ms, (r.returns.tolist(), r.attacks.tolist(), r.lengths.tolist())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--victims", nargs="+", default=["banana-dqn", "banana-a3c", "reacher-dqn", "donkey-dqn"]
    )
    parser.add_argument("--before", default="5936a49")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    old = oracle_at(args.before)
    print(
        f"# {platform.machine()}, {os.cpu_count()} cores, load average "
        f"{os.getloadavg()[0]:.2f} at start; CPU ms per step, fastest of {args.repeats}"
    )
    print(
        f"{'victim':14s} {'episodes':>8s} {'steps':>6s} {args.before:>9s} {'now':>8s} "
        f"{'ratio':>6s}  same episodes  target"
    )
    for name in args.victims:
        scenario = name.split("-")[0]
        episodes = EPISODES.get(scenario, 2)
        victim, env = load_victim(f"zoo:{name}"), env_of(name)
        evaluate(victim, env, None, episodes=1, seed=SEED)  # warm up
        best = {"old": float("inf"), "new": float("inf")}
        runs = {}
        for _ in range(args.repeats):
            for label, spec in (
                ("old", AttackSpec(old(), "zero", 40)),
                ("new", AttackSpec("oracle", "zero", 40)),
            ):
                ms, episodes_played = timed(victim, env, spec, episodes)
                best[label] = min(best[label], ms)
                runs[label] = episodes_played
        same = runs["old"] == runs["new"]
        steps = sum(runs["new"][2])
        target = TARGETS.get(scenario)
        verdict = (
            "-"
            if target is None
            else f"<= {target:g} ms: " + ("met" if best["new"] <= target else "missed")
        )
        print(
            f"{name:14s} {episodes:8d} {steps:6d} {best['old']:9.2f} {best['new']:8.2f} "
            f"{best['old'] / best['new']:5.2f}x  {'yes' if same else 'NO':13s}  {verdict}",
            flush=True,
        )
    print(f"# load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
