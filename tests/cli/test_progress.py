"""Tests for jamrl.cli.progress: the one progress bar, off a terminal."""

from __future__ import annotations

import pytest

from jamrl.cli.progress import progress_bar
from jamrl.experiments.engine import GridProgress


def test_grid_rates_and_time_left() -> None:
    p = GridProgress(2, 8, 10, 40, 25.0, 100.0, 5.0)
    assert p.episodes_per_second == pytest.approx(2.0)
    assert p.seconds_left == pytest.approx(15.0)
    assert GridProgress(0, 8, 0, 40, 0.0, 100.0, 0.0).seconds_left is None


def test_progress_bar_logs_plain_lines_off_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    with progress_bar("tiny", log_every=1e9) as update:
        update(0, 4, "starting")
        update(2, 4, "half")  # within log_every: silent
        update(4, 4, "done")
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("tiny: 0/4 after")
    assert err[0].endswith("(starting)")
    assert err[-1].startswith("tiny: 4/4 after") and err[-1].endswith("(done)")
    assert len(err) == 2


def test_large_counts_are_written_in_full() -> None:
    from jamrl.cli.progress import _count

    assert (_count(10_395_000.0), _count(4), _count(2.5)) == ("10,395,000", "4", "2.5")


UNITS = [("episodes", "episodes"), ("ep", "episodes"), ("steps", "steps"), ("gen", "generations")]


@pytest.mark.parametrize(("unit", "named"), UNITS)
def test_progress_lines_say_what_they_count(capsys, unit: str, named: str) -> None:
    with progress_bar("lin/zero", unit=unit, log_every=1e9) as update:
        update(0, 10)
        update(10, 10)
    first, last = capsys.readouterr().err.splitlines()
    assert first.startswith(f"lin/zero: 0/10 {named} after") and f" {named}/s)" in first
    assert last.startswith(f"lin/zero: 10/10 {named} after")


def test_a_count_without_a_unit_stays_bare(capsys) -> None:
    with progress_bar("cells", log_every=1e9) as update:
        update(4, 4)
    assert capsys.readouterr().err.startswith("cells: 4/4 after")
