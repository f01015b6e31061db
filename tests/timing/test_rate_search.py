"""jamrl.timing.rate_search: the per-episode rate that lands a share of frames on R."""

from __future__ import annotations

import pytest

from jamrl.timing import rate_search as rs


def test_propose_keeps_inside_the_bracket_and_to_whole_frames() -> None:
    tried = [rs.Try(0.5, 0.4), rs.Try(0.7, 0.6)]
    rate = rs.propose(0.5, tried, 1000)
    assert rate is not None and 0.5 < rate < 0.7 and round(rate * 1000) == rate * 1000
    # the proportional guess would leave the bracket: bisect instead
    assert rs.propose(0.5, [rs.Try(0.5, 0.1), rs.Try(0.6, 0.9)], 1000) == pytest.approx(0.55)
    # one frame from the tried ones either way and both tried: nothing left
    assert rs.propose(0.5, [rs.Try(0.5, 0.49), rs.Try(0.501, 0.511)], 1000) is None


def test_quantize_rounds_to_frames_of_the_horizon() -> None:
    assert rs.quantize(0.0001, 100) == 0.01
    assert rs.quantize(1.5, 100) == 1.0


def test_land_many_searches_only_what_is_off_and_stops_at_the_aim() -> None:
    calls: list[dict[int, float]] = []

    def measure(rates: dict[int, float]) -> dict[int, float]:
        calls.append(dict(rates))
        return {i: 0.8 * r for i, r in rates.items()}  # a fifth of the frames unspent

    starts = [(0.25, 0.2, 0.25, 1000), (0.1, 0.1, 0.1, 1000)]
    tried = rs.land_many(starts, measure)
    assert all(set(c) == {0} for c in calls)  # the second is on its rate: never replayed
    pick = rs.landed(0.25, tried[0])
    assert abs(pick.share - 0.25) <= rs.TOLERANCE and pick.rate == pytest.approx(0.3125, abs=1e-3)
    assert rs.landed(0.1, tried[1]) is tried[1][0]


def test_landed_keeps_the_played_run_when_it_is_within_a_point() -> None:
    tried = [rs.Try(0.5, 0.492), rs.Try(0.51, 0.5)]
    assert rs.landed(0.5, tried) is tried[0]
    assert rs.landed(0.5, [rs.Try(0.5, 0.48), rs.Try(0.51, 0.5)]).rate == 0.51
