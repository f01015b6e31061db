"""``jamrl reproduce`` and ``jamrl sweep``: thin shells over ``jamrl.experiments``.

Both check their options and the output folder before any work, show one
progress bar on stderr and print where the files went. A run in which a task
failed, or in which no cell could run at all, exits 1 naming the cells and why;
a rerun with nothing left to do (every episode already stored) exits 0. Ctrl-C
stops a run with one line, ``aborted: N episodes kept; the same command resumes``
(N: the episodes in the folder's store), and exit code 130.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from jamrl.cli.common import UsageError, check_out_folder
from jamrl.cli.options import TrustPickle
from jamrl.cli.progress import progress_bar

BACKEND_HELP = "local (a process pool, one worker per core) or ray."
WORKERS_HELP = "Worker processes (default: one per core; for ray, the local Ray's CPUs)."
ADDRESS_HELP = "Ray cluster address to connect to, e.g. ray://head:10001 (with --backend ray)."


class Aborted(BaseException):
    """Ctrl-C during a command: ``jamrl.cli.main`` prints ``message`` and exits 130.

    Not a ``KeyboardInterrupt``, which typer turns into a silent exit 130, nor an
    ``Exception``, which a handler on the way could take for a failure.
    """

    def __init__(self, message: str = "aborted") -> None:
        super().__init__(message)
        self.message = message


def stored_episodes(folder: Path) -> int:
    """How many episodes the store in ``folder`` holds (0 without one), read-only."""
    from jamrl.experiments.store import STORE_NAME

    path = folder / STORE_NAME
    if not path.is_file():
        return 0
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5)
        try:
            return int(db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0])
        finally:
            db.close()
    except sqlite3.Error:  # made, but without its tables yet
        return 0


@contextmanager
def resumable(folder: Path) -> Iterator[None]:
    """Ctrl-C inside the block is ``Aborted`` saying what the store in ``folder`` kept."""
    try:
        yield
    except KeyboardInterrupt:
        n = stored_episodes(folder)
        raise Aborted(f"aborted: {n:,} episodes kept; the same command resumes") from None


def check_options(backend: str, workers: int | None, address: str | None) -> None:
    from jamrl.experiments.backends import check_backend

    try:
        check_backend(backend, workers, address)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc


def grid_progress(update: Any) -> Any:
    """Show a grid run's progress (``GridProgress``) on the one progress bar."""

    def show(p: Any) -> None:
        status = f"{p.cells_done}/{p.cells_total} {p.unit}"
        if p.unit.endswith("cells"):
            status += f", {p.episodes_per_second:.1f} ep/s"
        update(p.work_done, p.work_total, status)

    return show


def _print_stale(info: dict[str, Any]) -> None:
    """Say that stored episodes made with other package versions were run again."""
    if info.get("stale_episodes"):
        from rich.console import Console

        why = "; ".join(info.get("stale_changes", {}))
        Console(stderr=True).print(
            f"re-ran {info['stale_episodes']} stored episodes made with other versions ({why})",
            highlight=False,
        )


SWEEP_FILES = ("results.sqlite", "results.csv", "report.md", "budget_sweep.png", "detectors.csv")
REPRODUCE_FILES = (
    *SWEEP_FILES[:3],
    "table1.md",
    "fig1.png",
    "fig3.png",
    "oracle.md",
    "curves.csv",
    "curves.png",
    "curves.md",
    "defense.csv",
    "defense.png",
    "defense.md",
    "seeds.csv",
    "seeds.md",
    "seeds_curves.csv",
    "seeds_curves.png",
)
"""The files each command writes into its folder: none may be a folder."""
SHOWN_FAILURES = 10


def exit_if_failed(failures: list[str], where: str = "") -> None:
    """Exit 1 after naming the failed tasks (the first ``SHOWN_FAILURES`` distinct ones)."""
    if not failures:
        return
    from rich.console import Console

    err = Console(stderr=True, soft_wrap=True, highlight=False, markup=False, emoji=False)
    distinct = list(dict.fromkeys(failures))
    err.print(f"error: {len(failures)} task(s) failed{where}:")
    for line in distinct[:SHOWN_FAILURES]:
        err.print(f"  {line}")
    if len(distinct) > SHOWN_FAILURES:
        err.print(f"  ... and {len(distinct) - SHOWN_FAILURES} more")
    raise typer.Exit(1)


def _print_files(files: dict[str, Path], run: Any, missing: list[str]) -> None:
    """Where the files went; then exit 1 if a task failed or nothing could run."""
    from rich.console import Console

    console = Console(markup=False, emoji=False)
    for name, path in files.items():
        console.print(f"{name}: {path}")
    console.print(f"done in {run.wall_seconds:.1f} s")
    err = Console(stderr=True, soft_wrap=True, highlight=False, markup=False, emoji=False)
    exit_if_failed(run.failures, " (listed in report.md)")
    cells, n_missing = run.info.get("cells", 0), run.info.get("missing_cells", 0)
    if cells == n_missing:  # nothing could run: every cell n/a
        reasons = "; ".join(list(dict.fromkeys(missing))[:SHOWN_FAILURES]) or "no cells"
        err.print(f"error: no cell could run, 0 episodes: {reasons}")
        raise typer.Exit(1)
    if n_missing:
        reasons = "; ".join(list(dict.fromkeys(missing))[:SHOWN_FAILURES])
        err.print(f"note: {n_missing} of {cells} cell(s) n/a: {reasons}")
    if run.tasks == 0:
        console.print("nothing to do: every episode was already in the store")


