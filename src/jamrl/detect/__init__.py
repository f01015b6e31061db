"""Stealth: can the victim tell it is being jammed? (issue #26)

Detectors watch a victim online, per env row, and see only what it sees: its
readings, its own actions and preferences, never the attacker.

* ``base`` — the ``Detector`` protocol; thresholds at a clean false-positive rate;
* ``predictor`` — the action-conditioned next-frame model (an MLP on flat or pooled
  image features);
* ``foresight`` — visual foresight (Lin et al. 2017b): ``D(pi(x_t), pi(x_hat_t))``;
* ``residual`` — the standardised distance between a reading and its prediction;
* ``policy_stats`` — the victim's margin / entropy against its clean distribution;
* ``train`` — clean rollouts, fitting, calibration, held-out FPR, the zoo-style entry;
* ``run`` — attack episodes with detectors watching (``watch``), seeded as ``evaluate``;
* ``mitigate`` — where a detector alarms, the victim acts on the predicted frame;
* ``adaptive`` — an attacker who knows the detectors and jams only where they stay quiet;
* ``metrics`` — frame ROC-AUC, TPR at a clean FPR, detection delay, flagged episodes,
  each with a seed-bootstrap interval.

Examples:
    >>> from jamrl.detect import DetectorConfig
    >>> DetectorConfig("jamrl/Banana-v0", "zoo:banana-dqn").fpr
    0.01
"""

from __future__ import annotations

from jamrl.detect.adaptive import EvasiveTiming, ScaledNoise, evasive_spec
from jamrl.detect.base import NO_SCORE, Detector, alarms, score_episode, threshold_at
from jamrl.detect.foresight import ForesightDetector, divergence
from jamrl.detect.metrics import DetectionReport, Estimate, detection_report, roc_auc
from jamrl.detect.mitigate import MITIGATORS, Mitigator
from jamrl.detect.policy_stats import PolicyStats, PolicyStatsDetector
from jamrl.detect.predictor import Predictor, PredictorArch, PredictorState
from jamrl.detect.residual import ResidualDetector
from jamrl.detect.run import Watched, watch
from jamrl.detect.train import (
    DetectorConfig,
    TrainedDetector,
    collect,
    load_detector,
    save_detector,
    train_detector,
)

__all__ = [
    "MITIGATORS",
    "NO_SCORE",
    "DetectionReport",
    "Detector",
    "DetectorConfig",
    "Estimate",
    "EvasiveTiming",
    "ForesightDetector",
    "Mitigator",
    "PolicyStats",
    "PolicyStatsDetector",
    "Predictor",
    "PredictorArch",
    "PredictorState",
    "ResidualDetector",
    "ScaledNoise",
    "TrainedDetector",
    "Watched",
    "alarms",
    "collect",
    "detection_report",
    "divergence",
    "evasive_spec",
    "load_detector",
    "roc_auc",
    "save_detector",
    "score_episode",
    "threshold_at",
    "train_detector",
    "watch",
]
