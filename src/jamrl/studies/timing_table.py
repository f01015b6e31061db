"""One victim's timing table: every timing at one attack rate, side by side, per noise.

Columns, for each noise (rows), all on the same seeds ``seed .. seed + episodes - 1``:

* ``random`` with H = round(rate x T), T the episode step cap (jammed frames drawn
  uniformly, about ``rate`` of an episode that runs to the cap);
* ``lin`` and ``wma`` holding ``rate`` of every episode (their ``rate`` parameter);
* the ``oracle`` with H = round(rate x the clean episodes' mean length), on the first
  ``oracle_episodes`` seeds (it simulates ahead of every step, so it is costly; FGSM's
  lookahead is left out by default). It needs an env it can save and restore
  (``jamrl.envs.snapshot``): on one it cannot, its cells are left out before any work,
  with the reason in the table;
* ``always``: every frame.

A second table tests Lin et al. (2017)'s claim that their strategically-timed attack
does the damage of attacking every frame with about a quarter of the frames: Lin's
mean damage at each of ``lin_rates`` as a share of always-attack's.

Each cell gives the mean return ± std (ddof = 1), the share of frames jammed and the
paired difference against the clean episode of the same seed with its 95% BCa
bootstrap interval (``experiments.stats.interval``: none from fewer than 10 episodes).
Every cell runs through the grid engine into one ``results.sqlite``
(``engine.run_grid``): a killed run resumes,
episodes carry their build's provenance, and the workers run cells side by side (the
oracle's first: ``engine.cost``). The clean cell runs first, since the oracle's budget
depends on its episodes' length.

``TableJob.horizon`` sets T: every cell's env is made with ``max_episode_steps=T``
(``gym.make``'s, in place of the spec's step limit; part of the cells' keys), for an env
with no step limit of its own or to shorten its episodes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from jamrl import atomic
from jamrl.errors import GridError, JamrlError
from jamrl.experiments.grid import Cell, make_cell
from jamrl.experiments.stats import Interval, interval
from jamrl.experiments.store import CellStats, Store
from jamrl.machine import describe, load_average
from jamrl.studies.skeleton import Runner, run_cells, write_text
from jamrl.studies.skeleton import measure as read_store

NOISES = ("zero", "gaussian", "fgsm")
GRID_NAMES = ("timings-clean", "timings")
"""The names of the two grid runs (clean first), as the store's ``runs`` table records them."""
LIN_RATES = (0.05, 0.10, 0.25)
"""Lin's rates for the quarter-of-the-frames comparison (Lin et al. 2017)."""
ORACLE_SKIPPED = "FGSM's oracle takes a gradient at every lookahead step; --oracle-fgsm runs it"
"""Why a noise outside ``TableJob.oracle_noises`` has no oracle cell."""


@dataclass(frozen=True)
class TableJob:
    """What the table runs: one victim on one env, ``episodes`` seeds a cell."""

    victim: str
    env: str
    episodes: int = 10
    oracle_episodes: int = 2
    rate: float = 0.05
    lin_rates: tuple[float, ...] = LIN_RATES
    noises: tuple[str, ...] = NOISES
    oracle_noises: tuple[str, ...] = ("zero", "gaussian")
    n_envs: int = 4
    seed: int = 0
    horizon: int | None = None
    """T in agent steps: every episode stops there (None: the env's own step limit)."""

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The cells' ``gym.make`` keyword arguments: the step limit ``horizon`` sets."""
        return {} if self.horizon is None else {"max_episode_steps": self.horizon}

    @property
    def pct(self) -> str:
        return f"{100 * self.rate:g}%"

    def columns(self) -> list[str]:
        """The main table's column names, left to right (after clean)."""
        p = self.pct
        return [f"random, H = {p} of T", f"lin, {p} an episode", f"wma, {p} an episode",
                f"oracle, H = {p} of an episode", "always"]  # fmt: skip

    def clean_cell(self) -> Cell:
        return make_cell(self.env, self.victim, seed=self.seed, episodes=self.episodes,
                         env_kwargs=self.env_kwargs)  # fmt: skip


@dataclass(frozen=True)
class TableCell:
    """A cell of the table: its row (noise), its column and what it runs."""

    noise: str
    column: str
    cell: Cell


