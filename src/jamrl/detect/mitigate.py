"""Mitigation: where a detector alarms, the victim acts on the predicted frame instead.

Visual foresight's second half (Lin et al. 2017b): the next-frame model that tells a
jammed reading from the dynamics also offers what the reading should have been. A
``Mitigator`` runs one predictor detector (``residual`` or ``foresight``) online, at a
threshold (a trained entry's, set at its clean false-positive rate); at a frame whose
score exceeds it, the victim's action is its action on the prediction ``x_hat`` rather
than on the reading, and the prediction enters the detector's past in the reading's
place (``PredictorState`` with the threshold: the next prediction does not start from a
jam). At most ``hold`` frames in a row are replaced (``jamrl.detect.predictor.HOLD``):
past that, the prediction has drifted from the world, and the victim and the past go
back to the readings. On a clean frame that false-alarms the victim acts on a
prediction of a clean frame, which costs little where the model is good: the study
(``jamrl.studies.detection``) measures that cost on clean episodes, seed-paired.

Examples:
    >>> import gymnasium as gym, torch
    >>> from jamrl.detect.predictor import Predictor, PredictorArch
    >>> from jamrl.victims import TorchVictim
    >>> space = gym.spaces.Box(-1, 1, (4,))
    >>> v = TorchVictim(torch.nn.Linear(4, 2), "q", space, gym.spaces.Discrete(2))
    >>> m = Mitigator(Predictor(PredictorArch((4,), 2, hidden=(8,)), space), v, threshold=1e9)
    >>> x = np.zeros(4, np.float32)
    >>> m.act(0, x, 0, v.preferences(x[None])[0]) is None  # nothing to predict from yet
    True
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from jamrl.detect.foresight import ForesightDetector
from jamrl.detect.predictor import HOLD, PredictiveDetector, Predictor
from jamrl.detect.residual import ResidualDetector
from jamrl.errors import JamrlError
from jamrl.victims.base import Victim

__all__ = ["MITIGATORS", "Mitigator"]

MITIGATORS = ("residual", "foresight")
"""The detectors that can mitigate: those with a predicted frame to act on."""


class Mitigator:
    """Swap the victim's action for its action on the prediction where ``kind`` alarms.

    Args:
        predictor: the entry's next-frame model (``residual_std`` set).
        victim: the victim, as it plays (its action on ``x_hat`` is taken).
        kind: ``"residual"`` or ``"foresight"`` (``MITIGATORS``).
        threshold: the alarm threshold (``score > threshold``).
        divergence: foresight's ``"tv"`` or ``"kl"``.
        hold: at most this many frames in a row are replaced by their prediction.
    """

    def __init__(
        self,
        predictor: Predictor,
        victim: Victim,
        kind: str = "residual",
        threshold: float = math.inf,
        divergence: str = "tv",
        hold: int = HOLD,
    ) -> None:
        if kind not in MITIGATORS:
            raise JamrlError(
                f"mitigation acts on a predicted frame: choose one of {', '.join(MITIGATORS)}, "
                f"not {kind!r}"
            )
        if not isinstance(threshold, int | float) or math.isnan(threshold):
            raise JamrlError(f"a mitigation threshold is a number, got {threshold!r}")
        self.kind, self.victim, self.threshold = kind, victim, float(threshold)
        self.detector: PredictiveDetector = (
            ResidualDetector(predictor, self.threshold, hold)
            if kind == "residual"
            else ForesightDetector(predictor, victim, divergence, self.threshold, hold)
        )
        self.name = self.detector.name

    def reset(self, row: int) -> None:
        self.detector.reset(row)

    def act(self, row: int, reading: np.ndarray, action: Any, preferences: np.ndarray) -> Any:
        """The action to take instead of ``action`` at this frame, or None to keep it.

        Scores ``reading`` against the row's prediction; under an alarm (and fewer than
        ``hold`` frames replaced in a row) returns the victim's action on the prediction,
        which then enters the past in the reading's place with that action.
        """
        state = self.detector.state
        predicted = state.predict(row)
        if predicted is None:
            state.push(row, reading, action)
            return None
        score = self.detector._against(predicted, reading, preferences)
        held = state._held.get(row, 0)
        swap = score > self.threshold and held < state.hold
        taken = self.victim.act(predicted[1][None].astype(np.float32))[0] if swap else action
        state.push(row, reading, taken, score, predicted)
        return taken if swap else None
