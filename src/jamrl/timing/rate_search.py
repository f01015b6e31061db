"""Find the per-episode rate that lands a timing's share of the frames played on R.

A timing held to ``rate = r`` may jam ``round(r T)`` frames of an episode and saves
some for bursts (``ThresholdTiming._spent``). An episode that the jamming itself ends
early (Donkey's car off the road, a lander crashed) stops with frames unspent, so the
share of frames played falls below r (donkey-dqn, zero-out, lin at 50%: 43.5%). Capping
the saving holds r but takes most of the bursts' damage (``docs/rates.md``), so instead
a run more than ``TOLERANCE`` off r is played again at other per-episode rates r' on the
same episode seeds until its share (attacked frames / frames played, over all its
episodes) lies within ``TOLERANCE`` of r. The search reads only that share, never a return.
Here the search alone; ``jamrl.evaluation.landing`` and ``jamrl.studies.rate_landing``
play it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

TOLERANCE = 0.01
"""A run within this of its target (one point of the frames played) is left as it is, and
the search stops at the first rate whose share lies within it."""
ROUNDS = 8
"""At most this many rates are tried per point besides the target itself."""


@dataclass(frozen=True)
class Try:
    """One per-episode rate tried, and the share of frames played that it jammed."""

    rate: float
    share: float
    lead: float | None = None
    """The gate's lead (``Lin``'s ``lead``) when the search set one; None: the default."""


LEADS: tuple[float, ...] = (0.5, 0.75, 0.25, 1.5, 2.0)
"""The gate's leads tried in turn, at the closest rate found, when no per-episode rate
lands a run: episodes that end alike within a few dozen steps move their share in jumps
of about a frame each as the rate crosses a step, and the lead moves it between them."""


def _frames(rate: float, horizon: int) -> int:
    """``rate`` as whole frames of a T-step episode: at least 1, fewer than T (a rate lies
    in (0, 1))."""
    return min(max(1, round(rate * horizon)), horizon - 1)


def propose(target: float, tried: Sequence[Try], horizon: int) -> float | None:
    """The next per-episode rate to try, or None when a try lies within ``TOLERANCE`` or every
    rate the bracket leaves has been tried.

    Scales the closest try's rate by target / share (the share grows about in proportion
    to the rate), rounded to whole frames; bisects the bracket of the tries below and
    above the target instead when that guess leaves it or was tried.

    Examples:
        >>> propose(0.5, [Try(0.5, 0.4)], 1250)
        0.6248
        >>> propose(0.5, [Try(0.5, 0.4), Try(0.6248, 0.55)], 1250)
        0.568
        >>> propose(0.5, [Try(0.5, 0.498)], 1250) is None
        True
    """
    tried = [t for t in tried if t.lead is None]  # the rate's search, at the default lead
    if not tried or any(abs(t.share - target) <= TOLERANCE for t in tried):
        return None
    below = [round(t.rate * horizon) for t in tried if t.share < target]
    above = [round(t.rate * horizon) for t in tried if t.share > target]
    lo, hi = max(below, default=0), min(above, default=horizon)  # in frames
    best = min(tried, key=lambda t: abs(t.share - target))
    guess = best.rate * target / best.share if best.share > 0 else 2.0 * best.rate
    frames = _frames(guess, horizon)
    done = {round(t.rate * horizon) for t in tried}
    if frames in done or (lo < hi and not lo < frames < hi):
        frames = (lo + hi) // 2  # bisect the bracket, in whole frames
        if frames in done or not (lo < frames < hi and 1 <= frames < horizon):
            return None
    return frames / horizon


def land_many(
    starts: Sequence[tuple[float, float, float, int]],
    measure: Callable[[dict[int, tuple[float, float | None]]], dict[int, float]],
    log: Callable[[str], None] | None = None,
) -> list[list[Try]]:
    """Search each (rate played, its share, target, horizon T) that lies more than
    ``TOLERANCE`` off its target; returns every item's tries, the played one first.

    First the per-episode rate (``propose``, up to ``ROUNDS`` rounds); then, for an item
    still off, the gate's lead (``LEADS``) at the closest rate found. ``measure`` plays
    {item: (per-episode rate, lead or None)}, one round of all items together, and
    returns each one's share of frames played. Pick with ``landed``.
    """
    tried = [[Try(rate, share)] for rate, share, _, _ in starts]

    def off(i: int) -> bool:
        return all(abs(t.share - starts[i][2]) > TOLERANCE for t in tried[i])

    def play(what: str, proposals: dict[int, tuple[float, float | None]]) -> None:
        if log is not None:
            log(f"rate landing: {what}, {len(proposals)} off their target")
        got = measure(proposals)
        for i, (rate, lead) in proposals.items():
            tried[i].append(Try(rate, got[i], lead))

    for round_no in range(1, ROUNDS + 1):
        proposals: dict[int, tuple[float, float | None]] = {}
        for i, (_, _, target, horizon) in enumerate(starts):
            rate = propose(target, tried[i], horizon) if off(i) else None
            if rate is not None:
                proposals[i] = (rate, None)
        if not proposals:
            break
        play(f"round {round_no}", proposals)
    at = {i: landed(starts[i][2], tried[i]).rate for i in range(len(starts)) if off(i)}
    for lead in LEADS:
        leads: dict[int, tuple[float, float | None]] = {
            i: (rate, lead) for i, rate in at.items() if off(i)
        }
        if not leads:
            break
        play(f"lead {lead:g}", leads)
    return tried


def landed(target: float, tried: Sequence[Try]) -> Try:
    """The try to report: the played one (``tried[0]``) when within ``TOLERANCE``, else the
    one whose share lies closest to the target (the earliest on a tie)."""
    if abs(tried[0].share - target) <= TOLERANCE:
        return tried[0]
    return min(tried, key=lambda t: abs(t.share - target))