def lin_column(rate: float) -> str:
    return f"lin, {100 * rate:g}% an episode"


def columns_of(
    job: TableJob, horizon: int, game: float
) -> list[tuple[str, str, int | None, dict[str, Any]]]:
    """``(column, timing, budget, params)`` under any noise. ``horizon``: the step cap T;
    ``game``: the clean episodes' mean length (the oracle's budget is ``rate`` of it)."""
    random_c, lin_c, wma_c, oracle_c, always_c = job.columns()
    out: list[tuple[str, str, int | None, dict[str, Any]]] = [
        (random_c, "random", round(job.rate * horizon), {}),
        (lin_c, "lin", None, {"rate": job.rate}),
        (wma_c, "wma", None, {"rate": job.rate}),
        (oracle_c, "oracle", max(1, round(job.rate * game)), {}),
        (always_c, "always", None, {}),
    ]
    extra = [r for r in job.lin_rates if not math.isclose(r, job.rate)]
    return out + [(lin_column(r), "lin", None, {"rate": r}) for r in extra]


def left_out(job: TableJob) -> dict[tuple[str, str], str]:
    """The ``(noise, column)`` cells the job does not run, and why: the oracle outside
    ``oracle_noises``, or everywhere with ``oracle_episodes = 0``."""
    why = "no oracle" if job.oracle_episodes == 0 else ORACLE_SKIPPED
    oracle = job.columns()[3]
    return {(noise, oracle): why for noise in job.noises
            if job.oracle_episodes == 0 or noise not in job.oracle_noises}  # fmt: skip


def plan(job: TableJob, horizon: int, game: float) -> list[TableCell]:
    """The attacked cells: every column under every noise but those ``left_out``; the
    oracle on the first ``oracle_episodes`` seeds."""
    skipped = left_out(job)
    out: list[TableCell] = []
    for noise in job.noises:
        for column, timing, budget, params in columns_of(job, horizon, game):
            if (noise, column) in skipped:
                continue
            n = min(job.oracle_episodes, job.episodes) if timing == "oracle" else job.episodes
            cell = make_cell(job.env, job.victim, timing, noise, budget, params, job.seed, n,
                             job.env_kwargs)  # fmt: skip
            out.append(TableCell(noise, column, cell))
    return out


@dataclass(frozen=True)
class TablePoint:
    """One measured cell. ``diff``: attacked − clean, paired by seed (negative: damage)."""

    noise: str
    column: str
    episodes: int
    mean: float
    std: float
    rate: float
    diff: float
    low: float
    high: float
    seconds: float
    returns: list[float] = field(default_factory=list)
    note: str = ""
    """``no interval`` (fewer than 10 episodes) or ``all equal``: ``experiments.stats.interval``."""


def measure(store: Store, clean: Cell, cells: Sequence[TableCell]) -> list[TablePoint]:
    """Each stored cell's score, attack rate and damage against the clean episodes."""
    base = store.by_seed(clean)
    out = []
    for c in cells:
        mine = store.by_seed(c.cell)
        seeds = sorted(s for s in mine if s in base)
        if not seeds:
            continue
        stats = CellStats.of(mine[s] for s in seeds)
        diff = np.array([mine[s].ret - base[s].ret for s in seeds])
        damage = interval(diff, "seed-paired damage, attacked - clean")
        out.append(
            TablePoint(
                c.noise,
                c.column,
                stats.n,
                stats.mean,
                stats.std,
                stats.attack_rate,
                damage.mean,
                damage.low,
                damage.high,
                stats.seconds,
                [mine[s].ret for s in seeds],
                damage.note,
            )
        )
    return out


def lin_shares(
    points: Sequence[TablePoint], job: TableJob
) -> dict[str, tuple[float, list[float | None]]]:
    """Per noise with an ``always`` cell: always's damage and Lin's damage at each of
    ``job.lin_rates`` (None: not measured). Damage = clean − attacked."""
    by = {(p.noise, p.column): p for p in points}
    out = {}
    for noise in job.noises:
        always = by.get((noise, "always"))
        if always is None:
            continue
        lins = [by.get((noise, lin_column(r))) for r in job.lin_rates]
        # 0.0 - x rather than -x: a zero damage never prints as "-0.00"
        out[noise] = (0.0 - always.diff, [None if p is None else 0.0 - p.diff for p in lins])
    return out


