"""jamrl.studies.seed_curves: the damage curves' cells on every training seed, aggregated."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from jamrl.experiments.store import Store
from jamrl.studies import damage_curves
from jamrl.studies import seed_curves as sc

JOB = replace(sc.SEED_CURVES, victims=("banana-dqn",), rates=(0.05, 0.10), episodes=4)
NAMES = ["banana-dqn", "banana-dqn-s1", "banana-dqn-hard"]


def test_every_training_seed_plays_the_curves_cells_and_seed_0_reuses_the_curves_own():
    plans = sc.plan(JOB, 2020, NAMES)
    assert [(p.label, p.seed, p.clean.victim) for p in plans] == [
        ("banana-dqn", 0, "zoo:banana-dqn"),
        ("banana-dqn", 1, "zoo:banana-dqn-s1"),
    ]
    # seed 0: the same cells (keys) as the damage curves' own run, the always point aside
    variants = damage_curves.noise_variants(JOB.noises, JOB.eps)
    clean, points = damage_curves.plan(
        {"banana-dqn": ("zoo:banana-dqn", "jamrl/Banana-v0")}, variants, 4, 2020, JOB.rates
    )
    assert plans[0].clean.key == clean["banana-dqn"].key
    assert [q.cell.key for q in plans[0].points] == [
        p.cell.key for p in points if p.timing != "always"
    ]
    assert {(q.timing, q.target_rate) for q in plans[1].points} == {
        (t, r) for t in ("random", "lin", "wma") for r in (0.05, 0.10)
    }
    assert len(sc.cells(plans)) == 2 * (1 + 6)


def _fill(store: Store, plans: list[sc.SeedCurves]) -> None:
    """Clean returns 10 on every seed; an attacked one 10 - (seed + 1) * k for the k-th
    point, at 5% of 100 steps attacked, each point's four episodes in 0.25 s of CPU."""
    seeds = list(range(2020, 2024))
    for p in plans:
        store.add(p.clean, seeds, [10.0] * 4, [0] * 4, [100] * 4, 1.0, "w", 0.5)
        for k, q in enumerate(p.points):
            got = [10.0 - (p.seed + 1) * k - i for i in range(4)]
            store.add(q.cell, seeds, got, [5] * 4, [100] * 4, 1.0, "w", 0.25)


def test_the_aggregate_pairs_each_episode_with_its_clean_twin_per_seed(tmp_path: Path):
    plans = sc.plan(JOB, 2020, NAMES)
    with Store(tmp_path / "s.sqlite") as store:
        _fill(store, plans)
        rows = sc.aggregate(store, plans)
        files, text = sc.write(store, plans, tmp_path)
    by = {(r.row, r.timing, r.seed): r for r in rows}
    last = plans[0].points[-1]  # wma at 10%, the 6th point: damage (seed + 1) * 5 + i
    assert last.timing == "wma" and last.target_rate == 0.10
    zero = by[("banana-dqn · 10%", "wma", "0")]
    one = by[("banana-dqn · 10%", "wma", "1")]
    assert (zero.damage, one.damage) == (pytest.approx(5 + 1.5), pytest.approx(10 + 1.5))
    agg = by[("banana-dqn · 10%", "wma", "all (0, 1)")]
    assert agg.episodes == 8 and agg.damage == pytest.approx(np.mean([6.5, 11.5]))
    assert agg.damage_low < agg.damage < agg.damage_high and agg.iqm is not None
    assert zero.note == "no interval" and agg.attack_rate == pytest.approx(0.05)
    assert "| banana-dqn · 10% · zero | wma on every seed (0, 1) |" in text
    assert "| banana-dqn · 10% · wma · zero | all (0, 1) | 8 | 5.0% |" in text
    assert "took 2 s of worker CPU time" in text  # seed 1's six points, 0.25 s each
    assert files["seeds_curves_png"].stat().st_size > 10_000
    assert len(files["seeds_curves_csv"].read_text().splitlines()) == len(rows) + 1