def reproduce(
    quick: Annotated[
        bool, typer.Option("--quick", help="3 episodes per cell and noise instead of 30.")
    ] = False,
    out: Annotated[Path, typer.Option(help="Experiment folder; a rerun into it resumes.")] = Path(
        "reproduce"
    ),
    backend: Annotated[str, typer.Option(help=BACKEND_HELP)] = "local",
    workers: Annotated[int | None, typer.Option(help=WORKERS_HELP)] = None,
    address: Annotated[str | None, typer.Option(help=ADDRESS_HELP)] = None,
    curves: Annotated[
        bool,
        typer.Option(
            "--curves",
            help="Also every timing's damage at matched attack rates (1-50%), with 95% "
            "intervals: curves.csv, curves.png, curves.md. --quick writes a small version.",
        ),
    ] = False,
    oracle: Annotated[
        bool,
        typer.Option(
            "--oracle",
            help="Also the oracle timing at H = 40 (10 episodes per victim and noise; its "
            "lookahead simulates ahead of every step): oracle.md, each timing's damage as a "
            "fraction of the oracle's.",
        ),
    ] = False,
    defense: Annotated[
        bool,
        typer.Option(
            "--defense",
            help="Also every hardened zoo victim against its original: clean cost, every "
            "timing x noise at 5%, 10%, 25% and H = 40, transferred and adaptive PEPG, the "
            "oracle, with 95% intervals; defense.csv, defense.png, defense.md.",
        ),
    ] = False,
    detect: Annotated[
        bool,
        typer.Option(
            "--detect",
            help="Also the detection study: every timing x noise at 1%, 5% and 10% of frames "
            "(PEPG and the oracle at H = 40) watched by the victim's shipped detector (zoo "
            "NAME-detector): ROC-AUC, TPR at 1% clean FPR, delay, episodes flagged, the "
            "damage-vs-detectability frontier, mitigation and an adaptive attacker; "
            "detection/ (each cell a JSON file, so a rerun resumes).",
        ),
    ] = False,
    seeds: Annotated[
        bool,
        typer.Option(
            "--seeds",
            help="Also Table 1 on every training seed of the zoo's victims (NAME-sK entries; "
            "PEPG transferred from seed 0): mean and IQM damage over (training seed x "
            "episode) with stratified-bootstrap 95% intervals, each seed's row, and the damage "
            "curves' zero-out points at 5/10/25% on every seed; seeds.csv, seeds.md, "
            "seeds_curves.csv, seeds_curves.png.",
        ),
    ] = False,
) -> None:
    """Reproduce the paper's Table 1, Fig. 1 and Fig. 3 from the zoo's victims."""
    from jamrl.studies.reproduce import reproduce as run

    check_options(backend, workers, address)
    check_out_folder(out, REPRODUCE_FILES)
    try:
        label = "reproduce" + (" (quick)" if quick else "")
        with resumable(out), progress_bar(label, unit="steps") as update:
            result = run(
                out, quick, backend, workers, address, progress=grid_progress(update),
                curves=curves, oracle=oracle, defense=defense, detect=detect,
            )  # fmt: skip
        if seeds:
            from jamrl.studies.reproduce import FULL_EPISODES, N_ENVS, QUICK_EPISODES
            from jamrl.studies.seeds_study import run_seeds

            episodes = QUICK_EPISODES if quick else FULL_EPISODES
            with resumable(out), progress_bar("table1 seeds", unit="steps") as update:
                result.files.update(
                    run_seeds(out, episodes, backend, workers, address,
                              grid_progress(update), N_ENVS)
                )  # fmt: skip
    except (RuntimeError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    cells = [c for layout in result.layouts for c in layout.all_cells()]
    _print_stale(result.run.info)
    _print_files(result.files, result.run, [f"{c.victim}: {c.missing}" for c in cells if c.missing])


def sweep(
    grid: Annotated[Path, typer.Argument(help="The GRID.toml describing the axes.")],
    out: Annotated[
        Path | None, typer.Option(help="Experiment folder (default: GRID's name + '-results').")
    ] = None,
    backend: Annotated[str, typer.Option(help=BACKEND_HELP)] = "local",
    workers: Annotated[int | None, typer.Option(help=WORKERS_HELP)] = None,
    address: Annotated[str | None, typer.Option(help=ADDRESS_HELP)] = None,
    trust_pickle: TrustPickle = False,
) -> None:
    """Run any grid of envs x victims x timings x noises x budgets x betas x seeds."""
    from jamrl.errors import GridError
    from jamrl.experiments.engine import sweep as run
    from jamrl.victims.load import trusted_pickles

    check_options(backend, workers, address)
    if not grid.is_file():
        raise UsageError(f"grid file {str(grid)!r} not found")
    folder = out if out is not None else Path(f"{grid.stem}-results")
    check_out_folder(folder, SWEEP_FILES)
    result: Any
    try:
        bar = progress_bar(grid.stem, unit="steps")
        with trusted_pickles(trust_pickle), resumable(folder), bar as update:
            result = run(grid, folder, backend, workers, address, progress=grid_progress(update))
    except GridError as exc:
        raise UsageError(f"{grid}: {exc}") from exc
    except (RuntimeError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    missing = [f"{c.victim}: {c.missing}" for c in result.grid.missing]
    _print_stale(result.run.info)
    _print_files(result.files, result.run, missing)