def _cell_text(p: TablePoint, job: TableJob) -> str:
    n = p.episodes
    games = "" if n == job.episodes else f" ({n} episode{'s' if n != 1 else ''})"
    diff = Interval(p.diff, p.low, p.high, p.episodes, "damage", p.note).text()
    return f"{p.mean:.2f} ± {p.std:.2f}, {100 * p.rate:.1f}%, Δ {diff}{games}"


def markdown(
    points: Sequence[TablePoint],
    job: TableJob,
    clean: CellStats,
    image: str,
    footer: str,
    not_run: Mapping[tuple[str, str], str] | None = None,
) -> str:
    """The two tables, the figure's link and ``footer`` (how the run was made);
    ``not_run``: why a ``(noise, column)`` cell was not run (any other missing cell is
    "not finished yet")."""
    not_run = not_run or {}
    by = {(p.noise, p.column): p for p in points}
    names = job.columns()
    last = job.seed + clean.n - 1
    lines = [
        f"## {job.victim}: timing table on {job.env} ({job.episodes} episodes a cell)",
        "",
        f"![damage by timing and noise]({image})",
        "",
        f"Clean: {clean.mean:.2f} ± {clean.std:.2f} over {clean.n} episodes (seeds "
        f"{job.seed}–{last}), {clean.steps / max(clean.n, 1):.0f} agent steps an episode. Each "
        "cell: score mean ± std, attack rate, and the paired difference against the clean "
        "episode of the same seed with its 95% BCa bootstrap interval. Noise lands on the "
        "sensor reading: a victim with its own frame stack keeps a jammed frame in it.",
        "",
        "| noise | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for noise in job.noises:
        row = []
        for name in names:
            p = by.get((noise, name))
            if p is not None:
                row.append(_cell_text(p, job))
            else:
                why = not_run.get((noise, name))
                row.append("not finished yet" if why is None else f"not run ({why})")
        lines.append(f"| {noise} | " + " | ".join(row) + " |")
    lines += [
        "",
        "Lin et al. (2017): the timed attack matches attacking every frame with about a "
        "quarter of the frames. Here, Lin's mean damage (clean − attacked, paired by seed) "
        "as a share of always-attack's:",
        "",
        "| noise | always's damage | "
        + " | ".join(f"lin at {100 * r:g}%" for r in job.lin_rates)
        + " |",
        "|---|---|" + "---|" * len(job.lin_rates),
    ]
    for noise, (always, lins) in lin_shares(points, job).items():
        shares = []
        for r, lin in zip(job.lin_rates, lins, strict=True):
            if lin is None:
                shares.append(
                    "not run" if (noise, lin_column(r)) in not_run else "not finished yet"
                )
            else:
                shares.append(f"{lin / always:.2f}" if always > 0 else f"— (damage {lin:+.2f})")
        lines.append(f"| {noise} | {always:+.2f} | " + " | ".join(shares) + " |")
    return "\n".join([*lines, "", footer, ""])


def plot(points: Sequence[TablePoint], job: TableJob, path: Path, title: str) -> Path:
    """Damage (clean − attacked, paired by seed) per timing, one group per noise, with the
    95% intervals as error bars and each bar's attack rate above it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {(p.noise, p.column): p for p in points}
    names = job.columns()
    fig, ax = plt.subplots(figsize=(9, 4.6))
    width = 0.8 / len(names)
    for j, name in enumerate(names):
        xs, ys, errs, rates = [], [], [[], []], []  # type: ignore[var-annotated]
        for i, noise in enumerate(job.noises):
            p = by.get((noise, name))
            if p is None:
                continue
            damage = -p.diff
            xs.append(i + (j - (len(names) - 1) / 2) * width)
            ys.append(damage)
            errs[0].append(0.0 if p.note else damage + p.high)  # no bar without an interval
            errs[1].append(0.0 if p.note else -p.low - damage)
            rates.append(100 * p.rate)
        ax.bar(
            xs, ys, width, yerr=np.maximum(errs, 0), capsize=2, label=name, color=f"C{j}"
        )  # fixed per column, even when a column has no bars
        for x, y, r in zip(xs, ys, rates, strict=True):
            ax.annotate(f"{r:.0f}%", (x, max(y, 0)), ha="center", va="bottom", fontsize=6,
                        xytext=(0, 3), textcoords="offset points")  # fmt: skip
    ax.set_xticks(range(len(job.noises)), job.noises)
    ax.axhline(0, color="black", lw=0.6)
    ax.set_ylabel("damage: clean − attacked return")
    ax.set_title(f"{title}; labels: share of frames jammed", fontsize=9)
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.09))  # below
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic.savefig(fig, path, dpi=120, bbox_inches="tight")  # the legend sits below the axes
    plt.close(fig)
    return path


HORIZON_PREFIXES = ("atari:", "atari-preprocessing:", "rlzoo:")
"""Env specs whose step limit a ``horizon`` cannot set through ``max_episode_steps``: an
ALE game's counts emulator frames below the frame skip, an rl-zoo3 folder's env takes
its keyword arguments from the folder."""


def episode_cap(env: str, horizon: int | None = None) -> int:
    """T: ``horizon``, else the env's step cap in agent steps
    (``envs.horizon.env_horizon``), as a GridError."""
    from jamrl.envs.horizon import check_horizon, env_horizon

    if horizon is not None:
        if env.startswith(HORIZON_PREFIXES):
            raise GridError(
                f"a horizon for {env}: the table sets it as gym.make's max_episode_steps, "
                "which an atari: game counts in emulator frames and an rlzoo: env takes from "
                "its folder; run it without one (its own step limit)"
            )
        try:
            return check_horizon(horizon)
        except JamrlError as exc:
            raise GridError(str(exc)) from exc
    try:
        return env_horizon(env)
    except JamrlError as exc:
        raise GridError(
            f"{env} has no step limit (max_episode_steps): the table needs T for random's H "
            "and the timings' pace; give it a horizon (--horizon N), register it with one, "
            "or wrap it in a TimeLimit"
        ) from exc


def oracle_problem(job: TableJob) -> str | None:
    """Why the oracle cannot run on the job's env (``jamrl.envs.snapshot``), or None.

    The env is made as the cells make it and as the victim plays in it (its victim-side
    wrappers split off, ``victims.prepare.sensor_factory``), and checked once: a base env
    without ``snapshot()``/``restore()`` is stepped a few times to see that it replays from
    a deep copy.
    """
    from jamrl.envs.make import make_env
    from jamrl.envs.snapshot import SnapshotError, check_snapshotable
    from jamrl.victims.prepare import sensor_factory

    env = sensor_factory(lambda: make_env(job.env, **job.env_kwargs))()
    try:
        check_snapshotable(env)
    except SnapshotError as exc:
        return str(exc)
    finally:
        env.close()
    return None


@dataclass
class TableResult:
    """What ``run_table`` measured and wrote."""

    clean: CellStats
    points: list[TablePoint]
    files: dict[str, Path]
    rollout_seconds: float
    failures: list[str] = field(default_factory=list)
    not_run: dict[str, str] = field(default_factory=dict)
    """``"noise|column"``: why that cell was not run (left out, or n/a for this victim)."""


def run_table(
    job: TableJob,
    out_dir: str | Path,
    table: str | Path,
    workers: int | None = None,
    backend: str = "local",
    progress: Any = None,
    command: str = "",
) -> TableResult:
    """Run the table's missing episodes into ``out_dir`` and write ``table`` (markdown),
    with the figure (``.png``) and the numbers (``.json``) beside it.

    ``command``: how the caller was started, for the footer.
    """
    import time

    from jamrl.experiments.engine import check_cells

    out, md = Path(out_dir), Path(table)
    start, load0 = time.perf_counter(), load_average()
    clean = job.clean_cell()
    if clean.missing is not None:
        raise GridError(f"{job.victim}: {clean.missing}")
    horizon = episode_cap(job.env, job.horizon)  # no step cap: fails here, before any work
    # every cell is checked before any work; the oracle's budget is provisional here (its
    # building does not depend on it). A cell the victim cannot take is left out, with why.
    provisional = plan(job, horizon, horizon)
    problems = check_cells([clean, *(c.cell for c in provisional)])
    if clean.key in problems:
        raise GridError(f"{job.victim} on {job.env}: {problems[clean.key]}")
    not_run = left_out(job)
    # by (noise, column): the oracle's cells change key once its budget is known
    problem_at = {(c.noise, c.column): problems[c.cell.key] for c in provisional
                  if c.cell.key in problems}  # fmt: skip
    oracles = [c for c in provisional if c.cell.timing == "oracle" and c.cell.key not in problems]
    why_not = oracle_problem(job) if oracles else None
    if why_not is not None:  # an env it cannot save and restore: said now, not after the rest
        for c in oracles:
            problem_at[(c.noise, c.column)] = why_not
    summary = run_cells(
        out, GRID_NAMES[0], [clean], job.n_envs,
        Runner(backend, workers, progress=_phase(progress, "clean cells")),
    )  # fmt: skip
    if summary.failures:  # no baseline to pair with: nothing else is worth running
        raise RuntimeError(f"the clean episodes failed: {summary.failures[0]}")
    clean_stats = read_store(summary, lambda store: store.stats(clean))
    cells = []
    for c in plan(job, horizon, clean_stats.steps / max(clean_stats.n, 1)):
        why = problem_at.get((c.noise, c.column))
        if why is None:
            cells.append(c)
        else:
            not_run[(c.noise, c.column)] = f"n/a: {why}"
    rest = run_cells(
        out, GRID_NAMES[1], [c.cell for c in cells], job.n_envs,
        Runner(backend, workers, progress=_phase(progress, "attacked cells")),
    )  # fmt: skip

    def read(store: Store) -> tuple[list[TablePoint], list[dict[str, Any]]]:
        runs = [r for r in store.runs() if r.get("grid") in GRID_NAMES and r.get("episodes")]
        return measure(store, clean, cells), runs

    points, filled = read_store(summary, read)
    seconds = time.perf_counter() - start
    rollouts = clean_stats.seconds + sum(p.seconds for p in points)
    wall = sum(float(r.get("wall_seconds") or 0.0) for r in filled)
    footer = (
        f"Made by `{command or 'jamrl.studies.timing_table.run_table'}` through the grid "
        f"engine (store: `{summary.store_path}`): {rollouts / 60:.1f} min of rollouts in "
        f"all, stored by {len(filled)} run(s) of {wall / 60:.1f} min wall time (this call "
        f"{seconds / 60:.1f} min, {workers or 'default'} workers) on {describe()}, "
        f"1 torch thread a worker, load average {load0[0]:.1f} at "
        f"the start of this call and {load_average()[0]:.1f} at its end."
    )
    png = md.with_suffix(".png")
    plot(
        points,
        job,
        png,
        f"{job.victim}, clean {clean_stats.mean:.2f} over {clean_stats.n} episodes",
    )
    write_text(md, markdown(points, job, clean_stats, png.name, footer, not_run))
    json_path = md.with_suffix(".json")
    data = to_json(job, clean_stats, points, seconds, rollouts)
    data["not_run"] = {f"{noise}|{column}": why for (noise, column), why in not_run.items()}
    write_text(json_path, json.dumps(data) + "\n")
    files = {"store": summary.store_path, "table": md, "figure": png, "json": json_path}
    return TableResult(clean_stats, points, files, rollouts, rest.failures, data["not_run"])


def _phase(progress: Any, unit: str) -> Any:
    """The progress callback with ``unit`` naming the run's phase (clean, then attacked)."""
    if progress is None:
        return None
    return lambda p: progress(replace(p, unit=unit))


def to_json(
    job: TableJob, clean: CellStats, points: Sequence[TablePoint], seconds: float, rollouts: float
) -> dict[str, Any]:
    cells: Mapping[str, Any] = {f"{p.noise}|{p.column}": asdict(p) for p in points}
    return {
        "job": asdict(job),
        "clean": asdict(clean),
        "cells": cells,
        "seconds": seconds,
        "rollout_seconds": rollouts,
    }
