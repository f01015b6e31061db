"""Lin et al. (2017)'s strategically-timed attack: strike when the victim cares."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from jamrl.timing.base import Timing, softmax_spread
from jamrl.types import PreferenceKind


def lin_potential(prefs: np.ndarray, kind: PreferenceKind, temperature: float = 1.0) -> np.ndarray:
    """``c(s) = max_a p_a - min_a p_a`` with ``p = softmax(Q / T)``.

    For a policy victim (``prefs`` are log-probabilities) ``p`` is the policy's
    own action distribution, as Lin et al. do for A3C; the temperature is unused.
    """
    return softmax_spread(prefs if kind == "policy" else prefs / temperature)


class Lin(Timing):
    """Attack when ``c(s_t) > beta`` (Lin et al. 2017; the paper's beta = 0.3).

    Example:
        >>> import numpy as np
        >>> t = Lin(beta=0.3); t.start(1, 2, "q", horizon=100)
        >>> t.decide(np.array([0]), np.array([0]), np.array([[2.0, 0.0]]))[0]
        array([ True])
    """

    name: ClassVar[str] = "lin"
    needs_preferences: ClassVar[bool] = True

    def __init__(self, beta: float = 0.3, temperature: float = 1.0) -> None:
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {beta}")
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.beta, self.temperature = beta, temperature

    def decide(self, rows, steps, prefs, view=None):
        c = lin_potential(prefs, self.kind, self.temperature)
        return c > self.beta, c
