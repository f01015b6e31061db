"""``jamrl reproduce --seeds``: Table 1 and the damage curves' points on every training seed.

Runs the cells of ``studies.seeds`` (Table 1 per training seed and the transfer table) and
of ``studies.seed_curves`` (the curves' zero-out points at 5/10/25% per seed) as one grid,
then writes ``seeds.md`` (both, with the readings that survive across seeds),
``seeds.csv``, ``seeds_curves.csv`` and ``seeds_curves.png``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from jamrl.experiments.engine import ProgressCallback, check_cells, run_grid
from jamrl.experiments.grid import Cell, Grid
from jamrl.experiments.store import Store
from jamrl.studies import seed_curves
from jamrl.studies.reproduce import SEED, mark_layouts
from jamrl.studies.seeds import (
    aggregate,
    markdown,
    seed_layouts,
    transfer_markdown,
    transfer_pairs,
    write_csv,
)
from jamrl.studies.skeleton import write_text


def run_seeds(
    out_dir: str | Path,
    episodes: int,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: ProgressCallback | None = None,
    n_envs: int = 10,
    names: Sequence[str] | None = None,
) -> dict[str, Path]:
    """Run Table 1 and the curves' points on every training seed into ``out_dir``: ``seeds.md``,
    ``seeds.csv``, ``seeds_curves.csv`` and ``seeds_curves.png``.

    ``names``: the zoo entries to take the victims from (default: the whole zoo).

    The folder is locked for the run (``jamrl.experiments.lock``); it may be the folder of a
    ``reproduce`` run, whose seed-0 episodes it then reuses.
    """
    from jamrl.experiments.lock import folder_lock

    Path(out_dir).mkdir(parents=True, exist_ok=True)
    with folder_lock(out_dir):
        return _run_seeds(out_dir, episodes, backend, workers, address, progress, n_envs, names)


def _run_seeds(
    out_dir: str | Path,
    episodes: int,
    backend: str,
    workers: int | None,
    address: str | None,
    progress: ProgressCallback | None,
    n_envs: int,
    names: Sequence[str] | None,
) -> dict[str, Path]:
    layouts = seed_layouts(episodes, names)
    cells: list[Cell] = [c for lay in layouts.values() for c in lay.all_cells()]
    mark_layouts(layouts.values(), check_cells(cells, allow_mismatch=True))
    cells = [c for lay in layouts.values() for c in lay.all_cells()]
    pairs = transfer_pairs(layouts, episodes, names)
    cells += [c for p in pairs for c in (p.transferred, p.retrained, p.reference)]
    curves = seed_curves.plan(replace(seed_curves.SEED_CURVES, episodes=episodes), SEED, names)
    cells += seed_curves.cells(curves)
    grid = Grid(cells, name="table1-seeds", n_envs=n_envs, allow_env_mismatch=True)
    summary = run_grid(grid, out_dir, backend, workers, address, progress)

    def play(more: Sequence[Cell]) -> object:
        extra = Grid(list(more), name="seeds-landing", n_envs=n_envs, allow_env_mismatch=True)
        return run_grid(extra, out_dir, backend, workers, address, progress)

    curves = seed_curves.land(summary.store_path, curves, play)
    out = Path(out_dir)
    others = [c for k, lay in layouts.items() if k != 0 for c in lay.all_cells()]
    others += [c for p in pairs for c in (p.transferred, p.retrained)]
    with Store(summary.store_path) as store:
        rows = aggregate(store, layouts)
        transfer = transfer_markdown(store, pairs)
        played = [e for c in others for e in store.episodes(c)]
        files, curves_text = seed_curves.write(store, curves, out)
    seeds = ", ".join(str(s) for s in layouts)
    text = (
        f"# Table 1 across training seeds ({seeds})\n\n"
        f"{episodes} episodes a noise per training seed. The {len(played):,} episodes of the "
        "training seeds other than 0 (the transfer table's included) took "
        f"{sum(e.cpu_seconds for e in played):,.0f} s of worker CPU time in all; this run (a "
        f"resumed one counts only what it did) {summary.wall_seconds:.0f} s.\n\n" + markdown(rows)
    )
    if transfer:
        text += "\n" + transfer
    text += "\n" + curves_text
    return {
        **files,
        "seeds_csv": write_csv(rows, out / "seeds.csv"),
        "seeds": write_text(out / "seeds.md", text),
    }
