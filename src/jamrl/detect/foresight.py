"""Visual foresight (Lin et al. 2017b, "Detecting Adversarial Attacks on Neural Network
Policies with Visual Foresight"; ``DESIGN.md``): compare the victim's action distribution on
the frame it sees with its distribution on the frame a model predicted from the past.

``score_t = D(pi(.|x_t), pi(.|x_hat_t))`` with ``x_hat_t`` the ``Predictor``'s frame
(their action-conditioned frame prediction) and ``pi`` the victim's action
distribution: its policy for a policy victim (``softmax`` of its log-probabilities),
``softmax(Q)`` (temperature 1) for a Q-value victim, as MAD does. ``D`` is one of
``DIVERGENCES``:

* ``"tv"`` (the default): total variation ``1/2 sum_a |p_a - q_a|``, in [0, 1] (half
  the l1 distance);
* ``"kl"``: ``KL(p || q) = sum_a p_a (log p_a - log q_a)``, p the observed frame's
  distribution, q the predicted frame's.

The predictor conditions on the frames the victim saw, jammed ones included: a jammed
frame it later conditions on is part of the test (``DESIGN.md``), not a leak.
"""

from __future__ import annotations

import numpy as np

from jamrl.detect.predictor import HOLD, PredictiveDetector, Predictor, PredictorState
from jamrl.errors import JamrlError
from jamrl.timing.base import log_softmax
from jamrl.victims.base import Victim

__all__ = ["DIVERGENCES", "ForesightDetector", "divergence"]

DIVERGENCES = ("tv", "kl")
"""The action-distribution distances ``ForesightDetector`` offers."""


def divergence(observed: np.ndarray, predicted: np.ndarray, kind: str = "tv") -> np.ndarray:
    """Row-wise ``D(softmax(observed), softmax(predicted))`` of two preference batches.

    Examples:
        >>> q = np.array([[0.0, 0.0]])
        >>> float(divergence(q, q)[0]), round(float(divergence(q, np.array([[0.0, 50.0]]))[0]), 3)
        (0.0, 0.5)
    """
    lp = log_softmax(np.atleast_2d(np.asarray(observed, np.float64)))
    lq = log_softmax(np.atleast_2d(np.asarray(predicted, np.float64)))
    p = np.exp(lp)
    if kind == "tv":
        return np.asarray(0.5 * np.abs(p - np.exp(lq)).sum(axis=-1))
    if kind == "kl":
        return np.asarray(np.maximum((p * (lp - lq)).sum(axis=-1), 0.0))
    raise JamrlError(f"unknown divergence {kind!r}; choose one of: {', '.join(DIVERGENCES)}")


class ForesightDetector(PredictiveDetector):
    """Alarm when the victim would act differently on the predicted frame.

    Args:
        predictor: the trained next-frame model (``jamrl.detect.train``).
        victim: the victim whose distributions are compared (it is run on ``x_hat``).
        divergence: ``"tv"`` or ``"kl"`` (``DIVERGENCES``).
        threshold: under an alarm the past keeps the prediction, at most ``hold`` frames
            in a row (``PredictorState``); None: the past is the readings as seen.

    Examples:
        >>> import gymnasium as gym, math, torch
        >>> from jamrl.detect.predictor import PredictorArch
        >>> from jamrl.victims import TorchVictim
        >>> space = gym.spaces.Box(-1, 1, (4,))
        >>> v = TorchVictim(torch.nn.Linear(4, 2), "q", space, gym.spaces.Discrete(2))
        >>> d = ForesightDetector(Predictor(PredictorArch((4,), 2, hidden=(8,)), space), v)
        >>> x = np.zeros(4, np.float32)
        >>> math.isnan(d.score(0, x, 0, v.preferences(x[None])[0]))  # no past yet
        True
    """

    def __init__(
        self,
        predictor: Predictor,
        victim: Victim,
        divergence: str = "tv",
        threshold: float | None = None,
        hold: int = HOLD,
    ) -> None:
        if divergence not in DIVERGENCES:
            raise JamrlError(
                f"unknown divergence {divergence!r}; choose one of: {', '.join(DIVERGENCES)}"
            )
        if victim.kind not in ("q", "policy"):
            raise JamrlError(
                "visual foresight compares action distributions; this victim acts in a "
                "continuous space and has none (use the residual detector)"
            )
        self.name = f"foresight-{divergence}"
        self.divergence = divergence
        self.victim = victim
        self.state = PredictorState(predictor, threshold, hold)

    def _against(
        self, predicted: tuple[np.ndarray, np.ndarray], reading: np.ndarray, preferences: np.ndarray
    ) -> float:
        on_hat = self.victim.preferences(predicted[1][None].astype(np.float32))
        return float(divergence(np.asarray(preferences)[None], on_hat, self.divergence)[0])

    def _against_batch(
        self, z_hat: np.ndarray, x_hat: np.ndarray, readings: np.ndarray, preferences: np.ndarray
    ) -> np.ndarray:
        on_hat = self.victim.preferences(np.asarray(x_hat, np.float32))
        return divergence(np.asarray(preferences), on_hat, self.divergence)
