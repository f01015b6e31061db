"""Lin et al. (2017)'s strategically-timed attack: strike when the victim cares.

Also home of ``QuantileSpend``, the budget-aware gate that ``lin`` and ``wma``
share (``spend="quantile"``).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from typing import Any, ClassVar, Literal

import numpy as np

from jamrl.errors import JamrlError
from jamrl.preferences import PreferenceKind
from jamrl.timing.base import BlackBoxView, Timing, softmax_spread, spread_log_gap

Spend = Literal["first", "quantile"]
SPENDS: tuple[str, ...] = ("first", "quantile")
"""How a threshold timing spends a budget of H frames: on its first H flags, or on the
flags whose potential is in the top H / T of the potentials it has seen this episode."""


def lin_potential(prefs: np.ndarray, kind: PreferenceKind, temperature: float = 1.0) -> np.ndarray:
    """``c(s) = max_a p_a - min_a p_a`` with ``p = softmax(Q / T)``.

    For a policy victim (``prefs`` are log-probabilities) ``p`` is the policy's
    own action distribution, as Lin et al. do for A3C; the temperature is unused.
    Computed in float64 whatever the victim's dtype: a confident policy's float32
    spread rounds to exactly 1.0 on most frames, and those ties would make a
    threshold unable to pick a fraction of them (rate calibration).
    """
    z = np.asarray(prefs, np.float64)
    return softmax_spread(z if kind == "policy" or temperature == 1.0 else z / temperature)


DEFAULT_BETA = 0.3
"""The threshold when none is given: Lin et al.'s and the paper's beta = 0.3."""


RATE_BURST = 1.0
"""How many frames a ``rate`` may run ahead of its pace ``R * t`` at step t."""
RATE_WINDOW = 200
"""A ``rate`` may fall this many steps' worth of frames (``R * 200``; ``R * (t + 1) / 2``
in an episode's first 400 steps) behind its pace before its gate loosens: room to save
frames for a burst. (A cap of half a point of the steps played, which holds R on episodes
that end early, was tried and reverted: it took the bursts' room and most of lin's damage
on Donkey and Reacher, ``docs/rates.md``.)"""


def rate_frames(rate: float, horizon: int) -> int:
    """The frames a ``rate`` R spends in an episode of T steps: ``round(R * T)``, at least 1."""
    return max(1, round(rate * horizon))


def check_spend(spend: str) -> None:
    if spend not in SPENDS:
        raise ValueError(f"spend must be one of {', '.join(SPENDS)}, got {spend!r}")


class QuantileSpend:
    """The ``spend="quantile"`` gate: keep a budget for the frames where c is highest.

    With a budget of H frames an episode, "first" (Algorithm 1 step 10 held to the
    budget) attacks the first H frames with ``c > beta`` and then nothing, however
    high c climbs later. The gate instead lets a flagged frame through only when
    its potential is in the top fraction ``f`` of the potentials seen so far this
    episode, with

        ``f = remaining budget / remaining steps = (H - spent) / (T - t)``,

    the share of the rest of the episode the budget can still cover. The online
    quantile estimator is the plug-in rank: with ``n`` earlier potentials this
    episode, of which ``k`` are ``>= c``, the frame passes when
    ``(k + 1) / (n + 1) <= f`` (ties count against the frame, so a run of equal
    potentials is not all spent). Early in an episode ``n`` is small and only a
    potential above all ``1/f - 1`` earlier ones passes, a natural warm-up;
    ``f`` grows when the episode under-spends and shrinks when it over-spends,
    so about H frames are spent over the horizon T. When the budget covers
    every remaining step (``f >= 1``, which includes no budget at all) the gate
    is open and the timing behaves as "first".

    State: one sorted list of potentials per row, emptied by ``reset``; the
    frames left to spend come with each call (``remaining``).
    """

    def __init__(self) -> None:
        self.seen: list[list[float]] = []
        self.horizon = 1

    def start(self, n_envs: int, horizon: int) -> None:
        self.seen = [[] for _ in range(n_envs)]
        self.horizon = max(int(horizon), 1)

    def reset(self, row: int) -> None:
        self.seen[row] = []

    def gate(
        self,
        rows: np.ndarray,
        steps: np.ndarray,
        c: np.ndarray,
        remaining: np.ndarray,
        floor: np.ndarray | None = None,
    ) -> np.ndarray:
        """Which of ``rows`` may spend a frame now; records each row's potential.

        ``remaining``: each row's frames left to spend. ``floor``: a share ``f`` below
        which the gate of a row with frames left never closes (a rate's pace).
        """
        out = np.zeros(len(rows), bool)
        left = remaining.tolist()
        floors = [0.0] * len(rows) if floor is None else floor.tolist()
        for i, (row, step, ci) in enumerate(
            zip(rows.tolist(), steps.tolist(), c.tolist(), strict=True)
        ):
            seen = self.seen[row]
            n = len(seen)
            f = max(left[i] / max(self.horizon - step, 1), floors[i]) if left[i] > 0 else 0.0
            if f >= 1.0:
                out[i] = True
            elif f > 0.0:
                higher = n - bisect.bisect_left(seen, ci)  # earlier potentials >= c
                out[i] = higher + 1 <= f * (n + 1)
            bisect.insort(seen, ci)
        return out


THRESHOLD_NAMES = {"beta": "beta", "log_gap": "log_gap", "rate": "rate"}
"""How ``check_threshold`` names the parameters; the CLI passes its flags instead."""


def check_lead(lead: Any, rate: Any) -> None:
    """``lead``: how many frames a ``rate`` may run ahead of its pace, finite and >= 0, and
    only with a rate. ``JamrlError`` otherwise."""
    if lead is None:
        return
    if rate is None:
        raise JamrlError("lead applies only with a rate")
    ok = isinstance(lead, (int, float)) and not isinstance(lead, bool) and math.isfinite(lead)
    if not (ok and lead >= 0):
        raise JamrlError(f"lead must be a finite number of frames >= 0, got {lead!r}")


def check_threshold(
    beta: Any = None,
    log_gap: Any = None,
    rate: Any = None,
    names: dict[str, str] = THRESHOLD_NAMES,
) -> None:
    """The one home of the threshold rules: ``rate`` in (0, 1) (a share of frames) or a
    threshold (``beta`` in [0, 1], or ``log_gap <= 0``), not both. ``JamrlError`` naming
    each parameter as ``names`` spells it (``--rate`` for the CLI)."""
    r, b, g = names["rate"], names["beta"], names["log_gap"]
    if rate is not None:
        if isinstance(rate, bool) or not (isinstance(rate, (int, float)) and 0.0 < rate < 1.0):
            raise JamrlError(f"{r} must be a share of frames in (0, 1), got {rate!r}")
        if beta is not None or log_gap is not None:
            raise JamrlError(f"give {r} or a threshold ({b}), not both: {r} replaces it")
    if log_gap is not None and not (
        isinstance(log_gap, (int, float)) and math.isfinite(log_gap) and log_gap <= 0.0
    ):
        raise JamrlError(f"{g} must be finite and <= 0, got {log_gap}")
    if beta is not None and not (
        isinstance(beta, (int, float)) and not isinstance(beta, bool) and 0.0 <= beta <= 1.0
    ):
        raise JamrlError(f"{b} must be in [0, 1], got {beta}")


class ThresholdTiming(Timing):
    """A timing that flags a frame when its potential c exceeds beta (Algorithm 1 step 10),
    and spends a budget on the first flags or through ``QuantileSpend`` (``spend``).

    The threshold can also be given as ``log_gap = log(1 - beta)``: a confident
    policy's potentials sit so close to 1 that float64 rounds them to exactly 1.0
    (reacher-a3c under wma: 59% of frames), and no beta tells those frames apart;
    their log-gaps (``log_gaps``, exact) do. ``c > beta`` and ``log(1 - c) <
    log_gap`` are the same rule; ``jamrl.timing.calibrate`` gives a log-gap only
    when ``1 - beta`` is below ``EXACT_GAP``.

    Subclasses compute c, flag with ``_flags`` and call ``_spent``; ``lin`` and ``wma``.
    """

    def _init_threshold(
        self,
        beta: float | None,
        spend: Spend,
        log_gap: float | None = None,
        rate: float | None = None,
        lead: float | None = None,
    ) -> None:
        check_threshold(beta, log_gap, rate)
        check_lead(lead, rate)
        if rate is not None:
            beta = 0.0  # every frame may be picked; the episode's own quantile decides
        elif beta is None:
            beta = DEFAULT_BETA
        if log_gap is not None:
            beta = -math.expm1(log_gap)  # 1 - e^g, rounds to 1.0 below about -37
        check_spend(spend)
        self.beta, self.spend, self.log_gap = beta, spend, log_gap
        self.rate = None if rate is None else float(rate)
        self.lead = None if lead is None else float(lead)
        self._lead = RATE_BURST if lead is None else float(lead)  # the gate's, resolved once
        self.record_gaps = False  # keep each decide's log-gaps in last_gaps (calibration)
        self.last_gaps: np.ndarray | None = None
        # the gate reads the remaining budget (a budget H, or the rate's frames)
        self.needs_view = spend == "quantile" or rate is not None
        self._spend = QuantileSpend()
        self._rate_left = np.zeros(0, int)
        self._rate_frames = 0

    def start(self, n_envs: int, n_actions: int | None, kind: PreferenceKind, horizon: int) -> None:
        super().start(n_envs, n_actions, kind, horizon)
        self._spend.start(n_envs, horizon)
        if self.rate is not None:
            self._rate_frames = rate_frames(self.rate, horizon)
            self._rate_left = np.full(n_envs, self._rate_frames)

    def reset(self, row: int, seed: int) -> None:
        if self.spend == "quantile" or self.rate is not None:
            self._spend.reset(row)
        if self.rate is not None:
            self._rate_left[row] = self._rate_frames

    rate_revision: ClassVar[int] = 0
    """Added to ``revision`` for a cell with a ``rate`` only, so that a change to the rate's
    gate replays rate cells and no other. 0: the gate as first built (1, a cap tried and
    reverted, is in ``docs/results/curves-rate-gate-1.csv``; do not reuse it)."""

    @classmethod
    def revision_for(cls, params: Mapping[str, Any]) -> int:
        """``revision``, plus ``rate_revision`` when ``params`` set a ``rate``."""
        rated = params.get("rate") is not None
        return cls.revision + (cls.rate_revision if rated else 0)

    def params(self) -> dict[str, Any]:
        """As ``Timing.params``; ``log_gap``, ``rate`` and ``lead`` only when in force, and no
        ``beta`` under a rate (its 0.0 is no threshold: the rate's gate picks the frames)."""
        out = super().params()
        for name in ("log_gap", "rate", "lead"):
            if out.get(name) is None:
                out.pop(name, None)
        if self.rate is not None:
            out.pop("beta", None)
        return out

    def log_gaps(self, rows: np.ndarray, prefs: np.ndarray) -> np.ndarray:
        """``log(1 - c)`` of each row's potential now, exact near c = 1; changes no state."""
        raise NotImplementedError

    def _gaps(self, rows: np.ndarray, prefs: np.ndarray) -> np.ndarray | None:
        """The rows' log-gaps when the threshold or a recorder needs them (else None), kept
        in ``last_gaps``; computed once per step, before any state update."""
        wanted = self.log_gap is not None or self.record_gaps or self.rate is not None
        self.last_gaps = self.log_gaps(rows, prefs) if wanted else None
        return self.last_gaps

    def _flags(self, c: np.ndarray, gaps: np.ndarray | None) -> np.ndarray:
        """Step 10: ``c > beta``, or on the log-gap scale when the threshold is a log-gap."""
        if self.log_gap is None or gaps is None:
            return np.asarray(c > self.beta)
        return np.asarray(gaps < self.log_gap)

    def _spent(
        self,
        attack: np.ndarray,
        rows: np.ndarray,
        steps: np.ndarray,
        c: np.ndarray,
        view: BlackBoxView | None,
    ) -> np.ndarray:
        """The flags that may spend a frame under the ``spend`` rule, or the ``rate``'s gate.

        With a rate R the gate ranks frames by the score ``-log(1 - c)`` (exact where c
        rounds to 1.0) against this episode's earlier scores, with ``round(R * T)``
        frames to spend (fewer if the attacker's budget has less left), and never more
        than ``lead`` (default ``RATE_BURST``) frames ahead of ``R * t``: an episode the
        jamming ends early (Donkey off the track) has jammed about R of its frames, not a
        burst of 40%.
        Behind the pace by more than the frames of ``W = min(RATE_WINDOW, (t + 1) / 2)``
        steps, by k frames more, the gate's share is at least ``R * (1 + k)``, so an episode far
        shorter than T (Pong's games against a 27,000-step cap) still jams about R of its
        frames, while up to ``R * W`` frames may be saved for a burst; an episode that *ends*
        early may therefore have jammed as little as R / 2 of its frames.
        """
        if self.rate is not None and view is not None:
            left = self._rate_left[rows]
            remaining = np.minimum(view.remaining, left)
            score = -self.last_gaps if self.last_gaps is not None else c
            spent = self._rate_frames - left
            pace = self.rate * (steps + 1)  # frames an episode on pace has spent by now
            on_pace = spent + 1 <= pace + self._lead
            window = np.minimum(RATE_WINDOW, (steps + 1) / 2)  # steps of frames it may save
            behind = np.maximum(pace - spent - self.rate * window, 0.0)
            share = self.rate * (1.0 + behind)  # looser once far behind the pace
            passed = attack & self._spend.gate(rows, steps, score, remaining, share) & on_pace
            self._rate_left[rows[passed]] -= 1
            return passed
        if self.spend == "quantile" and view is not None:
            return attack & self._spend.gate(rows, steps, c, view.remaining)
        return attack


class Lin(ThresholdTiming):
    """Attack when ``c(s_t) > beta`` (Lin et al. 2017; the paper's beta = 0.3).

    Args:
        beta: the threshold (the paper's baseline uses 0.3). ``jamrl.timing.calibrate``
            picks it for a target attack rate instead.
        temperature: softmax temperature on Q-values (value-based victims only).
        spend: with a budget of H frames, ``"first"`` (the default, today's and
            ``jamrl reproduce``'s behaviour) spends it on the first H frames with
            ``c > beta``; ``"quantile"`` spends it on frames whose c is also in
            the top ``H / T`` of the episode's potentials so far (``QuantileSpend``).
            Without a budget the two are the same.
        log_gap: the threshold as ``log(1 - beta)``, in place of beta (``ThresholdTiming``).
        rate: a share R of frames in place of a threshold: every episode jams about
            ``round(R * T)`` frames, those whose c ranks in the top of the episode's
            potentials so far (``QuantileSpend``); no calibration needed.
        lead: with a rate, how many frames it may run ahead of its pace ``R * t``
            (default ``RATE_BURST``, 1); ``jamrl.timing.rate_search`` sets it when no
            per-episode rate lands a run on R.

    Examples:
        >>> import numpy as np
        >>> t = Lin(beta=0.3); t.start(1, 2, "q", horizon=100)
        >>> t.decide(np.array([0]), np.array([0]), np.array([[2.0, 0.0]]))[0]
        array([ True])
    """

    name: ClassVar[str] = "lin"
    needs_preferences: ClassVar[bool] = True

    def __init__(
        self,
        beta: float | None = None,
        temperature: float = 1.0,
        spend: Spend = "first",
        log_gap: float | None = None,
        rate: float | None = None,
        lead: float | None = None,
    ) -> None:
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self._init_threshold(beta, spend, log_gap, rate, lead)
        self.temperature = temperature

    def log_gaps(self, rows: np.ndarray, prefs: np.ndarray) -> np.ndarray:
        z = np.asarray(prefs, np.float64)
        return spread_log_gap(z if self.kind == "policy" else z / self.temperature)

    def decide(self, rows, steps, prefs, view=None):
        c = lin_potential(prefs, self.kind, self.temperature)
        gaps = self._gaps(rows, prefs)
        return self._spent(self._flags(c, gaps), rows, steps, c, view), c
