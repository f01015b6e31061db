"""The prediction residual: how far a reading lies from the frame the past predicted.

``score_t = sqrt(mean_j ((z_t - z_hat_t)_j / s_j)^2)``: the root-mean-square of the
residual between the reading's features ``z_t`` (``jamrl.detect.predictor``: the
reading itself, or a pooled image) and the ``Predictor``'s ``z_hat_t``, each feature
standardised by ``s_j``, the std of the clean residuals on held-out clean episodes
(``Predictor.residual_std``). About 1 on a clean frame; a reading the dynamics cannot
explain (zeroed, shuffled, noised) scores far higher. It needs no victim at all: the
same score watches a continuous-action victim.
"""

from __future__ import annotations

import numpy as np

from jamrl.detect.predictor import HOLD, PredictiveDetector, Predictor, PredictorState

__all__ = ["ResidualDetector"]


class ResidualDetector(PredictiveDetector):
    """Alarm on readings that the next-frame model did not predict.

    ``threshold`` / ``hold``: under an alarm the past keeps the prediction
    (``PredictorState``); None: the past is the readings as seen.

    Examples:
        >>> import gymnasium as gym, math
        >>> from jamrl.detect.predictor import PredictorArch
        >>> space = gym.spaces.Box(-1, 1, (4,))
        >>> d = ResidualDetector(Predictor(PredictorArch((4,), 2, hidden=(8,)), space))
        >>> x = np.zeros(4, np.float32)
        >>> math.isnan(d.score(0, x, 0, np.zeros(2))), d.score(0, x, 1, np.zeros(2)) >= 0
        (True, True)
    """

    name = "residual"

    def __init__(
        self, predictor: Predictor, threshold: float | None = None, hold: int = HOLD
    ) -> None:
        self.state = PredictorState(predictor, threshold, hold)
        self._scale = predictor.residual_std.numpy().astype(np.float64)

    def _against(
        self, predicted: tuple[np.ndarray, np.ndarray], reading: np.ndarray, preferences: np.ndarray
    ) -> float:
        z = self.state.arch.features(reading[None])[0]
        return residual_score(z, predicted[0], self._scale)

    def _against_batch(
        self, z_hat: np.ndarray, x_hat: np.ndarray, readings: np.ndarray, preferences: np.ndarray
    ) -> np.ndarray:
        r = (self.state.arch.features(readings).astype(np.float64) - z_hat) / self._scale
        return np.asarray(np.sqrt(np.mean(r * r, axis=1)))


def residual_score(z: np.ndarray, z_hat: np.ndarray, scale: np.ndarray) -> float:
    """``sqrt(mean(((z - z_hat) / scale)^2))`` of one frame's features."""
    r = (np.asarray(z, np.float64) - z_hat) / scale
    return float(np.sqrt(np.mean(r * r)))
