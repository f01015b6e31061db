"""Tests for the SQLite results store: idempotent inserts, resume bookkeeping, stats."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from jamrl.experiments.grid import Cell
from jamrl.experiments.store import CellStats, Episode, Store

CELL = Cell("CartPole-v1", "v.zip", "random", "zero", 5, seed=10, episodes=3)


def test_rows_are_keyed_by_cell_and_seed(tmp_path: Path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        assert store.add(CELL, [10, 11], [1.0, 3.0], [2, 4], [10, 20], 1.0, "w") == 2
        assert store.add(CELL, [11, 12], [99.0, 5.0], [0, 1], [30, 40], 1.0, "w") == 1
        assert store.done_seeds(CELL.key) == {10, 11, 12}
        assert [e.ret for e in store.episodes(CELL)] == [1.0, 3.0, 5.0]  # 11 kept its first value
        stats = store.stats(CELL)
    assert stats.n == 3 and stats.mean == pytest.approx(3.0) and stats.std == pytest.approx(2.0)
    assert stats.attack_rate == pytest.approx(7 / 70)
    assert stats.attacks_per_episode == pytest.approx(7 / 3)


def test_a_reopened_store_keeps_everything(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        store.register([CELL])
        store.add(CELL.key, [10], [1.0], [0], [5], 0.5, "w")
        run = store.start_run({"backend": "serial"})
    with Store(path) as store:
        assert store.done_seeds(CELL.key) == {10}
        store.finish_run(run, {"backend": "serial", "wall_seconds": 1.5})
        runs = store.runs()
        config = store.db.execute("SELECT config FROM cells").fetchone()[0]
    assert runs[0]["wall_seconds"] == 1.5 and runs[0]["finished"] is not None
    assert '"timing": "random"' in config


def test_episodes_outside_a_cells_seeds_are_not_its_own(tmp_path: Path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        store.add(CELL, [0, 10, 13], [1.0, 2.0, 3.0], [0, 0, 0], [1, 1, 1], 0.0, "w")
        assert [e.seed for e in store.episodes(CELL)] == [10]


def test_failures_are_recorded_and_cleared_by_success(tmp_path: Path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        store.fail(CELL.key, [10, 11], "VictimError: nope")
        assert store.failures(CELL.key) == ["VictimError: nope"]
        store.add(CELL, [10, 11], [1.0, 2.0], [0, 0], [1, 1], 0.0, "w")
        assert store.failures(CELL.key) == []


def test_a_failed_transaction_adds_nothing(tmp_path: Path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        with pytest.raises(ValueError):  # zip(strict=True): lengths differ
            store.add(CELL, [10, 11], [1.0], [0], [1], 0.0, "w")
        assert store.done_seeds(CELL.key) == set()
        with pytest.raises(sqlite3.Error):
            store.db.execute("INSERT INTO episodes (key) VALUES ('x')")


def test_cell_stats_of_nothing_and_of_one() -> None:
    empty = CellStats.of([])
    assert empty.n == 0 and empty.attack_rate == 0.0
    one = CellStats.of([Episode("k", 0, 4.0, 1, 10, 0.1, 0.1, "w")])
    assert one.mean == 4.0 and one.std == 0.0
