"""Land the curves' rated cells on their target share of the frames played.

``jamrl.timing.rate_search`` searches the per-episode rate; here each try is a cell of
the store (the same seeds, another ``rate``), played through a resumable grid run, so a
rerun replays nothing and every try stays on record.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

from jamrl.experiments.grid import Cell
from jamrl.timing.rate_search import land_many, landed


def with_rate(cell: Cell, rate: float, lead: float | None = None) -> Cell:
    """``cell`` with its per-episode ``rate`` (and the gate's ``lead``, when given)
    replaced: the same seeds, the same all else."""
    params = {k: v for k, v in cell.params if k != "lead"}
    params["rate"] = rate
    if lead is not None:
        params["lead"] = lead
    return replace(cell, params=tuple(sorted(params.items())))  # as make_cell keeps them


def _played(cell: Cell, share: float | None) -> float:
    if share is None or not math.isfinite(share):
        raise ValueError(f"cell {cell.key} has not been played")
    return share


def land(
    cells: Sequence[tuple[Cell, float]],
    shares: Callable[[Sequence[Cell]], list[float | None]],
    play: Callable[[Sequence[Cell]], object],
    horizon: Callable[[str], int],
    log: Callable[[str], None] | None = None,
) -> list[tuple[Cell, tuple[Cell, ...]]]:
    """Each (cell, target) as played, or at the per-episode rate that lands its share, with
    the cells its search played (none for a cell on its target).

    Args:
        cells: rated cells (a ``rate`` parameter) already played, with their targets.
        shares: played cells' attacked frames / frames played (None: not played).
        play: plays cells (a store-backed grid run: a rerun resumes).
        horizon: an env id's episode length T.
        log: told of each round.

    The cells still off their target search together, one ``play`` call a round.
    """
    first = shares([c for c, _ in cells])
    starts = [
        (float(c.param("rate")), _played(c, g), target, horizon(c.env))
        for (c, target), g in zip(cells, first, strict=True)
    ]

    played: list[list[Cell]] = [[] for _ in cells]

    def measure(rates: dict[int, tuple[float, float | None]]) -> dict[int, float]:
        tries = {i: with_rate(cells[i][0], r, lead) for i, (r, lead) in rates.items()}
        for i, c in tries.items():
            played[i].append(c)
        play(list(tries.values()))
        got = shares(list(tries.values()))
        return {i: _played(c, g) for (i, c), g in zip(tries.items(), got, strict=True)}

    out = []
    searched = land_many(starts, measure, log)
    for (cell, target), tried, cs in zip(cells, searched, played, strict=True):
        pick = landed(target, tried)
        kept = cell if pick is tried[0] else with_rate(cell, pick.rate, pick.lead)
        out.append((kept, tuple(cs)))
    return out
