"""The paper's white-box attack: a weighted-majority online learner (Algorithm 1)."""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from jamrl.timing.base import SCALAR_ROW_MAX, Timing, log_softmax, softmax, softmax_spread
from jamrl.types import PreferenceKind


def wma_eta(n_actions: int, horizon: int) -> float:
    """Algorithm 1, step 2: ``eta = sqrt(2 log(d) / T)``."""
    return math.sqrt(2.0 * math.log(max(n_actions, 2)) / max(horizon, 1))


def wma_potential(log_w: np.ndarray, prefs: np.ndarray, kind: PreferenceKind) -> np.ndarray:
    """Eq. (3): the spread of the weighted potential energies.

    Value-based victim: ``e_a = w_a exp(-Q_a)``, ``c = (max e - min e) / sum e``,
    computed in log space (``softmax(log w - Q)``) so Q = 50 cannot underflow.
    Policy victim (the footnote): ``c = max_a w_a pi_a - min_a w_a pi_a`` with
    ``w`` normalised and ``pi = softmax(logits)``, not renormalised.
    """
    if kind == "policy":
        wp = softmax(log_w) * softmax(prefs)
        return np.asarray(wp.max(axis=-1) - wp.min(axis=-1))
    return softmax_spread(log_w - prefs)


def wma_update(log_w: np.ndarray, revenues: np.ndarray, eta: float) -> np.ndarray:
    """Algorithm 1, step 12: ``w_a <- w_a exp(-eta Q_a)``, in log space.

    The result is shifted by its log-sum-exp (step 5's normalisation by Z_t),
    which changes no normalised weight and keeps the numbers bounded.
    """
    return log_softmax(log_w - eta * revenues)


class WMA(Timing):
    """Algorithm 1: d experts, one per action, weighted by the victim's revenues.

    Each step the timing computes Eq. (3)'s potential from the normalised
    weights and the victim's preferences (step 9), attacks when it exceeds
    beta (step 10) and updates the weights with the revenues (step 12). The
    revenues are Q-values for a value-based victim; for a policy victim they
    are its logits (normalised to log-probabilities), which play the role
    softmax(Q) plays for DQN.

    Args:
        beta: the threshold of step 10 (0.3 as Lin et al.).
        carry_weights: keep each environment's weights across episodes. The
            default (False) restarts them at every reset: Algorithm 1 runs T
            rounds with eta set by T, the episode horizon, and Proposition 1's
            bound is per run, so each episode is one run; it also keeps episodes
            independent, which mean +- std over episodes assumes.

    Example:
        >>> import numpy as np
        >>> t = WMA(beta=0.3); t.start(1, 2, "q", horizon=100); t.reset(0, seed=0)
        >>> attack, c = t.decide(np.array([0]), np.array([0]), np.array([[0.0, 2.0]]))
        >>> round(float(c[0]), 3)  # (e^0 - e^-2) / (e^0 + e^-2)
        0.762
    """

    name: ClassVar[str] = "wma"
    needs_preferences: ClassVar[bool] = True

    def __init__(self, beta: float = 0.3, carry_weights: bool = False) -> None:
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {beta}")
        self.beta, self.carry_weights = beta, carry_weights

    def start(self, n_envs: int, n_actions: int | None, kind: PreferenceKind, horizon: int) -> None:
        if n_actions is None:
            raise ValueError("wma needs a victim with discrete actions")
        super().start(n_envs, n_actions, kind, horizon)
        self.eta = wma_eta(n_actions, horizon)
        self._rows = [[-math.log(n_actions)] * n_actions for _ in range(n_envs)]

    @property
    def log_w(self) -> np.ndarray:
        """Each row's normalised log-weights, ``(n_envs, d)`` (a copy)."""
        return np.array(self._rows, dtype=np.float64)

    @log_w.setter
    def log_w(self, value: np.ndarray) -> None:
        self._rows = np.asarray(value, np.float64).tolist()

    def reset(self, row: int, seed: int) -> None:
        if not self.carry_weights:
            d = len(self._rows[row])
            self._rows[row] = [-math.log(d)] * d

    def decide(self, rows, steps, prefs, view=None):
        if len(rows) == 1 and prefs.shape[1] <= SCALAR_ROW_MAX:
            return self._decide_one(int(rows[0]), prefs[0].tolist())
        log_w = np.array([self._rows[r] for r in rows.tolist()], dtype=np.float64)
        c = wma_potential(log_w, prefs, self.kind)
        new = wma_update(log_w, prefs, self.eta).tolist()
        for r, w in zip(rows.tolist(), new, strict=True):
            self._rows[r] = w
        return c > self.beta, c

    def _decide_one(self, row: int, q: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """Steps 9, 10 and 12 for one row in Python floats (the same numbers, several times
        faster than numpy on a handful of actions)."""
        lw = self._rows[row]
        if self.kind == "policy":  # the footnote: max_a w_a pi_a - min_a w_a pi_a
            mw, mq = max(lw), max(q)
            w = [math.exp(v - mw) for v in lw]
            p = [math.exp(v - mq) for v in q]
            zw, zp = sum(w), sum(p)
            wp = [a * b for a, b in zip(w, p, strict=True)]
            c = (max(wp) - min(wp)) / (zw * zp)
        else:  # Eq. (3) in log space: softmax spread of log w - Q
            z = [a - b for a, b in zip(lw, q, strict=True)]
            m = max(z)
            c = (1.0 - math.exp(min(z) - m)) / sum(math.exp(v - m) for v in z)
        eta = self.eta
        new = [a - eta * b for a, b in zip(lw, q, strict=True)]
        m = max(new)
        lse = m + math.log(sum(math.exp(v - m) for v in new))
        self._rows[row] = [v - lse for v in new]
        return np.array([c > self.beta]), np.array([c])
