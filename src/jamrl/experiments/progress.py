"""Progress of a grid run, and the rich progress bar that shows it on stderr."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any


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

    @property
    def episodes_per_second(self) -> float:
        return self.episodes_done / self.elapsed if self.elapsed > 0 else 0.0

    @property
    def seconds_left(self) -> float | None:
        if self.work_done <= 0 or self.elapsed <= 0:
            return None
        return self.elapsed * (self.work_total - self.work_done) / self.work_done


ProgressCallback = Callable[[GridProgress], None]


@contextmanager
def progress_bar(label: str = "grid", log_every: float = 30.0) -> Iterator[ProgressCallback]:
    """One rich bar on stderr: cells done, episodes per second, time left.

    When stderr is not a terminal (a log file), a plain line every ``log_every`` s.
    """
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    err = Console(stderr=True)
    bar = Progress(
        TextColumn(label),
        BarColumn(),
        TextColumn("{task.fields[cells]} cells"),
        TextColumn("{task.fields[rate]} ep/s"),
        TimeRemainingColumn(),
        console=err,
        transient=False,
    )
    state: dict[str, Any] = {"task": None, "logged": -1e9}

    def update(p: GridProgress) -> None:
        cells = f"{p.cells_done}/{p.cells_total}"
        rate = f"{p.episodes_per_second:.1f}"
        if not err.is_terminal:
            final = p.cells_done == p.cells_total
            if p.elapsed - state["logged"] >= log_every or final:
                state["logged"] = p.elapsed
                left = p.seconds_left
                eta = f", ~{left:.0f} s left" if left is not None and not final else ""
                print(
                    f"{label}: {cells} cells, {p.episodes_done}/{p.episodes_total} episodes, "
                    f"{rate} ep/s after {p.elapsed:.0f} s{eta}",
                    file=sys.stderr,
                    flush=True,
                )
            return
        if state["task"] is None:
            bar.start()
            state["task"] = bar.add_task(label, total=max(p.work_total, 1e-9), cells="", rate="")
        bar.update(state["task"], completed=p.work_done, cells=cells, rate=rate)

    try:
        yield update
    finally:
        if state["task"] is not None:
            bar.stop()
