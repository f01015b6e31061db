"""Tests for grid progress: its derived rates and the stderr bar."""

from __future__ import annotations

import pytest

from jamrl.experiments.progress import GridProgress, progress_bar


def test_rates_and_time_left() -> None:
    p = GridProgress(2, 8, 10, 40, 25.0, 100.0, 5.0)
    assert p.episodes_per_second == pytest.approx(2.0)
    assert p.seconds_left == pytest.approx(15.0)
    assert GridProgress(0, 8, 0, 40, 0.0, 100.0, 0.0).seconds_left is None


def test_progress_bar_logs_plain_lines_off_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    with progress_bar("tiny", log_every=1e9) as update:
        update(GridProgress(0, 2, 0, 4, 0.0, 10.0, 0.1))
        update(GridProgress(1, 2, 2, 4, 5.0, 10.0, 0.5))  # within log_every: silent
        update(GridProgress(2, 2, 4, 4, 10.0, 10.0, 1.0))
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("tiny: 0/2 cells, 0/4 episodes")
    assert err[-1] == "tiny: 2/2 cells, 4/4 episodes, 4.0 ep/s after 1 s"
    assert len(err) == 2
