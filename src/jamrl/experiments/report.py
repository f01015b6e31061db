"""Reports derived from the store: ``results.csv``, Markdown tables, ``report.md``.

Nothing here runs an episode: every number is read back from the SQLite store,
so a report can be rebuilt at any time from an experiment folder. Every file is
written atomically (``jamrl.atomic``): a failed rewrite leaves the previous one.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from jamrl.atomic import atomic_path, write_text
from jamrl.experiments.grid import Cell, Grid
from jamrl.experiments.stats import Interval, interval
from jamrl.experiments.store import CellStats, Store

CSV_COLUMNS = (
    "cell",
    "env",
    "victim",
    "timing",
    "noise",
    "budget",
    "beta",
    "adversary",
    "adversary_sha256",
    "params",
    "seed",
    "episode",
    "return",
    "attacks",
    "steps",
    "status",
)
"""``results.csv``: one row per episode; ``seed`` reruns it (``--seed SEED --episodes 1``)."""


def in_force(cell: Cell) -> dict[str, Any]:
    """The cell's attack parameters in force, defaults included (``beta`` has its own column)."""
    from jamrl.attack import defaults_in_force

    if not cell.attacked:
        return {}
    try:
        params = defaults_in_force(cell.timing, cell.noise, dict(cell.params))
    except KeyError:  # a timing or noise this install does not have: what was given
        params = dict(cell.params)
    params = {k: v for k, v in params.items() if k not in ("beta", "adversary")}
    for name in ("log_gap", "rate", "lead"):  # not in force: the threshold is beta (own column)
        if name in params and params[name] is None:
            del params[name]
    return params


def _na(cell: Cell) -> str:
    return f"n/a ({cell.missing})"


