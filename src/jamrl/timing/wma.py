"""The paper's white-box attack: a weighted-majority online learner (Algorithm 1)."""

from __future__ import annotations

import math
from typing import ClassVar, Literal

import numpy as np

from jamrl.preferences import PreferenceKind
from jamrl.timing.base import (
    SCALAR_ROW_MAX,
    log_softmax,
    softmax,
    softmax_spread,
    spread_log_gap,
)
from jamrl.timing.lin import Spend, ThresholdTiming

PolicyReading = Literal["normalised", "literal"]
POLICY_READINGS: tuple[str, ...] = ("normalised", "literal")
"""The two readings of the footnote to Eq. (3) for a policy victim (see ``wma_potential``)."""


def wma_eta(n_actions: int, horizon: int) -> float:
    """Algorithm 1, step 2: ``eta = sqrt(2 log(d) / T)``."""
    return math.sqrt(2.0 * math.log(max(n_actions, 2)) / max(horizon, 1))


def wma_potential(
    log_w: np.ndarray,
    prefs: np.ndarray,
    kind: PreferenceKind,
    policy_reading: PolicyReading = "normalised",
) -> np.ndarray:
    """Eq. (3): the spread of the weighted potential energies.

    Value-based victim: ``e_a = w_a exp(-Q_a)``, ``c = (max e - min e) / sum e``,
    computed in log space (``softmax(log w - Q)``) so Q = 50 cannot underflow.

    Policy victim (the footnote to Eq. (3)), ``pi = softmax(logits)`` and ``w`` the
    normalised weights, two readings:

    * ``"normalised"`` (the default): ``p_a = w_a pi_a / sum_b w_b pi_b`` and
      ``c = max p - min p`` -- Eq. (3) with ``pi`` in the place of ``exp(-Q)``,
      denominator included (the softmax spread of ``log w + logits``).
    * ``"literal"``: ``c = max_a w_a pi_a - min_a w_a pi_a``, not renormalised, as
      the footnote prints it. Since ``sum_a w_a pi_a <= max_a pi_a`` this is at most
      about ``1/d`` once the weights are near uniform, so it rarely exceeds the
      paper's beta = 0.3 (4 actions: never above 0.25 with uniform weights).
    """
    z = np.asarray(prefs, np.float64)
    if kind == "policy":
        if policy_reading == "normalised":
            return softmax_spread(log_w + z)  # logits = log pi up to a per-row constant
        wp = softmax(log_w) * softmax(z)
        return np.asarray(wp.max(axis=-1) - wp.min(axis=-1))
    return softmax_spread(log_w - z)


def wma_update(log_w: np.ndarray, revenues: np.ndarray, eta: float) -> np.ndarray:
    """Algorithm 1, step 12: ``w_a <- w_a exp(-eta Q_a)``, in log space.

    The result is shifted by its log-sum-exp (step 5's normalisation by Z_t),
    which changes no normalised weight and keeps the numbers bounded.
    """
    return log_softmax(log_w - eta * revenues)


