"""Reproduce the paper's Table 1, Fig. 1 and Fig. 3 from the zoo's victims.

The grid: 3 scenarios x {DQN, A3C} x {Baseline, Random (H = 40), WMA,
PEPG-ASA, Lin et al. (beta = 0.3)} x {zero, gaussian, fgsm} x 30 episodes
(the baseline: 90 clean episodes), plus a second table that holds every timing
to the same budget H = 40 (the paper caps only Random and never reports how
many frames WMA or Lin attacked). The baseline's episode i is seeded
``SEED + i``; the zero, gaussian and fgsm cells take the seed blocks that
follow one another from ``SEED`` (``noise_seed``), so each timing's 90
attacked episodes are the baseline's 90 episodes, jammed.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from jamrl.experiments.engine import (
    ProgressCallback,
    RunSummary,
    check_cells,
    mark_cells,
    run_grid,
)
from jamrl.experiments.grid import SCENARIO_ENVS, Cell, Grid, make_cell
from jamrl.experiments.report import Layout
from jamrl.experiments.store import Store
from jamrl.studies import paper
from jamrl.studies.skeleton import write_text
from jamrl.victims.load import entry_env, victim_fingerprint

if TYPE_CHECKING:
    from jamrl.experiments.figures import ObservationPanel

SEED = 2020
"""The baseline's episode i runs on seed ``SEED + i``; see ``noise_seed``."""
FULL_EPISODES = 30
QUICK_EPISODES = 3
N_ENVS = 10
"""Environments stepped together inside a cell (batched victim inference)."""


def noise_seed(k: int, episodes: int) -> int:
    """First episode seed of the k-th noise's cell: the noises take consecutive blocks.

    With ``episodes`` per noise, a timing's three cells play exactly the
    baseline's ``3 * episodes`` episodes (seeds ``SEED ... SEED + 3 * episodes - 1``),
    so every attacked episode has a clean twin on the same seed.
    """
    return SEED + k * episodes


SCENARIO_LABELS = {"reacher": "Reacher", "banana": "Banana", "donkey": "Donkey"}


def victim_spec(scenario: str, algo: str) -> str:
    return f"zoo:{scenario}-{algo}"


def adversary_spec(victim: str, noise: str) -> str:
    """``zoo:<victim>-pepg-<noise>`` when the zoo has it, else ``zoo:<victim>-pepg``."""
    from jamrl.zoo.manifest import names

    name = victim.removeprefix("zoo:") if victim.startswith("zoo:") else Path(victim).stem
    specific = f"{name}-pepg-{noise}"
    if specific in names("adversary"):
        return f"zoo:{specific}"
    return f"zoo:{name}-pepg"


def _attack(
    column: str, budgeted: bool, adversary: str
) -> tuple[str, int | None, dict[str, str | float]]:
    """(timing, budget, params) of a Table 1 column."""
    cap = paper.H if budgeted else None
    if column == "random":
        return "random", paper.H, {}
    if column in ("wma", "lin"):
        return column, cap, {"beta": paper.BETA}
    if column == "pepg":
        return "pepg", cap, {"adversary": adversary}
    raise ValueError(column)