def write_results_csv(store: Store, cells: Sequence[Cell], path: Path) -> Path:
    """One row per stored episode of ``cells`` with every setting needed to rerun it.

    A cell that cannot run gets one row with its reason in ``status`` and empty
    numbers; episodes that failed get ``status = "failed: ..."``. Each (cell,
    seed) is listed once, even when two cells' seed blocks overlap (``episode``
    then counts from the first block that has the seed).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    listed: set[tuple[str, int]] = set()
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for cell in cells:
            params = in_force(cell)
            if cell.env_kwargs:
                params["env_kwargs"] = dict(cell.env_kwargs)
            base = {
                "cell": cell.key,
                "env": cell.env,
                "victim": cell.victim,
                "timing": cell.timing,
                "noise": cell.noise,
                "budget": "" if cell.budget is None else cell.budget,
                "beta": cell.param("beta", ""),
                "adversary": cell.param("adversary", ""),
                "adversary_sha256": dict(cell.fingerprint).get("adversary", ""),
                "params": json.dumps(params, sort_keys=True) if params else "",
            }
            if cell.missing is not None:
                writer.writerow({**base, "status": _na(cell)})
                continue
            got = {e.seed: e for e in store.episodes(cell)}
            failed = store.failures(cell.key)
            for i, seed in enumerate(cell.seeds):
                if (cell.key, seed) in listed:
                    continue
                listed.add((cell.key, seed))
                row = {**base, "seed": seed, "episode": i}
                if seed in got:
                    e = got[seed]
                    row.update({"return": e.ret, "attacks": e.attacks, "steps": e.steps})
                    row["status"] = "ok"
                else:
                    row["status"] = f"failed: {failed[0]}" if failed else "not run"
                writer.writerow(row)
    return path


def fmt_stats(stats: CellStats, expected: int, digits: int = 2) -> str:
    """``mean ± std``, with ``(k/n ep.)`` when episodes are missing."""
    if stats.n == 0:
        return "not run"
    text = f"{stats.mean:.{digits}f} ± {stats.std:.{digits}f}"
    if stats.n < expected:
        text += f" ({stats.n}/{expected} ep.)"
    return text


def fmt_rate(stats: CellStats) -> str:
    return f"{100 * stats.attack_rate:.1f}% attacked ({stats.attacks_per_episode:.0f}/ep)"


@dataclass
class Layout:
    """A table of pooled cells: ``cells[(row, column)]`` lists the cells pooled there.

    Attributes:
        title: the table's heading.
        rows: (row id, label) in order.
        columns: (column id, heading) in order.
        cells: per (row, column), the cells to pool, in ``noises`` order
            (one clean cell for a baseline).
        noises: the noise of each pooled cell, for the per-noise breakdown.
        paper: the paper's (mean, std) per (row, column), when it reports them.
    """

    title: str
    rows: list[tuple[str, str]]
    columns: list[tuple[str, str]]
    cells: dict[tuple[str, str], list[Cell]] = field(default_factory=dict)
    paper: dict[tuple[str, str], tuple[float, float]] = field(default_factory=dict)

    def all_cells(self) -> list[Cell]:
        return [c for cs in self.cells.values() for c in cs]


def pooled(store: Store, cells: Sequence[Cell]) -> tuple[str | None, CellStats, int]:
    """(n/a or failure reason, pooled stats, expected episodes) of a table position."""
    missing = next((c for c in cells if c.missing is not None), None)
    if missing is not None:
        return _na(missing), CellStats.of([]), 0
    expected = sum(c.episodes for c in cells)
    stats = store.stats(*cells)
    if stats.n < expected:
        for c in cells:
            failed = store.failures(c.key)
            if failed:
                return f"failed: {failed[0]}", stats, expected
    return None, stats, expected


def paired_damage(
    store: Store, cells: Sequence[Cell], against: Sequence[Cell], of: str
) -> Interval | None:
    """The seed-paired difference of ``cells``' returns minus ``against``'s, pooled over
    the cells (each paired with the one of the same position, or with the single cell
    ``against`` holds), with its 95% interval; None where no seed pairs up."""
    if not cells or not against:
        return None
    refs = list(against) if len(against) == len(cells) else [against[0]] * len(cells)
    diffs = []
    for cell, ref in zip(cells, refs, strict=True):
        base = store.by_seed(ref)
        diffs += [e.ret - base[e.seed].ret for e in store.episodes(cell) if e.seed in base]
    return interval(diffs, of) if diffs else None


def layout_markdown(store: Store, layout: Layout, digits: int = 2) -> str:
    """The layout as a Markdown table: ours (mean ± std, attack rate), the seed-paired
    damage against the clean twin and against Random with their 95% intervals, and the
    paper's."""
    head = ["Model", *[h for _, h in layout.columns]]
    lines = [
        f"### {layout.title}",
        "",
        "Each cell: mean ± standard deviation of the return over the noises' episodes "
        "(bold), the share of frames attacked, Δ clean (the seed-paired difference attacked "
        "− clean, the same victim and seed) and Δ random (minus Random's return on the same "
        "seed and noise), each with its 95% BCa bootstrap interval of the mean difference, "
        "then the paper's number.",
        "",
        _row(head),
        _row(["---"] * len(head)),
    ]
    for row, label in layout.rows:
        out = [label]
        for col, _ in layout.columns:
            cells = layout.cells.get((row, col), [])
            reason, stats, expected = pooled(store, cells)
            parts = [reason] if reason else [f"**{fmt_stats(stats, expected, digits)}**"]
            if not reason and col != "baseline":
                parts.append(fmt_rate(stats))
                comparisons = [("clean", "baseline", "attacked − clean")]
                if col != "random":
                    comparisons.append(("random", "random", "attacked − random"))
                for name, ref_col, of in comparisons:
                    ref = layout.cells.get((row, ref_col), [])
                    if pooled(store, ref)[0] is not None:
                        continue
                    diff = paired_damage(store, cells, ref, of)
                    if diff is not None:
                        parts.append(f"Δ {name} {diff.text(f'+.{digits}f')}")
            if (row, col) in layout.paper:
                m, s = layout.paper[(row, col)]
                parts.append(f"paper {m:.1f} ± {s:.1f}")
            out.append("<br>".join(parts))
        lines.append(_row(out))
    return "\n".join(lines) + "\n"


