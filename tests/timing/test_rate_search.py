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


def test_a_proposed_rate_is_whole_frames_from_one_to_fewer_than_the_horizon() -> None:
    assert rs.propose(0.5, [rs.Try(0.01, 0.0)], 100) == 0.02  # nothing jammed: doubled
    assert rs.propose(0.9, [rs.Try(0.9, 0.5)], 100) == 0.99  # a rate stays below 1
    assert rs.propose(0.005, [rs.Try(0.005, 0.5)], 100) == 0.01  # and jams a frame at least


def test_land_many_searches_only_what_is_off_and_stops_at_the_aim() -> None:
    calls: list[dict[int, float]] = []

    def measure(rates: dict[int, tuple[float, float | None]]) -> dict[int, float]:
        calls.append({i: r for i, (r, _) in rates.items()})
        return {i: 0.8 * r for i, (r, _) in rates.items()}  # a fifth of the frames unspent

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


def test_a_share_that_jumps_over_the_target_is_landed_by_the_gates_lead() -> None:
    # as donkey-dqn's 30-step crashes: below 633 frames 48.5%, from 634 on 52.1%, whatever
    # the rate; a lead of half a frame lands between
    def share(rate: float, lead: float | None) -> float:
        if lead is not None and lead < 1:
            return 0.504
        return 0.485 if rate * 1250 < 633.5 else 0.521

    leads: list[float | None] = []

    def measure(rates: dict[int, tuple[float, float | None]]) -> dict[int, float]:
        leads.extend(lead for _, lead in rates.values())
        return {i: share(r, lead) for i, (r, lead) in rates.items()}

    (tried,) = rs.land_many([(0.5, 0.485, 0.5, 1250)], measure)
    pick = rs.landed(0.5, tried)
    assert pick.share == 0.504 and pick.lead == rs.LEADS[0] and leads[-1] == rs.LEADS[0]
    assert all(t.lead is None for t in tried[:-1]) and len(tried) - 1 <= rs.ROUNDS + 1
