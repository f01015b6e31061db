"""What one ``evaluate`` call costs before its first step, after the first call in a process.

Run by hand (not part of the test suite):

    .venv/bin/python benchmarks/bench_fixed_cost.py [--calls 20]

Each call plays one episode cut at one step (``horizon=1``), so what it measures is the
call's set-up (checking the arguments, building and probing the env, preparing the
victim, building the attacker, resetting), plus one step. Beside it, the pieces a hand
loop pays too: ``gym.make`` and one seeded ``reset``; the difference is jamrl's own
overhead. Median and max over ``--calls`` calls, the first call of each case left out.

Target (issue 23): <= 50 ms a call after the first.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import torch

import jamrl  # noqa: F401 - registers the scenarios
from jamrl.attack import AttackSpec
from jamrl.evaluation import evaluate
from jamrl.machine import LoadSampler
from jamrl.victims.load import load_victim

CASES = (
    ("zoo:banana-dqn", "jamrl/Banana-v0"),
    ("zoo:reacher-dqn", "jamrl/ReacherDiscrete-v0"),
    ("zoo:donkey-dqn", "jamrl/DonkeyDiscrete-v0"),
)
ATTACKS = (None, AttackSpec("lin", "zero", rate=0.1), AttackSpec("wma", "fgsm", budget=40))


def ms(fn: object, calls: int) -> tuple[float, float]:
    """Median and max wall time of ``fn()`` in ms over ``calls`` calls after a first one."""
    fn()  # type: ignore[operator]
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(1e3 * (time.perf_counter() - start))
    return statistics.median(times), max(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"{'victim':14} {'attack':16} {'evaluate ms (max)':>18} {'make+reset ms':>14} "
          f"{'jamrl own ms':>12}")  # fmt: skip
    with LoadSampler(period=10) as load:
        for spec, env_id in CASES:
            victim = load_victim(spec)

            def hand(e: str = env_id) -> None:
                env = gym.make(e)
                env.reset(seed=0)
                env.close()

            base, _ = ms(hand, args.calls)
            for attack in ATTACKS:
                med, top = ms(
                    lambda v=victim, e=env_id, a=attack: evaluate(v, e, a, 1, 0, horizon=1),
                    args.calls,
                )
                label = "clean" if attack is None else attack.label
                print(f"{spec[4:]:14} {label:16} {med:>11.1f} ({top:>4.0f}) {base:>14.1f} "
                      f"{med - base:>12.1f}", flush=True)  # fmt: skip
    print(f"# machine load (1-min load average): {load.summary()}")


if __name__ == "__main__":
    main()
