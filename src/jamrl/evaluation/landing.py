"""``evaluate`` at a per-episode rate, landed on R over the frames actually played.

``AttackSpec("lin", "zero", rate=R)`` lets every episode jam ``round(R T)`` frames; an
episode that ends early (often *because* it was jammed) leaves some unspent, and one far
shorter than T may jam few. ``evaluate_landed`` plays the attack, and when its share of
the frames played lies more than ``rate_search.TOLERANCE`` off R, plays it again on the
same seeds at other per-episode rates (``rate_search.land_many``) and returns the run
closest to R, with every rate it tried.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from jamrl.attack import AttackSpec
from jamrl.evaluation.result import EvalResult
from jamrl.evaluation.rollout import evaluate
from jamrl.timing.rate_search import Try, land_many, landed


@dataclass(frozen=True)
class Landing:
    """How a rated run was landed: its target, the per-episode rate (and the gate's lead,
    None: the default) kept, every try."""

    target: float
    episode_rate: float
    tries: tuple[Try, ...]
    lead: float | None = None

    def to_dict(self) -> dict[str, Any]:
        tries = [{"rate": t.rate, "share": t.share, "lead": t.lead} for t in self.tries]
        return {"target": self.target, "episode_rate": self.episode_rate, "lead": self.lead,
                "tries": tries}  # fmt: skip


def evaluate_landed(
    victim: Any,
    env: Any,
    attack: AttackSpec,
    play: Callable[[AttackSpec, str], EvalResult] | None = None,
    log: Callable[[str], None] | None = None,
    **kwargs: Any,
) -> tuple[EvalResult, Landing]:
    """``evaluate(victim, env, attack, **kwargs)`` landed on the attack's ``rate``.

    Args:
        victim, env, attack, kwargs: as ``evaluate``; ``attack`` must set a ``rate``.
        play: runs one attack (with a label for its progress) instead of ``evaluate``.
        log: told of each search round.

    Returns:
        The run kept (the first one when it lies within a point of the rate) and its
        ``Landing``.
    """
    target = dict(attack.params).get("rate")
    if target is None:
        raise ValueError(f"{attack.label} sets no rate to land on")

    def run(spec: AttackSpec, label: str) -> EvalResult:
        if play is not None:
            return play(spec, label)
        return evaluate(victim, env, spec, **kwargs)

    def at(rate: float, lead: float | None) -> AttackSpec:
        params = {**dict(attack.params), "rate": rate}
        if lead is not None:
            params["lead"] = lead
        return AttackSpec(attack.timing, attack.noise, attack.budget, params)

    first = run(attack, attack.label)
    results: dict[tuple[float, float | None], EvalResult] = {(float(target), None): first}
    horizon = int(first.extra["horizon"])

    def measure(rates: dict[int, tuple[float, float | None]]) -> dict[int, float]:
        ((rate, lead),) = rates.values()
        how = f"per-episode rate {100 * rate:.2f}%" + ("" if lead is None else f", lead {lead:g}")
        results[(rate, lead)] = run(at(rate, lead), f"landing the rate: {how}")
        return {0: results[(rate, lead)].attack_rate}

    (tried,) = land_many([(float(target), first.attack_rate, float(target), horizon)], measure, log)
    pick = landed(float(target), tried)
    kept = results[(pick.rate, pick.lead)]
    return kept, Landing(float(target), pick.rate, tuple(tried), pick.lead)