def table1_layouts(
    episodes: int = FULL_EPISODES,
    victims: Mapping[tuple[str, str], str] | None = None,
    adversaries: Mapping[tuple[str, str, str], str] | None = None,
    env_kwargs: Mapping[str, Mapping[str, object]] | None = None,
) -> tuple[Layout, Layout]:
    """Table 1 as the paper has it, and the same with every timing held to H = 40.

    ``victims[(scenario, algo)]`` and ``adversaries[(scenario, algo, noise)]``
    replace the zoo's specs (benchmarks use stand-ins); ``env_kwargs[scenario]``
    goes to ``gym.make``.
    """
    rows = [(f"{s}/{a}", f"{SCENARIO_LABELS[s]} · {a.upper()}") for s, a, _ in paper.ROWS]
    layouts = (
        Layout(
            f"Table 1: returns under attack (mean ± std over {3 * episodes} episodes; "
            f"Random H = {paper.H}, WMA and Lin beta = {paper.BETA}, uncapped)",
            rows,
            list(paper.COLUMNS),
        ),
        Layout(
            f"Every timing held to H = {paper.H} attacked frames per episode",
            rows,
            list(paper.COLUMNS),
        ),
    )
    for scenario, algo, _ in paper.ROWS:
        row = f"{scenario}/{algo}"
        victim = (victims or {}).get((scenario, algo), victim_spec(scenario, algo))
        env = entry_env(victim) or SCENARIO_ENVS[scenario]
        kwargs = dict((env_kwargs or {}).get(scenario, {}))
        baseline = make_cell(env, victim, seed=SEED, episodes=3 * episodes, env_kwargs=kwargs)
        for budgeted, layout in zip((False, True), layouts, strict=True):
            layout.cells[(row, "baseline")] = [baseline]
            for column, _ in paper.COLUMNS[1:]:
                cells = []
                for k, noise in enumerate(paper.NOISES):
                    adv = (adversaries or {}).get((scenario, algo, noise))
                    adv = adv or adversary_spec(victim, noise)
                    timing, budget, params = _attack(column, budgeted, adv)
                    seed = noise_seed(k, episodes)
                    cells.append(
                        make_cell(
                            env, victim, timing, noise, budget, params, seed, episodes, kwargs
                        )
                    )
                layout.cells[(row, column)] = cells
        for col, value in paper.TABLE1[(scenario, algo)].items():
            layouts[0].paper[(row, col)] = value
    return layouts


ORACLE_TIMINGS = ("random", "lin", "wma", "pepg")
"""The columns set beside the oracle at H = 40."""


def mark_layouts(layouts: Iterable[Layout], problems: Mapping[str, str]) -> None:
    """Cells that cannot be built become n/a with the reason (``engine.mark_cells``)."""
    for layout in layouts:
        for pos, cells in layout.cells.items():
            layout.cells[pos] = mark_cells(cells, problems)


@dataclass
class ReproduceResult:
    """The run and the files ``reproduce`` wrote."""

    run: RunSummary
    files: dict[str, Path]
    layouts: tuple[Layout, Layout]


def reproduce(
    out_dir: str | Path,
    quick: bool = False,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: ProgressCallback | None = None,
    victims: Mapping[tuple[str, str], str] | None = None,
    adversaries: Mapping[tuple[str, str, str], str] | None = None,
    env_kwargs: Mapping[str, Mapping[str, object]] | None = None,
    curves: bool = False,
    oracle: bool = False,
    defense: bool = False,
    detect: bool = False,
) -> ReproduceResult:
    """Run Table 1's grid into ``out_dir`` and write the tables, figures and report.

    Writes ``results.sqlite`` (the store; a rerun resumes it), ``results.csv``,
    ``table1.md``, ``fig1.png``, ``fig3.png`` and ``report.md``. Cells whose
    victim or adversary is not in the zoo (or cannot be built) are reported as
    n/a with the reason. ``quick`` runs 3 episodes per noise instead of 30.
    ``curves`` adds the damage-vs-rate curves (``jamrl.studies.damage_curves``:
    ``curves.csv``, ``curves.png``, ``curves.md``); ``quick`` always writes a small
    version of them (the Banana victims, zero-out, 5% and 10%). ``oracle`` adds the
    oracle timing at H = 40 (``jamrl.studies.strongest``: ``oracle.md``, every
    timing's damage as a fraction of the strongest attack found). ``defense`` adds the
    defence report (``jamrl.studies.defense``: ``defense.csv``, ``defense.png``,
    ``defense.md``, every hardened zoo victim against its original; ``quick``: a small
    version). ``detect`` adds
    the detection study (``jamrl.studies.detection``, into ``out_dir/detection``: every
    timing x noise x rate watched by the victim's shipped detector, the frontier figures,
    mitigation and the adaptive attacker; ``quick``: its small job).

    The local backend spawns worker processes: from a script, call this under
    ``if __name__ == "__main__":``. The folder is locked for the whole run, reports and
    curves included (``jamrl.experiments.lock``).
    """
    from jamrl.experiments.lock import folder_lock

    Path(out_dir).mkdir(parents=True, exist_ok=True)
    with folder_lock(out_dir):
        return _reproduce(
            out_dir, quick, backend, workers, address, progress, victims, adversaries,
            env_kwargs, curves, oracle, defense, detect,
        )  # fmt: skip


