"""Tests for jamrl.experiments.detectors: a sweep's cells played with detectors watching.

Banana episodes are cut to a few steps by a ``TimeLimit`` wrapper (the grid's ``wrappers``)
so that each sweep here takes seconds.
"""

from __future__ import annotations

import csv
import hashlib
import math
import shutil
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from jamrl.experiments import detectors
from jamrl.experiments.engine import plan, run_grid, sweep, with_baselines
from jamrl.experiments.grid import Cell, clean_twin, load_grid
from jamrl.experiments.store import SCHEMA_VERSION, STORE_NAME, Store

EXAMPLES = Path(__file__).parents[2] / "examples"
DETECTOR = "zoo:banana-dqn-detector"
NAMES = {"residual", "foresight-tv", "margin", "entropy"}
STEPS = 20


def short(steps: int = STEPS) -> str:
    return f"wrappers = ['gymnasium.wrappers:TimeLimit:{{\"max_episode_steps\": {steps}}}']\n"


GRID = f"""
name = "watched"
victims = ["zoo:banana-dqn"]
timings = ["lin"]
noises = ["zero"]
rates = [0.1]
episodes = 3
n_envs = 3
{short()}"""
WATCHED = GRID + f'detectors = ["{DETECTOR}"]\n'


def write(folder: Path, text: str, name: str = "grid.toml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_text(text)
    return folder / name


def csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def watched(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The watched grid swept once, in this process."""
    folder = tmp_path_factory.mktemp("watched")
    sweep(write(folder, WATCHED), folder / "out", backend="serial")
    return folder / "out"


def cells_of(out: Path) -> tuple[Cell, Cell]:
    """The sweep's attacked cell and its clean twin (``with_baselines`` added it)."""
    grid = with_baselines(load_grid(out.parent / "grid.toml"))
    attacked = next(c for c in grid.cells if c.attacked)
    return attacked, clean_twin(attacked)


def test_a_watched_cell_plays_the_episodes_of_the_cell_without_detectors(
    watched: Path, tmp_path: Path
) -> None:
    # the plain grid and its clean baseline, on the vector env evaluate steps (n_envs = 3)
    plain = with_baselines(load_grid(write(tmp_path, GRID)))
    run_grid(plain, tmp_path / "out", backend="serial")
    outcome = {}
    for out in (watched, tmp_path / "out"):
        with Store(out / STORE_NAME) as store:
            cells = cells_of(watched) if out == watched else plain.cells
            outcome[out] = {
                (c.timing, e.seed): (e.ret, e.attacks, e.steps)
                for c in cells
                for e in store.episodes(c)
            }
    assert len(outcome[watched]) == 6 and outcome[watched] == outcome[tmp_path / "out"]
    assert {k[0] for k in outcome[watched]} == {"lin", "never"}
    assert all(attacks == 2 for (timing, _), (_, attacks, _) in outcome[watched].items()
               if timing == "lin")  # fmt: skip
    assert all(steps == STEPS for _, _, steps in outcome[watched].values())


def test_each_episode_keeps_every_detectors_frames(watched: Path) -> None:
    attacked, clean = cells_of(watched)
    with Store(watched / STORE_NAME) as store:
        for cell in (attacked, clean):
            got, eps = store.watched(cell), store.by_seed(cell)
            assert sorted(got) == cell.seeds == sorted(eps)
            for seed, frames in got.items():
                assert {e for e, _ in frames} == {DETECTOR}
                assert {d for _, d in frames} == NAMES
                for scores, jammed in frames.values():
                    assert scores.dtype == np.float64 and len(scores) == eps[seed].steps
                    assert int(jammed.sum()) == eps[seed].attacks
                    assert not cell.attacked or jammed.any()


def test_detectors_csv_has_each_detectors_figures_against_the_clean_twin(watched: Path) -> None:
    """Every figure is ``jamrl detect``'s: detection_report on watch runs of the same seeds."""
    from jamrl.detect import detection_report, load_detector, watch
    from jamrl.detect.run import attacked_env

    rows = csv_rows(watched / "detectors.csv")
    assert tuple(rows[0]) == detectors.COLUMNS
    assert {r["detector"] for r in rows} == NAMES and len(rows) == len(NAMES)
    attacked, clean = cells_of(watched)
    assert {(r["cell"], r["clean_cell"], r["entry"]) for r in rows} == {
        (attacked.key, clean.key, DETECTOR)
    }
    trained = load_detector(DETECTOR, attacked.victim, attacked.env)
    probe, agent = attacked_env(attacked.victim, attacked.env_source())
    probe.close()
    runs = [
        watch(attacked.victim, attacked.env_source(), trained.detectors(agent), spec, 3, 0)
        for spec in (attacked.attack_spec(), None)
    ]
    for r in rows:
        name = r["detector"]
        report = detection_report(*runs, name, detectors.FPR, seed=attacked.seed)
        for key in ("auc", "tpr", "flagged", "clean_fpr"):
            assert float(r[key]) == pytest.approx(getattr(report, key).value), (name, key)
        assert r["delay"] == ("" if math.isnan(report.delay.value) else r["delay"])
        assert r["auc_low"] == r["auc_high"] == ""  # 3 episodes: no interval
        assert (r["interval"], r["status"], r["episodes"]) == ("n = 3, no interval", "ok", "3")
        assert float(r["attack_rate"]) == pytest.approx(0.1)
    report = (watched / "report.md").read_text()
    assert "## Detection" in report and f"{DETECTOR} residual | 3 (n = 3, no interval)" in report


def test_the_docs_example_runs_with_intervals_from_ten_episodes(tmp_path: Path) -> None:
    text = (EXAMPLES / "banana_detectors.toml").read_text()
    assert "episodes = 10" in text and DETECTOR in text and "rates = [0.05]" in text
    out = tmp_path / "out"
    result = sweep(write(tmp_path, text + short(10)), out, backend="serial")
    assert result.files["detectors"] == out / "detectors.csv"
    rows = csv_rows(out / "detectors.csv")
    assert {r["detector"] for r in rows} == NAMES
    for r in rows:
        assert r["interval"] == "95% seed bootstrap, n = 10" and r["status"] == "ok"
        low, value, high = (float(r[k]) for k in ("auc_low", "auc", "auc_high"))
        assert low <= value <= high
        assert float(r["tpr_low"]) <= float(r["tpr"]) <= float(r["tpr_high"])


def test_a_killed_sweep_resumes_and_loses_nothing(watched: Path, tmp_path: Path) -> None:
    class Killed(Exception):
        pass

    def kill_after_first(progress: Any) -> None:
        if progress.episodes_done > 0:
            raise Killed

    grid = write(tmp_path, WATCHED)
    with pytest.raises(Killed):
        sweep(grid, tmp_path / "out", backend="serial", progress=kill_after_first)
    with Store(tmp_path / "out" / STORE_NAME) as store:
        attacked, clean = cells_of(tmp_path / "out")
        stored = [len(store.watched(c)) for c in (attacked, clean)]
        assert sorted(stored) == [0, 3]  # the first task's episodes and their frames, together
    again = sweep(grid, tmp_path / "out", backend="serial")
    assert again.run.tasks == 1  # only what was lost
    assert csv_rows(tmp_path / "out" / "detectors.csv") == csv_rows(watched / "detectors.csv")


def test_an_episode_stored_without_its_frames_is_played_again(tmp_path: Path) -> None:
    from jamrl.experiments.provenance import build

    grid = load_grid(write(tmp_path, WATCHED))
    cell, now = grid.cells[0], build()
    with Store(tmp_path / STORE_NAME) as store:
        store.add(cell, [0, 1], [1.0, 2.0], [2, 2], [STEPS, STEPS], 0.1, "w", build=now)
        assert [(t.seed, t.episodes) for t in plan([cell], store, 3)] == [(0, 3)]
        rows = [(s, DETECTOR, "residual", np.zeros(STEPS), np.zeros(STEPS, bool)) for s in (0, 1)]
        store.add(
            cell, [0, 1], [1.0, 2.0], [2, 2], [STEPS, STEPS], 0.1, "w", build=now, watched=rows
        )
        assert [(t.seed, t.episodes) for t in plan([cell], store, 3)] == [(2, 1)]


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_store_without_the_watched_table_opens_and_works_unchanged(tmp_path: Path) -> None:
    old = tmp_path / "old" / STORE_NAME
    old.parent.mkdir()
    shutil.copy(Path(__file__).parents[2] / "docs" / "results" / STORE_NAME, old)
    before = sha(old)
    with sqlite3.connect(old) as db:
        (key,) = db.execute("SELECT key FROM cells LIMIT 1").fetchone()
        rows = db.execute("SELECT * FROM episodes ORDER BY key, seed").fetchall()
    db.close()
    cell = Cell("jamrl/Banana-v0", "zoo:banana-dqn", episodes=3)
    with Store(old) as store:
        assert store.watched_seeds(key) == set() and store.watched(cell) == {}
        assert len(store.all_episodes()) == len(rows)
    assert sha(old) == before  # opened and read: not written
    with Store(old) as store:  # a watched episode creates the table, in its own transaction
        frames = [(0, DETECTOR, "margin", np.array([0.5, np.nan]), np.array([True, False]))]
        store.add(cell, [0], [1.0], [1], [2], 0.1, "w", watched=frames)
        assert store.watched_seeds(cell.key) == {0}
        scores, jammed = store.watched(cell)[0][DETECTOR, "margin"]
        assert scores[0] == 0.5 and np.isnan(scores[1]) and jammed.tolist() == [True, False]
        assert len(store.all_episodes()) == len(rows) + 1
    with sqlite3.connect(old) as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        again = db.execute("SELECT * FROM episodes WHERE key != ? ORDER BY key, seed", (cell.key,))
        assert again.fetchall() == rows  # every stored episode as it was
    db.close()


def test_a_merge_brings_the_watched_frames(watched: Path, tmp_path: Path) -> None:
    attacked, clean = cells_of(watched)
    with Store(tmp_path / STORE_NAME) as store:
        store.merge(watched / STORE_NAME)
        with Store(watched / STORE_NAME) as source:
            for cell in (attacked, clean):
                mine, theirs = store.watched(cell), source.watched(cell)
                assert mine.keys() == theirs.keys() and len(mine) == 3
                for seed, frames in theirs.items():
                    for name, (scores, jammed) in frames.items():
                        np.testing.assert_array_equal(mine[seed][name][0], scores)
                        np.testing.assert_array_equal(mine[seed][name][1], jammed)
        assert plan([attacked, clean], store, 3) == []  # nothing to play again


def test_the_clean_twin_is_watched_by_the_same_detectors(tmp_path: Path) -> None:
    grid = load_grid(write(tmp_path, WATCHED))
    (attacked,) = grid.cells
    twin = clean_twin(attacked)
    assert (twin.timing, twin.detectors, twin.wrappers) == ("never", (DETECTOR,), attacked.wrappers)
    assert twin.key in {c.key for c in with_baselines(grid).cells}
    assert twin.key not in {c.key for c in with_baselines(load_grid(write(tmp_path, GRID))).cells}


@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")  # Box to float64
def test_a_detector_for_other_observations_is_refused_before_any_work(tmp_path: Path) -> None:
    from jamrl.errors import GridError

    cast = '\'gymnasium.wrappers:DtypeObservation:{"dtype": "float64"}\''
    other = GRID.replace(short(), f"wrappers = [{cast}]\n")
    with pytest.raises(GridError, match="trained on observations"):
        sweep(write(tmp_path, other + f'detectors = ["{DETECTOR}"]\n'), tmp_path / "out")
    assert not (tmp_path / "out" / STORE_NAME).exists()


@pytest.mark.parametrize(
    ("spec", "named"),
    [
        ("zoo:no-such-detector", "detectors[0]: no zoo detector 'no-such-detector'"),
        ("zoo:reacher-dqn-detector", "detectors[0]: zoo:reacher-dqn-detector watches"),
    ],
)
def test_jamrl_sweep_refuses_a_bad_detector_with_one_error_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], spec: str, named: str
) -> None:
    from jamrl.cli import main

    grid = write(tmp_path, GRID + f'detectors = ["{spec}"]\n')
    with pytest.raises(SystemExit) as info:
        main(["sweep", str(grid), "--out", str(tmp_path / "out"), "--backend", "serial"])
    err = capsys.readouterr().err.strip().splitlines()
    assert info.value.code == 2 and len(err) == 1
    assert err[0].startswith("error: ") and named in err[0]
    assert not (tmp_path / "out").exists()
