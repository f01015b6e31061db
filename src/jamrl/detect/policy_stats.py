"""A baseline that needs no model of the world: the victim's own confidence, against its clean self.

Two statistics of the victim's preferences ``q`` at a frame (``STATISTICS``):

* ``"margin"``: ``q_(1) - q_(2)``, the top preference minus the runner-up (Q-value
  units for a Q-value victim, log-probability units for a policy victim): how far the
  greedy action is from being overturned;
* ``"entropy"``: ``H(softmax(q)) = -sum_a p_a log p_a`` (``softmax(Q)`` at temperature 1
  for a Q-value victim).

Fitted on clean frames (``PolicyStats.fit``), a frame scores by how far its statistic
lies from the clean distribution, two-sided (``RULES``):

* ``"z"``: ``|s - mean| / std``;
* ``"quantile"``: ``|2 F(s) - 1|`` with ``F`` the clean distribution's CDF, read off
  ``QUANTILES`` clean quantiles by linear interpolation: 0 at the clean median, 1 beyond
  every clean value seen.

A jammed reading the victim is unsure about (or oddly sure about) stands out; a jam
that leaves the victim's confidence in its clean range does not. It keeps no past.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from jamrl.errors import JamrlError
from jamrl.timing.base import log_softmax

__all__ = ["QUANTILES", "RULES", "STATISTICS", "PolicyStats", "PolicyStatsDetector", "statistic"]

STATISTICS = ("margin", "entropy")
RULES = ("z", "quantile")
QUANTILES = 201
"""How many clean quantiles (0%, 0.5%, ..., 100%) a fitted statistic keeps."""


def statistic(preferences: np.ndarray, name: str) -> np.ndarray:
    """Row-wise ``margin`` or ``entropy`` of a batch of preferences ``(n, n_actions)``.

    Examples:
        >>> q = np.array([[3.0, 1.0, 0.5], [0.0, 0.0, 0.0]])
        >>> statistic(q, "margin").tolist(), round(float(statistic(q, "entropy")[1]), 4)
        ([2.0, 0.0], 1.0986)
    """
    q = np.atleast_2d(np.asarray(preferences, np.float64))
    if name == "margin":
        if q.shape[-1] < 2:
            return np.zeros(len(q))
        top = np.partition(q, -2, axis=-1)
        return np.asarray(top[:, -1] - top[:, -2])
    if name == "entropy":
        lp = log_softmax(q)
        return np.asarray(-(np.exp(lp) * lp).sum(axis=-1))
    raise JamrlError(f"unknown statistic {name!r}; choose one of: {', '.join(STATISTICS)}")


@dataclass(frozen=True)
class PolicyStats:
    """A statistic's clean distribution: mean, std and ``QUANTILES`` quantiles."""

    name: str
    mean: float
    std: float
    quantiles: np.ndarray

    @classmethod
    def fit(cls, clean_preferences: np.ndarray, name: str) -> PolicyStats:
        """The clean distribution of ``name`` over a batch of clean preferences."""
        s = statistic(clean_preferences, name)
        if len(s) == 0:
            raise JamrlError("fitting a policy statistic needs clean frames; none were given")
        q = np.quantile(s, np.linspace(0.0, 1.0, QUANTILES))
        return cls(name, float(s.mean()), float(s.std()), q)

    def score(self, values: np.ndarray, rule: str = "z") -> np.ndarray:
        """Each value's two-sided distance from the clean distribution (``RULES``)."""
        v = np.asarray(values, np.float64)
        if rule == "z":
            return np.asarray(np.abs(v - self.mean) / max(self.std, 1e-12))
        if rule == "quantile":
            cdf = np.interp(v, self.quantiles, np.linspace(0.0, 1.0, len(self.quantiles)))
            return np.asarray(np.abs(2.0 * cdf - 1.0))
        raise JamrlError(f"unknown rule {rule!r}; choose one of: {', '.join(RULES)}")


class PolicyStatsDetector:
    """Alarm when the victim's margin or entropy leaves its clean range.

    Examples:
        >>> clean = np.random.default_rng(0).normal(size=(500, 4))
        >>> d = PolicyStatsDetector(PolicyStats.fit(clean, "margin"))
        >>> d.score(0, np.zeros(4), 0, np.array([9.0, 0.0, 0.0, 0.0])) > 5
        True
    """

    def __init__(self, stats: PolicyStats, rule: str = "z") -> None:
        if rule not in RULES:
            raise JamrlError(f"unknown rule {rule!r}; choose one of: {', '.join(RULES)}")
        self.stats, self.rule = stats, rule
        self.name = stats.name

    def reset(self, row: int) -> None:
        """Nothing to forget: the score reads the frame alone."""

    def score(self, row: int, reading: np.ndarray, action: Any, preferences: np.ndarray) -> float:
        s = statistic(np.asarray(preferences)[None], self.stats.name)
        return float(self.stats.score(s, self.rule)[0])

    batchable = True
    """Each frame scores alone: ``score_episode`` always gives the online scores."""

    def peek(self, row: int, reading: np.ndarray, preferences: np.ndarray) -> float:
        """``score`` (it keeps no past)."""
        return self.score(row, reading, None, preferences)

    def score_episode(
        self, readings: np.ndarray, actions: np.ndarray, preferences: np.ndarray
    ) -> np.ndarray:
        """Every frame's score at once."""
        s = statistic(np.asarray(preferences), self.stats.name)
        return np.asarray(self.stats.score(s, self.rule), np.float64)
