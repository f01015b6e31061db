"""Run a grid into an experiment folder: check, plan, execute, store, report.

The machinery under both ``reproduce`` and ``sweep``: ``check_cells`` builds
every cell's attack before any work starts; ``run_grid`` plans the episodes the
store does not have yet as tasks (longest first), runs them on a backend and
commits each result as it arrives. ``sweep`` adds a ``GRID.toml``, a report,
``results.csv`` and, for a grid with several budgets, ``budget_sweep.png``.

Two guarantees sit here. A folder has one writer: both hold its lock
(``jamrl.experiments.lock``), so a second run into a folder a live run holds is
refused naming that run's PID. And stored episodes made with other package
versions than the running ones are stale (``jamrl.experiments.provenance``):
``plan`` runs them again and the store replaces them, so a folder never mixes
builds silently; the run's info counts them (``stale_episodes``, ``stale_changes``)
and the report lists the builds behind its episodes.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import platform
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from jamrl.errors import GridError
from jamrl.experiments import provenance
from jamrl.experiments.backends import Task, execute
from jamrl.experiments.grid import Cell, Grid, clean_twin, load_grid
from jamrl.experiments.lock import folder_lock
from jamrl.experiments.store import STORE_NAME, Store, StoreError
from jamrl.machine import describe
from jamrl.noise import NOISES

PACKAGES = ("jamrl", "torch", "gymnasium", "stable-baselines3", "numpy", "mujoco", "ray")


@dataclass(frozen=True)
class GridProgress:
    """Where a grid run stands; handed to the progress callback after each result.

    ``work`` counts estimated environment steps (image steps weigh more), the
    unit that the time left is projected from.
    """

    cells_done: int
    cells_total: int
    episodes_done: int
    episodes_total: int
    work_done: float
    work_total: float
    elapsed: float
    unit: str = "cells"
    """What ``cells_done`` counts (``damage_curves`` reports its calibrations the same way)."""

    @property
    def episodes_per_second(self) -> float:
        return self.episodes_done / self.elapsed if self.elapsed > 0 else 0.0

    @property
    def seconds_left(self) -> float | None:
        if self.work_done <= 0 or self.elapsed <= 0:
            return None
        return self.elapsed * (self.work_total - self.work_done) / self.work_done


ProgressCallback = Callable[["GridProgress"], None]
"""Called after each result with where the run stands."""


@dataclass
class RunSummary:
    """What one ``run_grid`` call did."""

    out_dir: Path
    wall_seconds: float
    tasks: int
    episodes: int
    failures: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def store_path(self) -> Path:
        return self.out_dir / STORE_NAME


def versions(names: Iterable[str] = PACKAGES) -> dict[str, str]:
    """Installed versions of the packages a run depends on (absent ones left out)."""
    out = {"python": platform.python_version()}
    for name in names:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            out[name] = importlib.metadata.version(name)
    return out


def machine() -> str:
    return describe(host=True)


class Problems(dict[str, str]):
    """Why each cell that cannot run cannot, by cell key (``check_cells``); ``unreadable``:
    the victim specs whose files could not be loaded (a ``VictimError``: a garbled or missing
    weights file, a manifest that does not verify)."""

    def __init__(self) -> None:
        super().__init__()
        self.unreadable: set[str] = set()


def mark_cells(cells: Sequence[Cell], problems: Mapping[str, str]) -> list[Cell]:
    """``cells`` with those that cannot run n/a, the reason in their ``missing``."""
    return [
        replace(c, missing=f"cannot run: {problems[c.key]}") if c.key in problems else c
        for c in cells
    ]


def check_cells(cells: Sequence[Cell], allow_mismatch: bool = False) -> Problems:
    """Why each cell that cannot run cannot (by cell key); builds every attack once.

    Checks provenance (``specs.check_provenance``: the victim's env, the adversary's
    victim; ``allow_mismatch`` skips it), loads each victim, makes each environment,
    checks they fit, and builds each cell's attacker, so a grid that would fail
    half-way fails before it starts. Each victim is loaded once, a failed load too.
    """
    import gymnasium as gym

    from jamrl.errors import VictimError
    from jamrl.victims.base import check_compatible
    from jamrl.victims.load import check_provenance, load_victim

    problems = Problems()
    victims: dict[str, Any] = {}
    envs: dict[tuple[str, tuple[tuple[str, Any], ...], tuple[str, ...]], Any] = {}
    try:
        for cell in cells:
            if cell.missing is not None or cell.key in problems:
                continue
            try:
                adversary = cell.param("adversary") if cell.timing == "pepg" else None
                check_provenance(cell.env, cell.victim, adversary, allow_mismatch)
                if cell.victim not in victims:
                    try:
                        victims[cell.victim] = load_victim(cell.victim)
                    except VictimError as exc:
                        victims[cell.victim] = exc
                if isinstance(victims[cell.victim], VictimError):
                    problems.unreadable.add(cell.victim)
                    raise victims[cell.victim]
                env_key = (cell.env, cell.env_kwargs, cell.wrappers)
                if env_key not in envs:
                    envs[env_key] = cell.make_env()  # atari:, rlzoo:, and the cell's wrappers
                victim, env = victims[cell.victim], envs[env_key]
                check_compatible(victim, env.observation_space, env.action_space)
                # a rate cell's calibrated threshold comes when it runs: any beta builds it
                spec = cell.attack_spec({} if cell.rate is not None else None)
                if spec is not None:
                    spec.build(victim, env)
                if cell.detectors:
                    from jamrl.experiments.detectors import check_watchers

                    check_watchers(cell, victim)
            except (ValueError, KeyError, TypeError, gym.error.Error) as exc:
                problems[cell.key] = str(exc.args[0] if exc.args else exc)
    finally:
        for env in envs.values():
            env.close()
    return problems


def plan(
    cells: Sequence[Cell],
    store: Store,
    n_envs: int,
    build: dict[str, str] | None = None,
    stale: dict[str, int] | None = None,
) -> list[Task]:
    """Tasks for the episodes the store lacks or holds stale, one per run of consecutive seeds.

    An episode is stale when the package versions that made it differ from
    ``build``'s (default: this process's, ``provenance.build()``); one made by a newer
    jamrl is refused (``StoreError``), never rerun. ``stale``, if
    given, is filled with how many of them each change (``"numpy 1.26.4 (now
    2.1.0)"``) covers. A seed wanted by several cells with the same key is run
    once. Tasks are sorted longest first, so the pool's last minutes are not one
    long cell.
    """
    now = build if build is not None else provenance.build()
    wanted: dict[str, tuple[Cell, set[int]]] = {}
    for cell in cells:
        if cell.missing is not None:
            continue
        entry = wanted.setdefault(cell.key, (cell, set()))
        entry[1].update(cell.seeds)
    tasks = []
    for key, (cell, seeds) in wanted.items():
        done = set()
        for seed, made in store.seed_builds(key).items():
            if seed not in seeds:
                continue
            newer = provenance.newer_jamrl(made, now)
            if newer is not None:
                raise StoreError(
                    f"{store.path} holds episodes made by a newer jamrl ({newer}; this is "
                    f"{now.get('jamrl')}): it will not rerun them as stale; use that jamrl "
                    "or another --out"
                )
            change = provenance.changes(made, now)
            if not change:
                done.add(seed)
            elif stale is not None:
                reason = ", ".join(change)
                stale[reason] = stale.get(reason, 0) + 1
        if cell.detectors:  # a watched episode is done with its detectors' frames
            done &= store.watched_seeds(key)
        for start, count in _runs(sorted(seeds - done)):
            tasks.append(Task(cell, start, count, n_envs))
    return sorted(tasks, key=cost, reverse=True)


def _runs(seeds: list[int]) -> list[tuple[int, int]]:
    runs: list[tuple[int, int]] = []
    for s in seeds:
        if runs and runs[-1][0] + runs[-1][1] == s:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1)
        else:
            runs.append((s, 1))
    return runs


ORACLE_WEIGHT = 100.0
"""How much more an oracle step costs than a plain attacked step: it simulates ahead of
every step (``benchmarks/bench_oracle.py`` measures the ratio; the docs' speed page
quotes it with its command)."""


def cost(task: Task) -> float:
    """Estimated work: episodes x step limit, images, gradients and lookahead weighing more."""
    import gymnasium as gym

    try:
        spec = gym.spec(task.cell.env)
        horizon = spec.max_episode_steps or 1000
    except gym.error.Error:
        horizon = 1000
    weight = 4.0 if "Donkey" in task.cell.env else 1.0
    noise = NOISES.get(task.cell.noise)
    if noise is not None and noise.needs_gradient:  # pgd / mad take several gradient steps
        default = getattr(noise, "steps", 1)  # the dataclass default; fgsm takes one
        weight *= 1.5 * float(task.cell.param("steps", default))
    if task.cell.timing == "oracle":
        weight *= ORACLE_WEIGHT
    return float(task.episodes * horizon * weight)


def run_grid(
    grid: Grid,
    out_dir: str | Path,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: ProgressCallback | None = None,
) -> RunSummary:
    """Run the grid's missing episodes into ``out_dir/results.sqlite``.

    Results are committed as each task finishes; a run stopped at any point
    and started again picks up where it was. Episodes stored by other package
    versions are run again (``plan``). Cells whose ``missing`` is set are not
    run (the reports list them as n/a).

    Raises:
        FolderBusy: another live run holds ``out_dir`` (``jamrl.experiments.lock``).
        StoreError: ``out_dir/results.sqlite`` cannot be trusted or used (not a jamrl
            store, damaged, made by a newer jamrl, read-only, locked...): nothing is written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with folder_lock(out), Store(out / STORE_NAME) as store:
        runnable = grid.runnable
        store.register(runnable)
        build = provenance.build()
        stale: dict[str, int] = {}
        tasks = plan(runnable, store, grid.n_envs, build, stale)
        keys = {c.key for c in runnable}
        open_tasks: dict[str, int] = {}
        for t in tasks:
            open_tasks[t.cell.key] = open_tasks.get(t.cell.key, 0) + 1
        work_total = sum(cost(t) for t in tasks)
        episodes_total = sum(t.episodes for t in tasks)
        info: dict[str, Any] = {
            "grid": grid.name,
            "requested_backend": backend,
            "address": address,
            "versions": versions(),
            "build": build,
            "stale_episodes": sum(stale.values()),
            "stale_changes": stale,
            "machine": machine(),
            "cells": len(grid.cells),
            "missing_cells": len(grid.missing),
            "tasks": len(tasks),
            "episodes": episodes_total,
        }
        results = execute(tasks, backend, workers, address, info)
        run_id = store.start_run(info)
        state = {"cells": len(keys) - len(open_tasks), "episodes": 0, "work": 0.0}
        failures: list[str] = []

        def report() -> None:
            if progress is not None:
                progress(
                    GridProgress(
                        state["cells"],  # type: ignore[arg-type]
                        len(keys),
                        state["episodes"],  # type: ignore[arg-type]
                        episodes_total,
                        state["work"],
                        work_total,
                        time.perf_counter() - start,
                    )
                )

        report()
        try:
            for r in results:
                key = r.task.cell.key
                if r.error is None:
                    store.add(
                        key,
                        r.task.seeds,
                        r.returns,
                        r.attacks,
                        r.lengths,
                        r.seconds,
                        r.worker,
                        r.cpu_seconds,
                        r.build,
                        r.watched,
                    )
                else:
                    store.fail(key, r.task.seeds, r.error)
                    failures.append(f"{r.task.cell.label} on {r.task.cell.env}: {r.error}")
                open_tasks[key] -= 1
                if open_tasks[key] == 0:
                    state["cells"] += 1
                state["episodes"] += r.task.episodes
                state["work"] += cost(r.task)
                report()
        finally:
            close = getattr(results, "close", None)
            if close is not None:
                close()
        wall = time.perf_counter() - start
        info.update(wall_seconds=wall, failures=failures)
        store.finish_run(run_id, info)
    return RunSummary(out, wall, len(tasks), episodes_total, failures, info)


