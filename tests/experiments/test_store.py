"""Tests for the SQLite results store: idempotent inserts, resume bookkeeping, stats."""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from jamrl.experiments.grid import Cell
from jamrl.experiments.store import CellStats, Store, StoredEpisode, StoreError

SCHEMA_BEFORE_BUILDS = """
CREATE TABLE IF NOT EXISTS cells (
    key TEXT PRIMARY KEY,
    config TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS episodes (
    key TEXT NOT NULL REFERENCES cells(key),
    seed INTEGER NOT NULL,
    return REAL NOT NULL,
    attacks INTEGER NOT NULL,
    steps INTEGER NOT NULL,
    seconds REAL NOT NULL,
    cpu_seconds REAL NOT NULL,
    worker TEXT NOT NULL,
    PRIMARY KEY (key, seed)
);
CREATE TABLE IF NOT EXISTS failures (
    key TEXT NOT NULL,
    seed INTEGER NOT NULL,
    message TEXT NOT NULL,
    PRIMARY KEY (key, seed)
);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    started REAL NOT NULL,
    finished REAL,
    info TEXT NOT NULL
);
"""
"""The schema of a store written before builds were recorded (jamrl at d282804)."""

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
        assert {s: e.ret for s, e in store.by_seed(CELL).items()} == {10: 2.0}


