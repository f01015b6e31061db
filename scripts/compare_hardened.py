"""Original against hardened victim: clean, and under each attack at matched rates.

    .venv/bin/python scripts/compare_hardened.py [ORIGINAL] [HARDENED] [--env ENV]
        [--adversary zoo:NAME] [--episodes 50] [--seed 20000]

Prints one line per victim x attack: return mean ± std, attack rate, and the paired
difference against the same victim's clean episode of the same seed with its 95%
BCa bootstrap interval (``paired_interval``). Defaults: zoo:banana-dqn against
zoo:banana-dqn-hard on jamrl/Banana-v0, the PEPG adversary transferred from the original.
"""

from __future__ import annotations

import argparse
import json

import jamrl
from jamrl.experiments.damage_curves import paired_interval
from jamrl.specs import load_victim


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("original", nargs="?", default="zoo:banana-dqn")
    ap.add_argument("hardened", nargs="?", default="zoo:banana-dqn-hard")
    ap.add_argument("--env", default="jamrl/Banana-v0")
    ap.add_argument("--adversary", default="zoo:banana-dqn-pepg")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=20_000)
    args = ap.parse_args()
    attacks = [
        ("clean", None),
        ("random/zero/H=40", jamrl.AttackSpec("random", "zero", budget=40)),
        ("lin/zero/rate=0.1", jamrl.AttackSpec("lin", "zero", rate=0.1)),
        ("wma/zero/rate=0.1", jamrl.AttackSpec("wma", "zero", rate=0.1)),
        ("lin/fgsm/rate=0.1", jamrl.AttackSpec("lin", "fgsm", rate=0.1)),
        ("wma/fgsm/rate=0.1", jamrl.AttackSpec("wma", "fgsm", rate=0.1)),
        (
            "pepg/zero/H=40 (transferred)",
            jamrl.AttackSpec("pepg", "zero", budget=40, adversary=args.adversary),
        ),
    ]
    out = {}
    for spec in (args.original, args.hardened):
        victim = load_victim(spec)
        clean = None
        for label, attack in attacks:
            r = jamrl.evaluate(
                victim, args.env, attack, episodes=args.episodes, seed=args.seed, n_envs=5
            )
            clean = clean or r
            diff = r.returns - clean.returns
            low, high = paired_interval(diff)
            out[f"{spec}|{label}"] = {
                "mean": r.mean_return, "std": r.std_return, "rate": r.attack_rate,
                "diff": float(diff.mean()), "low": low, "high": high,
            }  # fmt: skip
            print(
                f"{spec} {label}: {r.mean_return:.2f} ± {r.std_return:.2f}, "
                f"{100 * r.attack_rate:.1f}% attacked, paired diff {diff.mean():+.2f} "
                f"[{low:+.2f}, {high:+.2f}]",
                flush=True,
            )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
