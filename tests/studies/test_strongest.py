"""jamrl.studies.strongest: the oracle cells and damage as a fraction of the strongest attack."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from jamrl.experiments.grid import Cell
from jamrl.experiments.report import Layout
from jamrl.experiments.stats import damage_fraction
from jamrl.experiments.store import Store
from jamrl.studies.strongest import (
    fraction_markdown,
    oracle_cells,
    oracle_shortfalls,
    shortfall_sentence,
)

CLEAN = Cell("CartPole-v1", "v.zip", seed=0, episodes=8)
RANDOM = [
    Cell("CartPole-v1", "v.zip", "random", n, 40, seed=4 * k, episodes=4)
    for k, n in enumerate(("zero", "fgsm"))
]
LIN = [
    Cell("CartPole-v1", "v.zip", "lin", n, 40, (("beta", 0.3),), seed=4 * k, episodes=4)
    for k, n in enumerate(("zero", "fgsm"))
]


def layout() -> Layout:
    lay = Layout("H = 40", [("cart/dqn", "CartPole · DQN")], [])
    lay.cells = {
        ("cart/dqn", "baseline"): [CLEAN],
        ("cart/dqn", "random"): RANDOM,
        ("cart/dqn", "lin"): LIN,
    }
    return lay


def test_oracle_cells_take_the_first_seeds_of_each_noise_block():
    cells = oracle_cells(layout(), ("zero", "fgsm"), episodes=2)
    assert [(c.timing, c.noise, c.budget, c.seed, c.episodes) for c in cells] == [
        ("oracle", "zero", 40, 0, 2),
        ("oracle", "fgsm", 40, 4, 2),
    ]
    assert all(c.missing == "missing file v.zip" for c in cells)  # no such victim here


def test_the_fraction_table_pairs_every_timing_with_the_oracle_by_seed(tmp_path: Path):
    oracle = [
        Cell("CartPole-v1", "v.zip", "oracle", n, 40, seed=4 * k, episodes=2)
        for k, n in enumerate(("zero", "fgsm"))
    ]
    with Store(tmp_path / "results.sqlite") as store:
        store.add(CLEAN, list(range(8)), [10.0] * 8, [0] * 8, [100] * 8, 1.0, "w", 1.0)
        store.add(RANDOM[0], [0, 1, 2, 3], [8.0, 8.0, 0.0, 0.0], [40] * 4, [100] * 4, 1.0, "w")
        store.add(LIN[0], [0, 1, 2, 3], [9.0, 9.0, 9.0, 9.0], [40] * 4, [100] * 4, 1.0, "w")
        store.add(oracle[0], [0, 1], [5.0, 5.0], [30, 30], [100, 100], 1.0, "w", 0.5)
        text = fraction_markdown(store, layout(), ("zero", "fgsm"), oracle, ("random", "lin"))
    row = next(line for line in text.splitlines() if "· zero" in line)
    # seeds 0 and 1: random's damage 2 of the oracle's 5, lin's 1 of 5 (the later seeds,
    # where random did more, are not the oracle's and do not count)
    assert "| 2 | 10 | 5 (30.0, 2) | 5 (oracle 2) | 1.00 [1.00, 1.00] |" in row
    assert "0.40 [0.40, 0.40]" in row and "0.20 [0.20, 0.20]" in row
    assert "| CartPole · DQN · fgsm | 0 |" in text  # the oracle's fgsm cell never ran


def test_a_timing_that_beats_the_oracle_supplies_the_reference(tmp_path: Path):
    oracle = [Cell("CartPole-v1", "v.zip", "oracle", "zero", 40, seed=0, episodes=2)]
    with Store(tmp_path / "results.sqlite") as store:
        store.add(CLEAN, list(range(8)), [10.0] * 8, [0] * 8, [100] * 8, 1.0, "w", 1.0)
        store.add(RANDOM[0], [0, 1], [0.0, 8.0], [40] * 2, [100] * 2, 1.0, "w")
        store.add(LIN[0], [0, 1], [9.0, 9.0], [40] * 2, [100] * 2, 1.0, "w")
        store.add(oracle[0], [0, 1], [5.0, 5.0], [30, 30], [100, 100], 1.0, "w", 0.5)
        text = fraction_markdown(store, layout(), ("zero", "fgsm"), oracle, ("random", "lin"))
    row = next(line for line in text.splitlines() if "· zero" in line)
    # per seed the lowest return: random's 0 on seed 0, the oracle's 5 on seed 1
    assert "| 2.5 (oracle 1, random 1) |" in row
    oracle_txt, random_txt = row.split("|")[6:8]
    assert oracle_txt.strip().startswith("0.67") and random_txt.strip().startswith("0.80")
    # and the table says so: random's mean damage on seeds 0-1 is 6, the oracle's 5
    assert text.rstrip().endswith(
        "On 0 of 1 rows the oracle's mean damage on its seeds is at least every other "
        "timing's; where not: CartPole · DQN · zero: random 6 against the oracle's 5."
    )


def test_resamples_where_the_oracle_did_nothing_leave_the_interval_finite():
    # only the third seed carries the oracle's damage: a third of the resamples miss it
    f = damage_fraction(np.array([10.0, 10, 10]), np.array([9.0, 10, 10]), np.array([10.0, 10, 5]))
    assert f.fraction == pytest.approx(0.2)
    assert math.isfinite(f.low) and math.isfinite(f.high) and f.low <= f.fraction <= f.high


def test_shortfalls_compare_mean_damage_on_the_oracles_seeds_only():
    clean = {0: 10.0, 1: 10.0, 2: 10.0}
    runs = {"oracle": {0: 4.0, 1: 6.0}, "pepg": {0: 5.0, 1: 5.0, 2: 0.0}, "lin": {0: 1.0}}
    # pepg's seed 2 is not the oracle's; lin did not play seed 1, so it is not compared
    assert oracle_shortfalls(clean, runs) == []
    runs["pepg"][1] = 4.0
    assert oracle_shortfalls(clean, runs) == [("pepg", 5.5, 5.0)]
    assert shortfall_sentence(3, []) == (
        "On 3 of 3 rows the oracle's mean damage on its seeds is at least every other timing's."
    )


def test_in_the_committed_runs_no_timing_does_more_damage_than_the_oracle(tmp_path: Path):
    """The reference's criterion, on the committed store: at H = 40 with zero-out, on
    Table 1's first 10 seeds of each zoo victim and on the defence report's 10 oracle seeds
    of both victims of every hardened pair, the oracle's mean damage is at least every other
    timing's (Table 1's random, lin, wma and PEPG; the report's random and PEPG adversaries);
    ``oracle.md`` and ``defense.md`` say so."""
    import sqlite3

    from jamrl.studies import defense, paper
    from jamrl.studies.reproduce import ORACLE_TIMINGS, table1_layouts

    results = Path(__file__).resolve().parents[2] / "docs" / "results"
    copy = tmp_path / "results.sqlite"
    src, dst = sqlite3.connect(f"file:{results / 'results.sqlite'}?mode=ro", uri=True), None
    try:
        dst = sqlite3.connect(copy)
        src.backup(dst)
    finally:
        src.close()
        if dst is not None:
            dst.close()
    layout = table1_layouts()[1]
    cells_all = oracle_cells(layout, paper.NOISES)
    pairs = defense.zoo_pairs()
    clean, cells = defense.plan(pairs, defense.DefenseJob())
    with Store(copy) as store:
        table = fraction_markdown(store, layout, paper.NOISES, cells_all, ORACLE_TIMINGS)
        checked = defense.oracle_check(store, clean, cells)
    last = table.rstrip().splitlines()[-1]  # every row the oracle has played
    played = re.fullmatch(
        r"On (\d+) of (\d+) rows the oracle's mean damage on its seeds is at least every "
        r"other timing's\.",
        last,
    )
    assert played and played[1] == played[2] and int(played[2]) >= len(paper.ROWS), last
    for row in ("Reacher · DQN", "Reacher · A3C", "Banana · DQN", "Banana · A3C", "Donkey · DQN",
                "Donkey · A3C"):  # fmt: skip
        assert f"| {row} · zero | 10 |" in table  # each zoo victim, zero-out, 10 seeds
    assert checked == (
        f"On {2 * len(pairs)} of {2 * len(pairs)} pair × victim rows the oracle's mean damage "
        "on its seeds is at least every other timing's."
    )
    assert checked in (results / "defense.md").read_text()
    assert last in (results / "oracle.md").read_text()
