"""The ``Detector`` protocol, and alarm thresholds set at a clean false-positive rate.

A detector watches one victim online, per env row, and sees only what the victim
sees: the reading its policy reads (for a victim with its own processing, the
processed observation), the action it took on it and its own preferences. It never
sees the attacker: whether a frame was jammed is what it must guess. Its score is
higher the more a frame looks jammed; an alarm is ``score > threshold``, with the
threshold set on clean frames so that a chosen share of them raise one
(``threshold_at``). A frame a detector cannot judge yet (an episode's first, before
a predictor has a past to predict from) scores ``NO_SCORE`` (NaN): it never alarms.
"""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import numpy as np

from jamrl.errors import JamrlError

__all__ = ["NO_SCORE", "Detector", "alarms", "check_fpr", "score_episode", "threshold_at"]

NO_SCORE = math.nan
"""The score of a frame a detector cannot judge (no past yet): never an alarm."""


@runtime_checkable
class Detector(Protocol):
    """An online jamming detector, one state per env row.

    Attributes:
        name: what it is (``"residual"``, ``"foresight"``, ``"margin"``...).
    """

    name: str

    def reset(self, row: int) -> None:
        """Forget row ``row``'s past: a new episode starts there."""
        ...

    def score(self, row: int, reading: np.ndarray, action: Any, preferences: np.ndarray) -> float:
        """How jammed frame ``reading`` of row ``row`` looks (higher: more), given the
        victim's ``action`` on it and its ``preferences`` (one value per action); the
        frame then becomes part of the row's past."""
        ...


def check_fpr(fpr: float) -> float:
    """``fpr`` as a float in [0, 1); ``JamrlError`` otherwise."""
    if isinstance(fpr, bool) or not isinstance(fpr, int | float) or not 0.0 <= fpr < 1.0:
        raise JamrlError(f"a false-positive rate is in [0, 1), got {fpr!r}")
    return float(fpr)


def threshold_at(clean_scores: Any, fpr: float) -> float:
    """The smallest threshold at which at most ``fpr`` of ``clean_scores`` raise an alarm.

    With the ``n`` finite clean scores sorted, ``k = floor(fpr * n)`` of them may
    exceed it: the threshold is the ``(n - k)``-th smallest, so the share of clean
    scores ``> threshold`` is at most ``k / n <= fpr`` (fewer under ties). NaN scores
    (``NO_SCORE``) are left out. ``-inf`` when every score may alarm.

    Examples:
        >>> threshold_at([1.0, 2.0, 3.0, 4.0], 0.25)
        3.0
        >>> float(np.mean(np.array([1.0, 2.0, 3.0, 4.0]) > 3.0))
        0.25
    """
    check_fpr(fpr)
    s = np.sort(np.asarray(clean_scores, np.float64).ravel())
    s = s[np.isfinite(s) | (s == np.inf)]
    n = len(s)
    if n == 0:
        raise JamrlError("a threshold needs clean scores; every one given is NaN or none given")
    k = math.floor(fpr * n + 1e-9)  # 1e-9: 0.01 * 300 must allow 3 alarms, not 2
    return -math.inf if k >= n else float(s[n - k - 1])


def alarms(scores: Any, threshold: float) -> np.ndarray:
    """``scores > threshold`` as booleans; a NaN score (``NO_SCORE``) never alarms."""
    s = np.asarray(scores, np.float64)
    with np.errstate(invalid="ignore"):
        return np.asarray(s > threshold)


def score_episode(
    detector: Detector, readings: np.ndarray, actions: np.ndarray, preferences: np.ndarray
) -> np.ndarray:
    """``detector``'s scores of one whole episode's frames, in order, from a fresh row 0.

    A detector whose scores depend on the readings alone (``batchable``) computes them
    in batches (``score_episode``); any other is reset on row 0 and fed frame by frame.
    """
    if getattr(detector, "batchable", False):
        return np.asarray(detector.score_episode(readings, actions, preferences), np.float64)  # type: ignore[attr-defined]
    detector.reset(0)
    return np.array(
        [
            detector.score(0, r, a, p)
            for r, a, p in zip(readings, actions, preferences, strict=True)
        ],
        np.float64,
    )
