"""Tests for the SQLite results store: idempotent inserts, resume bookkeeping, stats, and
refusing what it cannot trust (damaged, newer, half-built, read-only, locked, linked)."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from jamrl.experiments.grid import Cell
from jamrl.experiments.store import (
    APPLICATION_ID,
    SCHEMA,
    SCHEMA_VERSION,
    CellStats,
    Store,
    StoredEpisode,
    StoreError,
)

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


def filled_store(path: Path, cells: int = 300) -> None:
    """A real store whose ``cells`` table spans several pages (a b-tree with an interior root)."""
    with Store(path) as store:
        many = [Cell("CartPole-v1", f"v{i}.zip", "random", "zero", 5, seed=0) for i in range(cells)]
        store.register(many)
        for cell in many[:20]:
            store.add(cell, [0, 1], [1.0, 2.0], [0, 0], [5, 5], 1.0, "w", build=NOW)


def cells_pages(path: Path) -> tuple[int, int, list[int]]:
    """The page size, the ``cells`` table's root page and its leaf pages (if SQLite has dbstat)."""
    with sqlite3.connect(path) as db:
        root = db.execute("SELECT rootpage FROM sqlite_master WHERE name = 'cells'").fetchone()[0]
        size = db.execute("PRAGMA page_size").fetchone()[0]
        try:
            rows = db.execute(
                "SELECT pageno FROM dbstat WHERE name = 'cells' AND pagetype = 'leaf'"
            )
            leaves = [int(r[0]) for r in rows]
        except sqlite3.OperationalError:  # built without SQLITE_ENABLE_DBSTAT_VTAB
            leaves = []
        pages = db.execute("PRAGMA page_count").fetchone()[0]
        assert pages > root and (not leaves or pages > leaves[1])  # in the middle of the file
    db.close()
    return size, root, leaves


