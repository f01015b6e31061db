"""jamrl.studies.hardening_seeds: a hardening gain set beside its second training seed's."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from jamrl.studies import defense as d
from jamrl.studies import hardening_seeds as hs

FIRST = d.DefensePair("zoo:o", "zoo:o-hard", "CartPole-v1")
SECOND = d.DefensePair("zoo:o", "zoo:o-hard-s1", "CartPole-v1")


def _point(pair: str, attack: str, robust: float) -> d.DefensePoint:
    """A hardened row whose 12 seed-paired robustness values lie within 0.1 of ``robust``."""
    pairs = tuple(robust + 0.1 * x for x in np.linspace(-1, 1, 12))
    return d.DefensePoint(
        pair,
        "hardened",
        attack,
        attack.split("/")[0],
        "zero",
        None,
        achieved_rate=0.1,
        episodes=12,
        mean_return=1.0,
        std_return=0.5,
        clean_return=2.0,
        damage=-0.5,
        damage_low=-0.9,
        damage_high=-0.1,
        gain=robust,
        gain_low=robust - 0.1,
        gain_high=robust + 0.1,
        robustness=robust,
        robustness_low=robust - 0.1,
        robustness_high=robust + 0.1,
        robustness_pairs=pairs,
    )


def _judge(points: list[d.DefensePoint]) -> Callable[[str], hs.Judgement]:
    """The defence report's judgement of a pair, as ``run_defense`` hands it over."""
    pairs = {p.label: p for p in (FIRST, SECOND)}

    def judge(label: str) -> hs.Judgement:
        v = d.verdict(points, pairs[label])
        return d.OUTCOMES[v.outcome], v.signs

    return judge


def test_the_second_seed_is_found_by_its_name_and_judged_beside_the_first() -> None:
    assert hs.replicas(["o-hard-s1"]) == []  # no first seed among the pairs
    attacks = ("random/zero/H=40", "lin/zero/rate=0.1", d.PEPG_ADAPTIVE)
    points = [_point("o-hard", a, r) for a, r in zip(attacks, (1.0, 1.0, 0.6), strict=True)]
    points += [_point("o-hard-s1", a, r) for a, r in zip(attacks, (1.0, -1.0, 0.0), strict=True)]
    text = hs.markdown(["o-hard", "o-hard-s1"], _judge(points))
    row = next(line for line in text.splitlines() if line.startswith("| o-hard "))
    assert row == (
        "| o-hard (seed 1: o-hard-s1) | takes damage away under adaptive attacks too | "
        "buys nothing | 3 | 3 / 1 / 1 | 0 / 1 / 0 | no |"
    )
    same = [replace(p, pair="o-hard-s1") for p in points[:3]]
    row = next(r for r in hs.markdown(["o-hard", "o-hard-s1"], _judge([*points[:3], *same]))
               .splitlines() if r.startswith("| o-hard "))  # fmt: skip
    assert row.endswith("| 3 / 3 / 3 | 0 / 0 / 0 | yes |")
    assert hs.markdown(["o-hard"], _judge(points)) == ""  # no second seed: no section