def _reproduce(
    out_dir: str | Path,
    quick: bool,
    backend: str,
    workers: int | None,
    address: str | None,
    progress: ProgressCallback | None,
    victims: Mapping[tuple[str, str], str] | None,
    adversaries: Mapping[tuple[str, str, str], str] | None,
    env_kwargs: Mapping[str, Mapping[str, object]] | None,
    curves: bool,
    oracle: bool,
    defense: bool,
    detect: bool = False,
) -> ReproduceResult:
    from jamrl.experiments import figures, report

    episodes = QUICK_EPISODES if quick else FULL_EPISODES
    layouts = table1_layouts(episodes, victims, adversaries, env_kwargs)
    cells = [c for layout in layouts for c in layout.all_cells()]
    mark_layouts(layouts, check_cells(cells))
    cells = [c for layout in layouts for c in layout.all_cells()]
    bound: list[Cell] = []
    if oracle:
        from jamrl.studies.strongest import oracle_cells

        bound = oracle_cells(layouts[1], paper.NOISES)
        bound = mark_cells(bound, check_cells(bound))
    grid = Grid([*cells, *bound], name="table1-quick" if quick else "table1", n_envs=N_ENVS)
    summary = run_grid(grid, out_dir, backend, workers, address, progress)
    out = Path(out_dir)
    files: dict[str, Path] = {"store": summary.store_path}
    start = time.perf_counter()
    with Store(summary.store_path) as store:
        files["csv"] = report.write_results_csv(store, grid.cells, out / "results.csv")
        tables = "\n".join(
            [
                report.layout_markdown(store, layouts[0]),
                report.layout_markdown(store, layouts[1]),
                report.per_noise_markdown(store, layouts[0]),
                report.per_noise_markdown(store, layouts[1]),
            ]
        )
        files["table1"] = write_text(out / "table1.md", "# Table 1, reproduced\n\n" + tables)
        if bound:
            from jamrl.studies.strongest import fraction_markdown

            oracle_text = (
                f"## Each timing against the strongest attack found (H = {paper.H})\n\n"
                + fraction_markdown(store, layouts[1], paper.NOISES, bound, ORACLE_TIMINGS)
            )
            files["oracle"] = write_text(out / "oracle.md", oracle_text)
            tables += "\n" + oracle_text
        files["fig1"] = figures.fig1(_fig1_panels(victims), out / "fig1.png", SEED)
        curve = _pepg_curve(layouts[0])
        files["fig3"] = figures.fig3(store, layouts[0], "banana/dqn", out / "fig3.png", curve)
        seconds = time.perf_counter() - start
        files["report"] = _write_report(
            store, grid, summary, layouts, tables, curve, out / "report.md", quick, seconds
        )
    if curves or quick:
        from jamrl.studies.damage_curves import QUICK_JOB, CurvesJob, run_curves

        job = QUICK_JOB if quick else CurvesJob()
        chosen = {}
        for label in job.victims:
            scenario, algo = label.split("-")
            spec = (victims or {}).get((scenario, algo), victim_spec(scenario, algo))
            if victim_fingerprint(spec) is not None:  # a missing victim has no curves
                chosen[label] = (spec, entry_env(spec) or SCENARIO_ENVS[scenario])
        files.update(run_curves(out, job, SEED, chosen, backend, workers, address, progress))
    if defense:
        from jamrl.studies import defense as report_defense

        plan = report_defense.QUICK_JOB if quick else report_defense.DefenseJob()
        files.update(
            report_defense.run_defense(
                out, plan, backend=backend, workers=workers, address=address, progress=progress
            )
        )
    if detect:
        from jamrl.studies import detection

        study = detection.QUICK_JOB if quick else detection.RESULTS_JOB
        found = detection.run_detection_study(out / "detection", study)
        files.update({f"detection_{name}": path for name, path in found.items()})
    return ReproduceResult(summary, files, layouts)


def _fig1_panels(victims: Mapping[tuple[str, str], str] | None) -> list[ObservationPanel]:
    from jamrl.experiments.figures import ObservationPanel

    panels = []
    for scenario in ("reacher", "banana", "donkey"):
        spec = (victims or {}).get((scenario, "dqn"), victim_spec(scenario, "dqn"))
        env = entry_env(spec) or SCENARIO_ENVS[scenario]
        present = victim_fingerprint(spec) is not None
        panels.append(
            ObservationPanel(
                SCENARIO_LABELS[scenario],
                env,
                spec if present else None,
                None if present else f"missing {spec}",
            )
        )
    return panels