def test_failures_are_recorded_and_cleared_by_success(tmp_path: Path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        store.fail(CELL.key, [10, 11], "VictimError: nope")
        assert store.failures(CELL.key) == ["VictimError: nope"]
        store.add(CELL, [10, 11], [1.0, 2.0], [0, 0], [1, 1], 0.0, "w")
        assert store.failures(CELL.key) == []


def snapshot(db: sqlite3.Connection) -> dict[str, list[tuple[Any, ...]]]:
    """Every row of every table, sorted: what the store holds, as ``db`` sees it."""
    tables = [r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
    return {t: sorted(db.execute(f"SELECT * FROM {t}"), key=repr) for t in sorted(tables)}


OTHER = Cell("CartPole-v1", "v.zip", "lin", "zero", 5, seed=10, episodes=3)

# (name, trigger that fails one statement part-way through a transaction, the write)
FAILING_WRITES: list[tuple[str, str, Callable[[Store], Any]]] = [
    (
        "the third episode row of a new cell",
        "BEFORE INSERT ON episodes WHEN NEW.seed = 12",
        lambda s: s.add(OTHER, [10, 11, 12], [1.0, 2.0, 3.0], [0, 0, 0], [5, 5, 5], 1.0, "w"),
    ),
    (
        "clearing the failures, after the episodes went in",
        "BEFORE DELETE ON failures",
        lambda s: s.add(CELL, [11, 12], [2.0, 3.0], [1, 1], [5, 5], 1.0, "w"),
    ),
    (
        "the second of two failure records",
        "BEFORE INSERT ON failures WHEN NEW.seed = 12",
        lambda s: s.fail(CELL.key, [11, 12], "RuntimeError: again"),
    ),
    (
        "a cell's registration",
        "BEFORE INSERT ON cells WHEN NEW.config LIKE '%boom%'",
        lambda s: s.register([OTHER, Cell("CartPole-v1", "boom", "random", "zero")]),
    ),
]


@pytest.mark.parametrize(
    ("trigger", "write"), [w[1:] for w in FAILING_WRITES], ids=[w[0] for w in FAILING_WRITES]
)
def test_a_write_failing_inside_its_transaction_is_rolled_back(
    tmp_path: Path, trigger: str, write: Callable[[Store], Any]
) -> None:
    path = tmp_path / "s.sqlite"
    with Store(path) as store:
        store.add(CELL, [10], [1.0], [0], [5], 0.5, "w")
        store.fail(CELL.key, [11, 12], "RuntimeError: first")
        before = snapshot(store.db)
        assert before["episodes"] and before["failures"] and before["cells"]
        # A real failure inside SQLite: RAISE(ABORT) undoes only its own statement,
        # so whatever the transaction wrote before it stays unless the store rolls back.
        store.db.execute(f"CREATE TRIGGER boom {trigger} BEGIN SELECT RAISE(ABORT, 'boom'); END")
        store.db.commit()
        with pytest.raises(sqlite3.IntegrityError, match="boom"):
            write(store)
        assert not store.db.in_transaction
        assert snapshot(store.db) == before  # exactly what it held, nothing more or less
        with sqlite3.connect(path) as other:  # and so does the file
            assert snapshot(other) == before

        store.db.execute("DROP TRIGGER boom")
        store.db.commit()
        write(store)  # the same write goes through now: the store is still usable
        assert snapshot(store.db) != before
        assert store.add(CELL, [13], [4.0], [0], [5], 0.5, "w") == 1
        final = snapshot(store.db)
    with Store(path) as store:  # and what it committed is in the file
        assert snapshot(store.db) == final
        assert 13 in store.done_seeds(CELL.key)


def test_mismatched_lengths_are_refused_before_anything_is_written(tmp_path: Path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        with pytest.raises(ValueError):  # zip(strict=True): lengths differ
            store.add(CELL, [10, 11], [1.0], [0], [1], 0.0, "w")
        assert snapshot(store.db)["episodes"] == [] and snapshot(store.db)["cells"] == []


def test_cell_stats_of_nothing_and_of_one() -> None:
    empty = CellStats.of([])
    assert empty.n == 0 and empty.attack_rate == 0.0
    one = CellStats.of([StoredEpisode("k", 0, 4.0, 1, 10, 0.1, 0.1, "w")])
    assert one.mean == 4.0 and one.std == 0.0


NOW = {"numpy": "2.1.0", "jamrl_commit": "a" * 40}
OLD = {"numpy": "1.26.4"}


def counts(made: list[tuple[dict[str, str] | None, int]]) -> dict[str, int]:
    return {json.dumps(b, sort_keys=True): n for b, n in made}


def test_a_row_of_another_build_replaces_the_stored_one_the_same_build_does_not(
    tmp_path: Path,
) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        store.add(CELL, [10, 11], [1.0, 2.0], [0, 0], [5, 5], 1.0, "w", build=OLD)
        assert store.add(CELL, [10], [7.0], [0], [5], 1.0, "w", build=OLD) == 0
        assert store.add(CELL, [10], [8.0], [1], [6], 1.0, "w2", build=NOW) == 1
        assert [(e.seed, e.ret, e.worker) for e in store.episodes(CELL)] == [
            (10, 8.0, "w2"),
            (11, 2.0, "w"),
        ]
        assert store.seed_builds(CELL.key) == {10: NOW, 11: OLD}
        assert counts(store.made_with([CELL])) == counts([(NOW, 1), (OLD, 1)])
        store.add(CELL, [12], [3.0], [0], [5], 1.0, "w")  # no build recorded
        assert sorted(n for _, n in store.made_with()) == [1, 1, 1]
        assert (None, 1) in store.made_with([CELL])


def test_a_store_from_before_builds_is_upgraded_in_place(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    with sqlite3.connect(path) as db:
        db.executescript(SCHEMA_BEFORE_BUILDS)
        db.execute("INSERT INTO episodes VALUES ('k', 3, 1.5, 0, 9, 0.1, 0.1, 'w')")
    with Store(path) as store:
        assert store.seed_builds("k") == {3: None}  # kept, its build unknown
        store.add("k", [4], [2.0], [0], [9], 0.1, "w", build=NOW)
        assert store.seed_builds("k") == {3: None, 4: NOW}


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: p.write_bytes(b"not a database, just bytes" * 100), "is not a jamrl results"),
        (lambda p: p.write_bytes(b"SQLite format 3\x00" + b"\x00" * 50), "is not a jamrl results"),
        (lambda p: p.mkdir(), "is a folder, not a jamrl results store"),
        (
            lambda p: sqlite3.connect(p).executescript(
                "CREATE TABLE notes (x); PRAGMA user_version=1;"
            ),
            r"an SQLite file but not a jamrl results store \(its tables: notes\)",
        ),
    ],
    ids=["garbage", "truncated", "folder", "foreign-sqlite"],
)
def test_a_file_that_is_not_a_jamrl_store_is_refused_untouched(
    tmp_path: Path, make: Callable[[Path], Any], message: str
) -> None:
    path = tmp_path / "results.sqlite"
    make(path)
    before = path.read_bytes() if path.is_file() else None
    with pytest.raises(StoreError, match=message):
        Store(path)
    assert (path.read_bytes() if path.is_file() else None) == before


def test_an_empty_file_becomes_a_store(tmp_path: Path) -> None:
    path = tmp_path / "results.sqlite"
    path.touch()
    with Store(path) as store:
        assert store.add(CELL, [10], [1.0], [0], [5], 0.1, "w") == 1
    with Store(path) as store:  # and reopens as one
        assert store.done_seeds(CELL.key) == {10}