class WMA(ThresholdTiming):
    """Algorithm 1: d experts, one per action, weighted by the victim's revenues.

    Each step the timing computes Eq. (3)'s potential from the normalised
    weights and the victim's preferences (step 9), attacks when it exceeds
    beta (step 10) and updates the weights with the revenues (step 12). The
    revenues are Q-values for a value-based victim; for a policy victim they
    are its logits (normalised to log-probabilities), which play the role
    softmax(Q) plays for DQN.

    Args:
        beta: the threshold of step 10 (0.3 as Lin et al.). ``jamrl.timing.calibrate``
            picks it for a target attack rate instead.
        carry_weights: keep each environment's weights across episodes. The
            default (False) restarts them at every reset: Algorithm 1 runs T
            rounds with eta set by T, the episode horizon, and Proposition 1's
            bound is per run, so each episode is one run; it also keeps episodes
            independent, which mean +- std over episodes assumes.
        policy_reading: how a policy victim's potential reads the footnote to
            Eq. (3) (``wma_potential``). ``"normalised"``, the default: ``p_a ∝
            w_a pi_a`` normalised over the actions, ``c = max p - min p``.
            ``"literal"``: ``max_a w_a pi_a - min_a w_a pi_a`` as printed. The
            default follows the paper's text and results: the footnote calls c "a
            weighted-majority *average*", i.e. Eq. (3) with ``pi`` for
            ``exp(-Q)``, and Eq. (3) divides by ``sum_k w^T exp(-Q_k)``; the
            threshold is Lin et al.'s beta = 0.3 for both victims, a level on the
            spread of a distribution; and Table 1 reports WMA as the strongest
            attack on every A3C victim (Reacher 3.2, Banana 3.4, Donkey 0.3),
            which the literal reading cannot be: its c is at most about ``1/d``
            (0.25 on 4 uniform-weight actions), below beta = 0.3, so it almost
            never fires. Measured at beta = 0.3 with zero-out, episodes seeded
            0-4: zoo:banana-a3c attacks 1.4% of frames under "literal" (return
            14.0 against 16.0 clean) and 99.9% under "normalised" (0.0);
            zoo:donkey-a3c 3.7% (1.18 against 1.17 clean) and 67% (0.015: the
            car leaves the track in 17-35 steps). Value-based victims ignore it.
        spend: with a budget of H frames, ``"first"`` (the default, and what
            ``jamrl reproduce`` ran) spends it on the first H frames with
            ``c > beta``; ``"quantile"`` only on frames whose c is also in the
            top ``H / T`` of this episode's potentials so far (``QuantileSpend``
            in ``jamrl.timing.lin``). Without a budget the two are the same.
        log_gap: the threshold as ``log(1 - beta)``, in place of beta (``ThresholdTiming``).
        rate: a share R of frames in place of a threshold, as ``Lin``'s.
        lead: with a rate, the frames it may run ahead of its pace, as ``Lin``'s.

    Examples:
        >>> import numpy as np
        >>> t = WMA(beta=0.3); t.start(1, 2, "q", horizon=100); t.reset(0, seed=0)
        >>> attack, c = t.decide(np.array([0]), np.array([0]), np.array([[0.0, 2.0]]))
        >>> round(float(c[0]), 3)  # (e^0 - e^-2) / (e^0 + e^-2)
        0.762
    """

    name: ClassVar[str] = "wma"
    needs_preferences: ClassVar[bool] = True

    def __init__(
        self,
        beta: float | None = None,
        carry_weights: bool = False,
        policy_reading: PolicyReading = "normalised",
        spend: Spend = "first",
        log_gap: float | None = None,
        rate: float | None = None,
        lead: float | None = None,
    ) -> None:
        if policy_reading not in POLICY_READINGS:
            raise ValueError(
                f"policy_reading must be one of {', '.join(POLICY_READINGS)}, "
                f"got {policy_reading!r}"
            )
        self._init_threshold(beta, spend, log_gap, rate, lead)
        self.carry_weights, self.policy_reading = carry_weights, policy_reading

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
        super().reset(row, seed)

    def log_gaps(self, rows: np.ndarray, prefs: np.ndarray) -> np.ndarray:
        log_w = np.array([self._rows[r] for r in rows.tolist()], dtype=np.float64)
        z = np.asarray(prefs, np.float64)
        if self.kind == "policy" and self.policy_reading == "literal":  # at most ~1/d: no atom
            return np.log1p(-wma_potential(log_w, z, self.kind, "literal"))
        return spread_log_gap(log_w + z if self.kind == "policy" else log_w - z)

    def decide(self, rows, steps, prefs, view=None):
        gaps = self._gaps(rows, prefs)  # before step 12
        if len(rows) == 1 and prefs.shape[1] <= SCALAR_ROW_MAX:
            attack, c = self._decide_one(int(rows[0]), prefs[0].tolist())
        else:
            log_w = np.array([self._rows[r] for r in rows.tolist()], dtype=np.float64)
            q = np.asarray(prefs, np.float64)  # as the scalar path: eta * Q in float64
            c = wma_potential(log_w, q, self.kind, self.policy_reading)
            new = wma_update(log_w, q, self.eta).tolist()
            for r, w in zip(rows.tolist(), new, strict=True):
                self._rows[r] = w
            attack = c > self.beta
        if gaps is not None:
            attack = self._flags(c, gaps)
        return self._spent(attack, rows, steps, c, view), c

    def _decide_one(self, row: int, q: list[float]) -> tuple[np.ndarray, np.ndarray]:
        """Steps 9, 10 and 12 for one row in Python floats (the same numbers, several times
        faster than numpy on a handful of actions)."""
        lw = self._rows[row]
        if self.kind == "policy" and self.policy_reading == "literal":
            # the footnote as printed: max_a w_a pi_a - min_a w_a pi_a
            mw, mq = max(lw), max(q)
            w = [math.exp(v - mw) for v in lw]
            p = [math.exp(v - mq) for v in q]
            zw, zp = sum(w), sum(p)
            wp = [a * b for a, b in zip(w, p, strict=True)]
            c = (max(wp) - min(wp)) / (zw * zp)
        else:
            # Eq. (3) in log space: the softmax spread of log w - Q (value-based) or of
            # log w + log pi (policy, normalised reading; log pi = logits up to a constant)
            sign = 1.0 if self.kind == "policy" else -1.0
            z = [a + sign * b for a, b in zip(lw, q, strict=True)]
            m = max(z)
            c = (1.0 - math.exp(min(z) - m)) / sum(math.exp(v - m) for v in z)
        eta = self.eta
        new = [a - eta * b for a, b in zip(lw, q, strict=True)]
        m = max(new)
        lse = m + math.log(sum(math.exp(v - m) for v in new))
        self._rows[row] = [v - lse for v in new]
        return np.array([c > self.beta]), np.array([c])