def per_noise_markdown(store: Store, layout: Layout, digits: int = 2) -> str:
    """Each attacked position of the layout split by noise: one row per (row, noise)."""
    attacked = [(c, h) for c, h in layout.columns if c != "baseline"]
    head = ["Model", "Noise", *[h for _, h in attacked]]
    lines = [f"### {layout.title}: by noise", "", _row(head), _row(["---"] * len(head))]
    for row, label in layout.rows:
        noises: list[str] = []
        for col, _ in attacked:
            for c in layout.cells.get((row, col), []):
                if c.noise not in noises:
                    noises.append(c.noise)
        reasons = {pooled(store, layout.cells.get((row, col), []))[0] or "" for col, _ in attacked}
        if len(reasons) == 1 and (only := reasons.pop()).startswith("n/a"):
            lines.append(_row([label, "all", *[only] * len(attacked)]))  # a missing victim
            continue
        for noise in noises:
            out = [label, noise]
            for col, _ in attacked:
                cells = [c for c in layout.cells.get((row, col), []) if c.noise == noise]
                reason, stats, expected = pooled(store, cells)
                if reason:
                    out.append(reason)
                else:
                    out.append(f"{fmt_stats(stats, expected, digits)}<br>{fmt_rate(stats)}")
            lines.append(_row(out))
    return "\n".join(lines) + "\n"


def cells_markdown(store: Store, cells: Sequence[Cell], digits: int = 2) -> str:
    """One row per cell: its settings, mean ± std, attack rate, episodes."""
    head = [
        "env",
        "victim",
        "timing",
        "noise",
        "budget",
        "params",
        "seeds",
        "return",
        "attack rate",
    ]
    lines = [_row(head), _row(["---"] * len(head))]
    for c in cells:
        params = ", ".join(f"{k}={v}" for k, v in c.params) or "-"
        settings = [
            c.env,
            _short(c.victim),
            c.timing,
            c.noise,
            "-" if c.budget is None else str(c.budget),
            params,
            f"{c.seed}..{c.seed + c.episodes - 1}",
        ]
        reason, stats, expected = pooled(store, [c])
        if reason:
            lines.append(_row([*settings, reason, ""]))
        else:
            rate = fmt_rate(stats) if c.attacked else "-"
            lines.append(_row([*settings, fmt_stats(stats, expected, digits), rate]))
    return "\n".join(lines) + "\n"


