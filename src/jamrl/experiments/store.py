"""The results store: one SQLite file, one row per episode, committed per cell.

Rows are keyed by ``(cell key, episode seed)`` — the primary key — and written
in one transaction per finished piece of work, so a run killed at any moment and
started again loses nothing and counts nothing twice. Each row records the build
that made it (``jamrl.experiments.provenance``): a row arriving for a stored
``(key, seed)`` is ignored when its build is the stored one and replaces it when
the build differs (a stale episode run again). Tables, reports and
``results.csv`` are all derived from this file.

A file it cannot trust is refused with one ``StoreError`` line naming it, and is
never written into: one that is not a jamrl store (not SQLite, or SQLite without
jamrl's tables), a damaged one (``PRAGMA quick_check``), one made by a newer
jamrl (``PRAGMA user_version`` above ``SCHEMA_VERSION``) or a symbolic link. A
store of an older schema is upgraded in place; the schema is created (or
upgraded) in one transaction, so a store is never half-built. The ``watched`` table
(per-frame detector scores of a grid with ``detectors``, ``jamrl.experiments.detectors``)
is created by the first write that needs it, in that write's transaction: a store
without it opens, reads and works as before, and older jamrl read a store with it. The message says
what went wrong: a damaged file, a full disk, a disk I/O error, a read-only file
or a lock held by another process each have their own.
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jamrl.atomic import WriteError, refuse_symlink
from jamrl.errors import JamrlError
from jamrl.experiments.grid import Cell

SCHEMA = """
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
    build INTEGER REFERENCES builds(id),
    PRIMARY KEY (key, seed)
);
CREATE TABLE IF NOT EXISTS builds (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    info TEXT NOT NULL UNIQUE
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

WATCHED_SCHEMA = """
CREATE TABLE IF NOT EXISTS watched (
    key TEXT NOT NULL,
    seed INTEGER NOT NULL,
    entry TEXT NOT NULL,
    detector TEXT NOT NULL,
    scores BLOB NOT NULL,
    jammed BLOB NOT NULL,
    PRIMARY KEY (key, seed, entry, detector)
)
"""
"""Per episode of a watched cell and per detector (``entry``: the detector spec, ``detector``:
the name of one of its detectors), every acted frame's score (little-endian float64, NaN:
not scored) and whether it was jammed (one byte, 0 or 1)."""
WatchedRow = tuple[int, str, str, Any, Any]
"""``(seed, entry, detector, scores, jammed)``: one episode seen by one detector."""

STORE_NAME = "results.sqlite"
TABLES = ("cells", "episodes", "failures", "runs")
"""The tables every jamrl store has had (``builds`` and ``episodes.build`` came later)."""
APPLICATION_ID = 0x6A616D72
"""SQLite's ``PRAGMA application_id`` of a jamrl store: "jamr"."""
SCHEMA_VERSION = 1
"""The store's ``PRAGMA user_version``: 0 is the schema of jamrl before it was recorded
(upgraded on open), 1 today's. A store of a higher version is refused, never written."""
SIDE_FILES = ("-wal", "-shm", "-journal")
"""What SQLite writes beside ``results.sqlite`` (each refused as a symbolic link too)."""
BUSY_TIMEOUT = 60.0
"""Seconds to wait for another connection's write lock before giving up."""

UPSERT = (
    "INSERT INTO episodes VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) "
    "ON CONFLICT (key, seed) DO UPDATE SET return = excluded.return, "
    "attacks = excluded.attacks, steps = excluded.steps, seconds = excluded.seconds, "
    "cpu_seconds = excluded.cpu_seconds, worker = excluded.worker, build = excluded.build "
    "WHERE episodes.build IS NOT excluded.build"
)
"""A new ``(key, seed)`` is inserted; a stored one is replaced only by another build's row."""


@dataclass(frozen=True)
class MergeSummary:
    """What ``Store.merge`` did: the other store's episodes, those added, those both held
    with the same numbers, and those both held with different numbers (kept as they were)."""

    episodes: int
    added: int
    same: int
    conflicts: int


class StoreError(JamrlError):
    """A ``results.sqlite`` that cannot be opened as a jamrl store."""


_CODES = {
    3: "permission denied: check the permissions of the file and its folder",  # SQLITE_PERM
    5: "it is locked by another process: wait for it to finish or use another --out",  # BUSY
    6: "it is locked by another process: wait for it to finish or use another --out",  # LOCKED
    8: "it is read-only: check the permissions of the file and its folder (SQLite writes "
    "NAME-wal and NAME-shm beside it)",  # SQLITE_READONLY
    10: "a disk I/O error: check the disk and its free space, then run again",  # SQLITE_IOERR
    11: "it is damaged: restore it from a copy or use another --out; it is not written into",
    13: "the disk is full: free some space and run again",  # SQLITE_FULL
    14: "it cannot be opened: check that its folder exists and can be written",  # CANTOPEN
    26: "it is not a jamrl results store: move it away or use a new --out",  # SQLITE_NOTADB
}
"""What each SQLite primary result code means for the store, and what to do."""


def store_error(path: Path, exc: sqlite3.Error) -> StoreError | None:
    """The ``StoreError`` line for an SQLite failure on ``path`` (None: not one of ``_CODES``)."""
    code = getattr(exc, "sqlite_errorcode", None)
    what = _CODES.get(code & 0xFF) if isinstance(code, int) else None
    if what is None:
        return None
    return StoreError(f"{path}: {what.replace('NAME', path.name)} ({exc})")


PAUSE_ENV = "JAMRL_TEST_STORE_PAUSE"
"""Test-only (``tests/experiments/test_kill.py``): seconds for :meth:`Store.add` to wait
inside its transaction, its rows written but not committed, so that a test can kill the
process there. While it waits, the file ``results.sqlite.paused`` (next to the store)
exists, holding JSON ``{"pid", "key", "seeds"}``: who waits and which rows it holds
uncommitted. Unset, or empty, in any real run."""


@dataclass(frozen=True)
class StoredEpisode:
    """One episode as the results store holds it."""

    key: str
    seed: int
    ret: float
    attacks: int
    steps: int
    seconds: float
    cpu_seconds: float
    worker: str


@dataclass(frozen=True)
class CellStats:
    """Summary of a set of episodes: mean ± std (ddof = 1) of returns and attack rate."""

    n: int
    mean: float
    std: float
    attacks: int
    steps: int
    seconds: float

    @property
    def attack_rate(self) -> float:
        return self.attacks / max(self.steps, 1)

    @property
    def attacks_per_episode(self) -> float:
        return self.attacks / max(self.n, 1)

    @classmethod
    def of(cls, episodes: Iterable[StoredEpisode]) -> CellStats:
        eps = list(episodes)
        r = np.array([e.ret for e in eps], float)
        return cls(
            n=len(eps),
            mean=float(r.mean()) if len(r) else float("nan"),
            std=float(r.std(ddof=1)) if len(r) > 1 else 0.0,
            attacks=sum(e.attacks for e in eps),
            steps=sum(e.steps for e in eps),
            seconds=sum(e.seconds for e in eps),
        )


class Store:
    """The SQLite results file of an experiment folder.

    Examples:
        >>> import tempfile, pathlib
        >>> from jamrl.experiments.grid import Cell
        >>> store = Store(pathlib.Path(tempfile.mkdtemp()) / "results.sqlite")
        >>> cell = Cell("CartPole-v1", "dqn.zip", episodes=2)
        >>> store.add(cell, [0, 1], [10.0, 12.0], [0, 0], [10, 12], 0.1, "pid1")
        2
        >>> store.add(cell, [1], [99.0], [0], [12], 0.1, "pid2")  # already there: ignored
        0
        >>> store.stats(cell).mean
        11.0
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.is_dir():
            raise StoreError(f"{self.path} is a folder, not a jamrl results store")
        try:
            for p in (self.path, *(self.path.with_name(self.path.name + s) for s in SIDE_FILES)):
                refuse_symlink(p)
        except WriteError as exc:
            raise StoreError(str(exc)) from None
        try:
            self.db = sqlite3.connect(self.path, timeout=BUSY_TIMEOUT)
        except sqlite3.Error as exc:
            raise store_error(self.path, exc) or StoreError(
                f"{self.path}: cannot open it as a results store ({exc})"
            ) from exc
        try:
            self._open()
        except sqlite3.Error as exc:
            self.db.close()
            raise store_error(self.path, exc) or StoreError(
                f"{self.path}: cannot use it as a jamrl results store ({exc})"
            ) from exc
        except BaseException:
            self.db.close()
            raise

    def _open(self) -> None:
        """Check the file (a jamrl store or empty, not newer, undamaged), then create or
        upgrade its schema in one transaction; an up-to-date store is not written."""
        db = self.db
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        app = int(db.execute("PRAGMA application_id").fetchone()[0])
        ours = app == APPLICATION_ID or set(TABLES) <= tables
        if tables and not ours:
            raise StoreError(
                f"{self.path} is an SQLite file but not a jamrl results store (its tables: "
                f"{', '.join(sorted(tables))}); move it away or use a new --out"
            )
        if tables or ours:
            self._check_version(int(db.execute("PRAGMA user_version").fetchone()[0]))
        problems = [str(r[0]) for r in db.execute("PRAGMA quick_check")]
        if problems != ["ok"]:
            first = problems[0].removeprefix("*** in database main ***\n").splitlines()[0]
            raise StoreError(f"{self.path}: {_CODES[11]} (quick_check: {first})")
        db.execute("PRAGMA synchronous=NORMAL")
        if self._up_to_date(tables, app):
            return
        if str(db.execute("PRAGMA journal_mode").fetchone()[0]).lower() != "wal":
            db.execute("PRAGMA journal_mode=WAL")  # not inside a transaction: SQLite refuses
        db.execute("BEGIN IMMEDIATE")
        try:
            self._check_version(int(db.execute("PRAGMA user_version").fetchone()[0]))
            for statement in SCHEMA.split(";"):
                if statement.strip():
                    db.execute(statement)
            columns = {r[1] for r in db.execute("PRAGMA table_info(episodes)")}
            if "build" not in columns:  # a store written before builds were recorded
                db.execute("ALTER TABLE episodes ADD COLUMN build INTEGER REFERENCES builds(id)")
            db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            db.commit()
        except BaseException:
            with contextlib.suppress(sqlite3.Error):
                db.rollback()
            raise

    def _check_version(self, version: int) -> None:
        if version > SCHEMA_VERSION:
            raise StoreError(
                f"{self.path} was made by a newer jamrl (schema {version}, this jamrl reads up "
                f"to {SCHEMA_VERSION}); use that jamrl or another --out"
            )

    def _up_to_date(self, tables: set[str], app: int) -> bool:
        """Whether the store has this jamrl's whole schema already (nothing to write)."""
        db = self.db
        version = int(db.execute("PRAGMA user_version").fetchone()[0])
        if app != APPLICATION_ID or version != SCHEMA_VERSION or not {*TABLES, "builds"} <= tables:
            return False
        return "build" in {r[1] for r in db.execute("PRAGMA table_info(episodes)")}

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        """Commit on success, roll back on an exception; a full disk, an I/O error or a
        lock is a ``StoreError`` naming the file."""
        try:
            with self.db:
                yield self.db
        except sqlite3.Error as exc:
            error = store_error(self.path, exc)
            if error is None:
                raise
            raise error from exc

    def register(self, cells: Iterable[Cell]) -> None:
        """Record the cells' configurations (idempotent)."""
        with self._transaction() as db:
            db.executemany(
                "INSERT OR IGNORE INTO cells (key, config) VALUES (?, ?)",
                [(c.key, json.dumps(c.config(), sort_keys=True, default=str)) for c in cells],
            )

    def add(
        self,
        cell: Cell | str,
        seeds: list[int],
        returns: list[float],
        attacks: list[int],
        steps: list[int],
        seconds: float,
        worker: str,
        cpu_seconds: float = 0.0,
        build: Mapping[str, str] | None = None,
        watched: Sequence[WatchedRow] = (),
    ) -> int:
        """Store a finished piece of a cell in one transaction; return the rows written.

        ``seconds`` and ``cpu_seconds`` (the worker's wall and CPU time for the
        piece) are shared out evenly over its episodes. ``build`` is what made
        them (``provenance.build()`` of the worker); a stored row of the same
        ``(key, seed)`` is kept if it has the same build, replaced otherwise.
        ``watched``: the detectors' frames of these episodes (``WatchedRow``), written (or
        replaced) in the same transaction.
        """
        key = cell if isinstance(cell, str) else cell.key
        per, cpu = seconds / max(len(seeds), 1), cpu_seconds / max(len(seeds), 1)
        with self._transaction() as db:
            made = self._build_id(db, build)
            rows = [
                (key, int(s), float(r), int(a), int(n), per, cpu, worker, made)
                for s, r, a, n in zip(seeds, returns, attacks, steps, strict=True)
            ]
            if not isinstance(cell, str):
                db.execute(
                    "INSERT OR IGNORE INTO cells (key, config) VALUES (?, ?)",
                    (key, json.dumps(cell.config(), sort_keys=True, default=str)),
                )
            before = db.total_changes
            db.executemany(UPSERT, rows)
            added = db.total_changes - before
            db.executemany(
                "DELETE FROM failures WHERE key = ? AND seed = ?", [(key, int(s)) for s in seeds]
            )
            if watched:
                db.execute(WATCHED_SCHEMA)
                db.executemany(
                    "INSERT OR REPLACE INTO watched VALUES (?, ?, ?, ?, ?, ?)",
                    [(key, int(s), e, d, _f64(sc), _u8(j)) for s, e, d, sc, j in watched],
                )
            if os.environ.get(PAUSE_ENV):
                self._pause_before_commit(float(os.environ[PAUSE_ENV]), key, seeds)
        return added

    def _build_id(self, db: sqlite3.Connection, build: Mapping[str, str] | None) -> int | None:
        if not build:
            return None
        info = json.dumps(dict(build), sort_keys=True)
        db.execute("INSERT OR IGNORE INTO builds (info) VALUES (?)", (info,))
        return int(db.execute("SELECT id FROM builds WHERE info = ?", (info,)).fetchone()[0])

    def seed_builds(self, key: str) -> dict[int, dict[str, str] | None]:
        """Each stored seed of ``key`` and the build that made it (None: not recorded)."""
        rows = self.db.execute(
            "SELECT e.seed, b.info FROM episodes e LEFT JOIN builds b ON e.build = b.id "
            "WHERE e.key = ?",
            (key,),
        )
        return {int(s): (json.loads(info) if info else None) for s, info in rows}

    def made_with(
        self, cells: Iterable[Cell] | None = None
    ) -> list[tuple[dict[str, str] | None, int]]:
        """The builds behind the stored episodes of ``cells`` (default: all) and how many
        each made, most first."""
        query = "SELECT e.key, e.seed, b.info FROM episodes e LEFT JOIN builds b ON e.build = b.id"
        if cells is None:
            rows = list(self.db.execute(query))
        else:
            rows = []
            for cell in cells:
                rows += self.db.execute(
                    query + " WHERE e.key = ? AND e.seed >= ? AND e.seed < ?",
                    (cell.key, cell.seed, cell.seed + cell.episodes),
                )
        counts: dict[str | None, int] = {}
        for info in {(key, seed): info for key, seed, info in rows}.values():
            counts[info] = counts.get(info, 0) + 1
        ranked = sorted(counts.items(), key=lambda kv: -kv[1])
        return [(json.loads(k) if k else None, n) for k, n in ranked]

    def _pause_before_commit(self, seconds: float, key: str, seeds: list[int]) -> None:
        """Test-only: wait ``seconds`` inside the open transaction (see ``PAUSE_ENV``)."""
        marker = self.path.with_name(self.path.name + ".paused")
        info = {"pid": os.getpid(), "key": key, "seeds": [int(s) for s in seeds]}
        marker.write_text(json.dumps(info))
        time.sleep(seconds)
        marker.unlink(missing_ok=True)

    def _has_watched(self) -> bool:
        query = "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'watched'"
        return self.db.execute(query).fetchone() is not None

    def watched_seeds(self, key: str) -> set[int]:
        """The seeds of ``key`` whose detectors' frames are stored."""
        if not self._has_watched():
            return set()
        rows = self.db.execute("SELECT DISTINCT seed FROM watched WHERE key = ?", (key,))
        return {int(r[0]) for r in rows}

    def watched(self, cell: Cell) -> dict[int, dict[tuple[str, str], tuple[Any, Any]]]:
        """Per stored seed of ``cell`` (among its seeds), per ``(entry, detector)``: the
        episode's frame scores (float64) and jammed flags (bool), as numpy arrays."""
        if not self._has_watched():
            return {}
        rows = self.db.execute(
            "SELECT seed, entry, detector, scores, jammed FROM watched "
            "WHERE key = ? AND seed >= ? AND seed < ? ORDER BY seed, entry, detector",
            (cell.key, cell.seed, cell.seed + cell.episodes),
        )
        out: dict[int, dict[tuple[str, str], tuple[Any, Any]]] = {}
        for seed, entry, detector, scores, jammed in rows:
            out.setdefault(int(seed), {})[entry, detector] = (
                np.frombuffer(scores, "<f8").astype(np.float64),
                np.frombuffer(jammed, np.uint8).astype(bool),
            )
        return out

    def fail(self, key: str, seeds: list[int], message: str) -> None:
        """Record that these episodes could not be run (they are retried next time)."""
        with self._transaction() as db:
            db.executemany(
                "INSERT OR REPLACE INTO failures VALUES (?, ?, ?)",
                [(key, int(s), message) for s in seeds],
            )

    def failures(self, key: str) -> list[str]:
        rows = self.db.execute("SELECT DISTINCT message FROM failures WHERE key = ?", (key,))
        return [r[0] for r in rows]

    def done_seeds(self, key: str) -> set[int]:
        rows = self.db.execute("SELECT seed FROM episodes WHERE key = ?", (key,))
        return {int(r[0]) for r in rows}

    def episodes(self, cell: Cell) -> list[StoredEpisode]:
        """The cell's stored episodes among its seeds, in seed order."""
        rows = self.db.execute(
            "SELECT key, seed, return, attacks, steps, seconds, cpu_seconds, worker FROM episodes "
            "WHERE key = ? AND seed >= ? AND seed < ? ORDER BY seed",
            (cell.key, cell.seed, cell.seed + cell.episodes),
        )
        return [StoredEpisode(*r) for r in rows]

    def by_seed(self, cell: Cell) -> dict[int, StoredEpisode]:
        """The cell's stored episodes keyed by seed (for pairing two cells seed by seed)."""
        return {e.seed: e for e in self.episodes(cell)}

    def stats(self, *cells: Cell) -> CellStats:
        """Pooled statistics over the episodes of ``cells``."""
        return CellStats.of(e for c in cells for e in self.episodes(c))

    def all_episodes(self) -> list[tuple[Any, ...]]:
        """Every episode row (key, seed, return, attacks, steps), sorted: for comparisons."""
        rows = self.db.execute(
            "SELECT key, seed, return, attacks, steps FROM episodes ORDER BY key, seed"
        )
        return list(rows)

    def merge(self, other: str | Path) -> MergeSummary:
        """Copy into this store what ``other`` (another results store) holds and it lacks.

        For stores filled apart (two machines, or a second run into a copy while the
        first folder was busy): cells and builds are added, episodes of a
        ``(key, seed)`` this store lacks are added with their build, and ``other``'s
        runs are appended with ``merged_from`` in their info. An episode both hold
        keeps this store's row; one whose numbers differ is counted in
        ``conflicts``. One transaction: a failed merge changes nothing.
        """
        source = Store(other)
        try:
            if source.path.resolve() == self.path.resolve():
                raise StoreError(f"{self.path}: cannot merge a store into itself")
            cells = list(source.db.execute("SELECT key, config FROM cells"))
            builds = dict(source.db.execute("SELECT id, info FROM builds"))
            rows = list(source.db.execute("SELECT * FROM episodes ORDER BY key, seed"))
            runs = list(source.db.execute("SELECT started, finished, info FROM runs ORDER BY id"))
            watched = (
                list(source.db.execute("SELECT * FROM watched")) if source._has_watched() else []
            )
        finally:
            source.close()
        added = conflicts = 0
        with self._transaction() as db:
            db.executemany("INSERT OR IGNORE INTO cells (key, config) VALUES (?, ?)", cells)
            ids: dict[Any, int | None] = {None: None}
            for old, info in builds.items():
                db.execute("INSERT OR IGNORE INTO builds (info) VALUES (?)", (info,))
                ids[old] = int(
                    db.execute("SELECT id FROM builds WHERE info = ?", (info,)).fetchone()[0]
                )
            for key, seed, ret, attacks, steps, seconds, cpu, worker, build in rows:
                mine = db.execute(
                    "SELECT return, attacks, steps FROM episodes WHERE key = ? AND seed = ?",
                    (key, seed),
                ).fetchone()
                if mine is None:
                    db.execute(
                        "INSERT INTO episodes VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (key, seed, ret, attacks, steps, seconds, cpu, worker, ids.get(build)),
                    )
                    added += 1
                elif tuple(mine) != (ret, attacks, steps):
                    conflicts += 1
            if watched:  # a watched episode's frames: kept where this store has them
                db.execute(WATCHED_SCHEMA)
                db.executemany("INSERT OR IGNORE INTO watched VALUES (?, ?, ?, ?, ?, ?)", watched)
            have = {str(r[0]) for r in db.execute("SELECT info FROM runs")}
            for started, finished, info in runs:
                run = {**json.loads(info), "merged_from": str(source.path)}
                if json.dumps(run, default=str) not in have:
                    db.execute(
                        "INSERT INTO runs (started, finished, info) VALUES (?, ?, ?)",
                        (started, finished, json.dumps(run, default=str)),
                    )
        return MergeSummary(len(rows), added, len(rows) - added - conflicts, conflicts)

    def start_run(self, info: dict[str, Any]) -> int:
        with self._transaction() as db:
            cur = db.execute(
                "INSERT INTO runs (started, info) VALUES (?, ?)",
                (time.time(), json.dumps(info, default=str)),
            )
        return int(cur.lastrowid or 0)

    def finish_run(self, run_id: int, info: dict[str, Any]) -> None:
        with self._transaction() as db:
            db.execute(
                "UPDATE runs SET finished = ?, info = ? WHERE id = ?",
                (time.time(), json.dumps(info, default=str), run_id),
            )

    def runs(self) -> list[dict[str, Any]]:
        rows = self.db.execute("SELECT id, started, finished, info FROM runs ORDER BY id")
        return [
            {"id": i, "started": s, "finished": f, **json.loads(info)} for i, s, f, info in rows
        ]


def _f64(values: Any) -> bytes:
    return np.ascontiguousarray(values, "<f8").tobytes()


def _u8(values: Any) -> bytes:
    return np.ascontiguousarray(values, bool).astype(np.uint8).tobytes()
