"""What a cap on the rate gate's saving would cost (docs/rates.md, "Why not cap the saving").

Run by hand (not part of the test suite):

    .venv/bin/python benchmarks/bench_rate_gate_caps.py [--caps 0 0.01 0.02]

Plays the points of the damage curves that depend on bursts (zero-out, 30 episodes on the
curves' seeds 2020-2049) with the gate of ``ThresholdTiming._spent`` as it is (cap 0) and
with its saving allowance capped at C of the steps played (``min(R W, C (t + 1))``, and at
most ``max(0.5, C (t + 1))`` frames ahead of the pace): a cap of one point holds every
episode within a point of R, and costs the bursts their room. Prints one JSON line a
point: the share of frames played, the mean return, the median episode length.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from jamrl import AttackSpec, evaluate
from jamrl.timing import lin
from jamrl.victims.load import load_victim

POINTS = (
    ("donkey-dqn", "lin", 0.05), ("donkey-dqn", "lin", 0.25), ("donkey-dqn", "lin", 0.5),
    ("donkey-a3c", "lin", 0.25), ("donkey-a3c", "wma", 0.5), ("reacher-dqn", "lin", 0.25),
)  # fmt: skip
ENVS = {"donkey": "jamrl/DonkeyDiscrete-v0", "reacher": "jamrl/ReacherDiscrete-v0"}
ORIGINAL = lin.ThresholdTiming._spent


def capped(cap: float):  # type: ignore[no-untyped-def]
    """``ThresholdTiming._spent`` with its saving allowance capped at ``cap`` of the steps."""

    def spent(self, attack, rows, steps, c, view):  # type: ignore[no-untyped-def]
        if self.rate is None or view is None:
            return ORIGINAL(self, attack, rows, steps, c, view)
        left = self._rate_left[rows]
        remaining = np.minimum(view.remaining, left)
        score = -self.last_gaps if self.last_gaps is not None else c
        done = self._rate_frames - left
        pace = self.rate * (steps + 1)
        ahead = np.minimum(lin.RATE_BURST, np.maximum(0.5, cap * (steps + 1)))
        on_pace = done + 1 <= pace + ahead
        window = np.minimum(lin.RATE_WINDOW, (steps + 1) / 2)
        allowance = np.minimum(self.rate * window, cap * (steps + 1))
        behind = np.maximum(pace - done - allowance, 0.0)
        share = self.rate * (1.0 + behind)
        passed = attack & self._spend.gate(rows, steps, score, remaining, share) & on_pace
        self._rate_left[rows[passed]] -= 1
        return passed

    return spent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--caps", type=float, nargs="+", default=[0.0, 0.01, 0.02])
    ap.add_argument("--episodes", type=int, default=30)
    args = ap.parse_args()
    victims = {name: load_victim(f"zoo:{name}") for name in {p[0] for p in POINTS}}
    for cap in args.caps:
        lin.ThresholdTiming._spent = capped(cap) if cap > 0 else ORIGINAL  # type: ignore[method-assign]
        for name, timing, rate in POINTS:
            start = time.perf_counter()
            spec = AttackSpec(timing, "zero", rate=rate)
            env = ENVS[name.split("-")[0]]
            r = evaluate(victims[name], env, spec, episodes=args.episodes, seed=2020)
            row = {
                "cap": cap, "victim": name, "timing": timing, "rate": rate,
                "share": round(r.attack_rate, 4), "mean_return": round(r.mean_return, 3),
                "median_length": float(np.median(r.lengths)),
                "seconds": round(time.perf_counter() - start, 1),
            }  # fmt: skip
            print(json.dumps(row), flush=True)
    lin.ThresholdTiming._spent = ORIGINAL  # type: ignore[method-assign]


if __name__ == "__main__":
    main()