def run_markdown(
    store: Store, extra: Mapping[str, Any] | None = None, cells: Sequence[Cell] | None = None
) -> str:
    """How the results were made: the builds behind ``cells``' episodes, every run.

    ``cells`` defaults to every episode in the store.
    """
    from jamrl.experiments.provenance import describe

    runs = store.runs()
    lines = ["## How this was run", ""]
    for key, value in (extra or {}).items():
        lines.append(f"- {key}: {value}")
    if not runs:
        return "\n".join(lines) + "\n"
    last = runs[-1]
    v = last.get("versions", {})
    made = store.made_with(cells)
    total = sum(n for _, n in made)
    if len(made) == 1:
        lines.append(f"- made with: {describe(made[0][0])} (all {total} episodes)")
    elif made:
        lines.append(f"- made with {len(made)} builds (versions that can change a number):")
        lines += [f"  - {n} of {total} episodes: {describe(b)}" for b, n in made]
    lines += [
        f"- machine: {last.get('machine', '?')}",
        "- packages: " + ", ".join(f"{k} {val}" for k, val in v.items()),
    ]
    stale = [(r["id"], r.get("stale_episodes", 0), r.get("stale_changes", {})) for r in runs]
    for run_id, n, why in ((i, n, w) for i, n, w in stale if n):
        lines.append(f"- run {run_id} re-ran {n} stale episodes ({'; '.join(why)})")
    lines += [
        "",
        "| run | started | backend | workers | tasks | episodes | wall time |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(r["started"]))
        wall = r.get("wall_seconds")
        wall_text = f"{wall:.1f} s" if wall is not None else "interrupted"
        backend = r.get("backend", r.get("requested_backend", "?"))
        if r.get("ray"):
            backend += f" (Ray {r['ray']}, {r.get('ray_address', 'local')})"
        lines.append(
            _row(
                [
                    str(r["id"]),
                    started,
                    backend,
                    str(r.get("workers", "?")),
                    str(r.get("tasks", "?")),
                    str(r.get("episodes", "?")),
                    wall_text,
                ]
            )
        )
    return "\n".join(lines) + "\n"


def compute_markdown(store: Store, groups: Mapping[str, Sequence[Cell]]) -> str:
    """Time spent per group of cells, largest first: workers' wall and CPU seconds.

    On a machine shared with other jobs the wall time grows and the CPU time
    does not: CPU seconds over the worker count is what an idle machine needs.
    """
    rows = []
    for name, cells in groups.items():
        unique = {c.key: c for c in cells if c.missing is None}.values()
        eps = [e for c in unique for e in store.episodes(c)]
        wall, cpu = sum(e.seconds for e in eps), sum(e.cpu_seconds for e in eps)
        rows.append((name, wall, cpu, sum(e.steps for e in eps), len(eps)))
    total = sum(r[2] for r in rows) or 1.0
    lines = [
        "| cells | worker wall time | worker CPU time | CPU share | episodes | steps "
        "| steps per CPU s |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, wall, cpu, steps, n in sorted(rows, key=lambda r: -r[2]):
        rate = f"{steps / cpu:,.0f}" if cpu > 0 else "-"
        lines.append(
            _row(
                [
                    name,
                    f"{wall:.1f} s",
                    f"{cpu:.1f} s",
                    f"{100 * cpu / total:.0f}%",
                    str(n),
                    f"{steps:,}",
                    rate,
                ]
            )
        )
    cpu_total = sum(r[2] for r in rows)
    lines += ["", f"Total: {cpu_total:.0f} CPU seconds of episodes."]
    return "\n".join(lines) + "\n"


def write_sweep_report(
    store: Store,
    grid: Grid,
    summary: Any,
    files: Mapping[str, Path],
    path: Path,
    detection: str = "",
) -> Path:
    """``report.md`` of a sweep: the cells' table, figures, n/a cells and the run;
    ``detection``: the watched cells' section (``jamrl.experiments.detectors``), if any."""
    lines = [f"# Sweep `{grid.name}`", ""]
    lines.append(
        f"{len(grid.cells)} cells ({len(grid.missing)} n/a); episode i of a cell is seeded "
        "with its base seed + i. Rows of every episode are in `results.csv`; the "
        f"store is `{summary.store_path.name}`."
    )
    lines += ["", cells_markdown(store, grid.cells)]
    if "budget_sweep" in files:
        lines += [
            "## Damage against attack rate",
            "",
            "Damage is the clean mean return minus the attacked mean return; each line is "
            "one timing and noise across the grid's budgets.",
            "",
            f"![budget sweep]({files['budget_sweep'].name})",
            "",
        ]
    if detection:
        lines += [detection]
    if summary.failures:
        lines += ["## Failures", "", *[f"- {f}" for f in summary.failures], ""]
    lines.append(run_markdown(store, cells=grid.cells))
    return write_text(path, "\n".join(lines))


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


def _short(spec: str) -> str:
    return spec if spec.startswith("zoo:") or len(spec) < 40 else "…" + spec[-37:]
