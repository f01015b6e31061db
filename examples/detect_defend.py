"""The shipped detector of zoo:banana-dqn as a defence, and an attacker who knows it.

The victim acts on the predicted frame where the residual detector alarms (mitigation);
the evasive attacker jams only where no detector would alarm, dimming its zero-out
until it stays quiet. Ten 100-step episodes of each, on the same seeds.
"""

from __future__ import annotations

import numpy as np

from jamrl.attack import AttackSpec
from jamrl.detect import load_detector, watch
from jamrl.detect.adaptive import evasive_spec
from jamrl.victims.load import load_victim

ENV, VICTIM, T = "jamrl/Banana-v0", "zoo:banana-dqn", 100
victim = load_victim(VICTIM)
trained = load_detector("zoo:banana-dqn-detector", VICTIM, ENV)  # refused for another victim
attack = AttackSpec("random", "zero", budget=30)


def mean_return(spec: AttackSpec | None, defended: bool = False) -> float:
    mitigator = trained.mitigator(victim, "residual") if defended else None
    run = watch(victim, ENV, [], spec, episodes=10, seed=0, horizon=T, mitigate=mitigator)
    return float(np.mean(run.returns))


print(f"clean {mean_return(None):.2f}, {attack.label} {mean_return(attack):.2f}, "
      f"defended {mean_return(attack, defended=True):.2f}")  # fmt: skip
key = lambda name: "foresight" if name.startswith("foresight") else name  # noqa: E731
copies = [(d, trained.thresholds[key(d.name)]) for d in trained.detectors(victim)]
evasive = evasive_spec(attack, copies, scales=(1.0, 0.5, 0.25, 0.1))
run = watch(victim, ENV, trained.detectors(victim), evasive, episodes=10, seed=0, horizon=T)
print(f"evasive: {100 * run.attack_rate:.1f}% of frames jammed (at mean scale "
      f"{np.mean(evasive.timing.used):.2f}), return {run.returns.mean():.2f}")  # fmt: skip
