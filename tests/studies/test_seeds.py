"""Tests for ``studies.seeds``: Table 1 on every training seed, aggregated as rliable does."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from jamrl.experiments.store import Store
from jamrl.studies import paper
from jamrl.studies import seeds as s

NAMES = ["banana-dqn", "banana-dqn-s1", "banana-dqn-s3", "banana-a3c", "banana-dqn-hard"]


def test_the_zoos_seed_entries_are_found_and_seed_0_is_the_plain_name() -> None:
    assert s.training_seeds("banana", "dqn", NAMES) == [0, 1, 3]
    assert s.training_seeds("reacher", "a3c", NAMES) == []
    assert s.seed_victim("banana", "dqn", 0) == "zoo:banana-dqn"
    assert s.seed_victim("banana", "dqn", 3) == "zoo:banana-dqn-s3"
    assert s.training_seeds("banana", "a3c")[:3] == [0, 1, 2]  # the shipped zoo


def test_each_seed_plays_table_1_with_seed_0s_adversary() -> None:
    layouts = s.seed_layouts(4, NAMES)
    assert sorted(layouts) == [0, 1, 3]
    assert [r for r, _ in layouts[3].rows] == ["banana/dqn"]
    assert {r for r, _ in layouts[0].rows} == {"banana/dqn", "banana/a3c"}
    pepg = layouts[3].cells[("banana/dqn", "pepg")]
    assert {c.victim for c in pepg} == {"zoo:banana-dqn-s3"}
    assert {str(c.param("adversary")) for c in pepg} == {"zoo:banana-dqn-pepg"}  # transfer
    # the same episode seeds on every training seed, so the networks meet the same episodes
    for k in (1, 3):
        for pos, cells in layouts[k].cells.items():
            assert [c.seed for c in cells] == [c.seed for c in layouts[0].cells[pos]]


def test_the_aggregate_pools_seed_by_episode_and_keeps_each_seeds_row(tmp_path: Path) -> None:
    layouts = s.seed_layouts(12, ["banana-dqn", "banana-dqn-s1"])
    rng = np.random.default_rng(0)
    damage = {0: rng.normal(3.0, 1.0, 12), 1: rng.normal(1.0, 1.0, 12)}
    with Store(tmp_path / "s.sqlite") as store:
        cells = [c for lay in layouts.values() for c in lay.all_cells()]
        store.register(cells)
        for seed, lay in layouts.items():
            (base,) = lay.cells[("banana/dqn", "baseline")]
            seeds = list(range(base.seed, base.seed + base.episodes))
            store.add(
                base, seeds, [10.0] * len(seeds), [0] * len(seeds), [300] * len(seeds), 1.0, "w"
            )
            for column, _ in paper.COLUMNS[1:]:
                for cell in lay.cells[("banana/dqn", column)]:
                    ret = (10.0 - damage[seed]).tolist()
                    eps = list(range(cell.seed, cell.seed + cell.episodes))
                    store.add(cell, eps, ret, [30] * 12, [300] * 12, 1.0, "w")
        rows = s.aggregate(store, layouts)
        assert s.aggregate(store, layouts) == rows  # the same resamples on every call
    mine = [r for r in rows if (r.row, r.timing, r.noise) == ("banana/dqn", "lin", "zero")]
    assert [r.seed for r in mine] == ["all (0, 1)", "0", "1"]
    pooled, zero, one = mine
    both = np.concatenate([damage[0], damage[1]])
    assert pooled.episodes == 24 and pooled.attack_rate == pytest.approx(0.1)
    assert pooled.damage == pytest.approx(both.mean())
    assert pooled.iqm == pytest.approx(stats.trim_mean(both, 0.25), abs=0.05)
    assert pooled.damage_low < pooled.damage < pooled.damage_high
    assert zero.damage == pytest.approx(damage[0].mean()) and zero.iqm is None
    assert one.damage_high < zero.damage_low  # two networks, clearly apart
    md = s.markdown(rows)
    assert "| banana/dqn · lin · zero | all (0, 1) | 24 | 10.0% |" in md
    assert "| banana/dqn · zero |" in md


def test_a_retrained_adversary_pairs_with_seed_0s_on_the_same_episodes() -> None:
    names = [*NAMES, "banana-dqn-pepg", "banana-dqn-s1-pepg"]
    layouts = s.seed_layouts(4, names)
    (pair,) = s.transfer_pairs(layouts, 4, names)  # seed 3 has no retrained adversary
    assert (pair.row, pair.seed) == ("banana/dqn", 1)
    cells = (pair.transferred, pair.retrained, pair.reference)
    assert [c.victim for c in cells] == ["zoo:banana-dqn-s1", "zoo:banana-dqn-s1", "zoo:banana-dqn"]
    assert [c.param("adversary") for c in cells] == [
        "zoo:banana-dqn-pepg", "zoo:banana-dqn-s1-pepg", "zoo:banana-dqn-pepg",
    ]  # fmt: skip
    assert {(c.timing, c.noise, c.budget) for c in cells} == {("pepg", "zero", paper.H)}
    zero = layouts[1].cells[("banana/dqn", "random")][paper.NOISES.index("zero")]
    assert {(c.seed, c.episodes) for c in cells} == {(zero.seed, zero.episodes)}  # twins
    assert s.transfer_pairs(layouts, 4, NAMES) == []  # none retrained, no table


def test_a_damage_says_all_equal_or_no_interval_instead_of_a_degenerate_bracket() -> None:
    row = s.SeedRow("banana/dqn", "lin", "zero", "all (0, 1)", 30, 0.0, 0.0, 0.0, 0.0)
    assert replace(row, note="all equal").damage_text() == "+0.00 (all 30 equal)"
    few = replace(row, episodes=4, damage=-1.5, damage_low=math.nan, damage_high=math.nan)
    assert replace(few, note="no interval").damage_text() == "-1.50 (n = 4, no interval)"
    spread = replace(row, damage=-1.5, damage_low=-2.0, damage_high=-1.0)
    assert spread.damage_text() == "-1.50 [-2.00, -1.00]"
