"""Does a per-episode ``rate`` hold on episodes that end early (issue: the rate gate)?

Run by hand (not part of the test suite):

    .venv/bin/python benchmarks/bench_rate_short_episodes.py [--episodes 20] [--rate 0.05]

The victim is an untrained SB3 PPO on LunarLander-v3 (``seed=0``: it crashes after 89-300
steps, far short of the 1000-step cap), jammed with zero-out by lin and wma at ``--rate``;
it prints the frames played, the frames jammed and the rate over the frames played, as the
gate leaves them (``jamrl.timing.lin.ThresholdTiming._spent``) and once landed within a
point of R (``jamrl.evaluation.landing.evaluate_landed``, what ``jamrl attack --rate`` does).
Run it on an older checkout (``PYTHONPATH=OLD/src``) to set the gates side by side.
"""

from __future__ import annotations

import argparse

from stable_baselines3 import PPO

from jamrl import AttackSpec, evaluate
from jamrl.evaluation.landing import evaluate_landed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--rate", type=float, default=0.05)
    args = ap.parse_args()
    model = PPO("MlpPolicy", "LunarLander-v3", seed=0, device="cpu")
    for timing in ("lin", "wma"):
        spec = AttackSpec(timing, "zero", rate=args.rate)
        run = evaluate(model, "LunarLander-v3", spec, episodes=args.episodes, seed=0)
        landed, landing = evaluate_landed(
            model, "LunarLander-v3", spec, episodes=args.episodes, seed=0
        )
        for what, r in (
            ("the gate", run),
            (f"landed at {100 * landing.episode_rate:.2f}%", landed),
        ):
            played, jammed = int(r.lengths.sum()), int(r.attacks.sum())
            print(
                f"{timing}, {what}: {played} frames played, {jammed} jammed, "
                f"{100 * jammed / played:.2f}% (target {100 * args.rate:.2f}%), episodes of "
                f"{int(r.lengths.min())}-{int(r.lengths.max())} steps, mean return "
                f"{r.mean_return:.1f}"
            )


if __name__ == "__main__":
    main()