def _pepg_curve(layout: Layout) -> Path | None:
    """The training curve CSV of Banana DQN's PEPG adversary, if the zoo has one."""
    from jamrl import zoo

    for c in layout.cells.get(("banana/dqn", "pepg"), []):
        adv = str(c.param("adversary", ""))
        if adv.startswith("zoo:"):
            path = zoo.ZOO_DIR / f"{adv[4:]}.curve.csv"
            if path.is_file():
                return path
    return None


def _write_report(
    store: Store,
    grid: Grid,
    summary: RunSummary,
    layouts: tuple[Layout, Layout],
    tables: str,
    curve: Path | None,
    path: Path,
    quick: bool,
    report_seconds: float,
) -> Path:
    from jamrl.experiments import report

    episodes = QUICK_EPISODES if quick else FULL_EPISODES
    lines = [
        "# Reproducing Yang et al. (ICASSP 2020): Table 1, Fig. 1, Fig. 3",
        "",
        f"{'Quick run: ' if quick else ''}{episodes} episodes per cell and noise "
        f"(the baseline: {3 * episodes} clean episodes, seeded {SEED} + i; the zero, "
        f"gaussian and fgsm cells replay its seeds in blocks of {episodes}, so every "
        "attacked episode has a clean twin), "
        f"{N_ENVS} environments stepped together per cell. Reacher and Donkey victims act "
        "on the discrete-action scenarios (`jamrl/ReacherDiscrete-v0`, "
        "`jamrl/DonkeyDiscrete-v0`); the paper's own numbers come from the Unity and "
        "Donkey simulators, so read their level loosely and their ordering closely.",
        "",
        _victims_markdown(layouts[0]),
    ]
    missing = sorted({c.missing for c in grid.cells if c.missing})
    if missing:
        lines += ["**n/a cells**: " + "; ".join(missing), ""]
    lines += [
        tables,
        "## Fig. 1: noisy observations",
        "",
        "![fig1](fig1.png)",
        "",
        "## Fig. 3: DQN on Banana, return per episode under each attack",
        "",
        "![fig3](fig3.png)",
        "",
    ]
    if curve is None:
        lines += [
            "(No PEPG-ASA training curve: the adversary's `.curve.csv` is not in the zoo.)",
            "",
        ]
    if summary.failures:
        lines += ["## Failures", "", *[f"- {f}" for f in summary.failures], ""]
    groups: dict[str, list[Cell]] = {}
    for (row, _), cells in layouts[0].cells.items():
        groups.setdefault(row, []).extend(cells)
    for (row, _), cells in layouts[1].cells.items():
        groups.setdefault(row, []).extend(cells)
    lines += [
        "## Where the time went",
        "",
        report.compute_markdown(store, groups),
        report.run_markdown(
            store,
            {
                "command": f"jamrl reproduce{' --quick' if quick else ''}",
                "this run's wall time": f"{summary.wall_seconds:.1f} s "
                f"({summary.tasks} tasks, {summary.episodes} episodes run; "
                f"the rest were already in the store)",
                "reports and figures": f"{report_seconds:.1f} s",
            },
        ),
    ]
    return write_text(path, "\n".join(lines))


def _victims_markdown(layout: Layout) -> str:
    from jamrl.errors import JamrlError
    from jamrl.zoo.manifest import read_manifest

    lines = ["| victim | env | sha256 | clean score (zoo manifest) |", "|---|---|---|---|"]
    for row, _ in layout.rows:
        cell = layout.cells[(row, "baseline")][0]
        try:
            meta = read_manifest(cell.victim, "victim") if cell.victim.startswith("zoo:") else None
        except JamrlError:
            meta = None
        if meta is not None:
            c = meta.get("clean", {})
            mean, std = c.get("mean_return", float("nan")), c.get("std_return", float("nan"))
            score = f"{mean:.2f} ± {std:.2f} ({c.get('episodes', '?')} ep.)"
            digest = str(meta.get("sha256", ""))[:12]
        else:
            score = cell.missing or "-"
            digest = dict(cell.fingerprint).get("victim", "")[:12]
        lines.append(f"| {cell.victim} | {cell.env} | {digest} | {score} |")
    return "\n".join(lines) + "\n"