@pytest.mark.parametrize("where", ["root-header", "inside-a-leaf"])
def test_a_store_with_a_garbled_page_is_refused_untouched(tmp_path: Path, where: str) -> None:
    # Jamrl before quick_check accepted both ("nothing to do", rc 0) and wrote a run record.
    path = tmp_path / "results.sqlite"
    filled_store(path)
    size, root, leaves = cells_pages(path)
    if where == "inside-a-leaf" and not leaves:
        pytest.skip("this SQLite has no dbstat table to find a leaf page with")
    with path.open("r+b") as f:
        if where == "root-header":  # the page's header and cell pointers
            f.seek((root - 1) * size)
            f.write(b"\xff" * 64)
        else:  # the middle of a leaf page, on its cells' headers: quick_check lists it
            f.seek((leaves[1] - 1) * size + size // 2)
            f.write(b"\xff" * 200)
    before = path.read_bytes()
    with pytest.raises(StoreError, match=rf"^{path}: it is damaged: restore it from a copy") as exc:
        Store(path)
    assert "move it away" not in str(exc.value) and "\n" not in str(exc.value)
    assert path.read_bytes() == before  # no run record, no new schema: nothing written


def test_a_store_of_a_newer_jamrl_is_refused_untouched(tmp_path: Path) -> None:
    path = tmp_path / "results.sqlite"
    filled_store(path)
    with sqlite3.connect(path) as db:
        db.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    db.close()
    before = path.read_bytes()
    message = (
        f"{path} was made by a newer jamrl (schema {SCHEMA_VERSION + 1}, this jamrl reads up "
        f"to {SCHEMA_VERSION}); use that jamrl or another --out"
    )
    with pytest.raises(StoreError) as exc:
        Store(path)
    assert str(exc.value) == message
    assert path.read_bytes() == before


def test_a_store_of_the_schema_before_versions_is_stamped_and_kept(tmp_path: Path) -> None:
    path = tmp_path / "results.sqlite"
    with sqlite3.connect(path) as db:  # what jamrl wrote before user_version was recorded
        db.execute("PRAGMA journal_mode=WAL")
        db.executescript(SCHEMA)
        db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        db.execute("INSERT INTO episodes VALUES ('k', 3, 1.5, 0, 9, 0.1, 0.1, 'w', NULL)")
    db.close()
    with Store(path) as store:
        assert store.db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert store.seed_builds("k") == {3: None}
    before = path.read_bytes()
    Store(path).close()  # up to date: opening it writes nothing
    assert path.read_bytes() == before


FULL_DISK = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG


def full_disk(limit):  # no file may grow past limit bytes from now on: a full disk
    hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
"""
"""The prelude of a child process that fills the disk by ``RLIMIT_FSIZE`` (``full_disk(n)``)."""


def run_child(code: str, *args: str) -> subprocess.CompletedProcess[str]:
    """``code`` after ``FULL_DISK`` in a fresh interpreter (its stdout, a pipe, has no limit)."""
    return subprocess.run(
        [sys.executable, "-c", FULL_DISK + code, *args], capture_output=True, text=True, timeout=300
    )


BUILD_UNDER_A_FULL_DISK = """
import json, shutil
from pathlib import Path
from jamrl.experiments.store import Store
folder, legacy = Path(sys.argv[1]), Path(sys.argv[2])
out = {}
for limit in range(0, 81920, 4096):
    for kind in ("new", "legacy"):
        path = folder / f"{kind}-{limit}.sqlite"
        if kind == "legacy":
            shutil.copy(legacy, path)
        full_disk(limit + 1024)  # a partial last write, as a real disk fills
        try:
            Store(path).close()
            out[path.name] = "ok"
        except Exception as exc:
            out[path.name] = f"{type(exc).__name__}: {exc}"
        full_disk(resource.RLIM_INFINITY)
print(json.dumps(out))
"""


def schema_of(path: Path) -> tuple[set[str], int, bool]:
    """A store file's tables, ``user_version`` and whether ``episodes`` has ``build``."""
    with sqlite3.connect(path) as db:
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        version = int(db.execute("PRAGMA user_version").fetchone()[0])
        columns = {r[1] for r in db.execute("PRAGMA table_info(episodes)")}
    db.close()
    return tables, version, "build" in columns


def test_a_full_disk_never_leaves_a_half_built_store(tmp_path: Path) -> None:
    # The schema is created (or upgraded) in one transaction: whatever the disk lets
    # through, the file then has all of today's schema or exactly what it had before.
    # (Jamrl before this created the tables one by one: cells and episodes alone, at
    # 32 KiB, and every later run refused the file as "not a jamrl results store".)
    legacy = tmp_path / "legacy.sqlite"
    with sqlite3.connect(legacy) as db:
        db.execute("PRAGMA journal_mode=WAL")
        db.executescript(SCHEMA_BEFORE_BUILDS)
        db.execute("INSERT INTO episodes VALUES ('k', 3, 1.5, 0, 9, 0.1, 0.1, 'w')")
    db.close()
    folder = tmp_path / "runs"
    folder.mkdir()
    child = run_child(BUILD_UNDER_A_FULL_DISK, str(folder), str(legacy))
    assert child.returncode == 0, child.stderr
    results = json.loads(child.stdout)
    full = ({"builds", "cells", "episodes", "failures", "runs", "sqlite_sequence"}, 1, True)
    assert full[1] == SCHEMA_VERSION
    before = {"new": (set(), 0, False), "legacy": schema_of(legacy)}
    for name, result in results.items():
        kind = name.split("-")[0]
        assert schema_of(folder / name) == (full if result == "ok" else before[kind]), name
        if result != "ok":  # the message says what happened, and does not say "move it away"
            assert result.startswith(f"StoreError: {folder / name}: a disk I/O error"), result
        with Store(folder / name) as store:  # and the next run, with room, carries on
            assert store.seed_builds("k") == ({3: None} if kind == "legacy" else {})
    failed = [n for n, r in results.items() if r != "ok"]
    assert {n.split("-")[0] for n in failed} == {"new", "legacy"}  # both failed sometimes
    assert len(failed) < len(results)  # and got through with room


def test_a_locked_store_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "results.sqlite"
    with sqlite3.connect(path) as db:  # an older store: opening it upgrades it, a write
        db.executescript(SCHEMA_BEFORE_BUILDS)
    db.close()
    monkeypatch.setattr("jamrl.experiments.store.BUSY_TIMEOUT", 0.1)
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        with pytest.raises(StoreError, match=rf"^{path}: it is locked by another process"):
            Store(path)
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    Store(path).close()


READ_ONLY = """
import os, pwd
from jamrl.experiments.store import Store
if os.getuid() == 0:  # root writes anywhere: drop to nobody, for whom the file is read-only
    nobody = pwd.getpwnam("nobody")
    os.setgid(nobody.pw_gid)
    os.setuid(nobody.pw_uid)
try:
    Store(sys.argv[1]).close()
    print("opened")
except Exception as exc:
    print(f"{type(exc).__name__}: {exc}")
"""


def test_a_read_only_store_says_so(tmp_path: Path) -> None:
    import shutil
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="jamrl-read-only-"))  # in /tmp: nobody can reach it
    try:
        path = folder / "results.sqlite"
        with sqlite3.connect(path) as db:  # an older store: opening it writes (an upgrade)
            db.executescript(SCHEMA_BEFORE_BUILDS)
        db.close()
        path.chmod(0o444)
        folder.chmod(0o555)
        before = path.read_bytes()
        child = run_child(READ_ONLY, str(path))
        if "PermissionError" in child.stderr or "KeyError" in child.stderr:
            pytest.skip(f"cannot drop to a user that the file is read-only for: {child.stderr}")
        assert child.returncode == 0, child.stderr
        assert child.stdout.startswith(f"StoreError: {path}: it is read-only: check the "), (
            child.stdout
        )
        assert "move it away" not in child.stdout and path.read_bytes() == before
    finally:
        folder.chmod(0o755)
        shutil.rmtree(folder)


