"""The one progress bar of the ``jamrl`` command: rich on a terminal, a line every 30 s in a log."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

Update = Callable[..., None]

UNITS = {"ep": "episodes", "gen": "generations"}
"""Short units as the progress lines write them out."""


@contextmanager
def progress_bar(
    label: str, unit: str | None = None, delay: float = 0.5, log_every: float = 30.0
) -> Iterator[Update]:
    """Yield ``update(done, total, status="")``; a bar on stderr once the work outlasts ``delay``.

    When stderr is not a terminal (a log file), one plain line every ``log_every`` seconds
    and at the end: ``label: 3/10 episodes after 4 s (0.8 episodes/s)``. ``unit`` says what
    ``done`` and ``total`` count (``"episodes"``, ``"steps"``; the short ``"ep"`` and
    ``"gen"`` are written out), beside the count and in the default status; None leaves
    the count bare. ``status`` is free text shown beside the bar (a return, a rate).
    """
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    unit = UNITS.get(unit, unit) if unit else None
    counts = f" {unit}" if unit else ""
    err = Console(stderr=True)
    start = time.perf_counter()
    bar = Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn(unit or ""),
        TextColumn("{task.fields[status]}"),
        TimeRemainingColumn(),
        console=err,
        transient=True,
    )
    task: list[Any] = []
    logged = [-1e9]

    def update(done: float, total: float, status: str = "") -> None:
        elapsed = time.perf_counter() - start
        status = status or f"{done / max(elapsed, 1e-9):.1f}{counts}/s"
        if not err.is_terminal:
            if elapsed - logged[0] >= log_every or done >= total:
                logged[0] = elapsed
                count = f"{_count(done)}/{_count(total)}{counts}"
                print(
                    f"{label}: {count} after {elapsed:.0f} s ({status})",
                    file=sys.stderr,
                    flush=True,
                )
            return
        if not task and elapsed < delay:
            return
        if not task:
            bar.start()
            task.append(bar.add_task(label, total=max(total, 1e-9), status=status))
        bar.update(task[0], completed=done, total=max(total, 1e-9), status=status)

    try:
        yield update
    finally:
        if task:
            bar.stop()


def _count(x: float) -> str:
    """A count as people read it: ``10,395,000``, not ``1.0395e+07``."""
    return f"{int(x):,}" if float(x).is_integer() else f"{x:,.1f}"