def with_baselines(grid: Grid) -> Grid:
    """The grid plus a clean cell for every (env, victim, seeds) that lacks one."""
    extra = [clean_twin(c) for c in grid.cells if c.attacked]
    return Grid(
        [*grid.cells, *extra], grid.name, grid.n_envs, grid.budgets, grid.allow_env_mismatch
    )


@dataclass
class SweepResult:
    """Where a sweep wrote its files, and the run behind them."""

    grid: Grid
    run: RunSummary
    files: dict[str, Path]


def sweep(
    grid_toml: str | Path,
    out_dir: str | Path,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: ProgressCallback | None = None,
) -> SweepResult:
    """Run any ``GRID.toml`` into ``out_dir``: store, ``results.csv``, ``report.md``.

    A grid with more than one budget also gets a clean baseline per victim and
    ``budget_sweep.png``: damage (clean mean minus attacked mean) against the
    attack rate, one line per timing and noise across the budgets.

    The local backend spawns worker processes: from a script, call this under
    ``if __name__ == "__main__":``.

    Raises:
        GridError: the file is malformed, or a cell cannot be built (before any work);
            a victim whose file cannot be read (garbled weights, a manifest that does not
            verify) is not: its cells are n/a with the reason and the others run.
        FolderBusy: another live run writes into ``out_dir``.
    """
    from jamrl.experiments import figures, report

    grid = load_grid(grid_toml)
    budget_sweep = len(set(grid.budgets)) > 1
    watched = any(c.detectors for c in grid.cells)
    if budget_sweep or watched:  # a watched cell is scored against its clean twin
        grid = with_baselines(grid)
    problems = check_cells(grid.runnable, grid.allow_env_mismatch)
    unreadable = problems.unreadable
    refused = [c for c in grid.runnable if c.key in problems and c.victim not in unreadable]
    if refused:
        first = refused[0]
        raise GridError(
            f"cell {first.label} on {first.env} with {first.victim}: {problems[first.key]}"
        )
    # a victim file that cannot be read fails its own cells, not the grid
    grid = replace(grid, cells=mark_cells(grid.cells, problems))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with folder_lock(out):  # the run and the files derived from it: one writer
        summary = run_grid(grid, out, backend, workers, address, progress)
        files = {"store": summary.store_path}
        with Store(summary.store_path) as store:
            files["csv"] = report.write_results_csv(store, grid.cells, out / "results.csv")
            detection = ""
            if watched:
                from jamrl.experiments import detectors

                rows = detectors.detection_rows(store, grid.cells)
                files["detectors"] = detectors.write_csv(rows, out / "detectors.csv")
                detection = detectors.detection_markdown(rows)
            if budget_sweep:
                files["budget_sweep"] = figures.budget_sweep(
                    store, grid.cells, out / "budget_sweep.png"
                )
            files["report"] = report.write_sweep_report(
                store, grid, summary, files, out / "report.md", detection
            )
    return SweepResult(grid, summary, files)