@pytest.mark.parametrize("name", ["results.sqlite", "results.sqlite-wal"])
def test_a_symbolic_link_for_the_store_is_refused(tmp_path: Path, name: str) -> None:
    outside = tmp_path / "elsewhere.sqlite"
    filled_store(outside, cells=3)
    before = outside.read_bytes()
    out = tmp_path / "out"
    out.mkdir()
    (out / name).symlink_to(outside)
    with pytest.raises(StoreError, match=f"{name} is a symbolic link"):
        Store(out / "results.sqlite")
    assert outside.read_bytes() == before


def test_merge_adds_what_the_store_lacks_keeps_its_own_rows_and_counts_conflicts(
    tmp_path: Path,
) -> None:
    other = Cell("CartPole-v1", "v.zip", "lin", "zero", None, seed=10, episodes=2)
    with Store(tmp_path / "a.sqlite") as a:
        a.add(CELL, [10, 11], [1.0, 2.0], [0, 0], [5, 5], 1.0, "wa", build=NOW)
        a.start_run({"grid": "g", "episodes": 2})
    with Store(tmp_path / "b.sqlite") as b:
        b.add(CELL, [10], [1.0], [0], [5], 1.0, "wb", build=NOW)  # the same episode
        b.add(CELL, [11, 12], [9.0, 3.0], [1, 0], [5, 7], 2.0, "wb", build=OLD)  # 11 differs
        b.add(other, [10, 11], [4.0, 5.0], [2, 2], [9, 9], 2.0, "wb", build=OLD)
        b.start_run({"grid": "h", "episodes": 5})
    with Store(tmp_path / "a.sqlite") as a:
        summary = a.merge(tmp_path / "b.sqlite")
        assert (summary.episodes, summary.added, summary.same, summary.conflicts) == (5, 3, 1, 1)
        assert [(e.seed, e.ret, e.worker) for e in a.episodes(replace(CELL, episodes=3))] == [
            (10, 1.0, "wa"),
            (11, 2.0, "wa"),  # kept: the store's own row wins
            (12, 3.0, "wb"),
        ]
        assert [e.ret for e in a.episodes(other)] == [4.0, 5.0]
        assert a.seed_builds(other.key) == {10: OLD, 11: OLD}  # the builds came along
        runs = a.runs()
        assert [r["grid"] for r in runs] == ["g", "h"]
        assert runs[1]["merged_from"] == str(tmp_path / "b.sqlite")
        again = a.merge(tmp_path / "b.sqlite")  # idempotent: nothing new, no second run row
        assert (again.added, again.same, again.conflicts) == (0, 4, 1) and len(a.runs()) == 2
        with pytest.raises(StoreError, match="into itself"):
            a.merge(tmp_path / "a.sqlite")
